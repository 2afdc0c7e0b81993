"""Batched HOG over many images of different sizes at once (all levels of a pyramid).

The levels are packed into one canvas (the smallest of shelf and skyline packings; every
level starts on a cell boundary, with at least ``gap`` pixels and one cell of empty space
around it), so that the gradients, the orientation bins, the bilinear votes and the block
normalisation run as a handful of large tensor operations instead of a few dozen small ones
per level. Gradients, bins and magnitudes are computed band by band of canvas rows in
reused scratch buffers; then every canvas pixel votes, in raster order, with zero weight
where the reference counts no vote. The votes of each level land in its own cells of one
shared cell grid; votes that the reference drops (to cells outside a level's grid) land in
the empty cells between levels, which are never read. Each level's answer is that of
:func:`dpm4d_torch.features.hog.hog` on it (same per-pixel arithmetic, each cell's votes
summed in the same raster order).

Where the C kernel of ``features/native`` builds (:func:`native_hog`), the gradients, bins,
magnitudes and votes come from it instead of the band loop (the same numbers; the
normalisation stays here).

Precision: everything that decides a discrete choice (gradients, channel choice, the
orientation bin) runs in float64 whatever the requested output dtype, so a float32 pyramid
picks the same bins as the float64 reference; magnitudes (rounded once from float64),
votes and normalisation then run in the output dtype.

The canvas and its packing are :mod:`dpm4d_torch.features.canvas`, the orientation bins
:mod:`dpm4d_torch.features.orientation` (their names importable from here too).
"""

from __future__ import annotations

import math
import warnings

import torch

from dpm4d_torch.features import native as _native
from dpm4d_torch.features.canvas import (  # noqa: F401  (make_layout, paste, zero_canvas: re-exported)
    Layout,
    _base32,
    _canvas_tables,
    _replicate,
    make_layout,
    paste,
    zero_canvas,
)
from dpm4d_torch.features.orientation import (  # noqa: F401  (the scan and the fast bins: re-exported)
    _BAND,
    _near_bins,
    _orientation_fast,
    orientation_bins,
    orientation_bins_scan,
)
from dpm4d_torch.features.scratch import Workspace, clear_scratch, thread_local  # noqa: F401  (clear_scratch: re-exported)


__all__ = ["Layout", "make_layout", "orientation_bins", "orientation_bins_scan", "hog_bands", "hog_canvas", "hog_graph",
           "needs_graph", "native_hog", "paste", "clear_scratch"]


def _workspace():
    return thread_local("atlas", Workspace)


_EPS = 1e-4
_TEXTURE = 0.2357


_BAND_BYTES = 1 << 20  # float64 working set per band of canvas rows and thread (cache-sized temporaries)


def _orient_band(gx: torch.Tensor, gy: torch.Tensor, out: torch.Tensor, ws) -> torch.Tensor:
    """Bins of :func:`_orientation_fast` written into ``out`` (uint8); returns the flat indices of the band's near gradients.

    ``gx`` (a workspace buffer) gets ``+ 0.0`` in place (``-0`` becomes ``+0``). The same
    operations as :func:`_orientation_fast` in scratch buffers; ``round(t) mod 18`` as
    ``r + 18·(r < 0)`` (``r`` in −9..9, exact), without the slow floating ``remainder``.
    """
    shape, dt, dev = gx.shape, gx.dtype, gx.device
    gx += 0.0
    t = ws.get("t", shape, dt, dev)
    r = ws.get("r", shape, dt, dev)
    torch.atan2(gy, gx, out=t)
    t *= 9.0 / math.pi  # (-9, 9]
    torch.round(t, out=r)  # -9..9
    t -= r
    t.abs_()
    near = ws.get("near", shape, torch.bool, dev)
    torch.gt(t, 0.5 - _BAND, out=near)
    torch.lt(r, 0.0, out=t)  # 1.0 where r < 0
    r.add_(t, alpha=18.0)  # 0..17, exact on small integers
    out.copy_(r)
    return near.view(-1).nonzero().squeeze(1)


def hog_bands(grad_fns: list, layout: Layout, dtype: torch.dtype, pad: tuple[int, int] | None = None,
              groups: int = 1) -> list[torch.Tensor]:
    """HOG of every level from gradients produced band by band.

    Args:
        grad_fns: callables ``f(r0, r1, ws) -> (gx, gy, m2)`` giving ``(B_k, r1 − r0, CW − 2)``
            float64 gradients of canvas-interior rows ``r0 .. r1 − 1`` (entry ``(i, j)`` is canvas
            pixel ``(r0 + i + 1, j + 1)``) and ``m2 = gx·gx + gy·gy``, as contiguous scratch
            tensors (``ws``, a :class:`dpm4d_torch.features.scratch.Workspace`, which this function
            overwrites; see ``hog._gradients_sq``); their batches are stacked (e.g. RGB then depth).
        layout: the canvas layout.
        dtype: dtype of the votes, normalisation and output.
        pad: ``(pady, padx)``: return the levels padded as ``pyramid.pad_features`` does
            (``pady + 1`` / ``padx + 1`` cells of zeros, the truncation channels 1 there), in
            one copy from the feature canvas.
        groups: with ``pad``, the stacked batch ``ΣB_k = groups·B`` is split into ``groups``
            blocks put side by side on the channel axis (RGB-D: ``(B, 64, …)``).

    Returns:
        One ``(ΣB_k, 32, hc_l − 2, wc_l − 2)`` tensor per level, contiguous (with ``pad``:
        ``(B, 32·groups, hc_l − 2 + 2·(pady+1), wc_l − 2 + 2·(padx+1))``).

    The gradients, orientation bins and magnitudes of one band of rows at a time keep the
    float64 temporaries small (they stay in cache, in buffers reused from band to band); the
    result is the same as for the whole canvas at once.
    """
    ch, cw = layout.canvas
    w = cw - 2
    # With T torch threads a band is T times larger: torch splits an elementwise op over its
    # threads only from 32768 elements on, which a 1-thread band (~31k) stays under.
    rows = max(8, _BAND_BYTES * max(1, torch.get_num_threads()) // (8 * 4 * cw))
    ws = _workspace()
    bins, mags = [], []
    fix_idx, fix_dx, fix_dy = [], [], []  # near-boundary gradients, decided by one scan at the end
    offset = 0
    whole = None  # one (ΣB_k, ...) bin / magnitude canvas pair when every fn has the first one's batch
    for k, fn in enumerate(grad_fns):
        ob, mg = None, None
        for r0 in range(0, ch - 2, rows):
            r1 = min(ch - 2, r0 + rows)
            gx, gy, m2 = fn(r0, r1, ws)
            B = gx.shape[0]
            if ob is None:
                if k == 0:
                    n = B * len(grad_fns)
                    whole = (ws.get("obin", (n, ch - 2, w), torch.uint8, gx.device),  # bins 0..17
                             ws.get("mag", (n, ch - 2, w), dtype, gx.device))
                if whole is not None and offset + B <= whole[0].shape[0]:
                    ob, mg = whole[0][offset : offset + B], whole[1][offset : offset + B]
                else:
                    whole = None
                    ob = torch.empty(B, ch - 2, w, dtype=torch.uint8, device=gx.device)
                    mg = torch.empty(B, ch - 2, w, dtype=dtype, device=gx.device)
            idx = _orient_band(gx, gy, ob[:, r0:r1], ws)
            torch.sqrt(m2, out=mg[:, r0:r1])  # in float64, rounded once to the output dtype
            if idx.numel():
                fix_dx.append(gx.view(-1)[idx])
                fix_dy.append(gy.view(-1)[idx])
                hw = (r1 - r0) * w
                if B == 1:
                    fix_idx.append(idx + (offset * (ch - 2) + r0) * w)
                else:
                    b = torch.div(idx, hw, rounding_mode="floor")
                    fix_idx.append(idx + ((b + offset) * (ch - 2) + r0) * w - b * hw)
        offset += ob.shape[0]
        bins.append(ob)
        mags.append(mg)
    if whole is not None and offset == whole[0].shape[0]:
        obin, mag = whole
    else:
        obin = torch.cat(bins) if len(bins) > 1 else bins[0]
        mag = torch.cat(mags) if len(mags) > 1 else mags[0]
    if fix_idx:
        obin.view(-1)[torch.cat(fix_idx)] = _near_bins(torch.cat(fix_dx), torch.cat(fix_dy)).to(obin.dtype)
    return _votes_and_features(obin, mag, layout, dtype, pad, groups)


def native_hog(rgb_canvas: torch.Tensor | None, depth_canvas: torch.Tensor | None, depth_scale: float, layout: Layout,
               dtype: torch.dtype, pad: tuple[int, int] | None = None, groups: int = 1) -> list[torch.Tensor] | None:
    """:func:`hog_bands` of the RGB and/or depth canvas with the C kernel's bins and magnitudes
    (``features/native``; the same numbers), or None where the kernel is off or cannot take them.

    Args:
        rgb_canvas: ``(B, C, CH, CW)`` float64 (rows contiguous) or None.
        depth_canvas: ``(B, 1, CH, CW)`` float64 filled depth (mm, 0 = missing) or None; its
            gradients are those of ``depth_scale · depth``, masked (``depth._masked_gradients_sq``).
        layout, dtype, pad, groups: as :func:`hog_bands` (the batches stacked RGB then depth).
    """
    srcs = [c for c in (rgb_canvas, depth_canvas) if c is not None]
    if (dtype not in (torch.float32, torch.float64) or not srcs
            or not all(_native.usable(c) and c.stride(-1) == 1 and c.stride(-2) == c.shape[-1] for c in srcs)):
        return None
    ch, cw = layout.canvas
    n = sum(int(c.shape[0]) for c in srcs)
    ws = _workspace()
    dev = srcs[0].device
    obin = ws.get("obin", (n, ch - 2, cw - 2), torch.uint8, dev)
    mag = ws.get("mag", (n, ch - 2, cw - 2), dtype, dev)
    # float32: the kernel's magnitudes; float64: its squares, then torch's sqrt (see native)
    m2 = mag if dtype == torch.float32 else ws.get("m2_canvas", (n, ch - 2, cw - 2), torch.float64, dev)
    b = 0
    if rgb_canvas is not None:
        B = int(rgb_canvas.shape[0])
        _native.band_rgb(rgb_canvas, obin[b : b + B], m2[b : b + B])
        b += B
    if depth_canvas is not None:
        B = int(depth_canvas.shape[0])
        _native.band_depth(depth_canvas, depth_scale, obin[b : b + B], m2[b : b + B])
    if dtype != torch.float32:
        torch.sqrt(m2, out=mag)
    return _votes_and_features(obin, mag, layout, dtype, pad, groups)


def hog_canvas(dx: torch.Tensor, dy: torch.Tensor, layout: Layout, dtype: torch.dtype) -> list[torch.Tensor]:
    """HOG of every level from whole gradient canvases.

    Args:
        dx, dy: ``(B, CH − 2, CW − 2)`` float64 gradients of the canvas interior (entry
            ``(i, j)`` is canvas pixel ``(i + 1, j + 1)``), as
            :func:`dpm4d_torch.features.hog.gradients` gives for the canvas image.
        layout: the canvas layout.
        dtype: dtype of the votes, normalisation and output.

    Returns:
        One ``(B, 32, hc_l − 2, wc_l − 2)`` tensor per level, contiguous. Differentiable
        (:func:`hog_graph`) where ``dx`` or ``dy`` requires grad.
    """
    if needs_graph(dx, dy):
        return hog_graph(dx, dy, layout, dtype)

    def band(r0: int, r1: int, ws):
        x, y = dx[:, r0:r1], dy[:, r0:r1]
        gx = ws.get("gx", x.shape, x.dtype, x.device).copy_(x)
        gy = ws.get("gy", y.shape, y.dtype, y.device).copy_(y)
        m2 = torch.mul(gx, gx, out=ws.get("m2", x.shape, x.dtype, x.device))
        m2 += torch.mul(gy, gy, out=ws.get("v2", x.shape, x.dtype, x.device))
        return gx, gy, m2

    return hog_bands([band], layout, dtype)


def needs_graph(*xs: torch.Tensor | None) -> bool:
    """Whether autograd records operations on any of ``xs`` (then :func:`hog_graph` runs: the
    band and C kernels write into scratch buffers, which autograd cannot follow)."""
    return torch.is_grad_enabled() and any(x is not None and x.requires_grad for x in xs)


def _safe_sqrt(m2: torch.Tensor) -> torch.Tensor:
    """``sqrt(m2)`` (the same values) whose gradient is 0 at ``m2 = 0`` instead of ``inf·0 = nan``
    (a flat patch has no gradient direction; its vote is 0 whatever the bin)."""
    pos = m2 > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, m2, torch.ones_like(m2))), torch.zeros_like(m2))


def hog_graph(dx: torch.Tensor, dy: torch.Tensor, layout: Layout, dtype: torch.dtype,
              pad: tuple[int, int] | None = None, groups: int = 1) -> list[torch.Tensor]:
    """:func:`hog_bands` of whole gradient canvases in differentiable operations (autograd path).

    The same arithmetic in the same order as the band kernel (the tests hold the two equal,
    bit for bit): orientation bins from the detached gradients (piecewise constant, no
    gradient), magnitudes ``sqrt(dx·dx + dy·dy)`` in float64 rounded once to ``dtype``
    (gradient 0 where the magnitude is 0), the clamped reads by replication, the bilinear
    votes as the same four scatters per batch row, then :func:`normalise`'s block
    normalisation and 0.2 truncation out of place. The gradient flows through magnitudes,
    votes, normalisers and the untruncated values (``min(·, 0.2)`` passes none above 0.2).

    Args:
        dx, dy: ``(B, CH − 2, CW − 2)`` float64 gradients of the canvas interior (entry ``(i, j)``
            is canvas pixel ``(i + 1, j + 1)``), e.g. :func:`dpm4d_torch.features.hog.gradients`
            of the canvas image; may require grad.
        layout, dtype, pad, groups: as :func:`hog_bands`.

    Returns:
        As :func:`hog_bands`: one ``(B, 32, hc_l − 2, wc_l − 2)`` tensor per level (with ``pad``:
        ``(B / groups, 32·groups, …)`` padded).
    """
    with torch.no_grad():
        obin = orientation_bins(dx.detach(), dy.detach()).to(torch.uint8)
    mag = _safe_sqrt(dx * dx + dy * dy).to(dtype).clone()  # two roundings, as the band kernel
    B = obin.shape[0]
    dev = obin.device
    base, w, offs, reps = _canvas_tables(layout, dev.type, dev.index, dtype)
    _replicate(obin, reps)
    _replicate(mag, reps)  # slice copies: autograd routes each replicated read to its source
    sbin = layout.sbin
    chc, cwc = layout.canvas[0] // sbin, layout.canvas[1] // sbin
    ncell = chc * cwc
    index = base[None, :] + ncell * obin.reshape(B, -1).long()
    mg = mag.reshape(B, -1)
    hist = mag.new_zeros(B * 18 * ncell + cwc + 2)
    for k, off in enumerate(offs):  # the band kernel's scatters, in its order
        for b in range(B):
            hist[b * 18 * ncell + off :].scatter_add_(0, index[b], mg[b] * w[k])
    feat = _normalise_graph(hist[: B * 18 * ncell].reshape(B, 18, chc, cwc))
    out = []
    bo = B // groups
    py, px = (0, 0) if pad is None else (pad[0] + 1, pad[1] + 1)
    for (hc, wc), (oy, ox) in zip(layout.cells, layout.origins):
        cy, cx, h, wd = oy // sbin, ox // sbin, hc - 2, wc - 2
        crop = feat[:, :, cy : cy + h, cx : cx + wd]
        if pad is None:
            out.append(crop.contiguous())
            continue
        o = feat.new_zeros(bo, 32 * groups, h + 2 * py, wd + 2 * px)
        o[:, 31::32] = 1.0
        for g in range(groups):
            o[:, 32 * g : 32 * (g + 1), py : py + h, px : px + wd] = crop[g * bo : (g + 1) * bo]
        out.append(o)
    return out


def _normalise_graph(hist: torch.Tensor) -> torch.Tensor:
    """:func:`_normalise_tensor` out of place (differentiable), the same operations in the same order."""
    hc, wc = hist.shape[-2:]
    s = hist[:, :9] + hist[:, 9:]
    energy = (s * s).sum(1)
    blk = energy[:, :-1, :-1] + energy[:, 1:, :-1] + energy[:, :-1, 1:] + energy[:, 1:, 1:]
    nrm = 1.0 / torch.sqrt(blk + _EPS)  # blk + 1e-4 > 0: no sqrt at 0
    src = hist[:, :, 1 : hc - 1, 1 : wc - 1]
    ssum = s[:, :, 1 : hc - 1, 1 : wc - 1]
    sens = ins = None
    tex = []
    for n in (nrm[:, 1:, 1:], nrm[:, :-1, 1:], nrm[:, 1:, :-1], nrm[:, :-1, :-1]):
        n = n.unsqueeze(1)
        hs = (src * n).clamp(max=0.2)
        hi = (ssum * n).clamp(max=0.2)
        tex.append(hs.sum(1))
        sens = hs if sens is None else sens + hs  # h1 + h2 + h3 + h4 in this order, as the reference
        ins = hi if ins is None else ins + hi
    texture = torch.stack(tex, dim=1) * _TEXTURE
    return torch.cat([sens * 0.5, ins * 0.5, texture, torch.zeros_like(texture[:, :1])], dim=1)


def _votes_and_features(obin: torch.Tensor, mag: torch.Tensor, layout: Layout, dtype: torch.dtype,
                        pad: tuple[int, int] | None = None, groups: int = 1) -> list:
    """Bilinear votes of the voting pixels into the shared cell grid, normalisation, crops.

    Every canvas-interior pixel votes, in raster order; pixels that the reference does not
    count carry weight 0 and add an exact ``+0`` (magnitudes are finite and ``>= +0``), so
    every cell receives its level's votes in the reference's (raster) order. ``obin`` and
    ``mag`` (the band kernel's canvases) are modified: the clamped reads past a level's last
    interior pixel are materialised by replication first.
    """
    B = obin.shape[0]
    dev = obin.device
    base, w, offs, reps = _canvas_tables(layout, dev.type, dev.index, dtype)
    _replicate(obin, reps)
    _replicate(mag, reps)
    sbin = layout.sbin
    chc, cwc = layout.canvas[0] // sbin, layout.canvas[1] // sbin
    ncell = chc * cwc
    mg = mag.reshape(B, -1)
    ws = _workspace()

    if (obin.dtype == torch.uint8 and dtype in (torch.float32, torch.float64) and mag.dtype == dtype
            and _native.native_enabled() and dev.type == "cpu" and _native._lib() is not None):
        # The C kernel: the same products and additions in the same order, no index canvas.
        hist = ws.get("hist", (B * 18 * ncell + cwc + 2,), dtype, dev).zero_()
        _native.votes(obin.reshape(B, -1), mg.contiguous(), base, w, offs, ncell, hist)
        return _features(hist, B, layout, dtype, pad, groups)
    # base + ncell·bin (integers: exact)
    index = ws.get("index", (B, base.numel()), torch.long, dev)
    ob = obin.reshape(B, -1)
    if 18 * ncell < 2**31:
        # base + ncell·bin in int32 (exact: below 2^31), widened once: faster than promoting
        # the uint8 bins inside an int64 add
        base32 = _base32(layout, dev.type, dev.index)
        i32 = _workspace().get("index32", (base.numel(),), torch.int32, dev)
        for b in range(B):
            torch.add(base32, i32.copy_(ob[b]), alpha=ncell, out=i32)
            index[b].copy_(i32)
    else:
        for b in range(B):  # base + ncell·bin, integers: exact
            torch.add(base, ob[b], alpha=ncell, out=index[b])
    # Four 1-D scatters per batch row (corners (iy, ix), (iy, ix+1), (iy+1, ix), (iy+1, ix+1))
    # into one flat histogram: a 1-D target stays in cache, which a (cells, 4) one does not.
    # The corner's and the batch row's offsets shift the target (a view of the histogram
    # from that offset on) instead of the index: the same additions in the same order.
    ws = _workspace()
    hist = ws.get("hist", (B * 18 * ncell + cwc + 2,), dtype, dev).zero_()
    vals = ws.get("vals", (base.numel(),), dtype, dev)
    for k, off in enumerate(offs):
        for b in range(B):
            hist[b * 18 * ncell + off :].scatter_add_(0, index[b], torch.mul(mg[b], w[k], out=vals))
    return _features(hist, B, layout, dtype, pad, groups)


def _features(hist: torch.Tensor, B: int, layout: Layout, dtype: torch.dtype, pad, groups: int) -> list:
    """Normalisation of the flat histogram and each level's crop (padded with ``pad``).

    Where the C kernel runs, each level's features go straight into its padded map
    (``native.features``: no feature canvas, no crop copies, the same numbers)."""
    ws = _workspace()
    dev = hist.device
    sbin = layout.sbin
    chc, cwc = layout.canvas[0] // sbin, layout.canvas[1] // sbin
    ncell = chc * cwc
    hist = hist[: B * 18 * ncell].reshape(B, 18, chc, cwc)
    py, px = (0, 0) if pad is None else (pad[0] + 1, pad[1] + 1)
    # histogram cell (1, 1) of a level is atlas (cy + 1, cx + 1): output cell (cy, cx)
    crops = [(oy // sbin, ox // sbin, hc - 2, wc - 2) for (hc, wc), (oy, ox) in zip(layout.cells, layout.origins)]

    if _native_normalise_agrees(dtype):
        # the C kernel: each level's features straight into its padded map (the same numbers)
        res = _native.features(hist, _EPS, crops, groups if pad is not None else 1, (py, px))
        if res is not None:
            return res
    feat = normalise(hist, out=ws.get("feat", (B, 32, chc - 2, cwc - 2), dtype, dev))  # cropped and copied below
    out = []
    bo = B // groups
    for cy, cx, h, w in crops:
        crop = feat[:, :, cy : cy + h, cx : cx + w]
        if pad is None:
            out.append(crop.clone(memory_format=torch.contiguous_format))
            continue
        # As pyramid.pad_features of the channel-stacked crops: zeros, the truncation
        # channels 1 in the padding, the features (truncation 0) inside.
        o = feat.new_zeros(bo, 32 * groups, h + 2 * py, w + 2 * px)
        o[:, 31::32] = 1.0
        for g in range(groups):
            o[:, 32 * g : 32 * (g + 1), py : py + h, px : px + w] = crop[g * bo : (g + 1) * bo]
        out.append(o)
    return out


def normalise(hist: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Block normalisation and truncation: ``(B, 18, hc, wc)`` histograms -> ``(B, 32, hc − 2, wc − 2)``.

    Cell energy ``E = Σ_{o<9} (h_o + h_{o+9})²``; block normalisers ``n = 1/sqrt(ΣE + 1e-4)``
    over the 2×2 blocks starting at (r, c), (r−1, c), (r, c−1), (r−1, c−1) of histogram cell
    (r, c) (n1..n4); 18 sensitive ``0.5·Σ_j min(h·n_j, 0.2)``, 9 insensitive likewise with
    ``h_o + h_{o+9}``, 4 texture ``0.2357·Σ_o min(h_o·n_j, 0.2)``, truncation 0.
    ``out``: optional contiguous destination of the result's shape (e.g. scratch).

    The C kernel of ``features/native`` gives the tensor code's numbers bit for bit where it
    runs (see ``native.normalise``; checked once per dtype against the tensor code).
    """
    B, _, hc, wc = hist.shape
    if out is None:
        out = torch.empty(B, 32, hc - 2, wc - 2, dtype=hist.dtype, device=hist.device)

    if _native_normalise_agrees(hist.dtype) and _native.normalise(hist, out, _EPS):
        return out
    return _normalise_tensor(hist, out)


_NORMALISE_AGREES: dict = {}  # dtype -> whether the C normalisation equals the tensor code


def _native_normalise_agrees(dtype: torch.dtype) -> bool:
    """Whether the C normalisation equals the tensor code here (its sums copy torch's order,
    which depends on torch's build): both on a probe with sequential and interleaved columns,
    once per dtype (while the kernel declines, e.g. switched off, nothing is settled: True, and
    the question is asked again)."""
    known = _NORMALISE_AGREES.get(dtype)
    if known is not None:
        return known

    g = torch.Generator().manual_seed(0)
    hist = (torch.rand(2, 18, 7, 40, generator=g, dtype=torch.float64) ** 4 * 300).to(dtype)
    hist[:, :, 2:4, 5:9] = 0.0
    got = torch.empty(2, 32, 5, 38, dtype=dtype)
    if not _native.normalise(hist, got, _EPS):
        return True  # the kernel declines (and will decline the caller's call too)
    ok = _NORMALISE_AGREES[dtype] = torch.equal(got, _normalise_tensor(hist, torch.empty_like(got)))
    if not ok:
        warnings.warn("dpm4d_torch: the C HOG normalisation does not reproduce this torch build's sums; "
                      "using the tensor code", RuntimeWarning, stacklevel=3)
    return ok


def _normalise_tensor(hist: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """:func:`normalise` in tensor operations (into ``out``)."""
    B, _, hc, wc = hist.shape
    ws = _workspace()
    dt, dev = hist.dtype, hist.device
    oh, ow = hc - 2, wc - 2
    s = torch.add(hist[:, :9], hist[:, 9:], out=ws.get("n_s", (B, 9, hc, wc), dt, dev))
    energy = torch.mul(s, s, out=ws.get("n_s2", (B, 9, hc, wc), dt, dev)).sum(1)
    blk = energy[:, :-1, :-1] + energy[:, 1:, :-1] + energy[:, :-1, 1:] + energy[:, 1:, 1:]
    nrm = 1.0 / torch.sqrt(blk + _EPS)  # (B, hc−1, wc−1)
    # The interior cells read in place (strided views: the same values as contiguous
    # copies), their h_o + h_{o+9} the interior of s.
    src = hist[:, :, 1 : hc - 1, 1 : wc - 1]
    ssum = s[:, :, 1 : hc - 1, 1 : wc - 1]
    sens, ins = out[:, 0:18], out[:, 18:27]
    # One pair of scratch buffers for the four normalisers (same operations and order as
    # allocating each product afresh, without the allocations).
    hs = ws.get("n_hs", (B, 18, oh, ow), dt, dev)
    hi = ws.get("n_hi", (B, 9, oh, ow), dt, dev)
    for j, n in enumerate((nrm[:, 1:, 1:], nrm[:, :-1, 1:], nrm[:, 1:, :-1], nrm[:, :-1, :-1])):
        n = n.unsqueeze(1)
        if j == 0:  # h1 + h2 + h3 + h4 in this order, as the reference
            torch.mul(src, n, out=sens).clamp_(max=0.2)
            torch.mul(ssum, n, out=ins).clamp_(max=0.2)
            torch.sum(sens, dim=1, out=out[:, 27])
            continue
        torch.mul(src, n, out=hs).clamp_(max=0.2)
        torch.mul(ssum, n, out=hi).clamp_(max=0.2)
        sens += hs
        ins += hi
        torch.sum(hs, dim=1, out=out[:, 27 + j])
    sens *= 0.5
    ins *= 0.5
    out[:, 27:31] *= _TEXTURE
    out[:, 31] = 0.0
    return out
