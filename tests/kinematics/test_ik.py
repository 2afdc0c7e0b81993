"""Tests of dpm4d_torch.kinematics.ik: closed-form IK (eqs. 9-16) round trips, branches, reach."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from dpm4d_torch.kinematics.body import apply_swivel, load_body
from dpm4d_torch.kinematics.dh import build_chain, forward_kinematics
from dpm4d_torch.kinematics.ik import (
    check_ik_structure,
    elbow_circle_radius,
    inverse_kinematics,
    orientation_ik,
    position_ik,
    swivel_angle,
)

DTYPES = [torch.float32, torch.float64]
BRANCHES = list(itertools.product((1, -1), repeat=3))


def _wrap(a):
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


@pytest.fixture(scope="module")
def body():
    return load_body("default")


def _table(body, limb, dtype, d6=0.0):
    dh = body.dh_tables(torch.float64)[limb].clone()
    dh[5, 1] = d6
    return dh.to(dtype)


def _random_q(body, limb, n, seed, dtype):
    gen = torch.Generator().manual_seed(seed)
    q = body.sample_q(n, gen, torch.float64, natural=False)[:, limb]
    return q.to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("limb", [0, 1, 2, 3])
class TestRoundTrip:
    def test_end_effector_pose_reproduced_all_branches(self, body, limb, dtype):
        dh = _table(body, limb, dtype, d6=35.0)
        q = _random_q(body, limb, 300, limb, dtype)
        T = forward_kinematics(dh, q)[:, 6]
        tol = 1e-4 if dtype == torch.float64 else 0.5  # mm (float32: 1e-7 relative of ~1 m poses)
        for e, s, w in BRANCHES:
            res = inverse_kinematics(dh, T, elbow=e, shoulder=s, wrist=w)
            assert res.q.dtype == dtype and bool(res.reachable.all())
            T2 = forward_kinematics(dh, res.q)[:, 6]
            assert (T2[:, :3, 3] - T[:, :3, 3]).abs().max() < tol
            assert (T2[:, :3, :3] - T[:, :3, :3]).abs().max() < (1e-9 if dtype == torch.float64 else 1e-3)

    def test_both_elbow_branches_same_end_effector(self, body, limb, dtype):
        dh = _table(body, limb, dtype)
        q = _random_q(body, limb, 100, 20 + limb, dtype)
        p = forward_kinematics(dh, q)[:, 3, :3, 3]
        qa, oka, _ = position_ik(dh, p, elbow=1)
        qb, okb, _ = position_ik(dh, p, elbow=-1)
        z = torch.zeros(100, 3, dtype=dtype)
        Fa = forward_kinematics(dh, torch.cat([qa, z], -1))
        Fb = forward_kinematics(dh, torch.cat([qb, z], -1))
        tol = 1e-8 if dtype == torch.float64 else 0.1
        torch.testing.assert_close(Fa[:, 3, :3, 3], p, atol=tol, rtol=0)
        torch.testing.assert_close(Fb[:, 3, :3, 3], p, atol=tol, rtol=0)
        # elbows differ (mirror images through the base-target line) where the limb is bent
        bent = q[:, 2].abs() > 0.1
        assert bool(((Fa[:, 2, :3, 3] - Fb[:, 2, :3, 3]).norm(dim=-1)[bent] > 1.0).all())
        # and the elbow circle radius formula holds: distance of the elbow from the line
        a2, a3 = dh[1, 2], dh[2, 2]
        u = p / p.norm(dim=-1, keepdim=True)
        e = Fa[:, 2, :3, 3]
        dist = (e - (e * u).sum(-1, keepdim=True) * u).norm(dim=-1)
        torch.testing.assert_close(dist, elbow_circle_radius(a2, a3, p.norm(dim=-1)), atol=tol, rtol=0)


@pytest.mark.parametrize("limb", [0, 1, 2, 3])
def test_true_angles_among_branches_float64(body, limb):
    """The eight closed-form branches contain the generating angles (float64; float32 is
    checked through the reproduced pose, where angle identity is ill-conditioned)."""
    dh = _table(body, limb, torch.float64)
    q = _random_q(body, limb, 200, 10 + limb, torch.float64)
    T = forward_kinematics(dh, q)[:, 6]
    errs = torch.stack([
        _wrap(inverse_kinematics(dh, T, elbow=e, shoulder=s, wrist=w).q - q).abs().amax(-1)
        for e, s, w in BRANCHES
    ])
    assert errs.amin(0).max() < 1e-8


@pytest.mark.parametrize("dtype", DTYPES)
def test_unreachable_flagged_and_clamped_along_ray(body, dtype):
    dh = _table(body, 0, dtype)
    a2, a3 = dh[1, 2].item(), dh[2, 2].item()
    gen = torch.Generator().manual_seed(5)
    d = torch.randn(50, 3, generator=gen, dtype=torch.float64)
    d = d / d.norm(dim=-1, keepdim=True)
    far = (d * (a2 + a3) * 1.5).to(dtype)
    near = (d * abs(a2 - a3) * 0.5).to(dtype)
    ok_pt = (d * (a2 + a3) * 0.7).to(dtype)
    tol = 1e-6 if dtype == torch.float64 else 0.05
    for pts, reach, want in ((far, False, a2 + a3), (near, False, abs(a2 - a3)), (ok_pt, True, None)):
        q, ok, D = position_ik(dh, pts)
        assert bool((ok == reach).all())
        assert bool((D.abs() > 1).all()) != reach
        F = forward_kinematics(dh, torch.cat([q, torch.zeros(50, 3, dtype=dtype)], -1))
        w = F[:, 3, :3, 3]
        if want is None:
            torch.testing.assert_close(w, pts, atol=tol * 100, rtol=0)
        else:
            torch.testing.assert_close(w, d.to(dtype) * want, atol=tol * 100, rtol=0)  # on the base->target ray


@pytest.mark.parametrize("dtype", DTYPES)
def test_wrist_singularity(body, dtype):
    dh = _table(body, 0, dtype)
    q = torch.tensor([[0.2, 0.3, 1.1, 0.4, -math.pi / 2, -0.3]], dtype=dtype)  # theta5 = q5 + pi/2 = 0
    T = forward_kinematics(dh, q)[:, 6]
    res = inverse_kinematics(dh, T)
    assert bool(torch.isfinite(res.q).all())
    tol = 1e-9 if dtype == torch.float64 else 1e-3
    torch.testing.assert_close(forward_kinematics(dh, res.q)[:, 6], T, atol=tol * 1000, rtol=0)


def test_batched_tables_equal_looped(body):
    tables = body.dh_tables()
    gen = torch.Generator().manual_seed(7)
    q = body.sample_q(4, gen)
    dh = tables  # one table per batch item (the four limbs)
    T = forward_kinematics(dh, q[torch.arange(4), torch.arange(4)])[:, 6]
    res = inverse_kinematics(dh, T)
    for b in range(4):
        one = inverse_kinematics(tables[b], T[b : b + 1])
        torch.testing.assert_close(res.q[b : b + 1], one.q)


def test_swivel_angle_recovers_swivel(body):
    gen = torch.Generator().manual_seed(8)
    dh = body.dh_tables()[0]
    q = body.sample_q(50, gen)[:, 0]
    phi = (torch.rand(50, generator=gen, dtype=torch.float64) - 0.5) * 3
    F = forward_kinematics(dh, q)
    Fs = apply_swivel(F, phi)
    got = swivel_angle(F[:, 2, :3, 3], Fs[:, 2, :3, 3], F[:, 6, :3, 3])
    torch.testing.assert_close(got, phi, atol=1e-9, rtol=0)


def test_damped_least_squares_with_pytorch_kinematics_jacobian_agrees(body):
    """Independent check: pytorch-kinematics' Jacobian + damped least squares from a perturbed start
    converges onto the target pose, and to the closed-form solution of the same branch."""
    dh = _table(body, 0, torch.float64, d6=30.0)
    chain = build_chain(dh)
    gen = torch.Generator().manual_seed(9)
    q_true = body.sample_q(20, gen)[:, 0]
    T = forward_kinematics(dh, q_true)[:, 6]
    branches = torch.stack([inverse_kinematics(dh, T, elbow=e, shoulder=s, wrist=w).q for e, s, w in BRANCHES])
    q = q_true + 0.15 * torch.randn(q_true.shape, generator=gen, dtype=torch.float64)
    lam = 1.0
    for _ in range(60):
        J, Tc = chain.jacobian(q, ret_eef_pose=True)
        ep = T[:, :3, 3] - Tc[:, :3, 3]
        Rc, Rt = Tc[:, :3, :3], T[:, :3, :3]
        er = 0.5 * sum(torch.cross(Rc[:, :, i], Rt[:, :, i], dim=-1) for i in range(3))
        e = torch.cat([ep, er * 300.0], -1)  # rotation error weighted like 300 mm of lever
        W = torch.diag(torch.tensor([1.0, 1.0, 1.0, 300.0, 300.0, 300.0], dtype=torch.float64))
        Jw = W @ J
        dq = Jw.transpose(1, 2) @ torch.linalg.solve(Jw @ Jw.transpose(1, 2) + lam * torch.eye(6, dtype=torch.float64),
                                                     e.unsqueeze(-1))
        q = q + dq.squeeze(-1)
    Tn = forward_kinematics(dh, q)[:, 6]
    assert (Tn[:, :3, 3] - T[:, :3, 3]).abs().max() < 1e-4
    # the numerical solution is one of the closed-form branches
    assert _wrap(q.unsqueeze(0) - branches).abs().amax(-1).amin(0).max() < 1e-5


def test_structure_and_input_errors(body):
    dh = body.dh_tables()[0]
    bad = dh.clone()
    bad[3, 3] = 0.0
    with pytest.raises(ValueError, match="alpha4"):
        check_ik_structure(bad)
    bad = dh.clone()
    bad[0, 2] = 10.0
    with pytest.raises(ValueError, match="a1"):
        inverse_kinematics(bad, torch.eye(4, dtype=torch.float64).unsqueeze(0))
    with pytest.raises(ValueError, match="target"):
        position_ik(dh, torch.tensor([[float("nan"), 0.0, 0.0]], dtype=torch.float64))
    with pytest.raises(ValueError, match="elbow"):
        position_ik(dh, torch.ones(1, 3, dtype=torch.float64), elbow=0)
    with pytest.raises(ValueError, match="dtype"):
        position_ik(dh, torch.ones(1, 3, dtype=torch.float32))
    with pytest.raises(ValueError, match="R06"):
        orientation_ik(dh, torch.zeros(2, 3, dtype=torch.float64), torch.zeros(1, 3, 3, dtype=torch.float64))


def test_refine_position_ik_on_the_chain_jacobian(body):
    """refine_position_ik (damped least squares on the limb chain's Jacobian) from a perturbed start
    reaches the wrist centre and lands on one of the closed form's position branches."""
    from dpm4d_torch.kinematics.dh import limb_chains, sub_chain
    from dpm4d_torch.kinematics.ik import refine_position_ik

    dh = body.dh_tables(torch.float64)
    wrist = sub_chain(limb_chains(dh)[1], "limb1_frame3")
    gen = torch.Generator().manual_seed(10)
    q_true = body.sample_q(30, gen)[:, 1, :3]
    target = forward_kinematics(dh[1], torch.cat([q_true, torch.zeros_like(q_true)], -1))[:, 3, :3, 3]
    start = q_true + 0.2 * torch.randn(q_true.shape, generator=gen, dtype=torch.float64)
    q, res = refine_position_ik(wrist, start, target, iterations=50)
    assert res.max() < 1e-6
    reached = forward_kinematics(dh[1], torch.cat([q, torch.zeros_like(q)], -1))[:, 3, :3, 3]
    torch.testing.assert_close(reached, target, atol=1e-6, rtol=0)
    branches = torch.stack([position_ik(dh[1], target, elbow=e, shoulder=s)[0] for e in (1, -1) for s in (1, -1)])
    assert _wrap(q.unsqueeze(0) - branches).abs().amax(-1).amin(0).max() < 1e-5
    # a start already on the target does not move; float32 in, float32 out
    q2, res2 = refine_position_ik(wrist, q_true, target)
    assert torch.equal(q2, q_true) and res2.max() < 1e-9
    q3, _ = refine_position_ik(wrist, start.float(), target.float())
    assert q3.dtype == torch.float32
    with pytest.raises(ValueError, match="q"):
        refine_position_ik(wrist, start[:, :2], target)
    with pytest.raises(ValueError, match="damping"):
        refine_position_ik(wrist, start, target, damping=0.0)


def test_refine_position_ik_on_a_device(body, device):
    """Inputs on ``device``: the chain (built on the CPU) computes there, the answer comes back on
    ``device``, equal to the CPU's."""
    from dpm4d_torch.kinematics.dh import limb_chains, sub_chain
    from dpm4d_torch.kinematics.ik import refine_position_ik

    dh = body.dh_tables(torch.float64)
    wrist = sub_chain(limb_chains(dh)[0], "limb0_frame3")
    gen = torch.Generator().manual_seed(11)
    q_true = body.sample_q(8, gen)[:, 0, :3]
    target = forward_kinematics(dh[0], torch.cat([q_true, torch.zeros_like(q_true)], -1))[:, 3, :3, 3]
    start = q_true + 0.1 * torch.randn(q_true.shape, generator=gen, dtype=torch.float64)
    want_q, want_res = refine_position_ik(wrist, start, target, iterations=20)
    q, res = refine_position_ik(wrist, start.to(device), target.to(device), iterations=20)
    assert q.device.type == device.type and res.device.type == device.type
    assert torch.equal(q.cpu(), want_q) and torch.equal(res.cpu(), want_res)
