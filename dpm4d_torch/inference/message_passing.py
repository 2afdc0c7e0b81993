"""Leaf-to-root dynamic programming over the part tree (equations 3 and 4).

All levels of the pyramid are packed into one canvas (:class:`PackedCanvas`), so one step
of the schedule handles every part of one tree depth, every type, every spring, every
level and every image of the batch at once; the only Python loop is over tree depths.

For a child part i with parent j (eq. 4), for each parent type l:

    m_i(l, p) = max_k [ b_i^{l,k} + max_{p_i} ( score_i(k, p_i) − w_i^{l,k} · ψ(p, p_i) ) ]

(−1e10 for a forbidden pair), remembering the arg-max child type k; a part's score (eq. 3)
is its filter response plus the messages of its children. The arg-max child location is
not stored: backtracking asks :func:`child_cells` for it at the few cells it visits.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from dpm4d_torch.inference import native
from dpm4d_torch.inference.kernels import best_child
from dpm4d_torch.inference.distance_transform import (
    DTStats,
    PackedCanvas,
    packed_argmax_at,
    packed_distance_transform_values,
)

__all__ = ["MessageTrace", "pass_messages", "repass_messages", "child_cells"]


@dataclass
class MessageTrace:
    """What backtracking needs from :func:`pass_messages`.

    The pass computes the messages' values only; the winning child cell of a (parent type,
    parent cell) is recovered on demand by :func:`child_cells` from the child's score map
    (the exact window search of that one output, see
    :func:`dpm4d_torch.inference.distance_transform.packed_argmax_at`).

    Attributes:
        root_score: ``(B, T, R, C)`` score of the whole tree per root type and root cell
            (root bias included), -inf outside the levels.
        score: ``(B, P, T, R, C)`` score of every part's subtree (eq. 3: its response plus
            its children's messages) per type and cell.
        best_type: per part i > 0, ``(B, T, R*C)`` uint8 best child type for each parent
            type and parent cell (lowest type among ties; entry 0 is ``None``).
        col_max: per part i > 0, ``(B, N, L, C)``: per distance transform of its tree depth
            (one per unique (kid, child type, spring); the kids of a depth share the tensor)
            and level the column maxima of the x pass (its y certificate).
        col_index: per part i > 0, ``(T, T)`` int64: the transform in ``col_max[i]`` of each
            (parent type, child type) (0 for a forbidden pair).
        radius: the distance-transform window used (``None``: exhaustive).
        stats: distance-transform fallback counts.
        messages: with ``keep_messages``, per part i > 0 its message to its parent
            ``(B, T, R, C)`` (entry 0 is ``None``; for :func:`repass_messages`), else None.
    """

    root_score: torch.Tensor
    score: torch.Tensor
    best_type: list
    col_max: list
    col_index: list
    radius: int | None = 6
    stats: DTStats = field(default_factory=DTStats)
    messages: list | None = None

    def image(self, i: int) -> "MessageTrace":
        """The trace of image ``i`` of the batch alone (a batch of one; views, no copies)."""
        sl = slice(i, i + 1)
        return MessageTrace(
            root_score=self.root_score[sl],
            score=self.score[sl],
            best_type=[None if v is None else v[sl] for v in self.best_type],
            col_max=[None if v is None else v[sl] for v in self.col_max],
            col_index=self.col_index,
            radius=self.radius,
            stats=self.stats,
            messages=None if self.messages is None else [None if v is None else v[sl] for v in self.messages],
        )


@dataclass
class _Depth:
    """One step of the schedule: the kids of one tree depth and the index tensors of their
    messages (structure only: parents, def_index, bias_index; CPU, moved per call)."""

    kids: list[int]
    triples: list[tuple[int, int, int]]  # unique (kid, child type, spring)
    tc: torch.Tensor  # (nt,) kid of each triple
    tk: torch.Tensor  # (nt,) child type
    td: torch.Tensor  # (nt,) spring
    forb: torch.Tensor  # (nk, T, T) bool forbidden pairs
    tabc: torch.Tensor  # (nk, T, T) position of (l, k) in triples, forbidden -> 0
    bidx: torch.Tensor  # (nk, T, T) bias of each pair, forbidden -> 0


def _structure_key(model) -> tuple:
    return (tuple(model.parents.tolist()), model.def_index.data_ptr(), model.def_index._version,
            model.bias_index.data_ptr(), model.bias_index._version)


def _make_step(model, kids: list[int]) -> _Depth:
    """One schedule step over ``kids`` (parts whose messages are computed together)."""
    t = model.num_types
    di = model.def_index.cpu()
    triples: list[tuple[int, int, int]] = []
    pos: dict[tuple[int, int, int], int] = {}
    table = torch.full((len(kids), t, t), -1, dtype=torch.long)
    for a, c in enumerate(kids):
        for l in range(t):
            for k in range(t):
                d = int(di[c, l, k])
                if d < 0:
                    continue
                key3 = (c, k, d)
                if key3 not in pos:
                    pos[key3] = len(triples)
                    triples.append(key3)
                table[a, l, k] = pos[key3]
    kid_t = torch.tensor(kids, dtype=torch.long)
    forb = table < 0
    tc, tk, td = (torch.tensor([x[i] for x in triples], dtype=torch.long) for i in range(3))
    return _Depth(kids, triples, tc, tk, td, forb, table.clamp(min=0), model.bias_index.cpu()[kid_t].clamp(min=0))


def _schedule(model) -> list[_Depth]:
    """Per tree depth (deepest first): kids, unique (kid, child type, spring) triples, the
    ``(n_kids, T, T)`` table of positions of (l, k) in the triple list (-1 forbidden) and the
    index tensors derived from them (cached on the model per structure)."""
    cache = getattr(model, "_dpm_schedule", None)
    key = _structure_key(model)
    if cache is not None and cache[0] == key:
        return cache[1]
    out = [_make_step(model, kids) for kids in reversed(model.levels_by_depth()[1:])]
    model._dpm_schedule = (key, out)
    return out


def _kid_steps(model) -> dict[int, _Depth]:
    """One step per part > 0 alone (:func:`repass_messages`), cached like :func:`_schedule`."""
    cache = getattr(model, "_dpm_kid_steps", None)
    key = _structure_key(model)
    if cache is not None and cache[0] == key:
        return cache[1]
    out = {kid: _make_step(model, [kid]) for kid in range(1, model.num_parts)}
    model._dpm_kid_steps = (key, out)
    return out


def _step_messages(model, step: _Depth, score: torch.Tensor, canvas, radius, stats: DTStats, biases, springs):
    """The messages of ``step``'s kids to their parents (eq. 4) from the part scores
    ``score (B, P, T, R, C)``: ``(msg (B, nk, T, R, C), best type (B, nk, T, R*C) uint8,
    col_max (B, nt, L, C))``."""
    b, p, t, r, c = score.shape
    dev, dt = score.device, score.dtype
    nt = len(step.triples)
    tc, tk, td = step.tc.to(dev), step.tk.to(dev), step.td.to(dev)
    # the part score map each triple reads (several springs per map share it)
    source = tc * t + tk  # (B * nt,)
    if b > 1:
        source = (torch.arange(b, device=dev)[:, None] * (p * t) + source[None, :]).reshape(-1)
    w = springs[td]
    off = model.anchors[td, :2] - 1
    if b > 1:
        w, off = w.repeat(b, 1), off.repeat(b, 1)
    vals, cmax = packed_distance_transform_values(score.view(b * p * t, r, c), w, off, canvas, radius=radius,
                                                  stats=stats, source=source)
    vals = vals.view(b, nt, r * c)
    cmax = cmax.view(b, nt, canvas.num_levels, c)
    nk = len(step.kids)
    forb, tabc = step.forb.to(dev), step.tabc.to(dev)  # (nk, T_l, T_k)
    bias = torch.where(forb, torch.zeros((), dtype=dt, device=dev), biases[step.bidx.to(dev)])
    # running max over child types k; the best type is the last k that was strictly
    # better than the running max, i.e. the lowest k among ties
    msg, kbest = best_child(vals, tabc.view(nk * t, t), bias.view(nk * t, t), forb.view(nk * t, t),
                            type_dtype=torch.uint8)
    return msg.view(b, nk, t, r, c), kbest.view(b, nk, t, r * c), cmax


def pass_messages(
    model,
    responses: torch.Tensor,
    canvas: PackedCanvas,
    *,
    radius: int | None = 6,
    allowed: torch.Tensor | None = None,
    overwrite: bool = False,
    keep_messages: bool = False,
) -> MessageTrace:
    """Run equations 3-4 from the leaves to the root on a packed canvas.

    Args:
        model: a :class:`dpm4d_torch.model.dpm.MixtureOfParts`.
        responses: ``(B, P, T, R, C)`` filter response of every (part, type) on the packed
            canvas of response maps (see :func:`dpm4d_torch.inference.detect.part_responses`),
            -inf outside the levels.
        canvas: the packing of the response maps.
        radius: distance-transform window before the exactness certificate (``None``:
            exhaustive).
        allowed: optional ``(B, P, R, C)`` bool mask of allowed part cells (constrained
            inference for latent positives); other cells score -inf.
        overwrite: the part scores may be accumulated in ``responses`` itself (the caller
            does not need it afterwards; saves a copy of the canvas). It must then be
            contiguous and not need gradients.
        keep_messages: keep every part's message in the trace (:func:`repass_messages`).

    Returns:
        :class:`MessageTrace`.
    """
    b, p, t, r, c = responses.shape
    if t > 255:
        raise ValueError(f"responses: at most 255 types per part are supported, got {t}")
    dt = responses.dtype
    dev = responses.device
    if allowed is not None:
        score = responses.masked_fill(~allowed[:, :, None], float("-inf"))
    elif overwrite and responses.is_contiguous() and not responses.requires_grad:
        score = responses
    else:
        score = responses.clone()
    biases = model.biases.to(dt)
    springs = model.springs.to(dt)
    stats = DTStats()
    best_type: list = [None] * p
    col_max: list = [None] * p
    col_index: list = [None] * p
    messages: list | None = [None] * p if keep_messages else None
    parents = model.parents.tolist()
    for step in _schedule(model):
        msg, kbest, cmax = _step_messages(model, step, score, canvas, radius, stats, biases, springs)
        tabc = step.tabc.to(dev)
        for a, kid in enumerate(step.kids):
            best_type[kid] = kbest[:, a]
            col_max[kid], col_index[kid] = cmax, tabc[a]
            score[:, parents[kid]] += msg[:, a]
            if messages is not None:
                messages[kid] = msg[:, a]
    root_b = biases[model.root_bias_index]  # (T,)
    root = score[:, 0] + root_b[None, :, None, None]
    return MessageTrace(root_score=root, score=score, best_type=best_type, col_max=col_max, col_index=col_index,
                        radius=radius, stats=stats, messages=messages)


def repass_messages(model, trace: MessageTrace, responses: torch.Tensor, part: int, part_response: torch.Tensor,
                    canvas: PackedCanvas) -> MessageTrace:
    """The pass of :func:`pass_messages` with one part's responses changed, reusing the rest.

    Changing part ``part``'s responses changes only the scores of that part and of its
    ancestors: every other subtree's score and message is the one of ``trace``. This
    recomputes the messages along the path from ``part`` to the root (one distance
    transform step per ancestor instead of one per tree depth over all parts), summing
    every parent's messages in the order :func:`pass_messages` does, so the result equals
    ``pass_messages(model, responses')`` with ``responses'[:, part] = part_response``, bit
    for bit (tested). The loss-augmented search of the training's wrong-pose constraints
    runs one such pass per part (:func:`dpm4d_torch.training.latent.most_violated`).

    Args:
        model: the :class:`MixtureOfParts` of ``trace``.
        trace: :func:`pass_messages` of ``responses`` with ``keep_messages=True`` (no
            ``allowed`` mask); not modified.
        responses: ``(B, P, T, R, C)`` the responses ``trace`` was computed from.
        part: the changed part (``0 <= part < P``).
        part_response: ``(B, T, R, C)`` its new responses (-inf outside the levels).
        canvas: the packing of the response maps.

    Returns:
        :class:`MessageTrace` (its own ``score``; the lists share the unchanged parts' tensors
        with ``trace``; no ``messages``).
    """
    if trace.messages is None:
        raise ValueError("trace: computed without keep_messages=True")
    b, p, t, r, c = responses.shape
    if not 0 <= int(part) < p:
        raise ValueError(f"part: expected a part index in 0..{p - 1}, got {part}")
    if tuple(part_response.shape) != (b, t, r, c):
        raise ValueError(f"part_response: expected shape {(b, t, r, c)}, got {tuple(part_response.shape)}")
    dt = responses.dtype
    biases = model.biases.to(dt)
    springs = model.springs.to(dt)
    parents = model.parents.tolist()
    kids_of: list[list[int]] = [[] for _ in range(p)]
    for step in _schedule(model):  # every parent's kids in the pass's order of accumulation
        for kid in step.kids:
            kids_of[parents[kid]].append(kid)
    steps = _kid_steps(model)
    score = trace.score.clone()
    best_type, col_max, col_index = list(trace.best_type), list(trace.col_max), list(trace.col_index)
    messages = list(trace.messages)
    stats = DTStats()
    q, own = int(part), part_response
    while True:
        s = own.clone()
        for kid in kids_of[q]:
            s += messages[kid]
        score[:, q] = s
        if q == 0:
            break
        step = steps[q]
        msg, kbest, cmax = _step_messages(model, step, score, canvas, trace.radius, stats, biases, springs)
        messages[q], best_type[q] = msg[:, 0], kbest[:, 0]
        col_max[q], col_index[q] = cmax, step.tabc[0].to(score.device)
        q = parents[q]
        own = responses[:, q]
    root = score[:, 0] + biases[model.root_bias_index][None, :, None, None]
    return MessageTrace(root_score=root, score=score, best_type=best_type, col_max=col_max, col_index=col_index,
                        radius=trace.radius, stats=stats)


def child_cells(model, trace: MessageTrace, canvas, kids, bi, parent_type, parent_cell):
    """Best type and cell of children given their parents' type and cell (backtracking).

    The type is the pass's ``best_type``; the cell is the arg-max of that (parent type,
    child type) distance transform at the parent's cell, computed exactly for these outputs
    only (:func:`packed_argmax_at`, same window and certificate as the pass). A forbidden
    pair keeps the parent's cell, as the reference.

    Args:
        model: the :class:`MixtureOfParts` that produced ``trace``.
        trace: output of :func:`pass_messages`.
        canvas: the response canvas.
        kids: ``(Q,)`` int64 child part of each query.
        bi: ``(Q,)`` int64 image in the batch.
        parent_type: ``(Q,)`` int64 type of the parent.
        parent_cell: ``(Q,)`` int64 flat canvas cell ``row * C + col`` of the parent.

    Returns:
        ``(child_type (Q,), child_cell (Q,))`` int64.
    """
    dev = parent_cell.device
    q = int(kids.numel())
    ctype = torch.empty(q, dtype=torch.long, device=dev)
    for kid in torch.unique(kids).tolist():
        sel = kids == kid
        ctype[sel] = trace.best_type[kid][bi[sel], parent_type[sel], parent_cell[sel]].long()
    d = model.def_index[kids, parent_type, ctype]
    cell = parent_cell.clone()
    (qi,) = (d >= 0).nonzero(as_tuple=True)
    if qi.numel() == 0:
        return ctype, cell
    b, p, t, r, c = trace.score.shape
    # detections that share a parent configuration share the answer: search each once
    key = (((bi[qi] * p + kids[qi]) * t + parent_type[qi]) * t + ctype[qi]) * (r * c) + parent_cell[qi]
    key, inv = torch.unique(key, return_inverse=True)
    pc = key % (r * c)
    rest = key // (r * c)
    tq, rest = rest % t, rest // t
    lq, rest = rest % t, rest // t
    kq, bq = rest % p, rest // p
    dq = model.def_index[kq, lq, tq]
    lev = canvas.row_level(dev)[pc // c]
    cmax = torch.empty(key.numel(), dtype=trace.score.dtype, device=dev)
    for kid in torch.unique(kq).tolist():
        sel = kq == kid
        cmax[sel] = trace.col_max[kid][bq[sel], trace.col_index[kid][lq[sel], tq[sel]], lev[sel], pc[sel] % c]
    maps = (bq * p + kq) * t + tq
    scores = trace.score.reshape(b * p * t, r, c)
    _, found = packed_argmax_at(scores, maps, pc, model.springs.to(scores.dtype)[dq], model.anchors[dq, :2] - 1,
                                canvas, trace.radius, col_max=cmax,
                                row_max=None if native.usable(scores) else _row_max(trace))
    cell[qi] = found[inv]
    return ctype, cell


def _row_max(trace: MessageTrace) -> torch.Tensor:
    """``(B * P * T, R)`` row maxima of the part scores (the x certificate), cached on the trace."""
    rm = getattr(trace, "_row_max", None)
    if rm is None:
        b, p, t, r, c = trace.score.shape
        rm = trace.score.reshape(b * p * t, r, c).amax(dim=-1)
        trace._row_max = rm
    return rm
