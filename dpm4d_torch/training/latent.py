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

import dataclasses
import math
from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.inference.detect import backtrack, pack_masks, part_responses
from dpm4d_torch.inference.message_passing import pass_messages, repass_messages
from dpm4d_torch.training.positives import overlap_masks
from dpm4d_torch.model.dpm import MixtureOfParts

__all__ = ["latent_positives", "hard_negatives", "most_violated", "best_configurations", "specialise", "MASKED"]

MASKED = -1e12


def specialise(model, types: torch.Tensor):
    """The one-type model of a fixed type assignment: same scores for that assignment.

    With every part's type fixed (``types (P,)``), equation 2 only uses the filter of
    ``(p, t_p)``, the root bias of ``t_0`` and, per child, the bias and spring of the pair
    ``(t_parent, t_child)``. This builds a :class:`MixtureOfParts` with ``T = 1`` holding just
    those (copies, no gradient), so constrained inference runs on ``P - 1`` distance
    transforms instead of one per allowed type pair. Returns None when a pair of the
    assignment is forbidden.
    """
    t = [int(v) for v in types.tolist()]
    par = [int(v) for v in model.parents.tolist()]
    p = len(par)
    fidx = torch.tensor([int(model.filter_index[i, t[i]]) for i in range(p)])
    bias = [model.biases.detach()[int(model.root_bias_index[t[0]])]]
    springs, anchors = [], []
    bi = torch.full((p, 1, 1), -1, dtype=torch.int64)
    di = torch.full((p, 1, 1), -1, dtype=torch.int64)
    for i in range(1, p):
        b = int(model.bias_index[i, t[par[i]], t[i]])
        d = int(model.def_index[i, t[par[i]], t[i]])
        if b < 0 or d < 0:
            return None
        bi[i, 0, 0] = len(bias)
        di[i, 0, 0] = len(springs)
        bias.append(model.biases.detach()[b])
        springs.append(model.springs.detach()[d])
        anchors.append(model.anchors[d])
    dev = model.filters.device
    return MixtureOfParts(
        par, model.filters.detach()[fidx.to(dev)], torch.stack(bias),
        torch.stack(springs) if springs else model.springs.detach()[:0],
        torch.stack(anchors) if anchors else model.anchors[:0], torch.arange(p, device=dev)[:, None].cpu(),
        torch.zeros(1, dtype=torch.int64), bi, di, sbin=model.sbin, interval=model.interval, thresh=model.thresh,
        spring_layout="pair", groups=model.groups,
    ).to(dev)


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
    if label_types is not None and model.num_types > 1:
        check_tensor(label_types, "label_types", [b, model.num_parts], floating=False)
        out: list[dict | None] = [None] * b
        groups: dict[tuple, list[int]] = {}
        for i in range(b):
            groups.setdefault(tuple(int(v) for v in label_types[i].tolist()), []).append(i)
        for key, idx in groups.items():
            small = specialise(model, torch.tensor(key))
            if small is None:
                continue
            sel = torch.tensor(idx, device=levels[0].device)
            res = latent_positives(small, [lv[sel] for lv in levels], scales, padx, pady, label_boxes[idx], None, iou, radius)
            for i, r in zip(idx, res):
                if r is not None:
                    r["types"] = torch.tensor(key, dtype=torch.int64)
                out[i] = r
        return out
    fs = model.filter_size
    shapes = [tuple(int(s) for s in lv.shape[-2:]) for lv in levels]
    per_image = [overlap_masks(label_boxes[i], shapes, scales, padx, pady, fs, iou) for i in range(b)]
    # Only the levels and the region where some part may go matter: crop every level to the
    # bounding box of its allowed windows (over the batch) and drop levels with none. The
    # allowed cells and the springs' relative offsets are unchanged, so the best allowed
    # configuration is the same as on the whole pyramid (tested against brute force).
    kept, crops, offsets, masks = [], [], [], []
    for l, lv in enumerate(levels):
        union = torch.stack([per_image[i][l] for i in range(b)]).any(0).any(0)  # (h', w')
        if not bool(union.any()):
            continue
        ys, xs = union.any(1).nonzero().flatten(), union.any(0).nonzero().flatten()
        y0, y1, x0, x1 = int(ys[0]), int(ys[-1]), int(xs[0]), int(xs[-1])
        kept.append(l)
        offsets.append((x0, y0))
        crops.append(lv[:, :, y0: y1 + fs, x0: x1 + fs])
        masks.append(torch.stack([per_image[i][l][:, y0: y1 + 1, x0: x1 + 1] for i in range(b)]).to(lv.device))
    if not kept:
        return [None] * b
    resp, canvas = part_responses(model, crops)
    keep = pack_masks(masks, canvas)[:, :, None]  # (B, P, 1, R, C)
    if label_types is not None:
        check_tensor(label_types, "label_types", [b, model.num_parts], floating=False)
        onehot = torch.nn.functional.one_hot(label_types.to(resp.device), model.num_types).bool()  # (B, P, T)
        keep = keep & onehot[..., None, None]
    inside = torch.isfinite(resp)
    resp = torch.where(keep | ~inside, resp, torch.full_like(resp, MASKED))
    trace = pass_messages(model, resp, canvas, radius=radius)
    out: list[dict | None] = []
    for d in best_configurations(model, trace, canvas):
        if d is None:  # nothing allowed, or only through a forbidden pair
            out.append(None)
            continue
        lk = d["level"]
        cells = d["cells"].cpu() + torch.tensor(offsets[lk])
        out.append({"score": d["score"], "level": kept[lk], "cells": cells, "types": d["types"].cpu()})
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
    min_per_image: int | None = None,
    spread: bool = False,
    hardest_share: float = 0.0,
) -> list[dict]:
    """Every root location scoring ``>= thresh`` with its backtracked configuration.

    Args:
        model, levels, scales, padx, pady: as :func:`latent_positives` (person-free images).
        thresh: the margin (-1: every negative with a non-zero hinge).
        max_per_image: keep at most this many per image: the highest-scoring ones (ties:
            reference row order), or with ``spread`` a sample across the score range.
        min_per_image: keep at least this many whatever their score (e.g. the first round's
            seed of the cache, when the initial model scores nearly every location below
            ``thresh``): the best ones, or with ``spread`` a sample of all root locations.
            At most ``max_per_image`` when both are set.
        spread: when more candidates than ``max_per_image``: keep the ones at evenly spaced
            ranks of their score order (the hardest, the least hard and every rank between;
            ties: reference row order) instead of the hardest. The hardest of an image are the
            neighbouring cells and levels of a few textured places; the flat background,
            violated by less, never enters a cache of the hardest, and a model trained on them
            keeps every flat cell (score ~ the sum of the biases) above the margin.
        hardest_share: with ``spread``, this fraction of the ``max_per_image`` are the hardest
            ranks and the rest evenly spaced over all ranks (0: all evenly spaced).

    Returns:
        per image ``{"scores": (D,), "level": (D,), "cells": (D, P, 2), "types": (D, P), "violating": int,
        "cells_total": int}``: ``violating`` root locations of the ``cells_total`` scored ``>= thresh``
        (before the ``max_per_image`` cut).
    """
    check_tensor(scales, "scales", [len(levels)], floating=True)
    resp, canvas = part_responses(model, levels)
    trace = pass_messages(model, resp, canvas, radius=radius)
    valid = canvas.valid(trace.root_score.device)
    out = []
    for i in range(levels[0].shape[0]):
        t = float(thresh)
        rs = trace.root_score[i].amax(0)  # (R, C)
        best = rs[valid]
        violating = int((best >= float(thresh)).sum())
        if min_per_image is not None and int(min_per_image) > 0 and best.numel() and violating < int(min_per_image):
            t = -math.inf if spread else min(t, float(torch.topk(best, min(int(min_per_image), best.numel())).values[-1]))
        ti = trace.image(i)
        if spread and max_per_image is not None:
            cand = (valid & (rs >= t)).flatten().nonzero().flatten()
            if cand.numel() > int(max_per_image):
                order = cand[torch.sort(-rs.flatten()[cand], stable=True).indices]  # hardest first
                k = int(max_per_image)
                kh = min(k, int(round(k * float(hardest_share))))
                pick = torch.unique(torch.cat([torch.arange(kh, device=cand.device),
                                               torch.linspace(kh, cand.numel() - 1, k - kh, device=cand.device).round().long()]))
                keep = torch.zeros(rs.numel(), dtype=torch.bool, device=rs.device)
                keep[order[pick]] = True
                masked = ti.root_score.masked_fill(~keep.view(1, 1, *rs.shape), -math.inf)
                ti = dataclasses.replace(ti, root_score=masked)
                t = float(torch.finfo(masked.dtype).min)  # every kept cell (finite), no other
            d = backtrack(model, ti, canvas, t)[0]
            idx = torch.arange(d["scores"].numel())
        else:
            # backtrack only the root cells that can be among the max_per_image best (a model near
            # the SVM optimum scores thousands of cells at the margin; backtracking them all costs
            # far more than the pass): the threshold is raised to the max_per_image-th best score,
            # which keeps every cell of the top max_per_image (ties included) and so gives the same
            # selection as backtracking all of them
            if max_per_image is not None and best.numel() > max_per_image:
                t = max(t, float(torch.topk(best, int(max_per_image)).values[-1]))
            d = backtrack(model, ti, canvas, t)[0]
            idx = torch.arange(d["scores"].numel())
            if max_per_image is not None and idx.numel() > max_per_image:
                idx = torch.sort(torch.sort(-d["scores"], stable=True).indices[:max_per_image]).values
        out.append({"scores": d["scores"][idx].cpu(), "level": d["level"][idx].cpu(), "cells": d["cells"][idx].cpu(),
                    "types": d["types"][idx].cpu(), "violating": violating, "cells_total": int(best.numel())})
    return out


def best_configurations(model, trace, canvas) -> list[dict | None]:
    """Each image's best configuration of a :func:`pass_messages` trace, backtracked in one call.

    Per image the highest root score (``None`` where it is below -1e9: nothing allowed, or
    only through a forbidden pair) and, among the root cells that reach it, the first in the
    reference row order (:func:`dpm4d_torch.inference.detect.backtrack`'s), traced to all
    parts: ``{"score": float, "level": int, "cells": (P, 2) int64, "types": (P,) int64}`` on
    the trace's canvas. The same as backtracking every image alone at its own best score
    (tested); the cells that do not reach it are masked so that one call serves the batch.
    """
    root = trace.root_score  # (B, T, R, C)
    b = root.shape[0]
    best = root.flatten(1).amax(1)  # (B,)
    alive = best > -1e9
    if not bool(alive.any()):
        return [None] * b
    top = root.amax(1, keepdim=True) == best[:, None, None, None]  # the cells reaching it (any type)
    keep = top & alive[:, None, None, None]
    masked = root.masked_fill(~keep, float("-inf"))
    dets = backtrack(model, dataclasses.replace(trace, root_score=masked), canvas, float(torch.finfo(root.dtype).min))
    out: list[dict | None] = []
    for i, d in enumerate(dets):
        if not bool(alive[i]) or d["scores"].numel() == 0:
            out.append(None)
            continue
        j = int(torch.argmax(d["scores"]))
        out.append({"score": float(d["scores"][j]), "level": int(d["level"][j]), "cells": d["cells"][j],
                    "types": d["types"][j]})
    return out


@torch.no_grad()
def most_violated(
    model,
    levels: Sequence[torch.Tensor],
    scales: torch.Tensor,
    padx: int,
    pady: int,
    label_boxes: torch.Tensor,
    loss_per_part: float = 1.0,
    max_loss: float | None = None,
    wrong_iou: float = 0.0,
    parts: Sequence[int] | None = None,
    radius: int | None = 8,
) -> list[list[dict | None]]:
    """Loss-augmented inference: the wrong poses of each labelled person that most violate its margin.

    The structured-SVM constraint of a positive with latent configuration ``y+`` is
    ``S(y+) - S(y) >= Δ(y)`` for every configuration ``y`` of the same person; its most
    violated ``y`` maximises ``S(y) + Δ(y)`` (equation 2 plus the loss). A part of ``y`` is
    *wrong* when its window's IoU with its label box is at most ``wrong_iou``. Two losses:

    - ``parts=None``, Hamming: ``Δ(y) = loss_per_part · #wrong parts``, optionally capped at
      ``max_loss``; found by the same dynamic programming with ``loss_per_part`` added to
      every wrong (part, type, cell) (with a cap, exact only while at most ``max_loss /
      loss_per_part`` parts are wrong; the cap is applied to the result's loss).
    - ``parts=[p, ...]``, per part: for each listed part ``p`` the 0-1 loss ``Δ_p(y) =
      loss_per_part · [y_p wrong]``, whose most violated ``y`` is the best configuration with
      part ``p`` wrong (its allowed cells masked), the others free: one full pass, then per
      part only the messages on its path to the root again
      (:func:`dpm4d_torch.inference.message_passing.repass_messages`, the full pass's values
      bit for bit).

    The root (part 0) is kept on cells overlapping its label (IoU > ``wrong_iou``), so the
    configurations are poses of this person, not background (which the hard negatives cover),
    except in the root's own search (``0`` in ``parts``): the best configuration with the
    root off its label and every other part free, anywhere in the crop, at any of its levels.
    That is the whole skeleton shrunk into the body (the head on the chest, the feet on the
    shins), which neither the background negatives nor the root-kept searches ever show.

    Args:
        model, levels, scales, padx, pady, radius: as :func:`latent_positives` (types latent).
        label_boxes: ``(B, P, 4)`` inclusive pixel boxes of the labelled parts.
        loss_per_part: loss of one wrong part.
        max_loss: the cap of the Hamming loss (None: none).
        wrong_iou: the IoU at or below which a part is wrong.
        parts: None (Hamming) or the parts (> 0) of the per-part losses.

    Returns:
        per image a list (one entry; or one per ``parts``) of ``{"score": float (equation 2,
        without the loss), "loss": float, "level": int, "cells": (P, 2) int64, "types": (P,),
        "wrong": (P,) bool}`` or None where nothing is allowed.
    """
    check_tensor(label_boxes, "label_boxes", [levels[0].shape[0], model.num_parts, 4], floating=True)
    if parts is not None and any(not 0 <= int(p) < model.num_parts for p in parts):
        raise ValueError(f"parts: expected part indices in 0..{model.num_parts - 1}, got {list(parts)}")
    b = levels[0].shape[0]
    fs = model.filter_size
    shapes = [tuple(int(s) for s in lv.shape[-2:]) for lv in levels]
    right = [overlap_masks(label_boxes[i], shapes, scales, padx, pady, fs, wrong_iou) for i in range(b)]
    kept = [l for l in range(len(levels)) if any(bool(right[i][l][0].any()) for i in range(b))]
    modes = [None] if parts is None else [int(p) for p in parts]
    if not kept:
        return [[None] * len(modes) for _ in range(b)]
    resp, canvas = part_responses(model, [levels[l] for l in kept])
    ok = pack_masks([torch.stack([right[i][l] for i in range(b)]).to(resp.device) for l in kept], canvas)[:, :, None]
    inside = torch.isfinite(resp)
    masked = torch.full_like(resp[:, :1], MASKED)
    out: list[list[dict | None]] = [[] for _ in range(b)]
    cap = math.inf if max_loss is None else float(max_loss)
    # the root kept on its label in every search
    base = resp.clone()
    base[:, :1] = torch.where(ok[:, :1] | ~inside[:, :1], resp[:, :1], masked)
    if parts is not None:
        # one full pass; each part's search re-runs only the path from that part to the root
        trace0 = pass_messages(model, base, canvas, radius=radius, keep_messages=True)
    for mode in modes:
        if mode is None:
            aug = torch.where(ok | ~inside, base, base + float(loss_per_part))
            aug[:, :1] = base[:, :1]
            trace = pass_messages(model, aug, canvas, radius=radius)
        else:
            # the root's own search frees it from its label (`resp`, not `base`)
            own = torch.where(ok[:, mode] & inside[:, mode], masked[:, 0], (resp if mode == 0 else base)[:, mode])
            trace = repass_messages(model, trace0, base, mode, own, canvas)
        for i, d in enumerate(best_configurations(model, trace, canvas)):
            if d is None:
                out[i].append(None)
                continue
            lk, cells, types = d["level"], d["cells"], d["types"]
            m = ok[i, :, 0]  # (P, R, C) on the packed canvas
            rows = canvas.row0[lk] + cells[:, 1].to(m.device)
            wrong = ~m[torch.arange(model.num_parts, device=m.device), rows, cells[:, 0].to(m.device)]
            nw = int(wrong.sum())
            if mode is None:
                score, loss = d["score"] - float(loss_per_part) * nw, min(cap, float(loss_per_part) * nw)
            else:
                score, loss = d["score"], float(loss_per_part)
            out[i].append({"score": score, "loss": loss, "level": kept[lk], "cells": cells.cpu(), "types": types.cpu(),
                           "wrong": wrong.cpu()})
    return out
