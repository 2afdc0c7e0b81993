"""Rigid 4x4 homogeneous transforms between camera frames.

Convention: ``T_b_from_a`` (written ``b_from_a``) maps a point given in frame ``a`` to frame
``b``: ``p_b = R @ p_a + t`` with ``T = [[R, t], [0, 0, 0, 1]]``. Points are millimetres.
All functions accept any leading batch dims and broadcast them.
"""

from __future__ import annotations

import torch

from .._validation import broadcast_shape, check_last_dim, check_tensor, check_transform

__all__ = ["make_transform", "invert_transform", "transform_points", "rotation_about_axis"]


def make_transform(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Build homogeneous transforms from rotations and translations.

    Args:
        rotation: ``(..., 3, 3)`` floating rotation matrices.
        translation: ``(..., 3)`` translations in mm, same dtype.

    Returns:
        ``(..., 4, 4)`` transforms ``[[R, t], [0, 0, 0, 1]]`` (leading dims broadcast).

    Example:
        >>> T = make_transform(torch.eye(3), torch.tensor([25.0, 0.0, 0.0]))
        >>> T.shape
        torch.Size([4, 4])
    """
    check_tensor(rotation, "rotation", floating=True, nonempty=False)
    if rotation.dim() < 2 or tuple(rotation.shape[-2:]) != (3, 3):
        raise ValueError(f"rotation: expected shape (..., 3, 3), got {tuple(rotation.shape)}")
    check_last_dim(translation, "translation", 3)
    if translation.dtype != rotation.dtype:
        raise ValueError(f"translation: dtype {translation.dtype} differs from rotation's {rotation.dtype}")
    batch = broadcast_shape(rotation.shape[:-2], translation.shape[:-1], "rotation", "translation")
    out = torch.zeros(*batch, 4, 4, dtype=rotation.dtype, device=rotation.device)
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert_transform(transform: torch.Tensor) -> torch.Tensor:
    """Invert rigid transforms exactly: ``[[R, t]]^-1 = [[R^T, -R^T t]]``.

    Args:
        transform: ``(..., 4, 4)`` rigid transforms (rotation part orthonormal).

    Returns:
        ``(..., 4, 4)`` inverses, same dtype.
    """
    check_transform(transform, "transform")
    rt = transform[..., :3, :3].transpose(-1, -2)
    t = transform[..., :3, 3:]
    out = torch.zeros_like(transform)
    out[..., :3, :3] = rt
    out[..., :3, 3:] = -(rt @ t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(transform: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply transforms to 3-D points: ``p' = R p + t``.

    Args:
        transform: ``(..., 4, 4)`` (``b_from_a``), broadcast against the points' leading dims
            minus their point axis, i.e. ``(B, 4, 4)`` with ``(B, N, 3)`` or ``(4, 4)`` with
            ``(..., 3)``.
        points: ``(..., 3)`` mm in frame ``a``.

    Returns:
        ``(..., 3)`` mm in frame ``b``.
    """
    check_transform(transform, "transform")
    check_last_dim(points, "points", 3)
    nb = transform.dim() - 2
    if nb and tuple(points.shape[:nb]) != tuple(transform.shape[:-2]):
        raise ValueError(
            f"points: leading dims {tuple(points.shape[:nb])} must equal transform's batch dims "
            f"{tuple(transform.shape[:-2])}"
        )
    return _transform_points(transform, points)


def _transform_points(transform: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    # Not kornia.geometry.linalg.transform_points: its homogeneous 4x4 product adds t inside the
    # matrix product (another summation order, last-bit differences) and then divides by w = 1.
    r = transform[..., :3, :3]
    t = transform[..., :3, 3]
    if transform.dim() == 2:
        return points @ r.transpose(-1, -2) + t
    # (B, 4, 4) with (B, ..., 3): flatten the point dims in between.
    b = transform.shape[:-2]
    nb = len(b)
    mid = points.shape[nb:-1]
    flat = points.reshape(*points.shape[:nb], -1, 3)
    out = flat @ r.transpose(-1, -2) + t.unsqueeze(-2)
    return out.reshape(*out.shape[:nb], *mid, 3)


def rotation_about_axis(axis: str, angle: float | torch.Tensor, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """Rotation matrix ``(..., 3, 3)`` about the x, y or z axis by ``angle`` radians (right-handed)."""
    if axis not in ("x", "y", "z"):
        raise ValueError(f"axis: expected 'x', 'y' or 'z', got {axis!r}")
    a = torch.as_tensor(angle, dtype=dtype)
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    if axis == "x":
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "y":
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)
