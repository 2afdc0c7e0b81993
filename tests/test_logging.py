"""Library messages go through logging: hydra's OUT/train.log and OUT/eval.log hold a run's
messages, train.verbose picks their level; train.py -> eval.py -> evaluation.score end to end."""

from __future__ import annotations

import ast
import json
import logging
import os
import subprocess
import sys

import pytest

from dpm4d_torch.paths import REPO_ROOT

from tests.training.scenes import write_scenes
from tests.training.test_run import tiny_cfg

TINY_TRAIN = [
    "model.num_types=2", "model.filter_size=5", "model.interval=5", "features=hog_rgbd", "features.sbin=4",
    "data=cad60", "data.mix_with=[]", "data.train_subjects=[1]", "data.test_subjects=[2]", "segmentation.train=false",
    "train.rounds=1", "train.progress=false", "train.positives.angles=[]", "train.positives.crop_boxes=6",
    "train.positives.batch=12", "train.clusters.restarts=5", "train.negatives.min_size=28",
    "train.negatives.random_windows=300", "train.negatives.per_round=3", "train.negatives.max_per_image=100",
    "train.negatives.cache_size=500", "train.negatives.from_positive_frames=6", "train.stage1.steps=60",
    "train.stage1.lr=0.02", "train.sgd.steps=30", "train.sgd.pos_batch=8", "train.sgd.neg_batch=16",
]


@pytest.fixture(scope="module")
def stick(tmp_path_factory):
    root = tmp_path_factory.mktemp("stick")
    write_scenes(root, frames_per_subject=6, subjects=2, seed=0)
    return root


def _run(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_train_then_eval_logs_and_scores(stick, tmp_path):
    out = tmp_path / "train"
    p = _run([str(REPO_ROOT / "train.py"), *TINY_TRAIN, f"data.root={stick}", f"hydra.run.dir={out}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    log = (out / "train.log").read_text()
    lines = [l for l in log.splitlines() if "[dpm4d_torch.training.run][INFO] - [train" in l]
    assert len(lines) >= 4 and any("positives" in l for l in lines) and any("done: thresh" in l for l in lines)
    # the console gets the same messages as plain lines (what train.py printed before)
    console = [l for l in p.stdout.splitlines() if l.startswith("[train ")]
    assert [c for c in console] == [l.split("] - ", 1)[1] for l in lines]
    assert (out / "model.pt").is_file()

    ev = tmp_path / "eval"
    p = _run([str(REPO_ROOT / "eval.py"), "data=cad60", f"data.root={stick}", "data.test_subjects=[2]",
              f"checkpoint={out / 'model.pt'}", "eval.num_workers=0", "eval.max_frames=3", "eval.progress=false",
              "eval.pictures=false", "segmentation.test=false", f"hydra.run.dir={ev}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "model: 3 frames" in p.stdout and f"metrics.json and report.md in {ev}" in p.stdout
    elog = (ev / "eval.log").read_text()
    assert "[dpm4d_torch.evaluation.run][INFO] - evaluating model" in elog and "predictions.jsonl in" in elog
    # the metrics recomputed from eval.py's predictions.jsonl alone and the test set
    p = _run(["-m", "dpm4d_torch.evaluation.score", str(ev / "predictions.jsonl"), "--out", str(tmp_path / "m.json")],
             tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert json.loads((tmp_path / "m.json").read_text()) == json.loads((ev / "metrics.json").read_text())


@pytest.mark.parametrize("verbose,level", [(True, logging.INFO), (False, logging.DEBUG)])
def test_verbose_is_the_messages_level(stick, tmp_path, caplog, verbose, level):
    from dpm4d_torch.training.run import run

    cfg = tiny_cfg(stick, tmp_path / "out", rounds=0, verbose=verbose)
    with caplog.at_level(logging.DEBUG, logger="dpm4d_torch"):
        run(cfg)
    mine = [r for r in caplog.records if r.name == "dpm4d_torch.training.run"]
    assert len(mine) >= 3 and {r.levelno for r in mine} == {level}
    assert any("positives" in r.getMessage() for r in mine)


LIBRARY = ["dpm4d_torch/training/run/__init__.py", "dpm4d_torch/evaluation/run/__init__.py", "dpm4d_torch/data/synthetic/__init__.py"]
#: the modules split out of the LIBRARY modules: no print() outside a main() either
PACKAGES = ["dpm4d_torch/training/run", "dpm4d_torch/evaluation/run", "dpm4d_torch/data/synthetic"]


@pytest.mark.parametrize("path", LIBRARY)
def test_library_code_does_not_print(path):
    """print() only in a command line's main(); messages through the module's logger."""
    tree = ast.parse((REPO_ROOT / path).read_text())
    src = (REPO_ROOT / path).read_text()
    assert "logger = logging.getLogger(__name__)" in src
    mains = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "main"]
    allowed = {id(x) for m in mains for x in ast.walk(m)}
    prints = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "print"
              and id(n) not in allowed]
    assert not prints, f"{path}: print() at lines {prints}"
    assert "info=print" not in src


@pytest.mark.parametrize("path", sorted(str(p.relative_to(REPO_ROOT)) for d in PACKAGES for p in (REPO_ROOT / d).glob("*.py")))
def test_package_modules_do_not_print(path):
    """The modules of a split LIBRARY package: print() only in a main(), any logger the package's."""
    src = (REPO_ROOT / path).read_text()
    tree = ast.parse(src)
    mains = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == "main"]
    allowed = {id(x) for m in mains for x in ast.walk(m)}
    prints = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == "print"
              and id(n) not in allowed]
    assert not prints, f"{path}: print() at lines {prints}"
    assert "info=print" not in src
    loggers = [l.strip() for l in src.splitlines() if l.startswith("logger = ")]
    assert all(l.startswith(("logger = logging.getLogger(__name__)", "logger = logging.getLogger(__package__)"))
               for l in loggers), loggers
