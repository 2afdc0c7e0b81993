"""Tests of training.structured: the wrong-pose constraints' hinge, settings and their training."""

import json

import pytest
import torch

from dpm4d_torch.training.structured import PoseConstraints, StructuredSettings, pair_hinge

try:
    from .scenes import write_scenes
    from .test_run import held_out_errors, tiny_cfg
except ImportError:  # run as a script
    from scenes import write_scenes
    from test_run import held_out_errors, tiny_cfg

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_pair_hinge_is_one_slack_per_positive(dtype):
    # scores: positives at rows 0, 1; wrong poses at rows 2..5 (rows 2, 3, 4 of positive 0, row 5 of 1)
    s = torch.tensor([3.0, 1.0, 2.5, 1.0, 2.9, -4.0], dtype=dtype, requires_grad=True)
    owner = torch.tensor([0, 0, 0, 1])
    rows = torch.tensor([2, 3, 4, 5])
    loss = torch.tensor([1.0, 1.0, 2.0, 1.0], dtype=dtype)
    h = pair_hinge(owner, rows, loss, weight=0.5)(s)
    # positive 0: worst of 1-3+2.5=0.5, 1-3+1=-1, 2-3+2.9=1.9 -> 1.9; positive 1: 1-1-4 < 0 -> 0
    assert float(h.detach()) == pytest.approx(0.5 * 1.9)
    h.backward()
    assert s.grad.tolist() == pytest.approx([-0.5, 0.0, 0.0, 0.0, 0.5, 0.0])
    empty = pair_hinge(torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=dtype), 1.0)
    assert float(empty(s).detach()) == 0.0


def test_settings_are_checked():
    assert not StructuredSettings.from_config(None).active
    s = StructuredSettings.from_config({"weight": 2, "parts": ["left_hand"], "max_loss": None})
    assert s.active and s.parts == ("left_hand",) and s.max_loss is None
    for bad, key in [({"wieght": 1}, "unknown"), ({"weight": -1}, "weight"), ({"loss": "l2"}, "loss"),
                     ({"wrong_iou": 1.5}, "wrong_iou")]:
        with pytest.raises(ValueError, match=key):
            StructuredSettings.from_config(bad)
    from dpm4d_torch.model.skeleton import load_skeleton

    sk = load_skeleton("dpm10")
    assert PoseConstraints(s).part_indices(sk) == [sk.index("left_hand"), 0]  # the root constraint is on by default
    assert PoseConstraints(StructuredSettings(weight=1, root=False)).part_indices(sk) == list(range(1, 10))
    assert PoseConstraints(StructuredSettings(weight=1, root=True)).part_indices(sk) == list(range(1, 10)) + [0]
    assert PoseConstraints(StructuredSettings(weight=1, loss="hamming")).part_indices(sk) is None
    with pytest.raises(ValueError, match="root"):
        PoseConstraints(StructuredSettings(weight=1, parts=("head",))).part_indices(sk)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("stick_structured")
    write_scenes(root, frames_per_subject=6, subjects=2, seed=0)
    return root


def _structured(root, out, rounds=2):
    cfg = tiny_cfg(root, out, rounds=rounds)
    cfg.train.structured.weight = 1.0
    return cfg


def test_structured_training_mines_constraints_finds_the_person_and_resumes(scenes, tmp_path):
    from dpm4d_torch.training.run import run

    out = tmp_path / "a"
    run(_structured(scenes, out))
    log = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]
    assert all(r["structured_violated"] > 0 for r in log), [r["structured_violated"] for r in log]
    assert log[1]["structured_cache"] >= log[0]["structured_cache"] > 0  # kept across rounds
    assert all(0 < r["structured_hinge"] <= r["objective"] for r in log)
    # every constraint has its part off the label: a positive's wrong poses, not its right one
    assert all(r["structured_wrong_parts"] >= 1 for r in log)
    errs = held_out_errors(out / "model.pt", scenes)
    assert sum(errs) / len(errs) < 0.2, errs
    # killed after round 0 and resumed: the constraint cache comes back and the model is the same
    out_b = tmp_path / "b"
    run(_structured(scenes, out_b, rounds=1))
    run(_structured(scenes, out_b, rounds=2))
    a = torch.load(out / "model.pt", weights_only=True)["mixture"]["state"]
    b = torch.load(out_b / "model.pt", weights_only=True)["mixture"]["state"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    log_b = [json.loads(l) for l in (out_b / "log.jsonl").read_text().splitlines()]
    assert log_b[1]["structured_cache"] == log[1]["structured_cache"]
    assert log_b[1]["structured_hinge"] == log[1]["structured_hinge"]


def test_structured_is_off_with_the_dual_solver_and_says_so(scenes, tmp_path, caplog):
    import logging

    from dpm4d_torch.training.run import run

    cfg = _structured(scenes, tmp_path / "d", rounds=1)
    cfg.train.sgd.solver = "dual"
    cfg.train.verbose = True
    with caplog.at_level(logging.INFO, logger="dpm4d_torch.training.run"):  # the trainer's messages are logged
        run(cfg)
    assert "train.structured: off with sgd.solver='dual'" in caplog.text
    log = [json.loads(l) for l in (tmp_path / "d" / "log.jsonl").read_text().splitlines()]
    assert log[0]["structured"] is False and log[0]["structured_violated"] == 0
