"""The real-photo check (evaluation.realphotos) and eval.py on photo sets (data=coco_keypoints)."""

from __future__ import annotations

import math

import pytest
import torch
from hydra import compose, initialize_config_dir

from dpm4d_torch.evaluation import realphotos as RP
from dpm4d_torch.evaluation import run as R
from dpm4d_torch.model.skeleton import load_joint_set
from dpm4d_torch.paths import CONFIG_DIR

CAD60 = load_joint_set("cad60")
PARSE = "shared:refdata/pose-release/v1.4/PARSE_model.mat"


def _predictions(gt, pred, visible, boxes):
    n = gt.shape[0]
    return R.Predictions(pred_2d=pred, gt_2d=gt, pred_3d=None, gt_3d=None, bbox=boxes, visible=visible,
                         scores=torch.zeros(n, dtype=torch.float64), candidates=[p[None] for p in pred],
                         candidate_scores=[torch.zeros(1, dtype=torch.float64) for _ in range(n)], seconds=0.0)


def test_score_predictions_by_hand():
    """Two people, box 100 x 200 (scale 200, PCK@0.2 radius 40): hits and misses placed by hand."""
    g = torch.Generator().manual_seed(0)
    gt = 20 + 60 * torch.rand(2, 15, 2, generator=g, dtype=torch.float64)
    boxes = torch.tensor([[0.0, 0.0, 100.0, 200.0]] * 2, dtype=torch.float64)
    pred = gt.clone()
    ls, le, rh = CAD60.index("LEFT_SHOULDER"), CAD60.index("LEFT_ELBOW"), CAD60.index("RIGHT_HAND")
    pred[0, ls, 0] += 40.5       # miss (just beyond 40)
    pred[1, le, 1] += 39.5       # hit
    pred[1, rh] = float("nan")   # no prediction: a miss
    visible = torch.ones(2, 15, dtype=torch.bool)
    visible[0, CAD60.index("LEFT_FOOT")] = False  # not counted
    s = RP.score_predictions(_predictions(gt, pred, visible, boxes), alpha=0.2)
    assert s["people"] == 2
    assert s["per_joint"]["LEFT_SHOULDER"] == 50.0 and s["per_joint"]["LEFT_ELBOW"] == 100.0
    assert s["per_joint"]["RIGHT_HAND"] == 50.0 and s["counted"]["LEFT_FOOT"] == 1
    assert s["groups"] == {"shoulder": 75.0, "elbow": 100.0, "wrist": 75.0, "hip": 100.0, "knee": 100.0, "ankle": 100.0}
    assert s["mean"] == pytest.approx(550 / 6)
    # pooled: 23 counted joints of the six groups (12 + 11), 21 hits
    assert s["pooled"] == pytest.approx(100 * 21 / 23)
    assert set(s["per_joint"]) == {n for n, g in zip(CAD60.names, CAD60.groups) if g in RP.JOINT_GROUPS}


@pytest.fixture(scope="module")
def jhmdb_root(shared, tmp_path_factory):
    """A real-data root holding only the 3 JHMDB people of shared/realdata (a link)."""
    src = shared / "realdata" / "jhmdb"
    if not src.is_dir():
        pytest.skip(f"{src} (real labelled photos) is absent")
    if not (shared / "refdata" / "pose-release" / "v1.4" / "PARSE_model.mat").is_file():
        pytest.skip("the published PARSE model is absent")
    root = tmp_path_factory.mktemp("realdata")
    (root / "jhmdb").symlink_to(src, target_is_directory=True)
    return root


def test_check_with_the_published_model_agrees_with_eval_py(jhmdb_root, tmp_path):
    """realphoto_check and eval.py data=coco_keypoints score the same crops alike, and the
    check's per-joint PCK is the hit rate recomputed from the per-person records it returns."""
    res = RP.realphoto_check(PARSE, jhmdb_root)
    assert list(res["sets"]) == ["jhmdb"] and res["overall"]["people"] == 3
    assert res["overall"]["groups"] == res["sets"]["jhmdb"]["groups"]
    recs = res["predictions"]["jhmdb"]
    for j, name in enumerate(CAD60.names):
        if CAD60.groups[j] not in RP.JOINT_GROUPS:
            continue
        hits = n = 0
        for r in recs:
            if not r["visible"][j]:
                continue
            x1, y1, x2, y2 = r["bbox"]
            d = math.dist(r["pred_2d"][j], r["gt_2d"][j]) if all(math.isfinite(v) for v in r["pred_2d"][j]) else math.inf
            hits += d <= 0.2 * max(x2 - x1, y2 - y1)
            n += 1
        assert res["sets"]["jhmdb"]["per_joint"][name] == pytest.approx(100 * hits / n)
    assert "jhmdb" in RP.format_table(res) and "| all | 3 |" in RP.format_table(res)

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=[
            "data=coco_keypoints", f"data.root={jhmdb_root / 'jhmdb'}", f"checkpoint={PARSE}",
            "eval.num_workers=0", "eval.progress=false", "eval.pictures=false", "eval.thresh=-inf"])
    ds = R.build_test_set(cfg)
    assert len(ds) == 3 and ds.joint_map.name == "jhmdb15"
    ev = R.evaluate_config(cfg, tmp_path / "eval")
    m = ev.metrics
    assert m["frames"] == 3 and (tmp_path / "eval" / "metrics.json").is_file()
    assert m["model"]["segmentation_test"] is False and m["model"]["lifting"] == "none"
    for name, v in res["sets"]["jhmdb"]["per_joint"].items():
        assert m["per_joint"]["pck@0.2"][name] == pytest.approx(v)


def test_rgbd_models_and_bad_arguments_are_refused(tmp_path, capsys):
    from dpm4d_torch.features.backbone import HogRGBDBackbone
    from dpm4d_torch.model.dpm import build_estimator

    est = build_estimator("dpm10", num_types=1, backbone=HogRGBDBackbone())
    with pytest.raises(ValueError, match="uses depth"):
        RP.realphoto_check(est, tmp_path)
    with pytest.raises(ValueError, match="no such folder"):
        RP.realdata_sets(tmp_path / "none")
    with pytest.raises(ValueError, match="holds none of the folders"):
        RP.realdata_sets(tmp_path)
    out = tmp_path / "mine.json"
    out.write_text("keep me")
    with pytest.raises(SystemExit):
        RP.main(["--model", "x.mat", "--out", str(out)])
    assert out.read_text() == "keep me" and "exists" in capsys.readouterr().err
    assert RP.main(["--model", str(tmp_path / "none.mat"), "--root", str(tmp_path)]) == 2
    assert "checkpoint: no such file" in capsys.readouterr().err
