"""The IK candidate search of one batch (steps 3-4 of :func:`~dpm4d_torch.kinematics.lifting.lift_pose`).

A candidate limb is the plain DH elbow/knee of one elbow branch (eqs. 9-11, the hand / foot
the target), turned by a swivel angle about the base -> end line, with the base (shoulder /
hip) and the end each moved along its viewing ray (the lifted depth is the surface's, the
joint lies an unknown distance behind it). Candidates are scored by the depth evidence
(:class:`~dpm4d_torch.kinematics.lifting.evidence._LimbEvidence`): one coarse grid of
swivel x branch x end hypothesis x base shift x end shift, then finer grids around the
cheapest candidate.

The limbs are the body's ``pytorch_kinematics`` chains (``body.chains()``, built by
:func:`~dpm4d_torch.kinematics.dh.limb_chains` from ``body.dh_tables()``): a candidate's
elbow / knee is the chains' frame 2 for its joint angles
(:class:`~dpm4d_torch.kinematics.dh.ChainPoints`, the chains' batched forward kinematics to
one frame, generated from their parameters), and the chosen candidates are checked against
the chains' wrist / ankle centre (frame 3) and, where the closed form misses the target,
refined on the chains' Jacobian (:func:`~dpm4d_torch.kinematics.ik.refine_position_ik`).

Shapes: ``B`` frames, the four limbs, ``K`` candidates per limb; mm in the camera frame.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from dpm4d_torch.kinematics.body import LIMBS, axis_angle_matrix
from dpm4d_torch.kinematics.dh import ChainPoints, sub_chain
from dpm4d_torch.kinematics.ik import _position_ik, refine_position_ik
from dpm4d_torch.kinematics.lifting.temporal import _TemporalChooser


def _rotate_about(v, axis, angle):
    """Rotate ``v (..., 3)`` about unit ``axis (..., 3)`` by ``angle (...)``."""
    return (axis_angle_matrix(axis, angle) @ v.unsqueeze(-1)).squeeze(-1)


class _Choice(NamedTuple):
    """The chosen candidate of each limb, ``(B, 4)`` or ``(B, 4, 3)``."""

    swivel: torch.Tensor  # (B, 4) rad
    branch: torch.Tensor  # 0: elbow +1, 1: elbow -1
    end_hypothesis: torch.Tensor  # which end hypothesis (0: the lifted end)
    base_shift: torch.Tensor  # mm along the base's viewing ray
    end_shift: torch.Tensor  # mm along the end's viewing ray
    cost: torch.Tensor
    middle: torch.Tensor  # (B, 4, 3) the elbow / knee
    base: torch.Tensor  # the shoulder / hip
    end: torch.Tensor  # the hand / foot
    q123: torch.Tensor  # (B, 4, 3)
    reachable: torch.Tensor  # (B, 4)
    admissible: torch.Tensor  # (B, 4) some candidate within the limits


#: per tuple of limb chains (by identity): the elbow / knee and wrist / ankle kernels
_KERNELS: dict = {}


def _limb_kernels(chains):
    """``(elbow, wrist)``: :class:`ChainPoints` of the chains' frames 2 and 3, built once per chains."""
    hit = _KERNELS.get(id(chains))
    if hit is None or hit[0] is not chains:
        if len(_KERNELS) > 64:
            _KERNELS.clear()
        hit = _KERNELS[id(chains)] = (chains, ChainPoints(chains, "_frame2"), ChainPoints(chains, "_frame3"))
    return hit[1], hit[2]


class _CandidateSearch:
    """Candidate limbs: IK elbow of a branch, turned by the swivel, ends moved along their rays.

    ``lengths (B, 4, 2)`` = the body's link lengths times ``scale (B,)`` (or ``scale`` None:
    the body's); the chains have the body's lengths and, their frames 0-3 being linear in
    ``a2, a3`` (``a1 = d1 = d2 = d3 = 0``, :func:`~dpm4d_torch.kinematics.ik.check_ik_structure`),
    give the scaled limb's frames times ``scale``."""

    def __init__(self, body, lengths, base_rot, base, ends, base_ray, evidence, st, scale=None):
        dt, dev = base.dtype, base.device
        self.chains = body.chains()
        self.elbow_fk, self.wrist_fk = _limb_kernels(self.chains)
        self.scale = None if scale is None else scale.view(-1, 1, 1, 1)  # (B, 1, 1, 1)
        self.base_rot, self.base, self.base_ray, self.evidence, self.st = base_rot, base, base_ray, evidence, st
        self.ends = ends  # (B, 4, G, 3): the end hypotheses, each moved along its own ray
        self.end_rays = ends / ends.norm(dim=-1, keepdim=True)
        self.hypotheses = ends.shape[2]
        dh = body.dh_tables(dt, dev).unsqueeze(0).repeat(lengths.shape[0], 1, 1, 1)  # (B, 4, 6, 4)
        dh[:, :, 1, 2], dh[:, :, 2, 2] = lengths[..., 0], lengths[..., 1]
        self.dh = dh.unsqueeze(2)  # (B, 4, 1, 6, 4): broadcasts over (B, 4, K)
        self.lim = body.limits.to(dt).to(dev)[:, None, :3]  # (4, 1, 3, 2)
        self.swl = body.swivel_limits.to(dt).to(dev)  # (4, 2)

    def evaluate(self, phi, branch, hyp, ds, dh):
        """All ``(B, 4, K)`` (swivel, branch, end hypothesis, base and end shifts) -> cost
        ``(B, 4, K)``, elbow E, base S, end H ``(B, 4, K, 3)``, q123 ``(B, 4, K, 3)``, reach, admissible."""
        S = self.base.unsqueeze(2) + ds.unsqueeze(-1) * self.base_ray.unsqueeze(2)
        if self.hypotheses == 1:
            H = self.ends + dh.unsqueeze(-1) * self.end_rays
        else:
            ix = hyp.unsqueeze(-1).expand(*hyp.shape, 3)
            H = torch.gather(self.ends, 2, ix) + dh.unsqueeze(-1) * torch.gather(self.end_rays, 2, ix)
        v = H - S
        Rb = self.base_rot.unsqueeze(2)
        p = (Rb.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
        e = torch.where(branch == 0, 1.0, -1.0).to(p.dtype)
        # the elbow point of branch e: (elbow e, shoulder +1) or, the same point, (elbow -e, shoulder -1)
        qs, within = [], []
        for ee, sgn in ((e, 1.0), (-e, -1.0)):
            q123, ok, D = _position_ik(self.dh, p, ee, torch.full_like(e, sgn))
            w = torch.remainder(q123 + math.pi, 2 * math.pi) - math.pi
            within.append(((w >= self.lim[..., 0] - 1e-9) & (w <= self.lim[..., 1] + 1e-9)).all(-1))
            qs.append(q123)
        q = torch.where(within[0].unsqueeze(-1), qs[0], qs[1])
        adm = within[0] | within[1]
        reach = ok
        E = self.elbow(qs[0], S, H, phi)
        adm = adm & (phi >= self.swl[:, :1] - 1e-9) & (phi <= self.swl[:, 1:] + 1e-9)
        cost = self.evidence.cost(S, E, H) + self.evidence.detected_cost(E) + self.st.swivel_prior * (phi / math.pi) ** 2
        if self.st.depth_search > 0:
            cost = cost + self.st.depth_prior * ((ds / self.st.depth_search) ** 2 + (dh / self.st.depth_search) ** 2)
        return cost, E, S, H, q, reach, adm

    def elbow(self, q123, S, H, phi):
        """The elbow / knee ``(B, 4, K, 3)`` of joint angles ``q123 (B, 4, K, 3)``: the chains'
        frame 2 in the base frame, turned by the swivel ``phi (B, 4, K)`` about ``S -> H``."""
        eb = self.elbow_fk(q123[..., :2])
        if self.scale is not None:
            eb = eb * self.scale
        e0 = (self.base_rot.unsqueeze(2) @ eb.unsqueeze(-1)).squeeze(-1)
        v = H - S
        axis = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        return S + _rotate_about(e0, axis, phi)

    def check(self, best: _Choice, limbs: torch.Tensor, tol: float | None = None) -> tuple[_Choice, torch.Tensor]:
        """The IK's numerical check of the chosen candidates: the chains' wrist / ankle centre
        for their ``q123`` against the target (the end, in the base frame); where a limb of
        ``limbs (B, 4)`` that is reachable misses it by more than ``tol`` mm (default 1e-6 in
        float64, 1e-2 in float32), ``q123`` is refined on the chains' Jacobian and the
        elbow / knee recomputed. Returns the choice and the residual ``(B, 4)`` mm (NaN
        outside ``limbs``)."""
        dt = best.q123.dtype
        tol = (1e-6 if dt == torch.float64 else 1e-2) if tol is None else tol
        scale = torch.ones_like(best.cost) if self.scale is None else self.scale.view(-1, 1).expand_as(best.cost)
        target = (self.base_rot.transpose(-1, -2) @ (best.end - best.base).unsqueeze(-1)).squeeze(-1)
        target = target / scale.unsqueeze(-1)  # the body's (unscaled) chains
        wrist = self.wrist_fk(best.q123.unsqueeze(2)).squeeze(2)
        res = (wrist - target).norm(dim=-1) * scale
        res = torch.where(limbs, res, torch.full_like(res, float("nan")))
        bad = limbs & best.reachable & (res > tol)
        if not bool(bad.any()):
            return best, res
        q = best.q123.clone()
        for l in range(4):
            rows = torch.nonzero(bad[:, l]).flatten()
            if rows.numel() == 0:
                continue
            wrist_chain = sub_chain(self.chains[l], f"{LIMBS[l]}_frame3")
            ql, rl = refine_position_ik(wrist_chain, q[rows, l].double(), target[rows, l].double())
            q[rows, l] = ql.to(dt)
            res[rows, l] = rl.to(dt) * scale[rows, l]
        E = self.elbow(q.unsqueeze(2), best.base.unsqueeze(2), best.end.unsqueeze(2), best.swivel.unsqueeze(2)).squeeze(2)
        return best._replace(q123=q, middle=torch.where(bad.unsqueeze(-1), E, best.middle)), res

    def best(self, phi, branch, hyp, ds, dh, any_adm=None, extra=None, index=None) -> _Choice:
        """The cheapest candidate; ``any_adm (B, 4)``: False where the limits are relaxed
        (default: where no candidate given here is within them). ``extra(S, E) -> (B, 4, K)``
        adds a cost; ``index(cost, E, S) -> (B, 4, 1)`` picks the candidate instead of the
        argmin (the temporal smoothing)."""
        cost, E, S, H, q, reach, adm = self.evaluate(phi, branch, hyp, ds, dh)
        total = cost if extra is None else cost + extra(S, E)
        if any_adm is None:
            any_adm = adm.any(-1)
        adm = adm | ~any_adm.unsqueeze(-1)
        total = torch.where(adm, total, torch.full_like(total, float("inf")))
        k = total.argmin(-1, keepdim=True) if index is None else index(total, E, S)

        def pick(x):
            if x.dim() == 3:
                return torch.gather(x, -1, k).squeeze(-1)
            return torch.gather(x, 2, k.unsqueeze(-1).expand(*k.shape, x.shape[-1])).squeeze(2)

        return _Choice(pick(phi), pick(branch), pick(hyp), pick(ds), pick(dh), pick(cost), pick(E), pick(S), pick(H),
                       pick(q), pick(reach), any_adm)


def _search_limbs(search: _CandidateSearch, searched, inferred, temporal, st) -> _Choice:
    """The coarse grid, then ``refine_rounds`` finer grids around its best (steps 3-4).

    ``searched (B, 4)``: ends hidden behind an occluder, whose depth is searched over
    ``± occluded_search`` mm instead of ``± depth_search``; ``temporal``: ``(sequence,
    previous)`` or None (the coarse choice of keyed rows is then a Viterbi over the video).
    """
    base = search.base
    B, dt, dev = base.shape[0], base.dtype, base.device
    swl = search.swl
    t = torch.linspace(0, 1, st.swivel_steps, dtype=dt, device=dev)
    swivel_grid = swl[:, :1] + t * (swl[:, 1:] - swl[:, :1])  # (4, N)
    shifts = torch.linspace(-st.depth_search, st.depth_search, st.depth_steps, dtype=dt, device=dev) \
        if st.depth_steps > 1 else torch.zeros(1, dtype=dt, device=dev)
    swivel_step = (swl[:, 1:] - swl[:, :1]) / max(st.swivel_steps - 1, 1)  # (4, 1)
    # coarse: both branches x the coarse swivel grid x the end hypotheses x the base- and
    # end-shift grids (the order matters: _TemporalChooser reads (swivel, branch) states first)
    N, M, G = swivel_grid.shape[1], shifts.numel(), search.hypotheses
    i_swivel, i_branch, i_hyp, i_base, i_end = torch.meshgrid(
        torch.arange(N, device=dev), torch.arange(2, device=dev), torch.arange(G, device=dev),
        torch.arange(M, device=dev), torch.arange(M, device=dev), indexing="ij")
    phi = swivel_grid[:, i_swivel.flatten()].expand(B, 4, -1)
    branch = i_branch.flatten().expand(B, 4, -1)
    hyp = i_hyp.flatten().expand(B, 4, -1)
    base_scale = st.base_depth_search / st.depth_search if st.depth_search > 0 else 1.0
    # "search": a hidden end's depth along its ray is searched over +- occluded_search mm
    end_scale = torch.where(searched, torch.full_like(base[..., 0], st.occluded_search / max(st.depth_search, 1e-9)),
                            torch.ones_like(base[..., 0])).unsqueeze(-1)  # (B, 4, 1)
    base_shift = (shifts * base_scale)[i_base.flatten()].expand(B, 4, -1)
    end_shift = shifts[i_end.flatten()].expand(B, 4, -1) * end_scale
    chooser = None
    if temporal is not None:
        chooser = _TemporalChooser(temporal[0], temporal[1], inferred, N, G * M * M, st)
    best = search.best(phi, branch, hyp, base_shift, end_shift, index=chooser)
    any_adm = best.admissible
    refine_extra = None if chooser is None else chooser.neighbour_cost
    three = torch.tensor([-1.0, 0.0, 1.0], dtype=dt, device=dev)
    # fine: swivel +- one (then half, ...) coarse step, shifts +- half (then a quarter, ...)
    # of a shift step; refine_rounds rounds
    shift_step = (shifts[1] - shifts[0]) / 2 if shifts.numel() > 1 else torch.zeros((), dtype=dt, device=dev)
    if st.refine_steps > 1:
        f = torch.linspace(-1, 1, st.refine_steps, dtype=dt, device=dev)
        g3 = three if shifts.numel() > 1 else torch.zeros(1, dtype=dt, device=dev)
        f_swivel, f_base, f_end = torch.meshgrid(f, g3, g3, indexing="ij")
        for r in range(max(st.refine_rounds, 1)):
            shrink = 0.5 ** r
            phi2 = (best.swivel.unsqueeze(-1) + f_swivel.flatten() * swivel_step * shrink).clamp(swl[:, :1], swl[:, 1:])
            base2 = best.base_shift.unsqueeze(-1) + f_base.flatten() * shift_step * base_scale * shrink
            end2 = best.end_shift.unsqueeze(-1) + f_end.flatten() * shift_step * shrink * end_scale
            branch2 = best.branch.unsqueeze(-1).expand_as(phi2)
            hyp2 = best.end_hypothesis.unsqueeze(-1).expand_as(phi2)
            best = search.best(phi2, branch2, hyp2, base2, end2, any_adm, extra=refine_extra)
    return best


class _UpperChoice(NamedTuple):
    """The upper arm / thigh chosen alone, ``(B, 4)`` or ``(B, 4, 3)``."""

    middle: torch.Tensor  # the elbow / knee
    base: torch.Tensor  # the shoulder / hip (moved along its ray)
    cost: torch.Tensor


def _search_upper(search: _CandidateSearch, body, st) -> _UpperChoice:
    """The elbow / knee of limbs whose end is not seen, from the upper arm / thigh alone.

    Forward kinematics of joints 1-2 only (the chains' frame 2, eq. 8 up to ``A_2``): the
    elbow / knee ``S + R_0 · ⁰p₂(q1, q2)`` over a grid of ``q1 x q2`` within the joint limits
    (``upper_steps`` each) and of base shifts along the shoulder's / hip's ray
    (``base_depth_search``), scored by the upper segment's spheres against the depth
    (:meth:`_LimbEvidence.upper_cost`) plus ``upper_prior · Σ ((q - m) / w)²`` towards the
    middle ``m`` of the body's natural range (half-width ``w``); then two finer grids around
    the cheapest. The hand's / foot's detection gives nothing here: it is the end that failed.
    """
    base = search.base
    B, dt, dev = base.shape[0], base.dtype, base.device
    lim = search.lim[:, 0, :2]  # (4, 2, 2) rad, q1 and q2
    nat = body.natural.to(dt).to(dev)[:, :2]  # (4, 2, 2)
    mid, half = nat.mean(-1), (0.5 * (nat[..., 1] - nat[..., 0])).clamp_min(1e-3)
    n = max(int(st.upper_steps), 2)
    t = torch.linspace(0, 1, n, dtype=dt, device=dev)
    g = lim[..., :1] + t * (lim[..., 1:] - lim[..., :1])  # (4, 2, n)
    step = (lim[..., 1] - lim[..., 0]) / (n - 1)  # (4, 2)
    m = max(st.depth_steps, 1)
    shifts = torch.linspace(-st.base_depth_search, st.base_depth_search, m, dtype=dt, device=dev) \
        if m > 1 else torch.zeros(1, dtype=dt, device=dev)
    shift_step = (shifts[1] - shifts[0]) if m > 1 else torch.zeros((), dtype=dt, device=dev)
    i1, i2, i3 = torch.meshgrid(torch.arange(n, device=dev), torch.arange(n, device=dev),
                                torch.arange(shifts.numel(), device=dev), indexing="ij")
    q1 = g[:, 0, i1.flatten()].expand(B, 4, -1)
    q2 = g[:, 1, i2.flatten()].expand(B, 4, -1)
    ds = shifts[i3.flatten()].expand(B, 4, -1)

    def evaluate(q1, q2, ds):
        q = torch.stack([q1, q2], -1)
        eb = search.elbow_fk(q)
        if search.scale is not None:
            eb = eb * search.scale
        S = base.unsqueeze(2) + ds.unsqueeze(-1) * search.base_ray.unsqueeze(2)
        E = S + (search.base_rot.unsqueeze(2) @ eb.unsqueeze(-1)).squeeze(-1)
        prior = st.upper_prior * (((q - mid.unsqueeze(1)) / half.unsqueeze(1)) ** 2).sum(-1)
        cost = search.evidence.upper_cost(S, E) + prior
        k = cost.argmin(-1, keepdim=True)
        pick = lambda x: torch.gather(x, -1, k).squeeze(-1)  # noqa: E731
        pick3 = lambda x: torch.gather(x, 2, k.unsqueeze(-1).expand(*k.shape, 3)).squeeze(2)  # noqa: E731
        return pick(q1), pick(q2), pick(ds), pick(cost), pick3(E), pick3(S)

    b1, b2, bs, cost, E, S = evaluate(q1, q2, ds)
    three = torch.tensor([-1.0, 0.0, 1.0], dtype=dt, device=dev)
    f1, f2, f3 = (x.flatten() for x in torch.meshgrid(three, three, three, indexing="ij"))
    for r in range(2):  # finer grids: half a step, then a quarter, around the cheapest
        shrink = 0.5 ** (r + 1)
        q1 = torch.maximum(torch.minimum(b1.unsqueeze(-1) + f1 * (step[:, 0:1] * shrink).unsqueeze(0), lim[:, 0, 1:]),
                           lim[:, 0, :1])
        q2 = torch.maximum(torch.minimum(b2.unsqueeze(-1) + f2 * (step[:, 1:2] * shrink).unsqueeze(0), lim[:, 1, 1:]),
                           lim[:, 1, :1])
        ds = bs.unsqueeze(-1) + f3 * shift_step * shrink
        b1, b2, bs, cost, E, S = evaluate(q1, q2, ds)
    return _UpperChoice(E, S, cost)
