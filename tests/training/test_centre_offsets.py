"""Centre offsets: the detection's part points moved from the box centres, fitted on labelled frames."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.joints import CAD60_JOINT_NAMES
from dpm4d_torch.model.checkpoint import load_checkpoint, save_checkpoint
from dpm4d_torch.model.dpm import build_estimator
from dpm4d_torch.training.centre_offsets import fit_centre_offsets
from dpm4d_torch.training.run.refit_offsets import main
from dpm4d_torch.training.run import run

try:
    from .test_run import tiny_cfg
except ImportError:  # run as a script
    from test_run import tiny_cfg

DTYPES = [torch.float32, torch.float64]


def _frames(root, subjects=(1, 2)):
    from dpm4d_torch.data.cad60 import CAD60Dataset

    ds = CAD60Dataset(root, subjects=list(subjects))
    return [{"rgb": it["rgb"], "depth": it["depth"].float(), "joints": it["joints_2d"].double(),
             "labelled": torch.ones(len(CAD60_JOINT_NAMES), dtype=torch.bool)} for it in (ds[i] for i in range(len(ds)))]


@pytest.mark.parametrize("dtype", DTYPES)
def test_part_points_move_by_the_offsets_in_box_sides(dtype):
    est = build_estimator("dpm10", num_types=2, features="hog").to(dtype)
    boxes = torch.tensor([[10.0, 20.0, 29.0, 39.0]] * 10, dtype=torch.float64)  # side 20
    boxes[3] += 5
    types = torch.tensor([0, 1] * 5)
    centres = est.part_points(boxes, types)
    assert torch.equal(centres[0], torch.tensor([19.5, 29.5], dtype=torch.float64))
    off = torch.zeros(10, 2, 2, dtype=torch.float64)
    off[3, 1] = torch.tensor([0.25, -0.5])  # part 3 type 1: +5 px right, -10 px up
    off[4, 1] = torch.tensor([1.0, 1.0])    # type 1 of part 4: not the type detected
    est.centre_offsets = off
    moved = est.part_points(boxes, types)
    assert torch.equal(moved[3], centres[3] + torch.tensor([5.0, -10.0], dtype=torch.float64))
    assert torch.equal(torch.cat([moved[:3], moved[4:]]), torch.cat([centres[:3], centres[4:]]))
    with pytest.raises(ValueError, match="centre_offsets"):
        est.centre_offsets = torch.zeros(10, 3, 2)
    with pytest.raises(ValueError, match="centre_offsets: expected finite values"):
        est.centre_offsets = torch.full((10, 2, 2), float("nan"))


def test_offsets_round_trip_through_the_checkpoint(tmp_path):
    est = build_estimator("dpm10", num_types=2, features="hog_rgbd")
    save_checkpoint(tmp_path / "none.pt", est)
    assert load_checkpoint(tmp_path / "none.pt")[0].centre_offsets is None
    est.centre_offsets = torch.randn(10, 2, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    save_checkpoint(tmp_path / "m.pt", est)
    assert torch.equal(load_checkpoint(tmp_path / "m.pt")[0].centre_offsets, est.centre_offsets)
    blob = torch.load(tmp_path / "m.pt", weights_only=True)
    del blob["estimator"]["centre_offsets"]  # a checkpoint written before the offsets existed
    torch.save(blob, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt")[0].centre_offsets is None


def test_fit_recovers_a_known_shift(stick_model):
    """Labels put at the detected box centres plus a known shift (in box sides) are fitted
    back to that shift for every part and type that was detected."""
    root, out = stick_model
    est, _ = load_checkpoint(out / "model.pt")
    est.centre_offsets = None
    sk = est.skeleton
    w = sk.from_joints["cad60"]  # (P, J): dpm10's parts are single joints
    assert torch.equal(w.amax(1), torch.ones(10, dtype=w.dtype))
    cols = w.argmax(1)
    shift = torch.tensor([0.3, -0.2], dtype=torch.float64)
    frames = []
    for f in _frames(root):
        d = est.detect(f["rgb"][None].float(), f["depth"][None])[0]
        if not d:
            continue
        top = d[0]
        side = (top.boxes[:, 2] - top.boxes[:, 0] + 1).double()[:, None]
        j = f["joints"].clone()
        j[cols] = top.joints.double() + shift * side
        frames.append({**f, "joints": j})
    assert len(frames) >= 8
    off, stats = fit_centre_offsets(est, frames, min_count=1, match_iou=0.3)
    assert stats["frames"] == len(frames) and stats["of"] == len(frames)
    seen = stats["counts"] > 0
    assert int(seen.sum()) >= 10  # every part, at least one type
    # inside the image every shifted label counts; the fit is the shift (box sides) exactly
    torch.testing.assert_close(off[seen], shift.expand(int(seen.sum()), 2), atol=1e-9, rtol=0)
    assert est.centre_offsets is None  # the estimator's own offsets are left as they were
    # round trip: detection with the fitted offsets puts every part on its crafted label
    est.centre_offsets = off
    for f in frames[:3]:
        top = est.detect(f["rgb"][None].float(), f["depth"][None])[0][0]
        torch.testing.assert_close(top.joints, f["joints"][cols], atol=1e-4, rtol=0)
    est.centre_offsets = None
    # unseen types take their part's median; with too few detections a part stays at zero
    off_hi, _ = fit_centre_offsets(est, frames, min_count=10 ** 6)
    assert torch.equal(off_hi, torch.zeros_like(off_hi))


def test_training_fits_them_and_the_reference_does_not(stick_model, tmp_path):
    root, out = stick_model
    est, extra = load_checkpoint(out / "model.pt")
    assert est.centre_offsets is not None and extra["centre_offsets"]["frames"] > 0
    assert extra["centre_offsets"]["of"] == 6
    cfg = tiny_cfg(root, tmp_path / "ref", rounds=1, centre_offsets=False)
    run(cfg)
    est_ref, extra_ref = load_checkpoint(tmp_path / "ref" / "model.pt")
    assert est_ref.centre_offsets is None and "centre_offsets" not in extra_ref
    # the same model otherwise: the offsets are fitted after the last round
    a, b = est.mixture.state_dict(), est_ref.mixture.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_refit_command_writes_a_new_checkpoint_only(stick_model, tmp_path, capsys):
    root, out = stick_model
    # by default on the checkpoint's own training frames: the offsets training fitted
    same = tmp_path / "same.pt"
    assert main([str(out / "model.pt"), "--out", str(same)]) == 0
    assert torch.equal(load_checkpoint(same)[0].centre_offsets, load_checkpoint(out / "model.pt")[0].centre_offsets)
    new = tmp_path / "refit.pt"
    assert main([str(out / "model.pt"), "--out", str(new), "--subjects", "2"]) == 0
    est, extra = load_checkpoint(new)
    assert est.centre_offsets is not None and extra["centre_offsets"]["of"] == 6
    before = new.read_bytes()
    assert main([str(out / "model.pt"), "--out", str(new)]) == 2
    assert "--out: " in capsys.readouterr().err and new.read_bytes() == before
    assert main([str(out / "model.pt"), "--out", str(tmp_path / "x.pt"), "--min-count", "0"]) == 2
    assert "--min-count: expected an integer >= 1, got 0" in capsys.readouterr().err
