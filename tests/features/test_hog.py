"""Tests of features/hog.py: the oracle, a naive per-pixel loop, shapes, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dpm4d_torch.features.hog import HOG, gradients, hog, hog_cells

DTYPES = [torch.float32, torch.float64]

_UU = (1.0000, 0.9397, 0.7660, 0.5000, 0.1736, -0.1736, -0.5000, -0.7660, -0.9397)
_VV = (0.0000, 0.3420, 0.6428, 0.8660, 0.9848, 0.9848, 0.8660, 0.6428, 0.3420)


def naive_hog(im: np.ndarray, sbin: int) -> np.ndarray:
    """A direct per-pixel transcription of the documented algorithm, (H, W, C) -> (h, w, 32)."""
    H, W, C = im.shape
    cround = lambda v: int(math.floor(v + 0.5))
    bh, bw = cround(H / sbin), cround(W / sbin)
    hist = np.zeros((bh, bw, 18))
    for y in range(1, bh * sbin - 1):
        for x in range(1, bw * sbin - 1):
            ry, rx = min(y, H - 2), min(x, W - 2)
            best = None
            for c in range(C):
                dy = im[ry + 1, rx, c] - im[ry - 1, rx, c]
                dx = im[ry, rx + 1, c] - im[ry, rx - 1, c]
                v = dx * dx + dy * dy
                if best is None or v > best[0]:
                    best = (v, dx, dy)
            v, dx, dy = best
            bd, bo = 0.0, 0
            for o in range(9):
                dot = _UU[o] * dx + _VV[o] * dy
                if dot > bd:
                    bd, bo = dot, o
                elif -dot > bd:
                    bd, bo = -dot, o + 9
            xp = (x + 0.5) / sbin - 0.5
            yp = (y + 0.5) / sbin - 0.5
            ix, iy = math.floor(xp), math.floor(yp)
            vx0, vy0 = xp - ix, yp - iy
            m = math.sqrt(v)
            for cy, wy in ((iy, 1 - vy0), (iy + 1, vy0)):
                for cx, wx in ((ix, 1 - vx0), (ix + 1, vx0)):
                    if 0 <= cy < bh and 0 <= cx < bw:
                        hist[cy, cx, bo] += wx * wy * m
    norm = ((hist[:, :, :9] + hist[:, :, 9:]) ** 2).sum(2)
    out = np.zeros((bh - 2, bw - 2, 32))
    for i in range(bh - 2):
        for j in range(bw - 2):
            r, c = i + 1, j + 1
            ns = []
            for (a, b) in ((r, c), (r - 1, c), (r, c - 1), (r - 1, c - 1)):
                ns.append(1.0 / math.sqrt(norm[a, b] + norm[a + 1, b] + norm[a, b + 1] + norm[a + 1, b + 1] + 1e-4))
            h = hist[r, c]
            hs = np.minimum(h[None, :] * np.array(ns)[:, None], 0.2)
            hi = np.minimum((h[:9] + h[9:])[None, :] * np.array(ns)[:, None], 0.2)
            out[i, j, :18] = 0.5 * hs.sum(0)
            out[i, j, 18:27] = 0.5 * hi.sum(0)
            out[i, j, 27:31] = 0.2357 * hs.sum(1)
    return out


class TestHog:
    def test_oracle_float64(self, oracle, im0110, to_hwc):
        f = hog(im0110, 4)
        assert f.shape == (1, 32, 54, 41) and f.dtype == torch.float64
        np.testing.assert_allclose(to_hwc(f), oracle["hog_scale1"], atol=1e-6, rtol=0)

    def test_oracle_float32(self, oracle, im0110, to_hwc):
        f = hog(im0110.float(), 4)
        assert f.dtype == torch.float32
        np.testing.assert_allclose(to_hwc(f), oracle["hog_scale1"], atol=1e-5, rtol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("shape,sbin", [((3, 23, 19), 4), ((1, 22, 30), 4), ((3, 26, 17), 5), ((3, 21, 27), 8)])
    def test_naive_loop(self, dtype, shape, sbin):
        g = torch.Generator().manual_seed(sum(shape) + sbin)
        C, H, W = shape
        im = torch.randint(0, 256, (C, H, W), generator=g).to(torch.float64)
        im[:, :, 5:9] = im[:, :, 5:6]  # flat columns: dx = 0 ties
        im[:, 3:6, :] = 77.0  # flat rows: zero gradients and exact ties
        want = naive_hog(im.permute(1, 2, 0).numpy(), sbin)
        got = hog(im[None].to(dtype), sbin)
        assert got.shape == (1, 32, want.shape[0], want.shape[1])
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        np.testing.assert_allclose(got[0].permute(1, 2, 0).double().numpy(), want, atol=tol, rtol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_grey_equals_replicated(self, dtype):
        g = torch.Generator().manual_seed(3)
        im = (torch.rand(2, 1, 30, 26, generator=g) * 255).to(dtype)
        torch.testing.assert_close(hog(im, 4), hog(im.expand(-1, 3, -1, -1), 4), rtol=0, atol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_batched_equals_looped_and_noncontiguous(self, dtype):
        g = torch.Generator().manual_seed(4)
        im = (torch.rand(3, 3, 40, 36, generator=g) * 255).to(dtype)
        batched = hog(im, 4)
        looped = torch.cat([hog(im[b : b + 1], 4) for b in range(3)])
        torch.testing.assert_close(batched, looped, rtol=0, atol=0)
        nc = im.transpose(2, 3).contiguous().transpose(2, 3)  # same values, non-contiguous
        assert not nc.is_contiguous()
        torch.testing.assert_close(hog(nc, 4), batched, rtol=0, atol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_invariants(self, dtype):
        flat = torch.full((1, 3, 32, 32), 100.0, dtype=dtype)
        assert float(hog(flat, 4).abs().max()) == 0.0
        # A vertical step edge (varies along x): energy only in the horizontal-gradient bins 0 / 9.
        step = flat.clone()
        step[..., 16:] = 200.0
        f = hog(step, 4)
        assert float(f[0, 0].max()) > 0.1
        assert float(f[0, 1:9].abs().max()) == 0.0 and float(f[0, 10:18].abs().max()) == 0.0
        assert float(f[0, 31].abs().max()) == 0.0
        assert float(f.max()) <= 0.4 + 1e-6  # 0.5 · 4 · 0.2 caps sensitive features

    def test_cells_c_round(self):
        assert hog_cells(22, 30, 4) == (6, 8)  # 5.5 -> 6, 7.5 -> 8 (halves away from zero)
        assert hog_cells(26, 18, 4) == (7, 5)

    def test_gradients_channel_choice_strict(self):
        im = torch.zeros(1, 3, 3, 3, dtype=torch.float64)
        im[0, 0, 1, 2] = 5.0  # R: dx = 5
        im[0, 1, 1, 0] = 5.0  # G: dx = -5, same magnitude -> R kept (strict)
        im[0, 2, 2, 1] = 4.0  # B: dy = 4, smaller
        dx, dy = gradients(im)
        assert float(dx[0, 0, 0]) == 5.0 and float(dy[0, 0, 0]) == 0.0

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_module_equals_function(self, dtype):
        im = (torch.rand(1, 3, 24, 28) * 255).to(dtype)
        torch.testing.assert_close(HOG(4)(im), hog(im, 4), rtol=0, atol=0)

    def test_errors(self):
        with pytest.raises(ValueError, match="image.*4 dims"):
            hog(torch.zeros(3, 20, 20), 4)
        with pytest.raises(ValueError, match="image.*channels"):
            hog(torch.zeros(1, 2, 20, 20), 4)
        with pytest.raises(ValueError, match="image.*floating"):
            hog(torch.zeros(1, 3, 20, 20, dtype=torch.uint8), 4)
        with pytest.raises(ValueError, match="image.*empty"):
            hog(torch.zeros(1, 3, 0, 20), 4)
        with pytest.raises(ValueError, match="image.*too small"):
            hog(torch.zeros(1, 3, 9, 20), 4)
        with pytest.raises(ValueError, match="image.*NaN"):
            hog(torch.full((1, 3, 20, 20), float("nan")), 4)
        with pytest.raises(ValueError, match="sbin"):
            hog(torch.zeros(1, 3, 20, 20), 0)
        with pytest.raises(TypeError, match="image"):
            hog(np.zeros((1, 3, 20, 20)), 4)


class TestGradients:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_matches_kornia_filter2d(self, dtype):
        import kornia.filters as KF

        g = torch.Generator().manual_seed(11)
        im = (torch.rand(2, 1, 13, 17, generator=g) * 255).to(dtype)
        kx = torch.zeros(1, 3, 3, dtype=dtype)
        kx[0, 1, 0], kx[0, 1, 2] = -1.0, 1.0
        ky = kx.transpose(1, 2).contiguous()
        dx, dy = gradients(im)
        torch.testing.assert_close(dx, KF.filter2d(im, kx, padding="valid")[:, 0], rtol=0, atol=0)
        torch.testing.assert_close(dy, KF.filter2d(im, ky, padding="valid")[:, 0], rtol=0, atol=0)


class TestOrientation:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_fast_equals_scan(self, dtype):
        from dpm4d_torch.features.atlas import orientation_bins, orientation_bins_scan

        g = torch.Generator().manual_seed(5)
        n = 20000
        dx = torch.randn(n, generator=g, dtype=torch.float64) * 60
        dy = torch.randn(n, generator=g, dtype=torch.float64) * 60
        dx[:2000] = 0.0  # exact vertical ties
        dy[2000:3000] = 0.0
        dx[3000:4000] = torch.randn(1000, generator=g, dtype=torch.float64) * 1e-13  # near ties
        dx[4000:5000], dy[4000:5000] = 0.0, 0.0
        # Gradients close to every bin boundary (k + ½)·20° and to the unit vectors.
        ang = (torch.arange(5000, 10000, dtype=torch.float64) % 36) * (math.pi / 18)
        ang = ang + torch.randn(5000, generator=g, dtype=torch.float64) * 1e-4
        dx[5000:10000], dy[5000:10000] = 50 * torch.cos(ang), 50 * torch.sin(ang)
        dx[10000:12000] = torch.randint(-255, 256, (2000,), generator=g).double()
        dy[10000:12000] = torch.randint(-255, 256, (2000,), generator=g).double()
        dx, dy = dx.to(dtype), dy.to(dtype)
        torch.testing.assert_close(orientation_bins(dx, dy), orientation_bins_scan(dx, dy), rtol=0, atol=0)


def _where_gradients(image: torch.Tensor):
    """The plain ``torch.where`` channel choice (strict R, G, B scan) and ``dx² + dy²``, as a reference."""
    dx = image[:, :, 1:-1, 2:] - image[:, :, 1:-1, :-2]
    dy = image[:, :, 2:, 1:-1] - image[:, :, :-2, 1:-1]
    v = dx * dx
    v += dy * dy
    best, gx, gy = v[:, 0], dx[:, 0], dy[:, 0]
    for c in range(1, image.shape[1]):
        take = v[:, c] > best
        gx = torch.where(take, dx[:, c], gx)
        gy = torch.where(take, dy[:, c], gy)
        best = torch.where(take, v[:, c], best)
    m2 = gx * gx
    m2 += gy * gy
    return gx, gy, m2


class TestGradientKernel:
    """The lerp-selected band kernel equals the plain where-selection on adversarial inputs."""

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_equals_where_selection(self, dtype):
        from dpm4d_torch.features.hog import Workspace, _gradients_sq

        g = torch.Generator().manual_seed(21)
        im = torch.randint(0, 256, (2, 3, 31, 37), generator=g).to(torch.float64)
        im[:, 1, 4:12] = im[:, 0, 4:12]  # R = G: exact ties of v (the earlier channel wins)
        im[:, 2, 4:12, ::2] = im[:, 0, 4:12, ::2]  # R = G = B at some pixels
        im[:, 1, 14:20] = 255.0 - im[:, 0, 14:20]  # G = −R gradients: same v, opposite sign
        im[:, :, 22:25] = 0.0  # zero gradients
        im[:, 0, 26:] = -0.0  # signed zeros
        im[1] = im[1] * 1e-150 + torch.rand(3, 31, 37, generator=g, dtype=torch.float64) * 1e-160  # tiny
        im = im.to(dtype)
        ws = Workspace()
        gx, gy, m2 = _gradients_sq(im, ws)
        rx, ry, rm = _where_gradients(im)
        # == treats -0 and +0 as equal; the kernel may turn a -0 into +0 (no bin depends on it).
        assert bool((gx == rx).all()) and bool((gy == ry).all()) and torch.equal(m2, rm)
        # A second call of another size with the same workspace gives the same answers.
        _gradients_sq(im[:, :, :9, :11], ws)
        gx2, gy2, m22 = _gradients_sq(im, ws)
        assert bool((gx2 == rx).all()) and bool((gy2 == ry).all()) and torch.equal(m22, rm)
        ox, oy = gradients(im)
        assert bool((ox == rx).all()) and bool((oy == ry).all())

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_depth_kernel_equals_masked_gradients(self, dtype):
        from dpm4d_torch.features.depth import _masked_gradients, _masked_gradients_sq
        from dpm4d_torch.features.hog import Workspace

        g = torch.Generator().manual_seed(22)
        d = (torch.rand(2, 1, 29, 33, generator=g, dtype=torch.float64) * 3000).round().to(dtype)
        d[d < 600] = 0  # holes
        d[:, :, 5:9] = d[:, :, 5:6]  # flat rows
        dx, dy, m2 = _masked_gradients_sq(d, 0.25, Workspace())
        rx, ry = _masked_gradients(d, 0.25)
        assert torch.equal(dx, rx) and torch.equal(dy, ry)
        assert torch.equal(m2, rx * rx + ry * ry)


class TestOrientationBand:
    def test_band_covers_true_boundaries(self):
        """The scan's true bin boundaries (4-decimal unit vectors) lie well inside the fast path's band."""
        from dpm4d_torch.features import atlas

        uu = np.array(_UU + tuple(-u for u in _UU))
        vv = np.array(_VV + tuple(-v for v in _VV))
        worst = 0.0
        for k in range(18):
            lo, hi = (k + 0.4) * math.pi / 9, (k + 0.6) * math.pi / 9
            for _ in range(60):  # bisection on the argmax of the 18 dot products
                mid = 0.5 * (lo + hi)
                if int(np.argmax(uu * math.cos(mid) + vv * math.sin(mid))) == k:
                    lo = mid
                else:
                    hi = mid
            worst = max(worst, abs(lo * 9 / math.pi - (k + 0.5)))
        assert 2e-4 < worst < 0.1 * atlas._BAND

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_vertical_and_band_edges_equal_scan(self, dtype):
        from dpm4d_torch.features.atlas import _BAND, _near_bins, orientation_bins, orientation_bins_scan

        g = torch.Generator().manual_seed(23)
        fi = torch.finfo(dtype)
        mags = torch.tensor([fi.tiny * 2.0**k for k in (-20, -5, 0, 5, 23, 24, 25, 40)] + [1e-3, 1.0, 255.0, 1e30],
                            dtype=torch.float64)
        dy = torch.cat([mags, -mags, torch.randn(500, generator=g, dtype=torch.float64) * 100])
        dy = dy[dy.abs() <= fi.max].to(dtype)
        for zero in (0.0, -0.0):
            dx = torch.full_like(dy, zero)
            assert torch.equal(_near_bins(dx, dy), orientation_bins_scan(dx, dy))
            assert torch.equal(orientation_bins(dx, dy), orientation_bins_scan(dx, dy))
        # Angles just inside and just outside the band around every boundary and centre.
        k = torch.arange(36, dtype=torch.float64).repeat_interleave(8)
        off = torch.tensor([-1.02, -0.98, -0.5, -1e-3, 1e-3, 0.5, 0.98, 1.02], dtype=torch.float64).repeat(36)
        ang = (k * 0.5 + off * _BAND) * (math.pi / 9)
        dx, dy = (77 * torch.cos(ang)).to(dtype), (77 * torch.sin(ang)).to(dtype)
        assert torch.equal(orientation_bins(dx, dy), orientation_bins_scan(dx, dy))


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]


def _slices(im: torch.Tensor):
    """The reference's differences as shifted slices, ``(B, C, H − 2, W − 2)`` each."""
    return im[:, :, 1:-1, 2:] - im[:, :, 1:-1, :-2], im[:, :, 2:, 1:-1] - im[:, :, :-2, 1:-1]


class TestKorniaGradients:
    """hog.gradients takes kornia's spatial_gradient; the same bits as the shifted slices."""

    @pytest.mark.parametrize("device", DEVICES)
    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("channels", [1, 3])
    @pytest.mark.parametrize("kind", ["random", "integer", "tiny", "huge"])
    def test_spatial_gradient_equals_shifted_slices(self, device, dtype, channels, kind):
        from dpm4d_torch.features.hog import _diff

        g = torch.Generator().manual_seed(41 + channels)
        im = torch.rand(2, channels, 19, 23, generator=g, dtype=torch.float64) * 255
        fi = torch.finfo(dtype)
        im = {"random": im, "integer": im.round(), "tiny": im * (fi.tiny * 1e-3),  # subnormal differences
              "huge": im * (fi.max / 1e3)}[kind]
        im[:, :, 4:8] = im[:, :, 4:5]  # flat rows: exact zero differences
        im = im.to(device=device, dtype=dtype)
        d = _diff(im)
        sx, sy = _slices(im)
        assert d.shape == (2, channels, 2, 17, 21) and d.dtype == dtype
        for got, want in ((d[:, :, 0], sx), (d[:, :, 1], sy)):
            assert torch.equal(got, want) and torch.equal(torch.signbit(got), torch.signbit(want))

    def test_normalized_kernel_would_lose_subnormal_bits(self):
        """Why the raw kernel: kornia's normalised 'diff' taps are ±½, and ½ of an odd multiple
        of the smallest subnormal rounds, so doubling back is not the reference's difference."""
        from kornia.filters import spatial_gradient

        im = torch.zeros(1, 1, 3, 3, dtype=torch.float64)
        im[0, 0, 1, 2] = 3 * 2.0**-1074
        half = spatial_gradient(im, mode="diff", normalized=True)[0, 0, 0, 1, 1]
        assert float(2 * half) != 3 * 2.0**-1074
        assert float(gradients(im)[0][0, 0, 0]) == 3 * 2.0**-1074

    @pytest.mark.parametrize("device", DEVICES)
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_channel_choice_equals_band_kernel(self, device, dtype):
        from dpm4d_torch.features.hog import Workspace, _gradients_sq

        g = torch.Generator().manual_seed(43)
        im = torch.randint(0, 256, (2, 3, 21, 26), generator=g).to(torch.float64)
        im[:, 1, 3:9] = im[:, 0, 3:9]  # ties: the earlier channel wins
        im[:, 2, 10:14] = 255.0 - im[:, 0, 10:14]  # same v, opposite signs
        im = im.to(device=device, dtype=dtype)
        gx, gy, m2 = _gradients_sq(im, Workspace())
        dx, dy = gradients(im)
        assert bool((dx == gx).all()) and bool((dy == gy).all())
        assert torch.equal(dx * dx + dy * dy, m2)


class TestHogAutograd:
    """hog of an image that requires grad: the same bits, and correct gradients."""

    @pytest.mark.parametrize("device", DEVICES)
    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("channels,sbin", [(3, 4), (1, 4), (3, 5)])
    def test_graph_path_is_bit_identical(self, device, dtype, channels, sbin):
        g = torch.Generator().manual_seed(44)
        im = torch.randint(0, 256, (2, channels, 31, 27), generator=g).to(torch.float64)
        im[:, :, 5:9] = im[:, :, 5:6]  # flat rows: zero gradients, bin ties
        im = im.to(device=device, dtype=dtype)
        want = hog(im, sbin)
        x = im.clone().requires_grad_(True)
        got = hog(x, sbin)
        assert got.requires_grad and got.dtype == dtype and torch.equal(got, want)
        (got * torch.rand(got.shape, generator=g).to(got)).sum().backward()
        assert x.grad.shape == x.shape and bool(torch.isfinite(x.grad).all()) and float(x.grad.abs().max()) > 0

    @pytest.mark.parametrize("channels", [1, 3])
    def test_gradcheck(self, channels):
        # random real pixels: no channel ties, no angle at a bin boundary, no value at the
        # 0.2 truncation and no zero magnitude within the finite-difference step
        g = torch.Generator().manual_seed(45 + channels)
        im = (torch.rand(1, channels, 14, 13, generator=g, dtype=torch.float64) * 255).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda x: hog(x, 4), (im,), eps=1e-6, atol=1e-6, rtol=1e-4)

    def test_flat_patches_give_zero_not_nan(self):
        im = torch.full((1, 3, 20, 20), 80.0, dtype=torch.float64)
        im[:, :, :, 10:] = 160.0  # an edge beside flat patches (magnitude exactly 0 there)
        x = im.requires_grad_(True)
        hog(x, 4).sum().backward()
        assert bool(torch.isfinite(x.grad).all())
        flat = torch.full((1, 1, 20, 20), 5.0, dtype=torch.float64, requires_grad=True)
        hog(flat, 4).sum().backward()
        assert float(flat.grad.abs().max()) == 0.0
