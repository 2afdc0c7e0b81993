"""The metric size of a detection: how large its part boxes are in millimetres, through the depth.

A pyramid level fixes a detection's part box side in pixels; the depth under its parts fixes
how far away they are. Together they give the side in millimetres (pinhole camera: ``side_px ·
z / f``), which for a person of the training data lies in a narrow band (a part box is a fixed
fraction of the person's joint extent, ``train.positives.box_fraction``). A skeleton shrunk
into the chest of a close person, or spread across a whole room, has the right appearance
score at the wrong size; RGB alone cannot tell, the depth can.

Not the paper's: ``DPMPoseEstimator.part_size_range`` gates detections by it before NMS
(``train.part_size`` measures the band on the training labels, ``eval.part_size`` overrides).
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = ["depth_at_points", "detection_part_size_mm", "check_size_range", "size_gate", "BODY_DEPTH_QUANTILE"]

#: The quantile of the readings under a person's part points taken for its depth: above the
#: median, since the nearer readings are limbs held towards the camera (a seated person's
#: thighs) or what stands before the person (a desk, a counter); the body is behind them.
BODY_DEPTH_QUANTILE = 0.75


def depth_at_points(points: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """``(...)`` the reading of ``depth`` (``(H, W)`` mm, its dtype) at the pixel nearest each
    point of ``points`` (``(..., 2)`` x, y, rounded half up); 0 (no reading) for a point outside
    the image. The one sampling rule of the depth under parts: ``depth_support``, the size
    band's detections and its labels."""
    H, W = depth.shape[-2:]
    x = torch.floor(points[..., 0] + 0.5).long()
    y = torch.floor(points[..., 1] + 0.5).long()
    inside = (x >= 0) & (x < W) & (y >= 0) & (y < H)
    d = depth[y.clamp(0, H - 1), x.clamp(0, W - 1)]
    return torch.where(inside, d, torch.zeros_like(d))


def detection_part_size_mm(boxes: torch.Tensor, depth: torch.Tensor, focal: float) -> torch.Tensor:
    """``(N,)`` float64 part box side of each detection in mm, at the depth under its parts.

    Args:
        boxes: ``(N, P, 4)`` part boxes ``x1 y1 x2 y2`` (0-based inclusive pixels).
        depth: ``(H, W)`` mm registered to the boxes' image, 0 = no reading.
        focal: the camera's focal length in pixels (``fy``; square pixels assumed).

    Returns:
        mean part box side (pixels) × the :data:`BODY_DEPTH_QUANTILE` of the depth (mm) at the
        part box centres that have a reading / ``focal``; NaN for a detection with no part
        centre on a reading.
    """
    boxes = check_tensor(boxes, "boxes", ["N", "P", 4], floating=True, nonempty=False)
    depth = check_tensor(depth, "depth", ["H", "W"], floating=True)
    check_positive(focal, "focal")
    bx = boxes.to(torch.float64)
    centres = torch.stack([(bx[..., 0] + bx[..., 2]) / 2, (bx[..., 1] + bx[..., 3]) / 2], dim=-1)
    z = depth_at_points(centres, depth.to(device=bx.device, dtype=torch.float64))
    z = torch.where(z > 0, z, torch.full_like(z, float("nan")))
    if z.shape[0] == 0:
        return torch.zeros(0, dtype=torch.float64, device=bx.device)
    zq = torch.nanquantile(z, BODY_DEPTH_QUANTILE, dim=-1)  # NaN where no part has a reading
    side = (bx[..., 2] - bx[..., 0] + 1).mean(-1)
    return side * zq / float(focal)


def check_size_range(value, name: str) -> tuple[float, float] | None:
    """``value`` as a ``(low, high)`` mm pair with ``0 < low < high`` (or ``None``); else a
    ``ValueError`` naming ``name``."""
    if value is None:
        return None
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected [low, high] in mm, got {value!r}") from None
    if not (0 < lo < hi < float("inf")):
        raise ValueError(f"{name}: expected 0 < low < high (mm), got [{lo}, {hi}]")
    return lo, hi


def size_gate(sizes: torch.Tensor, size_range: tuple[float, float]) -> torch.Tensor:
    """``(N,)`` bool: the detections to keep. Those in ``size_range`` (mm, inclusive) and those
    with no depth under their parts (NaN: the size is unknown, ``depth_support`` judges them);
    where no detection is in the range, all of them (a person outside the training band still
    gets the detector's best pose)."""
    lo, hi = size_range
    inside = (sizes >= lo) & (sizes <= hi)
    if not bool(inside.any()):
        return torch.ones_like(inside)
    return inside | torch.isnan(sizes)
