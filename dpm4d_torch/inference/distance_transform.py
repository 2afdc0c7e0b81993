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
  stacked along the rows, one level at a time (only the level's own cells). Each 1-D pass
  first searches a window of radius ``r`` around the spring's rest position and then
  **certifies** every output: with a convex spring (``w1 > 0`` for the x pass, ``w3 > 0`` for
  the y pass) any candidate outside the window has a penalty of at least
  ``q_out = min(q(dc - r - 1), q(dc + r + 1))`` (``q`` the 1-D spring, ``dc`` the rounded rest
  offset), so it scores at most ``max(line) - q_out``. An output whose window maximum
  exceeds that bound (with a relative float margin) is exact; every other output is
  recomputed by exhaustive search of its line (the exact fallback). The result therefore
  equals the unbounded search.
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


_WINDOW_ELEMS = 1 << 20  # candidate elements per block of maps (keeps the window in cache)


def _dt1d_window(s: torch.Tensor, a: torch.Tensor, b: torch.Tensor, off: torch.Tensor, radius: int, certify: bool,
                 axis: int = 2, valid: torch.Tensor | None = None):
    """Certified windowed 1-D pass of one level, same grid as the input.

    s (N, H, W) (-inf = no candidate), lines along ``axis`` (2: rows, the x pass; 1: columns,
    the y pass, no transpose); a, b (N,) spring; off (N,) long. Returns values (N, H, W),
    argmax (N, H, W) long positions along ``axis``, and the fallback count.
    out(c) = max_x s(x) - a d² - b d with d = c + off - x. The window search runs in blocks of
    maps (:data:`_WINDOW_ELEMS` candidates, less memory traffic); certificate and fallback
    once per level. ``valid`` (H, W) bool: only these outputs are certified / recomputed (the
    others are left as the window gave them).
    """
    n, h, w = s.shape
    length = s.shape[axis]
    dev, dt = s.device, s.dtype
    k = 2 * radius + 1
    convex = a > 0
    # rounded rest offset of q(d) = a d² + b d; the window is d in [dc - r, dc + r]
    dc = torch.round(torch.where(convex, -b / (2 * torch.where(convex, a, torch.ones_like(a))), torch.zeros_like(a))).long()
    e = off - dc  # candidate x = c + e + j - radius, j in [0, K)
    pad = radius + int(e.abs().max())
    dj = (dc[:, None] + radius - torch.arange(k, device=dev)).to(dt)  # d of candidate j
    pen = a[:, None] * dj * dj + b[:, None] * dj  # (N, K)
    lines = (e - radius + pad)[:, None] + torch.arange(length + 2 * radius, device=dev)  # (N, length + 2r)
    vals = s.new_empty(n, h, w)
    args = torch.empty(n, h, w, dtype=torch.long, device=dev)
    per_map = max(1, h * w * k)
    step = max(1, min(n, _WINDOW_ELEMS // per_map))
    buf = s.new_empty(step * per_map)  # candidate block, reused (no allocation per block)
    if axis == 2:
        sp = torch.nn.functional.pad(s, (pad, pad), value=float("-inf"))
    else:
        sp = torch.nn.functional.pad(s, (0, 0, pad, pad), value=float("-inf"))
    for i0 in range(0, n, step):
        i1 = min(n, i0 + step)
        m = i1 - i0
        if axis == 2:
            shifted = torch.gather(sp[i0:i1], 2, lines[i0:i1, None, :].expand(m, h, w + 2 * radius))
            # windows (m, H, K, W): candidate j of output c is shifted[..., j + c]; reducing
            # over the middle dim keeps the inner loop contiguous
            cand = torch.sub(shifted.unfold(2, w, 1), pen[i0:i1, None, :, None], out=buf[: m * per_map].view(m, h, k, w))
            torch.max(cand, dim=2, out=(vals[i0:i1], args[i0:i1]))
        else:
            shifted = torch.gather(sp[i0:i1], 1, lines[i0:i1, :, None].expand(m, h + 2 * radius, w))
            # windows (m, K, H, W): candidate j of output row c is shifted[:, j + c, :]
            win = shifted.as_strided((m, k, h, w), (shifted.stride(0), w, w, 1))
            cand = torch.sub(win, pen[i0:i1, :, None, None], out=buf[: m * per_map].view(m, k, h, w))
            torch.max(cand, dim=1, out=(vals[i0:i1], args[i0:i1]))
    pos = torch.arange(length, device=dev)
    pos = pos[None, None, :] if axis == 2 else pos[None, :, None]
    shape = (n, 1, 1)
    args.add_(pos + (e - radius).view(shape))
    # certificate: outside the window the penalty is at least q_out, the line max bounds s
    if certify:
        lo, hi = (dc - radius - 1).to(dt), (dc + radius + 1).to(dt)
        q_out = torch.minimum(a * lo * lo + b * lo, a * hi * hi + b * hi).view(shape)  # (N, 1, 1)
        smax = s.amax(dim=axis, keepdim=True)  # line max
        finite = torch.isfinite(smax)
        sm = torch.where(finite, smax, torch.zeros_like(smax))
        thr = sm - q_out
        thr = thr + 8 * torch.finfo(dt).eps * (sm.abs() + q_out.abs() + 1)
        # a line with nothing on it (-inf) needs no search: NaN makes the test false
        thr = torch.where(finite, thr, torch.full_like(thr, float("nan")))
        thr = torch.where(convex.view(shape), thr, torch.full_like(thr, float("inf")))
        fail = vals <= thr
        if valid is not None:
            fail &= valid
    else:
        fail = torch.ones_like(vals, dtype=torch.bool) if valid is None else valid.expand(n, h, w)
    ni, yi, xi = fail.nonzero(as_tuple=True)
    nf = int(ni.numel())
    if nf:
        x = torch.arange(length, device=dev, dtype=dt)
        chunk = max(1, _CHUNK_ELEMS // length)
        bvs, bxs = [], []
        for i0 in range(0, nf, chunk):
            n_, y_, x_ = ni[i0 : i0 + chunk], yi[i0 : i0 + chunk], xi[i0 : i0 + chunk]
            c_, line = (x_, s[n_, y_, :]) if axis == 2 else (y_, s[n_, :, x_])
            d = c_.to(dt)[:, None] + off[n_].to(dt)[:, None] - x[None, :]
            fv = line - (a[n_, None] * d * d + b[n_, None] * d)
            bv, bx = fv.max(dim=-1)
            bvs.append(bv)
            bxs.append(bx)
        vals.index_put_((ni, yi, xi), torch.cat(bvs))
        args.index_put_((ni, yi, xi), torch.cat(bxs))
    return vals, args, nf




def packed_distance_transform(
    score: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    canvas: PackedCanvas,
    radius: int | None = 6,
    stats: DTStats | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact distance transform of packed maps, windowed with certificate (eq. 4).

    Same definition as :func:`distance_transform` with ``step = 1`` and the output grid
    equal to the input grid, applied independently to every level of the canvas (the
    search never leaves a level; each level is processed on its own cells only).

    Args:
        score: ``(N, R, C)`` packed score maps (see :class:`PackedCanvas`), float32 or
            float64; cells outside the levels are ignored.
        springs: ``(N, 4)`` ``(w1, w2, w3, w4)``.
        offsets: ``(N, 2)`` integer ``(ox, oy)`` = anchor − 1.
        canvas: the layout.
        radius: search window half-width in cells before the exactness certificate;
            ``None`` searches everything (exhaustive).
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
    certify = radius is not None
    if radius is None:  # exhaustive search of every output
        radius = 0
    elif int(radius) != radius or radius < 0:
        raise ValueError(f"radius: expected a non-negative integer or None, got {radius}")
    return _packed_dt(score, springs, offsets, canvas, int(radius), certify, stats)


_GROUP_EFFICIENCY = 0.8  # least share of real cells in a slab of several levels
_GROUP_CELLS = 1000  # levels of at most this many cells are grouped (per-call overhead dominates)


def _level_groups(canvas: PackedCanvas) -> list[list[int]]:
    """Consecutive small levels processed together (fewer, larger calls): a group's x slab
    stacks its levels' rows (width: the widest), its y slab puts them side by side (height: the
    tallest); a level joins while both slabs stay at least ``_GROUP_EFFICIENCY`` real cells."""
    groups: list[list[int]] = []
    for l, (h, w) in enumerate(zip(canvas.heights, canvas.widths)):
        g = groups[-1] if groups else None
        if g is not None and h * w <= _GROUP_CELLS and all(canvas.heights[i] * canvas.widths[i] <= _GROUP_CELLS for i in g):
            hs = [canvas.heights[i] for i in g] + [h]
            ws = [canvas.widths[i] for i in g] + [w]
            cells = sum(x * y for x, y in zip(hs, ws))
            if cells >= _GROUP_EFFICIENCY * sum(hs) * max(ws) and cells >= _GROUP_EFFICIENCY * sum(ws) * max(hs):
                g.append(l)
                continue
        groups.append([l])
    return groups


def _packed_dt(score, springs, offsets, canvas, radius, certify, stats):
    n, rows, cols = score.shape
    dev = score.device
    ninf = float("-inf")
    values = score.new_full((n, rows, cols), ninf)
    argmax = torch.zeros(n, rows, cols, dtype=torch.long, device=dev)
    a1, b1, a2, b2 = springs.unbind(1)
    fx = fy = 0
    for g in _level_groups(canvas):
        if len(g) == 1:
            (l,) = g
            r0, h, w = canvas.row0[l], canvas.heights[l], canvas.widths[l]
            s = score[:, r0 : r0 + h, :w]
            tx, ax, f1 = _dt1d_window(s, a1, b1, offsets[:, 0], radius, certify)  # along x: (N, h, w)
            ty, iy, f2 = _dt1d_window(tx, a2, b2, offsets[:, 1], radius, certify, axis=1)  # along y
            ix = torch.gather(ax, 1, iy)  # iy (N, h, w): winning row in the level
            values[:, r0 : r0 + h, :w] = ty
            argmax[:, r0 : r0 + h, :w] = (iy + r0) * cols + ix
            fx += f1
            fy += f2
            continue
        hs = [canvas.heights[l] for l in g]
        ws = [canvas.widths[l] for l in g]
        r0s = [canvas.row0[l] for l in g]
        hmax, wmax = max(hs), max(ws)
        # x slab (N, sum h, wmax): the levels' rows stacked, -inf right of each level
        xs = torch.cat([score[:, r0 : r0 + h, :wmax] for r0, h in zip(r0s, hs)], dim=1)
        vx = torch.cat([(torch.arange(wmax, device=dev) < w).expand(h, wmax) for h, w in zip(hs, ws)], dim=0)
        xs = xs.masked_fill(~vx, ninf)
        tx, ax, f1 = _dt1d_window(xs, a1, b1, offsets[:, 0], radius, certify, valid=vx)
        # y slab (N, hmax, sum w): the levels side by side, -inf below each level
        ro = [0]
        for h in hs[:-1]:
            ro.append(ro[-1] + h)
        ys = torch.cat([torch.nn.functional.pad(tx[:, o : o + h, :w], (0, 0, 0, hmax - h), value=ninf)
                        for o, h, w in zip(ro, hs, ws)], dim=2)
        vy = torch.cat([(torch.arange(hmax, device=dev) < h)[:, None].expand(hmax, w) for h, w in zip(hs, ws)], dim=1)
        ty, iy, f2 = _dt1d_window(ys, a2, b2, offsets[:, 1], radius, certify, axis=1, valid=vy)
        c0 = 0
        for o, r0, h, w in zip(ro, r0s, hs, ws):
            iyl = iy[:, :h, c0 : c0 + w].clamp(0, h - 1)  # (only an all -inf column can leave it)
            ixl = torch.gather(ax[:, o : o + h, :w], 1, iyl)
            values[:, r0 : r0 + h, :w] = ty[:, :h, c0 : c0 + w]
            argmax[:, r0 : r0 + h, :w] = (iyl + r0) * cols + ixl
            c0 += w
        fx += f1
        fy += f2
    if stats is not None:
        stats.outputs += n * sum(h * w for h, w in zip(canvas.heights, canvas.widths))
        stats.fallback_x += fx
        stats.fallback_y += fy
    return values, argmax
