"""Multi-scale detection with a mixture of parts on a feature pyramid (``detect_fast``).

Stages (each a function, timed separately by ``python -m dpm4d_torch.bench detect``):

1. :func:`part_responses` — one ``conv2d`` per pyramid level with all templates
   (appearance term of eq. 2), packed into one canvas of response maps;
2. :func:`dpm4d_torch.inference.message_passing.pass_messages` — eqs. 3-4, leaves to root;
3. :func:`backtrack` — every root cell over the threshold (every level, every image) is
   traced back, tree depth by tree depth, through the stored best types and the arg-max
   cells recovered at the visited cells only;
4. :func:`part_boxes` — part boxes in image pixels.

:func:`detect_pyramid` runs all four.

Coordinates: a part's cell ``(x, y)`` is the 0-based top-left cell of its ``fs × fs``
window on the padded level; its box in 0-based image pixels is
``x1 = (x − padx)·scale_l``, ``x2 = x1 + fs·scale_l − 1`` (same for y), inclusive; a joint is
the box centre. (The reference's 1-based box is this plus 1.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.inference.convolution import filter_responses
from dpm4d_torch.inference.distance_transform import PackedCanvas
from dpm4d_torch.inference.message_passing import MessageTrace, child_cells, pass_messages
from dpm4d_torch.inference.occluded_parts import raise_occluded

__all__ = ["RawDetections", "part_responses", "backtrack", "part_boxes", "detect_pyramid", "pack_masks"]


@dataclass
class RawDetections:
    """Backtracked detections of one image, in the reference's row order.

    Order: pyramid level ascending, then root column ascending, then root row ascending
    (MATLAB's column-major ``find``).

    Attributes:
        scores: ``(D,)`` score of eq. 2 of each detection.
        types: ``(D, P)`` int64 part types (0-based).
        level: ``(D,)`` int64 pyramid level (0-based).
        cells: ``(D, P, 2)`` int64 ``(x, y)`` 0-based top-left window cell on the padded level.
        boxes: ``(D, P, 4)`` float64 ``x1 y1 x2 y2`` 0-based inclusive image pixels.
    """

    scores: torch.Tensor
    types: torch.Tensor
    level: torch.Tensor
    cells: torch.Tensor
    boxes: torch.Tensor

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def part_responses(model, levels: Sequence[torch.Tensor]) -> tuple[torch.Tensor, PackedCanvas]:
    """Filter response of every (part, type) on every level, packed (eq. 2, appearance).

    Args:
        model: a :class:`dpm4d_torch.model.dpm.MixtureOfParts`.
        levels: padded pyramid levels, each ``(B, C, h_l, w_l)``.

    Returns:
        ``(responses, canvas)``: ``responses (B, P, T, R, C)`` in the levels' dtype (-inf
        outside the levels), and the :class:`PackedCanvas` of the ``(h_l − fs + 1,
        w_l − fs + 1)`` response maps.
    """
    if len(levels) == 0:
        raise ValueError("levels: empty pyramid")
    fs = model.filter_size
    for i, lv in enumerate(levels):
        check_tensor(lv, f"levels[{i}]", ["B", model.channels, "h", "w"], floating=True)
        if lv.shape[-2] < fs or lv.shape[-1] < fs:
            raise ValueError(f"levels[{i}]: {tuple(lv.shape[-2:])} cells is smaller than one {fs} x {fs} template")
    canvas = PackedCanvas(
        tuple(int(lv.shape[-2]) - fs + 1 for lv in levels), tuple(int(lv.shape[-1]) - fs + 1 for lv in levels)
    )
    dt = levels[0].dtype
    b = levels[0].shape[0]
    filters = model.filters.detach().to(dt)
    fi = model.filter_index
    p, t = fi.shape
    # every shipped layout stores (part, type)'s filter at p * T + t: copy the responses as they are
    in_order = fi.numel() == filters.shape[0] and bool((fi.reshape(-1) == torch.arange(p * t, device=fi.device)).all())
    out = levels[0].new_empty((b, p * t, canvas.rows, canvas.cols))
    # every cell written once, level by level while its responses are in cache: the responses,
    # -inf right of them and in the rows between and after the levels
    ninf = float("-inf")
    nxt = 0
    for lv, r0, h, w in zip(levels, canvas.row0, canvas.heights, canvas.widths):
        resp = filter_responses(lv, filters)  # (B, F, h, w)
        out[:, :, nxt:r0] = ninf
        slab = out[:, :, r0 : r0 + h]
        slab[..., :w] = resp if in_order else resp[:, fi].reshape(b, p * t, h, w)
        slab[..., w:] = ninf
        nxt = r0 + h
    out[:, :, nxt:] = ninf
    return out.view(b, p, t, canvas.rows, canvas.cols), canvas


def pack_masks(masks: Sequence[torch.Tensor], canvas: PackedCanvas) -> torch.Tensor:
    """Pack per-level allowed-cell masks ``(B, P, h_l − fs + 1, w_l − fs + 1)`` bool into
    ``(B, P, R, C)`` (False outside the levels)."""
    if len(masks) != canvas.num_levels:
        raise ValueError(f"allowed: expected one mask per level ({canvas.num_levels}), got {len(masks)}")
    for i, (m, h, w) in enumerate(zip(masks, canvas.heights, canvas.widths)):
        check_tensor(m, f"allowed[{i}]", ["B", "P", h, w], dtypes=(torch.bool,))
    return canvas.pack([m for m in masks], fill=False)


def backtrack(
    model,
    trace: MessageTrace,
    canvas: PackedCanvas,
    thresh: float,
    *,
    drop_single_level: bool = False,
) -> list[dict]:
    """Trace every root cell scoring ``>= thresh`` back to all parts.

    Args:
        model: the :class:`MixtureOfParts`.
        trace: output of :func:`pass_messages`.
        canvas: the response canvas.
        thresh: score threshold (``-inf`` keeps every root cell).
        drop_single_level: reproduce the reference's quirk: a (image, level) with exactly
            one root cell over the threshold yields no detection.

    Returns:
        per image a dict with ``scores (D,)``, ``types (D, P)``, ``level (D,)``,
        ``cells (D, P, 2)`` (reference row order, see :class:`RawDetections`).
    """
    root = trace.root_score  # (B, T, R, C)
    b, t, r, c = root.shape
    best, rtype = root.max(dim=1)  # (B, R, C): first (lowest) type wins ties
    dev = root.device
    rlev = canvas.row_level(dev)
    roff = canvas.row_offset(dev)
    valid = canvas.valid(dev)
    over = (best >= thresh) & valid[None]
    if drop_single_level:
        per_level = torch.zeros(b, canvas.num_levels, dtype=torch.long, device=dev)
        lev_cells = rlev[:, None].expand(r, c).clamp(min=0)
        per_level.scatter_add_(1, lev_cells.reshape(1, -1).expand(b, -1), over.reshape(b, -1).long())
        single = per_level == 1  # (B, L)
        over = over & ~torch.gather(single, 1, lev_cells.reshape(1, -1).expand(b, -1)).view(b, r, c)
    bi, ri, ci = over.nonzero(as_tuple=True)
    loc = ri * c + ci
    p = model.num_parts
    types = torch.zeros(loc.numel(), p, dtype=torch.long, device=dev)
    locs = torch.zeros(loc.numel(), p, dtype=torch.long, device=dev)
    types[:, 0] = rtype[bi, ri, ci]
    locs[:, 0] = loc
    parents = model.parents
    nd = loc.numel()
    for kids in model.levels_by_depth()[1:]:  # parents precede children
        kq = torch.tensor(kids, dtype=torch.long, device=dev).repeat_interleave(nd)
        dq = torch.arange(nd, device=dev).repeat(len(kids))
        par = parents.to(dev)[kq]
        ct, cc = child_cells(model, trace, canvas, kq, bi[dq], types[dq, par], locs[dq, par])
        types[dq, kq] = ct
        locs[dq, kq] = cc
    scores = best[bi, ri, ci]
    rows = locs // c
    level = rlev[rows[:, 0]]
    cells = torch.stack([locs % c, roff[rows]], dim=-1)
    out = []
    for i in range(b):
        sel = (bi == i).nonzero(as_tuple=True)[0]
        lv, x, y = level[sel], cells[sel, 0, 0], cells[sel, 0, 1]
        key = (lv * (c + 1) + x) * (r + 1) + y
        order = sel[torch.argsort(key, stable=True)]
        out.append({"scores": scores[order], "types": types[order], "level": level[order], "cells": cells[order]})
    return out


def part_boxes(cells: torch.Tensor, level: torch.Tensor, scales: torch.Tensor, padx: int, pady: int, fs: int) -> torch.Tensor:
    """Part boxes in 0-based inclusive image pixels.

    Args:
        cells: ``(D, P, 2)`` int64 ``(x, y)`` top-left window cells on the padded levels.
        level: ``(D,)`` int64 level of each detection.
        scales: ``(L,)`` float64 image pixels per cell of each level.
        padx, pady: pyramid padding offsets (``FeaturePyramid.padx/pady``).
        fs: template size in cells.

    Returns:
        ``(D, P, 4)`` float64 ``x1 y1 x2 y2``: ``x1 = (x − padx)·scale``,
        ``x2 = x1 + fs·scale − 1``.
    """
    sc = scales.to(torch.float64)[level][:, None]  # (D, 1)
    x1 = (cells[..., 0] - padx).to(torch.float64) * sc
    y1 = (cells[..., 1] - pady).to(torch.float64) * sc
    x2 = x1 + fs * sc - 1
    y2 = y1 + fs * sc - 1
    return torch.stack([x1, y1, x2, y2], dim=-1)


def detect_pyramid(
    model,
    levels: Sequence[torch.Tensor],
    scales: torch.Tensor,
    padx: int,
    pady: int,
    thresh: float,
    *,
    radius: int | None = 6,
    allowed: Sequence[torch.Tensor] | None = None,
    drop_single_level: bool = False,
    hidden: Sequence[torch.Tensor] | None = None,
    hidden_floor: float = 0.9,
    hidden_parts: torch.Tensor | None = None,
) -> list[RawDetections]:
    """Detect on a padded feature pyramid: responses, messages, backtracking, boxes.

    Args:
        model: the :class:`MixtureOfParts`.
        levels: padded levels ``(B, C, h_l, w_l)`` (``FeaturePyramid.levels``); float64
            reproduces the reference.
        scales: ``(L,)`` image pixels per cell of each level.
        padx, pady: the pyramid's padding offsets in cells.
        thresh: root score threshold (``-inf``: every root cell).
        radius: distance-transform window before the certificate (exact either way).
        allowed: optional per-level masks ``(B, P, h_l − fs + 1, w_l − fs + 1)`` bool of
            allowed part cells (constrained inference for latent positives).
        drop_single_level: the reference's single-detection-level quirk.
        hidden: optional per-level masks ``(B, h_l − fs + 1, w_l − fs + 1)`` bool of cells
            behind an occluder (:func:`dpm4d_torch.inference.occluded_parts.occluder_masks`):
            there the parts of ``hidden_parts`` (``(P,)`` bool, ``None``: all) score at least
            the ``hidden_floor`` quantile of their own responses
            (:func:`~dpm4d_torch.inference.occluded_parts.raise_occluded`). Not the paper's.

    Returns:
        per image a :class:`RawDetections`.
    """
    scales = check_tensor(scales, "scales", [len(levels)], floating=True)
    resp, canvas = part_responses(model, levels)
    if hidden is not None:
        if len(hidden) != canvas.num_levels:
            raise ValueError(f"hidden: expected one mask per level ({canvas.num_levels}), got {len(hidden)}")
        for i, (m, h, w) in enumerate(zip(hidden, canvas.heights, canvas.widths)):
            check_tensor(m, f"hidden[{i}]", [resp.shape[0], h, w], dtypes=(torch.bool,))
        raise_occluded(resp, canvas.pack([m.to(resp.device) for m in hidden], fill=False), hidden_floor, hidden_parts)
    mask = pack_masks(allowed, canvas) if allowed is not None else None
    trace = pass_messages(model, resp, canvas, radius=radius, allowed=mask, overwrite=True)
    out = []
    for d in backtrack(model, trace, canvas, thresh, drop_single_level=drop_single_level):
        boxes = part_boxes(d["cells"], d["level"], scales, padx, pady, model.filter_size)
        out.append(RawDetections(d["scores"], d["types"], d["level"], d["cells"], boxes))
    return out
