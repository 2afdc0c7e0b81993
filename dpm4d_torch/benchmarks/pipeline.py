"""``python -m dpm4d_torch.bench pipeline``: end-to-end seconds per 320x240 frame.

Section 3.3 of the paper: the original 26-part RGB DPM (9.21 s per frame) against the
proposed 10-part RGB-D pipeline (7.26 s), measured here in the same run on the same frame.

- 26-part RGB: ``estimate_poses`` with the parse26 skeleton and a HOG backbone (detect,
  NMS, parts -> CAD-60 joints);
- 10-part RGB-D: the dpm10 skeleton with the RGB-D HOG backbone, MSER segmentation of the
  depth (``segmentation.mser.MSERSegmenter``), detect, NMS, parts -> joints, and the 3-D
  lifting + inverse kinematics stage when ``kinematics.lifting`` exists (the run prints
  whether it did).

The models are untrained but shaped: built by ``model.dpm.build_estimator`` from the skeleton
configs (6 types, 5x5 filters, interval 5) with random templates, biases and springs (seeded).
To give both the same backtracking load, each model's threshold is set to the score of its
``--detections``-th best root location on the frame. ``--checkpoints RGB26 RGBD10`` times two
trained models instead (``train.py``'s ``model.pt`` or a pose-release ``.mat`` for the RGB
one), each at its own threshold. Random models allow every pair of types (a trained model
forbids the pairs its training never saw, which makes its messages cheaper). The frame is one
synthetic Kinect-like 320x240 RGB-D frame (``data.synthetic.generate_video``).

The two pipelines are timed in turns (one run of each per repeat), so that the machine's
speed drifting during the run affects both alike; the speed-up is the median of the paired
ratios, the seconds the medians of each.

Targets (issue): 10-part <= 0.15 s per frame and >= 1.25x faster than the 26-part.
"""

from __future__ import annotations

import argparse
import statistics
import sys

import torch

from dpm4d_torch.benchmarks._timing import (
    DEVICE_HELP,
    KERNEL_HELP,
    KERNELS,
    bench_device,
    interleaved_seconds,
    median_seconds,
    select_kernel,
    synchronized,
)
from dpm4d_torch.data import synthetic as S
from dpm4d_torch.evaluation.run import build_lifter
from dpm4d_torch.inference import native
from dpm4d_torch.inference.parts_on_depth import PARTS_ON_DEPTH, PARTS_ON_DEPTH_JOINTS
from dpm4d_torch.model.dpm import build_estimator
from dpm4d_torch.model.loading import load_estimator
from dpm4d_torch.pipeline import estimate_poses
from dpm4d_torch.segmentation.mser import MSERSegmenter


def _frame(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, object]:
    cfg = S.load_generator_config()
    rig = S.make_rig(config=cfg)
    subject = S.make_subject(1, seed, cfg)
    act = list(cfg["generator"]["activities"])[0]
    vid = S.generate_video(subject, act, 1, torch.Generator().manual_seed(seed), rig, cfg)
    return vid.rgb[:1].to(torch.float64), vid.depth[:1].to(torch.float64), rig


def _random_estimator(skeleton: str, features: str, seed: int):
    est = build_estimator(skeleton, num_types=6, filter_size=5, interval=5, features=features)
    g = torch.Generator().manual_seed(seed)
    mix = est.mixture
    with torch.no_grad():
        mix.filters.copy_(torch.randn(mix.filters.shape, generator=g, dtype=mix.filters.dtype) * 0.05)
        mix.biases.copy_(torch.randn(mix.biases.shape, generator=g, dtype=mix.biases.dtype) * 0.1)
        s = mix.springs
        s.copy_(torch.stack([0.01 + 0.05 * torch.rand(s.shape[0], generator=g, dtype=s.dtype),
                             0.02 * torch.randn(s.shape[0], generator=g, dtype=s.dtype),
                             0.01 + 0.05 * torch.rand(s.shape[0], generator=g, dtype=s.dtype),
                             0.02 * torch.randn(s.shape[0], generator=g, dtype=s.dtype)], dim=1))
        mix.anchors[:, :2] = torch.randint(-2, 3, (mix.anchors.shape[0], 2), generator=g)
    return est.eval()


def _set_threshold(est, rgb, depth, k: int) -> float:
    raw = est.detect_raw(rgb, depth if est.uses_depth else None, thresh=float("-inf"))[0]
    scores = torch.sort(raw.scores.double(), descending=True).values
    t = float(scores[min(k, scores.numel()) - 1]) if scores.numel() else 0.0
    est.mixture.thresh = t
    return t


def _load_trained(paths: list[str]) -> tuple:
    """The two ``--checkpoints``: a 26-part RGB and a 10-part RGB-D estimator (ValueError naming the argument)."""
    out = []
    for path, (arg, parts, depth) in zip(paths, (("RGB26", 26, False), ("RGBD10", 10, True))):
        try:
            est, _, _ = load_estimator(path)
        except ValueError as e:
            raise ValueError(f"--checkpoints {arg}: {e}") from None
        if int(est.mixture.num_parts) != parts or bool(est.uses_depth) != depth:
            raise ValueError(f"--checkpoints {arg}: {path} is a {est.mixture.num_parts}-part "
                             f"{'RGB-D' if est.uses_depth else 'RGB'} model, expected {parts}-part {'RGB-D' if depth else 'RGB'}")
        out.append(est.eval())
    return tuple(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench pipeline", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--detections", type=int, default=50, help="root locations over the threshold per model")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: on the 2-core machine a second OpenMP thread made the 10-part "
                         "pipeline slower, 0.151 against 0.130 s; 0: leave torch's)")
    ap.add_argument("--kernel-threads", type=int, default=0,
                    help="threads of the C kernels of message passing (0: as torch; see inference.native.num_threads)")
    ap.add_argument("--breakdown", action="store_true", help="also time MSER, detect and lifting alone")
    ap.add_argument("--kernel", choices=KERNELS, default="native", help=KERNEL_HELP)
    ap.add_argument("--device", default="cpu", help=DEVICE_HELP)
    ap.add_argument("--parts-on-depth", type=float, default=PARTS_ON_DEPTH, metavar="F",
                    help=f"the RGB-D model's hands on the depth (eval.parts_on_depth; default {PARTS_ON_DEPTH}, 0: off)")
    ap.add_argument("--checkpoints", nargs=2, metavar=("RGB26", "RGBD10"), default=None,
                    help="trained models to time instead of the random ones: the 26-part RGB model (model.pt or a "
                         "pose-release .mat) and the 10-part RGB-D model.pt")
    args = ap.parse_args(argv)
    try:
        device = bench_device(args.device)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    kernel = select_kernel(args.kernel)  # compiled: compiled by each model's untimed first run
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    if args.kernel_threads > 0:
        native.set_num_threads(args.kernel_threads)
    dtype = {"float32": torch.float32, "float64": torch.float64}[args.dtype]

    rgb64, depth64, rig = _frame()
    rgb, depth = rgb64.to(device=device, dtype=dtype), depth64.to(device=device, dtype=dtype)
    H, W = rgb.shape[-2:]
    seg = MSERSegmenter(train=True, test=True)
    trained = _load_trained(args.checkpoints) if args.checkpoints else None
    rows, steps = [], []
    for i, (name, skeleton, features, rgbd) in enumerate((("26-part RGB", "parse26", "hog", False),
                                                           ("10-part RGB-D", "dpm10", "hog_rgbd", True))):
        segmenter = (lambda d: seg(d, camera=rig.depth)) if rgbd else None
        if trained is None:
            est = _random_estimator(skeleton, features, seed=7).to(device=device, dtype=dtype)
            # the threshold from the depth the detector will see (segmented for the RGB-D model)
            seen = torch.where(segmenter(depth), depth, torch.zeros((), dtype=dtype, device=device)) if rgbd else depth
            thr = _set_threshold(est, rgb, seen, args.detections)
        else:
            est = trained[i].to(device=device, dtype=dtype)
            thr = float(est.mixture.thresh)
        if rgbd:  # as eval.py: the hands on the depth
            est.set_parts_on_depth(args.parts_on_depth, PARTS_ON_DEPTH_JOINTS)
        lifter = build_lifter({"kinematics": {"body": "default"}}, est.skeleton) if rgbd else None

        def step(est=est, segmenter=segmenter, lifter=lifter):
            return estimate_poses(est, rgb, depth, est.skeleton, rig=rig, segmenter=segmenter, lifter=lifter)

        step = synchronized(step, device)

        poses = step()
        stages = {}
        if args.breakdown:
            d_in = depth
            if segmenter is not None:
                stages["MSER"] = median_seconds(synchronized(lambda: segmenter(depth), device), repeats=args.repeats,
                                                warmup=0)
                d_in = torch.where(segmenter(depth), depth, torch.zeros((), dtype=dtype, device=device))
            stages["detect"] = median_seconds(synchronized(lambda: est.detect(rgb, d_in if est.uses_depth else None),
                                                           device), repeats=args.repeats, warmup=0)
            if lifter is not None and poses.candidates[0].shape[0]:
                j2 = poses.candidates[0][:1].clone()
                j2[:, est.skeleton.joint_available["cad60"].logical_not()] = float("nan")
                stages["lift"] = median_seconds(synchronized(lambda: lifter(j2, d_in, rig.rgb), device),
                                                repeats=args.repeats, warmup=0)
        steps.append(step)
        rows.append((name, len(poses.candidates[0]), thr, lifter is not None, stages))
    # the two pipelines take turns, repeat by repeat: the speed-up is a median of paired ratios
    times = interleaved_seconds(steps, repeats=args.repeats, warmup=1)
    medians = [statistics.median(t) for t in times]
    ratio = statistics.median(a / b for a, b in zip(*times))
    models = ("untrained, shaped models with random templates" if trained is None
              else f"trained models {args.checkpoints[0]} and {args.checkpoints[1]} at their own thresholds")
    print(f"pipeline: seconds per {W}x{H} frame, {args.dtype} on {device}, torch threads {torch.get_num_threads()}, "
          f"kernel threads {native.num_threads()}, "
          f"median of {args.repeats} ({models}), message-passing loops: {kernel}")
    for (name, n, thr, lifted, stages), t in zip(rows, medians):
        extra = "" if name.startswith("26") else (f", MSER yes, 3-D + IK {'yes' if lifted else 'no'}, "
                                                  f"parts on depth {args.parts_on_depth:g}")
        print(f"  {name:14s} {t:8.4f} s/frame  ({n} detections after NMS, thresh {thr:.3f}{extra})")
        if stages:
            print("  " + " " * 14 + "  stages (medians): " + ", ".join(f"{k} {v:.4f} s" for k, v in stages.items()))
    t10 = medians[1]
    print(f"  speed-up 10-part RGB-D over 26-part RGB: {ratio:.2f}x, median of {args.repeats} paired runs "
          f"(target >= 1.25x; paper 9.21/7.26 = 1.27x)")
    print(f"  10-part target <= 0.15 s/frame: {'met' if t10 <= 0.15 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
