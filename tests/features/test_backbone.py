"""Tests of features/backbone.py: the three backbones, their configs, gradients, errors."""

from __future__ import annotations

import pytest
import torch
import yaml

from dpm4d_torch.features.backbone import BACKBONES, ConvBackbone, HogBackbone, HogRGBDBackbone, build_backbone
from dpm4d_torch.features.depth import depth_hog, missing_fraction
from dpm4d_torch.features import pyramid as pm
from dpm4d_torch.features.pyramid import feature_pyramid
from dpm4d_torch.features.hog import hog
from dpm4d_torch.paths import CONFIG_DIR

DTYPES = [torch.float32, torch.float64]


def _inputs(dtype, B=2, H=36, W=44, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = (torch.rand(B, 3, H, W, generator=g) * 255).to(dtype)
    dep = (1000 + torch.rand(B, 1, H, W, generator=g) * 2000).to(dtype)
    dep[:, :, 5:12, 8:20] = 0
    return rgb, dep


class TestHogBackbones:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_hog_backbone_is_hog(self, dtype):
        rgb, _ = _inputs(dtype)
        bb = HogBackbone(4)
        f = bb(rgb)
        assert (bb.channels, bb.sbin, bb.uses_depth, bb.truncation_channels) == (32, 4, False, [31])
        torch.testing.assert_close(f, hog(rgb, 4), rtol=0, atol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_rgbd_is_concat(self, dtype):
        rgb, dep = _inputs(dtype)
        bb = HogRGBDBackbone(4)
        f = bb(rgb, dep)
        assert f.shape == (2, 64, 7, 9) and f.dtype == dtype
        assert bb.groups == {"rgb": (0, 32), "depth": (32, 64)} and bb.truncation_channels == [31, 63]
        tol = dict(rtol=0, atol=1e-12) if dtype == torch.float64 else dict(rtol=0, atol=1e-6)
        torch.testing.assert_close(f[:, :32], hog(rgb, 4), **tol)
        torch.testing.assert_close(f[:, 32:], depth_hog(dep, 4), **tol)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_level_features_equal_single(self, dtype):
        bb = HogRGBDBackbone(4)
        ins = [_inputs(dtype, 1, h, w, seed=h) for h, w in ((36, 44), (30, 21), (23, 40))]
        many = bb.level_features([r for r, _ in ins], [bb.prepare_depth(d) for _, d in ins], dtype)
        # Same arithmetic per pixel; only the order of a cell's vote sums differs.
        tol = dict(rtol=0, atol=1e-12) if dtype == torch.float64 else dict(rtol=0, atol=1e-6)
        for (r, d), f in zip(ins, many):
            torch.testing.assert_close(f, bb(r, d), **tol)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_missing_channel(self, dtype, monkeypatch):
        rgb, dep = _inputs(dtype)
        dep[1, :, 16:, :] = 0  # a large hole: the lower half of image 1 (filling leaves most of it)
        plain, miss = HogRGBDBackbone(4), HogRGBDBackbone(4, missing_channel=True)
        a, b = plain(rgb, dep), miss(rgb, dep)
        assert bool((a[:, :63] == b[:, :63]).all()) and bool((a[:, 63] == 0).all())  # only channel 63 changes
        # by hand: output cell (i, j) = pixels [(i+1)·4, (i+2)·4) x [(j+1)·4, (j+2)·4) of the filled depth
        known = plain.prepare_depth(dep) > 0
        want = torch.zeros(2, 7, 9, dtype=torch.float64)
        for i in range(7):
            for j in range(9):
                want[:, i, j] = (~known[:, 0, (i + 1) * 4 : (i + 2) * 4, (j + 1) * 4 : (j + 2) * 4]).double().mean((1, 2))
        torch.testing.assert_close(b[:, 63], want.to(dtype), rtol=0, atol=0)
        torch.testing.assert_close(missing_fraction(plain.prepare_depth(dep).to(dtype), 4)[:, 0], want.to(dtype), rtol=0, atol=0)
        assert bool((want[1, 5:] == 1).all()) and bool((want[1, :4] == 0).all()) and bool((want[0] == 0).all())  # fill closes 8 px; image 0: all filled
        # the pyramid's canvas fast path (padded in the canvas) and its generic per-level path
        # (padded after) agree on channel 63; the padding keeps 1
        pa = feature_pyramid(miss, rgb, dep, interval=2, pad=2)
        pb = feature_pyramid(plain, rgb, dep, interval=2, pad=2)
        monkeypatch.setattr(pm, "_CANVAS_FAST_PATH", False)
        pc = feature_pyramid(miss, rgb, dep, interval=2, pad=2)
        for la, lb, lc in zip(pa.levels, pb.levels, pc.levels):
            assert bool((la[:, :63] == lb[:, :63]).all())
            torch.testing.assert_close(la[:, 63], lc[:, 63], rtol=0, atol=0)
            assert bool((la[:, 63, :3] == 1).all()) and bool((la[:, 63, :, -3:] == 1).all())
        with pytest.raises(ValueError, match="missing_channel"):
            HogRGBDBackbone(4, missing_channel=1)

    def test_errors(self):
        rgb, dep = _inputs(torch.float32)
        with pytest.raises(ValueError, match="depth.*uses depth"):
            HogRGBDBackbone(4)(rgb)
        with pytest.raises(ValueError, match="rgb.*channels"):
            HogBackbone(4)(rgb[:, :2])
        with pytest.raises(ValueError, match="depth.*>= 0"):
            HogRGBDBackbone(4)(rgb, -dep)
        with pytest.raises(ValueError, match="depth.*NaN"):
            HogRGBDBackbone(4)(rgb, dep * float("nan"))
        with pytest.raises(ValueError, match="sbin"):
            HogBackbone(0)
        with pytest.raises(ValueError, match="unknown backbone"):
            build_backbone("sift")


class TestConvBackbone:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_shapes_grid_and_determinism(self, dtype):
        rgb, dep = _inputs(dtype)
        bb = ConvBackbone(sbin=4, channels=10, hidden=6).to(dtype)
        f = bb(rgb, dep)
        assert f.shape == hog(rgb, 4).shape[:1] + (10,) + hog(rgb, 4).shape[2:] and f.dtype == dtype
        assert bool((f[:, 9] == 0).all())
        torch.testing.assert_close(ConvBackbone(sbin=4, channels=10, hidden=6).to(dtype)(rgb, dep), f)
        rgb_only = ConvBackbone(sbin=4, channels=10, hidden=6, use_depth=False).to(dtype)
        assert not rgb_only.uses_depth and rgb_only(rgb).shape == f.shape

    def test_gradcheck(self):
        bb = ConvBackbone(sbin=2, channels=3, hidden=2).double()
        rgb = (torch.rand(1, 3, 7, 6, dtype=torch.float64) * 255).requires_grad_()
        dep = (torch.rand(1, 1, 7, 6, dtype=torch.float64) * 3000).requires_grad_()
        assert torch.autograd.gradcheck(lambda r, d: bb(r, d), (rgb, dep), fast_mode=True)
        w = bb.cell[0].weight
        assert torch.autograd.gradcheck(lambda p: torch.func.functional_call(bb, {"cell.0.weight": p}, (rgb, dep)),
                                        (w.detach().clone().requires_grad_(),), fast_mode=True)
        bb.zero_grad()
        bb(rgb.detach(), dep.detach())[:, :2].sum().backward()
        assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in bb.parameters())

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_batched_equals_looped(self, dtype):
        rgb, dep = _inputs(dtype, B=3)
        bb = ConvBackbone(sbin=4, channels=6, hidden=4).to(dtype)
        tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else {}
        torch.testing.assert_close(bb(rgb, dep), torch.cat([bb(rgb[i : i + 1], dep[i : i + 1]) for i in range(3)]),
                                   **tol)


class TestConfigs:
    @pytest.mark.parametrize("name", sorted(BACKBONES))
    def test_config_instantiates(self, name):
        from hydra.utils import instantiate
        from omegaconf import OmegaConf

        cfg = OmegaConf.load(CONFIG_DIR / "features" / f"{name}.yaml")
        bb = instantiate(cfg)
        assert type(bb) is BACKBONES[name]
        plain = yaml.safe_load((CONFIG_DIR / "features" / f"{name}.yaml").read_text())
        plain.pop("_target_")
        assert type(build_backbone(name, **plain)) is BACKBONES[name]
        rgb, dep = _inputs(torch.float32, 1)
        f = bb(rgb, dep)
        assert f.shape[1] == bb.channels and f.shape[2:] == (7, 9)


class TestHogLearnedBackbone:
    """hog_learned: hog_rgbd behind a learnable front-end, trained through the differentiable HOG."""

    @staticmethod
    def _pyramid_inputs(dtype, seed=7):
        g = torch.Generator().manual_seed(seed)
        rgb = (torch.rand(2, 3, 50, 46, generator=g, dtype=torch.float64) * 255).round()
        rgb[:, :, 10:16] = rgb[:, :, 10:11]  # flat rows: ties
        dep = (1500 + torch.rand(2, 1, 50, 46, generator=g, dtype=torch.float64) * 900).round()
        dep[torch.rand(dep.shape, generator=g) < 0.1] = 0
        dep[:, :, :18, -20:] = 0
        return rgb.to(dtype), dep.to(dtype)

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("missing", [False, True])
    def test_init_equals_hog_rgbd(self, dtype, missing):
        from dpm4d_torch.features.backbone import HogLearnedBackbone

        rgb, dep = self._pyramid_inputs(dtype)
        ref, bb = HogRGBDBackbone(4, missing_channel=missing), HogLearnedBackbone(4, missing_channel=missing)
        assert (bb.channels, bb.groups, bb.truncation_channels) == (ref.channels, ref.groups, ref.truncation_channels)
        want = feature_pyramid(ref, rgb, dep, interval=3, pad=(2, 3))
        with torch.no_grad():  # evaluation: the C kernel
            got = feature_pyramid(bb, rgb, dep, interval=3, pad=(2, 3))
        graph = feature_pyramid(bb, rgb, dep, interval=3, pad=(2, 3))  # training: autograd through the HOG
        assert len(got) == len(graph) == len(want) > 3
        for a, b, c in zip(got.levels, graph.levels, want.levels):
            assert not a.requires_grad and b.requires_grad
            assert torch.equal(a, c) and torch.equal(b, c)
        assert torch.equal(bb(rgb, dep), ref(rgb, dep))

    def test_part_score_reaches_front_end_and_a_step_changes_it(self):
        from dpm4d_torch.features.backbone import HogLearnedBackbone
        from dpm4d_torch.inference.convolution import filter_responses

        rgb, dep = self._pyramid_inputs(torch.float32)
        bb = HogLearnedBackbone(4)
        start = {k: v.clone() for k, v in bb.state_dict().items()}
        g = torch.Generator().manual_seed(8)
        filt = torch.randn(1, 64, 5, 5, generator=g) * 0.01  # |score| < 1: the hinge is active
        opt = torch.optim.SGD(bb.parameters(), lr=0.1)
        p = feature_pyramid(bb, rgb, dep, interval=3, pad=2)
        score = filter_responses(p.levels[1], filt)[:, 0, 3, 4]  # one part's score at one place
        loss = torch.clamp(1.0 - score, min=0).sum()  # the hinge loss of two positives
        assert bool((score.abs() < 1).all())
        loss.backward()
        for name, q in bb.named_parameters():
            assert q.grad is not None and bool(torch.isfinite(q.grad).all()) and float(q.grad.abs().max()) > 0, name
        opt.step()
        moved = bb.state_dict()
        assert all(not torch.equal(start[k], moved[k]) for k in start)
        with torch.no_grad():  # and the features moved with them
            q = feature_pyramid(bb, rgb, dep, interval=3, pad=2)
        assert not torch.equal(q.levels[1][:, :32], p.levels[1][:, :32].detach())
        assert torch.equal(q.levels[1][:, 32:], p.levels[1][:, 32:].detach())  # depth HOG is fixed
