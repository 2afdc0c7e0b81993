"""Leaf-to-root dynamic programming over the part tree (equations 3 and 4).

All levels of the pyramid are packed into one canvas (:class:`PackedCanvas`), so one step
of the schedule handles every part of one tree depth, every type, every spring, every
level and every image of the batch at once; the only Python loop is over tree depths.

For a child part i with parent j (eq. 4), for each parent type l:

    m_i(l, p) = max_k [ b_i^{l,k} + max_{p_i} ( score_i(k, p_i) − w_i^{l,k} · ψ(p, p_i) ) ]

(−1e10 for a forbidden pair), remembering the arg-max child type and location; a part's
score (eq. 3) is its filter response plus the messages of its children.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from dpm4d_torch.inference.distance_transform import DTStats, PackedCanvas, packed_distance_transform

__all__ = ["MessageTrace", "pass_messages"]


@dataclass
class MessageTrace:
    """Arg-max bookkeeping of :func:`pass_messages` for backtracking.

    Attributes:
        root_score: ``(B, T, R, C)`` score of the whole tree per root type and root cell
            (root bias included), -inf outside the levels.
        best_type: per part i > 0, ``(B, T, R*C)`` int64 best child type for each parent
            type and parent cell (entry 0 is ``None``).
        best_loc: per part i > 0, ``(B, T, R*C)`` int64 flat canvas cell of the child.
        stats: distance-transform fallback counts.
    """

    root_score: torch.Tensor
    best_type: list
    best_loc: list
    stats: DTStats = field(default_factory=DTStats)

    def image(self, i: int) -> "MessageTrace":
        """The trace of image ``i`` of the batch alone (a batch of one; views, no copies)."""
        return MessageTrace(
            root_score=self.root_score[i : i + 1],
            best_type=[None if v is None else v[i : i + 1] for v in self.best_type],
            best_loc=[None if v is None else v[i : i + 1] for v in self.best_loc],
            stats=self.stats,
        )


def _schedule(model) -> list[tuple[list[int], list[tuple[int, int, int]], torch.Tensor]]:
    """Per tree depth (deepest first): kids, unique (kid, child type, spring) triples, and the
    ``(n_kids, T, T)`` table of positions of (l, k) in the triple list (-1 forbidden)."""
    cache = getattr(model, "_dpm_schedule", None)
    key = (tuple(model.parents.tolist()), model.def_index.data_ptr(), model.def_index._version)
    if cache is not None and cache[0] == key:
        return cache[1]
    t = model.num_types
    di = model.def_index.cpu()
    out = []
    for kids in reversed(model.levels_by_depth()[1:]):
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
        out.append((kids, triples, table))
    model._dpm_schedule = (key, out)
    return out


def pass_messages(
    model,
    responses: torch.Tensor,
    canvas: PackedCanvas,
    *,
    radius: int | None = 6,
    allowed: torch.Tensor | None = None,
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

    Returns:
        :class:`MessageTrace`.
    """
    b, p, t, r, c = responses.shape
    dt = responses.dtype
    dev = responses.device
    score = responses.clone()
    if allowed is not None:
        score = score.masked_fill(~allowed[:, :, None], float("-inf"))
    biases = model.biases.to(dt)
    springs = model.springs.to(dt)
    anchors = model.anchors
    stats = DTStats()
    best_type: list = [None] * p
    best_loc: list = [None] * p
    rc = r * c
    ident = torch.arange(rc, device=dev)
    for kids, triples, table in _schedule(model):
        nt = len(triples)
        tc = torch.tensor([x[0] for x in triples], device=dev, dtype=torch.long)
        tk = torch.tensor([x[1] for x in triples], device=dev, dtype=torch.long)
        td = torch.tensor([x[2] for x in triples], device=dev, dtype=torch.long)
        maps = score[:, tc, tk]  # (B, nt, R, C)
        w = springs[td].repeat(b, 1)
        off = (anchors[td, :2] - 1).repeat(b, 1)
        vals, args = packed_distance_transform(maps.reshape(b * nt, r, c), w, off, canvas, radius=radius, stats=stats)
        vals = vals.view(b, nt, rc)
        args = args.view(b, nt, rc)
        kid_t = torch.tensor(kids, device=dev, dtype=torch.long)
        nk = len(kids)
        tab = table.to(dev)  # (nk, T_l, T_k), -1 forbidden
        forb = tab < 0
        bidx = model.bias_index[kid_t]  # (nk, T, T)
        bias = torch.where(forb, torch.zeros((), dtype=dt, device=dev), biases[bidx.clamp(min=0)])
        # running max over child types k (ties keep the lowest k, as a max over k would);
        # a forbidden pair scores -1e10 (nothing added to it) at the parent's own cell
        msg = kbest = None
        for k in range(t):
            fk = forb[:, :, k]  # (nk, T_l)
            cand = vals[:, tab[:, :, k].clamp(min=0)]  # (B, nk, T_l, RC)
            if bool(fk.any()):
                cand.masked_fill_(fk[None, :, :, None], -1e10)
            cand.add_(bias[None, :, :, k, None])
            if msg is None:
                msg = cand
                kbest = torch.zeros(cand.shape, dtype=torch.long, device=dev)
            else:
                better = cand > msg
                kbest.masked_fill_(better, k)
                torch.maximum(msg, cand, out=msg)
        # triple chosen per (B, kid, parent type l, cell): tab[kid, l, kbest]
        chosen = tab[torch.arange(nk, device=dev)[None, :, None, None], torch.arange(t, device=dev)[None, None, :, None], kbest]
        # its winning child cell: args[b, chosen, cell]; a forbidden pair stays at the cell
        loc = torch.gather(args, 1, chosen.clamp(min=0).reshape(b, nk * t, rc)).view(b, nk, t, rc)
        loc = torch.where(chosen < 0, ident, loc)
        for a, kid in enumerate(kids):
            best_type[kid] = kbest[:, a]
            best_loc[kid] = loc[:, a]
            par = int(model.parents[kid])
            score[:, par] = score[:, par] + msg[:, a].view(b, t, r, c)
    root_b = biases[model.root_bias_index]  # (T,)
    root = score[:, 0] + root_b[None, :, None, None]
    return MessageTrace(root_score=root, best_type=best_type, best_loc=best_loc, stats=stats)
