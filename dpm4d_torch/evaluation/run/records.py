"""The records of an evaluation: the gathered :class:`Predictions` of the loop and one :class:`Evaluation`'s result."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch


@dataclass
class Predictions:
    """Everything an evaluation produced, for the metrics and the pictures.

    Attributes:
        pred_2d: ``(N, J, 2)`` float64 pixels, the best detection's joints (NaN: none).
        gt_2d: ``(N, J, 2)`` float64 ground-truth pixels.
        pred_3d, gt_3d: ``(N, J, 3)`` float64 millimetres (camera frame, y down) or ``None``.
        bbox: ``(N, 4)`` float64 ground-truth boxes ``x1, y1, x2, y2`` (the PCK/APK scale
            ``max(h, w)``), or ``None`` when the data gives none.
        visible: ``(N, J)`` bool ground-truth joints to count, or ``None`` (all).
        scores: ``(N,)`` float64 best detection score (``-inf``: none).
        candidates: per frame ``(D, J, 2)`` every detection's joints; ``candidate_scores``
            per frame ``(D,)``; ``candidates_3d`` per frame ``(D, J, 3)`` mm (NaN where not
            lifted) or ``None``.
        seconds: wall-clock seconds of Algorithm 1 lines 8-12 over all frames (data reading
            in the loader's workers not included).
        keep: frames kept for the qualitative pictures: dicts with ``rgb`` ``(3, H, W)``,
            ``depth`` ``(1, H, W)`` (as the detector saw it), ``pred_2d``, ``gt_2d``,
            ``pred_3d``, ``extras`` (the lifter's per-frame output), ``frame`` (its index).
    """

    pred_2d: torch.Tensor
    gt_2d: torch.Tensor
    pred_3d: torch.Tensor | None
    gt_3d: torch.Tensor | None
    bbox: torch.Tensor | None
    visible: torch.Tensor | None
    scores: torch.Tensor
    candidates: list[torch.Tensor]
    candidate_scores: list[torch.Tensor]
    seconds: float
    keep: list[dict] = field(default_factory=list)
    candidates_3d: list[torch.Tensor] | None = None

    @property
    def frames(self) -> int:
        return int(self.pred_2d.shape[0])


@dataclass
class Evaluation:
    """One model evaluated: its predictions, metrics dict (the metrics.json content), name."""

    name: str
    label: str
    predictions: Predictions
    metrics: dict
    out_dir: Path
    rig: Any = None
    report_alpha: float = 0.1
