"""Distance transform: the reference's oracle, a naive loop, packed/windowed == exhaustive."""

from __future__ import annotations


import pytest
import torch

from dpm4d_torch.inference.distance_transform import (
    DTStats,
    PackedCanvas,
    distance_transform,
    packed_argmax_at,
    packed_distance_transform,
    packed_distance_transform_values,
)

DTYPES = [torch.float32, torch.float64]


# every test on both paths of the windowed passes: the C kernel and the tensor code (conftest)
pytestmark = pytest.mark.usefixtures("dt_backend")


def naive_dt(s, w, off, ny, nx, step):
    """Four nested loops: M(j, i) = max_{y,x} s(y,x) - w·(dx², dx, dy², dy)."""
    h, wd = s.shape
    m = torch.empty(ny, nx, dtype=torch.float64)
    ix = torch.empty(ny, nx, dtype=torch.long)
    iy = torch.empty(ny, nx, dtype=torch.long)
    s = s.double()
    w = [float(v) for v in w]
    for j in range(ny):
        for i in range(nx):
            best, bx, by = -float("inf"), -1, -1
            for y in range(h):
                for x in range(wd):
                    dx = i * step + int(off[0]) - x
                    dy = j * step + int(off[1]) - y
                    v = float(s[y, x]) - w[0] * dx * dx - w[1] * dx - w[2] * dy * dy - w[3] * dy
                    if v > best:
                        best, bx, by = v, x, y
            m[j, i], ix[j, i], iy[j, i] = best, bx, by
    return m, ix, iy


def _random_springs(n, g, dtype):
    w = torch.rand(n, 4, generator=g, dtype=torch.float64) * 0.2
    w[:, 1] -= 0.1
    w[:, 3] -= 0.1
    w[:, 0] += 0.01
    w[:, 2] += 0.01
    return w.to(dtype)


class TestDistanceTransform:
    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("case", [1, 2])
    def test_oracle(self, oracle, dtype, case):
        src = torch.tensor(oracle["shiftdt_src"], dtype=dtype)
        w1, w2, w3, w4, sx, sy, nx, ny, step = oracle[f"shiftdt_case{case}_args"]
        m, ix, iy = distance_transform(
            src[None], torch.tensor([[w1, w2, w3, w4]], dtype=dtype), torch.tensor([[int(sx) - 1, int(sy) - 1]]),
            (int(ny), int(nx)), int(step),
        )
        ref = torch.tensor(oracle[f"shiftdt_case{case}_M"])
        tol = 1e-9 if dtype == torch.float64 else 1e-5
        assert m.shape == (1, int(ny), int(nx))
        assert torch.allclose(m[0].double(), ref, atol=tol, rtol=0)
        assert torch.equal(ix[0] + 1, torch.tensor(oracle[f"shiftdt_case{case}_Ix"]).long())
        assert torch.equal(iy[0] + 1, torch.tensor(oracle[f"shiftdt_case{case}_Iy"]).long())

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("step,out", [(1, None), (2, (4, 5)), (1, (3, 9))])
    def test_naive_loop(self, dtype, step, out):
        g = torch.Generator().manual_seed(1)
        s = torch.randn(3, 6, 7, generator=g, dtype=torch.float64).to(dtype)
        w = _random_springs(3, g, dtype)
        off = torch.randint(-3, 4, (3, 2), generator=g)
        ny, nx = out or (6, 7)
        m, ix, iy = distance_transform(s, w, off, out, step)
        for n in range(3):
            rm, rx, ry = naive_dt(s[n], w[n], off[n], ny, nx, step)
            assert torch.allclose(m[n].double(), rm, atol=1e-12 if dtype == torch.float64 else 1e-5)
            if dtype == torch.float64:
                assert torch.equal(ix[n], rx) and torch.equal(iy[n], ry)
            # the arg-max attains the value (float32 ties may pick another cell)
            dx = torch.arange(nx)[None, :] * step + off[n, 0] - ix[n]
            dy = torch.arange(ny)[:, None] * step + off[n, 1] - iy[n]
            wn = w[n].double()
            v = s[n].double()[iy[n], ix[n]] - wn[0] * dx**2 - wn[1] * dx - wn[2] * dy**2 - wn[3] * dy
            assert torch.allclose(v, rm, atol=1e-12 if dtype == torch.float64 else 1e-5)

    def test_errors(self):
        s = torch.zeros(2, 4, 4)
        with pytest.raises(ValueError, match="springs"):
            distance_transform(s, torch.zeros(3, 4), torch.zeros(2, 2))
        with pytest.raises(ValueError, match="score"):
            distance_transform(torch.zeros(4, 4), torch.zeros(1, 4), torch.zeros(1, 2))
        with pytest.raises(ValueError, match="step"):
            distance_transform(s, torch.zeros(2, 4), torch.zeros(2, 2), step=0)
        with pytest.raises(ValueError, match="empty"):
            distance_transform(torch.zeros(0, 4, 4), torch.zeros(0, 4), torch.zeros(0, 2))


class TestPackedCanvas:
    def test_layout(self):
        cv = PackedCanvas((3, 2), (4, 5), gap=1)
        assert cv.rows == 6 and cv.cols == 5 and cv.row0 == (0, 4)
        assert cv.row_level().tolist() == [0, 0, 0, -1, 1, 1]
        assert cv.row_offset().tolist() == [0, 1, 2, 0, 0, 1]
        maps = [torch.arange(12.0).view(3, 4), torch.arange(10.0).view(2, 5)]
        packed = cv.pack(maps)
        assert int(cv.valid().sum()) == 22
        assert torch.isinf(packed[0, 4]) and torch.isinf(packed[3]).all()
        for a, b in zip(cv.unpack(packed), maps):
            assert torch.equal(a, b)


class TestPackedDistanceTransform:
    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("radius", [None, 0, 2, 8, (1, 3), (4, 0)])
    @pytest.mark.parametrize("gap", [0, 2])
    def test_equals_exhaustive_per_level(self, dtype, radius, gap):
        g = torch.Generator().manual_seed(7)
        hs, ws = (12, 9, 4), (10, 7, 3)
        cv = PackedCanvas(hs, ws, gap=gap)
        n = 6
        maps = [(torch.randn(n, h, w, generator=g, dtype=torch.float64) * 2).to(dtype) for h, w in zip(hs, ws)]
        w = _random_springs(n, g, dtype)
        w[0, 0] = -0.01  # non-convex along x: the certificate must refuse, exhaustive fallback
        w[1, 2] = 0.0
        off = torch.randint(-4, 6, (n, 2), generator=g)
        st = DTStats()
        vals, arg = packed_distance_transform(cv.pack(maps), w, off, cv, radius=radius, stats=st)
        assert vals.shape == (n, cv.rows, cv.cols) and arg.dtype == torch.long
        assert torch.isinf(vals[:, ~cv.valid()]).all()
        tol = 1e-12 if dtype == torch.float64 else 1e-4
        for l, (m, v, a) in enumerate(zip(maps, cv.unpack(vals), cv.unpack(arg))):
            ref, rx, ry = distance_transform(m, w, off)
            assert torch.allclose(v, ref, atol=tol, rtol=0)
            rows, cols = a // cv.cols, a % cv.cols
            assert (cv.row_level()[rows] == l).all()  # never leaves its level
            if dtype == torch.float64:
                assert torch.equal(rows - cv.row0[l], ry) and torch.equal(cols, rx)
        if radius is None:
            assert st.fallback_x == st.outputs
        assert st.outputs == n * int(cv.valid().sum())

    def test_certificate_is_used(self):
        # a smooth map with stiff springs: everything certified inside the window
        cv = PackedCanvas((20,), (20,))
        y, x = torch.meshgrid(torch.arange(20.0), torch.arange(20.0), indexing="ij")
        s = (-0.001 * ((x - 9) ** 2 + (y - 9) ** 2))[None].double()
        w = torch.tensor([[0.5, 0.0, 0.5, 0.0]], dtype=torch.float64)
        st = DTStats()
        v, a = packed_distance_transform(s, w, torch.zeros(1, 2, dtype=torch.long), cv, radius=3, stats=st)
        assert st.fallback_x == 0 and st.fallback_y == 0
        ref, _, _ = distance_transform(s, w, torch.zeros(1, 2, dtype=torch.long))
        assert torch.allclose(v, ref)

    def test_errors(self):
        cv = PackedCanvas((3,), (3,))
        with pytest.raises(ValueError, match="score"):
            packed_distance_transform(torch.zeros(1, 4, 3), torch.zeros(1, 4), torch.zeros(1, 2), cv)
        with pytest.raises(ValueError, match="radius"):
            packed_distance_transform(torch.zeros(1, 3, 3), torch.zeros(1, 4), torch.zeros(1, 2), cv, radius=-1)
        for bad in ((2,), (2, -1), (2, 1.5), (1, 2, 3)):
            with pytest.raises(ValueError, match="radius"):
                packed_distance_transform(torch.zeros(1, 3, 3), torch.zeros(1, 4), torch.zeros(1, 2), cv, radius=bad)


@pytest.mark.parametrize("dtype", DTYPES)
def test_blocked_equals_unblocked(monkeypatch, dtype):
    import dpm4d_torch.inference.kernels as kernels

    g = torch.Generator().manual_seed(5)
    cv = PackedCanvas((9, 5), (8, 4))
    s = (torch.randn(7, cv.rows, cv.cols, generator=g, dtype=torch.float64) * 2).to(dtype)
    w = _random_springs(7, g, dtype)
    off = torch.randint(-3, 4, (7, 2), generator=g)
    v0, a0 = packed_distance_transform(s, w, off, cv, radius=2)
    monkeypatch.setitem(kernels._state, "enabled", False)  # the eager loop and its blocks
    monkeypatch.setattr(kernels, "_BLOCK_ELEMS", 50)  # forces blocks of one or two maps
    v1, a1 = packed_distance_transform(s, w, off, cv, radius=2)
    assert torch.equal(v0, v1) and torch.equal(a0, a1)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("radius", [1, 3, (2, 4)])
def test_argmax_at_matches_values_pass(dtype, radius):
    """The on-demand arg-max search returns, bit for bit, the value the values-only pass
    computed at that output, and a winner that scores it; also with empty (-inf) regions,
    weak springs (many certificate failures) and a non-convex spring (always exhaustive)."""
    g = torch.Generator().manual_seed(11)
    hs, ws = (15, 9, 4, 3), (12, 8, 4, 2)
    cv = PackedCanvas(hs, ws)
    n = 5
    s = cv.pack([(torch.randn(n, h, w, generator=g, dtype=torch.float64) * 3).to(dtype) for h, w in zip(hs, ws)])
    s[1, 2:6, 3:9] = float("-inf")  # a hole (constrained inference masks cells like this)
    w = _random_springs(n, g, dtype)
    w[2, :] = torch.tensor([0.001, 0.0, 0.002, 0.0], dtype=dtype)  # weak: the window rarely certifies
    w[3, 2] = -0.05  # non-convex along y
    off = torch.randint(-3, 4, (n, 2), generator=g)
    vals, col_max = packed_distance_transform_values(s, w, off, cv, radius=radius)
    cells = cv.valid().reshape(-1).nonzero(as_tuple=True)[0]
    maps = torch.arange(n).repeat_interleave(cells.numel())
    cell = cells.repeat(n)
    lev = cv.row_level()[cell // cv.cols]
    for cm in (col_max[maps, lev, cell % cv.cols], None):
        v, arg = packed_argmax_at(s, maps, cell, w[maps], off[maps], cv, radius, col_max=cm)
        assert torch.equal(v, vals.reshape(n, -1)[maps, cell])
        # the winner's own candidate value is the output's value, and it lies in the same level
        r, c = arg // cv.cols, arg % cv.cols
        assert torch.equal(cv.row_level()[r], lev)
        dx = (cell % cv.cols + off[maps, 0] - c).to(dtype)
        dy = (cell // cv.cols - r + off[maps, 1]).to(dtype)
        a1, b1, a2, b2 = w[maps].unbind(1)
        own = (s[maps, r, c] - (a1 * dx * dx + b1 * dx)) - (a2 * dy * dy + b2 * dy)
        fin = torch.isfinite(v)
        assert torch.equal(own[fin], v[fin])


@pytest.mark.parametrize("dtype", DTYPES)
def test_values_with_source_index(dtype):
    """Several springs on shared maps through ``source`` give the values of the copied maps."""
    g = torch.Generator().manual_seed(13)
    cv = PackedCanvas((10, 6, 3), (9, 5, 2))
    maps = cv.pack([(torch.randn(3, h, w, generator=g, dtype=torch.float64) * 2).to(dtype) for h, w in zip(cv.heights, cv.widths)])
    source = torch.tensor([2, 0, 2, 1, 0, 2])
    w = _random_springs(6, g, dtype)
    off = torch.randint(-3, 4, (6, 2), generator=g)
    st1, st2 = DTStats(), DTStats()
    v1, c1 = packed_distance_transform_values(maps, w, off, cv, radius=2, stats=st1, source=source)
    v2, c2 = packed_distance_transform_values(maps[source], w, off, cv, radius=2, stats=st2)
    assert torch.equal(v1, v2) and torch.equal(c1, c2)
    assert (st1.fallback_x, st1.fallback_y) == (st2.fallback_x, st2.fallback_y)
    with pytest.raises(ValueError, match="source"):
        packed_distance_transform_values(maps, w, off, cv, source=torch.tensor([0, 1, 2, 3, 0, 0]))
