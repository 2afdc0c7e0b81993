"""The Kinect v1 depth model: disparity quantisation, noise, shadows and dropped edges."""

from __future__ import annotations

from typing import Mapping

import torch

from dpm4d_torch._validation import check_depth


def kinect_depth(
    depth: torch.Tensor,
    fx: float,
    generator: torch.Generator | None = None,
    *,
    focal_px: float = 580.0,
    baseline_mm: float = 75.0,
    disparity_step_px: float = 0.125,
    disparity_noise_px: float = 0.05,
    min_mm: float = 500.0,
    max_mm: float = 4500.0,
    shadow: bool = True,
    edge_jump_mm: float = 80.0,
    edge_drop: float = 0.5,
    random_drop: float = 0.003,
) -> torch.Tensor:
    """Turn a true depth image into a Kinect v1-like reading (module docstring).

    Args:
        depth: ``(B, 1, H, W)`` floating mm, the true z of the nearest surface (0 = none).
        fx: the depth image's focal length in pixels (for the projector shadow).
        generator: random generator (noise and dropout).
        focal_px, baseline_mm: the IR camera focal length (640x480 pixels) and the projector
            baseline of the disparity model ``d = f b / z``.
        disparity_step_px, disparity_noise_px: quantisation step and Gaussian sigma of ``d``.
        min_mm, max_mm: readable range.
        shadow: drop points the projector cannot see (projector ``baseline_mm`` to the right).
        edge_jump_mm, edge_drop: depth edges, and the probability of losing a pixel on one.
        random_drop: probability of a random missing pixel.

    Returns:
        ``(B, 1, H, W)`` mm, whole millimetres, 0 = no reading; same dtype.
    """
    check_depth(depth, "depth")
    return _kinect_depth(depth, float(fx), generator, focal_px, baseline_mm, disparity_step_px, disparity_noise_px,
                         min_mm, max_mm, shadow, edge_jump_mm, edge_drop, random_drop)


def _kinect_depth(depth, fx, g, focal_px, baseline_mm, step, sigma, min_mm, max_mm, shadow, edge_jump, edge_drop, random_drop):
    # written with in-place ops: this runs on every frame of the generator
    z = depth
    valid = z > 0
    invalid = ~valid
    inv = torch.reciprocal(z).masked_fill_(invalid, 0.0)  # 1 / z, 0 where no surface
    drop = invalid.clone()
    if shadow:
        W = z.shape[-1]
        u = torch.arange(W, dtype=z.dtype, device=z.device)
        # projector coordinate of every point (projector baseline_mm to the right)
        up = (inv * (-fx * baseline_mm)).add_(u).masked_fill_(invalid, float("inf"))
        # the smallest projector coordinate at or right of each pixel; a pixel is hidden when
        # a pixel strictly to its right has a smaller one (a nearer surface blocks the ray)
        suffix = torch.flip(torch.cummin(torch.flip(up, [-1]), -1).values, [-1])
        drop[..., :-1] |= suffix[..., 1:] < up[..., :-1]
    # disparity d = f b / z with Gaussian noise, quantised to `step`
    fb = focal_px * baseline_mm
    d = torch.randn(z.shape, generator=g, dtype=z.dtype).mul_(sigma).add_(inv * fb)
    d.div_(step).round_().mul_(step).clamp_min_(step)
    zn = torch.reciprocal(d).mul_(fb)
    # one uniform per pixel: a random dropout (u > 1 - random_drop) and, on a depth edge
    # (4-neighbours whose true depths differ by more than edge_jump), an edge dropout (u < edge_drop)
    uni = torch.rand(z.shape, generator=g, dtype=z.dtype)
    if edge_drop > 0:
        jump = torch.zeros_like(valid)
        dx = (z[..., :, 1:] - z[..., :, :-1]).abs_() > edge_jump
        dy = (z[..., 1:, :] - z[..., :-1, :]).abs_() > edge_jump
        jump[..., :, 1:] |= dx
        jump[..., :, :-1] |= dx
        jump[..., 1:, :] |= dy
        jump[..., :-1, :] |= dy
        drop |= jump & (uni < edge_drop)
    if random_drop > 0:
        drop |= uni > 1 - random_drop
    drop |= (zn < min_mm) | (zn > max_mm)
    return zn.round_().masked_fill_(drop, 0.0)


def _kinect_kwargs(config: Mapping) -> dict:
    k = config["generator"]["kinect"]
    return dict(
        focal_px=float(k["focal_px"]), baseline_mm=float(k["baseline_mm"]),
        disparity_step_px=float(k["disparity_step_px"]), disparity_noise_px=float(k["disparity_noise_px"]),
        min_mm=float(k["min_mm"]), max_mm=float(k["max_mm"]), shadow=bool(k["shadow"]),
        edge_jump_mm=float(k["edge_jump_mm"]), edge_drop=float(k["edge_drop"]), random_drop=float(k["random_drop"]),
    )
