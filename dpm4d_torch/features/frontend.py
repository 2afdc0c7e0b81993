"""A small learnable image front-end before the fixed HOG (the ``hog_learned`` backbone).

The part templates of equation 2 are filters over HOG cells; HOG itself is fixed. This
front-end gives the hinge-loss SGD a few parameters *below* HOG to adapt, end to end through
the differentiable HOG (``features/atlas.py``, ``hog_graph``):

1. **Colour mixing**: ``y_o = Σ_c M[o, c]·x_c`` (a ``1×1`` convolution, ``M`` a 3×3 matrix),
   so HOG's strongest-channel choice and gradient directions can come from learned colour
   combinations; gain is part of ``M``. No bias: a constant offset vanishes in HOG's pixel
   differences (its gradient would be 0).
2. **Per-channel 3×3 filter**: each mixed channel correlated with its own ``3×3`` kernel
   ``K[o]`` (smoothing, sharpening or orientation tuning before the ``[-1, 0, 1]``
   differences), replicated border (no artificial edge at the image border).

Initialisation: ``M = I``, ``K[o]`` the unit impulse. Then every output pixel is a
sum of one product with 1 and products with exact zeros, so the front-end is the identity
bit for bit and ``hog_learned`` starts as ``hog_rgbd`` exactly (the tests check it).

The convolutions run in the image's dtype (float64 for the reference-exact pyramid levels),
the parameters cast to it (a differentiable cast: float32 parameters train through a float64
HOG). ``torch.nn.functional.conv2d`` rather than ``kornia.filters.filter2d``: kornia's filter
applies one kernel to every channel, and this front-end learns one per channel.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from dpm4d_torch._validation import check_image

__all__ = ["front_end", "ImageFrontEnd"]


def _front_end(image: torch.Tensor, mix: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """:func:`front_end` without checks."""
    dt = image.dtype
    C = image.shape[1]
    x = F.conv2d(image, mix.to(dt)[:, :, None, None])
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), kernel.to(dt), groups=C)


def front_end(image: torch.Tensor, mix: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """Colour mixing then a per-channel 3×3 filter (module doc), differentiable in all arguments.

    Args:
        image: ``(B, C, H, W)`` floating (colour values 0..255), C = 3.
        mix: ``(C, C)`` colour mixing matrix (``I`` is the identity).
        kernel: ``(C, 1, 3, 3)`` one correlation kernel per mixed channel (the unit impulse
            ``kernel[:, 0, 1, 1] = 1`` is the identity), replicated border.

    Returns:
        ``(B, C, H, W)`` in the image's dtype.

    Example:
        >>> im = torch.rand(1, 3, 8, 9, dtype=torch.float64) * 255
        >>> k = torch.zeros(3, 1, 3, 3); k[:, 0, 1, 1] = 1.0
        >>> bool(torch.equal(front_end(im, torch.eye(3), k), im))
        True
    """
    check_image(image, "image", channels=(3,))
    C = image.shape[1]
    for name, t, shape in (("mix", mix, (C, C)), ("kernel", kernel, (C, 1, 3, 3))):
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
            got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
            raise ValueError(f"{name}: expected shape {shape}, got {got}")
    return _front_end(image, mix, kernel)


class ImageFrontEnd(nn.Module):
    """``nn.Module`` twin of :func:`front_end` holding ``mix`` and ``kernel`` as
    parameters, initialised to the identity: ``(B, 3, H, W) -> (B, 3, H, W)``."""

    def __init__(self, channels: int = 3) -> None:
        super().__init__()
        self.mix = nn.Parameter(torch.eye(channels))
        k = torch.zeros(channels, 1, 3, 3)
        k[:, 0, 1, 1] = 1.0
        self.kernel = nn.Parameter(k)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return _front_end(image, self.mix, self.kernel)
