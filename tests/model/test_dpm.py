"""MixtureOfParts (eq. 2) and DPMPoseEstimator: construction, scoring, gradients, detection."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.model.dpm import (
    FORBIDDEN,
    DPMPoseEstimator,
    MixtureOfParts,
    build_estimator,
    mixture_from_skeleton,
    tree_depths,
)

DTYPES = [torch.float32, torch.float64]


def _tiny(dtype=torch.float64, seed=0):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "inference"))
    from _tiny import tiny_model  # noqa: E402

    return tiny_model([-1, 0, 1], t=2, c=3, fs=2, forbid=((2, 1, 0),), seed=seed, dtype=dtype)


def _naive_score(m, lv, b, level_pos, types):
    m = m.requires_grad_(False)
    s = float(m.biases[m.root_bias_index[types[0]]])
    fs = m.filter_size
    for i, (x, y) in enumerate(level_pos):
        f = m.filters[m.filter_index[i, types[i]]].double()
        s += float((lv[b, :, y : y + fs, x : x + fs].double() * f).sum())
    for i in range(1, m.num_parts):
        par = int(m.parents[i])
        d = int(m.def_index[i, types[par], types[i]])
        if d < 0:
            s += FORBIDDEN
            continue
        dx = level_pos[par][0] + int(m.anchors[d, 0]) - 1 - level_pos[i][0]
        dy = level_pos[par][1] + int(m.anchors[d, 1]) - 1 - level_pos[i][1]
        w = m.springs[d].double()
        s += float(m.biases[m.bias_index[i, types[par], types[i]]]) - float(w[0] * dx * dx + w[1] * dx + w[2] * dy * dy + w[3] * dy)
    return s


class TestTree:
    def test_depths(self):
        assert tree_depths([-1, 0, 1, 1, 0]) == [0, 1, 2, 2, 1]

    @pytest.mark.parametrize("parents", [[0, 0], [-1, 2, 1], [-1, -1], []])
    def test_not_a_tree(self, parents):
        with pytest.raises(ValueError, match="parents"):
            tree_depths(parents)


class TestMixtureOfParts:
    def test_validation(self):
        m = _tiny()
        args = dict(
            parents=[-1, 0, 1], filters=m.filters.detach(), biases=m.biases.detach(), springs=m.springs.detach(),
            anchors=m.anchors, filter_index=m.filter_index, root_bias_index=m.root_bias_index,
            bias_index=m.bias_index, def_index=m.def_index,
        )
        kw = dict(sbin=4, interval=5, thresh=-1.0)
        MixtureOfParts(**args, **kw)
        bad = dict(args, filter_index=m.filter_index + 10)
        with pytest.raises(ValueError, match="filter_index"):
            MixtureOfParts(**bad, **kw)
        bad = dict(args, parents=[-1, 2, 0])
        with pytest.raises(ValueError, match="parents"):
            MixtureOfParts(**bad, **kw)
        di = m.def_index.clone()
        di[2, 0, 0] = -1
        with pytest.raises(ValueError, match="forbidden"):
            MixtureOfParts(**dict(args, def_index=di), **kw)
        an = m.anchors.clone()
        an[0, 2] = 1
        with pytest.raises(ValueError, match="ds = 0"):
            MixtureOfParts(**dict(args, anchors=an), **kw)
        with pytest.raises(ValueError, match="spring_layout"):
            MixtureOfParts(**args, **kw, spring_layout="other")

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_score_configuration_matches_naive(self, dtype):
        m = _tiny(dtype)
        g = torch.Generator().manual_seed(2)
        levels = [torch.randn(2, 3, 6, 5, generator=g, dtype=torch.float64).to(dtype), torch.randn(2, 3, 4, 4, generator=g).to(dtype)]
        n = 12
        lev = torch.randint(0, 2, (n,), generator=g)
        img = torch.randint(0, 2, (n,), generator=g)
        pos = torch.stack([torch.randint(0, 3, (n, 3), generator=g), torch.randint(0, 3, (n, 3), generator=g)], dim=-1)
        types = torch.randint(0, 2, (n, 3), generator=g)
        s = m.score_configuration(levels, img, lev, pos, types)
        assert s.shape == (n,) and s.dtype == dtype
        for i in range(n):
            ref = _naive_score(m, levels[int(lev[i])], int(img[i]), pos[i].tolist(), types[i].tolist())
            assert abs(float(s[i].detach()) - ref) <= (1e-9 if dtype == torch.float64 else 1e-3) * max(1.0, abs(ref) * 1e-6 if abs(ref) > 1e6 else 1.0)

    def test_gradients(self):
        m = _tiny(torch.float64)
        lv = torch.randn(1, 3, 5, 5, dtype=torch.float64, requires_grad=True)
        pos = torch.tensor([[[1, 1], [2, 2], [0, 3]]])
        types = torch.tensor([[0, 1, 1]])
        z = torch.zeros(1, dtype=torch.long)
        s = m.score_configuration([lv], z, z, pos, types)
        s.sum().backward()
        assert m.filters.grad is not None and float(m.filters.grad.abs().sum()) > 0
        assert float(m.biases.grad.abs().sum()) > 0 and float(m.springs.grad.abs().sum()) > 0
        assert float(lv.grad.abs().sum()) > 0
        # gradient w.r.t. the features is exactly the placed templates
        assert torch.autograd.gradcheck(
            lambda x: m.score_configuration([x], z, z, pos, types), (lv.detach().clone().requires_grad_(),)
        )
        # d score / d bias of the root is 1, d score / d w1 of a used spring is -dx²
        d = int(m.def_index[1, 0, 1])
        dx = 1 + int(m.anchors[d, 0]) - 1 - 2
        assert float(m.springs.grad[d, 0]) == pytest.approx(-dx * dx)

    def test_score_errors(self):
        m = _tiny()
        lv = [torch.zeros(1, 3, 4, 4, dtype=torch.float64)]
        z = torch.zeros(1, dtype=torch.long)
        with pytest.raises(ValueError, match="positions"):
            m.score_configuration(lv, z, z, torch.full((1, 3, 2), 3), torch.zeros(1, 3, dtype=torch.long))
        with pytest.raises(ValueError, match="types"):
            m.score_configuration(lv, z, z, torch.zeros(1, 3, 2, dtype=torch.long), torch.full((1, 3), 5))
        with pytest.raises(ValueError, match="level_index"):
            m.score_configuration(lv, z, z + 1, torch.zeros(1, 3, 2, dtype=torch.long), torch.zeros(1, 3, dtype=torch.long))


class TestFromSkeleton:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_parse26(self, dtype):
        m = mixture_from_skeleton("parse26", 32, 4, dtype=dtype)
        assert m.num_parts == 26 and m.num_types == 6 and m.filters.shape == (156, 32, 5, 5)
        assert m.filters.dtype == dtype and m.springs.shape == (25 * 36, 4)
        assert torch.equal(m.springs[0], torch.tensor([0.01, 0, 0.01, 0], dtype=dtype))
        assert bool((m.def_index[1:] >= 0).all()) and m.skeleton.name == "parse26"

    @pytest.mark.parametrize("name,channels,depth", [("dpm26_rgb", 32, False), ("dpm14_rgb", 32, False), ("dpm10_rgbd", 64, True)])
    def test_configs_instantiate(self, name, channels, depth):
        from hydra.utils import instantiate
        from omegaconf import OmegaConf

        from dpm4d_torch.paths import CONFIG_DIR

        cfg = OmegaConf.load(CONFIG_DIR / "model" / f"{name}.yaml")
        assert cfg.num_types == 6 and cfg.filter_size == 5 and cfg.interval == 5
        feats = OmegaConf.load(CONFIG_DIR / "features" / f"{cfg.features}.yaml")
        est = instantiate(cfg, backbone=instantiate(feats))
        assert isinstance(est, DPMPoseEstimator) and est.mixture.channels == channels and est.uses_depth == depth
        assert est.mixture.groups == dict(est.backbone.groups)
        est2 = build_estimator(cfg.skeleton, features=cfg.features)
        assert est2.mixture.num_parts == est.mixture.num_parts


class TestEstimator:
    def _est(self, dtype):
        est = build_estimator("dpm10", features="hog")
        g = torch.Generator().manual_seed(0)
        with torch.no_grad():
            est.mixture.filters.copy_(torch.randn(est.mixture.filters.shape, generator=g, dtype=torch.float64) * 0.05)
            est.mixture.anchors[:, 0] = 1
            est.mixture.anchors[:, 1] = 3
        return est.to(dtype)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_detect_score_consistency(self, dtype):
        est = self._est(dtype)
        g = torch.Generator().manual_seed(1)
        rgb = (torch.rand(2, 3, 64, 48, generator=g) * 255).to(dtype)
        dets = est.detect(rgb, None, thresh=-1e9)
        assert len(dets) == 2 and all(len(d) >= 1 for d in dets)
        pyr = est.pyramid(rgb)
        for b, d in enumerate(dets):
            best = d[0]
            assert best.boxes.shape == (10, 4) and best.joints.shape == (10, 2) and best.types.shape == (10,)
            assert torch.allclose(best.joints, (best.boxes[:, :2] + best.boxes[:, 2:]) / 2)
            s = est.score_configuration(pyr, torch.tensor([b]), torch.tensor([best.level]), best.cells[None], best.types[None])
            assert abs(float(s.detach()) - best.score) <= (1e-9 if dtype == torch.float64 else 1e-3)
        raw = est.detect_raw(rgb, None, -1e9)
        assert float(raw[0].scores.max()) == pytest.approx(dets[0][0].score)

    def test_errors(self):
        est = self._est(torch.float32)
        with pytest.raises(ValueError, match="rgb"):
            est.detect(torch.zeros(0, 3, 64, 48))
        with pytest.raises(ValueError, match="too small"):
            est.detect(torch.zeros(1, 3, 12, 12))
        rgbd = build_estimator("dpm10", features="hog_rgbd")
        with pytest.raises(ValueError, match="depth"):
            rgbd.detect(torch.zeros(1, 3, 64, 48))
        from dpm4d_torch.features.backbone import HogRGBDBackbone

        with pytest.raises(ValueError, match="channels"):
            DPMPoseEstimator(HogRGBDBackbone(4), est.mixture)


class TestDepthSupport:
    """RGB-D detections need depth under their parts (``depth_support``)."""

    def test_fraction_by_hand(self):
        from dpm4d_torch.model.dpm import part_depth_support

        depth = torch.zeros(10, 12)
        depth[2:6, 3:8] = 2500.0
        # centres (5, 3) in, (1, 1) out of the blob, (20, 4) outside the image, (4.6, 5.4) -> (5, 5) in
        boxes = torch.tensor([[[4.0, 2.0, 6.0, 4.0], [0.0, 0.0, 2.0, 2.0], [19.0, 3.0, 21.0, 5.0], [3.6, 4.4, 5.6, 6.4]]],
                             dtype=torch.float64)
        assert part_depth_support(boxes, depth).tolist() == [0.5]

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_detections_over_no_depth_are_dropped(self, dtype):
        torch.manual_seed(0)
        est = build_estimator("dpm10", features="hog_rgbd").to(dtype)
        g = torch.Generator().manual_seed(1)
        rgb = (torch.rand(1, 3, 96, 80, generator=g, dtype=torch.float64) * 255).to(dtype)
        depth = torch.full((1, 1, 96, 80), 2000.0, dtype=dtype)
        depth[..., :, 40:] = 0.0  # no reading on the right half
        base = est.detect(rgb, depth, -1e9, nms=False)[0]
        assert base
        est.depth_support = 1.0
        kept = est.detect(rgb, depth, -1e9, nms=False)[0]
        from dpm4d_torch.model.dpm import part_depth_support

        frac = part_depth_support(torch.stack([d.boxes for d in base]), depth[0, 0])
        assert len(kept) == int((frac >= 1.0).sum()) < len(base)
        assert all(float(part_depth_support(d.boxes[None], depth[0, 0])) == 1.0 for d in kept)
        with pytest.raises(ValueError, match="depth_support"):
            DPMPoseEstimator(est.backbone, est.mixture, depth_support=1.5)

    def test_checkpoint_keeps_it(self, tmp_path):
        from dpm4d_torch.model.checkpoint import load_checkpoint, save_checkpoint

        est = build_estimator("dpm10", features="hog_rgbd")
        est.depth_support = 0.7
        save_checkpoint(tmp_path / "m.pt", est)
        again, _ = load_checkpoint(tmp_path / "m.pt")
        assert again.depth_support == 0.7
