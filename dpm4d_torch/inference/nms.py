"""Greedy non-maximum suppression of multi-part detections (both published variants).

The last step of Yang & Ramanan's detection (``nms(boxes, 0.1)`` in pose-release, see
``../shared/docs/fmp-reference.md`` "NMS" and "Detection" step 5): detections are ranked by
score and each pick suppresses the remaining detections that overlap it too much, the
overlap of two detections being taken part by part.

Variants:
    ``"v1.4"``: if there are more than 10,000 detections keep the 10,000 best (stable
    descending sort by score; ties keep the lower index); order by score descending, stable;
    repeatedly pick the first remaining detection ``i`` and drop every remaining ``j`` with
    ``max_p inter(i_p, j_p) / area(j_p) > overlap`` (the area of the OTHER detection's part
    box).

    ``"v1.3"``: keep the 1,000 best (same rule); each detection has its P part boxes plus
    one box enclosing all of them; order ascending by score (stable) and pick the LAST
    remaining (so among equal scores the highest index is picked first, unlike v1.4);
    overlap ``max_p inter(i_p, j_p) / area(i_p)`` over the P + 1 boxes (the area of the
    PICKED detection's box).

Box convention: ``x1 y1 x2 y2`` are inclusive pixel coordinates: a box covers the pixels
``x1 .. x2``, so ``area = (x2 - x1 + 1) * (y2 - y1 + 1)`` and the intersection width is
``min(x2) - max(x1) + 1`` clamped at 0 (the reference's "+1" areas). The arithmetic only
uses coordinate differences, so 0-based boxes (this package's convention) and the
reference's 1-based boxes give the same result; :mod:`dpm4d_torch.compat.pose_release.nms`
passes the reference numbers unchanged, for bit-exactness. The overlaps are computed in
float64 whatever the input dtype (float32 boxes are exactly representable in float64), so
float32 and float64 inputs with the same values give the same picks.
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_finite, check_in, check_positive, check_tensor

__all__ = ["VARIANT_CAPS", "nms", "part_overlaps"]

#: Detections kept before suppression, per variant (the best ones by score).
VARIANT_CAPS = {"v1.4": 10_000, "v1.3": 1_000}


def _stable_argsort(scores: torch.Tensor, descending: bool) -> torch.Tensor:
    return torch.sort(scores, descending=descending, stable=True).indices


def _enclosing(boxes: torch.Tensor) -> torch.Tensor:
    """(N, P, 4) -> (N, P + 1, 4): the parts plus the box enclosing all of them."""
    enc = torch.stack(
        (
            boxes[..., 0].amin(dim=1),
            boxes[..., 1].amin(dim=1),
            boxes[..., 2].amax(dim=1),
            boxes[..., 3].amax(dim=1),
        ),
        dim=-1,
    )
    return torch.cat((boxes, enc.unsqueeze(1)), dim=1)


def _intersections(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Part-wise intersection areas of ``a`` (..., P, 4) and ``b`` (..., P, 4) (broadcast)."""
    w = torch.minimum(a[..., 2], b[..., 2]) - torch.maximum(a[..., 0], b[..., 0]) + 1
    h = torch.minimum(a[..., 3], b[..., 3]) - torch.maximum(a[..., 1], b[..., 1]) + 1
    return w.clamp(min=0) * h.clamp(min=0)


def _areas(b: torch.Tensor) -> torch.Tensor:
    return (b[..., 2] - b[..., 0] + 1) * (b[..., 3] - b[..., 1] + 1)


def part_overlaps(picked: torch.Tensor, others: torch.Tensor, variant: str = "v1.4") -> torch.Tensor:
    """Overlap of one picked detection with each of several others (the NMS criterion).

    Args:
        picked: ``(P, 4)`` part boxes ``x1 y1 x2 y2`` (inclusive pixels) of the pick.
        others: ``(M, P, 4)`` part boxes of the other detections.
        variant: ``"v1.4"`` (divide by the other detection's part area, P boxes) or
            ``"v1.3"`` (P part boxes plus the enclosing box, divide by the picked
            detection's area).

    Returns:
        ``(M,)`` float64: ``max`` over the boxes of intersection / area.
    """
    check_in(variant, "variant", tuple(VARIANT_CAPS))
    picked = check_tensor(picked, "picked", ["P", 4], floating=True)
    others = check_tensor(others, "others", ["M", picked.shape[0], 4], floating=True, nonempty=False)
    return _part_overlaps(picked.double(), others.double(), variant)


def _part_overlaps(picked: torch.Tensor, others: torch.Tensor, variant: str) -> torch.Tensor:
    inter = _intersections(picked.unsqueeze(0), others)  # (M, P')
    if variant == "v1.4":
        o = inter / _areas(others)
    else:
        o = inter / _areas(picked).unsqueeze(0)
    return o.amax(dim=1)


_BLOCK_ELEMENTS = 1 << 16  # box pairs per block: temporaries stay cache-sized (CPU)
_MAX_BLOCK = 64


def _nms(boxes: torch.Tensor, scores: torch.Tensor, overlap: float, variant: str) -> torch.Tensor:
    """Core: float64 boxes (N, P, 4), scores (N,) -> int64 picks in pick order.

    Greedy NMS, computed by blocks: the next ``B`` still-alive detections in pick priority
    are compared with every alive detection from the block on at once (a ``(B, L, P)``
    broadcast); the greedy choice inside the block is resolved on the small ``(B, B)``
    suppression matrix, and the block's picks then suppress the later detections in one
    step. This is exactly the one-pick-at-a-time greedy loop, whatever ``B``: ``B`` starts
    at 1 (a pick usually suppresses most detections) and doubles, up to 64, while the
    picks suppress less than half of the rest (few suppressions: fewer, larger steps); a
    block never holds more than ``_BLOCK_ELEMENTS`` box pairs (CPU caches: larger blocks
    measured slower, see ``python -m dpm4d_torch.bench nms``).
    """
    n = boxes.shape[0]
    dev = boxes.device
    idx = torch.arange(n, device=dev)
    cap = VARIANT_CAPS[variant]
    if n > cap:
        idx = _stable_argsort(scores, descending=True)[:cap]
    if variant == "v1.4":
        order = idx[_stable_argsort(scores[idx], descending=True)]
        b = boxes[order]
    else:
        order = idx[_stable_argsort(scores[idx], descending=False)]
        order = order.flip(0)  # pick the last of the ascending order first
        b = _enclosing(boxes[order])
    m, parts = b.shape[0], b.shape[1]
    x1, y1, x2, y2 = (b[..., c].contiguous() for c in range(4))  # (M, P') each
    area = (x2 - x1 + 1) * (y2 - y1 + 1)
    alive = torch.ones(m, dtype=torch.bool, device=dev)
    picks: list[torch.Tensor] = []
    want = 1  # block size: doubled while picks suppress little, halved when they suppress much
    while True:
        later = alive.nonzero().squeeze(1)  # alive rows, ascending priority
        if later.numel() == 0:
            break
        nb = max(1, min(want, _MAX_BLOCK, later.numel(), _BLOCK_ELEMENTS // (later.numel() * parts)))
        blk = later[:nb]
        w = torch.minimum(x2[blk].unsqueeze(1), x2[later].unsqueeze(0))
        w -= torch.maximum(x1[blk].unsqueeze(1), x1[later].unsqueeze(0))
        h = torch.minimum(y2[blk].unsqueeze(1), y2[later].unsqueeze(0))
        h -= torch.maximum(y1[blk].unsqueeze(1), y1[later].unsqueeze(0))
        inter = (w + 1).clamp_(min=0) * (h + 1).clamp_(min=0)  # (B, L, P')
        denom = area[later].unsqueeze(0) if variant == "v1.4" else area[blk].unsqueeze(1)
        sup = (inter / denom).amax(dim=2) > overlap  # (B, L): row b would suppress column l
        inside = sup[:, :nb].tolist()
        chosen: list[int] = []
        dead = [False] * nb
        for r in range(nb):
            if dead[r]:
                continue
            chosen.append(r)
            row = inside[r]
            for c in range(r + 1, nb):
                if row[c]:
                    dead[c] = True
        ch = torch.tensor(chosen, dtype=torch.long, device=dev)
        picks.append(blk[ch])
        alive[blk] = False
        if later.numel() > nb:
            kill = sup[ch, nb:].any(dim=0)
            alive[later[nb:][kill]] = False
            killed = int(kill.sum())
            want = min(2 * want, _MAX_BLOCK) if 2 * killed < later.numel() - nb else max(1, want // 2)
    if not picks:
        return torch.zeros(0, dtype=torch.long, device=dev)
    return order[torch.cat(picks)]


def nms(boxes: torch.Tensor, scores: torch.Tensor, overlap: float = 0.1, variant: str = "v1.4") -> torch.Tensor:
    """Greedy non-maximum suppression of multi-part detections (fmp-reference.md "NMS").

    Args:
        boxes: ``(N, P, 4)`` floating, per detection its P part boxes ``x1 y1 x2 y2`` in
            inclusive pixel coordinates (0-based in this package; area
            ``(x2 - x1 + 1)(y2 - y1 + 1)``). ``N`` may be 0.
        scores: ``(N,)`` floating detection scores (higher is better).
        overlap: suppression threshold; a detection is dropped when its overlap with a pick
            exceeds it (strictly). The demo uses 0.1.
        variant: ``"v1.4"`` or ``"v1.3"`` (see the module docstring).

    Returns:
        ``(K,)`` int64 indices into ``boxes`` of the kept detections, in pick order (best
        first).

    Example:
        >>> b = torch.tensor([[[0., 0., 9., 9.]], [[1., 1., 10., 10.]], [[50., 50., 59., 59.]]])
        >>> nms(b, torch.tensor([0.5, 0.9, 0.1]), 0.1).tolist()
        [1, 2]
    """
    check_in(variant, "variant", tuple(VARIANT_CAPS))
    check_positive(overlap, "overlap", strict=False)
    boxes = check_tensor(boxes, "boxes", ["N", "P", 4], floating=True, nonempty=False)
    if boxes.shape[1] == 0:
        raise ValueError(f"boxes: expected at least one part box per detection, got shape {tuple(boxes.shape)}")
    scores = check_tensor(scores, "scores", [boxes.shape[0]], floating=True, nonempty=False)
    check_finite(boxes, "boxes")
    check_finite(scores, "scores")
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    return _nms(boxes.double(), scores.double(), float(overlap), variant)
