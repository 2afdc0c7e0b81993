"""model.loading.load_estimator: the one model loader of detect, eval, predict."""

from __future__ import annotations

import ast

import pytest
import torch

from dpm4d_torch.model.loading import load_estimator
from dpm4d_torch.paths import REPO_ROOT


def test_checkpoint_round_trip(tmp_path):
    from dpm4d_torch.model import build_estimator, save_checkpoint

    built = build_estimator("dpm10", features="hog_rgbd")
    save_checkpoint(tmp_path / "model.pt", built)
    est, sk, info = load_estimator(tmp_path / "model.pt")
    assert sk.name == "dpm10" and est.uses_depth and info == {"checkpoint": str(tmp_path / "model.pt"),
                                                              "kind": "model.pt", "skeleton": "dpm10"}
    for a, b in zip(built.mixture.state_dict().values(), est.mixture.state_dict().values()):
        assert torch.equal(a, b)
    # the kind is not taken from the name: a checkpoint named .bin still loads
    (tmp_path / "model.bin").write_bytes((tmp_path / "model.pt").read_bytes())
    assert load_estimator(tmp_path / "model.bin")[1].name == "dpm10"


def test_published_mat_by_header(pose_release, tmp_path):
    src = pose_release / "v1.4" / "BUFFY_model.mat"
    est, sk, info = load_estimator(src)
    assert sk.name == "buffy18" and est.mixture.num_parts == 18 and info["kind"] == "pose-release .mat"
    renamed = tmp_path / "buffy.model"  # MATLAB header, another name
    renamed.write_bytes(src.read_bytes())
    est2, sk2, _ = load_estimator(renamed)
    assert sk2.name == "buffy18" and torch.equal(est2.mixture.filters, est.mixture.filters)


def test_errors_name_the_argument(tmp_path):
    with pytest.raises(ValueError, match=r"^MODEL: no such file: .*missing\.pt"):
        load_estimator(tmp_path / "missing.pt", argument="MODEL")
    bad = tmp_path / "m.mat"
    bad.write_bytes(b"xx")
    with pytest.raises(ValueError, match="m.mat"):
        load_estimator(bad)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt"):
        load_estimator(junk)


def test_one_definition_used_by_every_entry_point():
    """No module defines a load_estimator of its own; the entry points import this one."""
    defs = []
    for f in sorted((REPO_ROOT / "dpm4d_torch").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == "load_estimator":
                defs.append(f.relative_to(REPO_ROOT).as_posix())
    assert defs == ["dpm4d_torch/model/loading.py"]
    import dpm4d_torch.detect as D
    import dpm4d_torch.evaluation.run as R

    assert D.load_estimator is R.load_estimator is load_estimator
