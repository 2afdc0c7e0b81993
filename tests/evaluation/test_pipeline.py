"""Algorithm 1 per batch (evaluation.pipeline) with a fake estimator built from ground truth."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch

from dpm4d_torch.evaluation.pipeline import (
    PosePipeline,
    align_depth,
    estimate_poses,
    is_registered,
    joints_from_detections,
    segment_depth,
)
from dpm4d_torch.model.skeleton import load_skeleton

DTYPES = [torch.float32, torch.float64]


@dataclass
class FakeDetection:
    score: float
    boxes: torch.Tensor
    joints: torch.Tensor
    types: torch.Tensor
    level: int = 0


class FakeEstimator:
    """detect() returns, per frame, the given part points as detections (the test's oracle)."""

    def __init__(self, parts_per_frame, scores_per_frame, uses_depth=True, thresh=-1.0):
        self.parts = parts_per_frame
        self.scores = scores_per_frame
        self.uses_depth = uses_depth
        self.thresh = thresh
        self.calls = []

    def detect(self, rgb, depth, thresh):
        self.calls.append((rgb, depth, thresh))
        out = []
        for parts, scores in zip(self.parts, self.scores):
            frame = []
            for p, s in zip(parts, scores):
                boxes = torch.cat([p - 10, p + 10], dim=1)
                frame.append(FakeDetection(float(s), boxes, p.clone(), torch.zeros(p.shape[0], dtype=torch.long)))
            out.append(frame)
        return out


def _left_half(d):
    """A toy segmenter: the left 16 columns are the foreground."""
    m = torch.zeros_like(d, dtype=torch.bool)
    m[..., :16] = True
    return m


def _gt_joints(B, dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(B, 15, 2, generator=g, dtype=torch.float64) * torch.tensor([300.0, 220.0]) + 10).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
class TestEstimatePoses:
    def test_best_detection_mapped_to_cad60(self, dtype):
        sk = load_skeleton("dpm10")
        B = 3
        gt = _gt_joints(B, dtype)
        parts = sk.part_points(gt, source="cad60")  # (B, 10, 2)
        offset = torch.tensor([2.0, -1.0], dtype=dtype)
        # two detections per frame, the better one given second (the pipeline must sort)
        est = FakeEstimator(
            [torch.stack([parts[b] + 40, parts[b] + offset]) for b in range(B)],
            [[-0.5, 1.5 + b] for b in range(B)],
        )
        rgb = torch.full((B, 3, 240, 320), 128.0, dtype=dtype)
        depth = torch.full((B, 1, 240, 320), 2000.0, dtype=dtype)
        poses = estimate_poses(est, rgb, depth, sk)
        avail = sk.joint_available["cad60"]
        assert poses.joints_2d.shape == (B, 15, 2) and poses.joints_2d.dtype == dtype
        torch.testing.assert_close(poses.joints_2d[:, avail], gt[:, avail] + offset)
        assert torch.isnan(poses.joints_2d[:, ~avail]).all()  # elbows, knees, torso: no part
        torch.testing.assert_close(poses.scores, torch.tensor([1.5, 2.5, 3.5], dtype=torch.float64))
        for b in range(B):
            assert poses.candidates[b].shape == (2, 15, 2)
            assert poses.candidate_scores[b].tolist() == [1.5 + b, -0.5]
            torch.testing.assert_close(poses.candidates[b][1][avail], gt[b][avail] + 40)
        torch.testing.assert_close(poses.parts_2d, parts + offset)
        # the estimator saw the depth (uses_depth) and the model's own threshold
        assert est.calls[0][1] is not None and est.calls[0][2] == -1.0
        assert poses.joints_3d is None  # no lifter

    def test_rgb_model_gets_no_depth_and_empty_frames(self, dtype):
        sk = load_skeleton("parse26")
        gt = _gt_joints(2, dtype)
        parts = sk.part_points(gt, source="cad60")
        est = FakeEstimator([parts[:1], parts[1:1]], [[0.3], []], uses_depth=False)
        rgb = torch.zeros((2, 3, 240, 320), dtype=dtype)
        depth = torch.full((2, 1, 240, 320), 1000.0, dtype=dtype)
        poses = estimate_poses(est, rgb, depth, sk, thresh=-2.0)
        assert est.calls[0][1] is None and est.calls[0][2] == -2.0
        avail = sk.joint_available["cad60"]
        torch.testing.assert_close(poses.joints_2d[0, avail], gt[0, avail])
        assert torch.isnan(poses.joints_2d[1]).all() and poses.scores[1] == -math.inf
        assert poses.candidates[1].shape == (0, 15, 2)

    def test_segmentation_masks_depth_before_detection(self, dtype):
        sk = load_skeleton("dpm10")
        gt = _gt_joints(1, dtype)
        est = FakeEstimator([sk.part_points(gt, source="cad60")], [[1.0]])
        rgb = torch.zeros((1, 3, 24, 32), dtype=dtype)
        depth = torch.arange(24 * 32, dtype=dtype).reshape(1, 1, 24, 32) + 1

        poses = estimate_poses(est, rgb, depth, sk, segmenter=_left_half)
        seen = est.calls[0][1]
        assert (seen[..., 16:] == 0).all() and torch.equal(seen[..., :16], depth[..., :16])
        assert poses.mask is not None and poses.mask[..., :16].all() and not poses.mask[..., 16:].any()

    def test_lifter_fills_top_candidates(self, dtype):
        sk = load_skeleton("dpm10")
        B = 2
        gt = _gt_joints(B, dtype)
        parts = sk.part_points(gt, source="cad60")
        est = FakeEstimator([torch.stack([parts[b], parts[b] + 5, parts[b] + 9]) for b in range(B)], [[3, 2, 1]] * B)
        seen = {}

        def lifter(j2, depth, camera):
            seen["n"] = j2.shape[0]
            seen["camera"] = camera
            filled = torch.nan_to_num(j2, nan=7.0)
            j3 = torch.cat([filled, depth[:, 0, :1, :1].reshape(-1, 1, 1).expand(-1, 15, 1)], dim=-1)
            return j3, filled, {"q": torch.arange(j2.shape[0])}

        from dpm4d_torch.geometry.camera import cad60_rig

        rig = cad60_rig()
        rgb = torch.zeros((B, 3, 240, 320), dtype=dtype)
        depth = torch.full((B, 1, 240, 320), 2500.0, dtype=dtype)
        poses = estimate_poses(est, rgb, depth, sk, rig=rig, lifter=lifter, lift_candidates=2)
        assert seen["n"] == 4 and seen["camera"] is rig.rgb  # 2 frames x 2 best detections
        assert (poses.joints_2d[~torch.isfinite(poses.joints_2d)]).numel() == 0
        assert (poses.candidates[0][:2] == 7.0).any() and torch.isnan(poses.candidates[0][2]).any()
        assert poses.joints_3d.shape == (B, 15, 3)
        assert (poses.joints_3d[..., 2] == 2500.0).all()
        assert [e["q"].item() for e in poses.extras] == [0, 2]  # extras of each frame's best
        assert [c.shape for c in poses.candidates_3d] == [(3, 15, 3)] * 2
        assert (poses.candidates_3d[1][:2, :, 2] == 2500.0).all() and torch.isnan(poses.candidates_3d[1][2]).all()
        torch.testing.assert_close(poses.candidates_3d[0][0], poses.joints_3d[0])

    def test_default_threshold_is_the_models(self, dtype):
        class Mixture:
            thresh = 0.72

        sk = load_skeleton("dpm10")
        est = FakeEstimator([[]], [[]])
        del est.thresh
        est.mixture = Mixture()  # as DPMPoseEstimator: the threshold lives on the mixture
        estimate_poses(est, torch.zeros((1, 3, 8, 8), dtype=dtype), torch.ones((1, 1, 8, 8), dtype=dtype), sk)
        assert est.calls[0][2] == 0.72

    def test_module_equals_function(self, dtype):
        sk = load_skeleton("dpm10")
        gt = _gt_joints(2, dtype)
        parts = sk.part_points(gt, source="cad60")
        est = FakeEstimator([parts[:1], parts[1:]], [[1.0], [2.0]])
        rgb = torch.zeros((2, 3, 20, 20), dtype=dtype)
        depth = torch.ones((2, 1, 20, 20), dtype=dtype)
        a = PosePipeline(est, sk, thresh=0.5)(rgb, depth)
        b = estimate_poses(est, rgb, depth, sk, thresh=0.5)
        torch.testing.assert_close(a.joints_2d, b.joints_2d, equal_nan=True)
        torch.testing.assert_close(a.scores, b.scores)

    def test_errors(self, dtype):
        sk = load_skeleton("dpm10")
        est = FakeEstimator([[]], [[]])
        rgb = torch.zeros((1, 3, 20, 20), dtype=dtype)
        with pytest.raises(ValueError, match="depth"):
            estimate_poses(est, rgb, None, sk)  # an RGB-D estimator needs depth
        with pytest.raises(ValueError, match="depth"):
            estimate_poses(est, rgb, -torch.ones((1, 1, 20, 20), dtype=dtype), sk)
        with pytest.raises(ValueError, match="rgb"):
            estimate_poses(est, torch.zeros((1, 1, 20, 20), dtype=dtype), None, sk)
        with pytest.raises(ValueError, match="registered"):
            align_depth(torch.ones((1, 1, 10, 10), dtype=dtype), None, (20, 20))
        with pytest.raises(ValueError, match="segmenter"):
            segment_depth(torch.ones((1, 1, 4, 4), dtype=dtype), lambda d: torch.ones((1, 1, 2, 2), dtype=torch.bool))


def test_is_registered():
    from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera, cad60_rig

    assert is_registered(None) and is_registered(cad60_rig())
    cam = PinholeCamera(285.0, 285.0, 160.0, 120.0, 320, 240)
    other = PinholeCamera(300.0, 300.0, 160.0, 120.0, 320, 240)
    assert not is_registered(CameraRig(cam, other))
    shifted = ((1.0, 0, 0, 25.0), (0, 1.0, 0, 0), (0, 0, 1.0, 0), (0, 0, 0, 1.0))
    assert not is_registered(CameraRig(cam, cam, shifted))


class SizedFakeEstimator(FakeEstimator):
    """A fake with a size band: its detect() takes the focal length (the size gate's)."""

    part_size_range = (100.0, 400.0)

    def detect(self, rgb, depth, thresh, focal=None):
        self.focal = focal
        return super().detect(rgb, depth, thresh)


@pytest.mark.parametrize("dtype", DTYPES)
def test_pipeline_gives_a_banded_model_the_rgb_cameras_focal_length(dtype):
    """The size gate needs the RGB camera's fy; an affine camera has none, an RGB model never
    gets it, and a model without a band is called as before (three arguments)."""
    from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera, cad60_affine, cad60_rig

    sk = load_skeleton("dpm10")
    parts = sk.part_points(_gt_joints(1, dtype), source="cad60")
    rgb = torch.zeros((1, 3, 240, 320), dtype=dtype)
    depth = torch.full((1, 1, 240, 320), 2000.0, dtype=dtype)
    est = SizedFakeEstimator([parts], [[1.0]])
    estimate_poses(est, rgb, depth, sk, rig=cad60_rig())
    assert est.focal == cad60_rig().rgb.fy
    cam = PinholeCamera(300.0, 310.0, 160.0, 120.0, 320, 240)
    estimate_poses(est, rgb, depth, sk, rig=CameraRig(cam, cam))
    assert est.focal == 310.0
    for rig in (None, CameraRig(cad60_affine(), cad60_affine())):
        estimate_poses(est, rgb, depth, sk, rig=rig)
        assert est.focal is None
    rgb_only = SizedFakeEstimator([parts], [[1.0]], uses_depth=False)
    estimate_poses(rgb_only, rgb, depth, sk, rig=cad60_rig())
    assert rgb_only.focal is None
    plain = FakeEstimator([parts], [[1.0]])  # detect(rgb, depth, thresh) only
    estimate_poses(plain, rgb, depth, sk, rig=cad60_rig())
    assert len(plain.calls) == 1


class OccludingFakeEstimator(FakeEstimator):
    """A fake with the occluded floor on: its detect() takes the raw depth as occluder_depth."""

    occluded_floor = 0.9

    def detect(self, rgb, depth, thresh, occluder_depth=None):
        self.occluder_depth = occluder_depth
        return super().detect(rgb, depth, thresh)


@pytest.mark.parametrize("dtype", DTYPES)
def test_pipeline_gives_the_occluded_floor_the_raw_depth(dtype):
    """With MSER, an estimator with ``occluded_floor`` > 0 sees the depth before segmentation
    (on the RGB grid) beside the segmented one; without MSER, or with the floor off, it is
    called as before."""
    sk = load_skeleton("dpm10")
    parts = sk.part_points(_gt_joints(1, dtype), source="cad60")
    rgb = torch.zeros((1, 3, 24, 32), dtype=dtype)
    depth = torch.arange(24 * 32, dtype=dtype).reshape(1, 1, 24, 32) + 1

    est = OccludingFakeEstimator([parts], [[1.0]])
    estimate_poses(est, rgb, depth, sk, segmenter=_left_half)
    assert torch.equal(est.occluder_depth, depth)
    assert (est.calls[0][1][..., 16:] == 0).all()  # the detector's depth is still the segmented one
    estimate_poses(est, rgb, depth, sk)  # no segmentation: nothing was removed
    assert est.occluder_depth is None
    est.occluded_floor = 0.0
    estimate_poses(est, rgb, depth, sk, segmenter=_left_half)
    assert est.occluder_depth is None
    plain = FakeEstimator([parts], [[1.0]])  # detect(rgb, depth, thresh) only
    estimate_poses(plain, rgb, depth, sk, segmenter=_left_half)
    assert len(plain.calls) == 1


def test_joints_from_detections_empty():
    sk = load_skeleton("dpm10")
    out = joints_from_detections(sk, torch.zeros((0, 10, 2)))
    assert out.shape == (0, 15, 2)


# --------------------------------------------------------------------------------------
# devices: Algorithm 1 on the frames' device (CUDA runs the tensor code; MSER runs on the CPU
# and hands its mask back on the depth's device)


@pytest.fixture(scope="module")
def rgbd_frame():
    """One synthetic 320x240 RGB-D frame of the unregistered rig (so that registration runs) and
    a random (seeded) 10-part RGB-D estimator that keeps every root location (NMS then keeps a few)."""
    from dpm4d_torch.benchmarks.pipeline import _random_estimator
    from dpm4d_torch.data import synthetic as S

    cfg = S.load_generator_config()
    rig = S.make_rig(unregistered=True, config=cfg)
    act = list(cfg["generator"]["activities"])[0]
    vid = S.generate_video(S.make_subject(1, 0, cfg), act, 1, torch.Generator().manual_seed(0), rig, cfg)
    rgb, depth = vid.rgb[:1].to(torch.float64), vid.depth[:1].to(torch.float64)

    def estimator(device):
        est = _random_estimator("dpm10", "hog_rgbd", 0).to(device=device, dtype=torch.float64)
        est.mixture.thresh = -1e9  # every root location, NMS keeps the best few
        return est

    return rgb, depth, rig, estimator


def _run_pipeline(rgbd_frame, device):
    import functools

    from dpm4d_torch.kinematics.lifting import make_lifter
    from dpm4d_torch.segmentation.mser import foreground_mask

    rgb, depth, rig, est = rgbd_frame
    est = est(device)
    seg = functools.partial(foreground_mask, camera=rig.depth)
    return estimate_poses(est, rgb.to(device), depth.to(device), load_skeleton("dpm10"), rig=rig, segmenter=seg,
                          lifter=make_lifter(), lift_candidates=2)


def _tensors(poses):
    out = []
    for v in vars(poses).values():
        stack = [v]
        while stack:
            x = stack.pop()
            if isinstance(x, torch.Tensor):
                out.append(x)
            elif isinstance(x, dict):
                stack.extend(x.values())
            elif isinstance(x, (list, tuple)):
                stack.extend(x)
    return out


class TestDevice:
    def test_every_result_on_the_frames_device(self, rgbd_frame, device):
        poses = _run_pipeline(rgbd_frame, device)
        ts = _tensors(poses)
        assert len(ts) > 10 and all(t.device.type == device.type for t in ts)
        assert poses.joints_3d is not None and torch.isfinite(poses.joints_3d).any()
        assert poses.mask is not None and poses.mask.any()

    def test_same_poses_as_on_the_cpu(self, rgbd_frame, device):
        cpu = _run_pipeline(rgbd_frame, torch.device("cpu"))
        got = _run_pipeline(rgbd_frame, device).to("cpu")
        assert torch.equal(got.mask, cpu.mask)
        torch.testing.assert_close(got.depth, cpu.depth, rtol=0, atol=1e-9)
        torch.testing.assert_close(got.scores, cpu.scores, rtol=0, atol=1e-8)
        torch.testing.assert_close(got.joints_2d, cpu.joints_2d, rtol=0, atol=1e-8, equal_nan=True)
        torch.testing.assert_close(got.joints_3d, cpu.joints_3d, rtol=0, atol=1e-6, equal_nan=True)

    def test_frame_poses_to(self, rgbd_frame):
        poses = _run_pipeline(rgbd_frame, torch.device("cpu"))
        moved = poses.to("cpu")
        torch.testing.assert_close(moved.joints_2d, poses.joints_2d, rtol=0, atol=0, equal_nan=True)
        assert moved.extras[0].keys() == poses.extras[0].keys() and moved.extras[0]["reasons"] == poses.extras[0]["reasons"]
        for a, b in zip(moved.candidates, poses.candidates):
            torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)
        with pytest.raises(RuntimeError):
            poses.to("not-a-device")
