"""The foreground of a depth map kept, the rest set to "no reading" (Algorithm 1, line 8)."""

from __future__ import annotations

from typing import Callable

import torch

from dpm4d_torch._validation import check_depth, check_tensor

__all__ = ["segment_depth"]


def segment_depth(
    depth: torch.Tensor, segmenter: Callable[[torch.Tensor], torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Line 8 of Algorithm 1: keep the MSER foreground of the depth (eqs. 5-6).

    Args:
        depth: ``(B, 1, H, W)`` float millimetres, 0 = no reading.
        segmenter: ``(B, 1, H, W)`` depth -> ``(B, 1, H, W)`` bool foreground
            (``segmentation.mser.foreground_mask`` with its settings bound).

    Returns:
        ``(depth, mask)``: the depth with background set to 0, same shape and dtype, and the
        bool mask.
    """
    depth = check_depth(depth, "depth")
    mask = segmenter(depth)
    mask = check_tensor(mask, "segmenter(depth)", ["B", 1, "H", "W"])
    if tuple(mask.shape) != tuple(depth.shape):
        raise ValueError(f"segmenter(depth): mask shape {tuple(mask.shape)} differs from depth {tuple(depth.shape)}")
    mask = mask.to(device=depth.device, dtype=torch.bool)
    return torch.where(mask, depth, torch.zeros((), dtype=depth.dtype, device=depth.device)), mask
