"""eval.py and the experiment configs: hydra composition, every _target_, a subprocess run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dpm4d_torch import experiments as E
from dpm4d_torch.evaluation import run as R
from dpm4d_torch.paths import CONFIG_DIR, REPO_ROOT

EXPERIMENTS = sorted(p.stem for p in (CONFIG_DIR / "experiment").glob("*.yaml"))


def _composer(name, overrides):
    return compose(config_name=name, overrides=list(overrides))


def _targets(node, path=""):
    """Every (path, node) with a _target_ in a plain config tree."""
    out = []
    if isinstance(node, dict):
        if "_target_" in node:
            out.append((path, node))
        for k, v in node.items():
            out.extend(_targets(v, f"{path}.{k}" if path else str(k)))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.extend(_targets(v, f"{path}[{i}]"))
    return out


@pytest.fixture(scope="module")
def tiny_cad60(tmp_path_factory):
    """One CAD-60-format frame for subject 4, written by the data domain's writer."""
    from dpm4d_torch.data.cad60 import CAD60Writer

    root = tmp_path_factory.mktemp("cad60")
    j = torch.zeros(15, 3)
    j[:, 0] = torch.linspace(-200, 200, 15)
    j[:, 1] = torch.linspace(-700, 800, 15)
    j[:, 2] = 2500
    w = CAD60Writer(root)
    w.add_frame(4, "0000000001", "still", 1, torch.zeros(240, 320, 3, dtype=torch.uint8).numpy(),
                torch.full((240, 320), 2500, dtype=torch.int32).numpy().astype("uint16"), j.numpy(), None,
                torch.ones(15).numpy())
    w.close()
    return root


def test_experiments_exist():
    assert {"table1", "table2", "table3", "timing"} <= set(EXPERIMENTS)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiment_composes_and_instantiates(experiment, tiny_cad60):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cli = [f"+experiment={experiment}", "eval.num_workers=0"]
        cfg = compose(config_name="eval", overrides=cli)
        exp = cfg.experiment
        assert exp.name == experiment and len(exp.rows) >= 2
        if experiment == "crossdomain":  # the project's own benchmark: nothing of the paper's to compare
            assert exp.paper is None
        paper = OmegaConf.to_container(exp.paper) if exp.paper is not None else None
        if paper is None:
            pass
        elif experiment != "timing":
            assert set(paper["rows"]) == {str(r.name) for r in exp.rows}
            for table in paper["rows"].values():
                for kp in ("APK", "PCK", "error"):
                    assert list(table[kp]) == list(R.PAPER_COLUMNS)
        else:
            assert paper["seconds_per_frame"] == {"dpm": 9.21, "ours": 7.26}
        OmegaConf.set_struct(cfg, False)
        cfg.out_dir = "unused"
        for row in exp.rows:
            eval_cfg, train_cfg = E.row_configs(cfg, row, _composer, cli)
            assert eval_cfg.eval.num_workers == 0 and "experiment" not in eval_cfg
            assert (train_cfg is None) == (row.get("checkpoint") is not None)
            if train_cfg is not None:
                # the training config sees the same data, model and features as the evaluation
                # (the data too, unless the row tests on another: test: [data=...])
                test_data = any(str(o).startswith("data=") for o in (row.get("test") or []))
                for g in ("model", "features") + (() if test_data else ("data",)):
                    assert OmegaConf.to_container(train_cfg[g], resolve=True) == OmegaConf.to_container(eval_cfg[g], resolve=True)
                if test_data:
                    assert train_cfg.data.root != eval_cfg.data.root
                assert train_cfg.segmentation.train == eval_cfg.segmentation.train
            else:
                assert str(row.checkpoint).endswith(".mat")
            plain = OmegaConf.to_container(eval_cfg, resolve=True)
            for path, node in _targets(plain):
                if path == "data.dataset":
                    obj = R.instantiate(node, root=str(tiny_cad60), subjects=[4])
                    assert len(obj) == 1
                elif path == "model":
                    obj = R.instantiate(node, backbone=R.instantiate(plain["features"]))
                    assert obj.skeleton.name == node["skeleton"]
                else:
                    obj = R.instantiate(node)
                assert obj is not None, path


@pytest.mark.slow
def test_eval_py_subprocess(small_cad60, tmp_path):
    """python eval.py data=cad60 ... checkpoint=model.pt writes metrics.json and report.md."""
    from dpm4d_torch.evaluation.report import parse_paper_table
    from dpm4d_torch.model import build_estimator, save_checkpoint

    est = build_estimator("dpm10", features="hog_rgbd")
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        est.mixture.filters.copy_(torch.randn(est.mixture.filters.shape, generator=g, dtype=est.mixture.filters.dtype) * 0.05)
    ckpt = tmp_path / "model.pt"
    save_checkpoint(ckpt, est, {"note": "untrained, random templates (smoke test)"})
    out = tmp_path / "out"
    cmd = [sys.executable, str(REPO_ROOT / "eval.py"), "data=cad60", f"data.root={small_cad60}", "data.test_subjects=[4]",
           f"checkpoint={ckpt}", f"hydra.run.dir={out}", "eval.num_workers=0", "eval.progress=false",
           "eval.lift_candidates=1", "eval.max_frames=1", "eval.qualitative_frames=1"]
    proc = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    for key in ("pck@0.1", "pck@0.2", "apk@0.1", "apk@0.2", "error_px", "error_3d_mm"):
        assert set(m[key]) == {"head", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "mean", "mean_all"}, key
        for v in m[key].values():
            assert v is None or (0.0 <= v and (not key.startswith(("pck", "apk")) or v <= 100.0))
    assert m["frames"] == 1 and m["seconds_per_frame"] > 0
    assert m["model"]["skeleton"] == "dpm10" and m["model"]["checkpoint"] == str(ckpt)
    assert m["config"]["data"]["root"] == str(small_cad60)
    tables, _ = parse_paper_table((out / "report.md").read_text())
    (label,) = tables
    for kp, key in (("APK", "apk@0.1"), ("PCK", "pck@0.1"), ("error", "error_px")):
        for c in R.PAPER_COLUMNS:
            v = m[key][c]
            assert (tables[label][kp][c] is None) == (v is None)
            if v is not None:
                assert tables[label][kp][c] == pytest.approx(v, abs=0.006)
    assert (out / "qualitative.png").is_file() and (out / "pr_curves.png").is_file()


@pytest.mark.slow
def test_experiment_run_reuses_models_by_hash(small_cad60, tmp_path):
    """+experiment=table2 end to end: models found under their config hash are reused (not
    trained), both rows evaluated, the paper-layout table and the comparison written."""
    from dpm4d_torch.evaluation.report import parse_paper_table
    from dpm4d_torch.model import build_estimator, save_checkpoint

    out = tmp_path / "exp"
    # untrained models: a threshold no root reaches keeps the test about the orchestration
    # (detection itself runs: pyramid, messages; nothing to backtrack)
    cli = ["+experiment=table2", "data=cad60", f"data.root={small_cad60}", "data.test_subjects=[4]",
           "eval.num_workers=0", "eval.max_frames=1", "eval.lift_candidates=1", "eval.qualitative_frames=1",
           "eval.progress=false", "eval.thresh=1e9"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="eval", overrides=cli)
        OmegaConf.set_struct(cfg, False)
        cfg.out_dir = str(out)
        placed = {}
        for row in cfg.experiment.rows:
            _, tcfg = E.row_configs(cfg, row, _composer, cli)
            assert tcfg.data.root == str(small_cad60)
            est = build_estimator(tcfg.model.skeleton, features=tcfg.model.features)
            path = out / "models" / f"{row.name}-{R.config_hash(tcfg)}" / "model.pt"
            path.parent.mkdir(parents=True)
            save_checkpoint(path, est)
            placed[str(row.name)] = path
        summary = E.run(cfg, composer=_composer, overrides=cli)
    assert summary["experiment"] == "table2" and set(summary["rows"]) == {"dpm", "ours"}
    for name, path in placed.items():
        assert summary["rows"][name]["model"]["checkpoint"] == str(path)  # reused, not retrained
        assert (out / name / "metrics.json").is_file() and (out / name / "report.md").is_file()
    assert summary["rows"]["dpm"]["model"]["skeleton"] == "parse26"
    assert summary["rows"]["ours"]["model"]["skeleton"] == "dpm10"
    assert summary["rows"]["ours"]["model"]["segmentation_test"] and not summary["rows"]["dpm"]["model"]["segmentation_test"]
    md = (out / "report.md").read_text()
    tables, _ = parse_paper_table(md)
    assert list(tables) == ["DPM", "Ours"]
    for label, name in (("DPM", "dpm"), ("Ours", "ours")):
        assert tables[label]["PCK"]["mean"] == summary["rows"][name]["pck@0.1"]["mean"] == 0.0  # no detection
        assert tables[label]["error"]["mean"] is None  # nothing predicted: no error to average
    assert "Measured against the paper" in md and "78.04 /" in md  # the paper's DPM wrist APK
    assert json.loads((out / "metrics.json").read_text())["rows"]["ours"]["frames"] == 1
    assert (out / "bars.png").is_file() and (out / "qualitative.png").is_file()


def test_table1_rows_share_models_across_segmentation_test():
    """Table 1: rows differing only in segmentation.test share a training config (2 models, not 4)."""
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        # the command line wins over the experiment's common part, a row's own choice over both
        cli = ["+experiment=table1", "model=dpm26_rgb", "segmentation.train=true"]
        cfg = compose(config_name="eval", overrides=cli)
        OmegaConf.set_struct(cfg, False)
        cfg.out_dir = "unused"
        pairs = [E.row_configs(cfg, row, _composer, cli) for row in cfg.experiment.rows]
    hashes = [R.config_hash(t) for _, t in pairs]
    assert hashes[0] == hashes[1] != hashes[2] == hashes[3]
    assert [e.segmentation.test for e, _ in pairs] == [False, True, False, True]
    assert [t.segmentation.train for _, t in pairs] == [False, False, True, True]
    assert all(e.model.skeleton == t.model.skeleton == "parse26" for e, t in pairs)
