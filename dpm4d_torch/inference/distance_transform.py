"""Generalised distance transform with arg-max (the messages of equation 4, ``shiftdt``).

For a child score map ``s`` and a spring ``w = (w1, w2, w3, w4)`` the transform is

    M(j, i) = max_{y, x}  s(y, x) - w1·dx² - w2·dx - w3·dy² - w4·dy
    dx = i·step + ox - x,    dy = j·step + oy - y                      (all 0-based)

with ``(ox, oy) = (ax - 1, ay - 1)`` for a spring anchor ``(ax, ay)`` of the reference
(``startx - 1`` in its C code). The search is unbounded: every location of the map.
It is separable (a pass along x per row, then a pass along y per column), which is how
it is computed here; values are the exact maximum (summation order aside), arg-max ties
go to the lowest index (the reference's float32 lower envelope can break exact ties
differently).

Two implementations:

- :func:`distance_transform`: exhaustive search over the whole map (brute force per 1-D
  pass, batched over maps, chunked for memory). Any output grid and step. It is the exact
  reference of this package.
- :func:`packed_distance_transform`: same grid as the input (step 1, the case of every
  shipped model, ``ds = 0``), over a *packed canvas* holding several maps (pyramid levels)
  stacked along the rows. Each 1-D pass first searches a window of radius ``r`` around the
  spring's rest position and then **certifies** every output: with a convex spring
  (``w1 > 0`` for the x pass, ``w3 > 0`` for the y pass) any candidate outside the window has a
  penalty of at least ``q_out = min(q(dc - r - 1), q(dc + r + 1))`` (``q`` the 1-D spring, ``dc``
  the rounded rest offset), so it scores at most ``max(segment) - q_out``. An output whose
  window maximum exceeds that bound (with a relative float margin) is exact; every other
  valid output is recomputed by exhaustive search of its segment (the exact fallback).
  The result therefore equals the unbounded search.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor

__all__ = ["distance_transform", "packed_distance_transform", "PackedCanvas", "DTStats"]

_CHUNK_ELEMS = 1 << 24  # elements of one brute-force block (memory bound)


# --------------------------------------------------------------------------- exhaustive


def _dt1d_full(s: torch.Tensor, a: torch.Tensor, b: torch.Tensor, off: torch.Tensor, n_out: int, step: int):
    """Exhaustive 1-D pass along the last dim.

    s (N, R, Cin); a, b, off (N,) -> values (N, R, n_out), argmax (N, R, n_out) long.
    out(c) = max_x s(x) - a d² - b d,  d = c·step + off - x.
    """
    n, r, cin = s.shape
    dev, dt = s.device, s.dtype
    x = torch.arange(cin, device=dev, dtype=dt)
    c = torch.arange(n_out, device=dev, dtype=dt) * step
    vals = s.new_empty(n, r, n_out)
    args = torch.empty(n, r, n_out, dtype=torch.long, device=dev)
    per_map = max(1, r * n_out * cin)
    chunk = max(1, _CHUNK_ELEMS // per_map)
    for i0 in range(0, n, chunk):
        sl = slice(i0, min(n, i0 + chunk))
        d = c[None, :, None] + off[sl, None, None].to(dt) - x[None, None, :]  # (n, Cout, Cin)
        pen = a[sl, None, None] * d * d + b[sl, None, None] * d
        v = s[sl, :, None, :] - pen[:, None, :, :]  # (n, R, Cout, Cin)
        vals[sl], args[sl] = v.max(dim=-1)
    return vals, args


def distance_transform(
    score: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    out_size: tuple[int, int] | None = None,
    step: int = 1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact generalised distance transform with arg-max, exhaustive search (eq. 4).

    Args:
        score: child score maps ``(N, H, W)``, float32 or float64.
        springs: ``(N, 4)`` spring weights ``(w1, w2, w3, w4)`` on ``(dx², dx, dy², dy)``,
            same dtype as ``score``.
        offsets: ``(N, 2)`` integer offsets ``(ox, oy)`` in cells = anchor − 1 (0-based
            form of the reference's ``startx, starty``).
        out_size: output grid ``(Ny, Nx)``; default ``(H, W)``.
        step: output stride in input cells (``2^ds``; 1 for every shipped model).

    Returns:
        ``(values, ix, iy)``: ``values (N, Ny, Nx)`` of ``score``'s dtype; ``ix, iy
        (N, Ny, Nx)`` int64 0-based arg-max column and row in ``score``.
    """
    score = check_tensor(score, "score", ["N", "H", "W"], floating=True)
    n, h, w = score.shape
    springs = check_tensor(springs, "springs", [n, 4], floating=True)
    offsets = check_tensor(offsets, "offsets", [n, 2])
    if out_size is None:
        out_size = (h, w)
    if len(out_size) != 2 or min(out_size) < 1:
        raise ValueError(f"out_size: expected (Ny, Nx) with positive sizes, got {out_size}")
    if int(step) != step or step < 1:
        raise ValueError(f"step: expected a positive integer, got {step}")
    ny, nx = int(out_size[0]), int(out_size[1])
    springs = springs.to(score.dtype)
    offsets = offsets.round().long()
    # pass along x for every row: (N, H, Nx)
    tx, ax = _dt1d_full(score, springs[:, 0], springs[:, 1], offsets[:, 0], nx, int(step))
    # pass along y for every output column: (N, Nx, H) -> (N, Nx, Ny)
    ty, ay = _dt1d_full(tx.transpose(1, 2), springs[:, 2], springs[:, 3], offsets[:, 1], ny, int(step))
    values = ty.transpose(1, 2).contiguous()
    iy = ay.transpose(1, 2).contiguous()  # (N, Ny, Nx) row of the winner
    ix = torch.gather(ax, 1, iy)  # column of the winner in its row
    return values, ix, iy


# --------------------------------------------------------------------------- packed canvas


@dataclass(frozen=True)
class PackedCanvas:
    """Several maps (pyramid levels) stacked along the rows of one canvas.

    Level ``l`` of size ``(heights[l], widths[l])`` occupies rows ``row0[l] ..
    row0[l] + heights[l] - 1`` and columns ``0 .. widths[l] - 1``; consecutive levels are
    separated by ``gap`` rows (default 0) that belong to no level. Every other cell is
    invalid. The transforms never mix levels (candidates are restricted to the output's
    own level), so no gap is needed.

    Attributes:
        heights, widths: per level sizes (cells).
        gap: rows between levels.
        row0: first canvas row of each level.
        rows, cols: canvas size ``(R, C)``.
    """

    heights: tuple[int, ...]
    widths: tuple[int, ...]
    gap: int = 0

    @property
    def num_levels(self) -> int:
        return len(self.heights)

    @property
    def row0(self) -> tuple[int, ...]:
        out, r = [], 0
        for h in self.heights:
            out.append(r)
            r += h + self.gap
        return tuple(out)

    @property
    def rows(self) -> int:
        return sum(self.heights) + self.gap * (len(self.heights) - 1)

    @property
    def cols(self) -> int:
        return max(self.widths)

    def row_level(self, device=None) -> torch.Tensor:
        """``(R,)`` int64 level of each canvas row, -1 in the gaps."""
        lev = torch.full((self.rows,), -1, dtype=torch.long, device=device)
        for l, (r0, h) in enumerate(zip(self.row0, self.heights)):
            lev[r0 : r0 + h] = l
        return lev

    def row_offset(self, device=None) -> torch.Tensor:
        """``(R,)`` int64 row of each canvas row inside its level (0 in the gaps)."""
        off = torch.zeros((self.rows,), dtype=torch.long, device=device)
        for r0, h in zip(self.row0, self.heights):
            off[r0 : r0 + h] = torch.arange(h, device=device)
        return off

    def valid(self, device=None) -> torch.Tensor:
        """``(R, C)`` bool: the cell belongs to a level."""
        v = torch.zeros((self.rows, self.cols), dtype=torch.bool, device=device)
        for r0, h, w in zip(self.row0, self.heights, self.widths):
            v[r0 : r0 + h, :w] = True
        return v

    def pack(self, maps: Sequence[torch.Tensor], fill: float = float("-inf")) -> torch.Tensor:
        """Stack maps ``(..., h_l, w_l)`` into one canvas ``(..., R, C)`` (``fill`` elsewhere)."""
        lead = maps[0].shape[:-2]
        out = maps[0].new_full((*lead, self.rows, self.cols), fill)
        for m, r0, h, w in zip(maps, self.row0, self.heights, self.widths):
            out[..., r0 : r0 + h, :w] = m
        return out

    def unpack(self, canvas: torch.Tensor) -> list[torch.Tensor]:
        """Inverse of :meth:`pack`: list of views ``(..., h_l, w_l)``."""
        return [canvas[..., r0 : r0 + h, :w] for r0, h, w in zip(self.row0, self.heights, self.widths)]


@dataclass
class DTStats:
    """Counts of the last :func:`packed_distance_transform` call (outputs, fallbacks)."""

    outputs: int = 0
    fallback_x: int = 0
    fallback_y: int = 0


def _dt1d_window(
    s: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    off: torch.Tensor,
    radius: int,
    valid: torch.Tensor,
    seg: torch.Tensor | None,
    n_seg: int,
    certify: bool = True,
):
    """Certified windowed 1-D pass along the last dim, same grid as the input.

    s (N, R, C) with -inf outside the maps; a, b (N,); off (N,) long; valid (R, C) bool
    (outputs wanted); seg (C,) long segment of each position along the pass (-1 none), or
    None when each row is one segment. Returns values (N, R, C) (-inf where not valid) and
    argmax (N, R, C) long positions along the last dim, and the fallback count.
    """
    n, r, c = s.shape
    dev, dt = s.device, s.dtype
    k = 2 * radius + 1
    convex = a > 0
    # rounded rest offset of the 1-D spring q(d) = a d² + b d
    dstar = torch.where(convex, -b / (2 * torch.where(convex, a, torch.ones_like(a))), torch.zeros_like(a))
    dc = torch.round(dstar).long()
    e = off - dc  # candidate x = c + e + j - radius, j in [0, K)
    pad = radius + int(e.abs().max().item()) if n else radius
    sp = torch.nn.functional.pad(s, (pad, pad), value=float("-inf"))  # (N, R, C + 2 pad)
    # shift each map so that its window for output c starts at column c
    start = e - radius + pad  # (N,)
    cols = start[:, None] + torch.arange(c + 2 * radius, device=dev)[None, :]  # (N, C + 2r)
    shifted = torch.gather(sp, 2, cols[:, None, :].expand(n, r, c + 2 * radius))
    win = shifted.unfold(2, k, 1)  # (N, R, C, K): candidate x = c + e + j - radius
    dj = (dc[:, None] - torch.arange(k, device=dev)[None, :] + radius).to(dt)  # d of candidate j
    pen = a[:, None] * dj * dj + b[:, None] * dj  # (N, K)
    if seg is None:
        pen = pen[:, None, None, :]
    else:  # a candidate in another segment (level) is excluded: infinite penalty
        cand = torch.arange(c, device=dev)[None, :, None] + (e - radius)[:, None, None] + torch.arange(k, device=dev)
        inside = (cand >= 0) & (cand < c)
        cseg = torch.where(inside, seg[cand.clamp(0, c - 1)], torch.full_like(cand, -2))
        same = cseg == seg[None, :, None]
        pen = torch.where(same, pen[:, None, :], torch.full_like(cseg, 0, dtype=dt) + float("inf"))[:, None]
    vals, jbest = (win - pen).max(dim=-1)
    args = torch.arange(c, device=dev)[None, None, :] + (e - radius)[:, None, None] + jbest

    # certificate: outside the window the penalty is at least q_out
    def q(d):
        d = d.to(dt)
        return a * d * d + b * d

    q_out = torch.minimum(q(dc - radius - 1), q(dc + radius + 1))  # (N,)
    if seg is None:
        smax = s.amax(dim=-1, keepdim=True).expand(n, r, c)
    else:
        segc = seg.clamp(min=0)
        red = s.new_full((n, r, n_seg), float("-inf"))
        red = red.scatter_reduce(2, segc[None, None, :].expand(n, r, c), s, reduce="amax", include_self=True)
        smax = torch.gather(red, 2, segc[None, None, :].expand(n, r, c))
    finite = torch.isfinite(smax)
    smax_f = torch.where(finite, smax, torch.zeros_like(smax))
    bound = smax_f - q_out[:, None, None]
    tol = 8 * torch.finfo(dt).eps * (smax_f.abs() + q_out.abs()[:, None, None] + 1)
    ok = (vals > bound + tol) & convex[:, None, None]
    if not certify:
        ok = torch.zeros_like(ok)
    fail = valid[None] & finite & ~ok
    nf = 0
    if bool(fail.any()):
        ni, ri, ci = fail.nonzero(as_tuple=True)
        nf = int(ni.numel())
        x = torch.arange(c, device=dev, dtype=dt)
        chunk = max(1, _CHUNK_ELEMS // c)
        bvs, bxs = [], []
        for i0 in range(0, nf, chunk):
            n_, r_, c_ = ni[i0 : i0 + chunk], ri[i0 : i0 + chunk], ci[i0 : i0 + chunk]
            rows = s[n_, r_, :]  # (F, C): the whole line
            d = c_.to(dt)[:, None] + off[n_].to(dt)[:, None] - x[None, :]
            fv = rows - (a[n_, None] * d * d + b[n_, None] * d)
            if seg is not None:  # stay inside the output's own level
                same = seg[None, :] == seg[c_][:, None]
                fv = torch.where(same, fv, torch.full_like(fv, float("-inf")))
            bv, bx = fv.max(dim=-1)
            bvs.append(bv)
            bxs.append(bx)
        vals = vals.index_put((ni, ri, ci), torch.cat(bvs))
        args = args.index_put((ni, ri, ci), torch.cat(bxs))
    vals = torch.where(valid[None], vals, torch.full_like(vals, float("-inf")))
    args = torch.where(valid[None], args, torch.zeros_like(args))
    return vals, args, nf


def packed_distance_transform(
    score: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    canvas: PackedCanvas,
    radius: int | None = 8,
    stats: DTStats | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact distance transform of packed maps, windowed with certificate (eq. 4).

    Same definition as :func:`distance_transform` with ``step = 1`` and the output grid
    equal to the input grid, applied independently to every level of the canvas (the
    search never leaves a level).

    Args:
        score: ``(N, R, C)`` packed score maps (see :class:`PackedCanvas`), float32 or
            float64; cells outside the levels are ignored (read as -inf).
        springs: ``(N, 4)`` ``(w1, w2, w3, w4)``.
        offsets: ``(N, 2)`` integer ``(ox, oy)`` = anchor − 1.
        canvas: the layout.
        radius: search window half-width in cells before the exactness certificate;
            ``None`` searches everything (exhaustive, per level).
        stats: optional :class:`DTStats` that receives the fallback counts.

    Returns:
        ``(values, argmax)``: ``values (N, R, C)`` (-inf outside the levels) and
        ``argmax (N, R, C)`` int64 flat canvas index ``row * C + col`` of the winning child
        cell (0 outside the levels).
    """
    score = check_tensor(score, "score", ["N", canvas.rows, canvas.cols], floating=True)
    n = score.shape[0]
    springs = check_tensor(springs, "springs", [n, 4], floating=True).to(score.dtype)
    offsets = check_tensor(offsets, "offsets", [n, 2]).round().long()
    dev = score.device
    valid = canvas.valid(dev)
    certify = radius is not None
    if radius is None:  # exhaustive search of every output (per level, segment mask)
        radius = 0
    elif int(radius) != radius or radius < 0:
        raise ValueError(f"radius: expected a non-negative integer or None, got {radius}")
    s = torch.where(valid[None], score, torch.full_like(score, float("-inf")))
    rlev = canvas.row_level(dev)
    # a row is valid for the x pass if it is inside a level; outputs only where valid
    tx, ax, fx = _dt1d_window(s, springs[:, 0], springs[:, 1], offsets[:, 0], radius, valid, None, 1, certify)
    ty, ay, fy = _dt1d_window(
        tx.transpose(1, 2), springs[:, 2], springs[:, 3], offsets[:, 1], radius, valid.t(), rlev, canvas.num_levels, certify
    )
    values = ty.transpose(1, 2)
    iy = ay.transpose(1, 2)  # (N, R, C) winning canvas row
    ix = torch.gather(ax, 1, iy)
    argmax = torch.where(valid[None], iy * canvas.cols + ix, torch.zeros_like(iy))
    if stats is not None:
        stats.outputs += int(valid.sum()) * n
        stats.fallback_x += fx
        stats.fallback_y += fy
    return values.contiguous(), argmax
