"""What the package writes: modes that keep the umask, strict JSON, generated datasets that
never take a user's files with them, one run per output folder."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from dpm4d_torch._validation import ConfigError
from dpm4d_torch.data import synthetic as sy
from dpm4d_torch.io import OutputLocked, atomic_write_json, dumps_json, output_lock
from dpm4d_torch.paths import REPO_ROOT

SMALL = dict(subjects=1, videos=1, frames=1, seed=0, empty_frames=1)


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


# --------------------------------------------------------------------------------------
# modes


_UMASK_SCRIPT = r"""
import json, os, stat, sys
from pathlib import Path
import torch
out = Path(sys.argv[1])
from dpm4d_torch.io import atomic_write_json, atomic_write_png, make_temp_dir
from dpm4d_torch.model.checkpoint import save_checkpoint
from dpm4d_torch.model.dpm import build_estimator
from dpm4d_torch.data.synthetic import ensure_dataset
from dpm4d_torch.evaluation.report import write_report
import numpy as np
atomic_write_json(out / "a.json", {"x": 1})
atomic_write_png(out / "b.png", np.zeros((4, 4), np.uint8))
save_checkpoint(out / "model.pt", build_estimator("dpm10", features="hog_rgbd"))
ensure_dataset(out / "data", subjects=1, videos=1, frames=1, seed=0, empty_frames=1)
write_report(out / "report", {"m": {"PCK": {"mean": 1.0}}}, metrics={"x": float("nan")})
modes = {p.relative_to(out).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in out.rglob("*")}
print(json.dumps({k: oct(v) for k, v in modes.items()}))
"""


def test_outputs_keep_the_umask(tmp_path):
    """umask 027: every file 0640 and folder 0750 (mkstemp / mkdtemp alone give 0600 / 0700),
    model.pt, JSON, PNG, a generated dataset and a staged report folder alike."""
    code = f"import os; os.umask(0o027)\n{_UMASK_SCRIPT}"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    modes = {k: int(v, 8) for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items()}
    assert {"a.json", "b.png", "model.pt", "data", "data/synthetic.json", "report", "report/report.md"} <= set(modes)
    for rel, m in modes.items():
        want = 0o750 if (tmp_path / rel).is_dir() else 0o640
        assert m == want, (rel, oct(m))


def test_atomic_files_in_process_follow_the_umask(tmp_path):
    from dpm4d_torch.io import file_mode, make_temp_dir

    mask = os.umask(0o022)
    os.umask(mask)
    atomic_write_json(tmp_path / "x.json", {"a": 1})
    assert _mode(tmp_path / "x.json") == 0o666 & ~mask == file_mode()
    assert _mode(make_temp_dir(".t", tmp_path)) == 0o777 & ~mask


# --------------------------------------------------------------------------------------
# JSON


def test_json_writes_null_for_missing_numbers(tmp_path):
    import numpy as np
    import torch

    from dpm4d_torch.evaluation.run import write_json

    data = {"nan": float("nan"), "inf": float("inf"), "ninf": -1 * float("inf"), "np": np.float32("nan"),
            "t": torch.tensor([1.0, float("nan")]), "ok": 1.5, "nested": [{"v": float("nan")}]}
    want = {"nan": None, "inf": None, "ninf": None, "np": None, "t": [1.0, None], "ok": 1.5, "nested": [{"v": None}]}
    for path, write in ((tmp_path / "a.json", atomic_write_json), (tmp_path / "b.json", write_json)):
        write(path, data)
        text = path.read_text()
        assert "NaN" not in text and "Infinity" not in text
        assert json.loads(text) == want
    assert json.loads(dumps_json(data)) == want
    with pytest.raises(TypeError):
        dumps_json({"x": object()})  # not JSON: refused, not written half


# --------------------------------------------------------------------------------------
# generated datasets


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A generated dataset of SMALL, copied fresh into each test."""
    root = tmp_path_factory.mktemp("gen") / "d"
    sy.ensure_dataset(root, **SMALL)
    return root


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_generated_dataset_of_other_parameters_is_replaced_only_when_alone(made, tmp_path):
    root = _copy(made, tmp_path / "d")
    man = json.loads((root / sy.MANIFEST).read_text())
    assert man["generator"] == "dpm4d_torch.data.synthetic"
    assert man["files"] == {k: len(v) for k, v in _tree(root).items() if k != sy.MANIFEST}
    # a user's file in it: refused, naming the folder, what differs and the file; nothing touched
    (root / "data1" / "notes.txt").write_text("mine")
    before = _tree(root)
    with pytest.raises(ConfigError, match=r"d holds a synthetic dataset of other parameters \(frames 1 -> 2\).*"
                                          r"data1/notes\.txt"):
        sy.ensure_dataset(root, **dict(SMALL, frames=2))
    assert _tree(root) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # no staging folder left
    # the same parameters: used as is (the extra file does not matter then)
    assert sy.ensure_dataset(root, **SMALL) == root and _tree(root) == before
    # alone again: replaced
    (root / "data1" / "notes.txt").unlink()
    sy.ensure_dataset(root, **dict(SMALL, frames=2))
    assert json.loads((root / sy.MANIFEST).read_text())["params"]["frames"] == 2
    assert len(list(root.glob("data1/*/RGB_*.png"))) == 2


def test_edited_generated_file_and_empty_folder_are_the_users(made, tmp_path):
    root = _copy(made, tmp_path / "d")
    depth = next(root.glob("data1/*/Depth_1.png"))
    depth.write_bytes(depth.read_bytes() + b"extra")  # edited by hand: another size
    with pytest.raises(ConfigError, match="Depth_1.png"):
        sy.ensure_dataset(root, **dict(SMALL, seed=1))
    root2 = _copy(made, tmp_path / "e")
    (root2 / "mine").mkdir()
    with pytest.raises(ConfigError, match="mine/"):
        sy.ensure_dataset(root2, **dict(SMALL, seed=1))


@pytest.mark.parametrize("manifest", [b"{not json", b'{"generator": "someone.else", "params": {}}', b"[1, 2]"])
def test_foreign_or_torn_manifest_is_never_replaced(made, tmp_path, manifest):
    root = _copy(made, tmp_path / "d")
    (root / sy.MANIFEST).write_bytes(manifest)
    before = _tree(root)
    with pytest.raises(ConfigError, match="not a manifest of dpm4d_torch.data.synthetic"):
        sy.ensure_dataset(root, **SMALL)
    assert _tree(root) == before


def test_manifest_without_a_file_list_falls_back_to_the_layout(made, tmp_path):
    """A dataset generated before the manifest listed its files: replaced when every file is
    one the generator writes, refused with any other."""
    root = _copy(made, tmp_path / "d")
    man = json.loads((root / sy.MANIFEST).read_text())
    del man["files"]
    (root / sy.MANIFEST).write_text(json.dumps(man))
    (root / "README.txt").write_text("mine")
    with pytest.raises(ConfigError, match="README.txt"):
        sy.ensure_dataset(root, **dict(SMALL, frames=2))
    (root / "README.txt").unlink()
    sy.ensure_dataset(root, **dict(SMALL, frames=2))
    assert json.loads((root / sy.MANIFEST).read_text())["params"]["frames"] == 2


def test_dataset_root_that_is_a_file_or_foreign_folder(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(ConfigError, match="is not a folder"):
        sy.ensure_dataset(f, **SMALL)
    other = tmp_path / "o"
    other.mkdir()
    (other / "a.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not a synthetic dataset"):
        sy.ensure_dataset(other, **SMALL)
    assert (other / "a.txt").read_text() == "mine" and f.read_text() == "x"


# --------------------------------------------------------------------------------------
# one run per output folder


def test_output_lock_refuses_a_live_holder_and_takes_over_a_dead_one(tmp_path):
    with output_lock(tmp_path, ".train.lock", "a training") as lock:
        assert lock.read_text().split()[0] == str(os.getpid())
        with pytest.raises(OutputLocked, match=rf"in use by a training of process {os.getpid()} \(lock file .*\.train\.lock\)"):
            with output_lock(tmp_path, ".train.lock", "a training"):
                pass
        assert isinstance(OutputLocked("x"), ConfigError)
    assert not lock.exists()
    # a killed run's lock file (its pid gone, no flock held): taken over, removed at the end
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    lock.write_text(dead.stdout)
    with output_lock(tmp_path, ".train.lock", "a training"):
        assert lock.read_text().split()[0] == str(os.getpid())
    assert not lock.exists()
