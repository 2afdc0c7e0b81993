"""Tests of features/depth.py: holes make no edges, steps do, hole-aware resampling, errors."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.features.depth import (
    DepthHOG,
    depth_gradients,
    depth_hog,
    fill_holes,
    reduce_depth,
    resize_depth,
)
from dpm4d_torch.features.hog import hog
from dpm4d_torch.features.resample import reduce, resize

DTYPES = [torch.float32, torch.float64]


def _plane(dtype, H=40, W=48, z=2000.0):
    return torch.full((1, 1, H, W), z, dtype=dtype)


class TestDepthHog:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_hole_in_flat_plane_makes_no_edge(self, dtype):
        d = _plane(dtype)
        d[:, :, 10:18, 12:30] = 0  # a hole the fill closes
        d[:, :, 25:27, 5:7] = 0
        f = depth_hog(d, 4)
        assert float(f[:, :31].abs().max()) == 0.0
        # Without the hole treatment the same hole is a strong edge.
        assert float(hog(d * 0.25, 4)[:, :27].max()) > 0.1

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_large_hole_border_makes_no_edge(self, dtype):
        d = _plane(dtype)
        d[:, :, :, 20:] = 0  # half the image has no reading: too large to fill
        filled, known = fill_holes(d, iterations=1, radius=1)
        assert not bool(known.all()) and bool(known[..., :21].all())
        f = depth_hog(d, 4, fill_iterations=1, fill_radius=1)
        assert float(f[:, :31].abs().max()) == 0.0

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_step_makes_edge(self, dtype):
        d = _plane(dtype)
        d[:, :, :, 24:] = 3000.0  # a 1 m occlusion edge along x
        f = depth_hog(d, 4)
        col = f[0, :, :, 4]  # output column j covers pixels [(j+1)·4, (j+2)·4): the edge at x = 24
        assert float(f[0, 0].max()) > 0.1  # energy in the horizontal-gradient bin
        assert float(f[0, 27:31].max()) > 0.04  # texture energy (0.2357 · 0.2 for one saturated bin)
        assert float(col[0].min()) > 0.1
        # A step of a hole-free image is the plain HOG of depth_scale · depth.
        torch.testing.assert_close(f, hog(d * 0.25, 4), rtol=1e-6, atol=1e-6)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_gradients_masked_where_neighbour_missing(self, dtype):
        d = _plane(dtype, 9, 9)
        d[..., 4] = 0
        dx, dy = depth_gradients(d, fill_iterations=0)
        assert float(dx[0, :, 2:5].abs().max()) == 0.0  # neighbours of the missing column
        d[..., 5:] = 2500.0
        d[..., 4] = 0
        dx, _ = depth_gradients(d, fill_iterations=0)
        assert float(dx[0, :, 2].abs().max()) == 0.0  # x = 3 reads the missing x = 4
        assert float(dx[0, :, 4].abs().max()) == 0.0  # x = 5 likewise
        assert bool((dx[0, :, 3] == 125.0).all())  # x = 4 reads x = 3 and 5: the real 500 mm step

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_module_and_batched(self, dtype):
        g = torch.Generator().manual_seed(0)
        d = (1000 + torch.rand(3, 1, 30, 34, generator=g) * 1000).to(dtype)
        d[0, :, 3:9, 4:10] = 0
        d[2, :, 10:, 20:] = 0
        f = depth_hog(d, 4)
        torch.testing.assert_close(DepthHOG(4)(d), f, rtol=0, atol=0)
        torch.testing.assert_close(torch.cat([depth_hog(d[i : i + 1], 4) for i in range(3)]), f)

    def test_errors(self):
        with pytest.raises(ValueError, match="depth.*>= 0"):
            depth_hog(-_plane(torch.float32), 4)
        with pytest.raises(ValueError, match="depth.*NaN"):
            depth_hog(_plane(torch.float32) * float("nan"), 4)
        with pytest.raises(ValueError, match="depth.*channels"):
            depth_hog(torch.zeros(1, 3, 20, 20), 4)
        with pytest.raises(ValueError, match="depth.*floating"):
            depth_hog(torch.zeros(1, 1, 20, 20, dtype=torch.int16), 4)
        with pytest.raises(ValueError, match="depth.*too small"):
            depth_hog(torch.ones(1, 1, 8, 20), 4)
        with pytest.raises(ValueError, match="depth_scale"):
            depth_hog(_plane(torch.float32), 4, depth_scale=0)


class TestHoleAwareResampling:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_holes_do_not_bleed(self, dtype):
        d = _plane(dtype, 30, 30, 1500.0)
        d[:, :, ::3, ::2] = 0  # many holes amid a constant depth
        for out in (resize_depth(d, 0.7), reduce_depth(d)):
            torch.testing.assert_close(out, torch.full_like(out, 1500.0))
        d[:, :, 10:20, 10:20] = 0
        out = resize_depth(d, 0.5)
        assert float(out[:, :, 6:9, 6:9].abs().max()) == 0.0  # deep inside the hole: still a hole
        valid = out[out > 0]
        torch.testing.assert_close(valid, torch.full_like(valid, 1500.0))

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_no_holes_is_plain_resample(self, dtype):
        g = torch.Generator().manual_seed(1)
        d = (500 + torch.rand(2, 1, 25, 31, generator=g, dtype=torch.float64) * 3000).to(dtype)
        tol = dict(rtol=1e-6, atol=1e-3) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-9)
        torch.testing.assert_close(resize_depth(d, 0.6), resize(d, 0.6), **tol)
        torch.testing.assert_close(reduce_depth(d), reduce(d), **tol)

    def test_errors(self):
        with pytest.raises(ValueError, match="depth.*>= 0"):
            resize_depth(-torch.ones(1, 1, 10, 10), 0.5)
        with pytest.raises(ValueError, match="scale"):
            resize_depth(torch.ones(1, 1, 10, 10), 2.0)
        with pytest.raises(ValueError, match="too small"):
            reduce_depth(torch.ones(1, 1, 4, 10))


def test_float32_matches_float64():
    g = torch.Generator().manual_seed(7)
    d = (1000 + torch.rand(2, 1, 33, 29, generator=g, dtype=torch.float64) * 1500).round()
    d[:, :, 4:10, 3:8] = 0
    d[:, :, :, 20:22] = d[:, :, :, 20:21]  # flat columns: orientation ties
    f64 = depth_hog(d, 4)
    f32 = depth_hog(d.float(), 4)
    assert f32.dtype == torch.float32
    torch.testing.assert_close(f32.double(), f64, rtol=0, atol=1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("frac,iterations,radius", [(0.05, 4, 2), (0.2, 2, 1), (0.1, 6, 3), (0.6, 4, 2)])
@pytest.mark.parametrize("gather_cost", [0.0, 3, 1e9])
def test_sparse_fill_equals_dense_fill(monkeypatch, dtype, frac, iterations, radius, gather_cost):
    """The window sums at the holes only (few holes) give bit-identical fills to the dense sums,
    with the row sums dense or gathered from the holes' windows (``_GATHER_COST`` 1e9 / 0)."""
    import dpm4d_torch.features.depth as depth_mod

    monkeypatch.setattr(depth_mod, "_GATHER_COST", gather_cost)

    g = torch.Generator().manual_seed(7)
    d = (torch.rand(2, 1, 37, 45, generator=g, dtype=torch.float64) * 3000 + 400.37).to(dtype)
    d[torch.rand(d.shape, generator=g) < frac] = 0
    d[1, :, :12, -15:] = 0  # a large hole that outlives the iterations
    monkeypatch.setattr(depth_mod, "_SPARSE_FILL", 1.0)
    sparse = fill_holes(d, iterations, radius)
    monkeypatch.setattr(depth_mod, "_SPARSE_FILL", -1.0)
    dense = fill_holes(d, iterations, radius)
    assert torch.equal(sparse[0], dense[0]) and torch.equal(sparse[1], dense[1])


@pytest.mark.parametrize("dtype", DTYPES)
def test_fill_switching_dense_to_sparse_mid_way(monkeypatch, dtype):
    """Dense rounds first, then the sparse rounds on the padded copy: the same fill as all dense."""
    import dpm4d_torch.features.depth as depth_mod

    g = torch.Generator().manual_seed(8)
    d = (torch.rand(1, 1, 41, 53, generator=g, dtype=torch.float64) * 2000 + 500.5).to(dtype)
    d[torch.rand(d.shape, generator=g) < 0.7] = 0
    d[:, :, 25:, :20] = 0
    monkeypatch.setattr(depth_mod, "_SPARSE_FILL", 0.3)
    mixed = fill_holes(d, 5, 1)
    monkeypatch.setattr(depth_mod, "_SPARSE_FILL", -1.0)
    dense = fill_holes(d, 5, 1)
    assert torch.equal(mixed[0], dense[0]) and torch.equal(mixed[1], dense[1])
    assert bool((~mixed[1]).any())  # some holes outlive the rounds


class TestDepthHogAutograd:
    """depth_hog of depth that requires grad: the same bits, gradients through fill and masks."""

    @staticmethod
    def _depth(dtype, H=30, W=26, seed=51):
        g = torch.Generator().manual_seed(seed)
        d = (1000 + torch.rand(1, 1, H, W, generator=g, dtype=torch.float64) * 2000)
        d[:, :, 8:11, 6:9] = 0  # a hole the fill closes
        d[:, :, :, 20:] = 0  # a band too wide to fill (masked gradients)
        return d.to(dtype)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_graph_path_is_bit_identical(self, dtype):
        d = self._depth(dtype)
        want = depth_hog(d, 4)
        x = d.clone().requires_grad_(True)
        got = depth_hog(x, 4, fill_iterations=2)
        assert got.requires_grad and torch.equal(got, depth_hog(d, 4, fill_iterations=2))
        assert torch.equal(depth_hog(d.clone().requires_grad_(True), 4), want)
        got.sum().backward()
        assert bool(torch.isfinite(x.grad).all()) and float(x.grad[d == 0].abs().max()) == 0.0

    def test_gradcheck(self):
        d = self._depth(torch.float64, 16, 14)
        valid = (d > 0).to(d.dtype)
        z = torch.zeros_like(d, requires_grad=True)
        # perturb the valid readings only (a hole that turned valid would be a jump)
        fn = lambda z: depth_hog(d + valid * z * 100.0, 4, fill_iterations=2, fill_radius=1)  # noqa: E731
        assert torch.autograd.gradcheck(fn, (z,), eps=1e-6, atol=1e-6, rtol=1e-4)
