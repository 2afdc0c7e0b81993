"""The feature pyramid's hot loops as a small C kernel for CPU tensors.

The exact float64 resampling passes (``features/resample.py``) and the per-pixel part of
the HOG band kernel (``features/atlas.py``: gradients with the strict channel choice, or the
masked depth gradients; the orientation bin; the magnitude) spend most of their time
streaming temporaries through memory, one tensor op at a time. ``hog_native.c`` does the
same float operations in the same order in one pass over each row (no fast-math,
``-ffp-contract=off``: no fused multiply-add), so the results are the tensor code's bit for
bit; the bins come from the reference's literal orientation scan, which the tensor code's
fast bins equal (``atlas.orientation_bins``).

As ``dpm4d_torch.inference.native``: compiled once per machine with the system C compiler
(``$CC``, else ``cc``; about a second) into ``$DPM4D_CACHE`` (default
``~/.cache/dpm4d_torch``), loaded with ctypes and called on tensor data pointers, on the
calling thread (ctypes releases the GIL). ``DPM4D_NATIVE=0`` (or
:func:`use_native` ``(False)``) turns it off; where no compiler works a warning says so once
and the tensor code runs.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import torch

from dpm4d_torch import _c_kernels

__all__ = ["native_enabled", "use_native", "usable", "csr", "resample_separable", "band_rgb", "band_depth", "votes",
           "fill_holes", "normalise", "features", "library_path"]

_SOURCES = _c_kernels.sources("hog_native")

_state: dict = {"enabled": None, "lib": None, "failed": False}


def use_native(enabled: bool | None) -> None:
    """Switch the C kernel on or off for this process (``None``: back to ``DPM4D_NATIVE``,
    on unless it is ``0``)."""
    _state["enabled"] = None if enabled is None else bool(enabled)


def native_enabled() -> bool:
    """Whether the feature loops try the C kernel (and it has not failed to build)."""
    return _c_kernels.enabled(_state)


def library_path() -> Path:
    """Where the compiled kernel for this source, compiler, flags and CPU lives."""
    return _c_kernels.library_path("hog_native", _SOURCES)


def _declare(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    lib.rs_separable.argtypes = [ptr, i64, i64, i64, i64, ptr, i64, i64, i64, ptr, ptr, ptr, i64, ptr, ptr, ptr]
    lib.rs_separable.restype = ctypes.c_int
    lib.hog_band_rgb.argtypes = [ptr, i64, i64, i64, i64, i64, i64, i64, i64, ptr, ptr, ptr]
    lib.hog_band_rgb.restype = ctypes.c_int
    lib.hog_band_depth.argtypes = [ptr, i64, i64, i64, i64, ctypes.c_double, i64, i64, ptr, ptr, ptr]
    lib.hog_band_depth.restype = ctypes.c_int
    lib.fill_holes.argtypes = [ptr, ptr, i64, i64, i64, i64, i64]
    lib.fill_holes.restype = ctypes.c_int
    for suf in ("f32", "f64"):
        fn = getattr(lib, f"votes_{suf}")
        fn.argtypes = [ptr, ptr, i64, i64, ptr, ptr, ptr, i64, ptr]
        fn.restype = ctypes.c_int
        fn = getattr(lib, f"hog_energy_{suf}")
        fn.argtypes = [ptr, i64, i64, i64, i64, ptr]
        fn.restype = ctypes.c_int
        fn = getattr(lib, f"hog_normalise_{suf}")
        fn.argtypes = [ptr, ptr, i64, i64, i64, i64, ptr]
        fn.restype = ctypes.c_int
        fn = getattr(lib, f"hog_features_{suf}")
        fn.argtypes = [ptr, ptr, i64, i64, i64, i64, i64, ptr, ptr, i64, i64, i64]
        fn.restype = ctypes.c_int


def _lib() -> ctypes.CDLL | None:
    return _c_kernels.load(_state, "hog_native", _SOURCES, _declare, "feature kernel")


def usable(t: torch.Tensor) -> bool:
    """Whether the kernel can take this tensor (enabled, built, CPU float64, no autograd)."""
    return (native_enabled() and t.device.type == "cpu" and t.dtype == torch.float64
            and not (t.requires_grad and torch.is_grad_enabled()) and _lib() is not None)


def _check(rc: int) -> int:
    if rc == 1:
        raise MemoryError("dpm4d_torch native feature kernel: out of memory for its row buffers")
    return rc


def _run_split(fn, n: int, args_before, args_after) -> None:
    """``fn(*args_before, 0, n, *args_after)`` on the calling thread.

    (Splitting the rows over a thread pool beside torch's own OpenMP threads made the
    2-thread pyramids several times slower on the loaded 2-core machine, medians 420 vs 170 ms
    RGB, and no faster at best; the kernel is a few ms per pyramid.)
    """
    _check(fn(*args_before, 0, n, *args_after))


def csr(table) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(start (D+1,), idx (nnz,), w (nnz,))`` of a pass table (one tuple of ``(source, weight)`` terms per output)."""
    start = [0]
    idx, w = [], []
    for row in table:
        for s, wt in row:
            idx.append(s)
            w.append(wt)
        start.append(len(idx))
    return (torch.tensor(start, dtype=torch.int64), torch.tensor(idx, dtype=torch.int64),
            torch.tensor(w, dtype=torch.float64))


def _planes(x: torch.Tensor) -> int | None:
    """The uniform element stride between the ``B·C`` planes of ``(B, C, H, W)``, or None."""
    B, C = x.shape[:2]
    sB, sC = x.stride(0), x.stride(1)
    if C == 1:
        return sB
    if B == 1 or sB == C * sC:
        return sC
    return None


def resample_separable(x: torch.Tensor, out: torch.Tensor, rows_terms, cols_terms) -> bool:
    """The exact separable resampling of ``x`` ``(B, C, H, W)`` float64 into ``out`` ``(B, C, h, w)``:
    the rows pass, then the columns pass, a few output rows at a time (no intermediate image).
    ``*_terms``: :func:`csr` of each pass's terms of every output sample in order
    (``resample.resize_table`` padded as the tensor code pads it, or ``reduce_table``). Returns
    False (nothing done) where the layouts do not fit the kernel (rows must be contiguous,
    planes uniformly strided)."""
    if x.stride(-1) != 1 or out.stride(-1) != 1:
        return False
    ps, po = _planes(x), _planes(out)
    if ps is None or po is None:
        return False
    (rs, ri, rw), (cs, ci, cw) = rows_terms, cols_terms
    _check(_lib().rs_separable(x.data_ptr(), x.shape[0] * x.shape[1], ps, x.stride(-2), x.shape[-1], out.data_ptr(),
                               po, out.stride(-2), rs.numel() - 1, rs.data_ptr(), ri.data_ptr(), rw.data_ptr(),
                               cs.numel() - 1, cs.data_ptr(), ci.data_ptr(), cw.data_ptr()))
    return True


def _mag_ptrs(out: torch.Tensor) -> tuple[int | None, int | None]:
    assert out.is_contiguous() and out.dtype in (torch.float32, torch.float64)
    return (None, out.data_ptr()) if out.dtype == torch.float32 else (out.data_ptr(), None)


def band_rgb(canvas: torch.Tensor, bins: torch.Tensor, out: torch.Tensor) -> None:
    """Bins and magnitudes of every canvas-interior pixel of ``canvas`` ``(B, C, CH, CW)`` float64
    (rows contiguous): ``bins`` ``(B, CH − 2, CW − 2)`` uint8 and ``out`` (same shape): float32
    magnitudes, or float64 squared magnitudes (take ``torch.sqrt`` of them, as the tensor
    code: torch's float64 sqrt is not always the correctly rounded one); both contiguous
    (``hog._gradients_sq`` and ``atlas.orientation_bins`` of the canvas)."""
    B, C, CH, CW = canvas.shape
    assert canvas.stride(-1) == 1 and canvas.stride(-2) == CW and bins.is_contiguous() and bins.dtype == torch.uint8
    _run_split(_lib().hog_band_rgb, CH - 2, (canvas.data_ptr(), B, C, canvas.stride(0), canvas.stride(1), CH, CW),
               (bins.data_ptr(), *_mag_ptrs(out)))


def band_depth(filled: torch.Tensor, scale: float, bins: torch.Tensor, out: torch.Tensor) -> None:
    """:func:`band_rgb` for the masked depth gradients of ``scale · filled`` (``(B, 1, CH, CW)`` mm,
    0 = missing; ``depth._masked_gradients_sq``)."""
    B, _, CH, CW = filled.shape
    assert filled.stride(-1) == 1 and filled.stride(-2) == CW and bins.is_contiguous() and bins.dtype == torch.uint8
    _run_split(_lib().hog_band_depth, CH - 2, (filled.data_ptr(), B, filled.stride(0), CH, CW, float(scale)),
               (bins.data_ptr(), *_mag_ptrs(out)))


def votes(bins: torch.Tensor, mag: torch.Tensor, base: torch.Tensor, w: torch.Tensor, offs, ncell: int,
          hist: torch.Tensor) -> None:
    """The bilinear votes of ``atlas._votes_and_features`` into ``hist`` (zeroed by the caller).

    ``bins`` ``(B, N)`` uint8, ``mag`` ``(B, N)`` float32/float64, ``base`` ``(N,)`` int64 cells,
    ``w`` ``(4, N)`` corner weights in ``mag``'s dtype, ``offs`` the 4 corner offsets, ``hist``
    ``(≥ B·18·ncell + max(offs) + 1,)`` in ``mag``'s dtype; all contiguous. For corner k, batch
    row b, pixel p in order: ``hist[b·18·ncell + offs[k] + base[p] + ncell·bins[b, p]] +=
    mag[b, p]·w[k, p]`` (the product rounded first), as the tensor code's scatters.
    """
    for t in (bins, mag, base, w, hist):
        assert t.is_contiguous()
    assert mag.dtype == w.dtype == hist.dtype and bins.dtype == torch.uint8 and base.dtype == torch.int64
    B, N = bins.shape
    o = torch.tensor(list(offs), dtype=torch.int64)
    fn = _lib().votes_f32 if mag.dtype == torch.float32 else _lib().votes_f64
    _check(fn(bins.data_ptr(), mag.data_ptr(), B, N, base.data_ptr(), w.data_ptr(), o.data_ptr(), int(ncell),
              hist.data_ptr()))


def fill_holes(d: torch.Tensor, v: torch.Tensor, iterations: int, radius: int) -> None:
    """``depth._fill_holes``' rounds on ``d`` (depth · valid) and ``v`` (valid, 0/1), both
    ``(B, 1, H, W)`` float64 contiguous, in place (the same sums in the same order)."""
    assert d.is_contiguous() and v.is_contiguous() and d.dtype == v.dtype == torch.float64
    B, _, H, W = d.shape
    _check(_lib().fill_holes(d.data_ptr(), v.data_ptr(), B, H, W, int(iterations), int(radius)))


# Bytes in a vector of torch's CPU sum kernel per CPU capability: the lane count decides which
# columns its sums over a strided dim add in which order (see hog_native.c). The sum kernel is
# registered without an AVX512 build, so an AVX512 CPU runs its AVX2 code (measured: blocks of
# 32 float32 columns, not 64); other capabilities (ARM, POWER) are not known here.
_VECTOR_BYTES = {"DEFAULT": 32, "AVX2": 32, "AVX512": 32}


def _torch_lanes(dtype: torch.dtype) -> int | None:
    """Lanes of torch's CPU sum vectors of ``dtype`` for the running capability, or None where unknown."""
    nbytes = _VECTOR_BYTES.get(torch.backends.cpu.get_cpu_capability())
    return None if nbytes is None else nbytes // torch.empty((), dtype=dtype).element_size()


def _normalisers(hist: torch.Tensor, eps: float):
    """``(lanes, suffix, nrm)`` for the normalisation kernels, ``nrm = 1 / sqrt(blk + eps)``
    ``(B, hc − 1, wc − 1)`` (the kernel's block energies, torch's sqrt as the tensor code), or
    None where the kernel cannot reproduce torch's sums (an unknown capability, a single output
    cell, whose 18-row sum is a contiguous inner reduction in another order) or take ``hist``."""
    lanes = _torch_lanes(hist.dtype)
    B, _, hc, wc = hist.shape
    if (lanes is None or (hc - 2) * (wc - 2) < 2 or not native_enabled() or hist.device.type != "cpu"
            or hist.dtype not in (torch.float32, torch.float64) or not hist.is_contiguous() or _lib() is None
            or (hist.requires_grad and torch.is_grad_enabled())):
        return None
    suf = "f32" if hist.dtype == torch.float32 else "f64"
    blk = torch.empty(B, hc - 1, wc - 1, dtype=hist.dtype)
    _check(getattr(_lib(), f"hog_energy_{suf}")(hist.data_ptr(), B, hc, wc, lanes, blk.data_ptr()))
    return lanes, suf, 1.0 / torch.sqrt(blk + eps)  # as the tensor code


def normalise(hist: torch.Tensor, out: torch.Tensor, eps: float) -> bool:
    """``atlas.normalise`` of ``hist`` ``(B, 18, hc, wc)`` into ``out`` ``(B, 32, hc − 2, wc − 2)``,
    both contiguous float32/float64 CPU tensors of one dtype, bit for bit.

    The C kernel sums over orientations in the order of torch's sum for this CPU capability
    (with several threads torch splits the columns at 128-byte boundaries, whole blocks of 4
    vectors, which keeps every column's order), and takes the block normalisers from torch
    (see :func:`_normalisers`). Returns False (nothing done) where the kernel cannot reproduce
    torch's order or cannot take the tensors.
    """
    if out.dtype != hist.dtype or not out.is_contiguous():
        return False
    prep = _normalisers(hist, eps)
    if prep is None:
        return False
    lanes, suf, nrm = prep
    B, _, hc, wc = hist.shape
    _check(getattr(_lib(), f"hog_normalise_{suf}")(hist.data_ptr(), nrm.data_ptr(), B, hc, wc, lanes, out.data_ptr()))
    return True


def features(hist: torch.Tensor, eps: float, crops, groups: int, pad: tuple[int, int]) -> list[torch.Tensor] | None:
    """:func:`normalise`'s features of some crops of the output canvas, each straight into its
    own padded map (``atlas._features``: no output canvas, no copies), or None (as
    :func:`normalise`).

    Args:
        hist: ``(B, 18, hc, wc)`` contiguous float32/float64.
        crops: per level ``(cy, cx, h, w)``: output cells ``cy .. cy + h − 1``, ``cx .. cx + w − 1``.
        groups: image ``b = g·(B / groups) + i`` goes to batch row ``i``, channels ``32 g .. 32 g + 31``.
        pad: ``(py, px)`` cells around each map: zeros, the truncation channels (31 of each
            group) 1.

    Returns:
        One contiguous ``(B / groups, 32·groups, h + 2 py, w + 2 px)`` tensor per crop.
    """
    prep = _normalisers(hist, eps)
    if prep is None:
        return None
    lanes, suf, nrm = prep
    B, _, hc, wc = hist.shape
    py, px = pad
    outs = [torch.empty(B // groups, 32 * groups, h + 2 * py, w + 2 * px, dtype=hist.dtype) for _, _, h, w in crops]
    geom = torch.tensor([v for c in crops for v in c], dtype=torch.int64)
    ptrs = (ctypes.c_void_p * len(outs))(*[o.data_ptr() for o in outs])
    _check(getattr(_lib(), f"hog_features_{suf}")(hist.data_ptr(), nrm.data_ptr(), B, hc, wc, lanes, len(outs),
                                                   geom.data_ptr(), ptrs, groups, py, px))
    return outs
