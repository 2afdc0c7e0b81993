"""Tests of dpm4d_torch.kinematics.lifting: 2-D parts + depth -> 3-D body by DH IK."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from dpm4d_torch.benchmarks.kinematics import synthetic_scene
from dpm4d_torch.geometry.camera import PinholeCamera
from dpm4d_torch.kinematics.body import apply_swivel, load_body
from dpm4d_torch.kinematics.dh import forward_kinematics
from dpm4d_torch.kinematics.lifting import (
    KinematicLifter,
    LiftingSettings,
    lift_joints,
    lift_points,
    lift_pose,
    make_lifter,
    robust_depth,
    sphere_evidence_cost,
    torso_frame,
)
from dpm4d_torch.kinematics.limb_lengths import LimbLengthEstimator

DTYPES = [torch.float32, torch.float64]
#: a coarse search for the tests that check flags and plumbing, not accuracy
FAST = LiftingSettings(swivel_steps=5, depth_steps=1, refine_steps=1)


@pytest.fixture(scope="module")
def scene64():
    return synthetic_scene(8, seed=5, dtype=torch.float64)


@pytest.fixture(scope="module")
def results(scene64):
    """lift_pose on the scene in both dtypes (computed once: the search is the slow part)."""
    out = {}
    sc = scene64
    j2 = _ends_only(sc.joints_2d, sc.body)
    for dt in DTYPES:
        out[dt] = lift_pose(j2.to(dt), sc.depth.to(dt), sc.camera, sc.body, spec=sc.spec)
    return out


def _ends_only(joints_2d, body):
    """The 2-D input of a model without elbow/knee parts: those joints NaN."""
    j2 = joints_2d.clone()
    j2[:, body.limb_joints[:, 1]] = float("nan")
    return j2


def _naive_robust_depth(depth, pixels, window, band, qnt):
    B, _, H, W = depth.shape
    out = torch.zeros(pixels.shape[:2], dtype=torch.float64)
    r = window // 2
    for b in range(B):
        for n in range(pixels.shape[1]):
            u, v = pixels[b, n].tolist()
            if not (math.isfinite(u) and math.isfinite(v)):
                continue
            u, v = round(u), round(v)
            vals = sorted(
                float(depth[b, 0, y, x])
                for y in range(v - r, v + r + 1)
                for x in range(u - r, u + r + 1)
                if 0 <= x < W and 0 <= y < H and depth[b, 0, y, x] > 0
            )
            if not vals:
                continue
            anchor = vals[int(math.floor((len(vals) - 1) * qnt))]
            near = [x for x in vals if x <= anchor + band]
            out[b, n] = near[(len(near) - 1) // 2]
    return out


@pytest.mark.parametrize("dtype", DTYPES)
class TestRobustDepth:
    def test_matches_naive_loop(self, dtype):
        gen = torch.Generator().manual_seed(0)
        depth = 1000 + 3000 * torch.rand(2, 1, 20, 30, generator=gen, dtype=torch.float64)
        depth[torch.rand(depth.shape, generator=gen) < 0.3] = 0  # holes
        pix = torch.rand(2, 25, 2, generator=gen, dtype=torch.float64) * torch.tensor([34.0, 24.0]) - 2
        pix[0, 3] = float("nan")
        got = robust_depth(depth.to(dtype), pix.to(dtype), window=5, band=150.0, near_quantile=0.1)
        want = _naive_robust_depth(depth.to(dtype).double(), pix.to(dtype).double(), 5, 150.0, 0.1)
        torch.testing.assert_close(got.double(), want, atol=1e-3 if dtype == torch.float32 else 1e-9, rtol=0)

    def test_prefers_near_mode_and_tolerates_holes(self, dtype):
        depth = torch.full((1, 1, 9, 9), 3000.0, dtype=dtype)  # background wall
        depth[0, 0, 3:6, 3:6] = 2000.0  # a thin limb in front
        depth[0, 0, 4, 4] = 0.0  # a hole at the centre
        z = robust_depth(depth, torch.tensor([[[4.0, 4.0], [0.0, 0.0]]], dtype=dtype))
        assert z[0, 0].item() == 2000.0 and z[0, 1].item() == 3000.0
        empty = torch.zeros((1, 1, 9, 9), dtype=dtype)
        assert robust_depth(empty, torch.tensor([[[4.0, 4.0]]], dtype=dtype)).item() == 0.0

    def test_errors(self, dtype):
        d = torch.ones(1, 1, 5, 5, dtype=dtype)
        with pytest.raises(ValueError, match="window"):
            robust_depth(d, torch.zeros(1, 1, 2, dtype=dtype), window=4)
        with pytest.raises(ValueError, match="depth"):
            robust_depth(-d, torch.zeros(1, 1, 2, dtype=dtype))
        with pytest.raises(ValueError, match="pixels"):
            robust_depth(d, torch.zeros(2, 1, 2, dtype=dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_lift_points_round_trip_and_status(dtype):
    cam = PinholeCamera(300.0, 300.0, 20.0, 15.0, 40, 30)
    depth = torch.full((1, 1, 30, 40), 2500.0, dtype=dtype)
    depth[0, 0, 8:15, 28:35] = 0.0  # a hole wider than the 5 x 5 window
    pix = torch.tensor([[[5.0, 7.0], [float("nan"), 3.0], [45.0, 3.0], [31.0, 11.0]]], dtype=dtype)
    radii = torch.tensor([50.0, 0.0, 0.0, 0.0], dtype=dtype)
    pts, status, z = lift_points(pix, depth, cam, radii)
    assert status.tolist() == [[0, 1, 2, 3]]
    assert bool(torch.isnan(pts[0, 1:]).all())
    surf = cam.backproject(pix[0, 0], torch.tensor(2500.0, dtype=dtype))
    want = surf + 50.0 * surf / surf.norm()
    torch.testing.assert_close(pts[0, 0], want)
    torch.testing.assert_close(cam.project(surf), pix[0, 0])


@pytest.mark.parametrize("dtype", DTYPES)
def test_torso_frame_recovers_root(scene64, dtype):
    sc = scene64
    root, ok = torso_frame(sc.joints_3d.to(dtype), sc.body.joint_order)
    assert bool(ok.all())
    tol = 1e-9 if dtype == torch.float64 else 1e-4
    torch.testing.assert_close(root[:, :3, :3], sc.root[:, :3, :3].to(dtype), atol=tol, rtol=0)
    torch.testing.assert_close(root[:, :3, 3], sc.root[:, :3, 3].to(dtype), atol=tol * 1e3, rtol=0)
    J = sc.joints_3d.to(dtype).clone()
    J[:, 3:7] = float("nan")  # no shoulders: identity, flagged
    J[:, 7:11] = float("nan")
    root, ok = torso_frame(J, sc.body.joint_order)
    assert not bool(ok.any()) and bool((root[:, :3, :3] == torch.eye(3, dtype=dtype)).all())


@pytest.mark.parametrize("dtype", DTYPES)
def test_sphere_evidence_cost_values(dtype):
    cam = PinholeCamera(300.0, 300.0, 20.0, 15.0, 40, 30)
    st = LiftingSettings()
    c = torch.tensor([[[[0.0, 0.0, 2000.0], [0.0, 0.0, 1900.0], [0.0, 0.0, 2400.0], [0.0, 0.0, -5.0]]]], dtype=dtype)
    r = torch.full((1, 1, 4), 50.0, dtype=dtype)
    depth = torch.full((1, 1, 30, 40), 1950.0, dtype=dtype)  # the first sphere's front surface
    cost = sphere_evidence_cost(c, r, depth, cam, settings=st)[0, 0]
    torch.testing.assert_close(cost[0], torch.tensor(-st.surface_bonus, dtype=dtype), atol=1e-4, rtol=0)
    free = 100.0 / st.free_scale - st.surface_bonus * math.exp(-0.5 * (100.0 / st.tolerance) ** 2)
    torch.testing.assert_close(cost[1], torch.tensor(free, dtype=dtype), atol=1e-4, rtol=0)  # 100 mm in front
    hidden = st.occluded_weight * min(400.0 - st.occluded_free, st.free_cap) / st.free_scale  # 400 mm behind
    torch.testing.assert_close(cost[2], torch.tensor(hidden, dtype=dtype), atol=1e-4, rtol=0)
    assert cost[3].item() == st.hole_cost  # behind the camera: projects nowhere
    mask = torch.zeros(1, 1, 30, 40, dtype=torch.bool)
    cost = sphere_evidence_cost(c, r, depth, cam, mask=mask, settings=st)[0, 0]
    assert cost[0].item() == st.background_cost


@pytest.mark.parametrize("dtype", DTYPES)
class TestLiftPose:
    def test_elbows_and_knees_within_30mm_median(self, scene64, results, dtype):
        sc, res = scene64, results[dtype]
        lj = sc.body.limb_joints
        assert res.joints_3d.dtype == dtype and res.joints_3d.shape == (8, 15, 3)
        assert bool(res.inferred.all())
        err = (res.joints_3d[:, lj[:, 1]].double() - sc.joints_3d[:, lj[:, 1]]).norm(dim=-1)
        assert err.median() <= 30.0
        ends = lj[:, [0, 2]].flatten()
        assert (res.joints_3d[:, ends].double() - sc.joints_3d[:, ends]).norm(dim=-1).median() <= 30.0
        # link lengths hold exactly for the IK elbows of reachable limbs
        a2 = sc.body.limb_lengths[:, 0].to(dtype)
        d = (res.joints_3d[:, lj[:, 1]] - res.joints_3d[:, lj[:, 0]]).norm(dim=-1)
        tol = 1e-6 if dtype == torch.float64 else 0.1
        assert ((d - a2)[res.reachable].abs() < tol).all()

    def test_outputs_consistent(self, scene64, results, dtype):
        sc, res = scene64, results[dtype]
        lj = sc.body.limb_joints
        # 2-D elbows/knees are the projections of the 3-D ones; other joints are passed through
        proj = sc.camera.project(res.joints_3d[:, lj[:, 1]])
        torch.testing.assert_close(res.joints_2d[:, lj[:, 1]], proj)
        torch.testing.assert_close(res.joints_2d[:, lj[:, 0]], sc.joints_2d[:, lj[:, 0]].to(dtype))
        assert bool(torch.isfinite(res.q[..., :3]).all()) and bool(torch.isnan(res.q[..., 3:]).all())
        assert bool(sc.body.within_limits(torch.nan_to_num(res.q)).all())
        assert all(r.startswith("ok") for row in res.reasons for r in row)
        assert bool(torch.isfinite(res.swivel).all()) and bool(torch.isfinite(res.cost).all())

    def test_angles_reproduce_the_limbs(self, scene64, results, dtype):
        """FK of the reported angles and swivel in the reported base frames gives the output
        elbows/knees, and the hands/feet wherever the target was reachable."""
        sc, res = scene64, results[dtype]
        body, lj = sc.body, sc.body.limb_joints
        q = torch.nan_to_num(res.q)
        for l in range(4):
            base = res.root @ body.bases.to(dtype)[l]
            base[:, :3, 3] = res.joints_3d[:, lj[l, 0]]
            F = apply_swivel(forward_kinematics(body.dh_tables(dtype)[l], q[:, l]), res.swivel[:, l])
            F = base.unsqueeze(1) @ F
            ok = res.reachable[:, l]
            tol = 1e-6 if dtype == torch.float64 else 0.2
            torch.testing.assert_close(F[ok, 2, :3, 3], res.joints_3d[ok, lj[l, 1]], atol=tol, rtol=0)
            torch.testing.assert_close(F[ok, 6, :3, 3], res.joints_3d[ok, lj[l, 2]], atol=tol, rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_bad_parts_marked_not_inferred(scene64, dtype):
    sc = scene64
    j2 = sc.joints_2d[:3].to(dtype).clone()
    depth = sc.depth[:3].to(dtype).clone()
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    j2[0, o["LEFT_HAND"]] = float("nan")  # not detected
    j2[1, o["RIGHT_FOOT"]] = torch.tensor([500.0, 100.0], dtype=dtype)  # outside the image
    u, v = j2[2, o["LEFT_HIP"]].round().long().tolist()
    depth[2, 0, v - 4 : v + 5, u - 4 : u + 5] = 0.0  # depth hole around the hip
    res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
    assert res.inferred.tolist()[0] == [False, True, True, True]
    assert res.inferred.tolist()[1] == [True, True, True, False]
    assert res.inferred.tolist()[2] == [True, True, False, True]
    assert "LEFT_HAND not detected" in res.reasons[0][0]
    assert "RIGHT_FOOT outside the image" in res.reasons[1][3]
    assert "LEFT_HIP no valid depth" in res.reasons[2][2]
    assert bool(torch.isnan(res.joints_3d[0, o["LEFT_ELBOW"]]).all())
    assert bool(torch.isnan(res.q[0, 0]).all()) and bool(torch.isnan(res.swivel[0, 0]))
    assert bool(torch.isnan(res.joints_3d[1, o["RIGHT_KNEE"]]).all())
    assert bool(torch.isnan(res.joints_2d[2, o["LEFT_KNEE"]]).all())
    assert bool(torch.isfinite(res.joints_3d[0, o["RIGHT_ELBOW"]]).all())


@pytest.mark.parametrize("dtype", DTYPES)
def test_unreachable_hand_clamped_on_ray(scene64, dtype):
    sc = scene64
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    j2 = sc.joints_2d[:1].to(dtype).clone()
    depth = sc.depth[:1].to(dtype).clone()
    s = j2[0, o["LEFT_SHOULDER"]]
    far = s + torch.tensor([90.0, 0.0], dtype=dtype)  # ~1 m sideways at 3.3 m: beyond a2 + a3
    j2[0, o["LEFT_HAND"]] = far
    u, v = far.round().long().tolist()
    depth[0, 0, v - 3 : v + 4, u - 3 : u + 4] = 3300.0
    res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
    assert bool(res.inferred[0, 0]) and not bool(res.reachable[0, 0])
    assert "out of reach" in res.reasons[0][0]
    S, E, H = (res.joints_3d[0, o[n]] for n in ("LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_HAND"))
    u_ray = (H - S) / (H - S).norm()
    tol = 1e-6 if dtype == torch.float64 else 1e-2
    torch.testing.assert_close(E, S + sc.body.limb_lengths[0, 0].to(dtype) * u_ray, atol=tol * 100, rtol=0)


def test_input_errors(scene64):
    sc = scene64
    with pytest.raises(ValueError, match="joints_2d"):
        lift_pose(sc.joints_2d[:, :14], sc.depth, sc.camera, sc.body, spec=sc.spec)
    with pytest.raises(ValueError, match="dtype"):
        lift_pose(sc.joints_2d.float(), sc.depth, sc.camera, sc.body, spec=sc.spec)
    bad = sc.joints_2d.clone()
    bad[0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="infinite"):
        lift_pose(bad, sc.depth, sc.camera, sc.body, spec=sc.spec)
    with pytest.raises(ValueError, match="depth"):
        lift_pose(sc.joints_2d, -sc.depth, sc.camera, sc.body, spec=sc.spec)


def test_end_rotations_give_wrist_angles(scene64):
    sc = scene64
    frames = sc.body.limb_frames(sc.root[:2], sc.q[:2], sc.swivel[:2])
    res = lift_pose(sc.joints_2d[:2], sc.depth[:2], sc.camera, sc.body, spec=sc.spec,
                    end_rotations=frames[:, :, 6, :3, :3], settings=FAST)
    assert bool(torch.isfinite(res.q).all())
    # the wrist angles (eqs. 12-16) reproduce the given hand/foot orientations exactly
    assert bool(res.reachable.sum() >= 4)
    body = sc.body
    for l in range(4):
        base = res.root @ body.bases[l]
        F = apply_swivel(forward_kinematics(body.dh_tables()[l], res.q[:, l]), res.swivel[:, l])
        R = (base[:, :3, :3].unsqueeze(1) @ F[..., :3, :3])[:, 6]
        ok = res.reachable[:, l]
        torch.testing.assert_close(R[ok], frames[ok, l, 6, :3, :3], atol=1e-9, rtol=0)
    assert torch.equal(res.q_determined, res.inferred.unsqueeze(-1).expand(2, 4, 6))


@pytest.mark.parametrize("dtype", DTYPES)
def test_wrist_angles_are_nan_and_marked_undetermined_without_orientations(results, dtype):
    # 2-D parts fix the elbow/knee, not the wrist/ankle: q4..q6 NaN, q_determined says so
    res = results[dtype]
    det = res.q_determined
    assert det.shape == (8, 4, 6) and det.dtype == torch.bool
    assert torch.equal(det[..., :3], res.inferred.unsqueeze(-1).expand(8, 4, 3))
    assert not det[..., 3:].any()
    assert torch.equal(torch.isfinite(res.q), det)  # every angle not determined is NaN, never made up


@pytest.mark.parametrize("dtype", DTYPES)
def test_end_directions_give_q4_q5_not_q6(scene64, dtype):
    sc = scene64
    body = sc.body
    frames = body.limb_frames(sc.root[:2], sc.q[:2], sc.swivel[:2])
    z6 = frames[:, :, 6, :3, 2] * torch.tensor([[3.0], [0.5], [1.0], [250.0]], dtype=torch.float64)  # any length
    z6[1, 2] = float("nan")  # unknown for one limb
    res = lift_pose(sc.joints_2d[:2].to(dtype), sc.depth[:2].to(dtype), sc.camera, body, spec=sc.spec,
                    end_directions=z6.to(dtype), settings=FAST)
    known = torch.ones(2, 4, dtype=torch.bool)
    known[1, 2] = False
    want = torch.zeros(2, 4, 6, dtype=torch.bool)
    want[..., :3] = True
    want[..., 3] = want[..., 4] = known
    assert torch.equal(res.q_determined, want & res.inferred.unsqueeze(-1))
    assert torch.equal(torch.isfinite(res.q), res.q_determined)
    # the recovered q4, q5 point frame 6's z axis along the given direction (q6 = roll: any value)
    tol = 1e-9 if dtype == torch.float64 else 2e-5
    for l in range(4):
        q = res.q[:, l].double().nan_to_num(0.0)
        base = res.root.double() @ body.bases[l]
        F = apply_swivel(forward_kinematics(body.dh_tables()[l], q), res.swivel[:, l].double())
        z = (base[:, :3, :3] @ F[:, 6, :3, :3])[..., 2]
        ok = res.reachable[:, l] & known[:, l]
        d = z6[:, l] / z6[:, l].norm(dim=-1, keepdim=True)
        torch.testing.assert_close(z[ok], d[ok], atol=tol, rtol=0)
    with pytest.raises(ValueError, match="end_directions"):
        lift_pose(sc.joints_2d[:2], sc.depth[:2], sc.camera, body, spec=sc.spec, settings=FAST,
                  end_directions=z6, end_rotations=frames[:, :, 6, :3, :3])
    with pytest.raises(ValueError, match="end_directions"):
        lift_pose(sc.joints_2d[:2], sc.depth[:2], sc.camera, body, spec=sc.spec, settings=FAST,
                  end_directions=z6[:, :3])


def test_lifter_wrappers_and_length_tracking(scene64):
    sc = scene64
    j3, j2, ex = lift_joints(sc.joints_2d[:2], sc.depth[:2], sc.camera, sc.body, spec=sc.spec, settings=FAST)
    assert j3.shape == (2, 15, 3) and j2.shape == (2, 15, 2)
    assert set(ex) == {"q", "swivel", "inferred", "reachable", "cost", "reasons", "root", "lengths", "q_determined", "partial"}
    assert len(ex["reasons"]) == 2
    assert make_lifter().settings.scale_to_torso  # one config for subjects of any size
    fast = {"swivel_steps": 5, "depth_steps": 1, "refine_steps": 1, "scale_to_torso": False}
    lifter = make_lifter({"name": "default", "height": 1750.0}, settings=fast)
    assert isinstance(lifter, KinematicLifter)
    out = lifter(sc.joints_2d[:2], sc.depth[:2], sc.camera)
    torch.testing.assert_close(out[0], j3)
    with pytest.raises(ValueError, match="body"):
        make_lifter(3.5)
    with pytest.raises(ValueError, match="settings"):
        make_lifter(None, settings={"no_such_setting": 1})
    tracked = KinematicLifter(sc.body, FAST, estimator=LimbLengthEstimator(sc.body, min_frames=1), spec=sc.spec)
    j3t, _, _ = tracked(sc.joints_2d[:2], sc.depth[:2], sc.camera)
    assert tracked.estimator.count() == (4, 4) and j3t.shape == (2, 15, 3)


@pytest.fixture(scope="module")
def generator_video(whole_person_config):
    """One short video of the synthetic generator (Kinect noise model, room, furniture)."""
    from dpm4d_torch.data import synthetic as sy

    cfg = whole_person_config
    rig = sy.make_rig(config=cfg)
    subject = sy.make_subject(2, 0, cfg)
    video = sy.generate_video(subject, "reaching", 8, torch.Generator().manual_seed(1), rig, cfg)
    return subject, rig, video


@pytest.mark.parametrize("dtype", DTYPES)
def test_on_the_synthetic_generator(generator_video, dtype):
    """True 2-D ends + the generator's noisy Kinect depth: elbows/knees within 30 mm (median)."""
    subject, rig, video = generator_video
    cam = rig.rgb
    j2 = _ends_only(cam.project(video.joints_3d), subject.body).to(dtype)
    res = lift_pose(j2, video.depth.to(dtype), cam, subject.body, spec=subject.spec, mask=video.mask)
    lj = subject.body.limb_joints
    assert bool(res.inferred.all())
    err = (res.joints_3d[:, lj[:, 1]].double() - video.joints_3d[:, lj[:, 1]]).norm(dim=-1)
    assert err.median() <= 30.0


@pytest.mark.parametrize("dtype", DTYPES)
def test_scale_to_torso_adapts_lengths(generator_video, dtype):
    """A 1.72 m subject lifted with the default 1.75 m body: the per-frame torso scaling gives
    lengths near the subject's and the IK elbows keep them."""
    subject, rig, video = generator_video
    cam = rig.rgb
    body = load_body("default", height=2000.0)  # deliberately the wrong size
    j2 = _ends_only(cam.project(video.joints_3d), body).to(dtype)
    st = LiftingSettings(scale_to_torso=True, swivel_steps=7, depth_steps=3, refine_rounds=2)
    res = lift_pose(j2, video.depth.to(dtype), cam, body, spec=subject.spec, settings=st)
    want = subject.body.limb_lengths.to(dtype)
    rel = (res.lengths - want).abs() / want
    assert rel.median() < 0.06 and bool((res.lengths < body.limb_lengths.to(dtype)).all())
    lj = body.limb_joints
    d = (res.joints_3d[:, lj[:, 1]] - res.joints_3d[:, lj[:, 0]]).norm(dim=-1)
    ok = res.reachable
    tol = 1e-6 if dtype == torch.float64 else 0.1
    assert ((d - res.lengths[..., 0])[ok].abs() < tol).all()


def _naive_sphere_cost(c, r, depth, cam, mask, st):
    out = torch.zeros(c.shape[:3], dtype=torch.float64)
    H, W = depth.shape[-2:]
    for b in range(c.shape[0]):
        for k in range(c.shape[1]):
            for s in range(c.shape[2]):
                x, y, z = c[b, k, s].tolist()
                rad = float(r[b, k, s])
                if z <= 0:
                    out[b, k, s] = st.hole_cost
                    continue
                u, v = round(cam.fx * x / z + cam.cx), round(cam.fy * y / z + cam.cy)
                if not (0 <= u < W and 0 <= v < H):
                    out[b, k, s] = st.hole_cost
                    continue
                D = float(depth[b, 0, v, u])
                if D <= 0:
                    out[b, k, s] = st.hole_cost
                    continue
                if mask is not None and not bool(mask[b, 0, v, u]):
                    out[b, k, s] = st.background_cost
                    continue
                e = D - z * (1 - rad / math.sqrt(x * x + y * y + z * z))
                cost = min(max(e, 0.0), st.free_cap) / st.free_scale
                cost += st.occluded_weight * min(max(-e - st.occluded_free, 0.0), st.free_cap) / st.free_scale
                cost -= st.surface_bonus * math.exp(-0.5 * (e / st.tolerance) ** 2)
                out[b, k, s] = cost
    return out


@pytest.mark.parametrize("dtype", DTYPES)
def test_sphere_evidence_cost_matches_naive_loop(dtype):
    gen = torch.Generator().manual_seed(11)
    cam = PinholeCamera(300.0, 300.0, 20.0, 15.0, 40, 30)
    c = torch.randn(2, 3, 7, 3, generator=gen, dtype=torch.float64) * torch.tensor([300.0, 300.0, 200.0])
    c[..., 2] += 2000.0
    c[0, 0, 0, 2] = -10.0  # behind the camera
    r = 20 + 40 * torch.rand(2, 3, 7, generator=gen, dtype=torch.float64)
    depth = 1500 + 1000 * torch.rand(2, 1, 30, 40, generator=gen, dtype=torch.float64)
    depth[torch.rand(depth.shape, generator=gen) < 0.2] = 0.0
    mask = torch.rand(2, 1, 30, 40, generator=gen) < 0.7
    st = LiftingSettings()
    for m in (None, mask):
        got = sphere_evidence_cost(c.to(dtype), r.to(dtype), depth.to(dtype), cam, m, st)
        want = _naive_sphere_cost(c.to(dtype).double(), r.to(dtype).double(), depth.to(dtype).double(), cam, m, st)
        torch.testing.assert_close(got.double(), want, atol=1e-9 if dtype == torch.float64 else 2e-3, rtol=0)


def test_lift_pose_batched_equals_looped(scene64):
    sc = scene64
    res = lift_pose(sc.joints_2d[:3], sc.depth[:3], sc.camera, sc.body, spec=sc.spec, settings=FAST)
    for b in range(3):
        one = lift_pose(sc.joints_2d[b : b + 1], sc.depth[b : b + 1], sc.camera, sc.body, spec=sc.spec, settings=FAST)
        torch.testing.assert_close(one.joints_3d[0], res.joints_3d[b], equal_nan=True)
        torch.testing.assert_close(one.q[0], res.q[b], equal_nan=True)
        assert one.reasons[0] == res.reasons[b]


def test_detected_elbows_are_used_as_evidence(scene64):
    """With the elbows/knees also detected in 2-D (a 14-part model), the IK choice follows them."""
    sc = scene64
    lj = sc.body.limb_joints
    j2 = sc.joints_2d.clone()
    j2[:, lj[:, 1]] = float("nan")
    st = LiftingSettings(swivel_steps=13, depth_steps=3)
    blind = lift_pose(j2, sc.depth, sc.camera, sc.body, spec=sc.spec, settings=st)
    seen = lift_pose(sc.joints_2d, sc.depth, sc.camera, sc.body, spec=sc.spec, settings=st)
    off = lift_pose(sc.joints_2d, sc.depth, sc.camera, sc.body, spec=sc.spec,
                    settings=LiftingSettings(swivel_steps=13, depth_steps=3, detected_weight=0.0))
    torch.testing.assert_close(off.joints_3d, blind.joints_3d, equal_nan=True)  # weight 0: ignored

    def err(r):
        return (r.joints_3d[:, lj[:, 1]] - sc.joints_3d[:, lj[:, 1]]).norm(dim=-1).median()

    assert err(seen) < 0.8 * err(blind)


def test_mirrored_labels_round_trip(scene64):
    """Input labelled the mirrored way (LEFT = image side) + mirrored_labels gives the same
    body, in the input's labelling."""
    from dpm4d_torch.kinematics.lifting import _mirror_permutation

    sc = scene64
    perm = _mirror_permutation(sc.body.joint_order)
    assert sorted(perm.tolist()) == list(range(15)) and bool((perm[perm] == torch.arange(15)).all())
    j2 = _ends_only(sc.joints_2d[:2], sc.body)
    plain = lift_pose(j2, sc.depth[:2], sc.camera, sc.body, spec=sc.spec, settings=FAST)
    mirrored = lift_pose(j2[:, perm], sc.depth[:2], sc.camera, sc.body, spec=sc.spec,
                         settings=LiftingSettings(swivel_steps=5, depth_steps=1, refine_steps=1, mirrored_labels=True))
    torch.testing.assert_close(mirrored.joints_3d, plain.joints_3d[:, perm], equal_nan=True)
    torch.testing.assert_close(mirrored.q, plain.q[:, [1, 0, 3, 2]], equal_nan=True)


def test_hand_pixel_off_the_limb_recovered_by_wider_window(scene64):
    """A hand detected a few pixels off the thin forearm, onto the far background."""
    sc = scene64
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    j2 = _ends_only(sc.joints_2d[:1], sc.body)
    depth = sc.depth[:1].clone()
    depth[depth == 0] = 6000.0  # a back wall instead of holes
    hand = j2[0, o["LEFT_HAND"]].clone()
    shifted = None
    for du in range(4, 12):  # move the pixel sideways until the 5x5 window sees only the wall
        cand = hand + torch.tensor([float(du), 0.0], dtype=hand.dtype)
        z = robust_depth(depth, cand.view(1, 1, 2))
        if z.item() == 6000.0:
            shifted = cand
            break
    assert shifted is not None
    j2[0, o["LEFT_HAND"]] = shifted
    # far_depth=inf: without the off-body test too (below: with it, that hand is dropped)
    no_retry = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec,
                         settings=LiftingSettings(swivel_steps=5, depth_steps=1, refine_steps=1, retry_window=1,
                                                   near_window=0, far_depth=float("inf")))
    retry = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
    assert not bool(no_retry.reachable[0, 0])

    def hand_err(r):
        return (r.joints_3d[0, o["LEFT_HAND"]] - sc.joints_3d[0, o["LEFT_HAND"]]).norm()

    assert hand_err(no_retry) > 1000.0  # lifted onto the wall
    assert hand_err(retry) < 200.0  # the pixel is off sideways by a few cm; its depth is the hand's again
    # no retry but the off-body test (the default): the wall hand is no joint; its limb is not inferred
    dropped = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec,
                        settings=LiftingSettings(swivel_steps=5, depth_steps=1, refine_steps=1, retry_window=1))
    assert not bool(dropped.inferred[0, 0]) and "LEFT_HAND off the body" in dropped.reasons[0][0]
    assert bool(torch.isnan(dropped.joints_3d[0, [o["LEFT_HAND"], o["LEFT_ELBOW"]]]).all())


@pytest.mark.parametrize("dtype", DTYPES)
def test_robust_depth_mask(dtype):
    depth = torch.full((1, 1, 9, 9), 3000.0, dtype=dtype)
    depth[0, 0, :, :4] = 2000.0  # a nearer surface on the left, not the person
    mask = torch.zeros(1, 1, 9, 9, dtype=torch.bool)
    mask[0, 0, :, 4:] = True
    pix = torch.tensor([[[4.0, 4.0]]], dtype=dtype)
    assert robust_depth(depth, pix).item() == 2000.0
    assert robust_depth(depth, pix, mask=mask).item() == 3000.0


def test_lifting_settings_file(tmp_path):
    import dataclasses

    from dpm4d_torch.kinematics.lifting import load_lifting_settings

    st = load_lifting_settings()
    defaults = LiftingSettings()
    diff = {f.name for f in dataclasses.fields(st) if getattr(st, f.name) != getattr(defaults, f.name)}
    # the file documents the code's defaults, but for the pipeline's: a body of any size, and
    # the nearest-surface hand hypothesis (chosen with eval.parts_on_depth)
    assert diff == {"scale_to_torso", "near_window", "near_band"}
    assert make_lifter().settings == st
    bad = tmp_path / "bad.yaml"
    bad.write_text("window: 5\nno_such: 1\n")
    with pytest.raises(ValueError, match="no_such"):
        load_lifting_settings(bad)
    with pytest.raises(ValueError, match="no lifting settings"):
        load_lifting_settings(tmp_path / "missing.yaml")


@pytest.mark.parametrize("dtype", DTYPES)
def test_torso_scale_from_the_image_survives_shoulders_lifted_off_the_body(scene64, dtype):
    # an occluder 300 mm in front of both shoulders (crossed arms): the lifted 3-D torso is too
    # long, the image-plane one is not
    sc = scene64
    body = sc.body
    o = {n: i for i, n in enumerate(body.joint_order)}
    depth = sc.depth[:4].clone()
    for b in range(4):
        for n in ("LEFT_SHOULDER", "RIGHT_SHOULDER"):
            u, v = sc.joints_2d[b, o[n]].round().long().tolist()
            patch = depth[b, 0, v - 6 : v + 7, u - 6 : u + 7]
            depth[b, 0, v - 6 : v + 7, u - 6 : u + 7] = torch.where(patch > 0, patch - 300.0, patch)
    j2 = _ends_only(sc.joints_2d[:4], body).to(dtype)
    scales = {}
    for mode in ("3d", "image"):
        st = LiftingSettings(swivel_steps=3, depth_steps=1, refine_steps=1, scale_to_torso=True, torso_length=mode,
                             torso_band=0.0)  # keep the shoulders lifted off the body
        res = lift_pose(j2, depth.to(dtype), sc.camera, body, spec=sc.spec, settings=st)
        scales[mode] = (res.lengths / body.limb_lengths.to(dtype)).double()  # the body's own size: 1 is right
    assert float(scales["3d"].min()) > 1.06  # inflated by the lifted shoulders (measured 1.08-1.10)
    assert float((scales["image"] - 1).abs().max()) < 0.03  # measured <= 0.008
    with pytest.raises(ValueError, match="torso_length"):
        lift_pose(j2, depth.to(dtype), sc.camera, body, spec=sc.spec,
                  settings=LiftingSettings(scale_to_torso=True, torso_length="2d"))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("corners", [("LEFT_SHOULDER", "RIGHT_SHOULDER"), ("LEFT_HIP", "RIGHT_HIP")])
def test_shoulder_hidden_behind_an_arm_is_lifted_on_the_torso(scene64, dtype, corners):
    # something 400 mm in front of each shoulder (an arm across the chest) or hip (a hand)
    # fills the lifting window: the near mode is the occluder; torso_band re-lifts from the
    # torso's depth band
    sc = scene64
    body = sc.body
    o = {n: i for i, n in enumerate(body.joint_order)}
    sh = [o[n] for n in corners]
    depth = sc.depth[:4].clone()
    for b in range(4):
        for j in sh:
            u, v = sc.joints_2d[b, j].round().long().tolist()
            depth[b, 0, v - 4 : v + 5, u - 4 : u + 5] = float(sc.joints_3d[b, j, 2]) - 400.0
    j2 = _ends_only(sc.joints_2d[:4], body).to(dtype)
    err = {}
    for band in (0.0, 150.0):
        st = LiftingSettings(swivel_steps=3, depth_steps=1, refine_steps=1, torso_band=band)
        res = lift_pose(j2, depth.to(dtype), sc.camera, body, spec=sc.spec, settings=st)
        err[band] = (res.joints_3d[:, sh].double() - sc.joints_3d[:4, sh]).norm(dim=-1)
    # without an occluder nothing changes (and that is the reference)
    plain = [lift_pose(j2, sc.depth[:4].to(dtype), sc.camera, body, spec=sc.spec,
                       settings=LiftingSettings(swivel_steps=3, depth_steps=1, refine_steps=1, torso_band=band))
             for band in (0.0, 150.0)]
    torch.testing.assert_close(plain[0].joints_3d, plain[1].joints_3d, equal_nan=True)
    clean = (plain[0].joints_3d[:, sh].double() - sc.joints_3d[:4, sh]).norm(dim=-1)
    assert float(err[0.0].min()) > 150.0  # on the occluder
    assert bool((err[150.0] <= clean + 25.0).all())  # back on the torso: measured <= clean + 7 (shoulders), 18 mm (hips)


def _hole(depth, pixel, half):
    u, v = pixel.round().long().tolist()
    depth[0, 0, max(v - half, 0) : v + half + 1, max(u - half, 0) : u + half + 1] = 0.0


def test_end_without_readings_in_its_window_retried_wider(scene64):
    """A hand whose 5x5 window holds no reading (a hole just at the part's pixel) is lifted
    from the wider retry window, close to the truth; without the retry it is not inferred."""
    sc = scene64
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    j2 = _ends_only(sc.joints_2d[:1], sc.body)
    depth = sc.depth[:1].clone()
    _hole(depth, j2[0, o["LEFT_HAND"]], 2)
    strict = LiftingSettings(swivel_steps=5, depth_steps=1, refine_steps=1, empty_retry=False, occluded_ends="none")
    off = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=strict)
    on = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
    assert not bool(off.inferred[0, 0]) and "LEFT_HAND no valid depth" in off.reasons[0][0]
    assert bool(torch.isnan(off.joints_3d[0, o["LEFT_ELBOW"]]).all())
    assert bool(on.inferred[0, 0]) and "placed" not in on.reasons[0][0]
    assert (on.joints_3d[0, o["LEFT_HAND"]] - sc.joints_3d[0, o["LEFT_HAND"]]).norm() < 200.0


def test_occluded_foot_placed_at_the_hip_depth(scene64):
    """A foot with no reading anywhere near it (an occluder removed by segmentation) is put on
    its ray at the hip's depth: the leg is inferred (flagged), the knee lands near the truth
    in the image; with occluded_ends='none' the leg is not inferred (NaN knee)."""
    sc = scene64
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    f = 5  # a frame with the foot below the knee
    j2 = _ends_only(sc.joints_2d[f : f + 1], sc.body)
    depth = sc.depth[f : f + 1].clone()
    _hole(depth, j2[0, o["LEFT_FOOT"]], 9)  # wider than the 15 px retry window
    res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec,
                    settings=dataclasses.replace(FAST, occluded_ends="base"))
    none = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=dataclasses.replace(FAST, occluded_ends="none"))
    assert bool(res.inferred[0, 2])
    assert "LEFT_FOOT no valid depth" in res.reasons[0][2] and "placed at LEFT_HIP's depth" in res.reasons[0][2]
    assert res.reasons[0][3] == none.reasons[0][3]  # the other leg untouched
    foot, hip = res.joints_3d[0, o["LEFT_FOOT"]], res.joints_3d[0, o["LEFT_HIP"]]
    assert abs(float(foot[2] - hip[2])) < 1e-6  # FAST: no depth search, so exactly the hip's depth
    torch.testing.assert_close(sc.camera.project(foot), j2[0, o["LEFT_FOOT"]], atol=1e-6, rtol=0)
    knee_err = (res.joints_2d[0, o["LEFT_KNEE"]] - sc.joints_2d[f, o["LEFT_KNEE"]]).norm()
    shin = (sc.joints_2d[f, o["LEFT_KNEE"]] - sc.joints_2d[f, o["LEFT_FOOT"]]).norm()
    assert knee_err < 0.25 * shin, (knee_err, shin)  # 2.6 px of a 33 px shin
    assert not bool(none.inferred[0, 2]) and none.reasons[0][2].startswith("not inferred: LEFT_FOOT no valid depth")
    assert bool(torch.isnan(none.joints_2d[0, o["LEFT_KNEE"]]).all())


def test_occluded_foot_searched_knee_from_the_thigh(scene64):
    """The default ("search"): the hidden foot's depth is searched along its ray; the leg is
    not inferred (no foot, no angles) but the knee that the visible thigh places is given
    ("partial"), near the truth; with the thigh hidden too, nothing is given."""
    sc = scene64
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    f = 5
    j2 = _ends_only(sc.joints_2d[f : f + 1], sc.body)
    depth = sc.depth[f : f + 1].clone()
    _hole(depth, j2[0, o["LEFT_FOOT"]], 9)
    st = LiftingSettings()
    assert st.occluded_ends == "search"
    res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=st)
    assert not bool(res.inferred[0, 2]) and bool(res.partial[0, 2]) and not bool(res.partial[0, 3])
    assert res.reasons[0][2].startswith("partial: LEFT_FOOT no valid depth") and "LEFT_KNEE alone" in res.reasons[0][2]
    assert bool(torch.isnan(res.joints_3d[0, o["LEFT_FOOT"]]).all())  # never a made-up foot
    assert bool(torch.isnan(res.q[0, 2]).all()) and not bool(res.q_determined[0, 2].any())
    knee3 = (res.joints_3d[0, o["LEFT_KNEE"]] - sc.joints_3d[f, o["LEFT_KNEE"]]).norm()
    knee2 = (res.joints_2d[0, o["LEFT_KNEE"]] - sc.joints_2d[f, o["LEFT_KNEE"]]).norm()
    shin = (sc.joints_2d[f, o["LEFT_KNEE"]] - sc.joints_2d[f, o["LEFT_FOOT"]]).norm()
    assert knee3 < 100.0 and knee2 < 0.25 * shin, (knee3, knee2, shin)  # measured 75 mm, 1.8 px of a 33 px shin
    # the knee and the thigh hidden as well (a hole from the hip down): no evidence, no knee
    depth2 = depth.clone()
    hip, foot = j2[0, o["LEFT_HIP"]], j2[0, o["LEFT_FOOT"]]
    u0, u1 = int(min(hip[0], foot[0])) - 12, int(max(hip[0], foot[0])) + 12
    depth2[0, 0, int(hip[1]) + 4 :, max(u0, 0) : u1] = 0.0
    res2 = lift_pose(j2, depth2, sc.camera, sc.body, spec=sc.spec, settings=st)
    assert not bool(res2.partial[0, 2]) and bool(torch.isnan(res2.joints_3d[0, o["LEFT_KNEE"]]).all())
    assert "too little of the segment to LEFT_KNEE" in res2.reasons[0][2]


def test_occluded_ends_setting_checked(scene64):
    sc = scene64
    with pytest.raises(ValueError, match="occluded_ends"):
        lift_pose(sc.joints_2d[:1], sc.depth[:1], sc.camera, sc.body, spec=sc.spec,
                  settings=LiftingSettings(occluded_ends="guess"))


def _arm_torso_penetration(J, spec):
    """(B, 2) the arms' penetration cost into the torso spheres of the posed skeleton ``J``."""
    from dpm4d_torch.kinematics.lifting import _LIMB_PARTS, _penetration, _sub_spec
    from dpm4d_torch.kinematics.polisphere import body_spheres

    tc, tr, _ = body_spheres(J, _sub_spec(spec, ("torso",)))
    out = []
    for l in range(2):
        sp = _sub_spec(spec, _LIMB_PARTS[l])
        free = ~((sp.part_id == sp.part_id[0]) & (sp.lam < 0.5))
        c, r, _ = body_spheres(J, sp)
        out.append(_penetration(c[:, None, free], r[:, None, free], tc, tr, 20.0)[:, 0])
    return torch.stack(out, 1)


@pytest.mark.parametrize("dtype", DTYPES)
def test_penetration_hand_computed(dtype):
    from dpm4d_torch.kinematics.lifting import _penetration

    tc = torch.tensor([[[0.0, 0.0, 1000.0], [500.0, 0.0, 1000.0]]], dtype=dtype)
    tr = torch.tensor([[100.0, 100.0]], dtype=dtype)
    # K = 2 candidates of 2 spheres (r 50): 60 mm from the first torso sphere (sunk 150 - 20 - 60
    # = 70 mm beyond the margin) and far away; both far away
    c = torch.tensor([[[[60.0, 0.0, 1000.0], [0.0, 900.0, 1000.0]],
                       [[0.0, 900.0, 1000.0], [0.0, -900.0, 1000.0]]]], dtype=dtype)
    r = torch.full((1, 2, 2), 50.0, dtype=dtype)
    torch.testing.assert_close(_penetration(c, r, tc, tr, 20.0), torch.tensor([[70.0 / 50.0, 0.0]], dtype=dtype))


def test_collision_keeps_arms_out_of_the_torso():
    """The polisphere collision test as evidence: the chosen arms sink less into the torso.

    The bench scene's random poses (seed 1) include physically impossible ones (the true arm
    inside the torso: penetration 6.1 / 15.4); without the term the lifter follows them."""
    sc = synthetic_scene(24, seed=1)
    j2 = _ends_only(sc.joints_2d, sc.body)
    lj = sc.body.limb_joints
    pen, err = {}, {}
    for w in (0.0, 1.0):
        r = lift_pose(j2, sc.depth, sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings(collision_weight=w))
        J = torch.where(torch.isfinite(r.joints_3d), r.joints_3d, sc.joints_3d)
        pen[w] = float(_arm_torso_penetration(J, sc.spec).sum())
        err[w] = float((r.joints_3d[:, lj[:2, 1]] - sc.joints_3d[:, lj[:2, 1]]).norm(dim=-1).median())
    # measured: 20.0 -> 11.3; arm elbow median 19.9 -> 23.1 mm
    assert pen[1.0] < 0.7 * pen[0.0]
    assert err[1.0] < 26.0


def test_self_hidden_spheres():
    from dpm4d_torch.kinematics.lifting import _self_hidden

    cam = PinholeCamera(500.0, 500.0, 160.0, 120.0, 320, 240)
    # a sphere straight behind another on the same ray is hidden; one beside it is not; the
    # front one never is
    c = torch.tensor([[[[0.0, 0.0, 2000.0], [0.0, 0.0, 2300.0], [400.0, 0.0, 2300.0]]]], dtype=torch.float64)
    r = torch.full((1, 1, 3), 50.0, dtype=torch.float64)
    assert _self_hidden(c, r, cam).tolist() == [[[False, True, False]]]


def test_near_surface_hypothesis_recovers_a_hand_before_the_chest(scene64):
    """A hand held before the chest whose detected pixel misses it: that pixel's depth is the
    torso behind; the nearest-surface hypothesis (near_window) finds the hand and moves it
    (3-D and the reported 2-D) where the arm fits."""
    sc = scene64
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    j2 = _ends_only(sc.joints_2d[:1], sc.body)
    depth = sc.depth[:1].clone()
    hand = j2[0, o["LEFT_HAND"]].clone()
    u, v = int(round(float(hand[0]))), int(round(float(hand[1])))
    true_z = float(sc.joints_3d[0, o["LEFT_HAND"], 2])
    # a torso-like surface 400 mm behind the hand where the image around it is empty
    wall = true_z + 400.0
    yy, xx = torch.meshgrid(torch.arange(depth.shape[2]), torch.arange(depth.shape[3]), indexing="ij")
    region = ((yy - v).abs() <= 15) & ((xx - u).abs() <= 15)
    depth[0, 0][region & (depth[0, 0] == 0)] = wall
    shifted = hand.clone()
    for du in range(3, 12):  # off the hand until the 5x5 window sees only the wall
        cand = hand + torch.tensor([float(du), 0.0], dtype=hand.dtype)
        if robust_depth(depth, cand.view(1, 1, 2)).item() == wall:
            shifted = cand
            break
    assert not torch.equal(shifted, hand)
    j2[0, o["LEFT_HAND"]] = shifted
    st = LiftingSettings(retry_window=1)  # the full search (FAST's single depth misses the arm's fit)
    plain = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=st)
    near = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=dataclasses.replace(st, near_window=21))

    def err3(r):
        return float((r.joints_3d[0, o["LEFT_HAND"]] - sc.joints_3d[0, o["LEFT_HAND"]]).norm())

    def err2(r):
        return float((r.joints_2d[0, o["LEFT_HAND"]] - sc.joints_2d[0, o["LEFT_HAND"]]).norm())

    assert err3(plain) > 300.0  # on the wall behind
    assert err3(near) < 80.0
    assert err2(plain) == pytest.approx(float((shifted - hand).norm()))  # the detection, unmoved
    assert err2(near) < 0.5 * err2(plain)


def _chain_limbs(res, body, dtype):
    """The limbs of a LiftResult through the body's pytorch-kinematics chains: ``(elbow, wrist)``
    ``(B, 4, 3)`` in the camera frame from the reported q1..q3, swivel, root and lengths."""
    from dpm4d_torch.kinematics.body import LIMBS, axis_angle_matrix
    from dpm4d_torch.kinematics.dh import limb_chains

    lj = body.limb_joints
    out = []
    for l, limb in enumerate(LIMBS):
        dh = body.dh_tables(torch.float64)[l].clone()
        frames = []
        for b in range(res.q.shape[0]):  # one chain per frame: the frame's own link lengths
            dh[1, 2], dh[2, 2] = res.lengths[b, l].double()
            chain = limb_chains(dh.unsqueeze(0), [limb])[0]
            q = torch.nan_to_num(res.q[b : b + 1, l].double())
            frames.append(chain.forward_kinematics_tensor(q)[:, 0])  # (frames, 4, 4)
        F = torch.stack(frames)  # (B, frames, 4, 4)
        idx = [chain.frame_to_idx[f"{limb}_frame{k}"] for k in (2, 3)]
        p = F[:, idx, :3, 3]  # (B, 2, 3) elbow, wrist centre in the base frame
        axis = p[:, 1] / p[:, 1].norm(dim=-1, keepdim=True)  # the swivel turns about base -> wrist
        p = (axis_angle_matrix(axis, res.swivel[:, l].double()).unsqueeze(1) @ p.unsqueeze(-1)).squeeze(-1)
        base = res.root.double() @ body.bases[l]
        p = (base[:, None, :3, :3] @ p.unsqueeze(-1)).squeeze(-1) + res.joints_3d[:, None, lj[l, 0]].double()
        out.append(p)  # (B, 2, 3)
    out = torch.stack(out, 1)  # (B, 4, 2, 3)
    return out[:, :, 0], out[:, :, 1]


@pytest.mark.parametrize("dtype", DTYPES)
def test_limbs_are_the_body_chains(scene64, results, dtype):
    """The output elbows/knees are the body's pytorch-kinematics chains' frame 2 for the output
    angles, and their frame 3 the hand/foot wherever reachable."""
    sc, res = scene64, results[dtype]
    elbow, wrist = _chain_limbs(res, sc.body, dtype)
    lj = sc.body.limb_joints
    tol = 1e-6 if dtype == torch.float64 else 0.2
    torch.testing.assert_close(elbow, res.joints_3d[:, lj[:, 1]].double(), atol=tol, rtol=0)
    ok = res.reachable
    torch.testing.assert_close(wrist[ok], res.joints_3d[:, lj[:, 2]].double()[ok], atol=tol, rtol=0)


def test_ik_check_refines_on_the_chain_jacobian(scene64, monkeypatch):
    """Where the closed form misses the target (here made to, by perturbing its angles), the
    check against the chains refines q1..q3 on their Jacobian: the reported angles reach the
    hand/foot again and the elbow/knee is the chain's for them."""
    from dpm4d_torch.kinematics.lifting import search

    sc = scene64
    j2 = _ends_only(sc.joints_2d[:3], sc.body)
    exact = lift_pose(j2, sc.depth[:3], sc.camera, sc.body, spec=sc.spec, settings=FAST)
    real = search._position_ik

    def off_by_a_bit(dh, p, elbow, shoulder):
        q, ok, D = real(dh, p, elbow, shoulder)
        return q + 0.03, ok, D

    monkeypatch.setattr(search, "_position_ik", off_by_a_bit)
    res = lift_pose(j2, sc.depth[:3], sc.camera, sc.body, spec=sc.spec, settings=FAST)
    assert bool(res.reachable.any())
    elbow, wrist = _chain_limbs(res, sc.body, torch.float64)
    lj = sc.body.limb_joints
    ok = res.reachable
    torch.testing.assert_close(wrist[ok], res.joints_3d[:, lj[:, 2]][ok], atol=1e-5, rtol=0)
    torch.testing.assert_close(elbow[ok], res.joints_3d[:, lj[:, 1]][ok], atol=1e-5, rtol=0)
    # and the refined limbs are the closed form's where the search chose the same candidate
    same = ok & exact.reachable & ((res.swivel - exact.swivel).abs() < 1e-9)
    assert bool(same.any())
    got, want = res.joints_3d[:, lj[:, 1]][same], exact.joints_3d[:, lj[:, 1]][same]
    assert (got - want).norm(dim=-1).max() < 1e-3


class TestNoInventedJoints:
    """The lifting outputs no joint far from the detected body (``far_depth``), and a joint it
    places outside the image is reported not visible (NaN in 2-D), never clamped."""

    @staticmethod
    def _wall_hand(sc, frame=1, extra=1200.0, half=15):
        """The left hand's depth window (and the retry window) on a wall ``extra`` mm behind it."""
        o = {n: i for i, n in enumerate(sc.body.joint_order)}
        depth = sc.depth[frame : frame + 1].clone()
        u, v = sc.joints_2d[frame, o["LEFT_HAND"]].round().long().tolist()
        wall = float(sc.joints_3d[frame, o["LEFT_HAND"], 2]) + extra
        depth[0, 0, max(v - half, 0) : v + half + 1, max(u - half, 0) : u + half + 1] = wall
        return depth, o

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_wall_reading_at_the_hand_gives_nan_with_reason(self, scene64, dtype):
        sc = scene64
        depth, o = self._wall_hand(sc)
        j2 = _ends_only(sc.joints_2d[1:2], sc.body).to(dtype)
        depth = depth.to(dtype)
        S, E, H = o["LEFT_SHOULDER"], o["LEFT_ELBOW"], o["LEFT_HAND"]
        # without the test (today's behaviour before it): the hand on the wall, the elbow clamped towards it
        old = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec,
                        settings=dataclasses.replace(FAST, far_depth=float("inf")))
        assert bool(old.inferred[0, 0]) and not bool(old.reachable[0, 0])
        reach = sc.body.limb_lengths[0].sum().item()
        assert (old.joints_3d[0, H] - old.joints_3d[0, S]).norm() > 2 * reach  # far from the body
        assert (old.joints_3d[0, E, 2] - sc.joints_3d[1, E, 2].to(dtype)) > 100.0  # the elbow pulled backwards
        new = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
        assert not bool(new.inferred[0, 0]) and not bool(new.partial[0, 0])
        assert new.reasons[0][0].startswith("not inferred: LEFT_HAND off the body")
        assert bool(torch.isnan(new.joints_3d[0, [H, E]]).all()) and bool(torch.isnan(new.q[0, 0]).all())
        assert bool(torch.isnan(new.joints_2d[0, E]).all())  # mid_2d_fallback "none": stays missing
        torch.testing.assert_close(new.joints_2d[0, H], j2[0, H])  # the detection itself is passed through
        assert bool(new.inferred[0, 1:].all())  # the other limbs as before
        torch.testing.assert_close(new.joints_3d[0, S], old.joints_3d[0, S])

    def test_fallback_of_the_2d_elbow(self, scene64):
        sc = scene64
        depth, o = self._wall_hand(sc)
        S, E, H = o["LEFT_SHOULDER"], o["LEFT_ELBOW"], o["LEFT_HAND"]
        ends = _ends_only(sc.joints_2d[1:2], sc.body)
        mid = lift_pose(ends, depth, sc.camera, sc.body, spec=sc.spec,
                        settings=dataclasses.replace(FAST, mid_2d_fallback="midpoint"))
        assert not bool(mid.inferred[0, 0])
        torch.testing.assert_close(mid.joints_2d[0, E], 0.5 * (ends[0, S] + ends[0, H]))
        assert bool(torch.isnan(mid.joints_3d[0, E]).all())  # 2-D only: no 3-D made up
        full = sc.joints_2d[1:2]  # a model with elbow parts: its detected elbow
        for how in ("detected", "midpoint"):
            det = lift_pose(full, depth, sc.camera, sc.body, spec=sc.spec,
                            settings=dataclasses.replace(FAST, mid_2d_fallback=how))
            assert not bool(det.inferred[0, 0])
            torch.testing.assert_close(det.joints_2d[0, E], full[0, E])
        none = lift_pose(ends, depth, sc.camera, sc.body, spec=sc.spec,
                         settings=dataclasses.replace(FAST, mid_2d_fallback="detected"))
        assert bool(torch.isnan(none.joints_2d[0, E]).all())
        with pytest.raises(ValueError, match="mid_2d_fallback"):
            lift_pose(ends, depth, sc.camera, sc.body, spec=sc.spec,
                      settings=dataclasses.replace(FAST, mid_2d_fallback="clamp"))
        with pytest.raises(ValueError, match="far_depth"):
            lift_pose(ends, depth, sc.camera, sc.body, spec=sc.spec, settings=dataclasses.replace(FAST, far_depth=0.0))

    def test_shoulder_on_the_wall(self, scene64):
        """A shoulder whose windows see only the wall (torso_band finds nothing either)."""
        sc = scene64
        o = {n: i for i, n in enumerate(sc.body.joint_order)}
        depth = sc.depth[1:2].clone()
        u, v = sc.joints_2d[1, o["LEFT_SHOULDER"]].round().long().tolist()
        depth[0, 0, v - 9 : v + 10, u - 9 : u + 10] = float(sc.joints_3d[1, o["TORSO"], 2]) + 1500.0
        j2 = _ends_only(sc.joints_2d[1:2], sc.body)
        res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
        assert not bool(res.inferred[0, 0])
        assert "LEFT_SHOULDER off the body" in res.reasons[0][0] and "TORSO" in res.reasons[0][0]
        assert bool(torch.isnan(res.joints_3d[0, [o["LEFT_SHOULDER"], o["LEFT_ELBOW"]]]).all())

    def test_sideways_hand_still_clamped(self, scene64):
        """A detected hand out of reach at the body's depth (a 2-D, not a depth, error) is not
        off the body: inferred and clamped, as before (test_unreachable_hand_clamped_on_ray)."""
        sc = scene64
        o = {n: i for i, n in enumerate(sc.body.joint_order)}
        j2 = sc.joints_2d[:1].clone()
        depth = sc.depth[:1].clone()
        far = j2[0, o["LEFT_SHOULDER"]] + torch.tensor([90.0, 0.0], dtype=j2.dtype)
        j2[0, o["LEFT_HAND"]] = far
        u, v = far.round().long().tolist()
        depth[0, 0, v - 3 : v + 4, u - 3 : u + 4] = 3300.0
        res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=FAST)
        assert bool(res.inferred[0, 0]) and not bool(res.reachable[0, 0])

    def test_every_output_joint_near_its_limb(self, scene64, results):
        """On the scene: every finite elbow/knee lies a2 from its shoulder/hip and every hand/foot
        within reach + far_depth (the outputs are the detected body's)."""
        sc, res = scene64, results[torch.float64]
        lj = sc.body.limb_joints
        S, E, H = (res.joints_3d[:, lj[:, k]] for k in range(3))
        reach = res.lengths.sum(-1)
        ok = torch.isfinite(H).all(-1)
        assert bool(((H - S).norm(dim=-1)[ok] <= reach[ok] + LiftingSettings().far_depth).all())
        ok = torch.isfinite(E).all(-1)
        assert bool((((E - S).norm(dim=-1) - res.lengths[..., 0])[ok].abs() < 1e-6).all())

    def test_elbow_outside_the_image_is_not_visible(self, scene64):
        """Crop the image so that frame 0's right elbow (17 px beside its shoulder and hand) falls
        outside: its 2-D is NaN (not clamped to the border), its 3-D kept, the reason says so."""
        sc = scene64
        o = {n: i for i, n in enumerate(sc.body.joint_order)}
        E, S, H = o["RIGHT_ELBOW"], o["RIGHT_SHOULDER"], o["RIGHT_HAND"]
        j2 = sc.joints_2d[:1]
        assert float(min(j2[0, S, 0], j2[0, H, 0]) - j2[0, E, 0]) > 15.0  # the scene's layout
        c0 = int(j2[0, E, 0].round()) + 9
        cam = sc.camera
        crop = PinholeCamera(cam.fx, cam.fy, cam.cx - c0, cam.cy, cam.width - c0, cam.height)
        j2c = _ends_only(j2, sc.body) - torch.tensor([float(c0), 0.0], dtype=j2.dtype)
        res = lift_pose(j2c, sc.depth[:1, :, :, c0:].contiguous(), crop, sc.body, spec=sc.spec, settings=FAST)
        assert bool(res.inferred[0, 1])
        assert bool(torch.isfinite(res.joints_3d[0, E]).all())
        assert float(crop.project(res.joints_3d[0, E])[0]) < -0.5  # the IK elbow lies outside the image
        assert bool(torch.isnan(res.joints_2d[0, E]).all())
        assert res.reasons[0][1].startswith("ok") and "RIGHT_ELBOW projects outside the image" in res.reasons[0][1]
        err = (res.joints_3d[0, E] - sc.joints_3d[0, E]).norm()
        assert err < 80.0


def test_lift_pose_on_a_device(device):
    """The lifting on ``device`` (CUDA: the tensor code, the C kernels being CPU only) gives the
    CPU's joints, on ``device``."""
    sc = synthetic_scene(3, seed=4)
    lj = sc.body.limb_joints
    j2 = sc.joints_2d.clone()
    j2[:, lj[:, 1]] = float("nan")
    want = lift_pose(j2, sc.depth, sc.camera, sc.body, spec=sc.spec)
    got = lift_pose(j2.to(device), sc.depth.to(device), sc.camera, sc.body, spec=sc.spec)
    assert got.joints_3d.device.type == device.type and got.q.device.type == device.type
    torch.testing.assert_close(got.joints_3d.cpu(), want.joints_3d, rtol=0, atol=1e-6, equal_nan=True)
    torch.testing.assert_close(got.joints_2d.cpu(), want.joints_2d, rtol=0, atol=1e-6, equal_nan=True)
    assert got.reasons == want.reasons
