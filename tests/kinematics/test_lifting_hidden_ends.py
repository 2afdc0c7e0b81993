"""Tests of the lifting's hidden ends: the elbow / knee from the upper segment alone
(``partial_search``) and ends lifted too near their base (``short_arm`` / ``short_leg``)."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.benchmarks.kinematics import synthetic_scene
from dpm4d_torch.kinematics.lifting import LiftingSettings, lift_pose


@pytest.fixture(scope="module")
def scene():
    return synthetic_scene(8, seed=5, dtype=torch.float64)


def _ends_only(joints_2d, body):
    j2 = joints_2d.clone()
    j2[:, body.limb_joints[:, 1]] = float("nan")
    return j2


def _hole(depth, pixel, half):
    u, v = pixel.round().long().tolist()
    depth[0, 0, max(v - half, 0) : v + half + 1, max(u - half, 0) : u + half + 1] = 0.0


def _hidden_foot(sc, f=5):
    o = {n: i for i, n in enumerate(sc.body.joint_order)}
    j2 = _ends_only(sc.joints_2d[f : f + 1], sc.body)
    depth = sc.depth[f : f + 1].clone()
    _hole(depth, j2[0, o["LEFT_FOOT"]], 9)
    return o, j2, depth


class TestUpperSearch:
    def test_default_is_upper(self):
        assert LiftingSettings().partial_search == "upper"

    def test_knee_from_the_thigh_near_the_truth_and_at_thigh_length(self, scene):
        """The hidden foot's leg: the knee from the thigh alone lies one (scaled) thigh length
        from the returned hip, near the true knee, and the foot stays unknown."""
        sc = scene
        o, j2, depth = _hidden_foot(sc)
        res = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings())
        assert bool(res.partial[0, 2]) and not bool(res.inferred[0, 2])
        assert bool(torch.isnan(res.joints_3d[0, o["LEFT_FOOT"]]).all())
        knee, hip = res.joints_3d[0, o["LEFT_KNEE"]], res.joints_3d[0, o["LEFT_HIP"]]
        # the chains' frame 2 scaled by the frame's torso: |knee - hip| = a2 of the lengths used
        torch.testing.assert_close((knee - hip).norm(), res.lengths[0, 2, 0], atol=1e-6, rtol=0)
        err = (knee - sc.joints_3d[5, o["LEFT_KNEE"]]).norm()
        assert err < 100.0, err

    def test_only_hidden_limbs_change(self, scene):
        """The upper search replaces only the hidden ends' limbs: every other joint equals the
        whole-limb search's ("ray") bit for bit."""
        sc = scene
        o, j2, depth = _hidden_foot(sc)
        up = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings())
        ray = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings(partial_search="ray"))
        keep = [j for j in range(15) if j not in (o["LEFT_HIP"], o["LEFT_KNEE"])]
        torch.testing.assert_close(up.joints_3d[:, keep], ray.joints_3d[:, keep], atol=0, rtol=0, equal_nan=True)
        assert bool(ray.partial[0, 2])

    def test_evidence_decides(self, scene):
        """With the depth of the true thigh wiped and a false thigh drawn to the side, the knee
        follows the false thigh: the evidence, not the prior, places it."""
        sc = scene
        o, j2, depth = _hidden_foot(sc)
        base = lift_pose(j2, depth, sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings())
        knee0 = base.joints_3d[0, o["LEFT_KNEE"]]
        hip = base.joints_3d[0, o["LEFT_HIP"]]
        # move the evidence: copy the thigh's depth band 12 px to the person's left (image right)
        d2 = depth.clone()
        hp, kp = sc.joints_2d[5, o["LEFT_HIP"]], sc.joints_2d[5, o["LEFT_KNEE"]]
        v0, v1 = int(hp[1]) + 3, int(kp[1]) + 4
        u0, u1 = int(min(hp[0], kp[0])) - 4, int(max(hp[0], kp[0])) + 5
        band = depth[0, 0, v0:v1, u0:u1].clone()
        d2[0, 0, v0:v1, u0:u1] = 0.0
        d2[0, 0, v0:v1, u0 + 12 : u1 + 12] = band
        moved = lift_pose(j2, d2, sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings())
        if bool(moved.partial[0, 2]):
            knee1 = moved.joints_3d[0, o["LEFT_KNEE"]]
            # the knee moved towards the image right (camera +x) with the evidence
            assert float(knee1[0] - knee0[0]) > 20.0, (knee0, knee1, hip)
        else:  # too little of a thigh left where it could be: no knee at all, never a guess
            assert bool(torch.isnan(moved.joints_3d[0, o["LEFT_KNEE"]]).all())

    def test_setting_checked(self, scene):
        sc = scene
        with pytest.raises(ValueError, match="partial_search"):
            lift_pose(sc.joints_2d[:1], sc.depth[:1], sc.camera, sc.body, spec=sc.spec,
                      settings=LiftingSettings(partial_search="guess"))


class TestShortEnds:
    def test_off_by_default(self):
        st = LiftingSettings()
        assert st.short_arm == 0.0 and st.short_leg == 0.0

    def test_foot_detected_at_the_knee_is_hidden(self, scene):
        """A foot detected on the knee (the detection stopped where the shin was cut) lies
        about one thigh length from the hip, half the leg's reach: with short_leg 0.8 it is no
        end (the reason says so, no foot is output) and the knee comes from the thigh, nearer
        the truth than the IK through the false foot; with 0 the false foot is used."""
        sc = scene
        o = {n: i for i, n in enumerate(sc.body.joint_order)}
        f = 0
        j2 = _ends_only(sc.joints_2d[f : f + 1], sc.body)
        j2[0, o["LEFT_FOOT"]] = sc.joints_2d[f, o["LEFT_KNEE"]]
        truth = sc.joints_3d[f, o["LEFT_KNEE"]]
        on = lift_pose(j2, sc.depth[f : f + 1], sc.camera, sc.body, spec=sc.spec,
                       settings=LiftingSettings(short_leg=0.8))
        off = lift_pose(j2, sc.depth[f : f + 1], sc.camera, sc.body, spec=sc.spec, settings=LiftingSettings())
        assert bool(off.inferred[0, 2]) and not bool(on.inferred[0, 2])
        assert "LEFT_FOOT lifted too near its base" in on.reasons[0][2]
        assert bool(torch.isnan(on.joints_3d[0, o["LEFT_FOOT"]]).all())
        assert bool(on.partial[0, 2])
        e_on = (on.joints_3d[0, o["LEFT_KNEE"]] - truth).norm()
        e_off = (off.joints_3d[0, o["LEFT_KNEE"]] - truth).norm()
        assert e_on < e_off, (e_on, e_off)
        # the other limbs do not see the setting
        for j in (o["LEFT_ELBOW"], o["RIGHT_ELBOW"], o["RIGHT_KNEE"]):
            torch.testing.assert_close(on.joints_3d[0, j], off.joints_3d[0, j], atol=0, rtol=0, equal_nan=True)
