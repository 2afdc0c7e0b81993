"""Inner loops of message passing, eager or fused by ``torch.compile``: the window maximum
of the distance transform's values pass, and the best child type of every message.

For maps ``n`` and output positions ``c`` of a line the window search is

    out[n, c] = max_j  shifted[n, c + j] - pen[n, j]        j = 0 .. K-1

(:func:`dpm4d_torch.inference.distance_transform._dt1d_window` aligns each map's window in
``shifted``). Eager PyTorch runs it as K subtractions and K-1 maxima over whole tensors, two
passes over memory per candidate. ``torch.compile`` (inductor: single-threaded C++ on CPU, Triton on
CUDA) fuses the loop into one kernel that reads each candidate once: the same operations in
the same order (a subtraction, then maxima), so the same values bit for bit, about ten
times faster on the project's 2-core CPU.

Switch: ``DPM4D_COMPILE=1`` in the environment (or :func:`use_compiled` ``(True)``)
compiles on first use; the default is the eager loop, because compiling costs 10-35 s per
process on the project's 2-core machine, more than a few images gain: worth it for long
runs (training, evaluating many frames, the benchmarks, which report it). Where compiling
fails (no C++ compiler, an unsupported device) a warning says so once and the eager loop
is used from then on.
"""

from __future__ import annotations

import os
import warnings

import torch

from dpm4d_torch.inference import native

__all__ = ["window_max", "window_size", "best_child", "use_compiled", "compiled_enabled", "warm_up"]

_BLOCK_ELEMS = 1 << 22  # outputs per block of maps in the eager loop (bounds its temporaries)

_state: dict = {"enabled": None, "fns": {}, "checked": set()}


def _eager(shifted: torch.Tensor, pen: torch.Tensor, size: int, axis: int, index=None) -> torch.Tensor:
    n = shifted.shape[0] if index is None else int(index.numel())
    shape = (n, size, shifted.shape[2]) if axis == 1 else (n, shifted.shape[1], size)
    vals = shifted.new_empty(shape)
    per_map = max(1, shape[1] * shape[2])
    step = max(1, min(n, _BLOCK_ELEMS // per_map))
    tmp = shifted.new_empty((min(n, step),) + shape[1:])
    for i0 in range(0, n, step):
        i1 = min(n, i0 + step)
        sh = shifted[i0:i1] if index is None else shifted.index_select(0, index[i0:i1])
        v, t, p = vals[i0:i1], tmp[: i1 - i0], pen[i0:i1]
        for j in range(pen.shape[1]):
            cand = sh.narrow(axis, j, size)  # candidate j of every output: the line shifted by j
            pj = p[:, j, None, None]
            if j == 0:
                torch.sub(cand, pj, out=v)
            else:
                torch.sub(cand, pj, out=t)
                torch.maximum(v, t, out=v)
    return vals


def _fused_cols_indexed(shifted: torch.Tensor, pen: torch.Tensor, size: int, index: torch.Tensor) -> torch.Tensor:
    return _fused_cols(shifted[index], pen, size)


def _fused_rows(shifted: torch.Tensor, pen: torch.Tensor, size: int) -> torch.Tensor:
    out = shifted[:, 0:size, :] - pen[:, 0, None, None]
    for j in range(1, pen.shape[1]):
        out = torch.maximum(out, shifted[:, j : j + size, :] - pen[:, j, None, None])
    return out


def _fused_cols(shifted: torch.Tensor, pen: torch.Tensor, size: int) -> torch.Tensor:
    out = shifted[:, :, 0:size] - pen[:, 0, None, None]
    for j in range(1, pen.shape[1]):
        out = torch.maximum(out, shifted[:, :, j : j + size] - pen[:, j, None, None])
    return out


def _best_child_eager(vals, idx, bias, forb):
    msg = kbest = better = None
    for k in range(idx.shape[1]):
        fk = forb[:, k]
        cand = vals.index_select(1, idx[:, k])  # (B, M, RC)
        cand.add_(bias[:, k, None])
        if bool(fk.any()):  # a forbidden pair scores -1e10 (its bias is not added)
            cand.index_fill_(1, fk.nonzero(as_tuple=True)[0], -1e10)
        if msg is None:
            msg = cand
            kbest = torch.zeros_like(cand)
            better = torch.empty_like(cand)
        else:
            # k·[cand > msg] maxima in the score dtype: float compares and maxima are the cheap kernels
            torch.gt(cand, msg, out=better)
            better.mul_(k)
            torch.maximum(kbest, better, out=kbest)
            torch.maximum(msg, cand, out=msg)
    return msg, kbest


def _best_child_fused(vals, idx, bias, forb):
    msg = torch.where(forb[:, 0, None], -1e10, vals[:, idx[:, 0]] + bias[:, 0, None])
    kbest = torch.zeros_like(msg)
    for k in range(1, idx.shape[1]):
        cand = torch.where(forb[:, k, None], -1e10, vals[:, idx[:, k]] + bias[:, k, None])
        kbest = torch.where(cand > msg, float(k), kbest)
        msg = torch.maximum(msg, cand)
    return msg, kbest


def best_child(vals: torch.Tensor, idx: torch.Tensor, bias: torch.Tensor, forb: torch.Tensor,
               type_dtype: torch.dtype | None = None):
    """Messages of equation 4: the best child type of every (parent type, cell).

    ``msg[b, m, x] = max_k vals[b, idx[m, k], x] + bias[m, k]`` (``-1e10`` where ``forb[m, k]``,
    a forbidden pair: no bias added), and the arg-max ``k``, the lowest among ties.

    Args:
        vals: ``(B, N, RC)`` distance-transform values of the N triples.
        idx: ``(M, T)`` int64 triple of each (kid, parent type) row ``m`` and child type.
        bias: ``(M, T)`` pair biases (any value where forbidden), ``vals``' dtype.
        forb: ``(M, T)`` bool forbidden pairs.
        type_dtype: ``kbest``'s dtype: ``None`` (``vals``' dtype) or ``torch.uint8``.

    Returns:
        ``(msg, kbest)``, both ``(B, M, RC)``: ``msg`` in ``vals``' dtype, ``kbest``
        integer-valued in ``type_dtype``.
    """
    if native.usable(vals):
        res = native.best_child(vals, idx, bias, forb, type_dtype=type_dtype)
        if res is not None:
            return res
    res = None
    if compiled_enabled():
        try:
            res = _run("best_child", vals, idx, bias, forb)
        except Exception as e:
            _give_up(e)
    msg, kbest = res if res is not None else _best_child_eager(vals, idx, bias, forb)
    return msg, kbest if type_dtype is None else kbest.to(type_dtype)


def _give_up(e: Exception) -> None:
    warnings.warn(f"dpm4d_torch: torch.compile of a message-passing kernel failed ({type(e).__name__}: "
                  f"{str(e).splitlines()[0] if str(e) else ''}); using the eager loops (DPM4D_COMPILE=0 "
                  f"skips the attempt)", RuntimeWarning, stacklevel=3)
    _state["enabled"] = False


def use_compiled(enabled: bool | None) -> None:
    """Switch the compiled kernel on or off for this process (``None``: back to the
    ``DPM4D_COMPILE`` environment variable, off unless it is ``1``)."""
    _state["enabled"] = None if enabled is None else bool(enabled)


def compiled_enabled() -> bool:
    """Whether :func:`window_max` tries the compiled kernel."""
    if _state["enabled"] is not None:
        return _state["enabled"]
    return os.environ.get("DPM4D_COMPILE", "0").strip().lower() in ("1", "true", "yes", "on")


_FUSED = {1: _fused_rows, 2: _fused_cols, "2i": _fused_cols_indexed, "best_child": _best_child_fused}


# Variants one kernel may need in a process: dtypes x window lengths x dynamo's size-1
# specialisations (a level one cell high, a batch of one). Dynamo's default of 8 is hit in
# long runs (training), where fullgraph=True makes it a hard failure.
_RECOMPILE_LIMIT = 64


def _run(key, *args):
    with torch.no_grad(), torch._dynamo.config.patch(recompile_limit=_RECOMPILE_LIMIT):
        variant = (key, args[0].dtype, args[0].device.type, args[1].shape[1])
        if variant not in _state["checked"]:
            _check_variant(key, *args)
            _state["checked"].add(variant)
        return _compiled(key)(*args)


class CompiledMismatch(RuntimeError):
    """The compiled kernel gave other values than the eager loop on this machine."""


def _probes(key, shifted, pen, *rest):
    """Probe inputs for a compiled variant: the call's own dtype, device and window length,
    line lengths with and without a vector tail (seen wrong: inductor's code under
    ``ATEN_CPU_CAPABILITY=avx2`` on an AVX512 CPU gave zeros past the first vector)."""
    dt, dev = shifted.dtype, shifted.device
    g = torch.Generator().manual_seed(0)
    if key == "best_child":
        idx, bias, forb = pen, rest[0], rest[1]
        m, t = idx.shape
        nt = int(idx.max()) + 1 if idx.numel() else 1
        for rc in (1, 7, 37, 70):
            vals = torch.randn(2, nt, rc, generator=g, dtype=torch.float64).to(dt).to(dev)
            b = torch.randn(m, t, generator=g, dtype=torch.float64).to(dt).to(dev)
            yield vals, idx, b, forb
        return
    k = pen.shape[1]
    for n, h, w in ((3, 7, 37), (2, 13, 70), (1, 1, 1)):
        shape = (n, h + k - 1, w) if key == 1 else (n, h, w + k - 1)
        sh = (torch.randn(shape, generator=g, dtype=torch.float64) * 3).to(dt).to(dev)
        sh[0, ..., :2] = float("-inf")
        p = (torch.rand(n, k, generator=g, dtype=torch.float64) - 0.2).to(dt).to(dev)
        size = h if key == 1 else w
        if key == "2i":
            yield sh, p.repeat(2, 1), size, torch.arange(n, device=dev).flip(0).repeat(2)
        else:
            yield sh, p, size


def _eager_of(key, *args):
    if key == "best_child":
        return _best_child_eager(*args)
    if key == "2i":
        sh, p, size, index = args
        return _eager(sh, p, size, 2, index)
    return _eager(*args, key)


def _check_variant(key, *args) -> None:
    """Compare a compiled variant with the eager loop, bit for bit, on probes and on the
    call's own inputs, once per process and variant; a difference raises
    :class:`CompiledMismatch` (the caller then gives compiling up for the process)."""
    fn = _compiled(key)
    for probe in (*_probes(key, *args), args):
        got, ref = fn(*probe), _eager_of(key, *probe)
        got, ref = (got, ref) if isinstance(got, tuple) else ((got,), (ref,))
        if not all(torch.equal(a, b) for a, b in zip(got, ref)):
            raise CompiledMismatch(f"the compiled {key!r} kernel differs from the eager loop on this machine "
                                   f"({args[0].dtype}, {args[0].device.type}, "
                                   f"CPU capability {torch.backends.cpu.get_cpu_capability()})")


# One thread in the generated C++: with OpenMP threads (OMP_NUM_THREADS > 1) inductor's code for
# these kernels corrupted the heap ("malloc(): unaligned tcache chunk", then an abort) on the
# project's torch build; the kernel is memory-bound, and training runs one thread a process.
_INDUCTOR_OPTIONS = {"cpp.threads": 1}


def _compiled(key):
    fn = _state["fns"].get(key)
    if fn is None:
        fn = torch.compile(_FUSED[key], dynamic=True, fullgraph=True, options=_INDUCTOR_OPTIONS)
        _state["fns"][key] = fn
    return fn


_SIZE_STEP = 32  # compiled windows come in multiples of this many candidates


def window_size(k: int) -> int:
    """The window length to use for ``k`` candidates: ``k`` for the eager loop; for the
    compiled kernel ``k`` rounded up to a multiple of 32, because its loop over candidates
    is unrolled and every new length compiles a new kernel (the caller widens its window
    by real candidates, which keeps the search exact; in the fused loop they cost little
    and the wider window leaves next to nothing for the exhaustive fallback)."""
    return -(-int(k) // _SIZE_STEP) * _SIZE_STEP if compiled_enabled() else int(k)


def window_max(shifted: torch.Tensor, pen: torch.Tensor, size: int, axis: int,
               index: torch.Tensor | None = None) -> torch.Tensor:
    """``out[n, c] = max_j shifted[n, c + j] - pen[n, j]`` along ``axis`` (1 or 2); with
    ``index`` (N,) int64, line ``n`` is ``shifted[index[n]]`` (axis 2 only).

    Args:
        shifted: ``(N, H + K - 1, W)`` (axis 1) or ``(N, H, W + K - 1)`` (axis 2) aligned lines,
            float32 or float64, -inf where a line has no candidate.
        pen: ``(N, K)`` penalty of candidate ``j`` of each map, same dtype.
        size: the output length along ``axis`` (``H`` or ``W``).
        axis: 1 (candidates along rows: the y pass) or 2 (along columns: the x pass).

    Returns:
        ``(N, H, W)`` window maxima (a new tensor).
    """
    if index is not None and axis != 2:
        raise ValueError("index: only the x pass (axis 2) reads its lines through an index")
    if compiled_enabled():
        try:
            if index is None:
                return _run(axis, shifted, pen, size)
            return _run("2i", shifted, pen, size, index)
        except Exception as e:  # no compiler, unsupported device...: eager from now on
            _give_up(e)
    return _eager(shifted, pen, size, axis, index)


def warm_up(radius, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None,
            num_types: int | None = None) -> None:
    """Compile the kernels for the windows of ``radius`` (int, ``(rx, ry)`` or ``None``) and,
    given ``num_types``, the best-child kernel, now, on tiny inputs, so that a timed run does
    not pay for it (no-op when compiling is off)."""
    if not compiled_enabled():
        return
    if num_types:
        t = int(num_types)
        best_child(torch.zeros(1, 2, 3, dtype=dtype, device=device), torch.zeros(2, t, dtype=torch.long, device=device),
                   torch.zeros(2, t, dtype=dtype, device=device), torch.zeros(2, t, dtype=torch.bool, device=device))
    if radius is None:
        return
    rx, ry = (radius, radius) if isinstance(radius, int) else tuple(radius)
    for axis, r in ((2, int(rx)), (1, int(ry))):
        # a level call's window spans 2r + 1 plus the spread of its maps' rest offsets
        # (up to 8 cells in the published models; wider spreads compile when they occur)
        for k in sorted({window_size(2 * r + 1 + spread) for spread in range(0, 9)}):
            _warm(axis, k, dtype, device)


def _warm(axis: int, k: int, dtype, device) -> None:
    shape = (2, 3 + k - 1, 4) if axis == 1 else (2, 3, 4 + k - 1)
    x, pen = torch.zeros(shape, dtype=dtype, device=device), torch.zeros(2, k, dtype=dtype, device=device)
    window_max(x, pen, 3 if axis == 1 else 4, axis)
    if axis == 2:  # message passing's x pass reads shared maps through an index
        window_max(x, pen, 4, axis, index=torch.tensor([1, 0], device=device))
