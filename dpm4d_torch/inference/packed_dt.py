"""The distance transform on a packed canvas of pyramid levels (step 1, the same grid).

A window around the spring's rest position, certified, with the exact fallback: values for
message passing (:func:`packed_distance_transform_values`), the arg-max at single cells for
backtracking (:func:`packed_argmax_at`). The method and its exactness are stated in
:mod:`dpm4d_torch.inference.distance_transform`'s module doc.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.inference import native
from dpm4d_torch.inference.kernels import window_max, window_size

__all__ = [
    "packed_distance_transform",
    "packed_distance_transform_values",
    "packed_argmax_at",
    "window_radii",
    "PackedCanvas",
    "DTStats",
]

_CHUNK_ELEMS = 1 << 24  # elements of one brute-force block (memory bound)


_CANVAS_TABLES: dict = {}  # (layout, table, device) -> tensor, see PackedCanvas._table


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
        return self._table("row_level", device).clone()

    def row_offset(self, device=None) -> torch.Tensor:
        """``(R,)`` int64 row of each canvas row inside its level (0 in the gaps)."""
        return self._table("row_offset", device).clone()

    def valid(self, device=None) -> torch.Tensor:
        """``(R, C)`` bool: the cell belongs to a level."""
        return self._table("valid", device).clone()

    def _table(self, kind: str, device) -> torch.Tensor:
        # built once per layout and device (detection asks for them many times a frame)
        key = (self.heights, self.widths, self.gap, kind, str(torch.device("cpu") if device is None else torch.device(device)))
        t = _CANVAS_TABLES.get(key)
        if t is None:
            if len(_CANVAS_TABLES) > 256:
                _CANVAS_TABLES.clear()
            t = _CANVAS_TABLES[key] = self._build_table(kind, device)
        return t

    def _build_table(self, kind: str, device) -> torch.Tensor:
        if kind == "row_level":
            lev = torch.full((self.rows,), -1, dtype=torch.long, device=device)
            for l, (r0, h) in enumerate(zip(self.row0, self.heights)):
                lev[r0 : r0 + h] = l
            return lev
        if kind == "row_offset":
            off = torch.zeros((self.rows,), dtype=torch.long, device=device)
            for r0, h in zip(self.row0, self.heights):
                off[r0 : r0 + h] = torch.arange(h, device=device)
            return off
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


def _rest_offset(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(convex, dc)`` of springs ``q(d) = a d² + b d`` (any shape): ``a > 0`` and the rounded
    rest offset ``round(-b / 2a)`` (0 where not convex), int64."""
    convex = a > 0
    return convex, torch.round(torch.where(convex, -b / (2 * torch.where(convex, a, torch.ones_like(a))),
                                           torch.zeros_like(a))).long()


def _window(a: torch.Tensor, b: torch.Tensor, off: torch.Tensor, radius: int):
    """Window of a 1-D pass with springs ``a, b`` and offsets ``off`` (all ``(N,)``).

    Returns ``convex (N,)`` bool (``a > 0``), ``dc (N,)`` long, the rounded rest offset of
    ``q(d) = a d² + b d`` (the window is ``d`` in ``[dc - r, dc + r]``), ``e = off - dc``
    (candidate ``j`` of output ``c`` sits at ``c + e + j - r``) and ``pen (N, K)``, the
    penalty ``q`` of candidate ``j`` (``d = dc + r - j``), computed as every other path does.
    """
    k = 2 * radius + 1
    convex, dc = _rest_offset(a, b)
    dj = (dc[:, None] + radius - torch.arange(k, device=a.device)).to(a.dtype)
    pen = a[:, None] * dj * dj + b[:, None] * dj
    return convex, dc, off - dc, pen


def _certificate(a, b, dc, radius: int, convex, line_max: torch.Tensor) -> torch.Tensor:
    """:func:`_certificate_span` of the window ``d`` in ``[dc - r, dc + r]``."""
    return _certificate_span(a, b, dc - radius - 1, dc + radius + 1, convex, line_max)


def _certificate_span(a, b, d_below, d_above, convex, line_max: torch.Tensor) -> torch.Tensor:
    """Threshold a window maximum must exceed to be the maximum of its whole line.

    The window holds the spring offsets ``d`` in ``(d_below, d_above)`` around the rest
    offset; outside, the penalty is at least ``q_out = min(q(d_below), q(d_above))``
    (convex ``q``) and the score at most the line maximum, so no outside candidate reaches
    ``line_max - q_out``; a relative margin covers the rounding of both sides. A line with
    nothing on it (-inf) needs no search (NaN: the test is false); a non-convex spring
    never certifies (+inf). All arguments broadcast against ``line_max``.
    """
    dt = line_max.dtype
    lo, hi = d_below.to(dt), d_above.to(dt)
    q_out = torch.minimum(a * lo * lo + b * lo, a * hi * hi + b * hi)
    finite = torch.isfinite(line_max)
    sm = torch.where(finite, line_max, torch.zeros_like(line_max))
    thr = sm - q_out
    thr = thr + 8 * torch.finfo(dt).eps * (sm.abs() + q_out.abs() + 1)
    thr = torch.where(finite, thr, torch.full_like(thr, float("nan")))
    return torch.where(convex, thr, torch.full_like(thr, float("inf")))


def _dt1d_window(s: torch.Tensor, a: torch.Tensor, b: torch.Tensor, off: torch.Tensor, radius: int, certify: bool,
                 axis: int = 2, valid: torch.Tensor | None = None, source: torch.Tensor | None = None):
    """Certified windowed 1-D pass of one level, values only, same grid as the input.

    s (N, H, W) (-inf = no candidate), lines along ``axis`` (2: rows, the x pass; 1: columns,
    the y pass); a, b (N,) spring; off (N,) long. out(c) = max_x s(x) - a d² - b d with
    d = c + off - x. The window is searched as a running maximum over its K shifted copies
    of the line (:func:`dpm4d_torch.inference.kernels.window_max`, no index bookkeeping: the
    arg-max is recovered later, only where backtracking needs it, by :func:`packed_argmax_at`).
    ``valid`` (H, W) bool: only these outputs are certified / recomputed. ``source`` (N,)
    long: map n reads ``s[source[n]]`` (several springs on one map; ``s`` is then (M, H, W)).

    Returns values (N, H, W), the line maxima (``s.amax(axis, keepdim=True)``, which the
    certificate used) and the fallback count.
    """
    _, h, w = s.shape
    n = s.shape[0] if source is None else int(source.numel())
    length = s.shape[axis]
    dev = s.device
    convex, dc, e, _ = _window(a, b, off, radius)
    # one window for every map, candidates x = c + t for t in [lo, hi]: each map's own
    # window (t in [e - r, e + r]) and whatever the other maps' rest offsets add beside it;
    # all are real candidates (exact either way), and a shared window needs no per-map
    # alignment of the lines, only their padding
    lo, hi = int(e.min()) - radius, int(e.max()) + radius
    grow = window_size(hi - lo + 1) - (hi - lo + 1)  # the compiled kernel's lengths come in steps
    lo, hi = lo - grow // 2, hi + grow - grow // 2
    t = torch.arange(lo, hi + 1, device=dev)
    d = (off[:, None] - t[None, :]).to(s.dtype)  # the spring's offset of candidate t
    pen = a[:, None] * d * d + b[:, None] * d  # as every other path computes it
    pl, pr = max(0, -lo), max(0, hi)
    sp = torch.nn.functional.pad(s, (pl, pr) if axis == 2 else (0, 0, pl, pr), value=float("-inf"))
    shifted = sp.narrow(axis, lo + pl, length + hi - lo)
    vals = window_max(shifted, pen, length, axis, index=source)
    line_max = s.amax(dim=axis, keepdim=True)
    if source is not None:
        line_max = line_max.index_select(0, source)
    shape = (n, 1, 1)
    # the outputs to search exhaustively: first the lines holding any (a line minimum at or
    # below the line's threshold), then the outputs inside those lines
    vm = vals if valid is None else vals.masked_fill(~valid, float("inf"))
    if certify:
        # (+inf, never certified, becomes the largest float: the +inf of invalid outputs stays above it)
        # outside the shared window: d < off - hi or d > off - lo (the rest offset lies inside)
        thr = _certificate_span(a.view(shape), b.view(shape), (off - hi - 1).view(shape), (off - lo + 1).view(shape),
                                convex.view(shape), line_max)
        thr = thr.clamp(max=torch.finfo(s.dtype).max)
        ln, lk = (vm.amin(dim=axis, keepdim=True) <= thr).squeeze(axis).nonzero(as_tuple=True)
    else:
        thr = torch.full_like(line_max, torch.finfo(s.dtype).max)
        ln, lk = torch.ones(line_max.squeeze(axis).shape, dtype=torch.bool, device=dev).nonzero(as_tuple=True)
    nf = 0
    if ln.numel():
        sn = ln if source is None else source[ln]
        if axis == 2:
            lv, ls, lt = vm[ln, lk, :], s[sn, lk, :], thr[ln, lk, 0]
        else:
            lv, ls, lt = vm[ln, :, lk], s[sn, :, lk], thr[ln, 0, lk]
        li, pos = (lv <= lt[:, None]).nonzero(as_tuple=True)
        nf = int(li.numel())
        # penalty table per map over every offset a line can hold, in reverse order, so
        # that the candidates x = 0 .. L-1 of output c are the contiguous run from L-1-c
        dt = (off[:, None] + (length - 1) - torch.arange(2 * length - 1, device=dev)).to(s.dtype)
        runs = (a[:, None] * dt * dt + b[:, None] * dt).unfold(1, length, 1)  # (N, L, L)
        chunk = max(1, _CHUNK_ELEMS // length)
        out = []
        for i0 in range(0, nf, chunk):
            l_, c_ = li[i0 : i0 + chunk], pos[i0 : i0 + chunk]
            out.append((ls[l_] - runs[ln[l_], length - 1 - c_]).amax(dim=-1))
        if nf:
            ni = ln[li]
            yi, xi = (lk[li], pos) if axis == 2 else (pos, lk[li])
            vals.index_put_((ni, yi, xi), torch.cat(out))
    return vals, line_max, nf


def _row_exhaustive(score, maps, rows, cols, width, a, b, off):
    """Exhaustive x pass at single outputs (Q,) (see :func:`_row_argmax_at`): ``(value, column)``."""
    ncol = score.shape[-1]
    x = torch.arange(ncol, device=score.device)
    vals, args = [], []
    step = max(1, _CHUNK_ELEMS // ncol)
    for i0 in range(0, int(maps.numel()), step):
        f = slice(i0, i0 + step)
        d = (cols[f, None] + off[f, None] - x[None, :]).to(score.dtype)
        fv = score[maps[f], rows[f], :] - (a[f, None] * d * d + b[f, None] * d)
        v, c = fv.masked_fill(x[None, :] >= width[f, None], float("-inf")).max(dim=1)
        vals.append(v)
        args.append(c)
    if not vals:
        return score.new_empty(0), torch.empty(0, dtype=torch.long, device=score.device)
    return torch.cat(vals), torch.cat(args)


def _row_argmax_at(score, maps, rows, cols, width, a, b, off, radius: int, certify: bool, row_max):
    """The x pass at single outputs, with its arg-max (the lowest column among ties).

    score (M, R, C) packed maps; per query (Q,): ``maps`` map index, ``rows`` canvas row,
    ``cols`` output column, ``width`` its level's width, spring ``a, b``, offset ``off``;
    ``row_max (M, R)`` the row maxima of ``score``. Same window, same candidate values and
    same certificate as :func:`_dt1d_window`, exhaustive over the row where it fails.
    Returns ``(value (Q,), column (Q,))``.
    """
    q = maps.numel()
    ncol = score.shape[-1]
    convex, dc, e, pen = _window(a, b, off, radius)
    xc = cols[:, None] + (e - radius)[:, None] + torch.arange(2 * radius + 1, device=score.device)  # (Q, K)
    inside = (xc >= 0) & (xc < width[:, None])
    cand = (score[maps[:, None], rows[:, None], xc.clamp(0, ncol - 1)] - pen).masked_fill(~inside, float("-inf"))
    val, j = cand.max(dim=1)
    col = torch.gather(xc, 1, j[:, None])[:, 0]
    if certify:
        fail = val <= _certificate(a, b, dc, radius, convex, row_max[maps, rows])
    else:
        fail = torch.ones(q, dtype=torch.bool, device=score.device)
    (fi,) = fail.nonzero(as_tuple=True)
    if fi.numel():
        val[fi], col[fi] = _row_exhaustive(score, maps[fi], rows[fi], cols[fi], width[fi], a[fi], b[fi], off[fi])
    return val, col.clamp(min=0).minimum(width - 1)


def packed_argmax_at(
    score: torch.Tensor,
    maps: torch.Tensor,
    cells: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    canvas: PackedCanvas,
    radius: int | tuple[int, int] | None = 6,
    col_max: torch.Tensor | None = None,
    row_max: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Value and arg-max of the packed distance transform at single outputs (eq. 4).

    The message pass needs only the values of every output; backtracking needs the
    winning child cell of a few. This computes, for each query, exactly what
    :func:`packed_distance_transform` computes at that output (same candidates, same
    float operations, the same certificate and the same exhaustive fallback), with the
    arg-max: the lowest row among ties of the y pass, then the lowest column in that row.

    Args:
        score: ``(M, R, C)`` packed child score maps.
        maps: ``(Q,)`` int64 map of each query.
        cells: ``(Q,)`` int64 flat canvas cell ``row * C + col`` of each output.
        springs: ``(Q, 4)`` ``(w1, w2, w3, w4)`` of each query, ``score``'s dtype.
        offsets: ``(Q, 2)`` int64 ``(ox, oy)`` = anchor − 1.
        canvas: the layout.
        radius: window half-width, an int or ``(rx, ry)`` per pass (``None``: exhaustive).
        col_max: optional ``(Q,)`` maximum over the output's level column of the x pass
            (returned by the values pass, :func:`packed_distance_transform_values`); without
            it the y pass searches the whole column.
        row_max: optional ``(M, R)`` row maxima of ``score`` (computed when absent).

    Returns:
        ``(values (Q,), argmax (Q,))``: the transform at each output and the flat canvas
        cell of its winning child cell (always inside the output's level).
    """
    dev = score.device
    ncol = canvas.cols
    radii = window_radii(radius)
    certify = radii is not None
    rx, ry = radii or (0, 0)
    if native.usable(score):  # (the kernel takes a missing row_max from the rows it visits)
        _, dc = _rest_offset(springs[:, 0::2], springs[:, 1::2])  # (Q, 2): x and y
        return native.argmax_at(score, maps, cells, springs, offsets, dc, canvas, radii, col_max, row_max)
    if row_max is None:
        row_max = score.amax(dim=-1)
    q = int(cells.numel())
    row, col = cells // ncol, cells % ncol
    lev = canvas.row_level(dev)[row]
    r0 = torch.tensor(canvas.row0, device=dev)[lev]
    hl = torch.tensor(canvas.heights, device=dev)[lev]
    wl = torch.tensor(canvas.widths, device=dev)[lev]
    yy = row - r0
    a1, b1, a2, b2 = springs.unbind(1)
    ox, oy = offsets.unbind(1)
    k = 2 * ry + 1
    convex, dc, e, pen = _window(a2, b2, oy, ry)
    yc = yy[:, None] + (e - ry)[:, None] + torch.arange(k, device=dev)  # window rows in the level (Q, K)
    inside = (yc >= 0) & (yc < hl[:, None])
    rows = r0[:, None] + yc.clamp(min=0).minimum(hl[:, None] - 1)  # (Q, K) canvas rows
    # the x pass at the K window rows of every query: (Q, K rows, Kx columns)
    cx, dcx, ex, penx = _window(a1, b1, ox, rx)
    xc = col[:, None] + (ex - rx)[:, None] + torch.arange(2 * rx + 1, device=dev)  # (Q, Kx)
    inx = (xc >= 0) & (xc < wl[:, None])
    sv = score[maps[:, None, None], rows[:, :, None], xc.clamp(0, ncol - 1)[:, None, :]]
    tx, j = (sv - penx[:, None, :]).masked_fill(~inx[:, None, :], float("-inf")).max(dim=2)  # (Q, K)
    tcol = torch.gather(xc, 1, j)
    if certify:
        failx = tx <= _certificate(a1[:, None], b1[:, None], dcx[:, None], rx, cx[:, None], row_max[maps[:, None], rows])
        failx &= inside
    else:
        failx = inside
    fq, fk = failx.nonzero(as_tuple=True)
    if fq.numel():
        tx[fq, fk], tcol[fq, fk] = _row_exhaustive(score, maps[fq], rows[fq, fk], col[fq], wl[fq], a1[fq], b1[fq], ox[fq])
    tcol = tcol.clamp(min=0).minimum(wl[:, None] - 1)
    cand = tx.masked_fill(~inside, float("-inf")) - pen
    val, i = cand.max(dim=1)
    best_row = torch.gather(yc, 1, i[:, None])[:, 0]
    best_col = torch.gather(tcol, 1, i[:, None])[:, 0]
    if certify and col_max is not None:
        fail = val <= _certificate(a2, b2, dc, ry, convex, col_max)
    else:
        fail = torch.ones(q, dtype=torch.bool, device=dev)
    (fi,) = fail.nonzero(as_tuple=True)
    if fi.numel():  # exhaustive y pass: the x pass at every row of the output's level column

        def rep(x, n):
            return x.repeat_interleave(n)

        hmax = int(hl[fi].max())
        n = int(fi.numel())
        ys = torch.arange(hmax, device=dev).expand(n, hmax)
        ok = ys < hl[fi, None]
        txf, tcf = _row_argmax_at(score, rep(maps[fi], hmax), (r0[fi, None] + ys.minimum(hl[fi, None] - 1)).reshape(-1),
                                  rep(col[fi], hmax), rep(wl[fi], hmax), rep(a1[fi], hmax), rep(b1[fi], hmax),
                                  rep(ox[fi], hmax), rx, certify, row_max)
        d = (yy[fi, None] + oy[fi, None] - ys).to(score.dtype)
        cf = txf.view(n, hmax).masked_fill(~ok, float("-inf")) - (a2[fi, None] * d * d + b2[fi, None] * d)
        val[fi], iy = cf.max(dim=1)
        best_row[fi] = iy
        best_col[fi] = torch.gather(tcf.view(n, hmax), 1, iy[:, None])[:, 0]
    best_row = best_row.clamp(min=0).minimum(hl - 1)
    return val, (r0 + best_row) * ncol + best_col


def window_radii(radius) -> tuple[int, int] | None:
    """Normalise a window radius: an int (both passes), a pair ``(rx, ry)`` (x pass, y pass)
    or ``None`` (exhaustive); raises ``ValueError`` naming ``radius`` otherwise."""
    if radius is None:
        return None
    pair = tuple(radius) if isinstance(radius, (tuple, list)) else (radius, radius)
    if len(pair) != 2 or any(isinstance(r, bool) or int(r) != r or r < 0 for r in pair):
        raise ValueError(f"radius: expected a non-negative integer, a pair (rx, ry) of them, or None, got {radius}")
    return int(pair[0]), int(pair[1])


def _check_packed(score, springs, offsets, canvas, radius, source=None):
    """Validated ``(score, springs, offsets, source)`` and the normalised radii."""
    score = check_tensor(score, "score", ["N" if source is None else "M", canvas.rows, canvas.cols], floating=True)
    if source is not None:
        source = check_tensor(source, "source", ["N"], dtypes=(torch.int64,))
        if source.numel() and (int(source.min()) < 0 or int(source.max()) >= score.shape[0]):
            raise ValueError(f"source: map indices must lie in [0, {score.shape[0]})")
    n = score.shape[0] if source is None else int(source.numel())
    springs = check_tensor(springs, "springs", [n, 4], floating=True).to(score.dtype)
    if not bool(torch.isfinite(springs).all()):
        raise ValueError("springs: expected finite values (w1, w2, w3, w4), got inf or NaN")
    offsets = check_tensor(offsets, "offsets", [n, 2]).round().long()
    return score, springs, offsets, source, window_radii(radius)


def packed_distance_transform_values(
    score: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    canvas: PackedCanvas,
    radius: int | tuple[int, int] | None = 6,
    stats: DTStats | None = None,
    source: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Values of the exact packed distance transform (eq. 4), without the arg-max.

    What message passing needs: :func:`packed_distance_transform`'s values, at a fraction
    of its cost; :func:`packed_argmax_at` recovers the arg-max of any output afterwards.

    Args: as :func:`packed_distance_transform`, and
        source: optional ``(N,)`` int64: transform ``n`` uses the map ``score[source[n]]``
            (``score`` is then ``(M, R, C)``; several springs on one map are not copied).

    Returns:
        ``(values, col_max)``: ``values (N, R, C)`` (-inf outside the levels) and
        ``col_max (N, L, C)``, per level the maximum over each column of the x pass (the
        y pass's certificate; -inf beyond a level's width), for :func:`packed_argmax_at`.
    """
    score, springs, offsets, source, radii = _check_packed(score, springs, offsets, canvas, radius, source)
    return _packed_dt(score, springs, offsets, canvas, radii or (0, 0), radii is not None, stats, source)


def packed_distance_transform(
    score: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    canvas: PackedCanvas,
    radius: int | tuple[int, int] | None = 6,
    stats: DTStats | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact distance transform of packed maps, windowed with certificate (eq. 4).

    Same definition as :func:`distance_transform` with ``step = 1`` and the output grid
    equal to the input grid, applied independently to every level of the canvas (the
    search never leaves a level; each level is processed on its own cells only). The
    values come from :func:`packed_distance_transform_values`, the arg-max of every output
    from :func:`packed_argmax_at` (inference itself only asks for the few it backtracks).

    Args:
        score: ``(N, R, C)`` packed score maps (see :class:`PackedCanvas`), float32 or
            float64; cells outside the levels are ignored.
        springs: ``(N, 4)`` ``(w1, w2, w3, w4)``.
        offsets: ``(N, 2)`` integer ``(ox, oy)`` = anchor − 1.
        canvas: the layout.
        radius: search window half-width in cells before the exactness certificate, one
            int or ``(rx, ry)`` for the x and the y pass; ``None`` searches everything
            (exhaustive).
        stats: optional :class:`DTStats` that receives the fallback counts.

    Returns:
        ``(values, argmax)``: ``values (N, R, C)`` (-inf outside the levels) and
        ``argmax (N, R, C)`` int64 flat canvas index ``row * C + col`` of the winning child
        cell (0 outside the levels).
    """
    score, springs, offsets, _, radii = _check_packed(score, springs, offsets, canvas, radius)
    values, col_max = _packed_dt(score, springs, offsets, canvas, radii or (0, 0), radii is not None, stats)
    n, rows, cols = score.shape
    dev = score.device
    valid = canvas.valid(dev).reshape(-1)
    cells = valid.nonzero(as_tuple=True)[0]
    nc = int(cells.numel())
    maps = torch.arange(n, device=dev).repeat_interleave(nc)
    cell = cells.repeat(n)
    lev = canvas.row_level(dev)[cell // cols]
    _, arg = packed_argmax_at(score, maps, cell, springs[maps], offsets[maps], canvas, radius,
                              col_max=col_max[maps, lev, cell % cols])
    argmax = torch.zeros(n, rows * cols, dtype=torch.long, device=dev)
    argmax[:, cells] = arg.view(n, nc)
    return values, argmax.view(n, rows, cols)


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


def _packed_dt_native(score, springs, offsets, canvas, radii, stats, source):
    """:func:`_packed_dt` through the C kernel (:mod:`dpm4d_torch.inference.native`): each
    map's own window (the one :func:`packed_argmax_at` searches) over every level in one
    call per pass, the same certificate per line, the exhaustive search where it fails,
    every candidate computed with the same float operations: the same values."""
    rx, ry = radii
    a1, b1, a2, b2 = springs.unbind(1)
    _, dc = _rest_offset(springs[:, 0::2], springs[:, 1::2])  # (N, 2): x and y
    dcx, dcy = dc.unbind(1)
    res = native.distance_transform_passes(score, source, canvas, (a1, b1, offsets[:, 0], dcx),
                                           (a2, b2, offsets[:, 1], dcy), (rx, ry))
    if res is None:  # a NaN in a level: the tensor code's maximum propagates it
        return None
    ty, cmax, fx, fy = res
    if stats is not None:
        n = score.shape[0] if source is None else int(source.numel())
        stats.outputs += n * sum(h * w for h, w in zip(canvas.heights, canvas.widths))
        stats.fallback_x += fx
        stats.fallback_y += fy
    return ty, cmax


def _packed_dt(score, springs, offsets, canvas, radii, certify, stats, source=None):
    if certify and native.usable(score):
        res = _packed_dt_native(score, springs, offsets, canvas, radii, stats, source)
        if res is not None:
            return res
    if source is not None and int(source.numel()) < score.shape[0]:
        # the tensor code pads every map it is given: only the ones read
        uniq, source = torch.unique(source, return_inverse=True)
        score = score.index_select(0, uniq)
    rx, ry = radii
    _, rows, cols = score.shape
    n = score.shape[0] if source is None else int(source.numel())
    dev = score.device
    ninf = float("-inf")
    # every level cell is written below: only the cells outside the levels are filled here
    values = score.new_empty((n, rows, cols))
    for r0, h, w in zip(canvas.row0, canvas.heights, canvas.widths):
        values[:, r0 : r0 + h, w:] = ninf
    for r0, r1 in zip([h + r0 for r0, h in zip(canvas.row0, canvas.heights)], list(canvas.row0[1:]) + [rows]):
        values[:, r0:r1] = ninf  # gap rows
    col_max = score.new_full((n, canvas.num_levels, cols), ninf)
    a1, b1, a2, b2 = springs.unbind(1)
    fx = fy = 0
    for g in _level_groups(canvas):
        if len(g) == 1:
            (l,) = g
            r0, h, w = canvas.row0[l], canvas.heights[l], canvas.widths[l]
            s = score[:, r0 : r0 + h, :w]
            tx, _, f1 = _dt1d_window(s, a1, b1, offsets[:, 0], rx, certify, source=source)  # along x: (N, h, w)
            ty, cm, f2 = _dt1d_window(tx, a2, b2, offsets[:, 1], ry, certify, axis=1)  # along y
            values[:, r0 : r0 + h, :w] = ty
            col_max[:, l, :w] = cm[:, 0]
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
        tx, _, f1 = _dt1d_window(xs, a1, b1, offsets[:, 0], rx, certify, valid=vx, source=source)
        # y slab (N, hmax, sum w): the levels side by side, -inf below each level
        ro = [0]
        for h in hs[:-1]:
            ro.append(ro[-1] + h)
        ys = torch.cat([torch.nn.functional.pad(tx[:, o : o + h, :w], (0, 0, 0, hmax - h), value=ninf)
                        for o, h, w in zip(ro, hs, ws)], dim=2)
        vy = torch.cat([(torch.arange(hmax, device=dev) < h)[:, None].expand(hmax, w) for h, w in zip(hs, ws)], dim=1)
        ty, cm, f2 = _dt1d_window(ys, a2, b2, offsets[:, 1], ry, certify, axis=1, valid=vy)
        c0 = 0
        for l, r0, h, w in zip(g, r0s, hs, ws):
            values[:, r0 : r0 + h, :w] = ty[:, :h, c0 : c0 + w]
            col_max[:, l, :w] = cm[:, 0, c0 : c0 + w]
            c0 += w
        fx += f1
        fy += f2
    if stats is not None:
        stats.outputs += n * sum(h * w for h, w in zip(canvas.heights, canvas.widths))
        stats.fallback_x += fx
        stats.fallback_y += fy
    return values, col_max
