"""Latent configurations from the current model: relabelled positives and mined hard negatives.

Stage 2 of the reference training (fmp-reference "Training") re-infers, every round:

- each positive's latent configuration: the best-scoring configuration (equation 2,
  maximised by the dynamic programming of equations 3-4) with the part types fixed to
  their clusters and every part's box overlapping its label box with IoU > 0.3;
- the hard negatives: every root location of a person-free image whose best
  configuration scores ≥ -1, backtracked to all parts.

Both use the inference engine's stages (``inference.detect.part_responses``,
``inference.message_passing.pass_messages``, ``inference.detect.backtrack``): the
overlap constraint and the fixed types set the responses of the excluded (part, type,
cell) entries to ``MASKED = -1e12`` (finite, below the -1e10 of a forbidden pair, so the
distance transforms see no empty rows), so no excluded configuration can win; a best
score below -1e9 means that no configuration satisfies the constraint.
"""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.inference.detect import backtrack, detect_pyramid, pack_masks, part_responses
from dpm4d_torch.inference.message_passing import MessageTrace, pass_messages
from dpm4d_torch.training.positives import overlap_masks

__all__ = ["latent_positives", "hard_negatives", "MASKED"]

MASKED = -1e12


def _slice_trace(trace: MessageTrace, i: int) -> MessageTrace:
    return MessageTrace(
        root_score=trace.root_score[i: i + 1],
        best_type=[None if v is None else v[i: i + 1] for v in trace.best_type],
        best_loc=[None if v is None else v[i: i + 1] for v in trace.best_loc],
        stats=trace.stats,
    )


@torch.no_grad()
def latent_positives(
    model,
    levels: Sequence[torch.Tensor],
    scales: torch.Tensor,
    padx: int,
    pady: int,
    label_boxes: torch.Tensor,
    label_types: torch.Tensor | None,
    iou: float = 0.3,
    radius: int | None = 8,
) -> list[dict | None]:
    """Best configuration of each image whose parts overlap their labels.

    Args:
        model: :class:`dpm4d_torch.model.dpm.MixtureOfParts`.
        levels: padded pyramid levels ``(B, C, h_l, w_l)`` of B images of one size.
        scales: ``(L,)`` pixels per cell.
        padx, pady: pyramid padding (cells).
        label_boxes: ``(B, P, 4)`` inclusive pixel boxes of the labelled parts.
        label_types: ``(B, P)`` int64 fixed types, or None (types latent).
        iou: overlap threshold (strict).
        radius: distance-transform window (exact either way).

    Returns:
        per image ``{"score": float, "level": int, "cells": (P, 2) int64, "types": (P,)}``
        or None where no configuration satisfies the constraint.
    """
    check_tensor(label_boxes, "label_boxes", [levels[0].shape[0], model.num_parts, 4], floating=True)
    b = levels[0].shape[0]
    shapes = [tuple(int(s) for s in lv.shape[-2:]) for lv in levels]
    masks = [torch.zeros(b, model.num_parts, max(h - model.filter_size + 1, 0), max(w - model.filter_size + 1, 0),
                         dtype=torch.bool, device=levels[0].device) for h, w in shapes]
    for i in range(b):
        for l, m in enumerate(overlap_masks(label_boxes[i], shapes, scales, padx, pady, model.filter_size, iou)):
            masks[l][i] = m.to(masks[l].device)
    resp, canvas = part_responses(model, levels)
    keep = pack_masks(masks, canvas)[:, :, None]  # (B, P, 1, R, C)
    if label_types is not None:
        check_tensor(label_types, "label_types", [b, model.num_parts], floating=False)
        onehot = torch.nn.functional.one_hot(label_types.to(resp.device), model.num_types).bool()  # (B, P, T)
        keep = keep & onehot[..., None, None]
    inside = torch.isfinite(resp)
    resp = torch.where(keep | ~inside, resp, torch.full_like(resp, MASKED))
    trace = pass_messages(model, resp, canvas, radius=radius)
    out: list[dict | None] = []
    for i in range(b):
        best = float(trace.root_score[i].max())
        if not best > -1e9:  # -inf (nothing allowed) or a forbidden pair
            out.append(None)
            continue
        d = backtrack(model, _slice_trace(trace, i), canvas, best)[0]
        j = int(torch.argmax(d["scores"]))
        out.append({"score": float(d["scores"][j]), "level": int(d["level"][j]), "cells": d["cells"][j].cpu(),
                    "types": d["types"][j].cpu()})
    return out


@torch.no_grad()
def hard_negatives(
    model,
    levels: Sequence[torch.Tensor],
    scales: torch.Tensor,
    padx: int,
    pady: int,
    thresh: float = -1.0,
    max_per_image: int | None = None,
    radius: int | None = 8,
) -> list[dict]:
    """Every root location scoring ``>= thresh`` with its backtracked configuration.

    Args:
        model, levels, scales, padx, pady: as :func:`latent_positives` (person-free images).
        thresh: the margin (-1: every negative with a non-zero hinge).
        max_per_image: keep only the highest-scoring ones (ties: reference row order).

    Returns:
        per image ``{"scores": (D,), "level": (D,), "cells": (D, P, 2), "types": (D, P)}``.
    """
    dets = detect_pyramid(model, levels, scales, padx, pady, thresh, radius=radius)
    out = []
    for d in dets:
        idx = torch.arange(len(d))
        if max_per_image is not None and len(d) > max_per_image:
            idx = torch.sort(torch.sort(-d.scores, stable=True).indices[:max_per_image]).values
        out.append({"scores": d.scores[idx].cpu(), "level": d.level[idx].cpu(), "cells": d.cells[idx].cpu(),
                    "types": d.types[idx].cpu()})
    return out
