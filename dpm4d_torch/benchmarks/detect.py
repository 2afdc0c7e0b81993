"""Benchmark of detection: ``python -m dpm4d_torch.bench detect [--repeats N] [--dtype D] [--device D]``.

The v1.4 PARSE model on the five v1.4 demo images: per-stage medians (pyramid,
convolution, message passing, backtracking + boxes) and the median per image, float32 by
default; that the top detection after NMS equals the float64 one; and images per second
for a batch of 8 frames of 320 × 240 (im0110 resized). The reference (Octave, 2 cores)
takes 1.9–2.9 s per image for ``detect_fast`` alone.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
import torch

from dpm4d_torch.benchmarks._timing import (
    DEVICE_HELP,
    KERNEL_HELP,
    KERNELS,
    bench_device,
    median_seconds,
    select_kernel,
    synchronized,
)
from dpm4d_torch.inference.detect import backtrack, part_boxes, part_responses
from dpm4d_torch.inference.message_passing import pass_messages
from dpm4d_torch.paths import pose_release_dir

REFERENCE_SECONDS = {"im0110.jpg": 2.29, "im0111.jpg": 1.95, "im0124.jpg": 2.91}


def _stages(est, rgb, thresh):
    def now():  # the device's queued work finished (CUDA), then the clock
        synchronized(lambda: None, rgb.device)()
        return time.perf_counter()

    t = {}
    c0 = time.process_time()
    t0 = now()
    pyr = est.pyramid(rgb)
    t1 = now()
    resp, cv = part_responses(est.mixture, pyr.levels)
    t2 = now()
    trace = pass_messages(est.mixture, resp, cv, radius=est.radius)
    t3 = now()
    dets = backtrack(est.mixture, trace, cv, thresh)
    for d in dets:
        part_boxes(d["cells"], d["level"], pyr.scales, pyr.padx, pyr.pady, est.mixture.filter_size)
    t4 = now()
    t.update(pyramid=t1 - t0, convolution=t2 - t1, messages=t3 - t2, backtrack=t4 - t3, total=t4 - t0,
             cpu=time.process_time() - c0)
    return t, trace.stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench detect")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--radius", default="7,8", help="window radius: R (both passes) or RX,RY")
    ap.add_argument("--batch-repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    ap.add_argument("--kernel", choices=KERNELS, default="native", help=KERNEL_HELP)
    ap.add_argument("--device", default="cpu", help=DEVICE_HELP)
    args = ap.parse_args(argv)
    try:
        device = bench_device(args.device)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    import cv2

    from dpm4d_torch.compat.pose_release import load_model  # deferred: scipy (compat.pose_release), for .mat models only

    root = pose_release_dir()
    if root is None:
        print("detect benchmark: ../shared/refdata/pose-release is absent; nothing to measure")
        return 1
    dtype = getattr(torch, args.dtype)
    model = load_model(root / "v1.4" / "PARSE_model.mat")
    est64 = load_model(root / "v1.4" / "PARSE_model.mat").to_estimator().to(device)
    est = model.to(dtype).to_estimator().to(device)
    est.radius = tuple(int(v) for v in args.radius.split(",")) if "," in args.radius else int(args.radius)
    thresh = -1.0
    names = sorted(p.name for p in (root / "v1.4" / "images").glob("*.jpg"))
    print(f"v1.4 PARSE, {args.dtype} on {device}, radius {args.radius}, torch threads {torch.get_num_threads()}, "
          f"medians over {args.repeats} repeats (machine shared: figures as measured; wall seconds per "
          f"stage, 'cpu' = process CPU seconds of the whole detection)")
    print(f"{'image':12s} {'size':>9s} {'pyramid':>8s} {'conv':>8s} {'messages':>8s} {'backtrk':>8s} "
          f"{'total':>8s} {'cpu':>7s} {'ref':>6s} {'fallback':>9s} top-equal")
    per_image = []
    print("message-passing loops: " + select_kernel(args.kernel, est.radius, dtype, est.mixture.num_types))
    with torch.no_grad():
        for n in names:
            im = cv2.imread(str(root / "v1.4" / "images" / n))[:, :, ::-1].copy()
            rgb = torch.from_numpy(im).permute(2, 0, 1)[None].to(device)
            runs = []
            for _ in range(args.repeats):
                t, stats = _stages(est, rgb.to(dtype), thresh)
                runs.append(t)
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            per_image.append(med["total"])
            top = est.detect(rgb.to(dtype), None, thresh)[0]
            top64 = est64.detect(rgb.double(), None, thresh)[0]
            same = bool(top) and bool(top64) and torch.equal(top[0].types, top64[0].types) and torch.allclose(
                top[0].boxes, top64[0].boxes) and abs(top[0].score - top64[0].score) < 1e-4
            fb = (stats.fallback_x + stats.fallback_y) / max(1, 2 * stats.outputs)
            ref = REFERENCE_SECONDS.get(n)
            print(f"{n:12s} {im.shape[0]:4d}x{im.shape[1]:<4d} {med['pyramid']:8.3f} {med['convolution']:8.3f} "
                  f"{med['messages']:8.3f} {med['backtrack']:8.3f} {med['total']:8.3f} {med['cpu']:7.3f} "
                  f"{(f'{ref:.2f}' if ref else '-'):>6s} {fb:9.2e} {same}")
        med_img = statistics.median(per_image)
        print(f"median per image: {med_img:.3f} s  (target <= 0.15 s; reference 1.9-2.9 s, "
              f"speed-up vs the reference's median 2.29 s: {2.29 / med_img:.1f}x)")
        im = cv2.imread(str(root / "v1.4" / "images" / "im0110.jpg"))[:, :, ::-1]
        frame = cv2.resize(np.ascontiguousarray(im), (320, 240), interpolation=cv2.INTER_AREA)
        batch = torch.from_numpy(frame).permute(2, 0, 1)[None].repeat(8, 1, 1, 1).to(device=device, dtype=dtype)
        sec = median_seconds(synchronized(lambda: est.detect(batch, None, thresh), device), repeats=args.batch_repeats,
                             warmup=0)
        print(f"batch of 8 frames 320x240: {sec:.3f} s per batch, {8 / sec:.2f} images/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
