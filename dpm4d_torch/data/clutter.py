"""Generated person-free clutter images (training negatives that ship with the code).

Real person-free photos teach a detector to reject the edges of the world (bricks, text,
foliage, furniture); they cannot ship with the package. A dead-leaves image (occluding
shapes whose sizes follow a power law, the model whose statistics match natural images'
scale invariance) has edges at every scale and orientation. Here the leaves are discs,
boxes, polygons and long bars (limb-like edges, the hardest negatives of a part model),
filled flat, with stripes, a checkerboard or a ramp, then blurred and given sensor noise.

Everything is drawn with OpenCV's integer rasteriser from a NumPy generator seeded by
``(seed, index)``: the same images on every machine, image ``i`` independent of ``count``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

__all__ = ["clutter_image", "clutter_images"]

# leaf sizes (radius, pixels) follow p(r) ~ r**-3 between these (fractions of the short side)
_R_MIN, _R_MAX = 0.02, 0.4
_LEAVES = (600, 1200)


def _leaf_radius(rng: np.random.Generator, lo: float, hi: float) -> float:
    """Inverse CDF of the truncated r**-3 law (dead leaves' scale invariance)."""
    u = rng.random()
    return float((lo ** -2 - u * (lo ** -2 - hi ** -2)) ** -0.5)


def _colour(rng: np.random.Generator) -> np.ndarray:
    """An RGB colour: saturated, muted or grey, as in indoor scenes."""
    kind = rng.random()
    if kind < 0.25:
        return np.full(3, rng.uniform(0, 255))
    base = rng.uniform(0, 255, 3)
    if kind < 0.7:  # muted: pulled towards its own grey
        base = base.mean() + 0.4 * (base - base.mean())
    return base


def _fill(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A (h, w, 3) float texture: flat, stripes, checkerboard or linear ramp."""
    a, b = _colour(rng), _colour(rng)
    kind = rng.random()
    if kind < 0.5:
        return np.broadcast_to(a, (h, w, 3))
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    t = float(rng.uniform(0, math.pi))
    along = x * math.cos(t) + y * math.sin(t)
    if kind < 0.7:
        period = rng.uniform(3, 24)
        m = (np.floor(along / period) % 2)[..., None]
    elif kind < 0.8:
        period = rng.uniform(4, 20)
        across = -x * math.sin(t) + y * math.cos(t)
        m = ((np.floor(along / period) + np.floor(across / period)) % 2)[..., None]
    else:
        span = max(float(along.max() - along.min()), 1.0)
        m = ((along - along.min()) / span)[..., None]
    return a * (1 - m) + b * m


def _draw_leaf(rng: np.random.Generator, canvas: np.ndarray, r: float) -> tuple[int, int, int, int]:
    """Draw one leaf of radius ``r`` at a uniform centre into the zeroed uint8 ``canvas``;
    returns the clipped box ``(x0, y0, x1, y1)`` (exclusive ends) that holds it."""
    h, w = canvas.shape
    c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
    angle = float(rng.uniform(0, 180))
    kind = rng.random()
    if kind < 0.35:  # ellipse
        axes = (max(1, round(r)), max(1, round(r * rng.uniform(0.3, 1.0))))
        cv2.ellipse(canvas, c, axes, angle, 0, 360, 255, -1)
        reach = axes[0] + 1
    elif kind < 0.6:  # box
        box = ((float(c[0]), float(c[1])), (2 * r, 2 * r * float(rng.uniform(0.3, 1.0))), angle)
        cv2.fillPoly(canvas, [np.round(cv2.boxPoints(box)).astype(np.int32)], 255)
        reach = int(np.ceil(r * 1.5)) + 1
    elif kind < 0.8:  # bar: long and thin, a limb's or a table leg's edges
        length, thick = 2 * r * float(rng.uniform(1.5, 3.0)), max(2, round(r * rng.uniform(0.15, 0.4)))
        d = np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))]) * length / 2
        p, q = np.round(np.array(c) - d).astype(int), np.round(np.array(c) + d).astype(int)
        cv2.line(canvas, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), 255, thick)
        reach = int(np.ceil(length / 2)) + thick + 1
    else:  # irregular polygon
        n = int(rng.integers(3, 8))
        t = sorted(rng.uniform(0, 2 * math.pi, n).tolist())
        rad = (r * rng.uniform(0.4, 1.0, n)).tolist()
        pts = np.array([[c[0] + a * math.cos(b), c[1] + a * math.sin(b)] for a, b in zip(rad, t)])
        cv2.fillPoly(canvas, [np.round(pts).astype(np.int32)], 255)
        reach = int(np.ceil(r)) + 1
    return max(0, c[0] - reach), max(0, c[1] - reach), min(w, c[0] + reach + 1), min(h, c[1] + reach + 1)


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur (edges replicated) as element-wise NumPy sums in a fixed tap
    order: the same bits on every CPU, which a SIMD filter's summation order would not give."""
    r = max(1, math.ceil(3 * sigma))
    taps = [math.exp(-0.5 * (k / sigma) ** 2) for k in range(-r, r + 1)]
    total = math.fsum(taps)
    taps = [t / total for t in taps]
    for axis in (0, 1):
        pad = [(0, 0)] * img.ndim
        pad[axis] = (r, r)
        p = np.pad(img, pad, mode="edge")
        n = img.shape[axis]
        out = np.zeros_like(img)
        for k, t in enumerate(taps):
            out += t * np.take(p, np.arange(k, k + n), axis=axis)
        img = out
    return img


def clutter_image(height: int, width: int, seed: int = 0, index: int = 0) -> torch.Tensor:
    """One dead-leaves clutter image.

    Args:
        height, width: size in pixels (>= 8 each).
        seed, index: the image is a function of both (ints >= 0).

    Returns:
        ``(3, height, width)`` uint8 RGB.

    Example:
        >>> im = clutter_image(60, 80, seed=3)
        >>> im.shape, im.dtype
        (torch.Size([3, 60, 80]), torch.uint8)
        >>> bool((im == clutter_image(60, 80, seed=3)).all())
        True
    """
    for name, v, lo in (("height", height, 8), ("width", width, 8), ("seed", seed, 0), ("index", index, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"clutter_image: {name}: expected an integer >= {lo}, got {v!r}")
    h, w = int(height), int(width)
    rng = np.random.default_rng([int(seed), int(index), 0xC1A77E])
    img = np.array(_fill(rng, h, w), dtype=np.float64)
    short = min(h, w)
    lo, hi = max(1.5, _R_MIN * short), max(2.0, _R_MAX * short)
    canvas = np.zeros((h, w), np.uint8)
    for _ in range(int(rng.integers(*_LEAVES))):  # painter's order: later leaves occlude
        x0, y0, x1, y1 = _draw_leaf(rng, canvas, _leaf_radius(rng, lo, hi))
        if x1 <= x0 or y1 <= y0:
            continue
        mask = canvas[y0:y1, x0:x1] > 0
        patch = img[y0:y1, x0:x1]
        patch[mask] = _fill(rng, y1 - y0, x1 - x0)[mask]
        canvas[y0:y1, x0:x1] = 0
    img = _blur(img, float(rng.uniform(0.3, 1.2)))  # optics: no edge is a perfect step
    img += rng.normal(0.0, float(rng.uniform(1.0, 5.0)), img.shape)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return torch.from_numpy(np.ascontiguousarray(out.transpose(2, 0, 1)))


def clutter_images(count: int, height: int = 240, width: int = 320, seed: int = 0) -> list[torch.Tensor]:
    """``count`` clutter images (:func:`clutter_image` with ``index`` 0 .. count - 1).

    Returns:
        a list of ``(3, height, width)`` uint8 RGB tensors.
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        raise ValueError(f"clutter_images: count: expected an integer >= 0, got {count!r}")
    return [clutter_image(height, width, seed, i) for i in range(int(count))]
