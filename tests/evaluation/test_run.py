"""evaluation.run: collation, config helpers, the evaluation loop, metrics.json, report.md."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from dpm4d_torch.evaluation import run as R
from dpm4d_torch.evaluation.pipeline import FramePoses

DTYPES = [torch.float32, torch.float64]


def _item(h, w, j=15, seed=0, depth=True):
    g = torch.Generator().manual_seed(seed)
    it = {
        "rgb": (torch.rand(3, h, w, generator=g) * 255).to(torch.uint8),
        "joints_2d": torch.rand(j, 2, generator=g) * torch.tensor([w - 1.0, h - 1.0]),
        "joints_3d": torch.rand(j, 3, generator=g) * 1000 + 1000,
        "bbox": torch.tensor([0.0, 0.0, w - 1.0, h - 1.0]),
        "visible": torch.ones(j, dtype=torch.bool),
        "subject": 4,
        "video": f"v{seed}",
    }
    if depth:
        it["depth"] = torch.rand(1, h, w, generator=g) * 3000
    return it


class TestCollate:
    def test_groups_by_size_in_order(self):
        items = [_item(24, 32, seed=0), _item(20, 20, seed=1), _item(24, 32, seed=2)]
        out = R.collate_frames(items)
        assert [b["index"] for b in out] == [[0, 2], [1]]
        a = out[0]
        assert a["rgb"].shape == (2, 3, 24, 32) and a["rgb"].dtype == torch.float64
        torch.testing.assert_close(a["rgb"][1], items[2]["rgb"].double())
        assert a["depth"].shape == (2, 1, 24, 32)
        assert a["joints_2d"].shape == (2, 15, 2) and a["bbox"].shape == (2, 4)
        assert a["visible"].dtype == torch.bool and a["video"] == ["v0", "v2"]

    def test_hwc_and_no_depth(self):
        it = _item(8, 10, depth=False)
        it["rgb"] = it["rgb"].permute(1, 2, 0)  # (H, W, 3)
        out = R.collate_frames([it])
        assert out[0]["rgb"].shape == (1, 3, 8, 10) and out[0]["depth"] is None

    def test_errors(self):
        with pytest.raises(ValueError, match=r"items\[0\]"):
            R.collate_frames([{"depth": torch.zeros(1, 2, 2)}])
        with pytest.raises(ValueError, match="rgb"):
            R.collate_frames([{"rgb": torch.zeros(2, 4, 4)}])


class TestConfigHelpers:
    def test_instantiate(self):
        node = OmegaConf.create(
            {"_target_": "argparse.Namespace", "a": 3, "b": 1, "inner": {"_target_": "builtins.dict", "x": 1}}
        )
        t = R.instantiate(node, b=5)
        assert (t.a, t.b, t.inner) == (3, 5, {"x": 1})
        p = R.instantiate({"_target_": "builtins.max", "_partial_": True, "key": abs})
        assert p(-7, 3) == -7
        with pytest.raises(ValueError, match="_target_"):
            R.instantiate({"a": 1})
        with pytest.raises(ValueError, match="no attribute"):
            R.instantiate({"_target_": "math.nope"})

    def test_config_hash(self):
        a = OmegaConf.create({"x": 1, "y": {"z": [1, 2]}, "out_dir": "A"})
        b = OmegaConf.create({"y": {"z": [1, 2]}, "x": 1, "out_dir": "B"})
        c = OmegaConf.create({"x": 2, "y": {"z": [1, 2]}})
        assert R.config_hash(a) == R.config_hash(b) != R.config_hash(c)
        assert len(R.config_hash(a)) == 16

    def test_split_overrides(self):
        ev, tr = R.split_overrides(
            ["+experiment=table2", "data.root=/d", "checkpoint=x.pt", "eval.num_workers=0", "hydra.run.dir=o", "model=dpm26_rgb"]
        )
        assert ev == ["data.root=/d", "checkpoint=x.pt", "eval.num_workers=0", "model=dpm26_rgb"]
        assert tr == ["data.root=/d", "model=dpm26_rgb"]

    def test_resolve_path(self, shared):
        assert R.resolve_path("shared:refdata/pose-release/v1.4/PARSE_model.mat").is_file()
        assert R.resolve_path(None) is None

    def test_atomic_write(self, tmp_path):
        p = R.write_json(tmp_path / "sub" / "m.json", {"a": float("nan"), "b": torch.tensor([1.5])})
        assert json.loads(p.read_text()) == {"a": None, "b": [1.5]}
        assert [f.name for f in p.parent.iterdir()] == ["m.json"]  # no temp file left


class GTPipeline:
    """A pipeline (passed in) whose detections are the ground truth plus known offsets."""

    def __init__(self, gt, offsets, scores):
        self.gt, self.offsets, self.scores, self.n = gt, offsets, scores, 0

    def __call__(self, rgb, depth):
        B = rgb.shape[0]
        gt = self.gt[self.n : self.n + B].to(rgb.dtype)
        off = self.offsets[self.n : self.n + B].to(rgb.dtype)
        sc = self.scores[self.n : self.n + B]
        self.n += B
        pred = gt + off
        return FramePoses(
            joints_2d=pred,
            joints_3d=torch.cat([pred, torch.full_like(pred[..., :1], 1000.0)], -1),
            scores=sc.double(),
            candidates=[p[None] for p in pred],
            candidate_scores=[s.double().reshape(1) for s in sc],
            parts_2d=pred,
            depth=depth,
        )


@pytest.mark.parametrize("dtype", DTYPES)
def test_evaluate_gathers_in_order(dtype):
    items = [_item(24, 32, seed=s) for s in range(5)]
    gt = torch.stack([it["joints_2d"] for it in items]).double()
    off = torch.zeros_like(gt)
    off[:, :, 0] = torch.arange(5.0)[:, None]
    pipe = GTPipeline(gt, off, torch.arange(5.0))
    batches = [R.collate_frames(items[i : i + 2]) for i in range(0, 5, 2)]
    pred = R.evaluate(pipe, batches, dtype=dtype, keep_frames=[0, 4])
    assert pred.frames == 5
    torch.testing.assert_close(pred.pred_2d, (gt.to(dtype) + off.to(dtype)).double())
    torch.testing.assert_close(pred.gt_2d, gt)
    assert pred.bbox.shape == (5, 4) and pred.visible.all()
    assert [k["frame"] for k in pred.keep] == [0, 4] and pred.keep[1]["rgb"].shape == (3, 24, 32)
    assert pred.seconds > 0 and len(pred.candidates) == 5
    with pytest.raises(ValueError, match="empty"):
        R.evaluate(pipe, [], dtype=dtype)


def test_comparison_markdown():
    measured = {"ours": {"APK": {c: 90.0 for c in R.PAPER_COLUMNS}, "PCK": {c: 95.0 for c in R.PAPER_COLUMNS},
                         "error": {c: 3.0 for c in R.PAPER_COLUMNS}}}
    paper = {"ours": {"APK": {c: 100.0 for c in R.PAPER_COLUMNS}, "error": {c: 2.5 for c in R.PAPER_COLUMNS}}}
    md = R.comparison_markdown(measured, paper, {"ours": "Ours"})
    assert "**Ours**" in md and "100.00 / 90.00 (-10.00)" in md and "2.50 / 3.00 (+0.50)" in md
    assert "PCK" not in md  # the paper row has no PCK here
