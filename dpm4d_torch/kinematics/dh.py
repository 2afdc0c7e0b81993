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

Three views of the same kinematics are provided: :func:`forward_kinematics`, a batched
tensor kernel of eq. 8; :func:`build_chain` / :func:`limb_chains`, ``pytorch_kinematics``
chains (the body's limbs on the joint-inference path: their Jacobian for the IK's numerical
check and refinement); and :class:`ChainPoints`, the position of one frame of each of several
chains generated from those chains' own parameters (their fixed offsets and joint axes), the
lifting's candidate evaluator. ``pytorch_kinematics`` has no DH builder: each DH row becomes a
revolute frame about z preceded by the fixed part ``Tz(d)·Tx(a)·Rx(alpha)`` of the row before
it, with the theta offset folded into the joint's fixed offset.

Why :class:`ChainPoints` beside the chains: the lifting scores some 60,000 candidate limbs a
call, and for 15,600 joint vectors ``chain.forward_kinematics_tensor`` takes 37 ms to the
elbow frame (204 ms for all 13 frames, float64, one thread: it multiplies every frame's 4 x 4
matrices) where :class:`ChainPoints` carries one point right to left through the chain's
fixed transforms and joint rotations in under 1 ms. It is tested equal to the chain to 1e-9
mm in float64.
"""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_dh_table, check_finite, check_tensor

__all__ = ["dh_matrices", "forward_kinematics", "build_chain", "limb_chains", "sub_chain", "ChainPoints", "DH_COLUMNS"]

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


#: chains of :func:`limb_chains`, by their tables' values and dtype (built once per process)
_CHAINS: dict = {}


def limb_chains(dh_tables: torch.Tensor, names: Sequence[str] | None = None) -> tuple:
    """One ``pytorch_kinematics.SerialChain`` per DH table (:func:`build_chain`), cached.

    Args:
        dh_tables: ``(L, 6, 4)`` DH tables (e.g. ``BodyModel.dh_tables()``: the body's four
            limbs, ``configs/body/*.yaml``), floating; the chains have its dtype (on the CPU).
        names: ``L`` frame-name prefixes (default ``limb0 .. limb{L-1}``).

    Returns:
        A tuple of ``L`` chains; the same objects for equal tables (the chains are built once).
    """
    dh = check_dh_table(dh_tables, "dh_tables")
    if dh.dim() != 3:
        raise ValueError(f"dh_tables: expected (L, 6, 4), got {tuple(dh.shape)}")
    names = tuple(f"limb{i}" for i in range(dh.shape[0])) if names is None else tuple(names)
    if len(names) != dh.shape[0]:
        raise ValueError(f"names: expected {dh.shape[0]} names, got {len(names)}")
    key = (tuple(dh.detach().cpu().double().flatten().tolist()), dh.dtype, names)
    hit = _CHAINS.get(key)
    if hit is None:
        if len(_CHAINS) > 64:
            _CHAINS.clear()
        hit = _CHAINS[key] = tuple(build_chain(t.cpu(), n) for t, n in zip(dh, names))
    return hit


def _point_tables(chain, frame_name: str) -> tuple[list, list, list]:
    """A serial chain's path to ``frame_name`` as ``(fixed, axes, point)``: per joint on the
    path, the fixed ``(3, 4)`` transform in front of it (the product of the chain's static
    offsets since the previous joint) and its unit axis ``(3,)``; and the frame's origin in
    the last joint's frame. All from the chain's flattened parameters (``_static_offsets``,
    ``joint_indices``, ``axes``, ``parents_indices``), as Python floats (the chain is float64)."""
    if frame_name not in chain.frame_to_idx:
        raise ValueError(f"frame_name: the chain has no frame {frame_name!r}")
    path = chain.parents_indices[chain.frame_to_idx[frame_name]].tolist()
    static = chain._static_offsets.to(torch.float64)
    fixed, axes, joints = [], [], []
    M = torch.eye(4, dtype=torch.float64)
    for f in path:
        M = M @ static[f]
        j = int(chain.joint_indices[f])
        if j >= 0:
            if chain.joint_type_indices[f] != 1:
                raise ValueError(f"chain: joint {j} is not revolute")
            fixed.append(M[:3].tolist())
            axes.append(chain.axes[j].to(torch.float64).tolist())
            joints.append(j)
            M = torch.eye(4, dtype=torch.float64)
    if joints != list(range(len(joints))):
        raise ValueError(f"chain: the joints on the path to {frame_name!r} are not 0..{len(joints) - 1} in order")
    return fixed, axes, M[:3, 3].tolist()


class ChainPoints:
    """The origin of one frame of each of ``L`` serial chains, for batched joint angles.

    ``p(q) = F_1 R_1(q_1) F_2 R_2(q_2) ··· F_n R_n(q_n) · o``: the fixed transforms ``F_i``,
    axes of ``R_i`` and point ``o`` are read from the chains (their static offsets and joint
    axes), so the chains are what this is built from; the kernel only carries the point right
    to left, elementwise in a fixed order (no BLAS reduction: the same bits on every CPU).

    Args:
        chains: ``L`` ``pytorch_kinematics.SerialChain`` of revolute joints (e.g.
            :func:`limb_chains`), whose paths to the frame have the same number ``n`` of joints.
        frame: frame name suffix; chain ``l``'s frame is the one whose name ends with it (e.g.
            ``"_frame2"``: the elbow / knee of :func:`build_chain`'s chains).

    Call: ``q (..., L, K, n)`` rad (``L`` chains, ``K`` samples each), floating ->
    ``(..., L, K, 3)`` in each chain's base frame (mm), same dtype and device.

    Example:
        >>> dh = torch.zeros(1, 6, 4, dtype=torch.float64); dh[0, 1, 2] = 300.0
        >>> elbow = ChainPoints(limb_chains(dh), "_frame2")
        >>> elbow(torch.zeros(1, 1, 2, dtype=torch.float64))[0, 0].tolist()
        [300.0, 0.0, 0.0]
    """

    def __init__(self, chains: Sequence, frame: str):
        tables = []
        for c in chains:
            names = [n for n in c.frame_to_idx if n.endswith(frame)]
            if len(names) != 1:
                raise ValueError(f"frame: expected one frame ending with {frame!r} per chain, got {names}")
            tables.append(_point_tables(c, names[0]))
        n = {len(t[0]) for t in tables}
        if len(n) != 1:
            raise ValueError(f"chains: the paths to {frame!r} have different numbers of joints {sorted(n)}")
        self.joints = n.pop()
        self.chains = len(tables)
        L = self.chains
        # per joint: fixed (3, 4) and axis (3,) as columns over the chains (Python floats), zeros
        # dropped where they are zero for every chain
        self._fixed = [[[[tables[l][0][i][r][c] for l in range(L)] for c in range(4)] for r in range(3)]
                       for i in range(self.joints)]
        self._axes = [[[tables[l][1][i][k] for l in range(L)] for k in range(3)] for i in range(self.joints)]
        self._point = [[tables[l][2][k] for l in range(L)] for k in range(3)]
        self._z = [all(self._axes[i][k] == [float(k == 2)] * L for k in range(3)) for i in range(self.joints)]
        self._cache: dict = {}

    def _const(self, vals: list, like: torch.Tensor) -> torch.Tensor | float | None:
        """``(L, 1)`` constant of ``like``'s dtype (a float where all chains agree; None for 0)."""
        if all(v == vals[0] for v in vals):
            return None if vals[0] == 0.0 else vals[0]
        key = (tuple(vals), like.dtype, like.device)
        t = self._cache.get(key)
        if t is None:
            t = self._cache[key] = torch.tensor(vals, dtype=like.dtype, device=like.device).view(-1, 1)
        return t

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        if q.dim() < 3 or q.shape[-3] != self.chains or q.shape[-1] != self.joints:
            raise ValueError(f"q: expected (..., {self.chains}, K, {self.joints}), got {tuple(q.shape)}")
        # the point's coordinates: None (exactly 0), a float or (L, 1) constant, or a tensor
        x = [self._const(self._point[k], q) for k in range(3)]
        for i in reversed(range(self.joints)):
            c, s = torch.cos(q[..., i]), torch.sin(q[..., i])
            x = self._rotate(x, c, s, i, q)
            F = self._fixed[i]
            x = [_add(_dot([(self._const(F[r][k], q), x[k]) for k in range(3)]), self._const(F[r][3], q))
                 for r in range(3)]
        shape = q.shape[:-1]
        return torch.stack([torch.zeros(shape, dtype=q.dtype, device=q.device) if v is None
                            else torch.as_tensor(v, dtype=q.dtype, device=q.device).expand(shape) for v in x], -1)

    def _rotate(self, x, c, s, i, like):
        """``R(axis_i, q_i) x`` (Rodrigues; about z: the plain 2-D rotation)."""
        x0, x1, x2 = x
        if self._z[i]:
            return [_sub(_mul(x0, c), _mul(x1, s)), _add(_mul(x0, s), _mul(x1, c)), x2]
        k = [self._const(v, like) for v in self._axes[i]]
        dot = _dot([(k[0], x0), (k[1], x1), (k[2], x2)])
        cross = [_sub(_mul(k[1], x2), _mul(k[2], x1)), _sub(_mul(k[2], x0), _mul(k[0], x2)),
                 _sub(_mul(k[0], x1), _mul(k[1], x0))]
        return [_add(_add(_mul(x[r], c), _mul(cross[r], s)), _mul(_mul(k[r], dot), 1 - c)) for r in range(3)]


# Arithmetic on a point's coordinates where None is an exact 0 (constant folding of the chain's
# zeros: a DH chain's fixed transforms are mostly 0 and 1).
def _mul(a, b):
    if a is None or b is None:
        return None
    if isinstance(a, float) and a == 1.0:
        return b
    if isinstance(b, float) and b == 1.0:
        return a
    return a * b


def _add(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return a + b


def _sub(a, b):
    if b is None:
        return a
    if a is None:
        return -b
    return a - b


def _dot(terms):
    """``sum a_k x_k`` in order, the zero terms skipped."""
    out = None
    for a, xk in terms:
        out = _add(out, _mul(a, xk))
    return out


#: sub-chains of :func:`sub_chain`, by (chain identity, frame); the chains of limb_chains live on
_SUB: dict = {}


def sub_chain(chain, frame_name: str):
    """The ``SerialChain`` from ``chain``'s base to its frame ``frame_name`` (e.g. a limb chain
    of :func:`build_chain` cut at ``"{name}_frame3"``, the wrist / ankle centre), cached."""
    import pytorch_kinematics as pk

    key = (id(chain), frame_name)
    hit = _SUB.get(key)
    if hit is None or hit[0] is not chain:
        if frame_name not in chain.frame_to_idx:
            raise ValueError(f"frame_name: the chain has no frame {frame_name!r}")
        if len(_SUB) > 256:
            _SUB.clear()
        hit = _SUB[key] = (chain, pk.SerialChain(chain, frame_name, dtype=chain.dtype))
    return hit[1]
