"""Message passing's inner loops as a small C kernel for CPU tensors.

Message passing spends most of its time in the windowed 1-D passes of the distance
transform (eq. 4; ``distance_transform._dt1d_window``), the rest in the arg-max searches of
backtracking (``packed_argmax_at``) and the best child type (``kernels.best_child``). As
tensor code each window pass pads its maps, searches one window shared by all maps of a
call (wide enough for every map's rest offset) and copies the result into the canvas, level
group by level group, two passes over memory per candidate. The C kernel (``window_dt.c``,
its body ``window_dt_impl.h`` for float and double) does the same arithmetic with each
map's own window, the level bounds as loop bounds, both passes of a map while it is in the
cache, and the exactness certificate and exhaustive fallback inside; every candidate is
computed with the tensor code's float operations, so the values and arg-max are the tensor
code's bit for bit (tests/inference/test_native.py).

It is compiled once per machine with the system C compiler (``$CC``, else ``cc``; about a
second) into ``$DPM4D_CACHE`` (default ``~/.cache/dpm4d_torch``; atomic: a temporary file,
then a rename), loaded with ctypes and called on the tensors' data pointers, the work split
over :func:`num_threads` threads (ctypes releases the GIL): ``torch.get_num_threads()``
unless :func:`set_num_threads` or ``DPM4D_KERNEL_THREADS`` says otherwise (on the 2-core
machine the kernel gains from a second thread where torch's own operations, under OpenMP,
do not: run torch with 1 thread and the kernel with 2). ``DPM4D_NATIVE=0`` (or
:func:`use_native` ``(False)``) turns it off; where no compiler works a warning says so
once and the tensor code runs; so do CUDA tensors, and inputs holding NaN (the kernel's
maximum would drop a NaN that ``torch.maximum`` propagates).
"""

from __future__ import annotations

import ctypes
import functools
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

from dpm4d_torch import _c_kernels

__all__ = ["native_enabled", "use_native", "num_threads", "set_num_threads", "distance_transform_passes", "argmax_at",
           "best_child", "library_path"]

# the C file, then the header it includes (both key the cached library)
_SOURCES = _c_kernels.sources("window_dt")

_state: dict = {"enabled": None, "lib": None, "failed": False, "pool": None, "pool_size": 0, "threads": None}


def set_num_threads(threads: int | None) -> None:
    """Threads the kernel splits its work over (``None``: back to ``DPM4D_KERNEL_THREADS``,
    else ``torch.get_num_threads()``). Raises ``ValueError`` naming ``threads`` unless it is a
    positive integer or ``None``."""
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads: expected a positive integer or None, got {threads!r}")
    _state["threads"] = threads


def num_threads() -> int:
    """Threads the kernel splits its work over: :func:`set_num_threads`'s, else the
    ``DPM4D_KERNEL_THREADS`` environment variable's, else ``torch.get_num_threads()``."""
    if _state["threads"] is not None:
        return int(_state["threads"])
    env = os.environ.get("DPM4D_KERNEL_THREADS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"DPM4D_KERNEL_THREADS: expected a positive integer, got {env!r}")
        return n
    return torch.get_num_threads()


def use_native(enabled: bool | None) -> None:
    """Switch the C kernel on or off for this process (``None``: back to ``DPM4D_NATIVE``,
    on unless it is ``0``)."""
    _state["enabled"] = None if enabled is None else bool(enabled)


def native_enabled() -> bool:
    """Whether the window passes try the C kernel (and it has not failed to build)."""
    return _c_kernels.enabled(_state)


def library_path() -> Path:
    """Where the compiled kernel for this source, compiler, flags and CPU lives."""
    return _c_kernels.library_path("window_dt", _SOURCES)


def _declare(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for suf in ("f32", "f64"):
        fn = getattr(lib, f"dt_passes_{suf}")
        real = ctypes.c_float if suf == "f32" else ctypes.c_double
        fn.argtypes = [ptr, ptr, i64, i64, i64, i64, i64, ptr, ptr, ptr, ptr, ptr, ptr, ptr, i64, ptr, ptr, ptr, ptr, i64,
                       real, ptr, ptr, ptr, ptr]
        fn.restype = ctypes.c_int
        fa = getattr(lib, f"dt_argmax_at_{suf}")
        fa.argtypes = [ptr, i64, i64, ptr, ptr, ptr, ptr, i64, i64, ptr, ptr, ptr, ptr, ptr, i64, i64, ctypes.c_int,
                       ptr, ptr, real, ptr, ptr]
        fa.restype = ctypes.c_int
        fb = getattr(lib, f"best_child_{suf}")
        fb.argtypes = [ptr, i64, i64, ptr, ptr, ptr, i64, i64, i64, i64, ptr, ptr, ptr]
        fb.restype = ctypes.c_int


def _lib() -> ctypes.CDLL | None:
    return _c_kernels.load(_state, "window_dt", _SOURCES, _declare, "window kernel")


def usable(t: torch.Tensor) -> bool:
    """Whether the kernel can take this tensor (enabled, built, CPU float32/float64)."""
    return (native_enabled() and t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64)
            and _lib() is not None)


def _run_split(fn, n: int, args_before, args_after) -> int:
    """Call ``fn(*args_before, n0, n1, *args_after)`` over ``[0, n)`` split across
    :func:`num_threads` threads; returns the largest status code."""
    threads = max(1, min(num_threads(), n))
    if threads == 1:
        return _check(fn(*args_before, 0, n, *args_after))
    if _state["pool"] is None or _state["pool_size"] != threads or _state.get("pool_pid") != os.getpid():
        # (a forked child inherits the pool object but not its threads: a new pool there)
        if _state["pool"] is not None and _state.get("pool_pid") == os.getpid():
            _state["pool"].shutdown(wait=True)
        _state["pool"] = ThreadPoolExecutor(max_workers=threads - 1, thread_name_prefix="dpm4d-dt")
        _state["pool_size"] = threads
        _state["pool_pid"] = os.getpid()
    bounds = [n * i // threads for i in range(threads + 1)]
    spans = [(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]
    # the calling thread takes the first span itself (one hand-off fewer per call)
    futs = [_state["pool"].submit(fn, *args_before, lo, hi, *args_after) for lo, hi in spans[1:]]
    codes = [fn(*args_before, spans[0][0], spans[0][1], *args_after)] + [f.result() for f in futs]
    return max(_check(c) for c in codes)  # (every span has finished before an error is raised)


def _check(rc: int) -> int:
    if rc == 1:
        raise MemoryError("dpm4d_torch native window kernel: out of memory for its line buffers")
    return rc


def _geometry(canvas) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return _geometry_of(canvas.row0, canvas.heights, canvas.widths)


@functools.lru_cache(maxsize=64)
def _geometry_of(row0, heights, widths) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    # (read only by the kernel: shared between calls)
    return tuple(torch.tensor(v, dtype=torch.int64) for v in (row0, heights, widths))


def _springs(a, b, off, dc, dtype):
    return (a.to(dtype).contiguous(), b.to(dtype).contiguous(), off.to(torch.int64).contiguous(),
            dc.to(torch.int64).contiguous())


def distance_transform_passes(score: torch.Tensor, source: torch.Tensor | None, canvas, springs_x, springs_y,
                              radii: tuple[int, int]):
    """Both exact passes of the packed distance transform, map by map (the x pass of a map
    stays in the thread's cache for its y pass).

    Args:
        score: ``(M, R, C)`` packed maps (float32/float64, CPU; cells outside the levels ignored).
        source: ``(N,)`` int64 map of each transform, or ``None`` (``N = M``, the identity).
        canvas: the :class:`~dpm4d_torch.inference.distance_transform.PackedCanvas`.
        springs_x, springs_y: per pass ``(a, b, off, dc)``, each ``(N,)``: the spring
            ``a d² + b d``, the int64 offset (output ``c`` with candidate ``x`` has
            ``d = c + off - x``) and the int64 rounded rest offset (the window is ``d`` in
            ``[dc - r, dc + r]``).
        radii: ``(rx, ry)`` window half-widths; outputs the certificate cannot vouch for are
            searched over their whole line.

    Returns:
        ``(values (N, R, C), col_max (N, L, C), fallbacks_x, fallbacks_y)``: -inf outside the
        levels; per level the maxima of the x pass's columns (-inf beyond the level's width);
        the numbers of outputs searched exhaustively. ``None`` when a level line of ``score``
        holds a NaN (the kernel's maximum would drop it: the caller runs the tensor code).
    """
    lib = _lib()
    score = score.contiguous()
    n = score.shape[0] if source is None else int(source.numel())
    r, c = score.shape[1:]
    dt = score.dtype
    nl = canvas.num_levels
    out = torch.empty((n, r, c), dtype=dt)
    cmax = torch.empty((n, nl, c), dtype=dt)
    nfx = torch.zeros(n, dtype=torch.int64)
    nfy = torch.zeros(n, dtype=torch.int64)
    if n == 0:
        return out, cmax, 0, 0
    row0, hs, ws = _geometry(canvas)
    src = None if source is None else source.to(torch.int64).contiguous()
    ax, bx, ox, dx = _springs(*springs_x, dt)
    ay, by, oy, dy = _springs(*springs_y, dt)
    fn = lib.dt_passes_f32 if dt == torch.float32 else lib.dt_passes_f64
    rc = _run_split(fn, n, (score.data_ptr(), None if src is None else src.data_ptr()),
                    (r, c, nl, row0.data_ptr(), hs.data_ptr(), ws.data_ptr(),
                     ax.data_ptr(), bx.data_ptr(), ox.data_ptr(), dx.data_ptr(), int(radii[0]),
                     ay.data_ptr(), by.data_ptr(), oy.data_ptr(), dy.data_ptr(), int(radii[1]),
                     8 * torch.finfo(dt).eps, out.data_ptr(), cmax.data_ptr(), nfx.data_ptr(), nfy.data_ptr()))
    if rc == 2:
        return None
    return out, cmax, int(nfx.sum()), int(nfy.sum())


def argmax_at(score: torch.Tensor, maps: torch.Tensor, cells: torch.Tensor, springs: torch.Tensor,
              offsets: torch.Tensor, rest: torch.Tensor, canvas, radii: tuple[int, int] | None,
              col_max: torch.Tensor | None, row_max: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`~dpm4d_torch.inference.distance_transform.packed_argmax_at` in the kernel: value
    and arg-max (flat canvas cell; ties to the lowest row, then the lowest column) of the
    transform at single outputs.

    Args: as ``packed_argmax_at`` (``score (M, R, C)``, ``maps, cells (Q,)`` int64,
    ``springs (Q, 4)``, ``offsets (Q, 2)`` int64), and ``rest (Q, 2)`` int64 the rounded rest
    offsets of the x and y springs, ``radii`` ``(rx, ry)`` or ``None`` (exhaustive),
    ``col_max (Q,)`` or ``None``, ``row_max (M, R)`` or ``None`` (each visited row's maximum
    from the row itself: the same values, without a pass over every row of every map).
    """
    lib = _lib()
    score = score.contiguous()
    dt = score.dtype
    q = int(cells.numel())
    val = torch.empty(q, dtype=dt)
    arg = torch.empty(q, dtype=torch.int64)
    if q == 0:
        return val, arg
    row0, hs, ws = _geometry(canvas)
    rlev = canvas.row_level().contiguous()
    maps = maps.to(torch.int64).contiguous()
    cells = cells.to(torch.int64).contiguous()
    springs = springs.to(dt).contiguous()
    offsets = offsets.to(torch.int64).contiguous()
    rest = rest.to(torch.int64).contiguous()
    row_max = None if row_max is None else row_max.to(dt).contiguous()
    cm = None if col_max is None else col_max.to(dt).contiguous()
    rx, ry = radii if radii is not None else (0, 0)
    fn = lib.dt_argmax_at_f32 if dt == torch.float32 else lib.dt_argmax_at_f64
    _run_split(fn, q, (score.data_ptr(), score.shape[1], score.shape[2], rlev.data_ptr(), row0.data_ptr(),
                       hs.data_ptr(), ws.data_ptr()),
               (maps.data_ptr(), cells.data_ptr(), springs.data_ptr(), offsets.data_ptr(), rest.data_ptr(), rx, ry,
                int(radii is not None), None if cm is None else cm.data_ptr(), None if row_max is None else row_max.data_ptr(),
                8 * torch.finfo(dt).eps, val.data_ptr(), arg.data_ptr()))
    return val, arg


def best_child(vals: torch.Tensor, idx: torch.Tensor, bias: torch.Tensor, forb: torch.Tensor,
               type_dtype: torch.dtype | None = None):
    """:func:`dpm4d_torch.inference.kernels.best_child` in the kernel (same arguments, same
    results bit for bit); ``None`` when a value is NaN (the tensor code propagates it).
    ``type_dtype``: ``kbest``'s dtype, ``vals``' (default) or ``torch.uint8`` (written as
    bytes, no conversion pass)."""
    lib = _lib()
    vals = vals.contiguous()
    b, n, rc = vals.shape
    m, t = idx.shape
    dt = vals.dtype
    as_bytes = type_dtype == torch.uint8
    if type_dtype not in (None, dt, torch.uint8):
        raise ValueError(f"type_dtype: expected None, {dt} or torch.uint8, got {type_dtype}")
    msg = torch.empty((b, m, rc), dtype=dt)
    kbest = torch.empty((b, m, rc), dtype=torch.uint8 if as_bytes else dt)
    if b * m == 0:
        return msg, kbest
    idx = idx.to(torch.int64).contiguous()
    bias = bias.to(dt).contiguous()
    forb = forb.to(torch.uint8).contiguous()
    fn = lib.best_child_f32 if dt == torch.float32 else lib.best_child_f64
    rc_ = _run_split(fn, b * m, (vals.data_ptr(), n, rc, idx.data_ptr(), bias.data_ptr(), forb.data_ptr(), m, t),
                     (msg.data_ptr(), None if as_bytes else kbest.data_ptr(), kbest.data_ptr() if as_bytes else None))
    return None if rc_ == 2 else (msg, kbest)

