"""Benchmark of :func:`dpm4d_torch.inference.nms.nms`: ``python -m dpm4d_torch.bench nms``.

Cases: the reference's detections of im0110 (v1.4 PARSE, 872 rows over threshold -1, and
all 11,377 root locations), and a worst case with no suppression at all (disjoint boxes,
every detection a pick). Each is timed for the blockwise core and, as the baseline in the
same run, for the same core restricted to one pick per step (``_MAX_BLOCK = 1``: the plain
greedy loop vectorised over the remaining rows). Both give the same picks (checked).
Prints medians over repeats (seconds) and the ratio baseline / blockwise.
"""

from __future__ import annotations

import argparse

import torch

from dpm4d_torch.benchmarks._timing import median_seconds
from dpm4d_torch.inference import nms as N
from dpm4d_torch.paths import pose_release_dir


def _cases(n_worst: int) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    cases = {}

    pr = pose_release_dir()
    f = None if pr is None else pr / "oracle" / "im0110_v14_PARSE.mat"
    if f is not None and f.is_file():
        import scipy.io as sio

        from dpm4d_torch.compat.pose_release.nms import split_rows  # deferred: scipy (compat.pose_release), for .mat models only

        o = sio.loadmat(str(f), mat_dtype=True, squeeze_me=True, struct_as_record=False)
        for key, name in (("boxes_thresh_minus1", "im0110 872 rows"), ("all_boxes_thresh_minus_inf", "im0110 11377 rows")):
            b, s = split_rows(o[key], "v1.4")
            cases[name] = (torch.from_numpy(b), torch.from_numpy(s))
    else:
        print("(oracle file absent: only the synthetic case)")
    k = torch.arange(n_worst, dtype=torch.float64)
    x, y = (k % 100) * 20, torch.div(k, 100, rounding_mode="floor") * 20
    boxes = torch.stack((x, y, x + 9, y + 9), dim=-1).unsqueeze(1).repeat(1, 26, 1)
    cases[f"disjoint {n_worst} rows (all picked)"] = (boxes, torch.rand(n_worst, dtype=torch.float64))
    return cases


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench nms", description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--worst", type=int, default=2000, help="rows of the no-suppression case")
    ap.add_argument("--overlap", type=float, default=0.1)
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: leave as is)")
    args = ap.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, overlap {args.overlap}")
    print(f"{'case':38s} {'variant':7s} {'picks':>6s} {'blockwise s':>12s} {'1-per-step s':>13s} {'ratio':>6s}")
    for name, (b, s) in _cases(args.worst).items():
        for variant in ("v1.4", "v1.3"):
            keep = N.nms(b, s, args.overlap, variant)
            t_block = median_seconds(lambda: N.nms(b, s, args.overlap, variant), repeats=args.repeats)
            saved = N._MAX_BLOCK
            try:
                N._MAX_BLOCK = 1
                keep1 = N.nms(b, s, args.overlap, variant)
                t_one = median_seconds(lambda: N.nms(b, s, args.overlap, variant), repeats=args.repeats)
            finally:
                N._MAX_BLOCK = saved
            if not torch.equal(keep, keep1):
                raise AssertionError(f"{name} {variant}: blockwise and one-per-step picks differ")
            print(f"{name:38s} {variant:7s} {keep.numel():6d} {t_block:12.4f} {t_one:13.4f} {t_one / t_block:6.2f}")
    return 0
