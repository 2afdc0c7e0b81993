"""Filter responses: valid cross-correlation of every part template with a feature map.

The appearance term of equation 2, ``<F_i^{t_i}, φ(I, p_i)>``, for every (part, type)
template and every location of a pyramid level at once: one ``conv2d`` per level with all
filters stacked (torch's ``conv2d`` is a cross-correlation, as the reference's ``fconv``).
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F

from dpm4d_torch._validation import check_tensor

__all__ = ["filter_responses", "pyramid_responses"]


def filter_responses(features: torch.Tensor, filters: torch.Tensor) -> torch.Tensor:
    """Valid cross-correlation of ``filters`` with ``features`` (the reference's ``fconv``).

    Args:
        features: ``(B, C, h, w)`` feature map of one (padded) pyramid level, float.
        filters: ``(F, C, fh, fw)`` templates, same dtype.

    Returns:
        ``(B, F, h - fh + 1, w - fw + 1)``: ``out[b, f, y, x] = Σ_{c, dy, dx}
        features[b, c, y + dy, x + dx] · filters[f, c, dy, dx]`` — (x, y) is the 0-based
        top-left cell of the window on the level.

    Example:
        >>> filter_responses(torch.ones(1, 2, 6, 6), torch.ones(3, 2, 5, 5)).shape
        torch.Size([1, 3, 2, 2])
    """
    features = check_tensor(features, "features", ["B", "C", "h", "w"], floating=True)
    filters = check_tensor(filters, "filters", ["F", features.shape[1], "fh", "fw"], floating=True)
    if features.shape[2] < filters.shape[2] or features.shape[3] < filters.shape[3]:
        raise ValueError(
            f"features: level of {tuple(features.shape[2:])} cells is smaller than the "
            f"{tuple(filters.shape[2:])} template"
        )
    return F.conv2d(features, filters.to(features.dtype))


def pyramid_responses(levels: Sequence[torch.Tensor], filters: torch.Tensor) -> list[torch.Tensor]:
    """:func:`filter_responses` for every level: a list of ``(B, F, h_l - fh + 1, w_l - fw + 1)``.

    Args:
        levels: padded pyramid levels, each ``(B, C, h_l, w_l)``.
        filters: ``(F, C, fh, fw)``.
    """
    if len(levels) == 0:
        raise ValueError("levels: empty pyramid")
    return [filter_responses(lv, filters) for lv in levels]
