"""predictions.jsonl of an evaluation and the metrics recomputed from it (evaluation.score)."""

from __future__ import annotations

import json

import pytest
import torch

from dpm4d_torch.evaluation import predictions as P
from dpm4d_torch.evaluation import run as R
from dpm4d_torch.evaluation import score as S
from dpm4d_torch.model.skeleton import load_joint_set, load_skeleton

from .test_run import OracleEstimator, _eval_cfg

NAMES = list(load_joint_set("cad60").names)


@pytest.fixture(scope="module")
def tiny_synthetic(tmp_path_factory):
    from dpm4d_torch.data.synthetic import ensure_dataset

    root = tmp_path_factory.mktemp("syn")
    ensure_dataset(root, subjects=4, videos=1, frames=3, seed=0, empty_frames=0)
    return root


class GappyEstimator(OracleEstimator):
    """The oracle, but frames listed in ``empty`` get no detection and the others a second,
    lower-scoring detection far from the person (APK ranks both)."""

    def __init__(self, *a, empty=(), **kw):
        super().__init__(*a, **kw)
        self.empty = set(empty)

    def detect(self, rgb, depth, thresh):
        n0 = self.n
        out = super().detect(rgb, depth, thresh)
        for b, frame in enumerate(out):
            if n0 + b in self.empty:
                frame.clear()
            else:
                d = frame[0]
                far = d.joints + 40.0
                frame.append(type(d)(0.25, torch.cat([far - 8, far + 8], 1), far, d.types, 0))
        return out


def _strict_load(line):
    def bad(c):
        raise AssertionError(f"non-standard JSON constant {c}")

    return json.loads(line, parse_constant=bad)


def _evaluate(root, tmp_path, skeleton, *, dtype="float32", segmentation=False, empty=(), **ev):
    from dpm4d_torch.data.cad60 import CAD60Dataset

    ds = CAD60Dataset(root, subjects=[4])
    gt = torch.stack([ds.skeleton(i)["joints_2d"] for i in range(len(ds))])
    est = GappyEstimator(load_skeleton(skeleton), gt, torch.tensor([3.0, 4.0], dtype=torch.float64),
                         uses_depth=skeleton == "dpm10", empty=empty)
    cfg = _eval_cfg(root, dtype=dtype, qualitative_frames=1, **ev)
    cfg.segmentation.test = segmentation
    out = tmp_path / "out"
    res = R.evaluate_config(cfg, out, estimator=est)
    return ds, res, out


@pytest.mark.parametrize("skeleton,dtype,segmentation,batch", [
    ("parse26", "float32", False, 2),   # every joint lifted through the depth
    ("parse26", "float64", False, 1),
    ("dpm10", "float32", True, 2),      # MSER, elbows/knees from the DH inverse kinematics
])
def test_score_recomputes_metrics_json(tiny_synthetic, tmp_path, skeleton, dtype, segmentation, batch):
    """The metrics recomputed from predictions.jsonl and the test set equal metrics.json."""
    ds, res, out = _evaluate(tiny_synthetic, tmp_path, skeleton, dtype=dtype, segmentation=segmentation,
                             empty=(1,), batch_size=batch, lift_candidates=2)
    pred_file = out / "predictions.jsonl"
    lines = pred_file.read_text().splitlines()
    assert len(lines) == 1 + len(ds) == 4
    header = _strict_load(lines[0])
    assert header["format"] == P.FORMAT and header["joints"] == NAMES and header["frames"] == len(ds)
    recs = [_strict_load(x) for x in lines[1:]]
    assert [r["index"] for r in recs] == list(range(len(ds)))
    for r, fr in zip(recs, ds.frames):
        assert (r["id"]["subject"], r["id"]["video"], r["id"]["frame"]) == (fr.subject, fr.video, fr.frame)
        assert (tiny_synthetic / r["id"]["rgb_file"]).is_file() and (tiny_synthetic / r["id"]["depth_file"]).is_file()
    # frame 1 has no detection; the others two, best first
    assert recs[1]["score"] is None and recs[1]["detections"] == [] and recs[1]["box"] is None
    assert recs[1]["reasons"] == ["no detection"] * 15 and not any(recs[1]["visible"])
    for k in (0, 2):
        r = recs[k]
        assert [d["score"] for d in r["detections"]] == [1.0, 0.25] and r["score"] == 1.0
        assert r["joints_2d"] == r["detections"][0]["joints_2d"]
        # the box is the union of the part boxes (part points +- 8 px); the hands aside: the
        # lifting's nearest-surface hypothesis (near_window) may move a reported hand off its box
        parts = torch.tensor([p for n, p in zip(NAMES, r["joints_2d"]) if p is not None and not n.endswith("_HAND")])
        assert r["box"][0] <= float(parts[:, 0].min()) - 8 + 1e-3 and r["box"][3] >= float(parts[:, 1].max()) + 8 - 1e-3
        assert r["joints_3d"] is not None and len(r["joints_3d"]) == 15
        for j, (p2, p3, why) in enumerate(zip(r["joints_2d"], r["joints_3d"], r["reasons"])):
            assert (why is None) == (p2 is not None and p3 is not None), (j, why)
            assert r["visible"][j] == (p2 is not None)
    # the recorded poses are the evaluation's
    for k, r in enumerate(recs):
        torch.testing.assert_close(S._tensor(r["joints_2d"], 15, 2, "t"), res.predictions.pred_2d[k], equal_nan=True,
                                   rtol=0, atol=0)
    m_eval = json.loads((out / "metrics.json").read_text())
    assert S.main([str(pred_file), "--out", str(tmp_path / "rescored.json")]) == 0
    m_score = json.loads((tmp_path / "rescored.json").read_text())
    assert m_score == m_eval
    assert m_eval["error_3d_mm"] is not None and m_eval["apk@0.1"]["mean"] is not None
    # naming the data config and root gives the same
    m2 = json.loads(json.dumps(R._json_safe(S.score(pred_file, data="cad60", root=str(tiny_synthetic), subjects=[4]))))
    assert m2 == m_eval


def test_lifting_reasons_and_partial_frames(tiny_synthetic, tmp_path):
    """10-part model: the elbows/knees come from IK, the torso has no part; a limb the lifting
    does not infer carries its reason on its joints."""
    _, res, out = _evaluate(tiny_synthetic, tmp_path, "dpm10", segmentation=True, batch_size=3)
    recs = [_strict_load(x) for x in (out / "predictions.jsonl").read_text().splitlines()[1:]]
    torso = NAMES.index("TORSO")
    for r in recs:
        assert r["reasons"][torso] == "the model has no part for it" and r["joints_2d"][torso] is None
        assert set(r["limbs"]) == set(P.LIMB_JOINTS)
        for limb, why in r["limbs"].items():
            for n in P.LIMB_JOINTS[limb]:
                j = NAMES.index(n)
                given = r["joints_2d"][j] is not None and r["joints_3d"][j] is not None
                if not why.startswith("ok"):
                    assert given or r["reasons"][j] == f"{limb}: {why}"


def test_joint_reasons_cases():
    nan = float("nan")
    j2 = torch.zeros(15, 2)
    j3 = torch.ones(15, 3)
    j2[NAMES.index("TORSO")] = nan
    j2[NAMES.index("LEFT_ELBOW")] = nan
    j3[NAMES.index("LEFT_ELBOW")] = nan
    j3[NAMES.index("HEAD")] = nan
    avail = torch.ones(15, dtype=torch.bool)
    avail[NAMES.index("TORSO")] = False
    why = P.joint_reasons(j2, j3, NAMES, detected=True, available=avail,
                          limb_reasons=["not inferred: LEFT_HAND outside the image", "ok", "ok", "ok"])
    assert why[NAMES.index("TORSO")] == "the model has no part for it"
    assert why[NAMES.index("LEFT_ELBOW")] == "left_arm: not inferred: LEFT_HAND outside the image"
    assert why[NAMES.index("HEAD")] == "no valid depth around it"
    assert why[NAMES.index("LEFT_SHOULDER")] is None  # given, though its limb is not inferred
    assert sum(w is None for w in why) == 12
    assert P.joint_reasons(j2, None, NAMES, detected=True)[NAMES.index("HEAD")] is None  # not lifted: 2-D counts
    assert P.joint_reasons(j2, j3, NAMES, detected=False) == ["no detection"] * 15


def test_score_refuses_another_test_set_and_existing_output(tiny_synthetic, tmp_path, capsys):
    _, _, out = _evaluate(tiny_synthetic, tmp_path, "parse26", batch_size=3)
    pred_file = out / "predictions.jsonl"
    # the header's data, but the records' ids changed: refused naming the line
    lines = pred_file.read_text().splitlines()
    rec = json.loads(lines[2])
    rec["id"]["video"] = "9999999999"
    lines[2] = json.dumps(rec)
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"line 3: frame 1 .* video"):
        S.score(bad)
    existing = tmp_path / "exists.json"
    existing.write_text("mine")
    assert S.main([str(pred_file), "--out", str(existing)]) == 2
    assert existing.read_text() == "mine" and "exists" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no data config 'nope'"):
        S.score(pred_file, data="nope")
    with pytest.raises(ValueError, match="no such predictions file"):
        S.score(tmp_path / "missing.jsonl")
    (tmp_path / "nan.jsonl").write_text(lines[0] + "\n" + lines[1].replace("1.0", "NaN", 1) + "\n")
    with pytest.raises(ValueError, match="line 2: not strict JSON"):
        P.read_predictions(tmp_path / "nan.jsonl")
    # stdout without --out
    assert S.main([str(pred_file)]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads((out / "metrics.json").read_text())


def test_write_new_file_never_replaces(tmp_path):
    from dpm4d_torch.io import atomic_write_text

    p = tmp_path / "a.jsonl"
    P.write_predictions(p, P.make_header(NAMES, model={}), [], overwrite=False)
    assert json.loads(p.read_text())["format"] == P.FORMAT
    with pytest.raises(FileExistsError):
        P.write_predictions(p, P.make_header(NAMES, model={"x": 1}), [], overwrite=False)
    assert json.loads(p.read_text())["model"] == {}
    assert sorted(f.name for f in tmp_path.iterdir()) == ["a.jsonl"]  # no temp file left
    ref = atomic_write_text(tmp_path / "ref.txt", "x")
    assert (p.stat().st_mode & 0o777) == (ref.stat().st_mode & 0o777)  # the project's atomic writes' mode


@pytest.mark.parametrize("module", ["dpm4d_torch.evaluation.score", "dpm4d_torch.evaluation.realphotos",
                                    "dpm4d_torch.evaluation.surface_offsets"])
def test_command_modules_run_without_runpy_warning(module):
    """``python -m`` of the evaluation's command modules: the package does not import them
    first (runpy would warn on every call that the module was already imported)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", module, "--help"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "RuntimeWarning" not in out.stderr and out.stdout.startswith(f"usage: python -m {module}")


def test_surface_offsets_fitted_to_predictions_bring_the_torso_closer(tiny_synthetic, tmp_path, capsys):
    """python -m dpm4d_torch.evaluation.surface_offsets on an evaluation's predictions (true 2-D
    joints, the 10-part model's lifting): the body it writes, evaluated again, lifts the torso's
    joints nearer their labels along the rays; --out is never overwritten."""
    from dpm4d_torch.data.cad60 import CAD60Dataset
    from dpm4d_torch.evaluation import surface_offsets as SO

    def torso_residual(out):
        header, records = P.read_predictions(out / "predictions.jsonl")
        pr = S.predictions_from_records(header, records, CAD60Dataset(tiny_synthetic, subjects=[4]))
        idx = [NAMES.index(n) for n in ("NECK", "LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP")]
        ray = pr.pred_3d / pr.pred_3d.norm(dim=-1, keepdim=True)
        r = ((pr.gt_3d - pr.pred_3d) * ray).sum(-1)[:, idx]
        return float(r[torch.isfinite(r)].abs().mean())

    ds = CAD60Dataset(tiny_synthetic, subjects=[4])
    gt = torch.stack([ds.skeleton(i)["joints_2d"] for i in range(len(ds))])
    runs = []
    for body in ("default", None):
        est = OracleEstimator(load_skeleton("dpm10"), gt, torch.tensor([3.0, 4.0], dtype=torch.float64), uses_depth=True)
        cfg = _eval_cfg(tiny_synthetic, qualitative_frames=1, pictures=False)
        cfg.kinematics.body = body if body is not None else str(tmp_path / "fitted.yaml")
        out = tmp_path / f"out_{len(runs)}"
        R.evaluate_config(cfg, out, estimator=est)
        runs.append(out)
        if body is not None:
            argv = [str(out / "predictions.jsonl"), "--out", str(tmp_path / "fitted.yaml"), "--min-count", "2"]
            assert SO.main(argv) == 0
            said = capsys.readouterr().out
            assert "NECK:" in said and "LEFT_SHOULDER/RIGHT_SHOULDER:" in said and "wrote" in said
            assert SO.main(argv) == 2 and "exists (never overwritten)" in capsys.readouterr().err
    before, after = torso_residual(runs[0]), torso_residual(runs[1])
    assert after < before, (before, after)
    assert SO.main([str(runs[0] / "predictions.jsonl"), "--out", str(tmp_path / "no" / "b.yaml")]) == 2
    assert "--out: no such folder" in capsys.readouterr().err
    for bad, said in ((["--min-count", "0"], "--min-count: expected an integer >= 1"),
                      (["--max-error-2d", "0"], "--max-error-2d: expected a positive number")):
        assert SO.main([str(tmp_path / "missing.jsonl"), "--out", str(tmp_path / "c.yaml")] + bad) == 2
        assert said in capsys.readouterr().err  # before the predictions are read
