"""The size band of the training people (train.part_size) and the detector's size gate."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.data.cad60 import CAD60Dataset
from dpm4d_torch.inference.part_size import detection_part_size_mm
from dpm4d_torch.model.checkpoint import load_checkpoint, save_checkpoint
from dpm4d_torch.model.dpm import build_estimator
from dpm4d_torch.model.skeleton import load_skeleton
from dpm4d_torch.training.part_size import fit_part_size_range, label_part_size_mm
from dpm4d_torch.training.run import run
from dpm4d_torch.training.run.refit_offsets import main as refit

try:
    from .scenes import Z_WALL, write_scenes
    from .test_run import tiny_cfg
except ImportError:  # run as a script
    from scenes import Z_WALL, write_scenes
    from test_run import tiny_cfg

DTYPES = [torch.float32, torch.float64]


def _frames(root, subjects=(1,), depth=None):
    ds = CAD60Dataset(root, subjects=list(subjects))
    out = []
    for i in range(len(ds)):
        it = ds[i]
        d = it["depth"].double() if depth is None else torch.full_like(it["depth"].double(), depth)
        out.append({"depth": d, "joints": it["joints_2d"].double(), "visible": it["visible"].bool(),
                    "labelled": torch.ones(15, dtype=torch.bool), "dataset": ds})
    return out


@pytest.mark.parametrize("dtype", DTYPES)
def test_label_size_is_the_extent_fraction_at_the_body_depth(tmp_path, dtype):
    """On a flat depth map the size is box_fraction x the larger side of the labelled joints'
    box x that depth / fy, every labelled joint counted (also those beyond the frame)."""
    write_scenes(tmp_path, frames_per_subject=2, subjects=1, seed=1)
    sk = load_skeleton("dpm10")
    for f in _frames(tmp_path, depth=2500.0):
        f["depth"] = f["depth"].to(dtype)
        fy = f["dataset"].camera.rgb.fy
        j = f["joints"]
        side = 0.2 * float(torch.maximum(j[:, 0].max() - j[:, 0].min(), j[:, 1].max() - j[:, 1].min()))
        assert label_part_size_mm(f, sk, 0.2, fy) == pytest.approx(side * 2500.0 / fy, rel=1e-12)
        # a joint moved beyond the frame widens the person; one the labels lack does not
        far = {**f, "joints": j.clone()}
        far["joints"][13, 1] += 400.0
        assert label_part_size_mm(far, sk, 0.2, fy) > label_part_size_mm(f, sk, 0.2, fy)
        unl = {**far, "labelled": torch.arange(15) != 13, "visible": f["visible"] & (torch.arange(15) != 13)}
        assert label_part_size_mm(unl, sk, 0.2, fy) <= label_part_size_mm(far, sk, 0.2, fy)
        # no reading under any visible part: no size
        assert math.isnan(label_part_size_mm({**f, "depth": torch.zeros_like(f["depth"])}, sk, 0.2, fy))


def test_band_is_the_training_extremes_widened(tmp_path):
    write_scenes(tmp_path, frames_per_subject=4, subjects=1, seed=2)
    sk = load_skeleton("dpm10")
    frames = _frames(tmp_path)
    sizes = [label_part_size_mm(f, sk, 0.2, f["dataset"].camera.rgb.fy) for f in frames]
    band, st = fit_part_size_range(frames, sk, 0.2, margin=1.1)
    assert st == {"frames": 4, "of": 4, "min": min(sizes), "max": max(sizes)}
    assert band == pytest.approx((min(sizes) / 1.1, max(sizes) * 1.1), rel=1e-12)

    class NoCamera:  # an RGB photo set: skipped
        camera = None

    none, st = fit_part_size_range([{**f, "dataset": NoCamera()} for f in frames], sk, 0.2)
    assert none is None and st == {"frames": 0, "of": 4}
    with pytest.raises(ValueError, match="margin"):
        fit_part_size_range(frames, sk, 0.2, margin=0.9)


def test_training_measures_the_band_and_the_reference_does_not(stick_model, tmp_path):
    root, out = stick_model
    est, extra = load_checkpoint(out / "model.pt")
    lo, hi = est.part_size_range
    assert extra["part_size"]["frames"] == 6 and extra["part_size"]["of"] == 6
    step = 2 ** (1 / 5)  # one pyramid level either side of the training people's extremes
    assert lo == pytest.approx(extra["part_size"]["min"] / step) and hi == pytest.approx(extra["part_size"]["max"] * step)
    sk = load_skeleton("dpm10")
    sizes = [label_part_size_mm(f, sk, 0.2, f["dataset"].camera.rgb.fy) for f in _frames(root)]
    assert extra["part_size"]["min"] == pytest.approx(min(sizes)) and extra["part_size"]["max"] == pytest.approx(max(sizes))
    cfg = tiny_cfg(root, tmp_path / "ref", rounds=1, part_size=False)
    run(cfg)
    est_ref, extra_ref = load_checkpoint(tmp_path / "ref" / "model.pt")
    assert est_ref.part_size_range is None and "part_size" not in extra_ref
    a, b = est.mixture.state_dict(), est_ref.mixture.state_dict()  # measured after the last round
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(est.centre_offsets, est_ref.centre_offsets)


def _segmented(depth):
    return torch.where(depth < Z_WALL, depth, torch.zeros_like(depth))


@pytest.mark.parametrize("dtype", DTYPES)
def test_gate_keeps_only_poses_of_the_bands_size(stick_model, dtype):
    """With the focal length every pose returned has a size in the band (the detector's own
    poses, nothing moved, their order kept); without it, or with no pose in the band, detection
    is as before. The wall is cut from the depth, as MSER segmentation does in the pipeline (a
    part centre beside the stick figure then has no reading, not the wall's)."""
    root, out = stick_model
    est, _ = load_checkpoint(out / "model.pt")
    est = est.to(dtype)
    ds = CAD60Dataset(root, subjects=[2])
    fy = ds.camera.rgb.fy
    moved = 0
    for i in range(len(ds)):
        it = ds[i]
        rgb, depth = it["rgb"][None].to(dtype), _segmented(it["depth"][None].to(dtype))
        est.part_size_range = None
        plain = est.detect(rgb, depth, thresh=-3.0, focal=fy)[0]
        sizes = detection_part_size_mm(torch.stack([d.boxes for d in plain]), depth[0, 0], fy)
        known = (~sizes.isnan()).nonzero().flatten().tolist()
        assert len(known) >= 2, f"frame {i}: the test needs poses of two sizes"
        # a band around the size of the best pose of another size than the top one's
        top = float(sizes[known[0]])
        other = next((k for k in known if abs(float(sizes[k]) - top) > 0.2 * top), None)
        if other is None:
            continue
        s = float(sizes[other])
        est.part_size_range = (s / 1.05, s * 1.05)
        assert [d.score for d in est.detect(rgb, depth, thresh=-3.0)[0]] == [d.score for d in plain]  # no focal
        gated = est.detect(rgb, depth, thresh=-3.0, focal=fy)[0]
        g = detection_part_size_mm(torch.stack([d.boxes for d in gated]), depth[0, 0], fy)
        assert bool((((g >= s / 1.05) & (g <= s * 1.05)) | g.isnan()).all())
        assert gated[0].score < plain[0].score  # the top pose, of another size, is gone
        assert any(torch.equal(d.boxes, plain[other].boxes) for d in gated) or gated[0].score >= plain[other].score
        moved += 1
        est.part_size_range = (1.0, 2.0)  # nobody is 1-2 mm: all poses, as without the band
        assert [d.score for d in est.detect(rgb, depth, thresh=-3.0, focal=fy)[0]] == [d.score for d in plain]
    assert moved >= 2
    with pytest.raises(ValueError, match="focal"):
        est.detect(rgb, depth, focal=-1.0)


def test_band_round_trips_through_the_checkpoint(tmp_path):
    est = build_estimator("dpm10", num_types=2, features="hog_rgbd")
    save_checkpoint(tmp_path / "none.pt", est)
    assert load_checkpoint(tmp_path / "none.pt")[0].part_size_range is None
    est.part_size_range = (150.0, 360.5)
    save_checkpoint(tmp_path / "m.pt", est)
    assert load_checkpoint(tmp_path / "m.pt")[0].part_size_range == (150.0, 360.5)
    blob = torch.load(tmp_path / "m.pt", weights_only=True)
    del blob["estimator"]["part_size_range"]  # a checkpoint written before the band existed
    torch.save(blob, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt")[0].part_size_range is None
    with pytest.raises(ValueError, match="part_size_range"):
        est.part_size_range = (300.0, 100.0)


def test_refit_command_adds_the_band(stick_model, tmp_path, capsys):
    root, out = stick_model
    est0, _ = load_checkpoint(out / "model.pt")
    assert refit([str(out / "model.pt"), "--out", str(tmp_path / "same.pt"), "--part-size"]) == 0
    assert "part size band" in capsys.readouterr().out
    est, extra = load_checkpoint(tmp_path / "same.pt")
    assert est.part_size_range == pytest.approx(est0.part_size_range, rel=1e-12)
    assert extra["part_size"]["from"] == str(out / "model.pt")
    assert refit([str(out / "model.pt"), "--out", str(tmp_path / "plain.pt")]) == 0  # without: kept as it was
    assert load_checkpoint(tmp_path / "plain.pt")[0].part_size_range == est0.part_size_range
