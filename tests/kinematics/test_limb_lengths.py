"""Tests of dpm4d_torch.kinematics.limb_lengths.LimbLengthEstimator."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.kinematics.body import load_body
from dpm4d_torch.kinematics.limb_lengths import LimbLengthEstimator

DTYPES = [torch.float32, torch.float64]


def _video(body, frames, seed, dtype, straight_every=0, bend_min=0.0):
    g = torch.Generator().manual_seed(seed)
    q = body.sample_q(frames, g)
    q[:, 0:2, 2] = q[:, 0:2, 2].clamp_min(bend_min)
    q[:, 2:4, 2] = q[:, 2:4, 2].clamp_max(-bend_min)
    if straight_every:
        q[::straight_every, :, 2] = 0.0
    root = torch.eye(4, dtype=torch.float64).repeat(frames, 1, 1)
    root[:, 2, 3] = 3000.0
    return body.pose(root, q, swivel=body.sample_swivel(frames, g)).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_recovers_lengths_of_a_taller_subject(dtype):
    default = load_body("default")
    subject = load_body("default", height=1900.0)
    est = LimbLengthEstimator(default, min_frames=5)
    J = _video(subject, 200, 0, dtype, straight_every=10)
    est.update(J[:100])
    est.update(J[100:])
    got = est.lengths()
    assert got.shape == (4, 2) and got.dtype == torch.float64
    tol = 1e-3 if dtype == torch.float64 else 0.05
    torch.testing.assert_close(got, subject.limb_lengths, atol=tol, rtol=0)
    assert est.count() == (400, 400)


@pytest.mark.parametrize("dtype", DTYPES)
def test_bent_limbs_fall_back_on_torso_proportions(dtype):
    default = load_body("default")
    subject = load_body("default", height=1600.0)
    est = LimbLengthEstimator(default, min_frames=5)
    est.update(_video(subject, 60, 1, dtype, bend_min=1.0))  # elbows/knees always bent >= 1 rad
    # observed base-end distances are all shorter than the limb: the torso prior (same
    # proportions) gives the subject's lengths
    tol = 1e-3 if dtype == torch.float64 else 0.05
    torch.testing.assert_close(est.lengths(), subject.limb_lengths, atol=tol, rtol=0)


def test_nan_frames_window_and_reset():
    body = load_body("default")
    est = LimbLengthEstimator(body, window=50, min_frames=5)
    assert torch.equal(est.lengths(), body.limb_lengths)  # nothing seen: the body's own lengths
    J = _video(body, 30, 2, torch.float64, straight_every=3)
    J[::2, 11] = float("nan")  # LEFT_HAND missing in half the frames
    est.update(J)
    assert est.count() == (45, 60)
    big = load_body("default", height=2000.0)
    for _ in range(4):
        est.update(_video(big, 30, 3, torch.float64, straight_every=3))
    # the window forgot the first subject
    torch.testing.assert_close(est.lengths(), big.limb_lengths, atol=1e-3, rtol=0)
    est.reset()
    assert est.count() == (0, 0)
    with pytest.raises(ValueError, match="quantile"):
        LimbLengthEstimator(body, quantile=1.5)
    with pytest.raises(ValueError, match="joints_3d"):
        est.update(torch.zeros(2, 14, 3))
