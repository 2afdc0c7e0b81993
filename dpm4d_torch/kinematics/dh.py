"""Denavit-Hartenberg forward kinematics of one 6-joint limb (paper §2.5.1, equations 7-8).

A DH table is a tensor ``(..., 6, 4)`` whose rows are ``[theta_offset, d, a, alpha]`` of
the *standard* DH convention (paper eq. 7, lengths in mm, angles in rad):

    A_i(q_i) = Rz(q_i + theta_offset_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i)
    ⁰T_k     = A_1 ··· A_k                                    (eq. 8 for k = 6)

Frame 0 is the limb's base frame (shoulder or hip), frame ``k`` is attached to the end of
link ``k``; joint ``k + 1`` turns about the z axis of frame ``k``. For the limb tables of
``configs/body/*.yaml`` (see :mod:`dpm4d_torch.kinematics.body`): frame 1 shares the base
origin, frame 2's origin is the elbow/knee, frame 3's origin the wrist/ankle centre (where
the axes of joints 4-6 meet), and frame 6 the hand/foot (``d6`` beyond the wrist centre).

Two views of the same kinematics are provided: :func:`forward_kinematics`, a batched
tensor kernel, and :func:`build_chain`, a ``pytorch_kinematics`` chain (used for its
Jacobian and as an independent check). ``pytorch_kinematics`` has no DH builder: each DH
row becomes a revolute frame about z preceded by the fixed part ``Tz(d)·Tx(a)·Rx(alpha)`` of
the row before it, with the theta offset folded into the joint's fixed offset.
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_dh_table, check_finite, check_tensor

__all__ = ["dh_matrices", "forward_kinematics", "build_chain", "DH_COLUMNS"]

#: Column order of a DH table row.
DH_COLUMNS = ("theta_offset", "d", "a", "alpha")


def _dh_matrices(dh: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Equation 7 for every row; ``dh (..., 6, 4)`` broadcast with ``q (B, 6)`` -> ``(B, 6, 4, 4)``."""
    theta = q + dh[..., 0]
    d, a, alpha = dh[..., 1], dh[..., 2], dh[..., 3]
    ct, st = torch.cos(theta), torch.sin(theta)
    ca, sa = torch.cos(alpha), torch.sin(alpha)
    ca, sa, d, a = (torch.broadcast_to(t, theta.shape) for t in (ca, sa, d, a))
    zero, one = torch.zeros_like(theta), torch.ones_like(theta)
    rows = [
        torch.stack([ct, -ca * st, sa * st, a * ct], -1),
        torch.stack([st, ca * ct, -sa * ct, a * st], -1),
        torch.stack([zero, sa, ca, d], -1),
        torch.stack([zero, zero, zero, one], -1),
    ]
    return torch.stack(rows, -2)


def dh_matrices(dh: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """The six link transforms ``^{i-1}A_i(q_i)`` of equation 7.

    Args:
        dh: ``(6, 4)`` or ``(B, 6, 4)`` DH table ``[theta_offset, d, a, alpha]`` (mm, rad), floating.
        q: ``(B, 6)`` joint angles in rad (same dtype as ``dh``).

    Returns:
        ``(B, 6, 4, 4)`` homogeneous transforms, same dtype; ``[:, i]`` maps frame ``i+1``
        coordinates to frame ``i`` coordinates.

    Example:
        >>> dh = torch.zeros(6, 4, dtype=torch.float64); dh[:, 2] = 100.0
        >>> dh_matrices(dh, torch.zeros(1, 6, dtype=torch.float64))[0, 0, 0, 3]
        tensor(100., dtype=torch.float64)
    """
    dh, q = _check_fk_args(dh, q)
    return _dh_matrices(dh, q)


def _forward_kinematics(dh: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    A = _dh_matrices(dh, q)
    B = q.shape[0]
    frames = [torch.eye(4, dtype=q.dtype, device=q.device).expand(B, 4, 4)]
    for i in range(6):
        frames.append(frames[-1] @ A[:, i])
    return torch.stack(frames, 1)


def forward_kinematics(dh: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Batched forward kinematics, equation 8: the poses of frames 0..6 in the base frame.

    Args:
        dh: ``(6, 4)`` (one limb for the whole batch) or ``(B, 6, 4)`` (one table per item)
            DH table ``[theta_offset, d, a, alpha]``, mm and rad, floating.
        q: ``(B, 6)`` joint angles in rad, same dtype as ``dh``.

    Returns:
        ``(B, 7, 4, 4)``: ``[:, k] = ⁰T_k`` (``[:, 0]`` is the identity, ``[:, 6] = ⁰T_6``,
        the end effector), translations in mm, in the limb's base frame.

    Raises:
        ValueError: wrong shapes, dtypes that differ, non-finite values.

    Example:
        >>> dh = torch.tensor([[0, 0, 0, 1.5708], [0, 0, 300, 0], [0, 0, 250, 0],
        ...                    [0, 0, 0, -1.5708], [0, 0, 0, 1.5708], [0, 0, 0, 0]])
        >>> forward_kinematics(dh, torch.zeros(2, 6)).shape
        torch.Size([2, 7, 4, 4])
    """
    dh, q = _check_fk_args(dh, q)
    return _forward_kinematics(dh, q)


def _check_fk_args(dh: object, q: object) -> tuple[torch.Tensor, torch.Tensor]:
    dh = check_dh_table(dh, "dh")
    q = check_tensor(q, "q", ["B", 6], floating=True)
    if q.dtype != dh.dtype:
        raise ValueError(f"q: dtype {q.dtype} differs from dh's {dh.dtype}")
    if dh.dim() == 3 and dh.shape[0] != q.shape[0]:
        raise ValueError(f"dh: batch size {dh.shape[0]} differs from q's {q.shape[0]}")
    check_finite(q, "q")
    return dh, q


def _fixed_part(d: float, a: float, alpha: float, dtype: torch.dtype) -> torch.Tensor:
    """``Tz(d)·Tx(a)·Rx(alpha)`` as a ``(4, 4)`` matrix."""
    c, s = torch.cos(torch.tensor(alpha, dtype=dtype)), torch.sin(torch.tensor(alpha, dtype=dtype))
    m = torch.eye(4, dtype=dtype)
    m[1, 1], m[1, 2], m[2, 1], m[2, 2] = c, -s, s, c
    m[0, 3], m[2, 3] = a, d
    return m


def _rot_z(theta: float, dtype: torch.dtype) -> torch.Tensor:
    c, s = torch.cos(torch.tensor(theta, dtype=dtype)), torch.sin(torch.tensor(theta, dtype=dtype))
    m = torch.eye(4, dtype=dtype)
    m[0, 0], m[0, 1], m[1, 0], m[1, 1] = c, -s, s, c
    return m


def build_chain(dh_table: torch.Tensor, name: str = "limb"):
    """A ``pytorch_kinematics.SerialChain`` equal to :func:`forward_kinematics` of one table.

    Args:
        dh_table: ``(6, 4)`` DH table ``[theta_offset, d, a, alpha]`` (mm, rad), floating;
            the chain has the table's dtype.
        name: prefix of the frame names.

    Returns:
        A serial chain with joints ``{name}_q1 .. {name}_q6`` (revolute about z) and frames
        ``{name}_frame0 .. {name}_frame6`` equal to the DH frames 0..6 (frame 6 is the end
        effector). ``chain.forward_kinematics(q, end_only=False)`` gives them all.

    Example:
        >>> import torch
        >>> chain = build_chain(torch.zeros(6, 4, dtype=torch.float64))
        >>> chain.n_joints
        6
    """
    import pytorch_kinematics as pk

    dh = check_dh_table(dh_table, "dh_table")
    if dh.dim() != 2:
        raise ValueError(f"dh_table: expected one table of shape (6, 4), got {tuple(dh.shape)}")
    dtype = dh.dtype
    rows = dh.detach().cpu().tolist()

    def tf(m: torch.Tensor):
        return pk.Transform3d(matrix=m.unsqueeze(0), dtype=dtype)

    root = pk.Frame(f"{name}_frame0", link=pk.Link(f"{name}_link0"), joint=pk.Joint(dtype=dtype))
    parent = root
    for i, (theta0, d, a, alpha) in enumerate(rows, start=1):
        # The joint frame: turn about z by q_i + theta_offset_i (offset folded in the joint offset).
        joint = pk.Joint(
            f"{name}_q{i}", offset=tf(_rot_z(theta0, dtype)), joint_type="revolute", axis=(0.0, 0.0, 1.0), dtype=dtype
        )
        jframe = pk.Frame(f"{name}_joint{i}", link=pk.Link(f"{name}_jlink{i}"), joint=joint)
        parent.add_child(jframe)
        # The DH frame i: the fixed part of row i after the rotation.
        fixed = pk.Joint(f"{name}_fixed{i}", offset=tf(_fixed_part(d, a, alpha, dtype)), dtype=dtype)
        dframe = pk.Frame(f"{name}_frame{i}", link=pk.Link(f"{name}_link{i}"), joint=fixed)
        jframe.add_child(dframe)
        parent = dframe
    chain = pk.Chain(root, dtype=dtype)
    return pk.SerialChain(chain, f"{name}_frame6", dtype=dtype)
