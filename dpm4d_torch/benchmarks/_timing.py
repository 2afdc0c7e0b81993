"""Shared timing helper for the benchmarks: medians over repeats."""

from __future__ import annotations

import statistics
import time
from typing import Callable

from dpm4d_torch.inference import native
from dpm4d_torch.inference.kernels import compiled_enabled, use_compiled, warm_up
from dpm4d_torch._validation import resolve_device


def median_seconds(fn: Callable[[], object], repeats: int = 7, warmup: int = 1) -> float:
    """Median wall-clock seconds of ``fn()`` over ``repeats`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved_seconds(fns: list[Callable[[], object]], repeats: int = 7, warmup: int = 1) -> list[list[float]]:
    """Wall-clock seconds of each ``fns[i]()``, ``repeats`` runs each after ``warmup`` runs,
    the functions taking turns (run ``r`` of every function before run ``r + 1`` of any): a
    drift of the machine's speed then affects all of them alike, and ``times[i][r] /
    times[j][r]`` are paired ratios. Returns ``times[i][r]``."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, t in zip(fns, times):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return times


KERNELS = ("native", "compiled", "eager")
KERNEL_HELP = ("inner loops of message passing: native (the C kernel of dpm4d_torch.inference.native, the "
               "default), compiled (torch.compile of the tensor loops, compiled before the clock starts) or eager")


def select_kernel(name: str, radius=None, dtype=None, num_types: int | None = None) -> str:
    """Switch message passing's inner loops to ``name`` (see :data:`KERNELS`) for this
    process, compiling first where that is the choice; returns what runs, for the printout."""
    native.use_native(name == "native")
    use_compiled(name == "compiled")
    if name == "native":
        t0 = time.perf_counter()
        ok = native._lib() is not None
        return (f"C kernel (dpm4d_torch.inference.native; loaded in {time.perf_counter() - t0:.2f} s)" if ok
                else "C kernel unavailable (no compiler): eager tensor loops")
    if name == "compiled":
        t0 = time.perf_counter()
        warm_up(radius, dtype, num_types=num_types)
        if compiled_enabled():
            return f"torch.compile (one-time compile {time.perf_counter() - t0:.1f} s, not in the figures)"
        return "torch.compile unavailable: eager tensor loops"
    return "eager tensor loops"


DEVICE_HELP = ("where the timed tensors and models live: cpu (default), cuda, cuda:N or auto (cuda when there is "
               "one); CUDA runs the tensor code (the C kernels are CPU only) and every timed call ends with "
               "torch.cuda.synchronize, so the seconds include the device's queued work")


def bench_device(value: str):
    """``--device`` as a ``torch.device`` (``ConfigError`` naming ``--device`` for a bad name or
    CUDA without CUDA, before any work)."""
    return resolve_device(value, "--device")


def synchronized(fn: Callable[[], object], device) -> Callable[[], object]:
    """``fn`` followed by ``torch.cuda.synchronize(device)`` on a CUDA device (the timers then
    see the kernels finish, not only their launch); ``fn`` itself elsewhere."""
    if getattr(device, "type", None) != "cuda":
        return fn
    import torch

    def run():
        out = fn()
        torch.cuda.synchronize(device)
        return out

    return run
