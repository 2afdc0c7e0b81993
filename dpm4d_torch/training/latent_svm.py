"""The latent structural SVM objective of the mixture-of-parts model, minimised by (sub)gradient steps.

With the latent configurations fixed (the best labelled-overlapping configuration of
every positive, the cached hard negatives; fmp-reference "Training"), training
minimises the primal

    J(w) = ½‖w‖² + C · [ pos_weight · Σ_pos max(0, 1 - S(x)) + Σ_neg max(0, 1 + S(x)) ]

where ``S`` is the score of a configuration (the paper's equation 2, given by the
model's differentiable ``score_configuration``), ``C = 0.002`` and ``pos_weight = 2``
as in the reference. The reference uses dual coordinate descent stopped at a 5 %
duality gap; we minimise the same primal with ``torch.optim`` optimisers, in two ways:
:func:`full_batch_round` takes steps of the exact objective over the round's whole
fixed example set until it converges (fixed backbones, the default), and
:func:`sgd_round` takes minibatch steps (which also trains a learned backbone through
the score). Every minibatch step of :func:`sgd_round` minimises an unbiased
minibatch estimate of ``J / (C · (pos_weight·N_pos + N_neg))`` (same minimiser, a
learning-rate scale that does not depend on the data size), and afterwards
projects the springs onto the concave set: weights of dx² and dy² ≥ 0.01
(:func:`project_springs_`).

Distributed training averages gradients across ranks (DDP); every rank's estimate is
unbiased for the whole objective when ``num_pos`` / ``num_neg`` are the *global*
counts, so the average is too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable

import torch

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = [
    "hinge_loss",
    "regularizer",
    "objective",
    "project_springs_",
    "SGDSettings",
    "sgd_round",
    "FullBatchSettings",
    "full_batch_round",
    "positive_threshold",
]


def hinge_loss(pos_scores: torch.Tensor, neg_scores: torch.Tensor, C: float, pos_weight: float = 2.0) -> torch.Tensor:
    """``C · (pos_weight · Σ max(0, 1 - s_pos) + Σ max(0, 1 + s_neg))``.

    Args:
        pos_scores: ``(Np,)`` scores of positives (may be empty).
        neg_scores: ``(Nn,)`` scores of negatives (may be empty).
        C, pos_weight: the SVM's constants.

    Returns:
        scalar tensor (dtype of the scores), differentiable.
    """
    pos_scores = check_tensor(pos_scores, "pos_scores", ["Np"], floating=True, nonempty=False)
    neg_scores = check_tensor(neg_scores, "neg_scores", ["Nn"], floating=True, nonempty=False)
    check_positive(C, "C")
    check_positive(pos_weight, "pos_weight")
    hp = torch.relu(1 - pos_scores).sum()
    hn = torch.relu(1 + neg_scores).sum()
    return C * (pos_weight * hp + hn)


def regularizer(params: Iterable[torch.Tensor]) -> torch.Tensor:
    """``½ Σ ‖w‖²`` over the given parameters (non-finite entries, e.g. the -1e10 of forbidden pairs, excluded)."""
    total = None
    for p in params:
        q = torch.where(torch.isfinite(p) & (p.abs() < 1e9), p, torch.zeros_like(p))
        t = 0.5 * (q * q).sum()
        total = t if total is None else total + t.to(total.dtype)
    if total is None:
        raise ValueError("params: no parameters given")
    return total


def objective(pos_scores: torch.Tensor, neg_scores: torch.Tensor, params: Iterable[torch.Tensor], C: float, pos_weight: float = 2.0) -> torch.Tensor:
    """The full primal ``J(w) = ½‖w‖² + hinge_loss`` (scalar)."""
    return regularizer(params) + hinge_loss(pos_scores, neg_scores, C, pos_weight)


@torch.no_grad()
def project_springs_(springs: torch.Tensor, floor: float = 0.01) -> torch.Tensor:
    """In place: spring weights on ``(dx², dx, dy², dy)`` with ``w[..., 0], w[..., 2] ≥ floor``.

    Keeps every deformation cost concave (fmp-reference: training enforces w1, w3 ≥ 0.01).

    Args:
        springs: ``(..., 4)`` float.

    Returns:
        ``springs`` (modified).
    """
    if springs.shape[-1] != 4:
        raise ValueError(f"springs: last dimension must be 4 (dx², dx, dy², dy), got shape {tuple(springs.shape)}")
    springs[..., 0].clamp_(min=floor)
    springs[..., 2].clamp_(min=floor)
    return springs


@dataclass
class SGDSettings:
    """Settings of one optimisation round (``configs/train/*.yaml``, ``train.sgd``).

    Attributes:
        C: SVM constant (reference 0.002).
        pos_weight: weight of the positives' hinge (reference 2).
        steps: SGD steps per round.
        pos_batch, neg_batch: positives / negatives per step (per rank).
    """

    C: float = 0.002
    pos_weight: float = 2.0
    steps: int = 100
    pos_batch: int = 16
    neg_batch: int = 32


def sgd_round(
    score_fn: Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]],
    params: list[torch.Tensor],
    optimizer: torch.optim.Optimizer,
    num_pos: int,
    num_neg: int,
    settings: SGDSettings,
    generator: torch.Generator,
    *,
    local_pos: int | None = None,
    local_neg: int | None = None,
    after_step: Callable[[], None] | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> dict:
    """Run ``settings.steps`` minibatch SGD steps on the normalised objective.

    Args:
        score_fn: ``score_fn(pos_idx, neg_idx) -> (pos_scores, neg_scores)``: indices
            ``(b_p,)`` / ``(b_n,)`` int64 into this rank's positives / negatives (either may
            be empty), scores with gradient to ``params``. One call per step (DDP needs
            one forward per backward).
        params: the regularised parameters (``½‖w‖²`` is computed on them).
        optimizer: a ``torch.optim`` optimiser over the trainable parameters.
        num_pos, num_neg: global numbers of positives / negatives (all ranks).
        settings: :class:`SGDSettings`.
        generator: seeded generator for the minibatch draws (uniform, with replacement).
        local_pos, local_neg: this rank's counts (default the global ones).
        after_step: called after every optimiser step (the spring projection).
        progress: ``progress(step, loss)`` (e.g. a tqdm update).

    Returns:
        ``{"loss": mean normalised minibatch objective over the round, "steps": n}``.
    """
    lp = num_pos if local_pos is None else local_pos
    ln = num_neg if local_neg is None else local_neg
    if num_pos + num_neg == 0:
        raise ValueError("num_pos, num_neg: no examples to train on")
    norm = settings.C * (settings.pos_weight * num_pos + num_neg)
    total = 0.0
    empty = torch.zeros(0, dtype=torch.int64)
    for step in range(int(settings.steps)):
        optimizer.zero_grad(set_to_none=True)
        ip = torch.randint(0, lp, (min(settings.pos_batch, lp),), generator=generator) if lp > 0 else empty
        ineg = torch.randint(0, ln, (min(settings.neg_batch, ln),), generator=generator) if ln > 0 else empty
        sp, sn = score_fn(ip, ineg)
        loss = regularizer(params) / norm
        if ip.numel():
            loss = loss + (settings.pos_weight * torch.relu(1 - sp).sum() * (num_pos / ip.numel())) * settings.C / norm
        if ineg.numel():
            loss = loss + (torch.relu(1 + sn).sum() * (num_neg / ineg.numel())) * settings.C / norm
        loss.backward()
        optimizer.step()
        if after_step is not None:
            after_step()
        total += float(loss.detach())
        if progress is not None:
            progress(step, float(loss.detach()))
    return {"loss": total / max(int(settings.steps), 1), "steps": int(settings.steps)}


@dataclass
class FullBatchSettings:
    """Settings of :func:`full_batch_round` (``train.sgd``).

    Attributes:
        C, pos_weight: the SVM's constants.
        max_steps: the most full-batch steps per round.
        tol, window: a plateau is ``window`` steps in which the best objective improved by
            less than ``tol`` (relative); at a plateau the learning rate is multiplied by
            ``decay`` and the parameters return to the best iterate.
        decay: see ``tol``.
        min_lr_factor: the round ends when the learning rate has decayed below this
            fraction of the optimiser's initial one.
    """

    C: float = 0.002
    pos_weight: float = 2.0
    max_steps: int = 300
    tol: float = 1e-3
    window: int = 10
    decay: float = 0.5
    min_lr_factor: float = 0.05


def full_batch_round(
    score_fn: Callable[[], torch.Tensor],
    labels: torch.Tensor,
    params: list[torch.Tensor],
    optimizer: torch.optim.Optimizer,
    num_pos: int,
    num_neg: int,
    settings: FullBatchSettings,
    *,
    all_sum: Callable[[torch.Tensor], torch.Tensor] | None = None,
    after_step: Callable[[], None] | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> dict:
    """Minimise the round's objective ``J(w)`` on its fixed example set, to convergence.

    With the latent configurations fixed, ``J`` is convex in ``w`` (every score is linear
    in ``w``), and every step here is a (sub)gradient step of the exact ``J`` over all
    examples (no sampling): the reference solves the same problem to a 5 % duality gap,
    minibatch steps that see the cache less than once per round leave the templates at
    the size of one step. The learning rate of ``optimizer`` is decayed at plateaus of the
    objective (``settings``: no relative improvement of ``tol`` in ``window`` steps:
    multiply by ``decay`` and restart from the best iterate) until it falls below
    ``min_lr_factor`` of its initial value or ``max_steps`` steps were taken. The
    parameters end at the best iterate seen (after the projection of ``after_step``).

    Args:
        score_fn: ``score_fn() -> (N,)`` scores of this rank's examples, differentiable in
            ``params``.
        labels: ``(N,)`` +1 (positive) / -1 (negative), this rank's.
        params: the regularised parameters (``½‖w‖²``), all trainable.
        optimizer: a fresh ``torch.optim`` optimiser over ``params``.
        num_pos, num_neg: global counts (all ranks).
        settings: :class:`FullBatchSettings`.
        all_sum: sums a tensor over ranks (distributed; applied to the hinge and to the
            gradients); None in one process.
        after_step: called after every step (the spring projection).
        progress: ``progress(step, objective)``.

    Returns:
        ``{"objective": best J, "objective_start": J at the start, "steps": n, "loss": best J / norm,
        "decays": number of learning-rate decays}``.
    """
    labels = check_tensor(labels, "labels", ["N"], floating=True, nonempty=False)
    if num_pos + num_neg == 0:
        raise ValueError("num_pos, num_neg: no examples to train on")
    check_positive(settings.max_steps, "settings.max_steps")
    check_positive(settings.window, "settings.window")
    if not 0 < settings.decay < 1:
        raise ValueError(f"settings.decay: expected a value in (0, 1), got {settings.decay}")
    norm = settings.C * (settings.pos_weight * num_pos + num_neg)
    weight = torch.where(labels > 0, settings.pos_weight, 1.0).to(labels.dtype)
    base = [g["lr"] for g in optimizer.param_groups]
    best, best_w, start = math.inf, None, None
    factor, decays, steps = 1.0, 0, 0
    mark = math.inf  # the best objective at the start of the current window
    since = 0
    for step in range(int(settings.max_steps) + 1):
        optimizer.zero_grad(set_to_none=True)
        s = score_fn()
        hinge = settings.C * (weight.to(s.dtype) * torch.relu(1 - labels.to(s.dtype) * s)).sum()
        with torch.no_grad():
            h_all = all_sum(hinge.detach().clone()) if all_sum is not None else hinge.detach()
            j = float(regularizer(params)) + float(h_all)
        if start is None:
            start = mark = j
        if j < best:
            best = j
            best_w = [p.detach().clone() for p in params]
        if progress is not None:
            progress(step, j)
        if step == int(settings.max_steps):
            break
        since += 1
        if since >= settings.window:
            if mark - best <= settings.tol * abs(best):  # a plateau: smaller steps from the best point
                factor *= settings.decay
                decays += 1
                if factor < settings.min_lr_factor:
                    break
                with torch.no_grad():
                    for p, w in zip(params, best_w):
                        p.copy_(w)
                for grp, lr in zip(optimizer.param_groups, base):
                    grp["lr"] = lr * factor
                optimizer.zero_grad(set_to_none=True)
                s = score_fn()
                hinge = settings.C * (weight.to(s.dtype) * torch.relu(1 - labels.to(s.dtype) * s)).sum()
            mark, since = best, 0
        loss = hinge / norm
        loss.backward()
        if all_sum is not None:
            for p in params:
                if p.grad is not None:
                    p.grad.copy_(all_sum(p.grad))
        with torch.no_grad():  # the regulariser's gradient, once (not once per rank)
            for p in params:
                q = torch.where(torch.isfinite(p) & (p.abs() < 1e9), p, torch.zeros_like(p))
                p.grad = q / norm if p.grad is None else p.grad + q / norm
        optimizer.step()
        steps += 1
        if after_step is not None:
            after_step()
    for grp, lr in zip(optimizer.param_groups, base):
        grp["lr"] = lr
    with torch.no_grad():
        for p, w in zip(params, best_w):
            p.copy_(w)
    return {"objective": best, "objective_start": start, "steps": steps, "loss": best / norm, "decays": decays}


def positive_threshold(pos_scores: torch.Tensor, percentile: float = 5.0) -> float:
    """The detection threshold: the ``percentile``-th percentile of the positives' scores.

    Uses linear interpolation between order statistics (``torch.quantile``).
    """
    pos_scores = check_tensor(pos_scores, "pos_scores", ["N"], floating=True)
    if not 0 <= percentile <= 100:
        raise ValueError(f"percentile: expected a value in [0, 100], got {percentile}")
    return float(torch.quantile(pos_scores.detach().to(torch.float64), percentile / 100.0))
