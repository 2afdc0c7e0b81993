"""Tests of features/pyramid.py: the oracle at every level, padding, any backbone, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dpm4d_torch.features.backbone import ConvBackbone, HogBackbone, HogRGBDBackbone
from dpm4d_torch.features.hog import hog
from dpm4d_torch.features.pyramid import PyramidBuilder, feature_pyramid, num_levels, pad_features
from dpm4d_torch.features.resample import reduce, resize

DTYPES = [torch.float32, torch.float64]


class TestPyramidOracle:
    def test_all_levels_float64(self, oracle, im0110, to_hwc):
        p = feature_pyramid(HogBackbone(4), im0110, interval=5, pad=3)
        ref = oracle["pyra_feat"]
        assert len(p) == len(ref) == 16
        assert (p.padx, p.pady) == (int(oracle["pyra_padx"]), int(oracle["pyra_pady"])) == (3, 3)
        assert p.scales.dtype == torch.float64 and p.image_size == (224, 172)
        np.testing.assert_allclose(p.scales.numpy(), oracle["pyra_scale"], rtol=0, atol=1e-12)
        for lvl, (got, want) in enumerate(zip(p.levels, ref)):
            assert got.shape == (1, 32) + want.shape[:2], lvl
            np.testing.assert_allclose(to_hwc(got), want, atol=1e-6, rtol=0, err_msg=f"level {lvl}")


    def test_float32_agrees(self, oracle, im0110, to_hwc):
        p = feature_pyramid(HogBackbone(4), im0110.float(), interval=5, pad=3)
        for lvl, (got, want) in enumerate(zip(p.levels, oracle["pyra_feat"])):
            assert got.dtype == torch.float32
            np.testing.assert_allclose(to_hwc(got), want, atol=1e-5, rtol=0, err_msg=f"level {lvl}")


class TestPyramid:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_levels_are_resize_reduce_then_hog(self, dtype):
        g = torch.Generator().manual_seed(0)
        im = (torch.rand(1, 3, 70, 60, generator=g) * 255).to(dtype)
        p = feature_pyramid(HogBackbone(4), im, interval=2, pad=1)
        assert len(p) == num_levels(70, 60, 4, 2) == 4
        sc = 2 ** 0.5
        imgs = [resize(im, 1.0), resize(im, 1 / sc)]
        imgs += [reduce(imgs[0]), reduce(imgs[1])]
        for lvl in range(4):
            f = hog(imgs[lvl], 4)
            inner = p.levels[lvl][:, :, 2:-2, 2:-2]
            torch.testing.assert_close(inner, f, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(p.scales, torch.tensor([4.0, 4 * sc, 8.0, 8 * sc], dtype=torch.float64))

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_padding_truncation(self, dtype):
        f = torch.rand(2, 5, 3, 4, dtype=dtype)
        out = pad_features(f, 1, 2, [4])
        assert out.shape == (2, 5, 3 + 4, 4 + 6)
        torch.testing.assert_close(out[:, :, 2:-2, 3:-3], f)
        border = torch.ones(7, 10, dtype=torch.bool)
        border[2:-2, 3:-3] = False
        assert bool((out[:, 4][:, border] == 1).all())
        assert bool((out[:, :4][:, :, border] == 0).all())

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_batched_equals_looped(self, dtype):
        im = (torch.rand(2, 3, 48, 44) * 255).to(dtype)
        dep = torch.rand(2, 1, 48, 44, dtype=dtype) * 3000
        dep[:, :, 10:20, 10:15] = 0
        bb = HogRGBDBackbone(4)
        p = feature_pyramid(bb, im, dep, interval=3, pad=3)
        for b in range(2):
            q = feature_pyramid(bb, im[b : b + 1], dep[b : b + 1], interval=3, pad=3)
            for a, c in zip(p.levels, q.levels):
                torch.testing.assert_close(a[b : b + 1], c, rtol=0, atol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_rgbd_levels(self, dtype):
        g = torch.Generator().manual_seed(3)
        im = (torch.rand(1, 3, 50, 46, generator=g) * 255).to(dtype)
        dep = (1000 + torch.rand(1, 1, 50, 46, generator=g) * 2000).to(dtype)
        dep[:, :, 5:9, 5:30] = 0  # filled at full resolution
        dep[:, :, 30:, 30:] = 0  # too large: stays a hole at every level
        bb = HogRGBDBackbone(4)
        p = feature_pyramid(bb, im, dep, interval=2, pad=3)
        tol = dict(rtol=0, atol=1e-12) if dtype == torch.float64 else dict(rtol=0, atol=1e-6)
        torch.testing.assert_close(p.levels[0][:, :, 4:-4, 4:-4], bb(im, dep), **tol)
        rgb_only = feature_pyramid(HogBackbone(4), im, interval=2, pad=3)
        for a, b in zip(p.levels, rgb_only.levels):
            torch.testing.assert_close(a[:, :32], b, **tol)
            assert bool((a[:, 63, :4] == 1).all()) and bool((a[:, 32:63, :4] == 0).all())

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_learned_backbone_and_module(self, dtype):
        bb = ConvBackbone(sbin=4, channels=8, hidden=4).to(dtype)
        im = (torch.rand(1, 3, 44, 40) * 255).to(dtype)
        dep = torch.rand(1, 1, 44, 40, dtype=dtype) * 3000
        p = PyramidBuilder(bb, interval=2, pad=2)(im, dep)
        q = feature_pyramid(bb, im, dep, interval=2, pad=2)
        assert len(p) == num_levels(44, 40, 4, 2)
        for a, c in zip(p.levels, q.levels):
            torch.testing.assert_close(a, c, rtol=0, atol=0)
            assert a.shape[1] == 8 and a.dtype == dtype
            assert bool((a[0, 7, :3] == 1).all()) and bool((a[0, 7, 3:-3, 3:-3] == 0).all())

    def test_gradients_flow_through_pyramid(self):
        bb = ConvBackbone(sbin=4, channels=5, hidden=3).double()
        im = (torch.rand(1, 3, 44, 40, dtype=torch.float64) * 255).requires_grad_()
        dep = torch.rand(1, 1, 44, 40, dtype=torch.float64) * 3000 + 500
        p = feature_pyramid(bb, im, dep, interval=2, pad=1)
        sum(lv[:, :4].square().sum() for lv in p.levels).backward()
        assert im.grad is not None and bool(im.grad.abs().sum() > 0)
        assert all(q.grad is not None and bool(q.grad.abs().sum() > 0) for q in bb.parameters())

    def test_errors(self):
        bb = HogBackbone(4)
        with pytest.raises(ValueError, match="too small for a pyramid"):
            feature_pyramid(bb, torch.zeros(1, 3, 19, 40), interval=5, pad=3)
        with pytest.raises(ValueError, match="rgb.*4 dims"):
            feature_pyramid(bb, torch.zeros(3, 40, 40), interval=5, pad=3)
        with pytest.raises(ValueError, match="interval"):
            feature_pyramid(bb, torch.zeros(1, 3, 40, 40), interval=0, pad=3)
        with pytest.raises(ValueError, match="pad"):
            feature_pyramid(bb, torch.zeros(1, 3, 40, 40), interval=5, pad=-1)
        with pytest.raises(ValueError, match="depth"):
            feature_pyramid(HogRGBDBackbone(4), torch.zeros(1, 3, 40, 40), None, interval=5, pad=3)
        with pytest.raises(ValueError, match="depth"):
            feature_pyramid(HogRGBDBackbone(4), torch.zeros(1, 3, 40, 40), torch.zeros(1, 1, 40, 41), interval=5, pad=3)


class TestCanvasFastPath:
    """The HOG pyramids' fast path (levels resampled into the atlas canvas, padded straight
    from the feature canvas) gives bit-identical levels to the generic path (resample level by
    level, ``backbone.level_features``, ``pad_features``)."""

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("rgbd", [False, True])
    def test_equals_generic_path(self, monkeypatch, dtype, rgbd):
        from dpm4d_torch.features import pyramid as pm

        g = torch.Generator().manual_seed(12)
        rgb = (torch.rand(2, 3, 75, 91, generator=g, dtype=torch.float64) * 255).round()
        rgb[:, :, 20:30] = rgb[:, :, 20:21]  # flat rows: ties
        depth = (1500 + torch.rand(2, 1, 75, 91, generator=g, dtype=torch.float64) * 900).round()
        depth[torch.rand(depth.shape, generator=g) < 0.1] = 0
        depth[:, :, :25, -30:] = 0  # a hole that outlives the fill
        bb = HogRGBDBackbone(4) if rgbd else HogBackbone(4)
        fast = feature_pyramid(bb, rgb.to(dtype), depth.to(dtype), interval=3, pad=(2, 3))
        monkeypatch.setattr(pm, "_CANVAS_FAST_PATH", False)
        slow = feature_pyramid(bb, rgb.to(dtype), depth.to(dtype), interval=3, pad=(2, 3))
        assert len(fast) == len(slow) > 3
        for a, b in zip(fast.levels, slow.levels):
            assert a.dtype == dtype and a.is_contiguous() and torch.equal(a, b)
        assert torch.equal(fast.scales, slow.scales)


@pytest.mark.parametrize("rgbd", [False, True])
def test_scratch_reuse_leaves_no_trace(rgbd):
    """Pyramids computed after others of the same size (reused per-thread scratch and canvases)
    equal those computed from a clean state, and returned levels never alias the scratch."""
    from dpm4d_torch.features.atlas import clear_scratch

    g = torch.Generator().manual_seed(13)
    ims = [(torch.rand(1, 3, 64, 80, generator=g) * 255).round() for _ in range(2)]
    deps = [(1000 + torch.rand(1, 1, 64, 80, generator=g) * 500).round() for _ in range(2)]
    deps[0][:, :, :20] = 0
    bb = HogRGBDBackbone(4) if rgbd else HogBackbone(4)
    clear_scratch()
    want = [l.clone() for l in feature_pyramid(bb, ims[1], deps[1], interval=4, pad=2).levels]
    clear_scratch()
    first = feature_pyramid(bb, ims[0], deps[0], interval=4, pad=2).levels
    keep = [l.clone() for l in first]
    got = feature_pyramid(bb, ims[1], deps[1], interval=4, pad=2).levels
    for a, b in zip(got, want):
        assert torch.equal(a, b)
    for a, b in zip(first, keep):  # the second call did not write into the first one's levels
        assert torch.equal(a, b)


class TestPyramidAutograd:
    """HOG pyramids of inputs that require grad (the autograd path) equal the no-grad ones bit
    for bit, and their gradients reach the image and the depth map."""

    @staticmethod
    def _inputs(H=52, W=47, seed=14):
        g = torch.Generator().manual_seed(seed)
        rgb = (torch.rand(2, 3, H, W, generator=g, dtype=torch.float64) * 255).round()
        rgb[:, :, 10:16] = rgb[:, :, 10:11]  # flat rows: ties
        depth = (1500 + torch.rand(2, 1, H, W, generator=g, dtype=torch.float64) * 900).round()
        depth[torch.rand(depth.shape, generator=g) < 0.1] = 0
        depth[:, :, :18, -20:] = 0  # a hole that outlives the fill
        return rgb, depth

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("backbone", ["hog", "hog_rgbd", "hog_rgbd_missing"])
    @pytest.mark.parametrize("native_on", [True, False])
    def test_graph_path_is_bit_identical(self, dtype, backbone, native_on):
        from dpm4d_torch.features import native

        bb = {"hog": HogBackbone(4), "hog_rgbd": HogRGBDBackbone(4),
              "hog_rgbd_missing": HogRGBDBackbone(4, missing_channel=True)}[backbone]
        rgb, depth = (t.to(dtype) for t in self._inputs())
        native.use_native(native_on)
        try:
            want = feature_pyramid(bb, rgb, depth, interval=3, pad=(2, 3))
            r, d = rgb.clone().requires_grad_(True), depth.clone().requires_grad_(True)
            got = feature_pyramid(bb, r, d, interval=3, pad=(2, 3))
        finally:
            native.use_native(None)
        assert len(got) == len(want) > 3
        for a, b in zip(got.levels, want.levels):
            assert a.requires_grad and a.dtype == dtype and torch.equal(a, b)
        sum((lv * lv).sum() for lv in got.levels).backward()
        assert float(r.grad.abs().sum()) > 0 and bool(torch.isfinite(r.grad).all())
        if bb.uses_depth:
            assert float(d.grad.abs().sum()) > 0 and float(d.grad[depth == 0].abs().max()) == 0.0

    def test_gradcheck_rgbd(self):
        """Through resize, reduce, hole filling, both HOGs and the padding (3 levels)."""
        rgb, depth = self._inputs(22, 21, seed=15)
        rgb, depth = rgb[:1] + torch.rand(1, 3, 22, 21, dtype=torch.float64), depth[:1]  # no exact ties
        valid = (depth > 0).to(depth.dtype)
        bb = HogRGBDBackbone(2, fill_iterations=1, fill_radius=1)

        def fn(r, z):
            return tuple(feature_pyramid(bb, r, depth + valid * z * 100.0, interval=2, pad=1).levels)

        assert num_levels(22, 21, 2, 2) == 3
        r = rgb.clone().requires_grad_(True)
        z = torch.zeros_like(depth, requires_grad=True)
        assert torch.autograd.gradcheck(fn, (r, z), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


@pytest.mark.parametrize("make", ["hog_rgbd", "hog_learned", "conv"])
def test_example_levels_are_the_pyramid_rows_they_read(make):
    """End-to-end training computes each level only for the images read there: the same
    values as the whole pyramid's rows (float64, with and without autograd), so the scores
    and their gradients are those of the full pyramid."""
    from dpm4d_torch.features.backbone import HogLearnedBackbone
    from dpm4d_torch.features.pyramid import example_levels

    torch.manual_seed(0)
    bb = {"hog_rgbd": lambda: HogRGBDBackbone(4), "hog_learned": lambda: HogLearnedBackbone(4),
          "conv": lambda: ConvBackbone(sbin=4, channels=10, hidden=6)}[make]().double()
    g = torch.Generator().manual_seed(3)
    rgb = torch.rand(4, 3, 72, 80, generator=g, dtype=torch.float64) * 255
    depth = 1500 + 800 * torch.rand(4, 1, 72, 80, generator=g, dtype=torch.float64)
    depth[:, :, 10:20, 5:15] = 0
    image_index = torch.tensor([2, 0, 2, 3, 0])
    level_index = torch.tensor([1, 1, 4, 0, 4])
    full = feature_pyramid(bb, rgb, depth, interval=3, pad=2).levels
    for grad in (False, True):
        with torch.set_grad_enabled(grad):
            levels, rows = example_levels(bb, rgb.requires_grad_(grad), depth, image_index, level_index, interval=3, pad=2)
        assert len(levels) == len(full)
        for k in range(5):
            l = int(level_index[k])
            torch.testing.assert_close(levels[l][rows[k]], full[l][image_index[k]].detach(), rtol=0, atol=1e-12)
        assert levels[2].shape == (0, full[2].shape[1], 0, 0)  # read by nothing
        rgb = rgb.detach()
    with pytest.raises(ValueError, match="level_index"):
        example_levels(bb, rgb, depth, image_index, level_index + 20, interval=3, pad=2)
