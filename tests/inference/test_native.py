"""The C window kernel of the distance transform against the tensor code and exhaustive search."""

from __future__ import annotations

import ctypes
import warnings

import pytest
import torch

from dpm4d_torch import _c_kernels as ck
from dpm4d_torch.inference import native
from dpm4d_torch.inference.distance_transform import (
    DTStats,
    PackedCanvas,
    distance_transform,
    packed_distance_transform_values,
)

DTYPES = [torch.float32, torch.float64]


@pytest.fixture
def kernel(monkeypatch):
    monkeypatch.setitem(native._state, "enabled", True)
    if not native.native_enabled() or native._lib() is None:
        pytest.skip("the C window kernel could not be built here (no compiler)")
    return native


def _both(monkeypatch, *args, **kw):
    out = {}
    for mode in (True, False):
        monkeypatch.setitem(native._state, "enabled", mode)
        st = DTStats()
        v, c = packed_distance_transform_values(*args, stats=st, **kw)
        out[mode] = (v, c, st)
    return out[True], out[False]


def _case(dtype, seed=3, n=9, m=4):
    """Levels of several shapes with a gap, maps shared through ``source``, a hole, garbage
    (NaN) outside the levels, springs of every kind: stiff, weak (rest offsets far outside
    the map), zero and negative quadratic terms (non-convex: always exhaustive)."""
    g = torch.Generator().manual_seed(seed)
    cv = PackedCanvas((21, 14, 6, 2, 1), (19, 33, 5, 2, 1), gap=1)
    s = (torch.randn(m, cv.rows, cv.cols, generator=g, dtype=torch.float64) * 3).to(dtype)
    s[:, ~cv.valid()] = float("nan")  # outside the levels: never read
    s[1, 3:9, 2:12] = float("-inf")
    source = torch.randint(0, m, (n,), generator=g)
    w = torch.rand(n, 4, generator=g, dtype=torch.float64) * 0.2
    w[:, 1] -= 0.1
    w[:, 3] -= 0.1
    w[0] = torch.tensor([0.0005, 0.2, 0.0004, -0.3], dtype=torch.float64)  # rest offsets ~200 cells away
    w[1, 0] = -0.02
    w[2, 2] = 0.0
    off = torch.randint(-5, 6, (n, 2), generator=g)
    return s, w.to(dtype), off, cv, source


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("radius", [0, 1, 4, (7, 8), (2, 11)])
@pytest.mark.parametrize("threads", [1, 2])
def test_kernel_equals_tensor_code_bit_for_bit(kernel, monkeypatch, dtype, radius, threads):
    s, w, off, cv, source = _case(dtype)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        (v1, c1, st1), (v2, c2, st2) = _both(monkeypatch, s, w, off, cv, radius=radius, source=source)
    finally:
        torch.set_num_threads(old)
    assert torch.equal(v1, v2)
    assert torch.equal(c1, c2)
    assert st1.outputs == st2.outputs and st1.fallback_x > 0 and st1.fallback_y > 0
    # and both are the unbounded search, level by level
    for l, (r0, h, wl) in enumerate(zip(cv.row0, cv.heights, cv.widths)):
        ref, _, _ = distance_transform(s[source, r0 : r0 + h, :wl], w, off)
        assert torch.equal(v1[:, r0 : r0 + h, :wl], ref)
    assert torch.isinf(v1[:, ~cv.valid()]).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_nan_in_a_level_runs_the_tensor_code(kernel, monkeypatch, dtype):
    s, w, off, cv, source = _case(dtype)
    s[source[3], 5, 4] = float("nan")
    (v1, c1, _), (v2, c2, _) = _both(monkeypatch, s, w, off, cv, radius=3, source=source)
    assert torch.isnan(v1).any()
    torch.testing.assert_close(v1, v2, rtol=0, atol=0, equal_nan=True)
    torch.testing.assert_close(c1, c2, rtol=0, atol=0, equal_nan=True)


def test_non_finite_springs_are_refused(kernel):
    s, w, off, cv, source = _case(torch.float64)
    w[4, 1] = float("inf")
    with pytest.raises(ValueError, match="springs"):
        packed_distance_transform_values(s, w, off, cv, radius=3, source=source)


def test_failed_build_warns_once_and_falls_back(monkeypatch, tmp_path):
    s, w, off, cv, source = _case(torch.float32)
    monkeypatch.setitem(native._state, "enabled", False)
    ref, _ = packed_distance_transform_values(s, w, off, cv, radius=2, source=source)
    monkeypatch.setitem(native._state, "enabled", True)
    monkeypatch.setitem(native._state, "lib", None)
    monkeypatch.setitem(native._state, "failed", False)
    monkeypatch.setenv("DPM4D_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("DPM4D_NATIVE", "compile")  # not a wheel's prebuilt library
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    with pytest.warns(RuntimeWarning, match="C window kernel could not be built"):
        v, _ = packed_distance_transform_values(s, w, off, cv, radius=2, source=source)
    assert torch.equal(v, ref) and not native.native_enabled()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once: no second warning
        packed_distance_transform_values(s, w, off, cv, radius=2, source=source)


def test_build_is_cached_and_atomic(kernel, monkeypatch, tmp_path):
    monkeypatch.setenv("DPM4D_CACHE", str(tmp_path))
    monkeypatch.setenv("DPM4D_NATIVE", "compile")  # not a wheel's prebuilt library
    monkeypatch.setitem(native._state, "lib", None)
    path = native.library_path()
    assert not path.exists()
    assert native._lib() is not None and path.is_file()
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left behind

    def no_compiler(*a, **k):
        raise AssertionError("a cached kernel must not be compiled again")

    from dpm4d_torch import _c_kernels

    monkeypatch.setattr(_c_kernels.subprocess, "run", no_compiler)
    monkeypatch.setitem(native._state, "lib", None)
    assert native._lib() is not None


def test_environment_switch(monkeypatch):
    monkeypatch.setitem(native._state, "enabled", None)
    monkeypatch.setitem(native._state, "failed", False)
    monkeypatch.setenv("DPM4D_NATIVE", "0")
    assert not native.native_enabled()
    monkeypatch.setenv("DPM4D_NATIVE", "1")
    assert native.native_enabled()
    native.use_native(False)
    assert not native.native_enabled()


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("radius", [None, 1, (3, 2), (7, 8)])
@pytest.mark.parametrize("with_col_max", [True, False])
def test_argmax_at_equals_tensor_code(kernel, monkeypatch, dtype, radius, with_col_max):
    """Value and arg-max at single outputs, kernel == tensor code exactly, tie rules included:
    small-integer scores (many exact ties), a hole, a level with nothing finite."""
    from dpm4d_torch.inference.distance_transform import packed_argmax_at

    s, w, off, cv, source = _case(dtype, seed=5)
    s = s.round()  # ties everywhere
    s[:, ~cv.valid()] = float("-inf")
    s[2, cv.row0[2] : cv.row0[2] + cv.heights[2]] = float("-inf")  # a level with no finite cell in map 2
    w = w.abs().round(decimals=1)  # springs of one decimal: tied candidate values
    w[1, 0] = -0.1
    monkeypatch.setitem(native._state, "enabled", False)
    vals, col_max = packed_distance_transform_values(s, w, off, cv, radius=radius, source=source)
    cells = cv.valid().reshape(-1).nonzero(as_tuple=True)[0]
    n = int(source.numel())
    q = torch.arange(n).repeat_interleave(cells.numel())
    cell = cells.repeat(n)
    lev = cv.row_level()[cell // cv.cols]
    cm = col_max[q, lev, cell % cv.cols] if with_col_max else None
    out = {}
    for mode in (True, False):
        monkeypatch.setitem(native._state, "enabled", mode)
        out[mode] = packed_argmax_at(s, source[q], cell, w[q], off[q], cv, radius, col_max=cm)
    assert torch.equal(out[True][0], out[False][0])
    assert torch.equal(out[True][1], out[False][1])
    fin = torch.isfinite(out[False][0])
    assert not fin.all()  # the empty level is exercised
    assert torch.equal(out[True][0], vals.reshape(n, -1)[q, cell])


@pytest.mark.parametrize("dtype", DTYPES)
def test_best_child_equals_tensor_code(kernel, monkeypatch, dtype):
    from dpm4d_torch.inference import kernels

    g = torch.Generator().manual_seed(9)
    b, n, rc, m, t = 2, 7, 37, 5, 4  # 37: vector blocks and a scalar tail
    vals = torch.randint(-3, 3, (b, n, rc), generator=g).to(dtype)  # small integers: many exact ties
    vals[0, 2, 5] = float("-inf")
    idx = torch.randint(0, n, (m, t), generator=g)
    bias = torch.randint(-1, 2, (m, t), generator=g).to(dtype)
    forb = torch.rand(m, t, generator=g) < 0.3
    forb[0] = True  # a row with every pair forbidden
    out = {}
    for mode in (True, False):
        monkeypatch.setitem(native._state, "enabled", mode)
        out[mode] = kernels.best_child(vals, idx, bias, forb)
    assert torch.equal(out[True][0], out[False][0]) and torch.equal(out[True][1], out[False][1])
    cand = torch.where(forb[None, :, :, None], torch.tensor(-1e10, dtype=dtype), vals[:, idx] + bias[None, :, :, None])
    first = (cand == cand.amax(dim=2, keepdim=True)).to(torch.int64).argmax(dim=2)
    assert torch.equal(out[True][1].long(), first)
    vals[1, 3, 36] = float("nan")  # NaN: the tensor code's maximum propagates it
    monkeypatch.setitem(native._state, "enabled", True)
    msg, _ = kernels.best_child(vals, idx, bias, forb)
    monkeypatch.setitem(native._state, "enabled", False)
    msg0, _ = kernels.best_child(vals, idx, bias, forb)
    torch.testing.assert_close(msg, msg0, rtol=0, atol=0, equal_nan=True)


@pytest.mark.parametrize("dtype", DTYPES)
def test_best_child_types_as_bytes(kernel, monkeypatch, dtype):
    """type_dtype=uint8: the kernel writes the best types as bytes, the tensor code converts;
    the same messages and types (up to 255 types)."""
    from dpm4d_torch.inference import kernels

    g = torch.Generator().manual_seed(10)
    b, n, rc, m, t = 2, 9, 53, 5, 7
    vals = torch.randint(-3, 3, (b, n, rc), generator=g).to(dtype)
    vals[1, :, 40:] = float("-inf")
    idx = torch.randint(0, n, (m, t), generator=g)
    bias = torch.randint(-1, 2, (m, t), generator=g).to(dtype)
    forb = torch.rand(m, t, generator=g) < 0.3
    forb[1] = torch.tensor([False, True, False, True, False, False, True])  # at -inf the first forbidden type wins
    out = {}
    for mode in (True, False):
        monkeypatch.setitem(native._state, "enabled", mode)
        out[mode] = kernels.best_child(vals, idx, bias, forb, type_dtype=torch.uint8)
    assert out[True][1].dtype == torch.uint8 == out[False][1].dtype
    assert torch.equal(out[True][0], out[False][0]) and torch.equal(out[True][1], out[False][1])
    ref = kernels.best_child(vals, idx, bias, forb)
    assert torch.equal(out[True][1].to(dtype), ref[1]) and int(out[True][1].max()) > 0
    with pytest.raises(ValueError, match="type_dtype"):
        native.best_child(vals, idx, bias, forb, type_dtype=torch.int32)


def test_threads_after_fork(kernel, tmp_path):
    """A forked child (DataLoader workers, multiprocessing) gets its own thread pool: the
    parent's threads do not exist there, and a call on the inherited pool would never return."""
    import multiprocessing as mp

    s, w, off, cv, source = _case(torch.float32)
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        ref, _ = packed_distance_transform_values(s, w, off, cv, radius=2, source=source)  # the parent's pool
        p = mp.get_context("fork").Process(target=_child, args=(str(tmp_path / "v.pt"), s, w, off, cv, source))
        p.start()
        p.join(timeout=60)
        if p.is_alive():
            p.kill()
        assert p.exitcode == 0, "the child hung or failed"
        assert torch.equal(torch.load(tmp_path / "v.pt", weights_only=True), ref)
    finally:
        torch.set_num_threads(old)


def _child(path, s, w, off, cv, source):
    torch.set_num_threads(2)
    v, _ = packed_distance_transform_values(s, w, off, cv, radius=2, source=source)
    torch.save(v, path)


def test_kernel_threads_apart_from_torch(kernel, monkeypatch):
    """set_num_threads / DPM4D_KERNEL_THREADS split the kernel's work independently of torch's
    thread count: the same values with 1 torch thread and 2 kernel threads; bad counts name
    the setting."""
    s, w, off, cv, source = _case(torch.float32)
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ref, _ = packed_distance_transform_values(s, w, off, cv, radius=2, source=source)
        native.set_num_threads(2)
        assert native.num_threads() == 2
        got, _ = packed_distance_transform_values(s, w, off, cv, radius=2, source=source)
        native.set_num_threads(None)
        assert native.num_threads() == 1
        monkeypatch.setenv("DPM4D_KERNEL_THREADS", "2")
        assert native.num_threads() == 2
        monkeypatch.setenv("DPM4D_KERNEL_THREADS", "two")
        with pytest.raises(ValueError, match="DPM4D_KERNEL_THREADS"):
            native.num_threads()
    finally:
        native.set_num_threads(None)
        torch.set_num_threads(old)
    assert torch.equal(got, ref)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="threads"):
            native.set_num_threads(bad)


@pytest.fixture(params=["native"] + ck.cpu_levels())
def level_build(request, kernel, monkeypatch, tmp_path):
    """The window kernel compiled for one instruction-set level (the ``-march=native`` build
    and every wheel level this CPU runs: each has its own vector width), installed as the
    module's library."""
    name = request.param
    flags = ck.NATIVE_ARCH if name == "native" else {n: f for n, f, _ in ck.wheel_levels()}[name]
    path = tmp_path / f"window_dt_{name}.so"
    ck.compile_library(ck.sources("window_dt")[0], path, [flags], 0o755)
    lib = ctypes.CDLL(str(path))
    native._declare(lib)
    monkeypatch.setitem(native._state, "lib", lib)
    return name


@pytest.mark.parametrize("dtype", DTYPES)
def test_every_level_build_equals_tensor_code(level_build, monkeypatch, dtype):
    """The kernel's blocks are the CPU's vector width (64, 32 or 16 bytes): each build gives
    the tensor code's values, column maxima and best child types bit for bit (exact ties and
    -inf among the candidates; the best child type is the first of tied ones)."""
    from dpm4d_torch.inference import kernels

    s, w, off, cv, source = _case(dtype)
    s[2, :, :] = torch.randint(-2, 2, s.shape[1:], generator=torch.Generator().manual_seed(4)).to(dtype)
    source[5:7] = 2
    w[5] = 0.0  # no spring on small integers: every output a tie of many candidates
    for radius in (1, (7, 8)):
        (v1, c1, st1), (v2, c2, st2) = _both(monkeypatch, s, w, off, cv, radius=radius, source=source)
        assert torch.equal(v1, v2) and torch.equal(c1, c2) and st1.outputs == st2.outputs
    g = torch.Generator().manual_seed(11)
    vals = torch.randint(-2, 2, (2, 7, 45), generator=g).to(dtype)
    vals[1, 4, 3:20] = float("-inf")
    idx = torch.randint(0, 7, (5, 4), generator=g)
    bias = torch.randint(-1, 2, (5, 4), generator=g).to(dtype)
    forb = torch.rand(5, 4, generator=g) < 0.3
    out = {}
    for mode in (True, False):
        monkeypatch.setitem(native._state, "enabled", mode)
        out[mode] = kernels.best_child(vals, idx, bias, forb)
    assert torch.equal(out[True][0], out[False][0]) and torch.equal(out[True][1], out[False][1])
