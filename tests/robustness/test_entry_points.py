"""Bad input through the real entry points (train.py, eval.py, python -m dpm4d_torch.detect):
refused before any work with one line naming the key / argument / file, exit status 2, and
nothing written or lost.

The hydra apps run in this process (``runpy`` as ``__main__``, as ``python train.py`` runs
them), one subprocess each checks the exit status and the one-line message as a shell sees
them.
"""

from __future__ import annotations

import os
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dpm4d_torch.paths import REPO_ROOT

HYDRA_OWN = {".hydra", "train.log", "eval.log"}  # what hydra itself writes into hydra.run.dir


def _app(app: str, args: list[str], capsys) -> tuple[int, str]:
    """``python <app> args`` in this process: (exit status, stderr)."""
    argv = sys.argv
    sys.argv = [str(REPO_ROOT / app)] + list(args)
    try:
        runpy.run_path(str(REPO_ROOT / app), run_name="__main__")
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    finally:
        sys.argv = argv
    return code, capsys.readouterr().err


def _written(out: Path) -> set[str]:
    return {p.name for p in out.iterdir()} - HYDRA_OWN if out.exists() else set()


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _one_line(err: str) -> str:
    lines = [l for l in err.strip().splitlines() if l.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# --------------------------------------------------------------------------------------
# train.py / eval.py: every setting checked first


TRAIN_BAD = [
    ("train.thresh_percentile=150", "train.thresh_percentile: expected a finite number >= 0 and <= 100, got 150"),
    ("train.dtype=float16", "train.dtype: expected one of 'float32', 'float64', got 'float16'"),
    ("train.rounds=-1", "train.rounds: expected an integer >= 0, got -1"),
    ("train.num_frames=0", "train.num_frames: expected an integer >= 1 or null, got 0"),
    ("train.device=cuda", "train.device: cuda was asked for, but CUDA is not available here"),
    ("data.train_subjects=[1,40]", "data.train_subjects[1]: subject 40 is not in the generated set (data.generate.subjects: "),
]


@pytest.mark.parametrize("override,message", TRAIN_BAD, ids=[o.split("=")[0] for o, _ in TRAIN_BAD])
def test_train_py_refuses_a_bad_setting_first(override, message, tmp_path, capsys):
    if override == "train.device=cuda" and torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    out, data = tmp_path / "out", tmp_path / "data"
    code, err = _app("train.py", [override, f"hydra.run.dir={out}", f"data.root={data}"], capsys)
    assert code == 2
    assert _one_line(err).startswith(f"error: {message}")
    assert _written(out) == set() and not data.exists()  # no model, no state, no dataset generated


EVAL_BAD = [
    ("eval.report_alpha=0.3", "eval.report_alpha: expected one of eval.alphas [0.1, 0.2], got 0.3"),
    ("eval.alphas=[]", "eval.alphas: expected a non-empty list of fractions in (0, 1]"),
    ("eval.batch_size=0", "eval.batch_size: expected an integer >= 1, got 0"),
    ("eval.thresh=nan", "eval.thresh: expected a finite number or null, got nan"),
    ("eval.part_size=[300,100]", "eval.part_size: expected 0 < low < high (mm), got [300.0, 100.0] (or auto"),
    ("eval.part_size=wide", "eval.part_size: expected [low, high] in mm, got 'wide' (or auto"),
    ("eval.depth_support=2", "eval.depth_support: expected a finite number >= 0 and <= 1"),
    ("eval.parts_on_depth=-0.5", "eval.parts_on_depth: expected a finite number >= 0 and <= 4"),
    ("eval.parts_on_depth_joints=[LEFT_WRIST]", "eval.parts_on_depth_joints: expected null or a non-empty list of CAD-60 joints"),
    ("eval.parts_on_depth_joints=LEFT_HAND", "eval.parts_on_depth_joints: expected null or a non-empty list of CAD-60 joints"),
    ("eval.occluded_floor=1.5", "eval.occluded_floor: expected a finite number >= 0 and <= 1"),
    ("eval.occluded_margin=-10", "eval.occluded_margin: expected a finite number >= 0"),
    ("eval.occluded_joints=[LEFT_ANKLE]", "eval.occluded_joints: expected null or a non-empty list of CAD-60 joints"),
    ("eval.device=gpu", "eval.device: expected cpu, auto, cuda or cuda:N, got 'gpu'"),
    ("eval.device=cuda:3", "eval.device: cuda:3 was asked for, but"),
    ("data.test_subjects=[40]", "data.test_subjects[0]: subject 40 is not in the generated set (data.generate.subjects: "),
]


@pytest.mark.parametrize("override,message", EVAL_BAD, ids=[o for o, _ in EVAL_BAD])
def test_eval_py_refuses_a_bad_setting_first(override, message, tmp_path, capsys):
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"not read: the settings are refused first")
    out, data = tmp_path / "out", tmp_path / "data"
    code, err = _app("eval.py", [override, f"checkpoint={ckpt}", f"hydra.run.dir={out}", f"data.root={data}"], capsys)
    assert code == 2
    assert _one_line(err).startswith(f"error: {message}")
    assert _written(out) == set() and not data.exists()


def _composed(name: str, overrides: list[str]) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from dpm4d_torch.paths import CONFIG_DIR

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return OmegaConf.to_container(compose(config_name=name, overrides=overrides), resolve=True)


def test_more_bad_settings_named(tmp_path):
    """More of what the checks refuse, on one composed config each (the entry points above
    show how a refusal reaches the user)."""
    import copy

    from dpm4d_torch._config_checks import check_eval_config, check_train_config
    from dpm4d_torch._validation import ConfigError

    ckpt = tmp_path / "m.pt"
    ckpt.write_bytes(b"x")
    ev = _composed("eval", [f"data.root={tmp_path / 'd'}", f"checkpoint={ckpt}", f"+out_dir={tmp_path / 'o'}"])
    tr = _composed("train", [f"data.root={tmp_path / 'd'}", f"+out_dir={tmp_path / 'o'}"])
    check_eval_config(ev)
    check_train_config(tr)
    cases = [
        (ev, "eval.thresh", float("inf"), "eval.thresh: expected a finite number or null, got inf"),
        (ev, "eval.alphas", [0.1, 1.5], "eval.alphas[1]: expected a finite number > 0 and <= 1, got 1.5"),
        (ev, "eval.max_frames", 0, "eval.max_frames: expected an integer >= 1 or null, got 0"),
        (ev, "eval.num_workers", -1, "eval.num_workers: expected an integer >= 0, got -1"),
        (ev, "eval.dtype", "half", "eval.dtype: expected one of 'float32', 'float64', got 'half'"),
        (ev, "data.test_subjects", [], "data.test_subjects: expected a non-empty list of subject numbers"),
        (tr, "train.sgd.C", float("nan"), "train.sgd.C: expected a finite number > 0, got nan"),
        (tr, "train.rounds", 2.5, "train.rounds: expected an integer >= 0, got 2.5"),
        (tr, "train.negatives.select", "hard", "train.negatives.select: expected one of 'hardest', 'spread', 'mixed'"),
        (tr, "train.positives.occluders.copies", 1.5, "train.positives.occluders.copies: expected a finite number >= 0"),
        (tr, "train.positives.size_from", "all", "train.positives.size_from: expected one of 'visible', 'placed', 'auto', got 'all'"),
        (tr, "train.positives.beyond_frame", "black", "train.positives.beyond_frame: expected one of 'zeros', 'padding', 'blank', got 'black'"),
        (tr, "train.part_size", "yes", "train.part_size: expected true or false"),
        (ev, "eval.part_size", [0, 1], "eval.part_size: expected 0 < low < high (mm), got [0.0, 1.0] (or auto"),
        (tr, "model.num_types", 0, "model.num_types: expected an integer >= 1, got 0"),
        (tr, "train.init_from", str(tmp_path / "none.mat"), f"train.init_from: no such file: {tmp_path / 'none.mat'}"),
        (tr, "data.generate.frames", 0, "data.generate.frames: expected an integer >= 1, got 0"),
    ]
    for base, key, value, msg in cases:
        cfg = copy.deepcopy(base)
        *head, leaf = key.split(".")
        node = cfg
        for k in head:
            node = node[k]
        node[leaf] = value
        with pytest.raises(ConfigError) as e:
            (check_eval_config if base is ev else check_train_config)(cfg)
        assert str(e.value).startswith(msg), (key, str(e.value))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]  # checking wrote nothing


def test_eval_py_missing_checkpoint_and_unwritable_output(tmp_path, capsys):
    code, err = _app("eval.py", [f"checkpoint={tmp_path / 'none.pt'}", f"hydra.run.dir={tmp_path / 'o'}",
                                 f"data.root={tmp_path / 'd'}"], capsys)
    assert code == 2 and _one_line(err) == f"error: checkpoint: no such file: {tmp_path / 'none.pt'}"
    f = tmp_path / "file"
    f.write_text("mine")
    from dpm4d_torch._config_checks import check_eval_config
    from dpm4d_torch._validation import ConfigError

    with pytest.raises(ConfigError, match=r"out_dir \(hydra.run.dir\): .*file is a file, not a folder"):
        check_eval_config({"out_dir": str(f), "eval": {}})
    assert f.read_text() == "mine"


def _unwritable(tmp_path: Path) -> Path:
    """A folder this process cannot write into (root writes through mode bits: sysfs then)."""
    if os.geteuid() == 0:
        if not Path("/sys").is_dir():
            pytest.skip("running as root without /sys: no unwritable folder to test with")
        return Path("/sys")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ro


def test_train_py_unwritable_output_folder(tmp_path, capsys):
    out = _unwritable(tmp_path) / "dpm4d-out"
    from dpm4d_torch._config_checks import check_train_config
    from dpm4d_torch._validation import ConfigError
    from hydra import compose, initialize_config_dir

    from dpm4d_torch.paths import CONFIG_DIR

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[f"data.root={tmp_path / 'd'}", f"+out_dir={out}"])
    with pytest.raises(ConfigError, match=rf"out_dir \(hydra.run.dir\): cannot write to {out}: its parent .* is not writable"):
        check_train_config(cfg)
    assert not out.exists()


def test_subprocesses_exit_2_with_one_line(tmp_path):
    """As a shell sees them: exit status 2 and one line on stderr, no traceback."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), OMP_NUM_THREADS="1")
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    for app, args, msg in (("train.py", ["train.rounds=-1"], "error: train.rounds: expected an integer >= 0, got -1"),
                           ("eval.py", ["eval.report_alpha=0.3", f"checkpoint={ckpt}"],
                            "error: eval.report_alpha: expected one of eval.alphas")):
        out = tmp_path / app
        proc = subprocess.run([sys.executable, str(REPO_ROOT / app), *args, f"hydra.run.dir={out}",
                               f"data.root={tmp_path / 'data'}"], capture_output=True, text=True, cwd=tmp_path, env=env,
                              timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert _one_line(proc.stderr).startswith(msg)
        assert _written(out) == set()


# --------------------------------------------------------------------------------------
# the data folder: a user's files are never deleted


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    from dpm4d_torch.data.synthetic import ensure_dataset

    root = tmp_path_factory.mktemp("gen") / "d"
    ensure_dataset(root, subjects=1, videos=1, frames=1, seed=0, empty_frames=1)
    return root


@pytest.mark.parametrize("app", ["eval.py", "train.py"])
def test_data_root_with_user_files_is_kept(app, generated, tmp_path, capsys):
    """data.root=DIR holding a generated set of other parameters and a file of the user's:
    refused (the folder, what differs, the file named), nothing deleted or regenerated."""
    import shutil

    root = tmp_path / "mydata"
    shutil.copytree(generated, root)
    (root / "data1" / "labels-fixed.txt").write_text("hours of work")
    before = _tree(root)
    ckpt = tmp_path / "model.pt"
    ckpt.write_bytes(b"x")
    args = [f"data.root={root}", f"hydra.run.dir={tmp_path / 'out'}"] + ([f"checkpoint={ckpt}"] if app == "eval.py" else [])
    code, err = _app(app, args, capsys)
    assert code == 2
    line = _one_line(err)
    assert line.startswith(f"error: data.root: {root} holds a synthetic dataset of other parameters (")
    assert "subjects 1 -> 6" in line and "data1/labels-fixed.txt" in line
    assert _tree(root) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["mydata", "model.pt", "out"])  # no staging folder


# --------------------------------------------------------------------------------------
# resume and the output lock


_TRAIN_CFG: dict = {}


def _train_config(out: Path, data: Path, overrides: list[str]) -> dict:
    """The plain config train.py runs with these overrides (as its main builds it); composed
    once, the overrides (dotted key=value) applied to a copy."""
    import copy

    import yaml
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from dpm4d_torch.paths import CONFIG_DIR
    from dpm4d_torch.training.run import features_for_model

    if str(data) not in _TRAIN_CFG:
        over = [f"data.root={data}"]
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            cfg = compose(config_name="train", overrides=over)
        OmegaConf.set_struct(cfg, False)
        cfg.features = features_for_model(cfg, over)
        _TRAIN_CFG[str(data)] = OmegaConf.to_container(cfg, resolve=True)
    cfg = copy.deepcopy(_TRAIN_CFG[str(data)])
    cfg["out_dir"] = str(out)
    for o in overrides:
        key, value = o.split("=", 1)
        *head, leaf = key.split(".")
        node = cfg
        for k in head:
            node = node[k]
        node[leaf] = yaml.safe_load(value)
    return cfg


def test_resume_with_another_config_is_refused(tmp_path, capsys):
    from dpm4d_torch._config_checks import check_resume
    from dpm4d_torch._validation import ConfigError
    from dpm4d_torch.training.run import STATE_FILE

    out, data = tmp_path / "out", tmp_path / "data"
    out.mkdir()
    cfg6 = _train_config(out, data, [])
    state = out / STATE_FILE
    torch.save({"round": 1, "config": cfg6, "world": 1}, state)
    before = state.read_bytes()
    code, err = _app("train.py", ["model.num_types=4", f"hydra.run.dir={out}", f"data.root={data}"], capsys)
    assert code == 2
    line = _one_line(err)
    assert line.startswith(f"error: {state}: the training state was written with another config (model.num_types: 6 -> 4)")
    assert "train.resume=false" in line
    assert state.read_bytes() == before and _written(out) == {STATE_FILE} and not data.exists()
    # settings that do not change the model may differ; more rounds continue, fewer are refused
    check_resume(_train_config(out, data, ["train.progress=false", "train.verbose=false", "train.pictures=false",
                                           "train.rounds=9"]), state)
    with pytest.raises(ConfigError, match=r"train.rounds: 1, but .* is after round 2"):
        check_resume(_train_config(out, data, ["train.rounds=1"]), state)
    check_resume(_train_config(out, data, ["model.num_types=4", "train.resume=false"]), state)  # afresh: allowed
    # several keys named
    with pytest.raises(ConfigError, match=r"model.num_types: 6 -> 4; train.sgd.C: 0.001 -> 0.01"):
        check_resume(_train_config(out, data, ["model.num_types=4", "train.sgd.C=0.01"]), state)


def test_resume_of_a_state_without_its_config(tmp_path):
    """A state written before the config was kept in it: its mixture's parts and types compared."""
    from dpm4d_torch._config_checks import check_resume
    from dpm4d_torch._validation import ConfigError

    state = tmp_path / "train_state.pt"
    torch.save({"round": 0, "mixture": {"filter_index": torch.zeros(10, 6, dtype=torch.int64)}}, state)
    check_resume(_train_config(tmp_path, tmp_path / "d", []), state)
    with pytest.raises(ConfigError, match=r"model.num_types: 6 -> 4"):
        check_resume(_train_config(tmp_path, tmp_path / "d", ["model.num_types=4"]), state)
    state.write_bytes(b"torn")
    with pytest.raises(ConfigError, match="not a readable training state"):
        check_resume(_train_config(tmp_path, tmp_path / "d", []), state)


def test_two_trainings_in_one_folder(tmp_path, capsys):
    from dpm4d_torch.io import output_lock

    out, data = tmp_path / "out", tmp_path / "data"
    out.mkdir()
    with output_lock(out, ".train.lock", "a training"):
        code, err = _app("train.py", [f"hydra.run.dir={out}", f"data.root={data}"], capsys)
    assert code == 2
    assert _one_line(err) == (f"error: {out}: in use by a training of process {os.getpid()} (lock file {out}/.train.lock); "
                              "wait for it to end, or choose another output folder")
    assert _written(out) == set() and not data.exists()


def test_experiment_rows_checked_before_the_first_row(tmp_path, capsys):
    """+experiment=table3: a row's missing model file is found before any row trains or runs."""
    out, missing = tmp_path / "out", tmp_path / "none.mat"
    code, err = _app("eval.py", ["+experiment=table3", f"experiment.rows.0.checkpoint={missing}",
                                 f"data.root={tmp_path / 'd'}", f"hydra.run.dir={out}"], capsys)
    assert code == 2 and _one_line(err) == f"error: experiment.rows.dpm.checkpoint: no such file: {missing}"
    assert _written(out) == set() and not (tmp_path / "d").exists()


def test_new_training_settings_are_checked_before_the_work():
    """The prior, the RGB start and the background strips: a bad value names its key."""
    import copy

    import yaml

    from dpm4d_torch._config_checks import ConfigError, check_train_config
    from dpm4d_torch.paths import CONFIG_DIR

    tc = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    base = {"model": {"skeleton": "dpm10", "num_types": 6, "filter_size": 5, "interval": 5}, "train": tc,
            "features": {"_target_": "dpm4d_torch.features.backbone.HogRGBDBackbone"}, "segmentation": None, "data": {}}
    for key, value, match in [(("sgd", "prior"), "centre", "train.sgd.prior"),
                              (("negatives", "from_positive_frames"), -2, "from_positive_frames"),
                              (("negatives", "from_positive_frames"), "most", "from_positive_frames"),
                              (("negatives", "generated_rooms"), "lots", "generated_rooms"),
                              (("negatives", "clutter"), -1, "train.negatives.clutter"),
                              (("init_rgb_from",), "/no/such/model.mat", "train.init_rgb_from"),
                              (("sgd", "prior_C"), 0.0, "train.sgd.prior_C"),
                              (("sgd", "prior_C"), "small", "train.sgd.prior_C"),
                              (("thresh_at_most_published",), "yes", "train.thresh_at_most_published"),
                              (("negatives", "photos"), "/no/such/folder", "train.negatives.photos"),
                              (("negatives", "photos_max_side"), 4, "train.negatives.photos_max_side")]:
        cfg = copy.deepcopy(base)
        node = cfg["train"]
        for k in key[:-1]:
            node = node[k]
        node[key[-1]] = value
        with pytest.raises(ConfigError, match=match):
            check_train_config(cfg, data=False)
    ok = copy.deepcopy(base)
    ok["train"]["negatives"]["from_positive_frames"] = "all"
    check_train_config(ok, data=False)
