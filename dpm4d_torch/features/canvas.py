"""All levels of a pyramid in one canvas: the packing (:class:`Layout`), pasting levels in,
the per-cell tables of the canvas and its zeroed scratch canvases (:mod:`.atlas` runs HOG on it)."""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from dpm4d_torch.features.resample import _cround
from dpm4d_torch.features.scratch import thread_local

__all__ = ["Layout", "make_layout", "paste", "zero_canvas"]

# This thread's zeroed canvases (scratch memory, :mod:`dpm4d_torch.features.scratch`).
_CANVAS_CACHE = 2  # zeroed canvases kept per thread (one per recent layout and shape)
_CANVAS_MAX_BYTES = 1 << 26


def zero_canvas(layout: "Layout", shape: tuple[int, ...], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A ``shape`` canvas for ``layout`` that is 0 outside the level slots (this thread's scratch).

    The caller overwrites every level slot (``origins``, ``sizes``) and nothing else; then the
    gaps are still the zeros of the first use and need no clearing. Large canvases (over
    64 MiB) are fresh zeros each time.
    """
    if math.prod(shape) * torch.empty((), dtype=dtype).element_size() > _CANVAS_MAX_BYTES:
        return torch.zeros(shape, dtype=dtype, device=device)
    cache = thread_local("atlas.canvases", OrderedDict)
    key = (layout, tuple(shape), dtype, str(device))
    t = cache.get(key)
    if t is None:
        t = cache[key] = torch.zeros(shape, dtype=dtype, device=device)
        while len(cache) > _CANVAS_CACHE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return t


@dataclass(frozen=True)
class Layout:
    """Where each level sits in the canvas.

    Attributes:
        sizes: ``(H_l, W_l)`` of each level image in pixels.
        cells: ``(hc_l, wc_l)`` histogram cells of each level (C-round(size / sbin)).
        origins: ``(oy_l, ox_l)`` canvas pixel of each level's pixel (0, 0); multiples of sbin.
        canvas: ``(CH, CW)`` canvas size in pixels, multiples of sbin.
        sbin: cell size.
    """

    sizes: tuple[tuple[int, int], ...]
    cells: tuple[tuple[int, int], ...]
    origins: tuple[tuple[int, int], ...]
    canvas: tuple[int, int]
    sbin: int


@lru_cache(maxsize=64)
def make_layout(sizes: tuple[tuple[int, int], ...], sbin: int, gap: int = 0) -> Layout:
    """Pack levels of the given sizes into one canvas (each needs C-round(size/sbin) >= 3).

    A level's slot is its image or its virtual cell grid, whichever is larger, plus one
    empty cell of margin before it and at least ``max(gap, 1 cell)`` pixels after it. The
    smallest canvas among shelf and bottom-left skyline packings over a range of widths wins.
    """
    cells = tuple((_cround(h / sbin), _cround(w / sbin)) for h, w in sizes)
    space = max(1, -(-gap // sbin))  # empty cells between slots
    slots = []
    for (h, w), (hc, wc) in zip(sizes, cells):
        sh = -(-max(h, hc * sbin) // sbin) + space
        sw = -(-max(w, wc * sbin) // sbin) + space
        slots.append((sh, sw))
    order = sorted(range(len(sizes)), key=lambda i: (-slots[i][0], i))

    def shelf(width: int):
        origins = [None] * len(sizes)
        x = y = shelf_h = used_w = 0
        for i in order:
            sh, sw = slots[i]
            if x + sw > width and x > 0:
                y += shelf_h
                x = shelf_h = 0
            origins[i] = ((y + space) * sbin, (x + space) * sbin)
            x += sw
            used_w = max(used_w, x)
            shelf_h = max(shelf_h, sh)
        return origins, (y + shelf_h + space) * sbin, (used_w + space) * sbin

    def skyline(width: int, order):
        # Bottom-left skyline packing in cell units: each slot goes where its top is lowest
        # (then leftmost) above the slots placed so far.
        hgt = np.zeros(width, dtype=np.int64)
        origins = [None] * len(sizes)
        for i in order:
            sh, sw = slots[i]
            if sw > width:
                return None
            tops = np.lib.stride_tricks.sliding_window_view(hgt, sw).max(axis=1)
            x = int(np.argmin(tops))
            y = int(tops[x])
            hgt[x : x + sw] = y + sh
            origins[i] = ((y + space) * sbin, (x + space) * sbin)
        used = int(np.nonzero(hgt)[0].max()) + 1
        return origins, (int(hgt.max()) + space) * sbin, (used + space) * sbin

    # The smallest canvas over a range of widths, shelf and skyline packings (the layout is
    # cached per size list; every candidate keeps the slots disjoint with their margins).
    lo, hi = max(sw for _, sw in slots), sum(sw for _, sw in slots)
    widths = sorted({lo, hi} | {lo + (hi - lo) * k // 24 for k in range(25)})
    orders = [order, sorted(range(len(sizes)), key=lambda i: (-slots[i][1], i)),
              sorted(range(len(sizes)), key=lambda i: (-slots[i][0] * slots[i][1], i))]
    best = None
    for width in widths:
        cands = [shelf(width)] + [skyline(width, o) for o in orders]
        for c in cands:
            if c is not None and (best is None or c[1] * c[2] < best[1] * best[2]):
                best = c
    origins, ch, cw = best
    return Layout(tuple(sizes), cells, tuple(origins), (ch, cw), sbin)


def paste(levels: list[torch.Tensor], layout: Layout, offset: int = 0) -> torch.Tensor:
    """Place ``(B, C, h_l, w_l)`` maps in a zero canvas ``(B, C, CH − 2·offset, CW − 2·offset)``.

    ``offset = 0`` for images; ``offset = 1`` for gradient maps of image interiors (entry
    ``(i, j)`` = pixel ``(i + 1, j + 1)``), which then line up with gradients of the canvas.
    """
    B, C = levels[0].shape[:2]
    ch, cw = layout.canvas
    out = levels[0].new_zeros(B, C, ch - 2 * offset, cw - 2 * offset)
    for x, (oy, ox) in zip(levels, layout.origins):
        out[:, :, oy : oy + x.shape[-2], ox : ox + x.shape[-1]] = x
    return out


@lru_cache(maxsize=16)
def _canvas_tables(layout: Layout, device_type: str, device_index, dtype: torch.dtype):
    """Vote tables over every canvas-interior pixel (raster order): cell index and 4 weights.

    Returns ``(base, w, offs, reps)``: ``base`` ``(N,)`` int64, the histogram cell of the
    pixel's ``(iy, ix)`` corner (0 for pixels that vote nothing); ``w`` ``(4, N)`` in ``dtype``,
    the reference's bilinear weights of the four corners, computed per level from the
    level-relative pixel as the reference does, and 0 for pixels that vote nothing (gaps,
    level borders, pixels past ``cells·sbin − 2``); ``offs`` the corner offsets in the flat
    histogram; ``reps`` the replications (clamped reads) as ``(axis, dst0, dst1, src, lo, hi)``:
    interior rows (axis 0) or columns (axis 1) ``dst0 .. dst1 − 1`` take the values of
    ``src``, over the other axis' range ``lo .. hi − 1``.
    """
    sbin = layout.sbin
    ch, cw = layout.canvas
    cwc = cw // sbin
    n = (ch - 2) * (cw - 2)
    # Non-voting pixels add their (zero-weight) votes to the first cell of the canvas' last
    # cell row, a margin no level's normalisation reads (nor do its +1 / +CWC neighbours: the
    # next row is cell row 0 of the next orientation plane, also margin), so that even a
    # non-finite magnitude there could not reach a level.
    base = torch.full((n,), (ch // sbin - 1) * cwc, dtype=torch.long)
    w = torch.zeros(4, n, dtype=torch.float64)
    reps = []
    for (h, wd), (hc, wc), (oy, ox) in zip(layout.sizes, layout.cells, layout.origins):

        def axis(n_cells: int, origin: int):
            p = torch.arange(1, n_cells * sbin - 1, dtype=torch.float64)  # level-relative pixel
            pp = (p + 0.5) / sbin - 0.5
            fl = torch.floor(pp)
            f0 = pp - fl  # weight to cell fl + 1
            f1 = 1.0 - f0  # weight to cell fl
            return (fl + origin // sbin).long(), f0, f1

        # Voting pixel p (1 .. cells·sbin − 2) sits at canvas-interior index origin − 1 + p.
        cy, y0, y1 = axis(hc, oy)
        cx, x0, x1 = axis(wc, ox)
        rows = torch.arange(oy, oy + hc * sbin - 2)
        cols = torch.arange(ox, ox + wc * sbin - 2)
        pix = (rows[:, None] * (cw - 2) + cols[None, :]).reshape(-1)
        base[pix] = (cy[:, None] * cwc + cx[None, :]).reshape(-1)
        # The reference's vote: vx1·vy1·v to (iy, ix), vx0·vy1·v to (iy, ix+1), ...
        w[0, pix] = (x1[None, :] * y1[:, None]).reshape(-1)
        w[1, pix] = (x0[None, :] * y1[:, None]).reshape(-1)
        w[2, pix] = (x1[None, :] * y0[:, None]).reshape(-1)
        w[3, pix] = (x0[None, :] * y0[:, None]).reshape(-1)
        # Clamped reads: pixels p > size − 2 read pixel size − 2 (index origin + size − 3).
        if hc * sbin - 2 > h - 2:
            reps.append((0, oy + h - 2, oy + hc * sbin - 2, oy + h - 3, ox, ox + wc * sbin - 2))
        if wc * sbin - 2 > wd - 2:
            reps.append((1, ox + wd - 2, ox + wc * sbin - 2, ox + wd - 3, oy, oy + hc * sbin - 2))
    dev = torch.device(device_type, device_index) if device_index is not None else torch.device(device_type)
    offs = (0, 1, cwc, cwc + 1)
    return base.to(dev), w.to(device=dev, dtype=dtype), offs, tuple(reps)


@lru_cache(maxsize=16)
def _base32(layout: Layout, device_type: str, device_index) -> torch.Tensor:
    """:func:`_canvas_tables`' ``base`` as int32."""
    return _canvas_tables(layout, device_type, device_index, torch.float64)[0].to(torch.int32)


def _replicate(x: torch.Tensor, reps) -> None:
    """Apply the clamped-read replications of :func:`_canvas_tables` to ``(B, CH − 2, CW − 2)`` in place."""
    for ax, d0, d1, src, lo, hi in reps:
        if ax == 0:
            x[:, d0:d1, lo:hi] = x[:, src : src + 1, lo:hi]
        else:
            x[:, lo:hi, d0:d1] = x[:, lo:hi, src : src + 1]
