"""Project checkpoints: round trip, weights_only loading, atomic writes, bad files."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.model.checkpoint import FORMAT, load_checkpoint, save_checkpoint
from dpm4d_torch.model.dpm import build_estimator

DTYPES = [torch.float32, torch.float64]


def _estimator(features, dtype):
    est = build_estimator("dpm10", features=features)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        est.mixture.filters.copy_(torch.randn(est.mixture.filters.shape, generator=g, dtype=torch.float64))
        est.mixture.springs.add_(torch.rand(est.mixture.springs.shape, generator=g, dtype=torch.float64) * 0.1)
        est.mixture.anchors[:, :2] = torch.randint(-3, 5, (est.mixture.anchors.shape[0], 2), generator=g)
        est.mixture.def_index[3, 2, 1] = -1
        est.mixture.bias_index[3, 2, 1] = -1
    return est.to(dtype)


class TestCheckpoint:
    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("features", ["hog", "hog_rgbd"])
    def test_round_trip(self, tmp_path, dtype, features):
        est = _estimator(features, dtype)
        path = tmp_path / "model.pt"
        save_checkpoint(path, est, {"config": {"model": {"skeleton": "dpm10"}}, "epochs": 3})
        assert not list(tmp_path.glob("*.tmp"))
        blob = torch.load(path, weights_only=True)  # plain data + tensors only
        assert blob["format"] == FORMAT
        est2, extra = load_checkpoint(path)
        assert extra == {"config": {"model": {"skeleton": "dpm10"}}, "epochs": 3}
        assert type(est2.backbone) is type(est.backbone) and est2.uses_depth == est.uses_depth
        assert est2.skeleton.name == "dpm10"
        for (ka, va), (kb, vb) in zip(est.mixture.state_dict().items(), est2.mixture.state_dict().items()):
            assert ka == kb and va.dtype == vb.dtype and torch.equal(va, vb)
        assert est2.mixture.config() == est.mixture.config()
        # the same scores on a configuration
        lv = [torch.randn(1, est.mixture.channels, 12, 12, dtype=dtype)]
        z = torch.zeros(1, dtype=torch.long)
        pos = torch.randint(0, 8, (1, 10, 2))
        ty = torch.randint(0, 6, (1, 10))
        assert torch.equal(est.score_configuration(lv, z, z, pos, ty), est2.score_configuration(lv, z, z, pos, ty))

    def test_backbone_options_round_trip(self, tmp_path):
        from dpm4d_torch.features.backbone import HogRGBDBackbone

        est = _estimator("hog_rgbd", torch.float32)
        est.backbone = HogRGBDBackbone(4, depth_scale=0.5, missing_channel=True)
        save_checkpoint(tmp_path / "m.pt", est)
        bb = load_checkpoint(tmp_path / "m.pt")[0].backbone
        assert (bb.missing_channel, bb.depth_scale) == (True, 0.5)
        # checkpoints without the option (saved before it existed) load with it off
        blob = torch.load(tmp_path / "m.pt", weights_only=True)
        del blob["backbone"]["kwargs"]["missing_channel"]
        torch.save(blob, tmp_path / "old.pt")
        assert load_checkpoint(tmp_path / "old.pt")[0].backbone.missing_channel is False

    def test_published_model_round_trip(self, tmp_path, pose_release):
        from dpm4d_torch.compat.pose_release import load_model

        m = load_model(pose_release / "v1.3" / "BUFFY_model.mat")
        est = m.to_estimator()
        save_checkpoint(tmp_path / "b.pt", est)
        est2, _ = load_checkpoint(tmp_path / "b.pt")
        assert est2.mixture.spring_layout == "child_type" and est2.nms_variant == "v1.3"
        assert est2.mixture.meta == m.meta and est2.skeleton.name == "buffy18"

    def test_bad_files(self, tmp_path):
        with pytest.raises(ValueError, match="no such file"):
            load_checkpoint(tmp_path / "none.pt")
        junk = tmp_path / "junk.pt"
        junk.write_bytes(b"garbage" * 20)
        with pytest.raises(ValueError, match="junk.pt"):
            load_checkpoint(junk)
        other = tmp_path / "other.pt"
        torch.save({"format": "something else"}, other)
        with pytest.raises(ValueError, match="field 'format'"):
            load_checkpoint(other)
        est = _estimator("hog", torch.float64)
        save_checkpoint(tmp_path / "ok.pt", est)
        blob = torch.load(tmp_path / "ok.pt", weights_only=True)
        del blob["mixture"]["state"]["springs"]
        torch.save(blob, tmp_path / "missing.pt")
        with pytest.raises(ValueError, match="missing.pt: missing field 'springs'"):
            load_checkpoint(tmp_path / "missing.pt")
        blob = torch.load(tmp_path / "ok.pt", weights_only=True)
        blob["mixture"]["state"]["filter_index"] += 1000
        torch.save(blob, tmp_path / "incons.pt")
        with pytest.raises(ValueError, match="incons.pt: inconsistent checkpoint: filter_index"):
            load_checkpoint(tmp_path / "incons.pt")

    def test_extra_must_be_plain(self, tmp_path):
        est = _estimator("hog", torch.float64)
        with pytest.raises(ValueError, match="extra"):
            save_checkpoint(tmp_path / "x.pt", est, {"obj": object()})
        assert not list(tmp_path.iterdir())
        with pytest.raises(ValueError, match="folder"):
            save_checkpoint(tmp_path / "no" / "x.pt", est)


def test_learned_hog_front_end_round_trip(tmp_path):
    """hog_learned: the trained front-end comes back, and so do its features."""
    est = build_estimator("dpm10", features="hog_learned")
    with torch.no_grad():
        est.backbone.frontend.mix.add_(0.05 * torch.randn(3, 3))
        est.backbone.frontend.kernel.add_(0.05 * torch.randn(3, 1, 3, 3))
    save_checkpoint(tmp_path / "m.pt", est)
    est2, _ = load_checkpoint(tmp_path / "m.pt")
    assert type(est2.backbone) is type(est.backbone)
    a, b = est.backbone.state_dict(), est2.backbone.state_dict()
    assert a.keys() == b.keys() == {"frontend.mix", "frontend.kernel"}
    assert all(torch.equal(a[k], b[k]) for k in a)
    g = torch.Generator().manual_seed(5)
    rgb = torch.rand(1, 3, 36, 40, generator=g) * 255
    dep = 1000 + torch.rand(1, 1, 36, 40, generator=g) * 2000
    with torch.no_grad():
        assert torch.equal(est.backbone(rgb, dep), est2.backbone(rgb, dep))
