"""Temporal smoothing of the elbow/knee choice over a video: a Viterbi over the candidates
(:func:`smooth_choices`) and its use by the lifting's coarse search."""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor

__all__ = ["smooth_choices"]


def _transition(a, b, weight, sigma, cap):
    """``weight · min(|a - b|² / sigma², cap)`` over the last dim; 0 where either is NaN."""
    c = weight * (((a - b) ** 2).sum(-1) / (sigma * sigma)).clamp_max(cap)
    return torch.where(torch.isnan(c), torch.zeros_like(c), c)


def _chain_links(sequence) -> list[int]:
    """``pred[t]``: the last earlier row with the same non-None key, else -1."""
    last: dict = {}
    pred = []
    for t, key in enumerate(sequence):
        if key is None:
            pred.append(-1)
            continue
        pred.append(last.get(key, -1))
        last[key] = t
    return pred


def smooth_choices(
    unary: torch.Tensor,
    offsets: torch.Tensor,
    pred: Sequence[int] | torch.Tensor,
    weight: float,
    sigma: float,
    cap: float = float("inf"),
) -> torch.Tensor:
    """Jointly chosen candidates over video frames (Viterbi): the temporal smoothing of the
    elbow/knee choice.

    Minimises, per limb, ``sum_t unary[t, k_t] + sum_{t: pred[t] >= 0} w · min(|offsets[t, k_t]
    - offsets[pred[t], k_pred]|² / sigma², cap)`` exactly (dynamic programming along each
    chain of rows linked by ``pred``). A transition with a NaN offset costs 0 (the chain is
    cut there for that limb, e.g. a limb not inferred).

    Args:
        unary: ``(T, L, K)`` cost of candidate ``k`` of limb ``l`` in row ``t`` (``inf``:
            excluded; each row needs a finite one), floating.
        offsets: ``(T, L, K, 3)`` mm, what the transition compares (in :func:`lift_pose`: the
            elbow/knee minus the shoulder/hip, camera frame), same dtype; NaN allowed.
        pred: ``T`` ints, the previous row (earlier, ``< t``) of row ``t``'s chain, or -1;
            each row is the predecessor of at most one row (chains, not trees).
        weight, sigma (mm), cap: the transition cost (``weight >= 0``, ``sigma > 0``).

    Returns:
        ``(T, L)`` int64 chosen candidates (the argmin of ``unary`` where ``weight == 0`` or
        no row is linked).
    """
    check_tensor(unary, "unary", ["T", "L", "K"], floating=True)
    check_tensor(offsets, "offsets", list(unary.shape) + [3], floating=True)
    if offsets.dtype != unary.dtype:
        raise ValueError(f"offsets: dtype {offsets.dtype} differs from unary's {unary.dtype}")
    T = unary.shape[0]
    pred = [int(p) for p in (pred.tolist() if isinstance(pred, torch.Tensor) else pred)]
    if len(pred) != T:
        raise ValueError(f"pred: expected {T} entries, got {len(pred)}")
    if any(not -1 <= p < t for t, p in enumerate(pred)):
        raise ValueError("pred: every entry must be -1 or an earlier row")
    linked = [p for p in pred if p >= 0]
    if len(linked) != len(set(linked)):
        raise ValueError("pred: a row is the predecessor of several rows (chains only)")
    if not float(weight) >= 0 or not float(sigma) > 0:
        raise ValueError(f"weight, sigma: expected weight >= 0 and sigma > 0, got {weight}, {sigma}")
    return _smooth_choices(unary, offsets, pred, float(weight), float(sigma), float(cap))


def _smooth_choices(unary, offsets, pred, weight, sigma, cap):
    T, L, K = unary.shape
    u = torch.where(torch.isnan(unary), torch.full_like(unary, float("inf")), unary)
    D = u.clone()
    back = torch.zeros((T, L, K), dtype=torch.long, device=unary.device)
    for t in range(T):
        p = pred[t]
        if p < 0:
            continue
        tr = _transition(offsets[p].unsqueeze(2), offsets[t].unsqueeze(1), weight, sigma, cap)  # (L, Kp, Kt)
        m, arg = (D[p].unsqueeze(-1) + tr).min(1)
        D[t] = u[t] + m
        back[t] = arg
    has_succ = set(p for p in pred if p >= 0)
    out = torch.zeros((T, L), dtype=torch.long, device=unary.device)
    for t in reversed(range(T)):
        if t in has_succ:
            continue
        k = D[t].argmin(-1)  # (L,)
        r = t
        while True:
            out[r] = k
            if pred[r] < 0:
                break
            k = torch.gather(back[r], 1, k.unsqueeze(-1)).squeeze(-1)
            r = pred[r]
    return out


class _TemporalChooser:
    """Stage A's choice for keyed rows: the Viterbi over the (swivel x branch) states, each
    state's cost the cheapest of its end-depth corrections; then the neighbours' choices
    as a cost for the fine grid."""

    def __init__(self, sequence, previous, inferred, n_swivel, inner, st):
        self.pred = _chain_links(sequence)
        self.succ = [-1] * len(self.pred)
        for t, p in enumerate(self.pred):
            if p >= 0:
                self.succ[p] = t
        self.first = next((t for t, k in enumerate(sequence) if k is not None), None)
        self.previous, self.inferred = previous, inferred
        self.states, self.inner, self.st = 2 * n_swivel, inner, st
        self.prev_off = self.next_off = None

    def _tr(self, a, b):
        st = self.st
        return _transition(a, b, st.temporal_weight, st.temporal_sigma, st.temporal_cap)

    def __call__(self, cost, E, S):
        B = cost.shape[0]
        U = cost.reshape(B, 4, self.states, self.inner)
        u, j = U.min(-1)  # (B, 4, states): each state's best end-depth correction
        V = (E - S).reshape(B, 4, self.states, self.inner, 3)
        V = torch.gather(V, 3, j[..., None, None].expand(B, 4, self.states, 1, 3)).squeeze(3)
        V = torch.where(self.inferred[..., None, None], V, torch.full_like(V, float("nan")))
        if self.previous is not None and self.first is not None:
            u = u.clone()
            u[self.first] = u[self.first] + self._tr(self.previous.to(V).unsqueeze(1), V[self.first])
        k = _smooth_choices(u, V, self.pred, self.st.temporal_weight, self.st.temporal_sigma, self.st.temporal_cap)
        chosen = torch.gather(V, 2, k[..., None, None].expand(B, 4, 1, 3)).squeeze(2)  # (B, 4, 3)
        nanv = torch.full_like(chosen[0], float("nan"))
        prev = [chosen[p] if p >= 0 else nanv for p in self.pred]
        if self.previous is not None and self.first is not None:
            prev[self.first] = self.previous.to(chosen)
        self.prev_off = torch.stack(prev)
        self.next_off = torch.stack([chosen[n] if n >= 0 else nanv for n in self.succ])
        return (k * self.inner + torch.gather(j, 2, k.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1)

    def neighbour_cost(self, S, E):
        v = E - S  # (B, 4, K, 3)
        return self._tr(self.prev_off.unsqueeze(2), v) + self._tr(self.next_off.unsqueeze(2), v)
