"""HOG's orientation bins (the reference's 18 unit vectors): the exact scan, and the fast
angle with the scan near the bin boundaries (used by :mod:`.atlas`)."""

from __future__ import annotations

import math

import torch

__all__ = ["orientation_bins", "orientation_bins_scan"]

_UU = (1.0000, 0.9397, 0.7660, 0.5000, 0.1736, -0.1736, -0.5000, -0.7660, -0.9397)
_VV = (0.0000, 0.3420, 0.6428, 0.8660, 0.9848, 0.9848, 0.8660, 0.6428, 0.3420)
# Orientation: pixels whose angle lies within this fraction of a 20° bin of a bin boundary
# are decided by the reference's full scan. The 4-decimal unit vectors move the true
# boundaries by at most 2.4e-4 of a bin from the ideal (k + ½)·20° (boundaries 1/2, 7/8,
# 10/11, 16/17; tests/features/test_hog.py computes them), and atan2 errs by ~1e-15 rad
# (float64), so outside the band the bin is unambiguous (a margin of 20x).
_BAND = 0.005
# Exactly vertical gradients (dx = ±0) with |dy| >= 2^24 · (smallest normal of the dtype)
# tie between the unit vectors 4 and 5 (resp. 13 and 14), whose dot products are the same
# rounded vv[4]·dy, strictly above the others (all normal, >= 12 % apart): the reference's
# strict scan keeps the first, bin 4 (dy > 0) or 13. Tinier dy go through the scan (their
# rounded products can tie earlier).
_VERTICAL_MIN_DY_TINY = 2.0**24


def orientation_bins_scan(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """The reference's orientation scan, literally: running best from 0, strict comparisons.

    For o = 0..8: ``dot = uu[o]·dx + vv[o]·dy``; ``dot > best`` takes bin o, else
    ``−dot > best`` takes bin o + 9. Returns ``int64`` bins (0..17), shape of ``dx``.
    """
    best = torch.zeros_like(dx)
    o = torch.zeros(dx.shape, dtype=torch.long, device=dx.device)
    for k in range(9):
        dot = dx * _UU[k] + dy * _VV[k]
        pos = dot > best
        neg = -dot > best  # best >= 0, so pos and neg never both hold
        best = torch.maximum(best, dot.abs())  # = dot if pos, -dot if neg, else best
        o.masked_fill_(pos, k)
        o.masked_fill_(neg, k + 9)
    return o


def _orientation_fast(dx: torch.Tensor, dy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(bins, near)``: ``round(φ / 20°) mod 18`` (as floats 0..17) and the mask of gradients near a boundary.

    Away from the band, ``round(t) mod 18`` of ``t = φ / 20°`` in ``(-9, 9]`` is the bin of
    ``t`` taken into ``[0, 18)`` first; inside it the caller's scan decides anyway.
    """
    t = torch.atan2(dy, dx + 0.0).mul_(9.0 / math.pi)  # (-9, 9]; + 0.0 turns -0 into +0
    r = torch.round(t)  # -9..9
    near = t.sub_(r).abs_() > (0.5 - _BAND)
    return r.remainder_(18.0), near  # 0..17 (exact on small integers)


def orientation_bins(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """Orientation bins (0..17) identical to :func:`orientation_bins_scan`, fast.

    The bin of a gradient pointing at angle φ (from +x towards +y, in [0, 2π)) is
    ``round(φ / 20°) mod 18`` away from bin boundaries; gradients within ``_BAND`` of a
    boundary are decided by the literal scan, except exactly vertical ones (``dx == 0``,
    where the scan meets an exact tie of unit vectors 4 and 5), whose bin follows from the
    sign of ``dy`` (see ``_near_bins``). A zero gradient gives bin 0.
    Use float64 inputs for reference-exact bins.
    """
    o, near = _orientation_fast(dx, dy)
    o = o.long()
    idx = near.reshape(-1).nonzero().squeeze(1)
    if idx.numel():
        o = o.reshape(-1)
        o[idx] = _near_bins(dx.reshape(-1)[idx], dy.reshape(-1)[idx])
        o = o.reshape(dx.shape)
    return o


def _near_bins(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """:func:`orientation_bins_scan` of 1-D near-boundary float64 gradients, vertical ones settled directly.

    ``dx == 0`` with ``|dy| >= 2^24 · finfo.tiny``: bin 4 if ``dy > 0`` else 13 (the scan's
    first-wins tie of unit vectors 4/5, 13/14); all others go through the literal scan.
    """
    vert = (dx == 0) & (dy.abs() >= torch.finfo(dy.dtype).tiny * _VERTICAL_MIN_DY_TINY)
    iv = vert.nonzero().squeeze(1)
    if iv.numel() == 0:
        return orientation_bins_scan(dx, dy)
    out = torch.empty(dx.shape, dtype=torch.long, device=dx.device)
    out[iv] = (dy[iv] < 0).long() * 9 + 4
    io = (~vert).nonzero().squeeze(1)
    if io.numel():
        out[io] = orientation_bins_scan(dx[io], dy[io])
    return out
