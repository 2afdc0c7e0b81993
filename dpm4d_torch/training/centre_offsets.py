"""Part points from detections: the shift of each part's box centre from its labelled point.

Latent training (fmp-reference "Training": a positive's parts may settle anywhere their box
overlaps the label by IoU > 0.3) lets a part's template lock on to what is easiest to find
near the label: the hip box on the belt line, the head box on the face. The reference reports
the box centre as the joint, so such a part's joint is off by the same amount on every image.
:func:`fit_centre_offsets` detects the person in labelled frames with the trained estimator and
measures, per part and type, the median shift from the box centre to the labelled point in
units of the box side; ``DPMPoseEstimator.centre_offsets`` adds it at detection.

``python -m dpm4d_torch.training.run.refit_offsets MODEL.pt --out NEW.pt`` fits them for a
checkpoint (:mod:`dpm4d_torch.training.run.refit_offsets`).
"""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch.training.positives import box_iou

__all__ = ["fit_centre_offsets"]


def fit_centre_offsets(
    estimator,
    frames: Sequence[dict],
    *,
    min_count: int = 10,
    match_iou: float = 0.5,
    joint_layout: str = "cad60",
) -> tuple[torch.Tensor, dict]:
    """Median box-centre-to-label shifts of the parts of ``estimator``'s detections.

    Args:
        estimator: a :class:`~dpm4d_torch.model.dpm.DPMPoseEstimator` with a skeleton; its
            own ``centre_offsets`` are not used (the fit is of the box centres).
        frames: labelled frames, each ``{"rgb": (3, H, W) 0..255, "depth": (1, H, W) mm (as
            the detector is to see it: segmented where the pipeline segments), "joints": (J, 2)
            float pixels in ``joint_layout`` order, "labelled": (J,) bool}``.
        min_count: a (part, type) with fewer matched detections takes its part's median over
            all types; a part with fewer, zero.
        match_iou: a frame's detection is its person's when the extent of its box centres
            overlaps the extent of the labelled part points by at least this (the best-scoring
            such detection is used; frames without one are skipped).
        joint_layout: the joints' layout for ``skeleton.part_points``.

    Returns:
        ``(offsets, stats)``: ``(P, T, 2)`` float64 ``(dx, dy)`` in box sides, and
        ``{"frames": matched frames, "of": len(frames), "counts": (P, T) int64}``.
    """
    sk = estimator.skeleton
    if sk is None:
        raise ValueError("estimator: has no skeleton (the part points of the labels are needed)")
    if min_count < 1:
        raise ValueError(f"min_count: expected an integer >= 1, got {min_count!r}")
    mix = estimator.mixture
    P, T = mix.num_parts, mix.num_types
    keep = estimator.centre_offsets
    estimator.centre_offsets = None  # box centres
    dtype, dev = mix.filters.dtype, mix.filters.device
    res: list[list[list[torch.Tensor]]] = [[[] for _ in range(T)] for _ in range(P)]
    matched = 0
    try:
        for f in frames:
            j = f["joints"].to(torch.float64).clone()
            j[~f["labelled"].bool()] = float("nan")
            pts = sk.part_points(j[None], joint_layout)[0]  # (P, 2), NaN where a joint is missing
            h, w = f["rgb"].shape[-2:]
            ok = torch.isfinite(pts).all(-1)
            if int(ok.sum()) < 2:
                continue
            label_box = torch.cat([pts[ok].amin(0), pts[ok].amax(0)])
            depth = f["depth"][None].to(device=dev, dtype=dtype) if estimator.uses_depth else None
            # without offsets the detections' joints are their box centres
            dets = estimator.detect(f["rgb"][None].to(device=dev, dtype=dtype), depth)[0]
            best = next((d for d in dets
                         if float(box_iou(torch.cat([d.joints.amin(0), d.joints.amax(0)]), label_box)) >= match_iou), None)
            if best is None:
                continue
            matched += 1
            inside = ok & (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
            bx = best.boxes.double()
            shift = (pts - best.joints.double()) / (bx[:, 2:3] - bx[:, 0:1] + 1)
            for p in torch.nonzero(inside).flatten().tolist():
                res[p][int(best.types[p])].append(shift[p])
    finally:
        estimator.centre_offsets = keep
    out = torch.zeros(P, T, 2, dtype=torch.float64)
    counts = torch.zeros(P, T, dtype=torch.int64)
    for p in range(P):
        every = [s for t in range(T) for s in res[p][t]]
        part = torch.stack(every).median(0).values if len(every) >= min_count else torch.zeros(2, dtype=torch.float64)
        for t in range(T):
            counts[p, t] = len(res[p][t])
            out[p, t] = torch.stack(res[p][t]).median(0).values if len(res[p][t]) >= min_count else part
    return out, {"frames": matched, "of": len(frames), "counts": counts}
