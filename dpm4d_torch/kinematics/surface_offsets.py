"""A body config's surface offsets fitted to a model's own lifted joints on labelled frames.

Lifting (Algorithm 1 line 11, :mod:`dpm4d_torch.kinematics.lifting`) back-projects each
detected part at the depth surface under it and pushes it ``surface_offset`` mm further along
the viewing ray: the joint lies inside the body. ``configs/body/default.yaml``'s offsets are
measured on polisphere renders at the true joint pixels. A detector's parts do not sit there:
with the model's own detections the neck, shoulders and hips of the default models come out
30-60 mm too deep on both generated domains (``docs/results/crossdomain.md``). Given an
evaluation's predictions on labelled frames (a model's own training subjects), this measures
per joint the median residual along the viewing ray between the labelled and the lifted 3-D
joint and writes a body config whose offsets absorb it:

    python eval.py checkpoint=M data=D "data.test_subjects=[1,2,3]" hydra.run.dir=FIT
    python -m dpm4d_torch.evaluation.surface_offsets FIT/predictions.jsonl --out body_fitted.yaml
    python eval.py checkpoint=M data=D kinematics.body=$PWD/body_fitted.yaml

Only the torso's joints are fitted (HEAD, NECK, TORSO, the shoulders and the hips, each
left/right pair pooled: the body is symmetric); hands and feet are placed by the limb search
and the nearest-surface hypothesis, so their residual is not the offset's. A joint counts in a
frame where it was lifted and its 2-D lies within ``max_error_2d`` of the person's box height
from its label (a wrong detection says nothing about the depth behind a right one).
"""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = ["TORSO_GROUPS", "fit_surface_offsets", "fitted_body_config"]

#: The joints fitted, in groups that share one residual (left/right pooled).
TORSO_GROUPS: tuple[tuple[str, ...], ...] = (
    ("HEAD",), ("NECK",), ("TORSO",), ("LEFT_SHOULDER", "RIGHT_SHOULDER"), ("LEFT_HIP", "RIGHT_HIP"))


def fit_surface_offsets(
    pred_3d: torch.Tensor,
    gt_3d: torch.Tensor,
    pred_2d: torch.Tensor,
    gt_2d: torch.Tensor,
    box_height: torch.Tensor,
    joint_names: Sequence[str],
    offsets: dict[str, float],
    *,
    groups: Sequence[Sequence[str]] = TORSO_GROUPS,
    max_error_2d: float = 0.1,
    min_count: int = 10,
) -> tuple[dict[str, float], dict[str, dict]]:
    """Surface offsets corrected by the median residual of lifted joints along their rays.

    For joint ``j`` of frame ``i`` with lifted point ``p`` and label ``g`` (camera frame, mm)
    the residual is ``r_ij = <g - p, p / |p|>``: how much further along the ray the joint
    lies than it was put. A group's offset becomes ``max(0, offset + median r)`` over its
    joints' counted frames.

    Args:
        pred_3d, gt_3d: ``(N, J, 3)`` mm, the RGB camera's frame; NaN where not lifted / labelled.
        pred_2d, gt_2d: ``(N, J, 2)`` pixels (0-based, x right, y down); NaN where missing.
        box_height: ``(N,)`` pixels, the labelled person's box height.
        joint_names: the ``J`` names (CAD-60).
        offsets: the body's current offsets, mm by joint name (missing: 0).
        groups: joint names sharing one residual; names not in ``joint_names`` are skipped.
        max_error_2d: a joint counts where its 2-D error is below this x the box height.
        min_count: a group with fewer counted residuals keeps its offsets.

    Returns:
        ``(new_offsets, stats)``: every name of ``offsets`` (fitted groups changed), and per
        fitted or skipped group (names joined by ``/``) ``{"count", "median_mm", "from_mm",
        "to_mm"}`` (``median_mm`` None where too few counted).
    """
    n, j = pred_3d.shape[:2]
    names = list(joint_names)
    if len(names) != j:
        raise ValueError(f"joint_names: {len(names)} names for {j} joints")
    for t, what in ((gt_3d, "gt_3d"), (pred_3d, "pred_3d")):
        check_tensor(t, what, [n, j, 3], floating=True)
    for t, what in ((pred_2d, "pred_2d"), (gt_2d, "gt_2d")):
        check_tensor(t, what, [n, j, 2], floating=True)
    check_tensor(box_height, "box_height", [n], floating=True)
    check_positive(max_error_2d, "max_error_2d")
    if isinstance(min_count, bool) or not isinstance(min_count, int) or min_count < 1:
        raise ValueError(f"min_count: expected an integer >= 1, got {min_count!r}")
    p, g = pred_3d.to(torch.float64), gt_3d.to(torch.float64)
    ray = p / p.norm(dim=-1, keepdim=True)
    resid = ((g - p) * ray).sum(-1)  # (N, J), NaN where either is missing
    err2 = (pred_2d.to(torch.float64) - gt_2d.to(torch.float64)).norm(dim=-1)
    near = err2 < float(max_error_2d) * box_height.to(torch.float64)[:, None]  # NaN compares False
    out = {k: float(v) for k, v in offsets.items()}
    stats: dict[str, dict] = {}
    for grp in groups:
        present = [x for x in grp if x in names]
        if not present:
            continue
        cols = [names.index(x) for x in present]
        vals = torch.cat([resid[near[:, c] & torch.isfinite(resid[:, c]), c] for c in cols])
        key = "/".join(present)
        old = float(offsets.get(present[0], 0.0))
        if vals.numel() < min_count:
            stats[key] = {"count": int(vals.numel()), "median_mm": None, "from_mm": old, "to_mm": old}
            continue
        med = float(vals.median())
        for x in present:
            out[x] = max(0.0, float(offsets.get(x, 0.0)) + med)
        stats[key] = {"count": int(vals.numel()), "median_mm": med, "from_mm": old, "to_mm": out[present[0]]}
    return out, stats


def fitted_body_config(body_cfg: dict, offsets_mm: dict[str, float], height: float) -> dict:
    """A copy of a body config (``configs/body/*.yaml``, parsed) with ``surface_offset`` set to
    ``offsets_mm`` as fractions of ``height`` (the file's unit)."""
    cfg = dict(body_cfg)
    so = dict(cfg.get("surface_offset") or {})
    so.update({k: round(float(v) / float(height), 6) for k, v in offsets_mm.items()})
    cfg["surface_offset"] = so
    return cfg
