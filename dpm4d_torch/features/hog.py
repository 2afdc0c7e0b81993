"""The 32-dimensional Felzenszwalb HOG, exactly as the pose-release reference computes it.

Implements the appearance feature φ(I, p) of equation 2 of the paper (Yang & Ramanan's
``features(im, sbin)``), batched: 18 contrast-sensitive orientation channels, 9
contrast-insensitive ones, 4 texture (gradient energy) channels and 1 truncation channel
(0 inside the image; the pyramid sets it to 1 in its padding).

The reference's arithmetic is kept where it decides a discrete choice (see
``../shared/docs/fmp-reference.md``, "Exactness details"): the 4-decimal unit-vector table,
the strict first-wins orientation scan, the strict R, G, B channel choice, the clamped
pixel reads with unclamped votes, the texture normaliser order and the C-round of cells.
In float64 this reproduces the reference to rounding (the oracle test asks for 1e-6);
float32 runs the same algorithm in float32.

Coordinates: pixels 0-based, x right (columns, W), y down (rows, H). The histogram cell
``c`` covers pixels ``[c·sbin, (c+1)·sbin)``; the output drops the 1-cell border, so output
cell ``(i, j)`` is histogram cell ``(i + 1, j + 1)``.
"""

from __future__ import annotations

import math

import torch
import kornia.filters as KF

from dpm4d_torch._validation import check_image, check_image_size, check_int

__all__ = ["hog", "hog_cells", "gradients", "hog_from_gradients", "HOG", "NUM_FEATURES", "TRUNCATION_CHANNEL"]

NUM_FEATURES = 32
"""Channels of the HOG map: 18 sensitive, 9 insensitive, 4 texture, 1 truncation."""

TRUNCATION_CHANNEL = 31
"""0-based index of the truncation channel (feature 32 of the reference)."""

# The reference's 4-decimal unit vectors (cos, sin of k·20°), not exact cos/sin.
_UU = (1.0000, 0.9397, 0.7660, 0.5000, 0.1736, -0.1736, -0.5000, -0.7660, -0.9397)
_VV = (0.0000, 0.3420, 0.6428, 0.8660, 0.9848, 0.9848, 0.8660, 0.6428, 0.3420)
_EPS = 1e-4
_TEXTURE = 0.2357


def _cround(x: float) -> int:
    """C ``round``: halves away from zero (Python's ``round`` rounds halves to even)."""
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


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
    """
    B, C, H, W = image.shape
    k = torch.zeros(2, 3, 3, dtype=image.dtype, device=image.device)
    k[0, 1, 0], k[0, 1, 2] = -1.0, 1.0  # d/dx
    k[1, 0, 1], k[1, 2, 1] = -1.0, 1.0  # d/dy
    # filter2d with a (2, 3, 3) kernel wants a batch of 2; fold (B·C) into channels instead.
    flat = image.reshape(1, B * C, H, W)
    dx = KF.filter2d(flat, k[0:1], padding="valid").reshape(B, C, H - 2, W - 2)
    dy = KF.filter2d(flat, k[1:2], padding="valid").reshape(B, C, H - 2, W - 2)
    if C == 1:
        return dx[:, 0], dy[:, 0]
    v = dx * dx + dy * dy
    bdx, bdy, bv = dx[:, 0], dy[:, 0], v[:, 0]
    for c in range(1, C):
        take = v[:, c] > bv
        bv = torch.where(take, v[:, c], bv)
        bdx = torch.where(take, dx[:, c], bdx)
        bdy = torch.where(take, dy[:, c], bdy)
    return bdx, bdy


def _orientation(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """The reference's orientation bin (0..17) of each gradient, as ``int64``.

    The reference scans o = 0..8 keeping a running best from 0: ``dot > best`` takes bin o,
    else ``-dot > best`` takes bin o + 9, strictly. Since best ≥ 0 only one of the two can
    fire, so this is the first arg-max of ``|dot_o|`` (bin o + 9 when ``dot_o < 0``); an
    all-zero gradient gives bin 0. ``dot = cos_o·dx + sin_o·dy`` is formed as two products
    and one sum, as there.
    """
    uu = torch.tensor(_UU, dtype=dx.dtype, device=dx.device).view(9, *([1] * dx.dim()))
    vv = torch.tensor(_VV, dtype=dx.dtype, device=dx.device).view(9, *([1] * dx.dim()))
    dots = uu * dx.unsqueeze(0) + vv * dy.unsqueeze(0)  # (9, ...)
    o = dots.abs().argmax(dim=0, keepdim=True)  # first maximal index (documented torch behaviour)
    neg = torch.gather(dots, 0, o) < 0
    return (o + 9 * neg.long()).squeeze(0)


def _axis_weights(sbin: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Bilinear vote weights per pixel phase: ``(sbin, 3)`` for cell shifts (−1, 0, +1).

    Pixel ``p = k·sbin + j`` has ``xp = (p + 0.5)/sbin − 0.5``; it votes ``1 − f`` to cell
    ``floor(xp)`` and ``f`` to ``floor(xp) + 1`` with ``f = xp − floor(xp)``; relative to
    block ``k`` these cells are at shift ``floor(xp) − k ∈ {−1, 0}`` and one more.
    """
    w = torch.zeros(sbin, 3, dtype=torch.float64)
    for j in range(sbin):
        xp = (j + 0.5) / sbin - 0.5
        fl = math.floor(xp)
        f = xp - fl
        w[j, fl + 1] += 1.0 - f  # shift fl  -> column fl + 1
        w[j, fl + 2] += f  # shift fl + 1
    return w.to(dtype=dtype, device=device)


def _votes(m: torch.Tensor, sbin: int, wts: torch.Tensor) -> torch.Tensor:
    """Bilinear votes along the last axis: ``(..., n·sbin) -> (..., n)`` cells.

    ``wts[j, s]`` is the weight that phase ``j`` of block ``k`` gives to cell ``k + s − 1``;
    votes that leave the grid ``0..n−1`` are dropped, as in the reference.
    """
    n = m.shape[-1] // sbin
    p = torch.matmul(m.reshape(*m.shape[:-1], n, sbin), wts)  # (..., n, 3)
    out = p[..., 1].clone()
    if n > 1:
        out[..., :-1] += p[..., 1:, 0]  # block k+1, shift −1 -> cell k
        out[..., 1:] += p[..., :-1, 2]  # block k−1, shift +1 -> cell k
    return out


def hog_from_gradients(dx: torch.Tensor, dy: torch.Tensor, height: int, width: int, sbin: int) -> torch.Tensor:
    """HOG features from per-pixel gradients (the part of :func:`hog` after the gradients).

    Args:
        dx, dy: ``(B, H - 2, W - 2)`` gradients of the interior pixels (see :func:`gradients`).
        height, width: the image size ``(H, W)``.
        sbin: cell size in pixels.

    Returns:
        ``(B, 32, C-round(H/sbin) − 2, C-round(W/sbin) − 2)`` features, dtype of ``dx``.
    """
    B = dx.shape[0]
    hc, wc = hog_cells(height, width, sbin)
    dtype, device = dx.dtype, dx.device
    mag = torch.sqrt(dx * dx + dy * dy)
    obin = _orientation(dx, dy)
    # Virtual pixels 1 .. cells·sbin − 2 read the (clamped) pixel min(p, dim − 2).
    iy = torch.clamp(torch.arange(1, hc * sbin - 1, device=device), max=height - 2) - 1
    ix = torch.clamp(torch.arange(1, wc * sbin - 1, device=device), max=width - 2) - 1
    if iy.numel() != height - 2 or int(iy[-1]) != height - 3:
        mag, obin = mag.index_select(1, iy), obin.index_select(1, iy)
    if ix.numel() != width - 2 or int(ix[-1]) != width - 3:
        mag, obin = mag.index_select(2, ix), obin.index_select(2, ix)
    # One-hot magnitude map on the full virtual grid 0 .. cells·sbin − 1 (border pixels vote 0).
    m = torch.zeros(B, 18, hc * sbin, wc * sbin, dtype=dtype, device=device)
    m[:, :, 1:-1, 1:-1].scatter_(1, obin.unsqueeze(1), mag.unsqueeze(1))
    wts = _axis_weights(sbin, dtype, device)
    h = _votes(m, sbin, wts)  # (B, 18, hc·sbin, wc)
    hist = _votes(h.transpose(2, 3), sbin, wts).transpose(2, 3)  # (B, 18, hc, wc)
    return _normalise(hist)


def _normalise(hist: torch.Tensor) -> torch.Tensor:
    """Block normalisation and truncation of ``(B, 18, hc, wc)`` histograms -> ``(B, 32, hc−2, wc−2)``."""
    B, _, hc, wc = hist.shape
    s = hist[:, :9] + hist[:, 9:]
    energy = (s * s).sum(1)  # (B, hc, wc)
    blk = energy[:, :-1, :-1] + energy[:, 1:, :-1] + energy[:, :-1, 1:] + energy[:, 1:, 1:]
    nrm = 1.0 / torch.sqrt(blk + _EPS)  # (B, hc−1, wc−1): block starting at (r, c)
    oh, ow = hc - 2, wc - 2
    # n1..n4: blocks at (r, c), (r−1, c), (r, c−1), (r−1, c−1) for histogram cell (r, c) = (i+1, j+1).
    n = torch.stack(
        [nrm[:, 1:, 1:], nrm[:, :-1, 1:], nrm[:, 1:, :-1], nrm[:, :-1, :-1]], dim=1
    )[:, :, None]  # (B, 4, 1, oh, ow)
    src = hist[:, :, 1 : hc - 1, 1 : wc - 1].unsqueeze(1)  # (B, 1, 18, oh, ow)
    ssum = s[:, :, 1 : hc - 1, 1 : wc - 1].unsqueeze(1)  # (B, 1, 9, oh, ow)
    hs = torch.clamp(src * n, max=0.2)  # (B, 4, 18, oh, ow)
    hi = torch.clamp(ssum * n, max=0.2)
    out = torch.empty(B, NUM_FEATURES, oh, ow, dtype=hist.dtype, device=hist.device)
    out[:, 0:18] = 0.5 * hs.sum(1)
    out[:, 18:27] = 0.5 * hi.sum(1)
    out[:, 27:31] = _TEXTURE * hs.sum(2)
    out[:, 31] = 0.0
    return out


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
    dx, dy = gradients(image)
    return hog_from_gradients(dx, dy, H, W, sbin)


class HOG(torch.nn.Module):
    """``nn.Module`` twin of :func:`hog` with a fixed ``sbin``: ``(B, C, H, W) -> (B, 32, h, w)``."""

    def __init__(self, sbin: int = 4) -> None:
        super().__init__()
        self.sbin = int(sbin)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return hog(image, self.sbin)
