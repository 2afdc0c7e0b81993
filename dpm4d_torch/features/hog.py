"""The 32-dimensional Felzenszwalb HOG, exactly as the pose-release reference computes it.

Implements the appearance feature φ(I, p) of equation 2 of the paper (Yang & Ramanan's
``features(im, sbin)``), batched: 18 contrast-sensitive orientation channels, 9
contrast-insensitive ones, 4 texture (gradient energy) channels and 1 truncation channel
(0 inside the image; the pyramid sets it to 1 in its padding).

The reference's arithmetic is kept where it decides a discrete choice (see
``../shared/docs/fmp-reference.md``, "Exactness details"): the 4-decimal unit-vector table,
the strict first-wins orientation scan, the strict R, G, B channel choice, the clamped
pixel reads with unclamped votes, the texture normaliser order and the C-round of cells.
In float64 this reproduces the reference to rounding (the oracle test asks for 1e-6).
For any input dtype the discrete choices (gradients, channel, orientation bin) are made in
float64, and the votes and normalisation run in the input dtype, so float32 picks the same
bins as the reference and differs from it only by float32 rounding.

The image gradients are kornia's ``spatial_gradient`` (unnormalised ``'diff'`` kernels,
bit for bit the reference's differences); the pyramids' band kernel and the C kernel of
``features/native`` compute the same numbers faster (tests hold them equal). Everything is
differentiable (``atlas.hog_graph``): the channel and orientation-bin choices are piecewise
constant, magnitudes, bilinear votes, normalisation and truncation carry the gradient.

Coordinates: pixels 0-based, x right (columns, W), y down (rows, H). The histogram cell
``c`` covers pixels ``[c·sbin, (c+1)·sbin)``; the output drops the 1-cell border, so output
cell ``(i, j)`` is histogram cell ``(i + 1, j + 1)``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import kornia
import torch
from kornia.filters import get_spatial_gradient_kernel2d, spatial_gradient

from dpm4d_torch.features import atlas as _atlas
from dpm4d_torch.features.resample import _cround
from dpm4d_torch.features.scratch import Workspace  # noqa: F401  (re-exported: the kernels' scratch buffers)
from dpm4d_torch._validation import check_image, check_image_size, check_int

__all__ = ["hog", "hog_cells", "gradients", "hog_from_gradients", "hog_levels", "HOG", "NUM_FEATURES", "TRUNCATION_CHANNEL"]

NUM_FEATURES = 32
"""Channels of the HOG map: 18 sensitive, 9 insensitive, 4 texture, 1 truncation."""

TRUNCATION_CHANNEL = 31
"""0-based index of the truncation channel (feature 32 of the reference)."""



def hog_cells(height: int, width: int, sbin: int) -> tuple[int, int]:
    """Histogram cells ``(C-round(H / sbin), C-round(W / sbin))`` before the border is dropped."""
    return _cround(height / sbin), _cround(width / sbin)


def min_image_size(sbin: int) -> int:
    """Smallest H (or W) in pixels with at least one output cell: C-round(H/sbin) >= 3."""
    return max(3, math.ceil(2.5 * sbin))


def _check(image: object, name: str, sbin: object, channels=(1, 3)) -> int:
    """Boundary checks of :func:`hog`; returns ``sbin`` as an int."""
    sbin = check_int(sbin, "sbin", minimum=1)
    check_image(image, name, channels=channels)
    m = min_image_size(sbin)
    check_image_size(image, name, m, m, f"one HOG cell with sbin = {sbin} needs C-round(size / sbin) >= 3")
    return sbin


def _gradients_sq(
    image: torch.Tensor, ws: Workspace | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(dx, dy, m2)`` of :func:`gradients` plus ``m2 = dx·dx + dy·dy`` (two roundings).

    For C = 3, ``m2`` is the largest ``dx² + dy²`` over the channels, i.e. that of the chosen
    channel. The chosen channel is selected with ``lerp(a, b, w)`` for ``w`` in {0, 1}, which is
    exactly ``a`` or ``b`` (``0·(b − a)`` added to ``a``, resp. to ``b``, for finite ``b − a``; a
    signed zero may turn into ``+0``, which changes no orientation bin: see
    ``atlas._orientation_fast``), an order of magnitude faster on CPU than ``torch.where``.
    Channels are processed one at a time (cache-sized temporaries). The results live in ``ws`` (when given) and
    are overwritten by the next call with the same workspace. Not differentiable.
    Shifted slices rather than kornia's ``spatial_gradient`` (:func:`gradients`): the same
    numbers bit for bit (tests), about 6x faster in float64 on one CPU thread.
    """
    ws = ws or Workspace()
    B, C, H, W = image.shape
    h, w = H - 2, W - 2
    dt, dev = image.dtype, image.device
    # Channel by channel (small temporaries that stay in cache): channel 0 straight into the
    # running choice, then each further channel replaces it where its v is strictly larger
    # (the strict scan R, G, B).
    gx = ws.get("gx", (B, h, w), dt, dev)
    gy = ws.get("gy", (B, h, w), dt, dev)
    best = ws.get("best", (B, h, w), dt, dev)
    t = ws.get("v2", (B, h, w), dt, dev)
    torch.sub(image[:, 0, 1:-1, 2:], image[:, 0, 1:-1, :-2], out=gx)
    torch.sub(image[:, 0, 2:, 1:-1], image[:, 0, :-2, 1:-1], out=gy)
    torch.mul(gx, gx, out=best)
    best += torch.mul(gy, gy, out=t)  # two roundings, as the reference (no fused multiply-add)
    if C == 1:
        return gx, gy, best
    dx = ws.get("dx", (B, h, w), dt, dev)
    dy = ws.get("dy", (B, h, w), dt, dev)
    v = ws.get("v", (B, h, w), dt, dev)
    take = ws.get("take", (B, h, w), dt, dev)
    for c in range(1, C):
        torch.sub(image[:, c, 1:-1, 2:], image[:, c, 1:-1, :-2], out=dx)
        torch.sub(image[:, c, 2:, 1:-1], image[:, c, :-2, 1:-1], out=dy)
        torch.mul(dx, dx, out=v)
        v += torch.mul(dy, dy, out=t)
        torch.gt(v, best, out=take)  # 1.0 / 0.0
        torch.lerp(gx, dx, take, out=gx)
        torch.lerp(gy, dy, take, out=gy)
        torch.maximum(best, v, out=best)
    return gx, gy, best


@lru_cache(maxsize=1)
def _check_kornia_kernel() -> None:
    """Fail loudly if kornia's unnormalised ``'diff'`` kernels ever stop being ``[-1, 0, 1]``."""
    k = get_spatial_gradient_kernel2d("diff", 1, dtype=torch.float64)
    want = torch.zeros(2, 3, 3, dtype=torch.float64)
    want[0, 1, 0], want[0, 1, 2], want[1, 0, 1], want[1, 2, 1] = -1.0, 1.0, -1.0, 1.0
    if not torch.equal(k, want):
        raise RuntimeError(f"kornia {kornia.__version__}: spatial_gradient's 'diff' kernels are {k.tolist()}, "
                           "not the [-1, 0, 1] pair the reference's gradients need")


def _diff(image: torch.Tensor) -> torch.Tensor:
    """``(B, C, 2, H − 2, W − 2)``: ``(dx, dy)`` of every channel at the interior pixels, by kornia.

    ``kornia.filters.spatial_gradient(mode="diff", normalized=False)`` correlates with the
    unscaled ``[-1, 0, 1]`` kernels (checked once): every output is one rounding of
    ``I(x+1) − I(x−1)`` (the other taps add exact zeros), i.e. the reference's difference
    with no factor ½, bit for bit in float32 and float64 (the tests hold it against the shifted
    slices). ``normalized=True`` would halve the taps; doubling back is exact except where a
    half underflows (subnormals), so the raw kernels are used. Its replicated border is cropped
    away. On CUDA, float32 convolutions run with TF32 off (TF32 rounds the pixels to 10 bits).
    """
    _check_kornia_kernel()
    if image.is_cuda and image.dtype == torch.float32:
        cd = torch.backends.cudnn
        with cd.flags(enabled=cd.enabled, benchmark=cd.benchmark, deterministic=cd.deterministic, allow_tf32=False):
            g = spatial_gradient(image, mode="diff", normalized=False)
    else:
        g = spatial_gradient(image, mode="diff", normalized=False)
    return g[..., 1:-1, 1:-1]


def _select_channel(g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(dx, dy, m2)`` ``(B, H − 2, W − 2)`` of the strongest channel of ``g`` ``(B, C, 2, h, w)``.

    ``v = dx·dx + dy·dy`` per channel (two roundings, as the reference); the strict scan R, G, B
    keeps a channel only where its ``v`` is strictly larger (a tie keeps the earlier one).
    Under autograd the winners are gathered, so the gradient reaches the chosen channel's
    pixels (the choice itself is piecewise constant); ``m2`` is the winner's ``v``.
    """
    dx, dy = g[:, :, 0], g[:, :, 1]
    v = dx * dx + dy * dy
    if g.shape[1] == 1:
        return dx[:, 0], dy[:, 0], v[:, 0]
    with torch.no_grad():
        best = v[:, 0].detach()
        pick = torch.zeros(best.shape, dtype=torch.long, device=g.device)
        for c in range(1, g.shape[1]):
            take = v[:, c] > best
            pick.masked_fill_(take, c)
            best = torch.where(take, v[:, c], best)
    pick = pick.unsqueeze(1)
    return (dx.gather(1, pick)[:, 0], dy.gather(1, pick)[:, 0], v.gather(1, pick)[:, 0])


def gradients(image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Centred-difference gradients of the interior pixels, strongest channel per pixel.

    Args:
        image: ``(B, C, H, W)`` float, C = 1 or 3 (colour values 0..255).

    Returns:
        ``(dx, dy)``, each ``(B, H - 2, W - 2)`` in the image's dtype: entry ``(b, i, j)``
        is pixel ``(y = i + 1, x = j + 1)``; ``dx = I(y, x+1) - I(y, x-1)`` (along columns),
        ``dy = I(y+1, x) - I(y-1, x)`` (down), no factor ½. For C = 3 the channel with the
        largest ``dx² + dy²`` wins, compared strictly in the order R, G, B (a tie keeps the
        earlier channel), as the reference does.

    The differences are ``kornia.filters.spatial_gradient`` (``mode="diff"``,
    ``normalized=False``; see :func:`_diff`). Differentiable: the gradient flows to the
    chosen channel's pixels. The pyramids' no-grad band kernel (``_gradients_sq``) and the C
    kernel compute the same numbers by shifted slices (the tests hold them equal, bit for bit).

    Example:
        >>> im = torch.zeros(1, 1, 3, 3, dtype=torch.float64)
        >>> im[0, 0, 1, 2] = 5.0
        >>> dx, dy = gradients(im)
        >>> float(dx[0, 0, 0]), float(dy[0, 0, 0])
        (5.0, 0.0)
    """
    dx, dy, _ = _select_channel(_diff(image))
    return dx, dy


def hog_from_gradients(
    dx: torch.Tensor, dy: torch.Tensor, height: int, width: int, sbin: int, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """HOG features from per-pixel gradients (the part of :func:`hog` after the gradients).

    Args:
        dx, dy: ``(B, H - 2, W - 2)`` gradients of the interior pixels (see :func:`gradients`);
            float64 for reference-exact orientation bins.
        height, width: the image size ``(H, W)``.
        sbin: cell size in pixels.
        dtype: dtype of the votes, normalisation and result (default: that of ``dx``).

    Returns:
        ``(B, 32, C-round(H/sbin) − 2, C-round(W/sbin) − 2)`` features; differentiable
        (``atlas.hog_graph``) where ``dx`` or ``dy`` requires grad.
    """
    layout = _atlas.make_layout(((int(height), int(width)),), int(sbin))
    dxc = _atlas.paste([dx.unsqueeze(1)], layout, offset=1)[:, 0]
    dyc = _atlas.paste([dy.unsqueeze(1)], layout, offset=1)[:, 0]
    return _atlas.hog_canvas(dxc, dyc, layout, dtype or dx.dtype)[0]


def hog_levels(images: list[torch.Tensor], sbin: int, dtype: torch.dtype) -> list[torch.Tensor]:
    """HOG of several images of different sizes in one batched pass (all pyramid levels at once).

    Args:
        images: ``(B, C, H_l, W_l)`` floating images (same B and C; float64 for exactness).
        sbin: cell size.
        dtype: dtype of the results.

    Returns:
        ``[hog(images[l], sbin) for l]`` computed together (see ``features/atlas.py``);
        differentiable where an image requires grad.
    """
    layout = _atlas.make_layout(tuple((int(x.shape[-2]), int(x.shape[-1])) for x in images), int(sbin))
    canvas = _atlas.paste([x.to(torch.float64) for x in images], layout)
    if _atlas.needs_graph(canvas):  # autograd: kornia's gradients of the canvas, differentiable votes
        return _atlas.hog_graph(*gradients(canvas), layout, dtype)
    feats = _atlas.native_hog(canvas, None, 0.0, layout, dtype)  # the C kernel, where it runs
    if feats is not None:
        return feats
    return _atlas.hog_bands([lambda r0, r1, ws: _gradients_sq(canvas[:, :, r0 : r1 + 2], ws)], layout, dtype)


def hog(image: torch.Tensor, sbin: int) -> torch.Tensor:
    """32-d Felzenszwalb HOG of a batch of images (the reference's ``features(im, sbin)``).

    Implements φ(I, p) of equation 2 (appearance feature of a part window).

    Args:
        image: ``(B, C, H, W)`` floating, C = 3 (colour, values 0..255; per pixel the channel
            with the largest gradient is used) or C = 1 (grey or depth; the reference
            replicates grey to 3 channels, which gives the same thing).
        sbin: cell size in pixels (4 or 8 in the published models).

    Returns:
        ``(B, 32, C-round(H/sbin) − 2, C-round(W/sbin) − 2)`` in the image's dtype. Output
        cell ``(i, j)`` covers pixels ``[(i+1)·sbin, (i+2)·sbin) × [(j+1)·sbin, (j+2)·sbin)``.
        Channels: 0..17 contrast-sensitive orientations (bin o ≈ o·20°, angle measured from
        +x towards +y, i.e. clockwise on screen), 18..26 insensitive, 27..30 texture, 31
        truncation (0 here).

    Differentiable: an ``image`` that requires grad gets gradients through the pixel
    differences, magnitudes, bilinear votes, block normalisation and the untruncated values
    (the channel and orientation-bin choices are piecewise constant); the result is the same,
    bit for bit, as without autograd (see ``atlas.hog_graph``).

    Raises:
        ValueError: wrong rank/channels, integer dtype, non-finite values, or an image too
            small for one output cell (needs C-round(H/sbin) ≥ 3 and likewise for W).

    Example:
        >>> f = hog(torch.rand(1, 3, 64, 48, dtype=torch.float64) * 255, 4)
        >>> tuple(f.shape)
        (1, 32, 14, 10)
    """
    sbin = _check(image, "image", sbin)
    B, C, H, W = image.shape
    # Discrete choices (channel, orientation bin) in float64 whatever the dtype: see atlas.py.
    dx, dy = gradients(image.to(torch.float64))
    return hog_from_gradients(dx, dy, H, W, sbin, dtype=image.dtype)


class HOG(torch.nn.Module):
    """``nn.Module`` twin of :func:`hog` with a fixed ``sbin``: ``(B, C, H, W) -> (B, 32, h, w)``."""

    def __init__(self, sbin: int = 4) -> None:
        super().__init__()
        self.sbin = int(sbin)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return hog(image, self.sbin)
