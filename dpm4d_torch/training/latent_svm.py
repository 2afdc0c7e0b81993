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
from typing import Callable, Iterable, Sequence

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
    "slack_hinge",
    "DualSettings",
    "dual_coordinate_descent",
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


def _offset(p: torch.Tensor, centre: torch.Tensor | None) -> torch.Tensor:
    """``p - centre`` where ``p`` is a real weight (non-finite entries, e.g. the -1e10 of
    forbidden pairs, give 0); ``centre`` None: 0."""
    real = torch.isfinite(p) & (p.abs() < 1e9)
    q = p if centre is None else p - centre
    return torch.where(real, q, torch.zeros_like(p))


def regularizer(params: Iterable[torch.Tensor], centres: Sequence[torch.Tensor | None] | None = None) -> torch.Tensor:
    """``½ Σ ‖w − w₀‖²`` over the given parameters (non-finite entries, e.g. the -1e10 of
    forbidden pairs, excluded).

    ``centres`` (one per parameter, or None) is the prior ``w₀``: None (or a None entry) is
    the SVM's ``½‖w‖²``; a published model's weights keep a fine-tuned model near what it
    knew (``train.sgd.prior``), the hinge terms pulling it only as far as the data ask."""
    params = list(params)
    centres = [None] * len(params) if centres is None else list(centres)
    if len(centres) != len(params):
        raise ValueError(f"centres: expected {len(params)} (one per parameter), got {len(centres)}")
    total = None
    for p, c in zip(params, centres):
        q = _offset(p, c)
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
    centres: Sequence[torch.Tensor | None] | None = None,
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
        centres: the regulariser's prior, one per parameter (:func:`regularizer`).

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
        loss = regularizer(params, centres) / norm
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
    groups: torch.Tensor | None = None,
    extra_hinge: Callable[[torch.Tensor], torch.Tensor] | None = None,
    centres: Sequence[torch.Tensor | None] | None = None,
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
        groups: ``(N,)`` int64 example of every row (several configurations of one example
            share its slack: its hinge is that of its highest ``-label · score``, the
            reference's one slack per example); None: every row its own example. The rows
            of one example must have the same label.
        extra_hinge: a further convex term of the scores, ``extra_hinge(s) -> scalar`` on the
            whole ``score_fn()`` vector, whose rows past ``len(labels)`` only it reads (the
            structured wrong-pose constraints, :func:`dpm4d_torch.training.structured.pair_hinge`);
            part of ``J``.
        centres: the regulariser's prior ``w₀``, one per parameter (:func:`regularizer`:
            ``½‖w − w₀‖²``); None: ``½‖w‖²``.

    Returns:
        ``{"objective": best J, "objective_start": J at the start, "steps": n, "loss": best J / norm,
        "decays": number of learning-rate decays}``.
    """
    labels = check_tensor(labels, "labels", ["N"], floating=True, nonempty=False)
    label_hinge = slack_hinge(labels, settings.C, settings.pos_weight, groups)
    n_lab = labels.shape[0]
    if extra_hinge is None:
        hinge_of = label_hinge
    else:
        def hinge_of(s):
            return label_hinge(s[:n_lab]) + extra_hinge(s)
    if num_pos + num_neg == 0:
        raise ValueError("num_pos, num_neg: no examples to train on")
    check_positive(settings.max_steps, "settings.max_steps")
    check_positive(settings.window, "settings.window")
    if not 0 < settings.decay < 1:
        raise ValueError(f"settings.decay: expected a value in (0, 1), got {settings.decay}")
    norm = settings.C * (settings.pos_weight * num_pos + num_neg)
    base = [g["lr"] for g in optimizer.param_groups]
    best, best_w, start = math.inf, None, None
    factor, decays, steps = 1.0, 0, 0
    mark = math.inf  # the best objective at the start of the current window
    since = 0
    for step in range(int(settings.max_steps) + 1):
        optimizer.zero_grad(set_to_none=True)
        s = score_fn()
        hinge = hinge_of(s)
        with torch.no_grad():
            h_all = all_sum(hinge.detach().clone()) if all_sum is not None else hinge.detach()
            j = float(regularizer(params, centres)) + float(h_all)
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
                hinge = hinge_of(s)
            mark, since = best, 0
        loss = hinge / norm
        loss.backward()
        if all_sum is not None:
            for p in params:
                if p.grad is not None:
                    p.grad.copy_(all_sum(p.grad))
        with torch.no_grad():  # the regulariser's gradient, once (not once per rank)
            for p, c in zip(params, centres if centres is not None else [None] * len(params)):
                q = _offset(p, c)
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


def slack_hinge(labels: torch.Tensor, C: float, pos_weight: float = 2.0, groups: torch.Tensor | None = None):
    """``hinge(scores)``: ``C · Σ_examples weight · max(0, max over the example's rows of 1 - label · score)``.

    Args:
        labels: ``(N,)`` +1 / -1 per row.
        C, pos_weight: the SVM's constants (positives weighted ``pos_weight``).
        groups: ``(N,)`` int64 example of every row (rows of one example share its slack, as the
            reference's cached configurations of one negative root location); None: one per row.

    Returns:
        a function of the ``(N,)`` scores giving the scalar hinge (differentiable).
    """
    labels = check_tensor(labels, "labels", ["N"], floating=True, nonempty=False)
    weight = torch.where(labels > 0, pos_weight, 1.0).to(labels.dtype)
    if groups is None:
        return lambda s: C * (weight.to(s.dtype) * torch.relu(1 - labels.to(s.dtype) * s)).sum()
    groups = check_tensor(groups, "groups", [labels.shape[0]], floating=False, nonempty=False).to(labels.device)
    uniq, inv = torch.unique(groups, return_inverse=True)
    g = uniq.numel()
    gl = torch.zeros(g, dtype=labels.dtype, device=labels.device).scatter_(0, inv, labels)
    glab = torch.zeros(g, dtype=labels.dtype, device=labels.device).scatter_reduce(0, inv, labels, "amin", include_self=False)
    if labels.numel() and not torch.equal(gl, glab):
        raise ValueError("groups: the rows of one example have different labels")
    gw = torch.where(gl > 0, pos_weight, 1.0).to(labels.dtype)

    def hinge(s):
        v = 1 - labels.to(s.dtype) * s
        m = torch.full((g,), -math.inf, dtype=s.dtype, device=s.device).scatter_reduce(0, inv, v, "amax", include_self=False)
        return C * (gw.to(s.dtype) * torch.relu(m)).sum()

    return hinge


def positive_threshold(pos_scores: torch.Tensor, percentile: float = 5.0) -> float:
    """The detection threshold: the ``percentile``-th percentile of the positives' scores.

    Uses linear interpolation between order statistics (``torch.quantile``).

    Example:
        >>> positive_threshold(torch.arange(101, dtype=torch.float64), 5.0)
        5.0
    """
    pos_scores = check_tensor(pos_scores, "pos_scores", ["N"], floating=True)
    if not 0 <= percentile <= 100:
        raise ValueError(f"percentile: expected a value in [0, 100], got {percentile}")
    return float(torch.quantile(pos_scores.detach().to(torch.float64), percentile / 100.0))


@dataclass
class DualSettings:
    """Settings of :func:`dual_coordinate_descent` (``train.sgd``, ``solver: dual``).

    Attributes:
        C, pos_weight: the SVM's constants.
        gap: stop when the duality gap is below this fraction of the primal objective (the
            reference: 5 %).
        max_epochs: the most passes over the active examples.
        spring_floor: lower bound of the dx² and dy² spring weights.
    """

    C: float = 0.002
    pos_weight: float = 2.0
    gap: float = 0.05
    max_epochs: int = 50
    spring_floor: float = 0.01


@torch.no_grad()
def dual_coordinate_descent(
    ex,
    labels: torch.Tensor,
    model,
    settings: DualSettings,
    *,
    groups: torch.Tensor | None = None,
    alpha: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> dict:
    """Solve the round's latent-SVM problem exactly in its dual (the reference's solver).

    The primal ``½‖w‖² + Σ_g C_g · max(0, max_{i∈g} 1 - y_i w·x_i)`` with ``w`` the model's
    filters, biases and springs, ``C_g = C · pos_weight`` for positives, ``C`` for negatives,
    rows of one example ``g`` (``groups``) sharing its slack, and the spring weights of dx²
    and dy² bounded below by ``spring_floor``. Its dual: ``max Σ α_i - ½‖w‖² + floor · Σ β``
    over ``α ≥ 0`` with ``Σ_{i∈g} α_i ≤ C_g``, where ``w = u + β``, ``u = Σ α_i y_i x_i`` and
    ``β = max(0, floor - u)`` on the bounded spring coordinates (the maximisation over the
    bounds' multipliers in closed form). Coordinate ascent on one ``α_i`` at a time (step
    ``-(y_i w·x_i - 1) / ‖x_i‖²``, clipped to the box) increases the dual monotonically; each
    epoch visits, in a seeded random order, the rows that can move (``α_i > 0`` or inside
    the margin), and the solver stops when the duality gap is below ``gap`` × the primal
    (fmp-reference "Training": 5 %) or after ``max_epochs``.

    Args:
        ex: :class:`dpm4d_torch.training.examples.DenseExamples` of the round.
        labels: ``(N,)`` +1 / -1.
        model: the :class:`MixtureOfParts` whose ``filters``, ``biases`` and ``springs`` are set
            to the solution (entries no example uses keep their value when it is a forbidden
            pair's ``|b| ≥ 1e9``, else become 0 / the floor, as ``w = u + β`` says).
        settings: :class:`DualSettings`.
        groups: ``(N,)`` int64 example of every row; None: one per row.
        alpha: ``(N,)`` starting dual variables (e.g. the last round's, for the entries kept);
            None: zeros. Clipped into the box.
        generator: seeded (the visiting order).
        progress: ``progress(epoch, primal)``.

    Returns:
        ``{"alpha": (N,) float64, "objective": primal, "dual": dual, "gap": relative gap,
        "epochs": n, "updates": coordinate steps}``.
    """
    labels = check_tensor(labels, "labels", [len(ex)], floating=True, nonempty=False)
    n = len(ex)
    if n == 0:
        raise ValueError("ex: no examples to train on")
    dt = torch.float64
    dev = ex.device
    y = labels.to(device=dev, dtype=dt)
    if groups is None:
        groups = torch.arange(n, device=dev)
    groups = check_tensor(groups, "groups", [n], floating=False).to(dev)
    _, ginv = torch.unique(groups, return_inverse=True)
    ng = int(ginv.max()) + 1
    cap_row = torch.where(y > 0, settings.C * settings.pos_weight, settings.C).to(dt)
    cap = torch.zeros(ng, dtype=dt, device=dev).scatter_reduce(0, ginv, cap_row, "amax", include_self=False)
    a = torch.zeros(n, dtype=dt, device=dev) if alpha is None else alpha.to(device=dev, dtype=dt).clamp(min=0).clone()
    # scale the warm start into the box of every group
    gs = torch.zeros(ng, dtype=dt, device=dev).index_add_(0, ginv, a)
    over = (gs > cap) & (gs > 0)
    if bool(over.any()):
        a = a * torch.where(over, cap / gs.clamp(min=1e-300), torch.ones_like(gs))[ginv]
    gsum = torch.zeros(ng, dtype=dt, device=dev).index_add_(0, ginv, a)
    wdt = ex.windows.dtype
    nf = model.filters.shape[0]
    d = ex.windows.shape[-1]
    # u = Σ α y x (float64 accumulators)
    F = torch.zeros(nf, d, dtype=dt, device=dev)
    B = torch.zeros(model.biases.shape[0], dtype=dt, device=dev)
    U = torch.zeros(model.springs.shape[0], 4, dtype=dt, device=dev)
    ay = a * y
    for s0 in range(0, n, 2048):
        s1 = min(s0 + 2048, n)
        F.index_add_(0, ex.fid[s0:s1].flatten(), (ex.windows[s0:s1].to(dt) * ay[s0:s1, None, None]).flatten(0, 1))
        B.index_add_(0, ex.root_bias[s0:s1], ay[s0:s1])
        B.index_add_(0, ex.bias_idx[s0:s1].flatten(), ay[s0:s1, None].expand_as(ex.bias_idx[s0:s1]).flatten())
        U.index_add_(0, ex.def_idx[s0:s1].flatten(), (-ex.def_feat[s0:s1].to(dt) * ay[s0:s1, None, None]).flatten(0, 1))
    floor = torch.tensor([settings.spring_floor, -math.inf, settings.spring_floor, -math.inf], dtype=dt, device=dev)
    W = torch.maximum(U, floor)
    q = ex.sqnorm.to(dt).clamp(min=1e-12)

    def primal_dual():
        s = ex.scores(F.to(wdt), B.to(wdt), W.to(wdt)).to(dt)
        v = 1 - y * s
        m = torch.full((ng,), -math.inf, dtype=dt, device=dev).scatter_reduce(0, ginv, v, "amax", include_self=False)
        reg = 0.5 * (F.pow(2).sum() + B.pow(2).sum() + W.pow(2).sum())
        primal = float(reg + (cap * m.clamp(min=0)).sum())
        beta = (W - U).clamp(min=0)
        dual = float(a.sum() - reg + (beta * torch.where(torch.isfinite(floor), floor, torch.zeros_like(floor))).sum())
        return s, primal, dual

    g = generator if generator is not None else torch.Generator().manual_seed(0)
    epochs = updates = 0
    s, primal, dual = primal_dual()
    gap = (primal - dual) / max(abs(primal), 1e-12)
    while epochs < int(settings.max_epochs) and gap > settings.gap:
        active = ((a > 0) | (y * s < 1)).nonzero().flatten()
        order = active[torch.randperm(active.numel(), generator=g).to(dev)]
        for i in order.tolist():
            fi, wi = ex.fid[i], ex.windows[i].to(dt)
            bi = ex.bias_idx[i]
            di, df = ex.def_idx[i], ex.def_feat[i].to(dt)
            rb = ex.root_bias[i]
            si = (F[fi] * wi).sum() + B[rb] + B[bi].sum() - (W[di] * df).sum()
            gi = float(y[i] * si) - 1.0
            ai = float(a[i])
            k = int(ginv[i])
            hi = float(cap[k] - gsum[k]) + ai
            new = min(max(ai - gi / float(q[i]), 0.0), max(hi, 0.0))
            delta = new - ai
            if abs(delta) < 1e-15:
                continue
            a[i] = new
            gsum[k] += delta
            step = delta * float(y[i])
            F.index_add_(0, fi, wi, alpha=step)
            B[rb] += step
            B.index_add_(0, bi, torch.full_like(bi, 1, dtype=dt), alpha=step)
            U.index_add_(0, di, df, alpha=-step)
            W[di] = torch.maximum(U[di], floor)
            updates += 1
        epochs += 1
        s, primal, dual = primal_dual()
        gap = (primal - dual) / max(abs(primal), 1e-12)
        if progress is not None:
            progress(epochs, primal)
    # write the solution (forbidden-pair biases, |b| >= 1e9, are no variables: kept)
    keep = model.biases.detach().abs() >= 1e9
    model.filters.data.copy_(F.view_as(model.filters).to(model.filters.dtype))
    model.biases.data.copy_(torch.where(keep, model.biases.detach(), B.to(model.biases.dtype)))
    model.springs.data.copy_(W.to(model.springs.dtype))
    return {"alpha": a, "objective": primal, "dual": dual, "gap": gap, "epochs": epochs, "updates": updates}
