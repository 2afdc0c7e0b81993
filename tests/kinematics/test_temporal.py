"""Temporal smoothing of the elbow/knee choice over a video (kinematics.lifting, video path)."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
import torch

from dpm4d_torch.kinematics.body import load_body
from dpm4d_torch.model.dpm import Detection
from dpm4d_torch.kinematics.lifting import (
    KinematicLifter,
    LiftingSettings,
    lift_pose,
    load_lifting_settings,
    make_lifter,
    smooth_choices,
)

DTYPES = [torch.float32, torch.float64]
FAST = LiftingSettings(swivel_steps=7, depth_steps=3, refine_steps=3, temporal_weight=2.0)


# ------------------------------------------------------------------------------ Viterbi
def _objective(unary, offsets, pred, k, w, sigma, cap):
    """The smoothed objective of choices ``k (T,)`` for one limb (float64)."""
    tot = sum(float(unary[t, k[t]]) for t in range(len(k)))
    for t, p in enumerate(pred):
        if p >= 0:
            d2 = float(((offsets[t, k[t]] - offsets[p, k[p]]) ** 2).sum())
            tot += w * min(d2 / sigma**2, cap)
    return tot


@pytest.mark.parametrize("dtype", DTYPES)
def test_smooth_choices_is_the_exact_optimum(dtype):
    g = torch.Generator().manual_seed(3)
    T, L, K = 6, 3, 3
    unary = torch.rand(T, L, K, generator=g, dtype=torch.float64).to(dtype) * 4
    offsets = (torch.randn(T, L, K, 3, generator=g, dtype=torch.float64) * 40).to(dtype)
    pred = [-1, 0, 1, -1, 3, 2]  # two chains: 0-1-2-5 and 3-4
    w, sigma, cap = 1.5, 30.0, 3.0
    k = smooth_choices(unary, offsets, pred, w, sigma, cap)
    assert k.shape == (T, L) and k.dtype == torch.int64
    u64, o64 = unary.double(), offsets.double()
    for l in range(L):
        brute = min(_objective(u64[:, l], o64[:, l], pred, c, w, sigma, cap)
                    for c in itertools.product(range(K), repeat=T))
        got = _objective(u64[:, l], o64[:, l], pred, k[:, l].tolist(), w, sigma, cap)
        assert got == pytest.approx(brute, rel=1e-5, abs=1e-5)
    # without weight, or without links, it is the per-row argmin
    torch.testing.assert_close(smooth_choices(unary, offsets, pred, 0.0, sigma), unary.argmin(-1))
    torch.testing.assert_close(smooth_choices(unary, offsets, [-1] * T, w, sigma), unary.argmin(-1))


def test_smooth_choices_nan_offsets_cut_the_chain_and_bad_links_raise():
    unary = torch.tensor([[[0.0, 1.0]], [[1.0, 0.0]]], dtype=torch.float64)
    far = torch.tensor([[0.0, 0.0, 0.0], [500.0, 0.0, 0.0]], dtype=torch.float64)
    offsets = torch.stack([far, far.flip(0)]).unsqueeze(1)  # (2, 1, 2, 3): the cheap ones are 500 mm apart
    # strong smoothing: both rows agree on one offset
    k = smooth_choices(unary, offsets, [-1, 0], 10.0, 10.0)
    assert (offsets[0, 0, k[0, 0]] == offsets[1, 0, k[1, 0]]).all()
    # a NaN offset in row 1 cuts the link: each row takes its own argmin
    cut = offsets.clone()
    cut[1] = float("nan")
    assert smooth_choices(unary, cut, [-1, 0], 10.0, 10.0).flatten().tolist() == [0, 1]
    with pytest.raises(ValueError, match="pred"):
        smooth_choices(unary, offsets, [0, -1], 1.0, 10.0)  # not an earlier row
    with pytest.raises(ValueError, match="pred"):
        smooth_choices(unary[:1].repeat(3, 1, 1), offsets[:1].repeat(3, 1, 1, 1), [-1, 0, 0], 1.0, 10.0)  # a tree
    with pytest.raises(ValueError, match="sigma"):
        smooth_choices(unary, offsets, [-1, 0], 1.0, 0.0)


# ------------------------------------------------------------------------------ on video
@pytest.fixture(scope="module")
def videos(whole_person_config):
    """Three short synthetic-generator videos (Kinect noise model: per-frame evidence noisy)."""
    from dpm4d_torch.data import synthetic as sy

    cfg = whole_person_config
    rig = sy.make_rig(config=cfg)
    out = []
    for sid, activity, seed in ((4, "stepping", 3), (12, "stepping", 311), (1, "waving", 0)):
        subj = sy.make_subject(sid, 0, cfg)
        v = sy.generate_video(subj, activity, 12, torch.Generator().manual_seed(seed), rig, cfg)
        j2 = rig.rgb.project(v.joints_3d)
        j2[:, subj.body.limb_joints[:, 1]] = float("nan")  # elbows/knees from IK only
        out.append((subj, v, j2))
    return rig.rgb, out


@pytest.mark.parametrize("dtype", DTYPES)
def test_smoothing_over_a_video_is_measurably_better(videos, dtype):
    cam, vids = videos
    body = load_body("default")
    base = load_lifting_settings()  # the pipeline's settings (torso-scaled default body)
    errs = {0.0: [], 2.0: []}
    jumps = {0.0: [], 2.0: []}
    for subj, v, j2 in vids:
        lj = subj.body.limb_joints
        for w in errs:
            st = dataclasses.replace(base, temporal_weight=w)
            r = lift_pose(j2.to(dtype), v.depth.to(dtype), cam, body, spec=subj.spec, mask=v.mask, settings=st,
                          sequence=["video"] * j2.shape[0])
            e = (r.joints_3d[:, lj[:, 1]].double() - v.joints_3d[:, lj[:, 1]]).norm(dim=-1)
            errs[w].append(e[torch.isfinite(e)])
            dj = (r.swivel[1:] - r.swivel[:-1]).abs().double()
            jumps[w].append(dj[torch.isfinite(dj)])
    plain, smooth = torch.cat(errs[0.0]), torch.cat(errs[2.0])
    assert plain.numel() == smooth.numel() > 80
    # measured (both dtypes, 144 limbs): median 24.7 -> 24.0 mm, mean 28.9 -> 27.0 mm, mean
    # swivel change per frame 22.6 -> 9.2 deg (before the torso-collision and self-occlusion
    # evidence made the single frames better: median 29.6 -> 26.0, mean 32.0 -> 28.8)
    assert float(smooth.median()) < float(plain.median()) - 0.4
    assert float(smooth.mean()) < float(plain.mean()) - 1.2
    assert float(torch.cat(jumps[2.0]).mean()) < 0.5 * float(torch.cat(jumps[0.0]).mean())


def test_no_sequence_or_no_weight_is_the_per_frame_solve(videos):
    cam, vids = videos
    subj, v, j2 = vids[0]
    args = (j2[:4], v.depth[:4].double(), cam, subj.body)
    plain = lift_pose(*args, spec=subj.spec, settings=dataclasses.replace(FAST, temporal_weight=0.0))
    for kw in ({"settings": FAST}, {"settings": FAST, "sequence": [None] * 4},
               {"settings": dataclasses.replace(FAST, temporal_weight=0.0), "sequence": ["a"] * 4}):
        r = lift_pose(*args, spec=subj.spec, **kw)
        torch.testing.assert_close(r.joints_3d, plain.joints_3d, equal_nan=True)
    with pytest.raises(ValueError, match="sequence"):
        lift_pose(*args, spec=subj.spec, settings=FAST, sequence=["a"] * 3)
    with pytest.raises(ValueError, match="previous"):
        lift_pose(*args, spec=subj.spec, settings=FAST, sequence=["a"] * 4, previous=torch.zeros(3, 3))


def test_interleaved_sequences_are_smoothed_apart(videos):
    cam, vids = videos
    (s1, v1, j1), (s2, v2, j2) = vids[0], vids[1]
    body = load_body("default")
    # rows alternate between two videos (same camera); each chain must be solved as if alone
    idx = [0, 1, 2, 3, 4]
    J = torch.stack([x for i in idx for x in (j1[i], j2[i])])
    D = torch.stack([x for i in idx for x in (v1.depth[i], v2.depth[i])]).double()
    keys = ["a", "b"] * len(idx)
    st = dataclasses.replace(FAST, scale_to_torso=True)
    both = lift_pose(J, D, cam, body, settings=st, sequence=keys)
    a = lift_pose(j1[idx], v1.depth[idx].double(), cam, body, settings=st, sequence=["a"] * 5)
    b = lift_pose(j2[idx], v2.depth[idx].double(), cam, body, settings=st, sequence=["b"] * 5)
    torch.testing.assert_close(both.joints_3d[0::2], a.joints_3d, equal_nan=True)
    torch.testing.assert_close(both.joints_3d[1::2], b.joints_3d, equal_nan=True)


def test_mirrored_labels_keep_the_smoothing(videos):
    from dpm4d_torch.kinematics.lifting import _mirror_permutation

    cam, vids = videos
    subj, v, j2 = vids[2]
    body = load_body("default")
    perm = _mirror_permutation(body.joint_order)
    D = v.depth[:5].double()
    st = dataclasses.replace(FAST, scale_to_torso=True)
    prev = torch.tensor([[200.0, 50.0, 0.0], [-200.0, 50.0, 0.0], [0.0, 400.0, 0.0], [0.0, 400.0, -50.0]],
                        dtype=torch.float64)  # per limb, in the caller's labelling
    plain = lift_pose(j2[:5], D, cam, body, spec=subj.spec, settings=st, sequence=["v"] * 5, previous=prev)
    mirrored = lift_pose(j2[:5, perm], D, cam, body, spec=subj.spec, settings=dataclasses.replace(st, mirrored_labels=True),
                         sequence=["v"] * 5, previous=prev[[1, 0, 3, 2]])
    torch.testing.assert_close(mirrored.joints_3d, plain.joints_3d[:, perm], equal_nan=True)
    torch.testing.assert_close(mirrored.q_determined, plain.q_determined[:, [1, 0, 3, 2]])


def test_lifter_carries_the_choice_across_calls(videos):
    cam, vids = videos
    subj, v, j2 = vids[0]
    D = v.depth.double()
    st = dataclasses.replace(FAST, scale_to_torso=True)
    lifter = KinematicLifter(load_body("default"), st, spec=subj.spec)
    assert lifter.accepts_sequence
    first = lifter(j2[:4], D[:4], cam, sequence=[("s4", "v")] * 4)
    lj = lifter.body.limb_joints
    prev = first[0][3, lj[:, 1]] - first[0][3, lj[:, 0]]
    torch.testing.assert_close(lifter._carry[1], prev)
    second = lifter(j2[4:8], D[4:8], cam, sequence=[("s4", "v")] * 4)
    # the carry is the previous call's last frame: the same as lift_pose given it
    ref = lift_pose(j2[4:8], D[4:8], cam, lifter.body, spec=subj.spec, settings=st, sequence=["x"] * 4, previous=prev)
    torch.testing.assert_close(second[0], ref.joints_3d, equal_nan=True)
    # a new key (another video) does not inherit it
    other = lifter(j2[4:8], D[4:8], cam, sequence=[("s4", "w")] * 4)
    alone = lift_pose(j2[4:8], D[4:8], cam, lifter.body, spec=subj.spec, settings=st, sequence=["x"] * 4)
    torch.testing.assert_close(other[0], alone.joints_3d, equal_nan=True)
    lifter.reset()
    assert lifter._carry is None
    # the pipeline's lifter reads the smoothing from configs/body/lifting.yaml
    assert make_lifter().settings.temporal_weight == load_lifting_settings().temporal_weight > 0


# ------------------------------------------------------------------------------ pipeline
class _Estimator:
    uses_depth = True
    thresh = -1.0

    def __init__(self, parts):
        self.parts = parts  # (B, D, P, 2) per call, D detections with decreasing scores

    def detect(self, rgb, depth, thresh):
        return [[Detection(float(3 - d), torch.zeros(p.shape[0], 4), p.clone(), torch.zeros(p.shape[0], dtype=torch.long), 0)
                 for d, p in enumerate(frame)] for frame in self.parts[: rgb.shape[0]]]


class _RecordingLifter:
    accepts_sequence = True

    def __init__(self):
        self.seen = []

    def __call__(self, j2, depth, camera, sequence=None):
        self.seen.append(sequence)
        return torch.zeros(j2.shape[:-1] + (3,), dtype=j2.dtype), j2


def test_pipeline_passes_video_keys_in_order():
    from dpm4d_torch.evaluation.pipeline import PosePipeline, estimate_poses
    from dpm4d_torch.evaluation.run import evaluate
    from dpm4d_torch.geometry.camera import cad60_rig
    from dpm4d_torch.model.skeleton import load_skeleton

    sk = load_skeleton("dpm10")
    rig = cad60_rig()
    B = 3
    parts = torch.rand(B, 2, 10, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 200 + 20
    rgb = torch.zeros(B, 3, 240, 320, dtype=torch.float64)
    depth = torch.full((B, 1, 240, 320), 2500.0, dtype=torch.float64)
    lifter = _RecordingLifter()
    estimate_poses(_Estimator(parts), rgb, depth, sk, rig=rig, lifter=lifter, lift_candidates=2,
                   sequence=["a", "a", "b"])
    # one key per lifted row, rows below the best detection outside any chain
    assert lifter.seen[-1] == ["a", None, "a", None, "b", None]
    with pytest.raises(ValueError, match="sequence"):
        estimate_poses(_Estimator(parts), rgb, depth, sk, rig=rig, lifter=lifter, sequence=["a"])

    # a lifter without accepts_sequence never sees the keyword
    def plain(j2, d, camera):
        return torch.zeros(j2.shape[:-1] + (3,), dtype=j2.dtype), j2

    estimate_poses(_Estimator(parts), rgb, depth, sk, rig=rig, lifter=plain, sequence=["a", "a", "b"])

    # evaluation.run.evaluate: (subject, video) keys from the collated batches, in stream order
    lifter = _RecordingLifter()
    pipe = PosePipeline(_Estimator(parts), sk, rig=rig, lifter=lifter)
    gt = torch.zeros(B, 15, 2, dtype=torch.float64)
    batches = [{"rgb": rgb[:2], "depth": depth[:2], "joints_2d": gt[:2], "subject": [1, 1], "video": ["v1", "v1"]},
               {"rgb": rgb[2:], "depth": depth[2:], "joints_2d": gt[2:], "subject": [2], "video": ["v7"]}]
    evaluate(pipe, batches)
    assert lifter.seen == [[("1", "v1"), ("1", "v1")], [("2", "v7")]]
    evaluate(pipe, [{k: v for k, v in b.items() if k != "video"} for b in batches])  # no video key: no sequence
    assert lifter.seen[-2:] == [None, None]
