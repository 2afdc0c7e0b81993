"""Self-collisions of a posed polisphere: overlapping spheres of parts that do not touch at an articulation."""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.kinematics.polisphere.rendering import _check_spheres


def collision_pairs(
    centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor, adjacent: torch.Tensor, margin: float = 0.0
) -> torch.Tensor:
    """Which pairs of non-adjacent parts interpenetrate.

    Two parts collide when some sphere of one and some sphere of the other overlap by more
    than ``margin`` mm: ``|c_i - c_j| < r_i + r_j - margin``. Adjacent parts (sharing an
    articulation, ``adjacent[p, q]``) and a part with itself are never reported.

    Args:
        centres: ``(B, S, 3)`` mm; radii: ``(B, S)`` mm; part_id: ``(S,)`` int64.
        adjacent: ``(P, P)`` bool, e.g. ``spec.adjacent``.
        margin: tolerated overlap in mm (>= 0; soft tissue).

    Returns:
        ``(B, P, P)`` bool, symmetric.
    """
    _check_spheres(centres, radii)
    check_tensor(part_id, "part_id", [centres.shape[1]], floating=False)
    check_tensor(adjacent, "adjacent", ["P", "P"], dtypes=(torch.bool,))
    if int(part_id.max()) >= adjacent.shape[0] or int(part_id.min()) < 0:
        raise ValueError(f"part_id: values must lie in [0, {adjacent.shape[0]})")
    return _collision_pairs(centres, radii, part_id, adjacent, float(margin))


def _collision_pairs(centres, radii, part_id, adjacent, margin):
    B = centres.shape[0]
    P = adjacent.shape[0]
    dev = centres.device
    d = torch.cdist(centres, centres)  # (B, S, S)
    lim = radii.unsqueeze(-1) + radii.unsqueeze(-2) - margin
    pid = part_id.to(dev)
    exempt = adjacent.to(dev)[pid][:, pid]  # (S, S)
    hit = (d < lim) & ~exempt
    # reduce sphere pairs to part pairs
    onehot = torch.nn.functional.one_hot(pid, P).to(centres.dtype)  # (S, P)
    counts = onehot.T @ hit.to(centres.dtype) @ onehot  # (B, P, P)
    return counts > 0


def collisions(
    centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor, adjacent: torch.Tensor, margin: float = 0.0
) -> torch.Tensor:
    """``(B,)`` bool: the body has at least one limb-limb collision (see :func:`collision_pairs`).

    Used to reject kinematically possible but physically impossible solutions.
    """
    return collision_pairs(centres, radii, part_id, adjacent, margin).flatten(1).any(1)
