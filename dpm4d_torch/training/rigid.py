"""Stage 1: one rigid template per (part, type), warped positives against random negatives.

The first stage of the reference training (fmp-reference "Training") learns, for every
part ``p`` and type ``t``, a linear template ``F_{p,t}`` and bias ``b_{p,t}`` separating the
windows of part p in the positives of type t from random windows of person-free images:

    J_{p,t} = ½‖F‖² + ½b² + C · [ pos_weight · Σ_{n: t_np = t} max(0, 1 - s_n) + Σ_m max(0, 1 + s_m) ]

with ``s = <F, x> + b``. All (part, type) problems are independent and are solved at once
by full-batch Adam on ``Σ_{p,t} J_{p,t} / (C · (pos_weight · N_{p,t} + M))`` (every
problem normalised by its own size).
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = ["train_rigid_templates"]


def train_rigid_templates(
    pos_windows: torch.Tensor,
    pos_types: torch.Tensor,
    neg_windows: torch.Tensor,
    num_types: int,
    *,
    C: float = 0.002,
    pos_weight: float = 2.0,
    steps: int = 300,
    lr: float = 0.01,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Train all rigid templates.

    Args:
        pos_windows: ``(N, P, C, fs, fs)`` the feature window of every part of every positive.
        pos_types: ``(N, P)`` int64 type of each.
        neg_windows: ``(M, C, fs, fs)`` random negative windows (shared by all parts).
        num_types: T.
        C, pos_weight: SVM constants.
        steps, lr: full-batch Adam iterations and learning rate.

    Returns:
        ``(filters (P, T, C, fs, fs), biases (P, T))`` in the windows' dtype (a (part, type)
        without positives keeps a zero template).
    """
    pos_windows = check_tensor(pos_windows, "pos_windows", ["N", "P", "C", "fs", "fs"], floating=True)
    n, p = pos_windows.shape[:2]
    pos_types = check_tensor(pos_types, "pos_types", [n, p], floating=False)
    neg_windows = check_tensor(neg_windows, "neg_windows", ["M", pos_windows.shape[2], pos_windows.shape[3], pos_windows.shape[4]], floating=True)
    check_positive(C, "C")
    check_positive(steps, "steps")
    t = int(num_types)
    dt = pos_windows.dtype
    d = pos_windows[0, 0].numel()
    xp = pos_windows.reshape(n, p, d)
    xn = neg_windows.reshape(-1, d).to(dt)
    m = xn.shape[0]
    onehot = torch.nn.functional.one_hot(pos_types, t).to(dt)  # (N, P, T)
    counts = onehot.sum(0)  # (P, T)
    norm = C * (pos_weight * counts + m)  # (P, T)
    w = torch.zeros(p, t, d, dtype=dt, requires_grad=True)
    b = torch.zeros(p, t, dtype=dt, requires_grad=True)
    opt = torch.optim.Adam([w, b], lr=lr)
    for _ in range(int(steps)):
        opt.zero_grad(set_to_none=True)
        # positive score of part p with its own type: <w[p, t_np], x_np> + b[p, t_np]
        wp = w[torch.arange(p)[None, :], pos_types]  # (N, P, D)
        sp = (wp * xp).sum(-1) + b[torch.arange(p)[None, :], pos_types]
        hp = (torch.relu(1 - sp)[..., None] * onehot).sum(0)  # (P, T)
        sn = torch.einsum("md,ptd->mpt", xn, w) + b[None]
        hn = torch.relu(1 + sn).sum(0)  # (P, T)
        reg = 0.5 * ((w * w).sum(-1) + b * b)
        loss = ((reg + C * (pos_weight * hp + hn)) / norm).sum()
        loss.backward()
        opt.step()
    with torch.no_grad():
        empty = counts == 0
        w[empty] = 0
        b[empty] = 0
    return w.detach().reshape(p, t, *pos_windows.shape[2:]), b.detach()
