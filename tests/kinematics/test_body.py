"""Tests of dpm4d_torch.kinematics.body: the posed body in CAD-60 order."""

from __future__ import annotations

import math

import pytest
import torch
import yaml

from dpm4d_torch.kinematics.body import LIMBS, BodyModel, apply_swivel, load_body
from dpm4d_torch.kinematics.dh import forward_kinematics
from dpm4d_torch.paths import CONFIG_DIR

DTYPES = [torch.float32, torch.float64]


def _root(B, dtype, gen):
    """Random torso poses: rotation about a random axis, 2-3 m in front of the camera."""
    from dpm4d_torch.kinematics.body import axis_angle_matrix

    ax = torch.randn(B, 3, generator=gen, dtype=torch.float64)
    ax = ax / ax.norm(dim=-1, keepdim=True)
    ang = torch.rand(B, generator=gen, dtype=torch.float64) * 0.8
    T = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
    T[:, :3, :3] = axis_angle_matrix(ax, ang)
    T[:, :3, 3] = torch.stack([torch.randn(B, generator=gen, dtype=torch.float64) * 200,
                               torch.randn(B, generator=gen, dtype=torch.float64) * 100,
                               2000 + 1000 * torch.rand(B, generator=gen, dtype=torch.float64)], -1)
    return T.to(dtype)


@pytest.fixture(scope="module")
def body():
    return load_body("default")


@pytest.mark.parametrize("dtype", DTYPES)
class TestPose:
    def test_neutral_upright_facing_camera(self, body, dtype):
        root = torch.eye(4, dtype=dtype).unsqueeze(0)
        root[0, 2, 3] = 2500.0
        J = body.pose(root, body.neutral_q(1, dtype))[0]
        assert J.shape == (15, 3) and J.dtype == dtype
        o = {n: i for i, n in enumerate(body.joint_order)}
        # the person's left is on the image right (camera +x); y down: head above feet
        assert J[o["LEFT_SHOULDER"], 0] > J[o["RIGHT_SHOULDER"], 0]
        assert J[o["LEFT_HIP"], 0] > 0 > J[o["RIGHT_HIP"], 0]
        assert J[o["HEAD"], 1] < J[o["NECK"], 1] < J[o["TORSO"], 1] < J[o["LEFT_HIP"], 1] < J[o["LEFT_FOOT"], 1]
        # hanging limbs: elbow straight below the shoulder by a2, hand by a2 + a3
        a2, a3 = body.limb_lengths[0].tolist()
        torch.testing.assert_close(J[o["LEFT_ELBOW"]] - J[o["LEFT_SHOULDER"]],
                                   torch.tensor([0.0, a2, 0.0], dtype=dtype), atol=1e-3, rtol=0)
        torch.testing.assert_close(J[o["LEFT_HAND"]] - J[o["LEFT_SHOULDER"]],
                                   torch.tensor([0.0, a2 + a3, 0.0], dtype=dtype), atol=1e-3, rtol=0)
        torch.testing.assert_close(J[o["TORSO"]], root[0, :3, 3])

    def test_flexion_signs(self, body, dtype):
        root = torch.eye(4, dtype=dtype).unsqueeze(0)
        q = body.neutral_q(1, dtype)
        q[0, 0, 2] = 1.2  # left elbow flexion: forearm forward = towards the camera (-z)
        q[0, 2, 2] = -1.2  # left knee: shin backward (+z)
        q[0, 1, 0] = -0.5  # right arm abduction: elbow to the person's right (image left, -x)
        J = body.pose(root, q)[0]
        o = {n: i for i, n in enumerate(body.joint_order)}
        assert J[o["LEFT_HAND"], 2] < -100 and J[o["LEFT_FOOT"], 2] > 100
        assert J[o["RIGHT_ELBOW"], 0] < J[o["RIGHT_SHOULDER"], 0] - 100

    def test_equals_per_limb_fk(self, body, dtype):
        gen = torch.Generator().manual_seed(0)
        B = 6
        root = _root(B, dtype, gen)
        q = body.sample_q(B, gen, dtype)
        J = body.pose(root, q)
        dh = body.dh_tables(dtype)
        for l in range(4):
            base = root @ body.bases.to(dtype)[l]
            F = base.unsqueeze(1) @ forward_kinematics(dh[l], q[:, l])
            b, m, e = body.limb_joints[l].tolist()
            tol = 1e-8 if dtype == torch.float64 else 1e-2
            torch.testing.assert_close(J[:, b], F[:, 0, :3, 3], atol=tol, rtol=0)
            torch.testing.assert_close(J[:, m], F[:, 2, :3, 3], atol=tol, rtol=0)
            torch.testing.assert_close(J[:, e], F[:, 6, :3, 3], atol=tol, rtol=0)
            # link lengths are preserved in the camera frame
            torch.testing.assert_close((J[:, m] - J[:, b]).norm(dim=-1),
                                       torch.full((B,), body.limb_lengths[l, 0].item(), dtype=dtype), atol=tol, rtol=0)

    def test_swivel_keeps_hand_moves_elbow_on_circle(self, body, dtype):
        gen = torch.Generator().manual_seed(1)
        B = 5
        root = _root(B, dtype, gen)
        q = body.sample_q(B, gen, dtype)
        sw = body.sample_swivel(B, gen, dtype) + 0.3
        J0, J1 = body.pose(root, q), body.pose(root, q, swivel=sw)
        tol = 1e-8 if dtype == torch.float64 else 2e-2
        for l in range(4):
            b, m, e = body.limb_joints[l].tolist()
            torch.testing.assert_close(J1[:, e], J0[:, e], atol=tol, rtol=0)
            torch.testing.assert_close(J1[:, b], J0[:, b], atol=tol, rtol=0)
            torch.testing.assert_close((J1[:, m] - J1[:, b]).norm(dim=-1), (J0[:, m] - J0[:, b]).norm(dim=-1),
                                       atol=tol, rtol=0)
            assert bool(((J1[:, m] - J0[:, m]).norm(dim=-1) > 1.0).all())

    def test_head_rotation(self, body, dtype):
        root = torch.eye(4, dtype=dtype).unsqueeze(0)
        Rh = torch.tensor([[[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]], dtype=dtype)  # 90 deg about x
        J = body.pose(root, body.neutral_q(1, dtype), head_rotation=Rh)[0]
        d = J[0] - J[1]
        torch.testing.assert_close(d, torch.tensor([0.0, 0.0, body.head_from_neck[1].item()], dtype=dtype),
                                   atol=1e-3, rtol=0)

    def test_batched_equals_looped(self, body, dtype):
        gen = torch.Generator().manual_seed(2)
        root, q = _root(4, dtype, gen), body.sample_q(4, gen, dtype)
        J = body.pose(root, q)
        for b in range(4):
            torch.testing.assert_close(J[b : b + 1], body.pose(root[b : b + 1], q[b : b + 1]))

    def test_orientations_are_rotations(self, body, dtype):
        gen = torch.Generator().manual_seed(3)
        R = body.joint_orientations(_root(3, dtype, gen), body.sample_q(3, gen, dtype))
        assert R.shape == (3, 11, 3, 3)
        tol = 1e-10 if dtype == torch.float64 else 1e-5
        torch.testing.assert_close(torch.det(R), torch.ones(3, 11, dtype=dtype), atol=tol, rtol=0)

    def test_errors(self, body, dtype):
        root = torch.eye(4, dtype=dtype).unsqueeze(0)
        with pytest.raises(ValueError, match="q"):
            body.pose(root, torch.zeros(1, 4, 5, dtype=dtype))
        with pytest.raises(ValueError, match="root"):
            body.pose(root.repeat(2, 1, 1), body.neutral_q(1, dtype))
        with pytest.raises(ValueError, match="q"):
            body.pose(root, torch.full((1, 4, 6), float("nan"), dtype=dtype))
        with pytest.raises(ValueError, match="swivel"):
            body.pose(root, body.neutral_q(1, dtype), swivel=torch.zeros(1, 3, dtype=dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_sampling_within_limits(body, dtype):
    gen = torch.Generator().manual_seed(4)
    q = body.sample_q(500, gen, dtype)
    assert q.shape == (500, 4, 6) and q.dtype == dtype
    assert bool(body.within_limits(q).all())
    assert bool(body.within_limits(body.neutral_q(1, dtype)).all())
    q[0, 0, 2] = -0.5  # hyper-extended elbow
    assert not bool(body.within_limits(q)[0, 0]) and bool(body.within_limits(q)[0, 1])
    sw = body.sample_swivel(200, gen, dtype)
    assert bool(((sw >= body.swivel_natural[:, 0].to(dtype)) & (sw <= body.swivel_natural[:, 1].to(dtype))).all())


def test_height_scales_body():
    small, big = load_body("default", height=1500.0), load_body("default", height=1800.0)
    torch.testing.assert_close(big.limb_lengths / small.limb_lengths, torch.full((4, 2), 1.2, dtype=torch.float64))
    ll = torch.tensor([[300.0, 260.0], [300.0, 260.0], [420.0, 410.0], [420.0, 410.0]], dtype=torch.float64)
    torch.testing.assert_close(small.with_limb_lengths(ll).dh_tables()[:, 1:3, 2], ll)


def test_joint_order_matches_cad60():
    body = load_body()
    assert len(body.joint_order) == 15 and body.joint_order[0] == "HEAD" and body.joint_order[-1] == "RIGHT_FOOT"
    try:
        from dpm4d_torch.data.cad60 import JOINT_NAMES
    except ImportError:
        return  # the reader's constant is checked once it exists; FORMAT.md order checked above
    assert tuple(JOINT_NAMES) == tuple(body.joint_order)


def test_bad_config(tmp_path):
    cfg = yaml.safe_load((CONFIG_DIR / "body" / "default.yaml").read_text())
    with pytest.raises(ValueError, match="no body config"):
        load_body("does_not_exist")
    bad = dict(cfg)
    del bad["limb_lengths"]
    with pytest.raises(ValueError, match="limb_lengths"):
        BodyModel.from_config(bad)
    bad = dict(cfg, dh=cfg["dh"][:5])
    with pytest.raises(ValueError, match="dh"):
        BodyModel.from_config(bad)
    bad = dict(cfg, base_rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])
    with pytest.raises(ValueError, match="base_rotation"):
        BodyModel.from_config(bad)
    p = tmp_path / "broken.yaml"
    p.write_text("height: [1, 2\n")
    with pytest.raises(ValueError, match="broken.yaml"):
        load_body(p)


def test_apply_swivel_zero_is_identity():
    gen = torch.Generator().manual_seed(5)
    body = load_body()
    F = forward_kinematics(body.dh_tables()[0], body.sample_q(3, gen)[:, 0])
    torch.testing.assert_close(apply_swivel(F, torch.zeros(3, dtype=torch.float64)), F)
    assert LIMBS == ("left_arm", "right_arm", "left_leg", "right_leg")


def test_chains_are_the_dh_tables():
    """body.chains(): the four limbs as pytorch-kinematics chains equal to eq. 8 of dh_tables()."""
    from dpm4d_torch.kinematics.body import LIMBS
    from dpm4d_torch.kinematics.dh import forward_kinematics

    body = load_body("default")
    chains = body.chains()
    assert len(chains) == 4 and chains is body.chains()
    q = body.sample_q(5, torch.Generator().manual_seed(3))
    for l, limb in enumerate(LIMBS):
        T = chains[l].forward_kinematics_tensor(q[:, l])
        want = forward_kinematics(body.dh_tables()[l], q[:, l])
        for k in range(7):
            torch.testing.assert_close(T[chains[l].frame_to_idx[f"{limb}_frame{k}"]], want[:, k], atol=1e-9, rtol=0)
    other = body.with_limb_lengths(body.limb_lengths * 1.1).chains()
    assert other[0] is not chains[0]
