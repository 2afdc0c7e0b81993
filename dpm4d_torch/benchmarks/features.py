"""Benchmark: ``python -m dpm4d_torch.bench features [--repeats N] [--threads T] [--size HxW] [--kernel K]``.

Median wall-clock time of the RGB HOG pyramid (``HogBackbone``) and of the RGB-D pyramid
(``HogRGBDBackbone``) of one frame (default 320×240, float32, sbin 4, interval 5, pad 3),
next to a fixed yardstick on the same input (one ``conv2d`` of the frame with 32 filters
of 5×5×3), so that figures taken on a shared, noisy machine can be compared as ratios.
``--kernel``: ``native`` (default: the C loops of ``features/native`` where they build) or
``tensor`` (the tensor code, as ``DPM4D_NATIVE=0``; the same numbers). Targets (issue 2):
RGB <= 25 ms, RGB-D <= 40 ms.
"""

from __future__ import annotations

import argparse

import torch

from dpm4d_torch.benchmarks._timing import median_seconds
from dpm4d_torch.features.backbone import HogBackbone, HogRGBDBackbone
from dpm4d_torch.features.pyramid import feature_pyramid
from dpm4d_torch.features import native


def _frame(height: int, width: int, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """A deterministic textured RGB frame (0..255) and a depth map (mm) with holes."""
    g = torch.Generator().manual_seed(0)
    y = torch.linspace(0, 1, height, dtype=torch.float64)[:, None]
    x = torch.linspace(0, 1, width, dtype=torch.float64)[None, :]
    base = 128 + 60 * torch.sin(12 * x + 5 * y) + 40 * torch.cos(20 * y * x)
    rgb = torch.stack([base, base.flip(0), base.flip(1)])[None]
    rgb = (rgb + 20 * torch.rand(rgb.shape, generator=g, dtype=torch.float64)).clamp(0, 255).round()
    depth = (2500 + 800 * x - 500 * y).expand(height, width).clone()
    depth[height // 3 : height // 2, width // 4 : width // 2] = 1500  # a near object
    depth[torch.rand(height, width, generator=g) < 0.05] = 0  # sparse holes
    depth[: height // 6, -width // 5 :] = 0  # a large hole
    return rgb.to(dtype), depth[None, None].to(dtype)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.bench features", description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave as is)")
    ap.add_argument("--size", default="240x320", help="HxW of the frame")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--kernel", default="native", choices=["native", "tensor"])
    args = ap.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    native.use_native(args.kernel == "native")
    kernel = "native" if native.native_enabled() and native._lib() is not None else "tensor"
    h, w = (int(v) for v in args.size.lower().split("x"))
    dtype = getattr(torch, args.dtype)
    rgb, depth = _frame(h, w, dtype)
    hog_bb, rgbd_bb = HogBackbone(4), HogRGBDBackbone(4)
    filt = torch.randn(32, 3, 5, 5, dtype=dtype)
    yard = median_seconds(lambda: torch.nn.functional.conv2d(rgb, filt), args.repeats, warmup=2)
    t_rgb = median_seconds(lambda: feature_pyramid(hog_bb, rgb, interval=5, pad=3), args.repeats, warmup=2)
    t_rgbd = median_seconds(lambda: feature_pyramid(rgbd_bb, rgb, depth, interval=5, pad=3), args.repeats, warmup=2)
    n = len(feature_pyramid(hog_bb, rgb, interval=5, pad=3))
    print(f"features: {w}x{h} {args.dtype}, sbin 4, interval 5, {n} levels, threads {torch.get_num_threads()}, "
          f"{kernel} kernel, median of {args.repeats}")
    print(f"  yardstick conv2d 32x3x5x5 : {yard * 1e3:8.2f} ms")
    print(f"  RGB pyramid   (HOG, 32 ch): {t_rgb * 1e3:8.2f} ms  ({t_rgb / yard:6.1f} x yardstick; target 25 ms)")
    print(f"  RGB-D pyramid (HOG, 64 ch): {t_rgbd * 1e3:8.2f} ms  ({t_rgbd / yard:6.1f} x yardstick; target 40 ms)")
    return 0
