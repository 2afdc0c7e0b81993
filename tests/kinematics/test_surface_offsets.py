"""Surface offsets fitted to lifted joints (kinematics.surface_offsets): the functional core."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.kinematics.body import load_body
from dpm4d_torch.kinematics.surface_offsets import fit_surface_offsets, fitted_body_config
from dpm4d_torch.io import load_yaml
from dpm4d_torch.paths import config_dir

NAMES = ["HEAD", "NECK", "LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP", "LEFT_HAND"]


def _case(dtype, n=40, seed=0):
    """Labels in front of the camera and lifted joints moved along their own rays by a known
    amount per joint (so the ray through the lifted point is the label's)."""
    g = torch.Generator().manual_seed(seed)
    gt = torch.stack([torch.rand(n, len(NAMES), generator=g) * 1000 - 500,
                      torch.rand(n, len(NAMES), generator=g) * 800 - 400,
                      torch.rand(n, len(NAMES), generator=g) * 2000 + 2000], -1).to(torch.float64)
    shift = torch.tensor([5.0, -40.0, -30.0, -30.0, 20.0, 20.0, 70.0], dtype=torch.float64)  # true - lifted, mm
    noise = torch.randn(n, len(NAMES), generator=g, dtype=torch.float64)  # +-1 mm: medians stay within it
    ray = gt / gt.norm(dim=-1, keepdim=True)
    pred = gt - (shift + noise)[..., None] * ray
    gt2 = torch.rand(n, len(NAMES), 2, generator=g, dtype=torch.float64) * 200
    pred2 = gt2 + 1.0
    return pred.to(dtype), gt.to(dtype), pred2.to(dtype), gt2.to(dtype), torch.full((n,), 200.0, dtype=dtype), shift


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_recovers_a_known_shift_along_the_rays(dtype):
    pred, gt, pred2, gt2, h, shift = _case(dtype)
    base = {n: 100.0 for n in NAMES}
    # wrong detections (2-D 60 px = 0.3 x the box height off) with absurd depths must not count
    pred2[:10, 2] += 60.0
    pred[:10, 2] *= 2.0
    pred[5, 4] = float("nan")  # a hip not lifted
    new, stats = fit_surface_offsets(pred, gt, pred2, gt2, h, NAMES, base)
    tol = 2.0 if dtype == torch.float32 else 1.0
    assert abs(new["HEAD"] - (100 + shift[0])) < tol and abs(new["NECK"] - (100 + shift[1])) < tol
    assert new["LEFT_SHOULDER"] == new["RIGHT_SHOULDER"] and abs(new["LEFT_SHOULDER"] - 70.0) < tol
    assert new["LEFT_HIP"] == new["RIGHT_HIP"] and abs(new["LEFT_HIP"] - 120.0) < tol
    assert new["LEFT_HAND"] == 100.0  # hands are not fitted (the limb search places them)
    assert stats["LEFT_SHOULDER/RIGHT_SHOULDER"]["count"] == 70 and stats["LEFT_HIP/RIGHT_HIP"]["count"] == 79


def test_few_joints_keep_their_offset_and_none_goes_negative():
    pred, gt, pred2, gt2, h, _ = _case(torch.float64, n=12)
    pred2[3:, 0] = float("nan")  # three heads detected
    new, stats = fit_surface_offsets(pred, gt, pred2, gt2, h, NAMES, {"HEAD": 50.0, "NECK": 10.0}, min_count=5)
    assert new["HEAD"] == 50.0 and stats["HEAD"]["median_mm"] is None and stats["HEAD"]["count"] == 3
    assert new["NECK"] == 0.0 and stats["NECK"]["median_mm"] < -30  # 10 - 40: the joint is not before the surface
    assert new["LEFT_SHOULDER"] == 0.0  # not in the given offsets: from 0, and -30 mm floored


@pytest.mark.parametrize("kw, message", [
    ({"joint_names": NAMES[:3]}, "joint_names: 3 names for 7 joints"),
    ({"min_count": 0}, "min_count"),
    ({"max_error_2d": 0.0}, "max_error_2d"),
])
def test_bad_arguments_are_named(kw, message):
    pred, gt, pred2, gt2, h, _ = _case(torch.float64, n=4)
    args = {"joint_names": NAMES, **kw}
    names = args.pop("joint_names")
    with pytest.raises(ValueError, match=message):
        fit_surface_offsets(pred, gt, pred2, gt2, h, names, {}, **args)
    with pytest.raises(ValueError, match="gt_3d"):
        fit_surface_offsets(pred, gt[:, :3], pred2, gt2, h, NAMES, {})


def test_fitted_body_config_round_trips_through_load_body(tmp_path):
    import yaml

    body = load_body("default")
    src = load_yaml(config_dir() / "body" / "default.yaml")
    offsets = dict(body.surface_offset, NECK=80.0, LEFT_SHOULDER=95.5, RIGHT_SHOULDER=95.5)
    path = tmp_path / "fitted.yaml"
    path.write_text(yaml.safe_dump(fitted_body_config(src, offsets, body.height), sort_keys=False))
    again = load_body(path)
    for k, v in offsets.items():
        assert again.surface_offset[k] == pytest.approx(v, abs=1e-3)
    assert torch.equal(again.bases, body.bases) and torch.equal(again.limb_lengths, body.limb_lengths)
    assert torch.equal(again.limits, body.limits) and again.radii == body.radii and again.height == body.height
