"""The band of part box sizes in mm of the training people (``train.part_size``).

A person's part box side is ``positives.box_fraction`` of its joint extent
(:func:`dpm4d_torch.training.positives.box_size_from_joints`, over every labelled joint: in the
frame, beyond it or hidden); through the depth under its visible part points and the camera's
focal length that side has a size in millimetres (:func:`dpm4d_torch.inference.part_size.detection_part_size_mm`
measures the same of a detection, the depth taken alike). :func:`fit_part_size_range` takes the
band of those sizes over the training frames, widened by a margin, for
``DPMPoseEstimator.part_size_range``. It depends on the labels and the depth only, not on the
trained templates: the people's sizes, not where one model happened to find them.
"""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_positive
from dpm4d_torch.inference.part_size import BODY_DEPTH_QUANTILE, depth_at_points
from dpm4d_torch.training.positives import box_size_from_joints

__all__ = ["label_part_size_mm", "fit_part_size_range"]


def label_part_size_mm(frame: dict, skeleton, box_fraction: float, focal: float) -> float:
    """The part box side in mm of one labelled frame's person (NaN where no visible part point of
    it lies on a depth reading, or it has fewer than 2 labelled joints).

    Args:
        frame: ``{"depth": (1, H, W) mm (as the detector is to see it), "joints": (J, 2) pixels
            (CAD-60 layout), "visible": (J,) bool, optionally "labelled": (J,) bool (joints
            labelled beyond the frame or hidden; default the visible ones)}``.
        skeleton: the model's ``model.skeleton.Skeleton`` (joints -> part points).
        box_fraction: ``train.positives.box_fraction``.
        focal: the camera's focal length in pixels (``fy``).
    """
    joints = frame["joints"].to(torch.float64)
    finite = torch.isfinite(joints).all(-1)
    vis = frame["visible"].bool() & finite
    labelled = (frame.get("labelled", frame["visible"]).bool() | vis) & finite
    if int(vis.sum()) < 1 or int(labelled.sum()) < 2:
        return float("nan")
    # the whole person's extent, joints beyond the frame or behind an occluder included: the
    # size of a detection of the whole person (a truncated person's parts lie in the padding)
    side = float(box_size_from_joints(joints[None], box_fraction, labelled[None])[0])
    # the parts of the visible joints (a part of a missing joint is NaN)
    points = skeleton.part_points(torch.where(vis[:, None], joints, float("nan"))[None], "cad60")[0]
    placed = torch.isfinite(points).all(-1)
    safe = torch.where(placed[:, None], points, torch.zeros_like(points))
    z = depth_at_points(safe, frame["depth"][0].to(torch.float64))
    z = z[placed & (z > 0)]
    if z.numel() == 0:
        return float("nan")
    return side * float(z.quantile(BODY_DEPTH_QUANTILE)) / float(focal)


def _focal(frame: dict) -> float | None:
    """The focal length (pixels) of a frame's pinhole RGB camera, ``None`` without one (an RGB
    photo set; CAD-60's affine model A)."""
    ds = frame.get("dataset")
    if not bool(getattr(ds, "has_depth", True)):
        return None
    fy = getattr(getattr(getattr(ds, "camera", None), "rgb", None), "fy", None)
    return None if fy is None else float(fy)


def fit_part_size_range(
    frames: Sequence[dict],
    skeleton,
    box_fraction: float,
    *,
    margin: float = 2 ** (1 / 5),
) -> tuple[tuple[float, float] | None, dict]:
    """``[min / margin, max · margin]`` of the training people's part box sides in mm.

    Args:
        frames: labelled training frames (:func:`label_part_size_mm`'s), each with its
            ``"dataset"`` (whose ``camera.rgb.fy`` is the focal length; frames of a set without
            a pinhole camera, such as RGB photos or CAD-60's affine model A, are skipped).
        skeleton, box_fraction: as :func:`label_part_size_mm`.
        margin: the band's widening factor (>= 1); the default is one step of a pyramid of 5
            levels per octave (the models' ``interval``): a person between the sizes of two
            training people may be found a level off either.

    Returns:
        ``((low, high), stats)``, or ``(None, stats)`` where no frame has a size;
        ``stats = {"frames": measured frames, "of": len(frames)[, "min": mm, "max": mm]}``.
    """
    check_positive(box_fraction, "box_fraction")
    if not float(margin) >= 1.0:
        raise ValueError(f"margin: expected a factor >= 1, got {margin!r}")
    sizes = []
    for f in frames:
        fy = _focal(f)
        if fy is None:
            continue
        v = label_part_size_mm(f, skeleton, box_fraction, fy)
        if v == v:  # NaN: no reading under the visible parts
            sizes.append(v)
    stats: dict = {"frames": len(sizes), "of": len(frames)}
    if not sizes:
        return None, stats
    lo, hi = min(sizes), max(sizes)
    stats.update({"min": lo, "max": hi})
    return (lo / float(margin), hi * float(margin)), stats
