"""Metrics of gathered predictions (section 3) and the JSON they are written to."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Sequence

import torch

from dpm4d_torch.config import atomic_write_text
from dpm4d_torch.evaluation.predictions import _json_safe
from dpm4d_torch.evaluation.run.records import Predictions
from dpm4d_torch.evaluation import metrics as M
from dpm4d_torch.io import dumps_json
from dpm4d_torch.model.skeleton import load_joint_set


def evaluated_poses(pred: Predictions) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The pose PCK and the errors evaluate per frame: the best-scoring detection that
    overlaps the true person's box (``metrics.select_top_detection``); without boxes, the
    best detection.

    Returns:
        ``(N, J, 2)`` pixels and ``(N, J, 3)`` mm (or ``None`` without 3-D), NaN where no
        detection qualifies.
    """
    N, J = pred.gt_2d.shape[:2]
    p2 = torch.full((N, J, 2), float("nan"), dtype=torch.float64)
    p3 = torch.full((N, J, 3), float("nan"), dtype=torch.float64) if pred.candidates_3d is not None else None
    for i, (c, s) in enumerate(zip(pred.candidates, pred.candidate_scores)):
        if pred.bbox is not None:
            k = M.select_top_detection(c, s, pred.bbox[i])
        else:
            k = 0 if c.shape[0] else -1
        if k >= 0:
            p2[i] = c[k]
            if p3 is not None:
                p3[i] = pred.candidates_3d[i][k]
    return p2, p3


def metrics_dict(pred: Predictions, alphas: Sequence[float] = (0.1, 0.2)) -> dict:
    """The metrics.json content of one evaluation (section 3 of the paper).

    ``pck@a`` / ``apk@a`` for every ``a`` in ``alphas`` (percent), ``error_px`` (mean 2-D
    error, pixels, over the joints given), ``error_3d_mm`` (mean 3-D error, mm, RGB camera
    frame, over the joints given; ``None`` without 3-D), ``given_2d`` / ``given_3d`` (percent
    of the counted true joints given in 2-D / 3-D, :func:`metrics.joint_coverage`; the
    errors do not charge a joint left NaN): each a dict over the columns head, shoulder, elbow, wrist, hip, knee,
    ankle, ``mean`` (the paper's five columns) and ``mean_all`` (all seven)
    (``metrics.group_joints``); ``per_joint`` the same per CAD-60 joint; ``frames``;
    ``seconds_per_frame`` (Algorithm 1 lines 8-12). PCK and the errors use
    :func:`evaluated_poses`; APK ranks every detection of every frame. All numbers come from
    :mod:`dpm4d_torch.evaluation.metrics`.
    """
    names = list(load_joint_set("cad60").names) if pred.gt_2d.shape[1] == 15 else [str(j) for j in range(pred.gt_2d.shape[1])]
    pose2, pose3 = evaluated_poses(pred)
    out: dict[str, Any] = {}
    per_joint: dict[str, Any] = {}

    def put(key: str, values: torch.Tensor) -> None:
        out[key] = _summary(M.group_joints(values))
        per_joint[key] = {n: _num(v) for n, v in zip(names, values.tolist())}

    for a in alphas:
        a = float(a)
        put(f"pck@{a:g}", M.pck(pose2, pred.gt_2d, pred.bbox, alpha=a, visible=pred.visible))
        put(f"apk@{a:g}", M.apk(pred.candidates, pred.candidate_scores, pred.gt_2d, pred.bbox, alpha=a, visible=pred.visible))
    put("error_px", M.joint_errors(pose2, pred.gt_2d, visible=pred.visible))
    put("given_2d", M.joint_coverage(pose2, pred.gt_2d, visible=pred.visible))
    if pose3 is not None and pred.gt_3d is not None:
        put("error_3d_mm", M.joint_errors(pose3, pred.gt_3d, visible=pred.visible))
        put("given_3d", M.joint_coverage(pose3, pred.gt_3d, visible=pred.visible))
    else:
        out["error_3d_mm"] = out["given_3d"] = None
    out["frames"] = pred.frames
    out["seconds_per_frame"] = pred.seconds / max(pred.frames, 1)
    out["per_joint"] = per_joint
    return out


def _num(v: Any) -> float | None:
    v = float(v)
    return None if math.isnan(v) else v


def _summary(groups: dict) -> dict:
    return {k: _num(v) for k, v in groups.items()}


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """``data`` as indented JSON, atomically; NaN and infinity written as ``null``
    (``dpm4d_torch.io.dumps_json``: strict JSON)."""
    return atomic_write_text(path, dumps_json(_json_safe(data), indent=2, sort_keys=False) + "\n")
