"""The reference's image resampling: area-averaging ``resize`` and the 5-tap ``reduce``.

These build the levels of the feature pyramid (the scale search of equation 2 runs over
them). Both are separable, two 1-D passes, rows (H) first, then columns (W).

Exactness: HOG orientation bins tie exactly where ``dx = 0``, so a resized image that
differs from the reference's by 1e-14 can flip bins at later pyramid levels. The float64
path therefore adds the terms of every output sample in the reference's order (one
vectorised multiply and one add per term, no fused multiply-add), which reproduces the
reference bit for bit. Other dtypes use one matrix product per pass with the same
weights (same answers to the dtype's rounding, much faster). Not kornia's ``resize`` /
``pyrdown``: their kernels and border rules are not the reference's area weights and 5-tap
edge formulas.
"""

from __future__ import annotations

import math
from functools import lru_cache

import torch

from dpm4d_torch._validation import check_image, check_image_size
from dpm4d_torch.features.scratch import Workspace, thread_local
from dpm4d_torch.features import native as _native

__all__ = ["resize", "reduce", "resize_size", "reduce_size", "resize_table", "reduce_table", "Resize", "Reduce"]


def _cround(x: float) -> int:
    """C ``round``: halves away from zero (Python's ``round`` rounds halves to even). The one
    rounding of the features' sizes: resampled images, HOG cells, atlas slots."""
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


def resize_size(height: int, width: int, scale: float) -> tuple[int, int]:
    """Output size of :func:`resize`: ``(C-round(H·s), C-round(W·s))``."""
    return _cround(height * scale), _cround(width * scale)


def reduce_size(height: int, width: int) -> tuple[int, int]:
    """Output size of :func:`reduce`: ``(C-round(H/2), C-round(W/2))``."""
    return _cround(height / 2), _cround(width / 2)


@lru_cache(maxsize=512)
def resize_table(src: int, dst: int) -> tuple[tuple[tuple[int, float], ...], ...]:
    """Terms of the 1-D area-averaging pass from ``src`` to ``dst`` samples, in the reference's order.

    Returns one tuple per output sample ``d`` of ``(source index, weight)`` pairs, to be
    added in that order starting from 0: with ``inv = src/dst``, ``sc = dst/src``,
    ``f1 = d·inv``, ``f2 = f1 + inv``: the partial first source ``ceil(f1) − 1`` with weight
    ``(ceil(f1) − f1)·sc`` if that fraction exceeds 1e-3, the whole sources
    ``ceil(f1) .. floor(f2) − 1`` with weight ``sc``, the partial last source ``floor(f2)``
    with weight ``(f2 − floor(f2))·sc`` if that fraction exceeds 1e-3.
    """
    sc = dst / src
    inv = src / dst
    rows = []
    for d in range(dst):
        f1 = d * inv
        f2 = f1 + inv
        s1 = math.ceil(f1)
        s2 = math.floor(f2)
        terms = []
        if s1 - f1 > 1e-3:
            terms.append((s1 - 1, (s1 - f1) * sc))
        for s in range(s1, s2):
            terms.append((s, sc))
        if f2 - s2 > 1e-3:
            terms.append((s2, (f2 - s2) * sc))
        rows.append(tuple(terms))
    return tuple(rows)


@lru_cache(maxsize=512)
def reduce_table(src: int) -> tuple[tuple[tuple[int, float], ...], ...]:
    """Terms of the 1-D 5-tap ``[1 4 6 4 1]/16`` reduce pass from ``src`` samples, in order.

    ``D = C-round(src/2)`` outputs (needs ``src >= 5``); centre ``c = 2d``:
    d = 0: ``.6875 s0 + .25 s1 + .0625 s2``; 0 < d < D−2: the 5-tap sum from ``c − 2``;
    d = D−2: the 5-tap sum if ``2D <= src`` else ``.3125 s[c+1] + .375 s[c] + .25 s[c−1] +
    .0625 s[c−2]``; d = D−1: ``.6875 s[c] + .25 s[c−1] + .0625 s[c−2]``.
    """
    D = _cround(src / 2)
    five = ((-2, 0.0625), (-1, 0.25), (0, 0.375), (1, 0.25), (2, 0.0625))
    rows = [((0, 0.6875), (1, 0.25), (2, 0.0625))]
    for d in range(1, D - 2):
        rows.append(tuple((2 * d + o, w) for o, w in five))
    c = 2 * (D - 2)
    if 2 * D <= src:
        rows.append(tuple((c + o, w) for o, w in five))
    else:
        rows.append(((c + 1, 0.3125), (c, 0.375), (c - 1, 0.25), (c - 2, 0.0625)))
    c = 2 * (D - 1)
    rows.append(((c, 0.6875), (c - 1, 0.25), (c - 2, 0.0625)))
    return tuple(rows)


@lru_cache(maxsize=1024)
def _padded(table, device_type: str, device_index, dtype: torch.dtype):
    """The table as ``(T, D)`` index and weight tensors, short rows padded with weight 0 at the end."""
    T = max(len(r) for r in table)
    idx = torch.zeros(T, len(table), dtype=torch.long)
    wts = torch.zeros(T, len(table), dtype=torch.float64)
    for d, row in enumerate(table):
        for t, (s, w) in enumerate(row):
            idx[t, d] = s
            wts[t, d] = w
    device = torch.device(device_type, device_index) if device_index is not None else torch.device(device_type)
    return idx.to(device), wts.to(device=device, dtype=dtype)


@lru_cache(maxsize=1024)
def _dense(table, src: int, device_type: str, device_index, dtype: torch.dtype) -> torch.Tensor:
    """The table as a dense ``(src, D)`` weight matrix (for the matmul path)."""
    m = torch.zeros(src, len(table), dtype=torch.float64)
    for d, row in enumerate(table):
        for s, w in row:
            m[s, d] += w
    device = torch.device(device_type, device_index) if device_index is not None else torch.device(device_type)
    return m.to(device=device, dtype=dtype)


@lru_cache(maxsize=1024)
def _windows(table, src: int, device_type: str, device_index, dtype: torch.dtype):
    """The table as windows of ``T`` consecutive sources: ``(D,)`` starts and ``(T, D)`` weights.

    Output ``d`` reads sources ``start[d] .. start[d] + T − 1`` in ascending order (the
    reference's order); positions it does not use carry weight 0 — before its first term they
    add ``0·s = 0`` to 0, after its last term ``+ 0`` — so the sums are bit-identical.
    """
    T = max(len(r) for r in table)
    start = torch.zeros(len(table), dtype=torch.long)
    wts = torch.zeros(T, len(table), dtype=torch.float64)
    for d, row in enumerate(table):
        s0 = min(row[0][0], src - T)
        start[d] = s0
        for s, w in row:
            wts[s - s0, d] = w
    device = torch.device(device_type, device_index) if device_index is not None else torch.device(device_type)
    return start.to(device), wts.to(device=device, dtype=dtype)


def _needs_graph(x: torch.Tensor) -> bool:
    """Whether autograd records ops on ``x`` (then no ``out=`` buffers: they do not differentiate)."""
    return x.requires_grad and torch.is_grad_enabled()


def _apply(x: torch.Tensor, table, dim: int, exact: bool, out: torch.Tensor | None = None) -> torch.Tensor:
    """Apply a 1-D pass along ``dim`` (-2: rows, -1: columns) of ``(B, C, H, W)``.

    ``out``: optional destination of the result's shape (e.g. a view into a canvas); only
    for the column pass without autograd. Without it, ``S == D`` returns ``x`` itself.
    """
    dev = x.device
    if len(table) == x.shape[dim]:
        # S == D: one term of weight 1.0 per sample, i.e. an exact copy
        return x if out is None else out.copy_(x)
    if out is not None:
        assert dim == -1 and not _needs_graph(x)
    if exact and dim == -1 and not _needs_graph(x):
        # Columns as rows of the transposed image: T gathers of whole contiguous rows (fast
        # copies) instead of scattered column gathers; the terms in the reference's order
        # (padded terms of weight 0 at the end add exactly 0), written through the transposed
        # view of the result.
        idx, wts = _padded(table, dev.type, dev.index, x.dtype)
        xt = x.transpose(-1, -2).contiguous()  # (..., W, H)
        if out is None:
            out = x.new_empty(x.shape[:-1] + (len(table),))
        o = out.transpose(-1, -2)  # (..., D, H) view
        w = wts.unsqueeze(-1)  # (T, D, 1)
        torch.mul(xt.index_select(-2, idx[0]), w[0], out=o)
        tmp = xt.new_empty(o.shape)
        for t in range(1, idx.shape[0]):
            o += torch.index_select(xt, -2, idx[t], out=tmp).mul_(w[t])
        return out
    if exact and dim == -1:
        # Columns: gather windows of T consecutive samples once (a view, then one copy)
        # instead of T scattered column gathers.
        start, wts = _windows(table, x.shape[-1], dev.type, dev.index, x.dtype)
        sel = x.unfold(-1, wts.shape[0], 1).index_select(-2, start)  # (..., D, T)
        out = sel[..., 0] * wts[0] if out is None else torch.mul(sel[..., 0], wts[0], out=out)
        if _needs_graph(x):
            for t in range(1, wts.shape[0]):
                out = out + sel[..., t] * wts[t]
            return out
        tmp = torch.empty_like(out)  # one product buffer for all terms (same values)
        for t in range(1, wts.shape[0]):
            out += torch.mul(sel[..., t], wts[t], out=tmp)
        return out
    if exact:
        idx, wts = _padded(table, dev.type, dev.index, x.dtype)
        # Term by term in the reference's order: out = ((0 + w0·s0) + w1·s1) + ...;
        # padded terms add w = 0 times a finite sample, i.e. exactly 0.
        w = wts.unsqueeze(-1) if dim == -2 else wts  # (T, D, 1) for rows, (T, D) for columns
        out = x.index_select(dim, idx[0]).mul_(w[0])
        if _needs_graph(x):
            for t in range(1, idx.shape[0]):
                out = out + x.index_select(dim, idx[t]).mul_(w[t])
            return out
        tmp = torch.empty_like(out)
        for t in range(1, idx.shape[0]):
            out += torch.index_select(x, dim, idx[t], out=tmp).mul_(w[t])
        return out
    m = _dense(table, x.shape[dim], dev.type, dev.index, x.dtype)  # (S, D)
    if dim == -2:
        return torch.matmul(m.t(), x)
    return torch.matmul(x, m) if out is None else out.copy_(torch.matmul(x, m))


def _separable(x: torch.Tensor, rows_table, cols_table, exact: bool, out: torch.Tensor | None = None) -> torch.Tensor:
    """Rows (H) pass first, then columns (W), on ``(B, C, H, W)`` (into ``out`` if given)."""
    if exact and not _needs_graph(x) and len(rows_table) != x.shape[-2] and len(cols_table) != x.shape[-1]:
        res = _native_separable(x, _native_terms("resize", x.shape[-2], len(rows_table)),
                                _native_terms("resize", x.shape[-1], len(cols_table)), out)
        if res is not None:
            return res
        return _separable_rows(x, rows_table, cols_table, out)
    return _apply(_apply(x, rows_table, -2, exact), cols_table, -1, exact, out)


@lru_cache(maxsize=1024)
def _native_terms(kind: str, src: int, dst: int | None = None):
    """The C kernel's terms of a pass (``features/native``) as ``(start, idx, w)`` tensors.

    ``"resize"``: :func:`resize_table` as the exact tensor passes apply it, every output's terms
    padded to the longest with ``(0, 0.0)`` at the end (:func:`_padded`; each adds an exact 0);
    ``"reduce"``: :func:`reduce_table` (the strided passes' terms, unpadded). Keyed by sizes
    (hashing the tables themselves on every call would cost more than the pass).
    """
    if kind == "resize":
        table = resize_table(src, dst)
        T = max(len(r) for r in table)
        table = tuple(tuple(r) + ((0, 0.0),) * (T - len(r)) for r in table)
    else:
        table = reduce_table(src)
    return _native.csr(table)


def _native_separable(x: torch.Tensor, rows_terms, cols_terms, out: torch.Tensor | None) -> torch.Tensor | None:
    """Both passes with the C kernel (``features/native``; the same numbers), or None where it
    is off or cannot take the layouts (float64 CPU only). ``*_terms``: :func:`_native_terms`."""
    if not _native.usable(x) or (out is not None and out.dtype != x.dtype):
        return None
    B, C = x.shape[:2]
    h, w = rows_terms[0].numel() - 1, cols_terms[0].numel() - 1
    res = out if out is not None else x.new_empty(B, C, h, w)
    return res if _native.resample_separable(x, res, rows_terms, cols_terms) else None


# Per-thread scratch of the exact passes (the pyramid resizes the same frame sizes again and
# again; fresh temporaries of a few MB each would cost page mapping every time). Temporaries
# over _SCRATCH_MAX_BYTES (large frames) are fresh each time instead of being kept.
# ``scratch.clear_scratch()`` releases it.
_SCRATCH_MAX_BYTES = 1 << 26


def _scratch(name: str, shape: tuple[int, ...], x: torch.Tensor) -> torch.Tensor:
    if math.prod(shape) * x.element_size() > _SCRATCH_MAX_BYTES:
        return torch.empty(shape, dtype=x.dtype, device=x.device)
    ws = thread_local("resample", Workspace)
    return ws.get(name, shape, x.dtype, x.device)


@lru_cache(maxsize=1024)
def _flat_rows(table, planes: int, src: int, device_type: str, device_index, dtype: torch.dtype):
    """The padded table (:func:`_padded`) over ``planes`` stacked ``src``-row planes.

    Returns ``(idx, wts)``: ``(T, planes·D)`` int64 row indices into the ``(planes·src, L)``
    view and ``(T, planes·D, 1)`` weights (the same weight for every plane).
    """
    idx, wts = _padded(table, device_type, device_index, dtype)
    T, D = idx.shape
    base = torch.arange(planes, device=idx.device)[None, :, None] * src
    fidx = (base + idx[:, None, :]).reshape(T, planes * D)
    fw = wts[:, None, :].expand(T, planes, D).reshape(T, planes * D, 1).contiguous()
    return fidx, fw


def _rows_pass(x2: torch.Tensor, table, planes: int, name: str) -> torch.Tensor:
    """``(planes·S, L)`` rows -> ``(planes·D, L)``: every output row the terms of ``table`` in order.

    ``out = ((w0·s0) + w1·s1) + ...`` (padded terms of weight 0 at the end add exactly 0), as
    :func:`_apply`'s exact row pass, through whole-row gathers of the 2-D view (plain row
    copies) into scratch buffers.
    """
    S = x2.shape[0] // planes
    idx, wts = _flat_rows(table, planes, S, x2.device.type, x2.device.index, x2.dtype)
    N, L = idx.shape[1], x2.shape[1]
    acc = torch.index_select(x2, 0, idx[0], out=_scratch(name, (N, L), x2)).mul_(wts[0])
    if idx.shape[0] > 1:
        tmp = _scratch("tmp", (N, L), x2)
        for t in range(1, idx.shape[0]):
            acc += torch.index_select(x2, 0, idx[t], out=tmp).mul_(wts[t])
    return acc


def _separable_rows(x: torch.Tensor, rows_table, cols_table, out: torch.Tensor | None) -> torch.Tensor:
    """The exact separable pass (no autograd; both axes resampled) as two row passes.

    Rows of the ``(B·C·H, W)`` view, then one transpose and the columns as rows of the
    ``(B·C·W, h)`` view, then one transposed copy into ``out`` (e.g. a canvas slot): per
    output sample the same products and sums, in the same order, as :func:`_apply`'s exact
    passes.
    """
    B, C, H, W = x.shape
    P, h, w = B * C, len(rows_table), len(cols_table)
    y = _rows_pass(x.reshape(P * H, W), rows_table, P, "rows")  # (P·h, W)
    yt = _scratch("yt", (P, W, h), x).copy_(y.view(P, h, W).transpose(1, 2))
    z = _rows_pass(yt.view(P * W, h), cols_table, P, "cols")  # (P·w, h)
    if out is None:
        out = x.new_empty(B, C, h, w)
    return out.copy_(z.view(B, C, w, h).transpose(-1, -2))


def check_scale(image: torch.Tensor, name: str, scale: object) -> float:
    """Check a resize factor ``0 < scale <= 1`` that leaves a nonempty image; return it as float."""
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (0 < float(scale) <= 1):
        raise ValueError(f"scale: expected a number with 0 < scale <= 1, got {scale!r}")
    h, w = resize_size(image.shape[-2], image.shape[-1], float(scale))
    if h < 1 or w < 1:
        raise ValueError(
            f"{name}: resizing {image.shape[-2]} x {image.shape[-1]} by {scale} gives an empty image ({h} x {w})"
        )
    return float(scale)


def _is_exact(x: torch.Tensor, exact: bool | None) -> bool:
    return x.dtype == torch.float64 if exact is None else bool(exact)


def _resize(x: torch.Tensor, scale: float, exact: bool | None = None, out: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`resize` without checks; ``out``: optional destination (no autograd), e.g. a canvas view."""
    H, W = x.shape[-2:]
    h, w = resize_size(H, W, scale)
    return _separable(x, resize_table(H, h), resize_table(W, w), _is_exact(x, exact), out)


def _reduce_axis(x: torch.Tensor, dim: int, out: torch.Tensor | None = None, scratch: str | None = None) -> torch.Tensor:
    """The 5-tap pass along ``dim`` with strided slices, each sum in the reference's order.

    The same numbers as :func:`reduce_table` term by term (no gather: the taps are regular).
    ``out``: optional destination of the result's shape (no autograd); ``scratch``: without
    ``out``, the result goes to this thread's scratch buffer of that name (for intermediates).
    The two end outputs (d = 0 and D − 1, the same 3-tap weights mirrored) are one strided
    pair per term.
    """
    if _needs_graph(x):
        assert out is None
        return _reduce_axis_graph(x, dim)
    S = x.shape[dim]
    D = _cround(S / 2)
    if dim == -1:
        s = lambda a, b, st=1: x[..., a:b:st]  # noqa: E731
        o = lambda a, b, st=1: out[..., a:b:st]  # noqa: E731
    else:
        s = lambda a, b, st=1: x[..., a:b:st, :]  # noqa: E731
        o = lambda a, b, st=1: out[..., a:b:st, :]  # noqa: E731
    shape = list(x.shape)
    shape[dim] = D
    if out is None:
        out = x.new_empty(shape) if scratch is None else _scratch(scratch, tuple(shape), x)

    def taps(dst: torch.Tensor, terms) -> None:
        """``dst = ((t0 + t1) + t2) + ...`` with ``t = w·slice``, in the listed order."""
        (a, b, st), w = terms[0]
        torch.mul(s(a, b, st), w, out=dst)
        tmp = _scratch("taps", tuple(dst.shape), x)
        for (a, b, st), w in terms[1:]:
            dst += torch.mul(s(a, b, st), w, out=tmp)

    c = 2 * (D - 1)
    if D > 3:  # outputs 0 and D-1: sources (0, c), (1, c-1), (2, c-2) as pairs with steps c, c-2, c-4
        taps(o(0, D, D - 1), [((0, c + 1, c), 0.6875), ((1, c, c - 2), 0.25), ((2, c - 1, c - 4), 0.0625)])
    else:
        taps(o(0, 1), [((0, 1, 1), 0.6875), ((1, 2, 1), 0.25), ((2, 3, 1), 0.0625)])
        taps(o(D - 1, D), [((c, c + 1, 1), 0.6875), ((c - 1, c, 1), 0.25), ((c - 2, c - 1, 1), 0.0625)])
    # Middle outputs d = 1 .. D-3 (centre c = 2d) with the 5-tap sum from c − 2; when
    # 2D <= S, output D-2 is the same 5-tap sum in the same order, so it joins them.
    m = D - 2 if 2 * D <= S else D - 3
    if m > 0:
        e = 2 * m + 1
        taps(o(1, 1 + m), [((0, e - 2, 2), 0.0625), ((1, e - 1, 2), 0.25), ((2, e, 2), 0.375),
                           ((3, e + 1, 2), 0.25), ((4, e + 2, 2), 0.0625)])
    c = 2 * (D - 2)
    if 2 * D > S:  # output D-2: the one-sided 4-tap sum
        taps(o(D - 2, D - 1), [((c + 1, c + 2, 1), 0.3125), ((c, c + 1, 1), 0.375), ((c - 1, c, 1), 0.25),
                               ((c - 2, c - 1, 1), 0.0625)])
    return out


def _reduce_axis_graph(x: torch.Tensor, dim: int) -> torch.Tensor:
    """As :func:`_reduce_axis` (same numbers), out of plain differentiable ops (for autograd)."""
    S = x.shape[dim]
    D = _cround(S / 2)
    if dim == -1:
        s = lambda a, b, st=1: x[..., a:b:st]  # noqa: E731
    else:
        s = lambda a, b, st=1: x[..., a:b:st, :]  # noqa: E731
    parts = [s(0, 1) * 0.6875 + s(1, 2) * 0.25 + s(2, 3) * 0.0625]
    m = D - 3  # middle outputs d = 1 .. D-3, centre c = 2d
    if m > 0:
        e = 2 * m + 1
        parts.append(s(0, e - 2, 2) * 0.0625 + s(1, e - 1, 2) * 0.25 + s(2, e, 2) * 0.375
                     + s(3, e + 1, 2) * 0.25 + s(4, e + 2, 2) * 0.0625)
    c = 2 * (D - 2)
    if 2 * D <= S:
        parts.append(s(c - 2, c - 1) * 0.0625 + s(c - 1, c) * 0.25 + s(c, c + 1) * 0.375
                     + s(c + 1, c + 2) * 0.25 + s(c + 2, c + 3) * 0.0625)
    else:
        parts.append(s(c + 1, c + 2) * 0.3125 + s(c, c + 1) * 0.375 + s(c - 1, c) * 0.25 + s(c - 2, c - 1) * 0.0625)
    c = 2 * (D - 1)
    parts.append(s(c, c + 1) * 0.6875 + s(c - 1, c) * 0.25 + s(c - 2, c - 1) * 0.0625)
    return torch.cat(parts, dim=dim)


def _reduce(x: torch.Tensor, exact: bool | None = None, out: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`reduce` without checks (rows first; strided slices, exact in every dtype's order);
    ``out``: optional destination (no autograd), e.g. a canvas view."""
    if not _needs_graph(x):
        H, W = x.shape[-2:]
        res = _native_separable(x, _native_terms("reduce", H), _native_terms("reduce", W), out)  # same terms, same order
        if res is not None:
            return res
    rows = _reduce_axis(x, -2, scratch=None if _needs_graph(x) else "reduced_rows")
    return _reduce_axis(rows, -1, out)


def resize(image: torch.Tensor, scale: float, *, exact: bool | None = None) -> torch.Tensor:
    """Area-averaging downscale by ``scale`` (the reference's ``resize``; pyramid levels of eq. 2).

    Args:
        image: ``(B, C, H, W)`` floating, any units.
        scale: ``0 < scale <= 1`` (area averaging is only defined for shrinking).
        exact: add the terms in the reference's order (bit-exact in float64); default:
            ``True`` for float64, ``False`` (one matmul per pass) otherwise.

    Returns:
        ``(B, C, C-round(H·s), C-round(W·s))``, same dtype. The pass from ``S`` to ``D``
        samples uses the rounded sizes (``D/S``), not ``scale``: output sample ``d``
        averages the source interval ``[d·S/D, (d+1)·S/D)`` (0-based pixel edges).

    Example:
        >>> tuple(resize(torch.rand(1, 3, 224, 172, dtype=torch.float64), 0.87).shape)
        (1, 3, 195, 150)
    """
    check_image(image, "image")
    scale = check_scale(image, "image", scale)
    out = _resize(image, scale, exact)
    return out.clone() if out is image else out  # never alias the input


def reduce(image: torch.Tensor, *, exact: bool | None = None) -> torch.Tensor:
    """Halve an image with the 5-tap ``[1 4 6 4 1]/16`` filter (the reference's ``reduce``).

    Args:
        image: ``(B, C, H, W)`` floating, ``H, W >= 5``.
        exact: accepted for symmetry with :func:`resize`; reduce always adds its taps in
            the reference's order (strided slices, as fast as a matrix product).

    Returns:
        ``(B, C, C-round(H/2), C-round(W/2))``, same dtype; output sample ``d`` is centred on
        source sample ``2d``, with the reference's one-sided edge weights (see
        :func:`reduce_table`).
    """
    check_image(image, "image")
    check_image_size(image, "image", 5, 5, "reduce's edge formulas need at least 5 samples per axis")
    return _reduce(image, exact)


class Resize(torch.nn.Module):
    """``nn.Module`` twin of :func:`resize` with a fixed scale."""

    def __init__(self, scale: float) -> None:
        super().__init__()
        self.scale = float(scale)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return resize(image, self.scale)


class Reduce(torch.nn.Module):
    """``nn.Module`` twin of :func:`reduce`."""

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return reduce(image)
