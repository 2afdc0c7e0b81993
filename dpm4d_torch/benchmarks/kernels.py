"""Benchmark of the C kernels' builds: ``python -m dpm4d_torch.bench kernels [--repeats N] [--threads T]``.

Each C kernel (``dpm4d_torch._c_kernels.KERNELS``) on one workload, with every build of it
this machine has, the calls taking turns in one process (a drift of a shared machine's
speed affects all builds alike):

- ``native``: the first-use ``-march=native`` build in the cache (compiled first where a
  compiler exists);
- ``x86-64-v4`` ... ``x86-64`` (or ``generic``): a wheel's prebuilt libraries beside the
  sources (``setup.py``'s ``build_ext``) that this CPU runs;
- ``--library NAME=PATH`` (repeatable, one ``--kernels`` stem): another build of the same
  kernel, e.g. an earlier source's library left in the cache, timed beside these (the
  before and after of a kernel change in one run).

Workloads, float32, one thread: ``hog_native`` the RGB-D HOG pyramid of a 320x240 frame
(``features/native``: resampling, gradients, votes, normalisation); ``window_dt`` message
passing of a random 26-part, 6-type model on that frame's RGB pyramid (``inference/native``:
the distance transform's windows, the best child type), then backtracking of its 50 best
roots (arg-max at single outputs); ``sphere_cost`` the lifting of 24 synthetic frames
(``kinematics/native``: the spheres' evidence cost and the torso collision). Prints per
kernel and build the median wall and thread-CPU milliseconds over ``--repeats`` calls, the
ratio to ``native`` of the medians, and whether every build's answers equal the first
build's bit for bit.
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import time
from typing import Callable

import torch

from dpm4d_torch import _c_kernels
from dpm4d_torch.benchmarks.features import _frame
from dpm4d_torch.benchmarks.kinematics import synthetic_scene
from dpm4d_torch.benchmarks.pipeline import _random_estimator
from dpm4d_torch.features import native as features_native
from dpm4d_torch.features.backbone import HogRGBDBackbone
from dpm4d_torch.features.pyramid import feature_pyramid
from dpm4d_torch.inference.detect import backtrack, part_responses
from dpm4d_torch.inference import native as inference_native
from dpm4d_torch.inference.message_passing import pass_messages
from dpm4d_torch.kinematics import native as kinematics_native
from dpm4d_torch.kinematics.lifting import lift_pose

__all__ = ["builds", "main"]


def _module(stem: str):
    if stem == "hog_native":
        return features_native
    if stem == "window_dt":
        return inference_native
    return kinematics_native


def builds(stem: str, with_native: bool = True) -> list[tuple[str, str]]:
    """``(build name, library path)`` of a kernel: ``native`` (compiled into the cache where
    it is missing and ``with_native``; left out where that fails), then the prebuilt ones
    this CPU runs, best first."""
    srcs = _c_kernels.sources(stem)
    out = []
    if with_native:
        try:
            out.append(("native", str(_c_kernels.native_library(stem, srcs))))
        except (RuntimeError, OSError) as e:
            print(f"{stem}: no native build ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})")
    out += [(level, str(p)) for level, p in _c_kernels.prebuilt_libraries(stem, srcs)]
    return out


def _features_workload() -> Callable[[], object]:
    rgb, depth = _frame(240, 320, torch.float32)
    bb = HogRGBDBackbone(4)
    return lambda: list(feature_pyramid(bb, rgb, depth, interval=5, pad=3).levels)


def _messages_workload() -> Callable[[], object]:
    est = _random_estimator("parse26", "hog", seed=0)
    rgb, _ = _frame(240, 320, torch.float32)
    with torch.no_grad():
        pyr = est.pyramid(rgb)
        resp, cv = part_responses(est.mixture, pyr.levels)
        trace = pass_messages(est.mixture, resp, cv, radius=est.radius)
    finite = trace.root_score[torch.isfinite(trace.root_score)]
    thresh = float(torch.sort(finite, descending=True).values[min(49, finite.numel() - 1)])

    def run():
        with torch.no_grad():
            tr = pass_messages(est.mixture, resp, cv, radius=est.radius)
            dets = backtrack(est.mixture, tr, cv, thresh)
        return [tr.root_score, tr.score] + [d["cells"] for d in dets]

    return run


def _lifting_workload() -> Callable[[], object]:
    sc = synthetic_scene(24, seed=1)
    j2 = sc.joints_2d.clone()
    j2[:, sc.body.limb_joints[:, 1]] = float("nan")  # a model without elbow/knee parts
    return lambda: lift_pose(j2, sc.depth, sc.camera, sc.body, spec=sc.spec).joints_3d


WORKLOADS = {"hog_native": _features_workload, "window_dt": _messages_workload, "sphere_cost": _lifting_workload}


def _flat(x) -> list[torch.Tensor]:
    if isinstance(x, torch.Tensor):
        return [x]
    if isinstance(x, (list, tuple)):
        return [t for v in x for t in _flat(v)]
    return []


def _same(a, b) -> bool:
    fa, fb = _flat(a), _flat(b)
    return len(fa) == len(fb) and all(x.shape == y.shape and torch.equal(x, y) for x, y in zip(fa, fb))


def _extra_libraries(specs: list[str], kernels: str, error: Callable[[str], None]) -> list[tuple[str, str]]:
    """``--library NAME=PATH`` values as ``(name, path)``, each loaded once to check it before
    any work (``error``: the parser's, exit status 2)."""
    if specs and kernels not in WORKLOADS:
        error(f"--library: names a build of one kernel, so --kernels must be one of {', '.join(WORKLOADS)}; "
              f"got {kernels!r}")
    out = []
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            error(f"--library: expected NAME=PATH, got {spec!r}")
        try:
            _module(kernels)._declare(ctypes.CDLL(path))
        except (OSError, AttributeError) as e:
            error(f"--library {spec}: not a loadable build of {kernels} ({type(e).__name__}: {str(e).splitlines()[0]})")
        out.append((name, path))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench kernels", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=15, help="timed calls per build (after one warm-up call each)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--kernels", default=",".join(WORKLOADS), help="comma-separated kernel stems")
    ap.add_argument("--no-native", action="store_true", help="time the prebuilt libraries only")
    ap.add_argument("--library", action="append", default=[], metavar="NAME=PATH",
                    help="another build of the one kernel of --kernels to time beside the others (repeatable)")
    args = ap.parse_args(argv)
    extra = _extra_libraries(args.library, args.kernels, ap.error)
    torch.set_num_threads(args.threads)
    print(f"kernels: medians of {args.repeats} calls per build, builds taking turns; threads {args.threads}; "
          f"CPU levels {', '.join(_c_kernels.cpu_levels())} (machine shared: figures as measured)")
    for stem in args.kernels.split(","):
        if stem not in WORKLOADS:
            raise SystemExit(f"--kernels: unknown kernel {stem!r}; known: {', '.join(WORKLOADS)}")
        mod = _module(stem)
        found = builds(stem, with_native=not args.no_native) + extra
        if not found:
            print(f"{stem}: no build of this kernel here")
            continue
        libs = []
        for name, path in found:
            lib = ctypes.CDLL(path)
            mod._declare(lib)
            libs.append(lib)
        saved = dict(mod._state)
        mod._state.update(enabled=True, failed=False)
        try:
            work = WORKLOADS[stem]()
            answers, wall, cpu = [], [[] for _ in libs], [[] for _ in libs]
            for lib in libs:  # warm-up, and each build's answers
                mod._state["lib"] = lib
                answers.append(work())
            for _ in range(args.repeats):
                for i, lib in enumerate(libs):
                    mod._state["lib"] = lib
                    t0, c0 = time.perf_counter(), time.thread_time()
                    work()
                    wall[i].append(time.perf_counter() - t0)
                    cpu[i].append(time.thread_time() - c0)
        finally:
            mod._state.clear()
            mod._state.update(saved)
        same = all(_same(answers[0], a) for a in answers[1:])
        ref = found[0][0]
        print(f"{stem} ({'answers bit-identical across builds' if same else 'ANSWERS DIFFER between builds'}):")
        w0, c0 = statistics.median(wall[0]), statistics.median(cpu[0])
        for (name, path), w, c in zip(found, wall, cpu):
            wm, cm = statistics.median(w), statistics.median(c)
            print(f"  {name:10s} wall {wm * 1e3:8.2f} ms ({wm / w0:5.2f} x {ref})  cpu {cm * 1e3:8.2f} ms "
                  f"({cm / c0:5.2f} x {ref})  {path.rsplit('/', 1)[-1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
