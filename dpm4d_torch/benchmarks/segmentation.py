"""Benchmark of the MSER foreground segmentation (paper §2.2): time per frame and mask IoU.

``python -m dpm4d_torch.bench segmentation [--subjects 2 --videos 2 --frames 6 --seed 0]
[--source synthetic|scenes] [--generator synthetic_b] [--repeats 5] [--compare cut_regions=false]``

Generates a small synthetic set (``data.synthetic.generate_dataset``, CAD-60 layout with a
true ``Mask_<n>.png`` per frame) into a temporary folder — or, with ``--source scenes``, the
segmentation's own analytic scenes (``segmentation.scenes``) — then reports, over the frames:

* the median IoU of ``foreground_mask`` against the true mask (target >= 0.85);
* the median wall time of ``foreground_mask`` on one ``(1, 1, 240, 320)`` frame, each frame
  timed with ``benchmarks._timing.median_seconds`` (target <= 10 ms), next to the time of
  OpenCV's ``detectRegions`` alone on the same frames (the baseline it cannot beat, same
  run) and the ratio of the two;
* the stage split (floor RANSAC, MSER, the rest);
* with ``--compare KEY=VALUE`` (MSERSettings fields), the IoU and time of the segmenter with
  those settings changed, timed interleaved with the default in the same run.

Timings are wall clock (median and min) on a possibly shared machine, plus the process's
CPU time (``time.process_time``), which leaves out the time the process waits for a core:
read the ratios against the MSER baseline measured in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import yaml

from ._timing import median_seconds
from dpm4d_torch.data.cad60 import CAD60Dataset
from dpm4d_torch.data.synthetic import generate_dataset
from dpm4d_torch.geometry.camera import cad60_perspective
from dpm4d_torch.segmentation import mser as M
from dpm4d_torch.segmentation.scenes import render_person_scene


def _frames_synthetic(args, tmp: str) -> tuple[list[np.ndarray], list[np.ndarray], object, str]:
    t0 = time.perf_counter()
    generate_dataset(tmp, subjects=args.subjects, videos=args.videos, frames=args.frames, seed=args.seed,
                     config=args.generator)
    gen_s = time.perf_counter() - t0
    ds = CAD60Dataset(tmp, subjects=list(range(1, args.subjects + 1)))
    depths, masks = [], []
    for i in range(len(ds)):
        it = ds[i]
        if "mask" not in it:
            raise RuntimeError(f"{tmp}: frame {i} has no Mask_<n>.png; cannot measure IoU")
        depths.append(it["depth"][0].numpy().astype(np.float64))
        masks.append(it["mask"][0].numpy())
    note = (f"synthetic set{'' if args.generator is None else ' ' + args.generator} ({len(ds)} frames, "
            f"generated in {gen_s:.1f} s into a temporary folder)")
    return depths, masks, ds.camera.depth, note


def _frames_scenes(args) -> tuple[list[np.ndarray], list[np.ndarray], object, str]:
    n = args.subjects * args.videos * args.frames
    sc = [render_person_scene(args.seed * 1000 + i) for i in range(n)]
    return [s.depth for s in sc], [s.mask for s in sc], cad60_perspective(), f"analytic scenes ({n} frames)"


def _cpu_seconds(fn) -> float:
    """CPU seconds of this process spent in one ``fn()`` (``time.process_time``)."""
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench segmentation")
    p.add_argument("--source", choices=("synthetic", "scenes"), default="synthetic")
    p.add_argument("--subjects", type=int, default=2)
    p.add_argument("--videos", type=int, default=2)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="torch/OpenCV threads (1: the segmenter is single-threaded)")
    p.add_argument("--generator", default=None,
                   help="the synthetic generator's settings: configs/data/<NAME>.yaml (default: the generator's own)")
    p.add_argument("--compare", action="append", default=[], metavar="KEY=VALUE",
                   help="also measure the segmenter with this MSERSettings field changed (repeatable)")
    args = p.parse_args(argv)
    changed = {}
    fields = [f.name for f in dataclasses.fields(M.MSERSettings)]
    for kv in args.compare:
        key, sep, value = kv.partition("=")
        if not sep or key not in fields:
            p.error(f"--compare {kv!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
        try:
            changed[key] = yaml.safe_load(value)
        except yaml.YAMLError as e:
            p.error(f"--compare {kv!r}: {e}")
    try:
        other = dataclasses.replace(M.MSERSettings(), **changed) if changed else None
    except (TypeError, ValueError) as e:
        p.error(f"--compare: {e}")
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)

    tmp = None
    if args.source == "synthetic":
        tmp = tempfile.TemporaryDirectory(prefix="dpm4d_bench_seg_")
        try:
            depths, masks, cam, note = _frames_synthetic(args, tmp.name)
        except ImportError as e:  # the generator is another domain's; say so, do not hide it
            print(f"synthetic generator unavailable ({e}); using --source scenes")
            depths, masks, cam, note = _frames_scenes(args)
    else:
        depths, masks, cam, note = _frames_scenes(args)

    s = M.MSERSettings()
    cam = M._as_camera(cam, *depths[0].shape)
    mser = cv2.MSER_create(delta=s.delta, min_area=max(1, int(s.min_area * depths[0].size)),
                           max_area=int(s.max_area * depths[0].size), max_variation=float(s.max_variation))
    ious: list[float] = []
    t_full: list[float] = []
    t_mser: list[float] = []
    t_floor: list[float] = []
    c_full: list[float] = []
    c_mser: list[float] = []
    ious_o: list[float] = []
    t_other: list[float] = []
    for d, m in zip(depths, masks):
        dt = torch.from_numpy(d.astype(np.float32))[None, None]
        pred = M.foreground_mask(dt, cam, s)
        ious.append(float(M.mask_iou(pred, torch.from_numpy(m)[None, None])[0]))
        if other is not None:
            ious_o.append(float(M.mask_iou(M.foreground_mask(dt, cam, other), torch.from_numpy(m)[None, None])[0]))
        floor = M._floor_pixels(d, cam, s)
        g = cv2.medianBlur(M.to_gray8(d, s.near, s.far, floor), 3)
        # interleaved, so that the three see the same machine load
        for _ in range(args.repeats):
            t_full.append(median_seconds(lambda: M.foreground_mask(dt, cam, s), repeats=1, warmup=0))
            t_mser.append(median_seconds(lambda: mser.detectRegions(g), repeats=1, warmup=0))
            t_floor.append(median_seconds(lambda: M._floor_pixels(d, cam, s), repeats=1, warmup=0))
            c_full.append(_cpu_seconds(lambda: M.foreground_mask(dt, cam, s)))
            c_mser.append(_cpu_seconds(lambda: mser.detectRegions(g)))
            if other is not None:
                t_other.append(median_seconds(lambda: M.foreground_mask(dt, cam, other), repeats=1, warmup=0))
    h, w = depths[0].shape
    med = [statistics.median(x) * 1e3 for x in (t_full, t_mser, t_floor)]
    best = [min(x) * 1e3 for x in (t_full, t_mser, t_floor)]
    print(f"segmentation benchmark on {note}; frame {w}x{h}; threads {args.threads}; "
          f"{len(depths)} frames x {args.repeats} repeats")
    print(f"  mask IoU vs truth: median {statistics.median(ious):.3f}  min {min(ious):.3f}  "
          f"max {max(ious):.3f}  (target >= 0.85)")
    print(f"  foreground_mask per frame: median {med[0]:.2f} ms, min {best[0]:.2f} ms (target <= 10 ms)")
    print(f"  baseline cv2 MSER detectRegions alone: median {med[1]:.2f} ms, min {best[1]:.2f} ms"
          f"  -> ratio full/MSER: median {med[0] / med[1]:.2f}, min {best[0] / best[1]:.2f}")
    cf, cm = statistics.median(c_full) * 1e3, statistics.median(c_mser) * 1e3
    print(f"  CPU time of this process (time.process_time, not counting time descheduled on a "
          f"shared machine): foreground_mask median {cf:.2f} ms, cv2 MSER median {cm:.2f} ms, ratio {cf / cm:.2f}")
    print(f"  floor RANSAC: median {med[2]:.2f} ms; the rest (8-bit map, median, extra thresholds, "
          f"person rule, eq. 5, holes): {med[0] - med[1] - med[2]:.2f} ms")
    if other is not None:
        mo = statistics.median(t_other) * 1e3
        what = ", ".join(f"{k}={v}" for k, v in changed.items())
        print(f"  with {what}: mask IoU median {statistics.median(ious_o):.3f}  min {min(ious_o):.3f}  "
              f"mean {statistics.mean(ious_o):.3f} (default: mean {statistics.mean(ious):.3f}); "
              f"per frame median {mo:.2f} ms -> default / this: {med[0] / mo:.2f}")
        empty_d, empty_o = sum(i == 0 for i in ious), sum(i == 0 for i in ious_o)
        print(f"  frames whose mask misses the person entirely (IoU 0): default {empty_d}, with {what} {empty_o}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
