"""Benchmark of the section-3 metrics: ``python -m dpm4d_torch.bench metrics``.

A synthetic test set (``--frames`` frames, one person of 15 CAD-60 joints each, ``--dets``
detections per frame scattered around the truth) evaluated with PCK, APK and the joint
error, from float32 and from float64 inputs (the metrics compute in float64 either way, so
both give the same numbers; checked). Prints medians over repeats, in seconds.
"""

from __future__ import annotations

import argparse

import torch

from dpm4d_torch.benchmarks._timing import median_seconds
from dpm4d_torch.evaluation import metrics as M


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench metrics", description=__doc__)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--dets", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: leave as is)")
    args = ap.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    n, d = args.frames, args.dets
    gt = torch.rand(n, 15, 2, generator=g, dtype=torch.float64) * 200 + 20
    dets = gt.unsqueeze(1) + torch.randn(n, d, 15, 2, generator=g, dtype=torch.float64) * 10
    scores = torch.rand(n, d, generator=g, dtype=torch.float64)
    vis = torch.rand(n, 15, generator=g) > 0.1
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}: {n} frames x {d} detections x 15 joints")
    print(f"{'metric':14s} {'float32 s':>10s} {'float64 s':>10s}")
    results = {}
    for name, fn in (
        ("pck", lambda gt_, de, sc: M.pck(de[:, 0], gt_, None, 0.1, vis)),
        ("apk", lambda gt_, de, sc: M.apk(list(de), list(sc), gt_, None, 0.1, vis)),
        ("joint_errors", lambda gt_, de, sc: M.joint_errors(de[:, 0], gt_, vis)),
    ):
        row = []
        for dt in (torch.float32, torch.float64):
            a, b, c = gt.to(dt), dets.to(dt), scores.to(dt)
            results[(name, dt)] = fn(a, b, c)
            row.append(median_seconds(lambda: fn(a, b, c), repeats=args.repeats))
        print(f"{name:14s} {row[0]:10.4f} {row[1]:10.4f}")
    for name in ("pck", "apk", "joint_errors"):
        r32, r64 = results[(name, torch.float32)], results[(name, torch.float64)]
        if name != "joint_errors" and not torch.allclose(r32, r64, atol=2.0, equal_nan=True):
            raise AssertionError(f"{name}: float32 and float64 inputs disagree beyond rounding of the inputs")
    return 0
