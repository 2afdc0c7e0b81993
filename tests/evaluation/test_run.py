"""evaluation.run: collation, config helpers, the evaluation loop, metrics.json, report.md."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from dpm4d_torch import experiments as E
from dpm4d_torch.evaluation import run as R
from dpm4d_torch.evaluation.pipeline import FramePoses
from dpm4d_torch.model.dpm import Detection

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
        ev, tr = E.split_overrides(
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

    def __init__(self, gt, offsets, scores, gt3=None, offsets3=None):
        self.gt, self.offsets, self.scores, self.n = gt, offsets, scores, 0
        self.gt3, self.offsets3 = gt3, offsets3

    def __call__(self, rgb, depth):
        B = rgb.shape[0]
        sl = slice(self.n, self.n + B)
        pred = (self.gt[sl] + self.offsets[sl]).to(rgb.dtype)
        sc = self.scores[sl]
        self.n += B
        p3 = None if self.gt3 is None else (self.gt3[sl] + self.offsets3[sl]).to(rgb.dtype)
        return FramePoses(
            joints_2d=pred,
            joints_3d=p3,
            scores=sc.double(),
            candidates=[p[None] for p in pred],
            candidate_scores=[s.double().reshape(1) for s in sc],
            parts_2d=pred,
            depth=depth,
            candidates_3d=None if p3 is None else [p[None] for p in p3],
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


def _known_case(scores):
    """4 frames, person box 100 px: 2-D offsets 5, 5, 15, 25 px, 3-D offsets 10, 20, 30, 40 mm."""
    items = [_item(120, 160, seed=s) for s in range(4)]
    for it in items:
        it["joints_2d"] = it["joints_2d"].clamp(0, 100)
        it["bbox"] = torch.tensor([0.0, 0.0, 100.0, 80.0])  # max(h, w) = 100
    gt = torch.stack([it["joints_2d"] for it in items]).double()
    gt3 = torch.stack([it["joints_3d"] for it in items]).double()
    off = torch.zeros_like(gt)
    off[..., 1] = torch.tensor([5.0, 5.0, 15.0, 25.0])[:, None]  # along y
    off3 = torch.zeros_like(gt3)
    off3[..., 2] = torch.tensor([10.0, 20.0, 30.0, 40.0])[:, None]
    pipe = GTPipeline(gt, off, torch.tensor(scores, dtype=torch.float64), gt3, off3)
    return items, pipe


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize(
    "scores, apk01, apk02",
    [([4.0, 3.0, 2.0, 1.0], 50.0, 75.0),   # ranked TP TP (TP) FP: VOC envelope AP
     ([1.0, 2.0, 3.0, 4.0], 25.0, 56.25)],  # ranked FP (TP) TP TP: envelope 1/2 resp. 3/4
)
def test_metrics_known_case(dtype, scores, apk01, apk02):
    items, pipe = _known_case(scores)
    pred = R.evaluate(pipe, [R.collate_frames(items[:3]), R.collate_frames(items[3:])], dtype=dtype)
    m = R.metrics_dict(pred, alphas=[0.1, 0.2])
    groups = ("head", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "mean", "mean_all")
    for key in ("pck@0.1", "pck@0.2", "apk@0.1", "apk@0.2", "error_px", "error_3d_mm", "given_2d", "given_3d"):
        assert tuple(m[key]) == groups, key
    for g in groups:
        assert m["given_2d"][g] == 100.0 and m["given_3d"][g] == 100.0
        assert m["pck@0.1"][g] == pytest.approx(50.0)   # 5, 5 within 10 px; 15, 25 not
        assert m["pck@0.2"][g] == pytest.approx(75.0)   # 15 within 20 px too
        assert m["apk@0.1"][g] == pytest.approx(apk01)
        assert m["apk@0.2"][g] == pytest.approx(apk02)
        assert m["error_px"][g] == pytest.approx(12.5, abs=1e-4)
        assert m["error_3d_mm"][g] == pytest.approx(25.0, abs=1e-3)
    assert m["frames"] == 4 and m["seconds_per_frame"] > 0
    assert set(m["per_joint"]["pck@0.1"]) == {"HEAD", "NECK", "TORSO", "LEFT_SHOULDER", "LEFT_ELBOW", "RIGHT_SHOULDER",
                                              "RIGHT_ELBOW", "LEFT_HIP", "LEFT_KNEE", "RIGHT_HIP", "RIGHT_KNEE",
                                              "LEFT_HAND", "RIGHT_HAND", "LEFT_FOOT", "RIGHT_FOOT"}
    assert m["per_joint"]["error_px"]["TORSO"] == pytest.approx(12.5, abs=1e-4)


def test_evaluated_pose_must_overlap_box():
    """PCK scores the best detection overlapping the true box, not the best overall."""
    items, _ = _known_case([1.0, 1.0, 1.0, 1.0])
    gt = torch.stack([it["joints_2d"] for it in items]).double()
    far = gt + 1000.0  # a higher-scoring detection far away from the person
    pred = R.Predictions(
        pred_2d=far, gt_2d=gt, pred_3d=None, gt_3d=None, bbox=torch.tensor([[0.0, 0.0, 100.0, 80.0]] * 4),
        visible=None, scores=torch.ones(4, dtype=torch.float64),
        candidates=[torch.stack([far[i], gt[i]]) for i in range(4)],
        candidate_scores=[torch.tensor([2.0, 1.0], dtype=torch.float64)] * 4, seconds=1.0,
    )
    p2, p3 = R.evaluated_poses(pred)
    torch.testing.assert_close(p2, gt)
    assert p3 is None
    m = R.metrics_dict(pred, alphas=[0.1])
    assert m["pck@0.1"]["mean"] == pytest.approx(100.0) and m["error_3d_mm"] is None and m["given_3d"] is None
    assert m["given_2d"]["mean"] == 100.0


# ------------------------------------------------------------------ end to end, fake estimator
class OracleEstimator:
    """detect() returns, frame by frame in dataset order, the true part points + an offset."""

    def __init__(self, skeleton, joints_2d, offset, uses_depth=True):
        self.skeleton = skeleton
        self.parts = skeleton.part_points(joints_2d.double(), source="cad60")
        self.offset = offset
        self.uses_depth = uses_depth
        self.thresh = -1.0
        self.n = 0

    def detect(self, rgb, depth, thresh):
        assert (depth is not None) == self.uses_depth
        out = []
        for _ in range(rgb.shape[0]):
            p = (self.parts[self.n] + self.offset).to(rgb.dtype)
            self.n += 1
            out.append([Detection(1.0, torch.cat([p - 8, p + 8], 1), p, torch.zeros(p.shape[0], dtype=torch.long), 0)])
        return out


@pytest.fixture(scope="module")
def tiny_synthetic(tmp_path_factory):
    from dpm4d_torch.data.synthetic import ensure_dataset

    root = tmp_path_factory.mktemp("syn")
    ensure_dataset(root, subjects=4, videos=1, frames=2, seed=0, empty_frames=0)
    return root


def _eval_cfg(root, **eval_over):
    ev = {"batch_size": 2, "num_workers": 0, "thresh": None, "alphas": [0.1, 0.2], "report_alpha": 0.1,
          "max_frames": None, "lift_candidates": 3, "dtype": "float32", "progress": False, "pictures": True,
          "qualitative_frames": 2, "seed": 0}
    ev.update(eval_over)
    return OmegaConf.create({
        "data": {"root": str(root), "train_subjects": [1], "test_subjects": [4], "generate": None,
                 "dataset": {"_target_": "dpm4d_torch.data.cad60.CAD60Dataset"}},
        "segmentation": {"_target_": "dpm4d_torch.segmentation.mser.MSERSegmenter", "train": False, "test": False},
        "kinematics": {"body": "default", "settings": {}},
        "checkpoint": None,
        "eval": ev,
    })


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_evaluate_config_writes_metrics_report_pictures(tiny_synthetic, tmp_path, dtype):
    from dpm4d_torch.data.cad60 import CAD60Dataset
    from dpm4d_torch.evaluation.report import parse_paper_table
    from dpm4d_torch.model.skeleton import load_skeleton

    ds = CAD60Dataset(tiny_synthetic, subjects=[4])
    gt = torch.stack([ds.skeleton(i)["joints_2d"] for i in range(len(ds))])
    est = OracleEstimator(load_skeleton("parse26"), gt, torch.tensor([3.0, 4.0], dtype=torch.float64), uses_depth=False)
    cfg = _eval_cfg(tiny_synthetic, dtype=dtype, num_workers=2)
    res = R.evaluate_config(cfg, tmp_path / "out", estimator=est, name="dpm", label="DPM")
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    for key in ("pck@0.1", "pck@0.2", "apk@0.1", "apk@0.2", "error_px", "error_3d_mm"):
        assert "mean" in m[key] and "mean_all" in m[key] and "head" in m[key], key
    assert m["frames"] == len(ds) == 2 and m["seconds_per_frame"] > 0
    assert m["model"]["skeleton"] == "parse26" and m["config"]["eval"]["dtype"] == dtype
    # every joint is 5 px off (3-4-5): the error is exactly 5 px, PCK decided by the box size
    assert m["error_px"]["mean"] == pytest.approx(5.0, abs=1e-3)
    # report.md parses back to the same numbers (at the printed precision)
    tables, _ = parse_paper_table((tmp_path / "out" / "report.md").read_text())
    assert list(tables) == ["DPM"]
    for kp, key in (("APK", "apk@0.1"), ("PCK", "pck@0.1"), ("error", "error_px")):
        for c in R.PAPER_COLUMNS:
            assert tables["DPM"][kp][c] == pytest.approx(round(m[key][c], 2), abs=0.006), (kp, c)
    for f in ("pr_curves.png", "qualitative.png", "polisphere.png"):
        assert (tmp_path / "out" / f).stat().st_size > 1000, f
    assert res.predictions.frames == 2


@pytest.mark.slow
def test_evaluate_config_10_part_with_mser_and_kinematics(tiny_synthetic, tmp_path):
    """The proposed pipeline: MSER on the depth, a 10-part RGB-D model, elbows/knees from IK."""
    from dpm4d_torch.data.cad60 import CAD60Dataset
    from dpm4d_torch.model.skeleton import load_skeleton

    ds = CAD60Dataset(tiny_synthetic, subjects=[4])
    gt = torch.stack([ds.skeleton(i)["joints_2d"] for i in range(len(ds))])
    est = OracleEstimator(load_skeleton("dpm10"), gt, torch.zeros(2, dtype=torch.float64), uses_depth=True)
    cfg = _eval_cfg(tiny_synthetic, batch_size=1, max_frames=1, qualitative_frames=1)
    cfg.segmentation.test = True
    res = R.evaluate_config(cfg, tmp_path / "out", estimator=est, name="ours", label="Ours")
    m = res.metrics
    assert m["model"]["segmentation_test"] and m["model"]["lifting"].startswith("depth + DH")
    p = res.predictions
    elbows_knees = [4, 6, 8, 10]
    # the model has no elbow/knee parts; kinematics put them in the image near the truth
    assert torch.isfinite(p.candidates[0][0, elbows_knees]).all()
    assert m["error_px"]["elbow"] is not None and m["error_px"]["elbow"] < 40.0
    assert m["error_px"]["head"] == pytest.approx(0.0, abs=1e-3)  # detected parts are exact
    assert m["error_3d_mm"]["mean"] is not None
    # the depth the detector saw was segmented: background readings removed
    depth_seen = p.keep[0]["depth"]
    assert (depth_seen == 0).float().mean() > (ds[0]["depth"] == 0).float().mean()


def test_evaluate_config_sets_the_occluded_floor(tiny_synthetic, tmp_path):
    """eval.occluded_* reach an RGB-D estimator (parts named by their CAD-60 joints); a joint list
    that maps to no part of the model is refused, named."""
    from dpm4d_torch.model.dpm import build_estimator

    est = build_estimator("dpm10", features="hog_rgbd")
    cfg = _eval_cfg(tiny_synthetic, batch_size=1, max_frames=1, pictures=False, occluded_floor=0.9,
                    occluded_margin=200.0, occluded_joints=["LEFT_FOOT"])
    cfg.segmentation.test = True
    R.evaluate_config(cfg, tmp_path / "out", estimator=est, name="ours", label="Ours")
    assert (est.occluded_floor, est.occluded_margin, est.occluded_parts) == (0.9, 200.0, ("left_foot",))
    off = build_estimator("dpm10", features="hog_rgbd")
    R.evaluate_config(_eval_cfg(tiny_synthetic, batch_size=1, max_frames=1, pictures=False), tmp_path / "off",
                      estimator=off, name="ours", label="Ours")
    assert off.occluded_floor == 0.0  # not given: off
    cfg = _eval_cfg(tiny_synthetic, batch_size=1, max_frames=1, pictures=False, occluded_floor=0.9,
                    occluded_joints=["LEFT_KNEE"])
    with pytest.raises(ValueError, match="eval.occluded_joints: no part of skeleton 'dpm10' maps to"):
        R.evaluate_config(cfg, tmp_path / "bad", estimator=build_estimator("dpm10", features="hog_rgbd"),
                          name="ours", label="Ours")


def test_load_estimator_published_mat_and_checkpoint(pose_release, tmp_path):
    """A published .mat becomes an RGB estimator on the parse26 tree; a model.pt round-trips."""
    from dpm4d_torch.model import build_estimator, save_checkpoint

    est, sk, info = R.load_estimator("shared:refdata/pose-release/v1.4/PARSE_model.mat")
    assert sk.name == "parse26" and not est.uses_depth and info["kind"] == "pose-release .mat"
    assert est.mixture.num_parts == 26
    # PARSE parts give every CAD-60 joint but the torso (no torso part in the PARSE tree)
    assert sk.joint_available["cad60"].tolist() == [True, True, False] + [True] * 12
    built = build_estimator("dpm10", features="hog_rgbd")
    save_checkpoint(tmp_path / "model.pt", built)
    est2, sk2, info2 = R.load_estimator(tmp_path / "model.pt")
    assert sk2.name == "dpm10" and est2.uses_depth and info2["kind"] == "model.pt"
    with pytest.raises(ValueError, match="checkpoint"):
        R.load_estimator(tmp_path / "missing.pt")


def test_polisphere_fits_draws_what_is_in_3d():
    """The polisphere picture keeps a frame whose leg is partial (hidden foot): the spheres of
    the missing joint are left out, the rest drawn; a frame without its torso is dropped."""
    from dpm4d_torch.benchmarks.kinematics import synthetic_scene
    from dpm4d_torch.data.cad60 import JOINT_NAMES

    sc = synthetic_scene(2, seed=2)
    rgb = torch.full((3, sc.camera.height, sc.camera.width), 128.0, dtype=torch.float64)
    full = {"pred_3d": sc.joints_3d[0], "rgb": rgb, "frame": 0}
    part = sc.joints_3d[0].clone()
    part[JOINT_NAMES.index("LEFT_FOOT")] = float("nan")
    partial = {"pred_3d": part, "rgb": rgb, "frame": 1}
    no_torso = sc.joints_3d[1].clone()
    no_torso[JOINT_NAMES.index("LEFT_HIP")] = float("nan")
    img, frames = R.polisphere_fits([full, partial, {"pred_3d": no_torso, "rgb": rgb, "frame": 2}], sc.camera)
    assert frames == [0, 1] and img.shape == (2, 3, sc.camera.height, sc.camera.width)
    drawn = (img != 128.0).any(1)  # (2, H, W) pixels the overlay changed
    assert int(drawn[1].sum()) < int(drawn[0].sum())  # the shin and foot spheres are missing
    assert int(drawn[1].sum()) > 0.8 * int(drawn[0].sum())  # the rest of the body is there


class _DevicePipeline(GTPipeline):
    """GTPipeline that records the device of the frames it is given and answers there."""

    def __call__(self, rgb, depth):
        self.devices = getattr(self, "devices", []) + [rgb.device]
        return super().__call__(rgb, depth).to(rgb.device)


def test_evaluate_on_a_device(device):
    items = [_item(24, 32, seed=s) for s in range(3)]
    gt = torch.stack([it["joints_2d"] for it in items]).double()
    off = torch.full_like(gt, 2.0)
    batches = [R.collate_frames(items[:2]), R.collate_frames(items[2:])]
    want = R.evaluate(GTPipeline(gt, off, torch.arange(3.0)), batches, dtype=torch.float64)
    pipe = _DevicePipeline(gt.to(device), off.to(device), torch.arange(3.0, device=device))
    got = R.evaluate(pipe, batches, dtype=torch.float64, device=device)
    assert [d.type for d in pipe.devices] == [device.type] * 2
    assert got.pred_2d.device.type == "cpu" and got.scores.device.type == "cpu"
    torch.testing.assert_close(got.pred_2d, want.pred_2d, rtol=0, atol=0)
    torch.testing.assert_close(got.scores, want.scores, rtol=0, atol=0)


def test_evaluate_config_device(tiny_synthetic, tmp_path, device):
    from dpm4d_torch.data.cad60 import CAD60Dataset
    from dpm4d_torch.model.skeleton import load_skeleton

    ds = CAD60Dataset(tiny_synthetic, subjects=[4])
    gt = torch.stack([ds.skeleton(i)["joints_2d"] for i in range(len(ds))])

    def run(out, **over):
        est = OracleEstimator(load_skeleton("parse26"), gt, torch.tensor([3.0, 4.0], dtype=torch.float64),
                              uses_depth=False)
        cfg = _eval_cfg(tiny_synthetic, pictures=False, **over)
        return R.evaluate_config(cfg, tmp_path / out, estimator=est, name="dpm", label="DPM").metrics

    want, got = run("default"), run("dev", device=str(device))
    assert got["config"]["eval"]["device"] == str(device)
    for key in ("pck@0.1", "apk@0.1", "error_px"):
        assert got[key] == want[key], key


@pytest.mark.parametrize("value, message", [("gpu", "eval.device: expected cpu, auto, cuda or cuda:N, got 'gpu'"),
                                            ("cuda:9", "eval.device: cuda:9 was asked for, but")])
def test_evaluate_config_refuses_a_bad_device_first(tiny_synthetic, tmp_path, value, message):
    class Untouchable:
        skeleton = None

        def detect(self, *a):
            pytest.fail("detection ran")

    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        R.evaluate_config(_eval_cfg(tiny_synthetic, device=value), tmp_path / "out", estimator=Untouchable(), name="x")
    assert not (tmp_path / "out").exists()
