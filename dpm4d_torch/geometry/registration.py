"""Depth-to-RGB registration (paper §2.3.2 and Figure 2 (c), Algorithm 1 line 9).

Each depth pixel with a reading is lifted to a 3-D point in the depth camera's frame
(pinhole back-projection, ``camera.py``), moved to the RGB camera's frame by the rigid
``rgb_from_depth`` transform, projected into the RGB image and splatted to the nearest RGB
pixel (``floor(u + 0.5)``, ``floor(v + 0.5)``) with a z-buffer: where several depth pixels
land on one RGB pixel the nearest surface (smallest z in the RGB frame) wins. RGB pixels
that receive nothing stay 0 ("no reading"). The value written is the point's z in the
**RGB** camera's frame, i.e. the depth as seen from the RGB camera, in mm.

All functions are batched over ``B`` and run in the input's dtype and device (float64 is the
exact reference; float32 gives the same pixels up to rounding at exact half-pixel ties).
"""

from __future__ import annotations

import torch

from .._validation import check_depth, check_last_dim, check_transform
from .camera import AffineProjection, PinholeCamera
from .rigid import _transform_points

__all__ = ["depth_to_points", "splat_depth", "register_depth"]

_CAMERAS = (PinholeCamera, AffineProjection)


def _check_camera(camera: object, name: str) -> None:
    if not isinstance(camera, _CAMERAS):
        raise ValueError(f"{name}: expected a PinholeCamera or AffineProjection, got {type(camera).__name__}")


def _check_out_size(out_size: object) -> tuple[int, int]:
    if (
        not isinstance(out_size, (tuple, list))
        or len(out_size) != 2
        or any(isinstance(s, bool) or not isinstance(s, int) or s < 1 for s in out_size)
    ):
        raise ValueError(f"out_size: expected (H, W) positive ints, got {out_size!r}")
    return int(out_size[0]), int(out_size[1])


def depth_to_points(depth: torch.Tensor, camera: PinholeCamera | AffineProjection) -> torch.Tensor:
    """Back-project every pixel of a depth map (pixel + depth → 3-D camera point).

    Args:
        depth: ``(B, 1, H, W)`` floating mm, 0 = no reading; ``H, W`` must be the camera's size.
        camera: the depth camera.

    Returns:
        ``(B, H, W, 3)`` points mm in the camera's frame (x right, y down, z forward), same
        dtype; pixels without a reading give ``(.., .., 0)`` points (mask them with ``depth > 0``).
    """
    depth = check_depth(depth, "depth")
    _check_camera(camera, "camera")
    if tuple(depth.shape[-2:]) != (camera.height, camera.width):
        raise ValueError(
            f"depth: spatial size {tuple(depth.shape[-2:])} differs from the camera's (H, W) = "
            f"{(camera.height, camera.width)}"
        )
    return _depth_to_points(depth, camera)


def _depth_to_points(depth: torch.Tensor, camera: PinholeCamera | AffineProjection) -> torch.Tensor:
    grid = camera.pixel_grid(depth.dtype, depth.device)  # (H, W, 2)
    return camera.backproject(grid.expand(depth.shape[0], -1, -1, -1), depth[:, 0])


def splat_depth(
    points: torch.Tensor,
    camera: PinholeCamera | AffineProjection,
    out_size: tuple[int, int] | None = None,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Z-buffer render of point clouds: the nearest point per pixel wins, empty pixels 0.

    Args:
        points: ``(B, N, 3)`` floating mm in ``camera``'s frame.
        camera: the camera to render into.
        out_size: ``(H, W)``; default the camera's ``(height, width)``.
        valid: optional ``(B, N)`` bool, points to use (others ignored).

    Returns:
        ``(B, 1, H, W)`` z (mm) of the nearest point landing on each pixel (rounded to the
        nearest pixel centre), 0 where none; points with ``z <= 0`` or outside are dropped.
    """
    check_last_dim(points, "points", 3)
    if points.dim() != 3:
        raise ValueError(f"points: expected shape (B, N, 3), got {tuple(points.shape)}")
    _check_camera(camera, "camera")
    h, w = _check_out_size(out_size if out_size is not None else (camera.height, camera.width))
    if valid is not None:
        if not isinstance(valid, torch.Tensor) or valid.dtype != torch.bool or tuple(valid.shape) != tuple(points.shape[:2]):
            raise ValueError(f"valid: expected a bool tensor of shape {tuple(points.shape[:2])}")
    return _splat(points, camera, h, w, valid)


def _splat(
    points: torch.Tensor, camera: PinholeCamera | AffineProjection, h: int, w: int, valid: torch.Tensor | None
) -> torch.Tensor:
    b = points.shape[0]
    z = points[..., 2]
    if isinstance(camera, PinholeCamera):
        zs = torch.where(z > 0, z, torch.ones_like(z))
        u = camera.fx * points[..., 0] / zs + camera.cx
        v = camera.fy * points[..., 1] / zs + camera.cy
    else:
        uv = points @ camera.tensor(points.dtype, points.device)[:, :3].T + camera.tensor(points.dtype, points.device)[:, 3]
        u, v = uv[..., 0], uv[..., 1]
    ui = torch.floor(u + 0.5)
    vi = torch.floor(v + 0.5)
    keep = (z > 0) & (ui >= 0) & (ui <= w - 1) & (vi >= 0) & (vi <= h - 1)
    if valid is not None:
        keep = keep & valid
    batch = torch.arange(b, device=points.device).unsqueeze(1).expand_as(z)
    idx = (batch * (h * w) + vi.clamp(0, h - 1).long() * w + ui.clamp(0, w - 1).long())[keep]
    out = torch.full((b * h * w,), float("inf"), dtype=points.dtype, device=points.device)
    out.scatter_reduce_(0, idx, z[keep], reduce="amin", include_self=True)
    out = torch.where(torch.isinf(out), torch.zeros((), dtype=out.dtype, device=out.device), out)
    return out.view(b, 1, h, w)


def register_depth(
    depth: torch.Tensor,
    depth_camera: PinholeCamera | AffineProjection,
    rgb_camera: PinholeCamera | AffineProjection,
    rgb_from_depth: torch.Tensor,
    out_size: tuple[int, int] | None = None,
) -> torch.Tensor:
    """Warp depth maps into the RGB camera's image with a z-buffer (paper §2.3.2, Fig. 2 (c)).

    Args:
        depth: ``(B, 1, H, W)`` floating mm in the depth camera's image, 0 = no reading;
            ``(H, W)`` must equal the depth camera's size.
        depth_camera: intrinsics of the depth image.
        rgb_camera: intrinsics of the RGB image.
        rgb_from_depth: ``(4, 4)`` or ``(B, 4, 4)`` rigid transform, depth frame → RGB frame
            (mm), same dtype as ``depth``.
        out_size: ``(H', W')`` of the output; default the RGB camera's ``(height, width)``.

    Returns:
        ``(B, 1, H', W')`` depth seen from the RGB camera (z in the RGB frame, mm), the nearest
        surface per pixel, holes 0, same dtype.

    Example:
        >>> cam = PinholeCamera(285.0, 285.0, 160.0, 120.0, 320, 240)
        >>> d = torch.full((1, 1, 240, 320), 2000.0)
        >>> register_depth(d, cam, cam, torch.eye(4)).shape
        torch.Size([1, 1, 240, 320])
    """
    depth = check_depth(depth, "depth")
    _check_camera(depth_camera, "depth_camera")
    _check_camera(rgb_camera, "rgb_camera")
    check_transform(rgb_from_depth, "rgb_from_depth")
    if rgb_from_depth.dim() not in (2, 3) or (rgb_from_depth.dim() == 3 and rgb_from_depth.shape[0] != depth.shape[0]):
        raise ValueError(
            f"rgb_from_depth: expected (4, 4) or (B, 4, 4) with B = {depth.shape[0]}, got {tuple(rgb_from_depth.shape)}"
        )
    if rgb_from_depth.dtype != depth.dtype:
        raise ValueError(f"rgb_from_depth: dtype {rgb_from_depth.dtype} differs from depth's {depth.dtype}")
    if tuple(depth.shape[-2:]) != (depth_camera.height, depth_camera.width):
        raise ValueError(
            f"depth: spatial size {tuple(depth.shape[-2:])} differs from depth_camera's (H, W) = "
            f"{(depth_camera.height, depth_camera.width)}"
        )
    h, w = _check_out_size(out_size if out_size is not None else (rgb_camera.height, rgb_camera.width))
    b = depth.shape[0]
    pts = _depth_to_points(depth, depth_camera).reshape(b, -1, 3)
    pts = _transform_points(rgb_from_depth.to(depth.device), pts)
    return _splat(pts, rgb_camera, h, w, (depth[:, 0] > 0).reshape(b, -1))
