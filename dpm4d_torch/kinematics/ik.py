"""Closed-form inverse kinematics of a 6-joint DH limb (paper eqs. 9-16, corrected).

The closed form holds for tables of the structure of ``configs/body/*.yaml`` (rows
``[theta_offset, d, a, alpha]``, standard DH, see :mod:`dpm4d_torch.kinematics.dh`):

    row 1: a1 = d1 = 0, alpha1 = +pi/2     (q1 turns the limb plane about the base z axis)
    row 2: d2 = 0, alpha2 = 0, a2           (upper arm / thigh)
    row 3: d3 = 0, a3, any alpha3            (forearm / shin; frame 3 origin = wrist centre)
    rows 4-6: a = 0, d4 = d5 = 0, alpha4 = -pi/2, alpha5 = +pi/2, alpha6 = 0, any d6
              (a spherical Z-Y-Z wrist/ankle; frame 6 = d6 beyond the wrist centre)

Any theta offsets. Position (eqs. 9-11, with the notes' corrections, ``theta_i = q_i +
theta_offset_i``), for the wrist centre ``(x, y, z)`` in the base frame:

    theta1 = atan2(y, x)            (+ pi on the "shoulder = -1" branch, then r = -sqrt(x²+y²))
    D      = (x² + y² + z² - a2² - a3²) / (2 a2 a3),   clamped to [-1, 1] (unreachable -> flag)
    theta3 = atan2(elbow · sqrt(1 - D²), D)            (elbow = ±1: the two elbow branches)
    theta2 = atan2(z, r) - atan2(a3 sin theta3, a2 + a3 cos theta3)

Orientation (eqs. 12-16 with atan2): ``³R₆ = (⁰R₃)ᵀ ⁰R₆`` and, for this wrist,
``r13 = c4 s5, r23 = s4 s5, r33 = c5, r31 = -s5 c6, r32 = s5 s6``:

    theta5 = atan2(wrist · sqrt(r13² + r23²), r33)
    theta4 = atan2(wrist · r23, wrist · r13),   theta6 = atan2(wrist · r32, -wrist · r31)

At the wrist singularity (s5 = 0) only theta4 ± theta6 is fixed: theta4 is set to 0 and
``theta6 = atan2(r21, r22)``. With a clamped ``D`` the solution is the pose nearest the
target along the base -> target ray (fully stretched or fully folded limb).

:func:`refine_position_ik` is the numerical counterpart: damped least squares on a
``pytorch_kinematics`` chain's Jacobian (the limb chains of
:func:`~dpm4d_torch.kinematics.dh.limb_chains`), which the lifting uses to check the closed
form's joints against the chain and to refine them where they miss the target.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from dpm4d_torch._validation import check_dh_table, check_finite, check_last_dim, check_tensor, check_transform
from dpm4d_torch.kinematics.dh import _forward_kinematics

__all__ = [
    "IKResult",
    "check_ik_structure",
    "position_ik",
    "orientation_ik",
    "inverse_kinematics",
    "swivel_angle",
    "elbow_circle_radius",
    "refine_position_ik",
]

_HALF_PI = math.pi / 2


class IKResult(NamedTuple):
    """Result of :func:`inverse_kinematics`.

    Attributes:
        q: ``(B, 6)`` joint angles rad, wrapped to ``(-pi, pi]``.
        reachable: ``(B,)`` bool; ``False`` where ``|D| > 1`` and ``q`` reaches the nearest
            point along the base -> target ray instead.
        D: ``(B,)`` the unclamped cosine of theta3 (eq. 10 corrected).
    """

    q: torch.Tensor
    reachable: torch.Tensor
    D: torch.Tensor


def check_ik_structure(dh: torch.Tensor, name: str = "dh", tol: float = 1e-6) -> torch.Tensor:
    """Check that a DH table ``(6, 4)`` / ``(B, 6, 4)`` has the structure the closed form needs.

    Raises:
        ValueError: naming the row and parameter that breaks the structure (module docstring).
    """
    dh = check_dh_table(dh, name)
    want = {  # (row, column) -> value; columns: 0 theta_offset, 1 d, 2 a, 3 alpha
        (0, 1): 0.0, (0, 2): 0.0, (0, 3): _HALF_PI,
        (1, 1): 0.0, (1, 3): 0.0,
        (2, 1): 0.0,
        (3, 1): 0.0, (3, 2): 0.0, (3, 3): -_HALF_PI,
        (4, 1): 0.0, (4, 2): 0.0, (4, 3): _HALF_PI,
        (5, 2): 0.0, (5, 3): 0.0,
    }
    cols = ("theta_offset", "d", "a", "alpha")
    keys = list(want)
    r_idx = torch.tensor([k[0] for k in keys], device=dh.device)
    c_idx = torch.tensor([k[1] for k in keys], device=dh.device)
    target = torch.tensor([want[k] for k in keys], dtype=dh.dtype, device=dh.device)
    bad = ((dh[..., r_idx, c_idx] - target).abs() > tol).reshape(-1, len(keys)).any(0)
    if bool(bad.any()):  # one check in the common case; name the first offending entry
        i = int(torch.nonzero(bad)[0])
        (r, c), v = keys[i], target[i].item()
        got = dh[..., r, c].flatten()[0].item()
        raise ValueError(
            f"{name}: closed-form IK needs {cols[c]}{r + 1} = {v:.6g}, got {got:.6g} "
            "(see dpm4d_torch.kinematics.ik for the table structure)"
        )
    if bool((dh[..., 1:3, 2] <= 0).any()):
        raise ValueError(f"{name}: link lengths a2 and a3 must be positive mm")
    return dh


def _wrap(a: torch.Tensor) -> torch.Tensor:
    """Wrap angles to (-pi, pi]."""
    return math.pi - torch.remainder(math.pi - a, 2 * math.pi)


def _position_ik(dh, p, elbow, shoulder):
    """Eqs. 9-11 for wrist centres ``p (B, 3)``; ``dh`` (6, 4) or (B, 6, 4). -> theta-free q (B, 3), ok, D."""
    a2, a3 = dh[..., 1, 2], dh[..., 2, 2]
    x, y, z = p.unbind(-1)
    rho = torch.sqrt(x * x + y * y)
    D = (x * x + y * y + z * z - a2 * a2 - a3 * a3) / (2 * a2 * a3)
    ok = D.abs() <= 1 + 1e-12
    Dc = D.clamp(-1.0, 1.0)
    s3 = elbow * torch.sqrt((1 - Dc * Dc).clamp_min(0))
    th3 = torch.atan2(s3, Dc)
    th1 = torch.atan2(y, x) + torch.where(shoulder > 0, torch.zeros_like(x), torch.full_like(x, math.pi))
    r = shoulder * rho
    th2 = torch.atan2(z, r) - torch.atan2(a3 * s3, a2 + a3 * Dc)
    th = torch.stack([th1, th2, th3], -1)
    q = _wrap(th - dh[..., :3, 0])
    return q, ok, D


def _rotation_03(dh, q123):
    """⁰R₃ in closed form for the structure above: Rz(θ1)·Rx(π/2)·Rz(θ2 + θ3)·Rx(α3)."""
    th1 = q123[..., 0] + dh[..., 0, 0]
    th23 = q123[..., 1] + q123[..., 2] + dh[..., 1, 0] + dh[..., 2, 0]
    c1, s1, c, s = torch.cos(th1), torch.sin(th1), torch.cos(th23), torch.sin(th23)
    ca, sa = torch.cos(dh[..., 2, 3]), torch.sin(dh[..., 2, 3])
    # M = Rz(θ23)·Rx(α3); Rx(π/2)·M has rows (M0, -M2, M1); then Rz(θ1) mixes rows 0 and 1.
    m0 = (c, -s * ca, s * sa)
    m1 = (s, c * ca, -c * sa)
    m2 = (torch.zeros_like(c), sa.expand_as(c), ca.expand_as(c))
    r0 = [c1 * a + s1 * b for a, b in zip(m0, m2)]
    r1 = [s1 * a - c1 * b for a, b in zip(m0, m2)]
    r2 = list(m1)
    return torch.stack([torch.stack(r0, -1), torch.stack(r1, -1), torch.stack(r2, -1)], -2)


def _orientation_ik(dh, q123, R06, wrist):
    """Eqs. 12-16: q4..q6 (B, 3) for the rotation ``R06 (B, 3, 3)`` and the arm angles ``q123``."""
    R03 = _rotation_03(dh, q123)
    R = R03.transpose(-1, -2) @ R06
    r13, r23, r33 = R[:, 0, 2], R[:, 1, 2], R[:, 2, 2]
    r31, r32 = R[:, 2, 0], R[:, 2, 1]
    r21, r22 = R[:, 1, 0], R[:, 1, 1]
    s5 = torch.sqrt(r13 * r13 + r23 * r23)
    th5 = torch.atan2(wrist * s5, r33)
    sing = s5 < 1e-10
    th4 = torch.where(sing, torch.zeros_like(s5), torch.atan2(wrist * r23, wrist * r13))
    th6 = torch.where(sing, torch.atan2(r21, r22), torch.atan2(wrist * r32, -wrist * r31))
    th = torch.stack([th4, th5, th6], -1)
    return _wrap(th - dh[..., 3:, 0])


def _branch(value, name: str, like: torch.Tensor) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        v = check_tensor(value, name, [like.shape[0]])
        if not bool(((v == 1) | (v == -1)).all()):
            raise ValueError(f"{name}: branch values must be +1 or -1")
        return v.to(like.dtype)
    if value not in (1, -1):
        raise ValueError(f"{name}: expected +1 or -1 (or a (B,) tensor of them), got {value!r}")
    return torch.full((like.shape[0],), float(value), dtype=like.dtype, device=like.device)


def _check_dh_batch(dh: torch.Tensor, x: torch.Tensor, name: str) -> None:
    if dh.dtype != x.dtype:
        raise ValueError(f"{name}: dtype {x.dtype} differs from dh's {dh.dtype}")
    if dh.dim() == 3 and dh.shape[0] != x.shape[0]:
        raise ValueError(f"dh: batch size {dh.shape[0]} differs from {name}'s {x.shape[0]}")


def position_ik(
    dh: torch.Tensor, target: torch.Tensor, elbow: int | torch.Tensor = 1, shoulder: int | torch.Tensor = 1
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joints 1-3 placing the wrist centre (frame 3 origin) at ``target`` (eqs. 9-11, corrected).

    Args:
        dh: ``(6, 4)`` or ``(B, 6, 4)`` DH table of the structure above (mm, rad).
        target: ``(B, 3)`` wrist centre in the limb's base frame, mm, same dtype.
        elbow: +1 / -1 (or ``(B,)``): the sign of sin(theta3), the two elbow branches.
        shoulder: +1 / -1 (or ``(B,)``): theta1 = atan2(y, x) or that + pi.

    Returns:
        ``q123 (B, 3)`` rad in ``(-pi, pi]``, ``reachable (B,)`` bool, ``D (B,)`` unclamped.

    Example:
        >>> from dpm4d_torch.kinematics.body import load_body
        >>> dh = load_body().dh_tables()[0]
        >>> q, ok, D = position_ik(dh, torch.tensor([[400.0, 0.0, 100.0]], dtype=torch.float64))
        >>> bool(ok)
        True
    """
    dh = check_ik_structure(dh)
    target = check_tensor(target, "target", ["B", 3], floating=True)
    check_finite(target, "target")
    _check_dh_batch(dh, target, "target")
    return _position_ik(dh, target, _branch(elbow, "elbow", target), _branch(shoulder, "shoulder", target))


def orientation_ik(
    dh: torch.Tensor, q123: torch.Tensor, R06: torch.Tensor, wrist: int | torch.Tensor = 1
) -> torch.Tensor:
    """Joints 4-6 giving the end-effector rotation ``R06`` (eqs. 12-16 with atan2).

    Args:
        dh: ``(6, 4)`` or ``(B, 6, 4)`` DH table of the structure above.
        q123: ``(B, 3)`` joints 1-3 rad (e.g. from :func:`position_ik`).
        R06: ``(B, 3, 3)`` end-effector rotation in the base frame.
        wrist: +1 / -1 (or ``(B,)``): the sign of sin(theta5), the two wrist branches.

    Returns:
        ``(B, 3)`` rad in ``(-pi, pi]``.
    """
    dh = check_ik_structure(dh)
    q123 = check_tensor(q123, "q123", ["B", 3], floating=True)
    R06 = check_tensor(R06, "R06", [q123.shape[0], 3, 3], floating=True)
    check_finite(q123, "q123")
    check_finite(R06, "R06")
    _check_dh_batch(dh, q123, "q123")
    return _orientation_ik(dh, q123, R06.to(q123.dtype), _branch(wrist, "wrist", q123))


def _inverse_kinematics(dh, T, elbow, shoulder, wrist):
    R06 = T[:, :3, :3]
    pc = T[:, :3, 3] - dh[..., 5, 1].unsqueeze(-1) * R06[:, :, 2]
    q123, ok, D = _position_ik(dh, pc, elbow, shoulder)
    q456 = _orientation_ik(dh, q123, R06, wrist)
    return IKResult(torch.cat([q123, q456], -1), ok, D)


def inverse_kinematics(
    dh: torch.Tensor,
    target: torch.Tensor,
    elbow: int | torch.Tensor = 1,
    shoulder: int | torch.Tensor = 1,
    wrist: int | torch.Tensor = 1,
) -> IKResult:
    """Closed-form IK of one limb for end-effector poses (paper eqs. 9-16, corrected).

    Args:
        dh: ``(6, 4)`` or ``(B, 6, 4)`` DH table of the structure in the module docstring.
        target: ``(B, 4, 4)`` end-effector pose ⁰T₆ in the limb's base frame (mm), same dtype.
        elbow, shoulder, wrist: branch signs (+1 / -1 or ``(B,)`` tensors), see
            :func:`position_ik` and :func:`orientation_ik`.

    Returns:
        :class:`IKResult` ``(q (B, 6), reachable (B,), D (B,))``; ``forward_kinematics(dh, q)``
        reproduces ``target`` wherever ``reachable`` (up to rounding); elsewhere the wrist
        centre lands on the base -> wrist-centre ray at distance ``a2 + a3`` (or ``|a2 - a3|``).

    Example:
        >>> from dpm4d_torch.kinematics.body import load_body
        >>> from dpm4d_torch.kinematics.dh import forward_kinematics
        >>> dh = load_body().dh_tables()[0]
        >>> q = torch.tensor([[0.3, 0.4, 1.0, 0.1, 0.2, 0.3]], dtype=torch.float64)
        >>> res = inverse_kinematics(dh, forward_kinematics(dh, q)[:, 6])
        >>> torch.allclose(res.q, q)
        True
    """
    dh = check_ik_structure(dh)
    target = check_transform(target, "target")
    if target.dim() != 3:
        raise ValueError(f"target: expected shape (B, 4, 4), got {tuple(target.shape)}")
    _check_dh_batch(dh, target, "target")
    like = target[:, 0, 0]
    return _inverse_kinematics(
        dh, target, _branch(elbow, "elbow", like), _branch(shoulder, "shoulder", like), _branch(wrist, "wrist", like)
    )


def swivel_angle(elbow_from: torch.Tensor, elbow_to: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """Signed angle (rad) turning ``elbow_from`` into ``elbow_to`` about the unit ``axis``.

    Args:
        elbow_from, elbow_to: ``(..., 3)`` elbow positions relative to the base origin (mm).
        axis: ``(..., 3)`` base -> end-effector direction (normalised here).

    Returns:
        ``(...)`` rad in ``(-pi, pi]``: the swivel of :func:`dpm4d_torch.kinematics.body.apply_swivel`
        that maps the first elbow onto the second (0 where either lies on the axis).
    """
    for x, n in ((elbow_from, "elbow_from"), (elbow_to, "elbow_to"), (axis, "axis")):
        check_last_dim(x, n, 3)
    u = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    a = elbow_from - (elbow_from * u).sum(-1, keepdim=True) * u
    b = elbow_to - (elbow_to * u).sum(-1, keepdim=True) * u
    return torch.atan2((torch.cross(a, b, dim=-1) * u).sum(-1), (a * b).sum(-1))


def elbow_circle_radius(a2: torch.Tensor, a3: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """Radius (mm) of the circle of elbows for a shoulder-hand ``distance``: a2·a3·sin(q3)/distance.

    All arguments broadcast, mm. 0 where the distance is out of reach (clamped, straight or folded limb).
    """
    D = ((distance * distance - a2 * a2 - a3 * a3) / (2 * a2 * a3)).clamp(-1, 1)
    return a2 * a3 * torch.sqrt((1 - D * D).clamp_min(0)) / distance.clamp_min(1e-300)


def refine_position_ik(
    chain, q: torch.Tensor, target: torch.Tensor, iterations: int = 20, damping: float = 1.0, tol: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint angles placing a chain's end frame at ``target``: damped least squares from ``q``.

    Each step solves ``(J Jᵀ + damping² I) y = e``, ``dq = Jᵀ y`` with ``J`` the position rows
    of the chain's geometric Jacobian (``chain.jacobian``) and ``e`` the position error; items
    within ``tol`` mm stop moving.

    Args:
        chain: a ``pytorch_kinematics.SerialChain`` of ``n`` joints whose end frame is the
            point to place (e.g. :func:`~dpm4d_torch.kinematics.dh.sub_chain` of a limb chain at
            its ``_frame3``, the wrist / ankle centre).
        q: ``(N, n)`` start rad (e.g. the closed form's), floating.
        target: ``(N, 3)`` mm in the chain's base frame.
        iterations: at most this many steps. damping: mm (> 0). tol: mm.

    Returns:
        ``q (N, n)`` and the residual ``|FK(q) - target| (N,)`` mm, both of ``q``'s dtype; the
        chain computes in its own dtype.

    Example:
        >>> from dpm4d_torch.kinematics.body import load_body
        >>> from dpm4d_torch.kinematics.dh import limb_chains, sub_chain
        >>> wrist = sub_chain(limb_chains(load_body().dh_tables())[0], "limb0_frame3")
        >>> target = torch.tensor([[300.0, 50.0, 100.0]], dtype=torch.float64)
        >>> q, res = refine_position_ik(wrist, torch.tensor([[0.1, 0.2, 1.0]], dtype=torch.float64), target)
        >>> bool(res < 1e-6)
        True
    """
    q = check_tensor(q, "q", ["N", chain.n_joints], floating=True)
    target = check_tensor(target, "target", [q.shape[0], 3], floating=True)
    check_finite(q, "q")
    check_finite(target, "target")
    if not float(damping) > 0:
        raise ValueError(f"damping: expected a positive number of mm, got {damping}")
    # on the chain's own dtype and device (the body's chains are built once, on the CPU): a few
    # rows of CUDA input go there and back
    cd, cdev = chain.dtype, chain.device
    x, t = q.to(device=cdev, dtype=cd), target.to(device=cdev, dtype=cd)
    eye = float(damping) ** 2 * torch.eye(3, dtype=cd, device=cdev)
    for _ in range(max(int(iterations), 0) + 1):
        J, T = chain.jacobian(x, ret_eef_pose=True)
        e = t - T[:, :3, 3]
        res = e.norm(dim=-1)
        active = res > tol
        if not bool(active.any()) or _ == iterations:
            break
        Jp = J[:, :3]
        y = torch.linalg.solve(Jp @ Jp.transpose(1, 2) + eye, e.unsqueeze(-1))
        x = torch.where(active.unsqueeze(-1), x + (Jp.transpose(1, 2) @ y).squeeze(-1), x)
    return x.to(device=q.device, dtype=q.dtype), res.to(device=q.device, dtype=q.dtype)
