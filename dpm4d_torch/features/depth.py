"""Depth as a feature channel: HOG of a registered depth map, with holes that make no edges.

The depth term φ(I_depth, p) of equation 2 of the paper. Depth is in millimetres, 0 = no
reading (Kinect holes: shadows, out of range, specular surfaces), already registered to the
RGB frame (``geometry.registration``).

How missing depth is treated (so that holes make no false edges):

1. **Fill**: holes are filled from their valid neighbours by normalised convolution,
   ``fill_iterations`` times: each round, every still-missing pixel with at least one
   filled pixel in its ``(2r+1)²`` window (``r = fill_radius``) takes the mean of those
   pixels. Valid readings are never changed. A hole inside a flat plane is filled with
   exactly the plane's depth (a mean of equal values), so it makes no gradient at all; a
   hole on a slope gets a smooth interpolation. The fill runs once, at the resolution of
   the input frame: the pyramid fills before it resamples (``Backbone.prepare_depth``), so
   its level 0 equals :func:`depth_hog` of the frame and the coarser levels see the
   filled depth, resampled hole-aware (remaining holes stay holes).
2. **Mask**: pixels still missing after the fill (large holes) take part in no gradient:
   ``dx`` is set to 0 where either horizontal neighbour is missing, ``dy`` where either
   vertical neighbour is; the border between a large hole and valid depth therefore votes
   nothing instead of a spurious depth-to-zero step.
3. **Scale**: gradients are taken of ``depth_scale · depth`` (grey levels per mm, default
   0.25, i.e. 4 mm per grey level): a 1 m occlusion step then is a 250-level step, the size
   of a full-contrast RGB edge (0..255), and a body surface sloping by 10 mm per pixel is
   2.5 levels. HOG's block normalisation makes the features almost independent of this
   factor (it matters only against the 1e-4 in the normaliser); it is there so that depth
   and RGB gradient magnitudes live in the same range for any learned use.

Resampling for the pyramid is hole-aware: ``resize``/``reduce`` of ``depth·valid`` divided by
the same of ``valid``; an output sample with no valid support is 0 (a hole). Holes therefore
never bleed into valid depth as zeros.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from dpm4d_torch._validation import check_depth, check_image_size, check_int
from dpm4d_torch.features import hog as _hog
from dpm4d_torch.features import resample as _rs
from dpm4d_torch.features import atlas as _atlas, native as _native

__all__ = [
    "DEFAULT_DEPTH_SCALE",
    "fill_holes",
    "depth_gradients",
    "depth_hog",
    "resize_depth",
    "reduce_depth",
    "missing_fraction",
    "DepthHOG",
]

DEFAULT_DEPTH_SCALE = 0.25
"""Grey levels per millimetre used for depth gradients (1 m step ≈ a 250-level RGB edge)."""


def _box_sum(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Sums over ``(2r+1)²`` windows (zero outside), separable, rows then columns, by slices.

    Not ``kornia.filters.box_blur``: a convolution's sum order is not the fixed order the
    sparse fill and the C kernel reproduce bit for bit (and it would divide by the area)."""
    k = 2 * radius + 1
    p = F.pad(x, (radius, radius, radius, radius))
    H, W = x.shape[-2:]
    a = p[..., :, 0:W].clone()
    for o in range(1, k):
        a += p[..., :, o : o + W]
    b = a[..., 0:H, :].clone()
    for o in range(1, k):
        b += a[..., o : o + H, :]
    return b


_SPARSE_FILL = 0.25  # at most this fraction of holes: window sums at the holes only
_GATHER_COST = 3  # a gathered window pixel costs about this many dense row-sum additions


def _sparse_fill(d: torch.Tensor, v: torch.Tensor, holes: torch.Tensor, iterations: int,
                 radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The remaining ``iterations`` of :func:`_fill_holes` at the holes only (few holes).

    The same window sums as :func:`_box_sum`, in its order: the row sums of every window
    (columns in order) densely, as its first pass (or, once few holes are left, of the holes'
    windows only, from their pixels), then at the holes only the sum of the window's
    ``2r + 1`` row sums in order; the same update, on one zero-padded
    ``(B, 2, H + 2r, W + 2r)`` copy of ``(d, v)`` updated in place. Bit-identical to the dense
    rounds. ``holes``: flat indices ``(b·H + y)·W + x`` of the missing pixels. Returns
    ``(d, v)`` ``(B, 1, H, W)``.
    """
    B, _, H, W = d.shape
    k = 2 * radius + 1
    Hp, Wp = H + 2 * radius, W + 2 * radius
    p = F.pad(torch.cat([d, v], dim=1), (radius, radius, radius, radius))  # (B, 2, Hp, Wp)
    flat = p.view(-1)
    rows = None  # window row sums (B, 2, Hp, W), dense rounds only
    dev = d.device
    offs = (torch.arange(2, device=dev)[:, None] * Hp + torch.arange(k, device=dev)[None, :]).reshape(-1) * W
    b = torch.div(holes, H * W, rounding_mode="floor")
    yx = holes - b * (H * W)
    y = torch.div(yx, W, rounding_mode="floor")
    x = yx - y * W
    at = (b * 2 * Hp + y) * W + x  # rows[b, 0, y, x]: the window's first row sum
    corner = (b * 2 * Hp + y) * Wp + x  # p[b, 0, y, x]: the window's first pixel
    centre = corner + radius * Wp + radius  # p[b, 0, y + r, x + r]
    # (channel, row, column) offsets of a window's pixels in the flat padded copy
    woffs = ((torch.arange(2, device=dev)[:, None, None] * Hp + torch.arange(k, device=dev)[None, :, None]) * Wp
             + torch.arange(k, device=dev)[None, None, :]).reshape(-1)
    for _ in range(iterations):
        if at.numel() * k * k * _GATHER_COST < Hp * W * (k - 1):
            # Few holes left: their windows' row sums from the windows' own pixels (a gather
            # costs ~3 dense adds), the same sums in the same order as the dense pass.
            g = flat[corner[:, None] + woffs[None, :]].view(-1, 2, k, k)
            vals = g[..., 0] + g[..., 1]
            for o in range(2, k):
                vals = vals + g[..., o]
        else:
            if rows is None:
                rows = torch.empty(B, 2, Hp, W, dtype=d.dtype, device=d.device)
            torch.add(p[..., 0:W], p[..., 1 : 1 + W], out=rows)
            for o in range(2, k):
                rows += p[..., o : o + W]
            vals = rows.view(-1)[at[:, None] + offs[None, :]].view(-1, 2, k)
        tot = vals[..., 0]
        for oy in range(1, k):
            tot = tot + vals[..., oy]
        num, den = tot[:, 0], tot[:, 1]
        grow = (den > 0).to(d.dtype)
        if not bool(grow.any()):
            break
        flat[centre] = flat[centre] + grow * (num / (den + (den == 0).to(den.dtype)))
        flat[centre + Hp * Wp] = flat[centre + Hp * Wp] + grow
        left = (grow == 0).nonzero().squeeze(1)  # still missing: the next round's holes
        if left.numel() == 0:
            break
        at, corner, centre = at[left], corner[left], centre[left]
    inner = p[:, :, radius : radius + H, radius : radius + W]
    return inner[:, :1].contiguous(), inner[:, 1:].contiguous()


def _fill_holes(depth: torch.Tensor, iterations: int, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Fill without checks."""
    v = (depth > 0).to(depth.dtype)
    d = depth * v
    if _native.usable(depth):  # the C kernel: the same rounds, sums and order
        d, v = d.contiguous(), v.contiguous()
        _native.fill_holes(d, v, iterations, radius)
        return d, v > 0
    B, _, H, W = depth.shape
    for it in range(iterations):
        if bool(v.min() > 0):
            break
        if not (depth.requires_grad and torch.is_grad_enabled()):
            holes = (v.reshape(-1) == 0).nonzero().squeeze(1)
            if holes.numel() <= _SPARSE_FILL * v.numel():
                # Few holes: the same sums and update at the holes only (elsewhere grow = 0
                # and the dense update adds exactly 0), for all remaining rounds.
                d, v = _sparse_fill(d, v, holes, iterations - it, radius)
                break
        # Window sums: a hole amid equal (integer mm) depths gets exactly that depth.
        sums = _box_sum(torch.cat([d, v], dim=1), radius)
        num, den = sums[:, :1], sums[:, 1:]
        grow = ((v == 0) & (den > 0)).to(d.dtype)
        if not bool(grow.any()):
            break
        # d and v are 0 where grow holds, so adding is exact; den counts pixels (>= 1 there).
        d = d + grow * (num / (den + (den == 0).to(den.dtype)))
        v = v + grow
    return d, v > 0


def fill_holes(
    depth: torch.Tensor, iterations: int = 4, radius: int = 2
) -> tuple[torch.Tensor, torch.Tensor]:
    """Fill depth holes from valid neighbours by repeated normalised convolution.

    Args:
        depth: ``(B, 1, H, W)`` floating millimetres, 0 = no reading.
        iterations: rounds of growth (each grows the filled area by ``radius`` pixels).
        radius: half-size of the square averaging window.

    Returns:
        ``(filled, known)``: ``filled`` ``(B, 1, H, W)`` mm, equal to ``depth`` where it was
        valid; ``known`` ``(B, 1, H, W)`` bool, ``False`` where a pixel is still missing.
    """
    check_depth(depth, "depth")
    iterations = check_int(iterations, "iterations", minimum=0)
    radius = check_int(radius, "radius", minimum=1)
    return _fill_holes(depth, iterations, radius)


def _masked_gradients(filled: torch.Tensor, depth_scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Step 2-3: gradients of ``depth_scale · filled``, 0 across missing pixels (``filled == 0``)."""
    dx, dy = _hog.gradients(filled * depth_scale)
    k = (filled > 0)[:, 0]
    okx = k[:, 1:-1, :-2] & k[:, 1:-1, 2:]
    oky = k[:, :-2, 1:-1] & k[:, 2:, 1:-1]
    return dx * okx.to(dx.dtype), dy * oky.to(dy.dtype)


def _masked_gradients_sq(filled: torch.Tensor, depth_scale: float, ws) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`_masked_gradients` and ``m2 = dx·dx + dy·dy`` in workspace buffers (band kernel).

    The same operations (a product with the 0/1 mask instead of with the bool mask cast to
    the dtype: the same numbers), into scratch tensors of ``ws``
    (:class:`dpm4d_torch.features.scratch.Workspace`). ``(B, 1, H, W)`` -> three ``(B, H − 2, W − 2)``.
    """
    B, _, H, W = filled.shape
    h, w = H - 2, W - 2
    dt, dev = filled.dtype, filled.device
    s = torch.mul(filled[:, 0], depth_scale, out=ws.get("ds", (B, H, W), dt, dev))
    dx = torch.sub(s[:, 1:-1, 2:], s[:, 1:-1, :-2], out=ws.get("dx", (B, h, w), dt, dev))
    dy = torch.sub(s[:, 2:, 1:-1], s[:, :-2, 1:-1], out=ws.get("dy", (B, h, w), dt, dev))
    k = torch.gt(filled[:, 0], 0.0, out=s)  # 1.0 where known (s is no longer needed)
    ok = ws.get("ok", (B, h, w), dt, dev)
    dx *= torch.mul(k[:, 1:-1, :-2], k[:, 1:-1, 2:], out=ok)
    dy *= torch.mul(k[:, :-2, 1:-1], k[:, 2:, 1:-1], out=ok)
    m2 = torch.mul(dx, dx, out=ws.get("v", (B, h, w), dt, dev))
    m2 += torch.mul(dy, dy, out=ok)
    return dx, dy, m2


def _depth_gradients(depth, depth_scale, iterations, radius):
    """Steps 1-3 without checks."""
    filled, _ = _fill_holes(depth, iterations, radius)
    return _masked_gradients(filled, depth_scale)


def depth_gradients(
    depth: torch.Tensor,
    depth_scale: float = DEFAULT_DEPTH_SCALE,
    fill_iterations: int = 4,
    fill_radius: int = 2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Hole-aware centred-difference gradients of a depth map (steps 1-3 of the module doc).

    Args:
        depth: ``(B, 1, H, W)`` floating millimetres, 0 = no reading.
        depth_scale: grey levels per millimetre.
        fill_iterations, fill_radius: see :func:`fill_holes`.

    Returns:
        ``(dx, dy)`` each ``(B, H − 2, W − 2)`` in grey levels (entry ``(i, j)`` is pixel
        ``(i + 1, j + 1)``), as :func:`dpm4d_torch.features.hog.gradients`.
    """
    check_depth(depth, "depth")
    check_image_size(depth, "depth", 3, 3, "centred differences")
    return _depth_gradients(depth, float(depth_scale), check_int(fill_iterations, "fill_iterations", minimum=0),
                            check_int(fill_radius, "fill_radius", minimum=1))


def depth_hog(
    depth: torch.Tensor,
    sbin: int,
    *,
    depth_scale: float = DEFAULT_DEPTH_SCALE,
    fill_iterations: int = 4,
    fill_radius: int = 2,
) -> torch.Tensor:
    """32-d HOG of a depth map, holes filled and masked (φ(I_depth, p) of equation 2).

    Args:
        depth: ``(B, 1, H, W)`` floating millimetres, 0 = no reading, registered to RGB.
        sbin: cell size in pixels.
        depth_scale: grey levels per millimetre (module doc, step 3).
        fill_iterations, fill_radius: hole filling (module doc, step 1).

    Returns:
        ``(B, 32, C-round(H/sbin) − 2, C-round(W/sbin) − 2)``, the same cell grid and channel
        layout as :func:`dpm4d_torch.features.hog.hog` of the RGB image of that size.

    Differentiable: a ``depth`` that requires grad gets gradients through the fill (a hole's
    filled value is the mean of its valid neighbours), the masked differences and the HOG
    (:func:`dpm4d_torch.features.hog.hog`); holes themselves get none. The same bits as without
    autograd.

    Raises:
        ValueError: not ``(B, 1, H, W)`` floating, NaN/inf or negative depth, too small.
    """
    sbin = _hog._check(depth, "depth", sbin, channels=(1,))
    check_depth(depth, "depth")
    if isinstance(depth_scale, bool) or not isinstance(depth_scale, (int, float)) or not depth_scale > 0:
        raise ValueError(f"depth_scale: expected a positive number (grey levels per mm), got {depth_scale!r}")
    it = check_int(fill_iterations, "fill_iterations", minimum=0)
    rad = check_int(fill_radius, "fill_radius", minimum=1)
    H, W = depth.shape[-2:]
    # As for RGB: the fill, gradients and orientation bins in float64 whatever the dtype.
    dx, dy = _depth_gradients(depth.to(torch.float64), float(depth_scale), it, rad)
    return _hog.hog_from_gradients(dx, dy, H, W, sbin, dtype=depth.dtype)


def _masked(fn, depth: torch.Tensor, *args) -> torch.Tensor:
    """``fn(d·v) / fn(v)`` (0 where ``fn(v) = 0``) for a linear resampler ``fn``, one call for both."""
    valid = (depth > 0).to(depth.dtype)
    B, C = depth.shape[:2]
    both = fn(torch.cat([depth * valid, valid], dim=1), *args)
    num, den = both[:, :C], both[:, C:]
    # Where no valid sample contributes, num = 0 exactly and the result is 0.
    return num / (den + (den <= 0).to(den.dtype))


def resize_depth(depth: torch.Tensor, scale: float) -> torch.Tensor:
    """Hole-aware area-averaging resize: the mean of the valid readings under each output pixel.

    Args:
        depth: ``(B, 1, H, W)`` floating mm, 0 = no reading.
        scale: ``0 < scale <= 1``.

    Returns:
        ``(B, 1, C-round(H·s), C-round(W·s))`` mm: ``resize(d·v) / resize(v)`` with ``v`` the
        valid mask (weights of :func:`dpm4d_torch.features.resample.resize`); 0 where no
        valid reading contributes.
    """
    check_depth(depth, "depth")
    scale = _rs.check_scale(depth, "depth", scale)
    return _masked(_rs._resize, depth, scale)


def reduce_depth(depth: torch.Tensor) -> torch.Tensor:
    """Hole-aware 5-tap reduce: ``reduce(d·v) / reduce(v)``, 0 where no valid support.

    Args:
        depth: ``(B, 1, H, W)`` floating mm, ``H, W >= 5``.

    Returns:
        ``(B, 1, C-round(H/2), C-round(W/2))`` mm.
    """
    check_depth(depth, "depth")
    check_image_size(depth, "depth", 5, 5, "reduce's edge formulas need at least 5 samples per axis")
    return _masked(_rs._reduce, depth)


def _missing_fraction_canvas(depth_canvas: torch.Tensor, layout) -> list[torch.Tensor]:
    """Per output cell of every level packed in ``depth_canvas`` (``features/atlas.py``), the
    fraction of its ``sbin × sbin`` pixels with no depth (0). ``(B, 1, CH, CW)`` -> one
    ``(B, 1, hc_l − 2, wc_l − 2)`` float64 tensor per level; canvas pixels outside a level's
    image (a partial last cell) count as missing, as the image's border does in the padding."""
    s = int(layout.sbin)
    miss = F.avg_pool2d((depth_canvas <= 0).to(torch.float64), s, s)  # canvas and origins: multiples of sbin
    out = []
    for (hc, wc), (oy, ox) in zip(layout.cells, layout.origins):
        cy, cx = oy // s + 1, ox // s + 1  # output cell (0, 0) is histogram cell (1, 1)
        out.append(miss[:, :, cy : cy + hc - 2, cx : cx + wc - 2])
    return out


def missing_fraction(depth: torch.Tensor, sbin: int) -> torch.Tensor:
    """The fraction of each HOG cell's pixels with no depth reading (the depth-coverage feature).

    HOG of depth is (near) zero both on a flat surface and where there is no depth at all
    (outside the MSER foreground, in large holes), so a part template cannot tell "no body
    here" from "smooth body here"; this feature can. ``HogRGBDBackbone(missing_channel=True)``
    puts it in depth's truncation channel (63), which HOG leaves 0 inside the image and the
    pyramid sets to 1 in its padding (outside the image: no depth either).

    Args:
        depth: ``(B, 1, H, W)`` floating mm, 0 = no reading (pass filled depth to count only
            the holes that filling leaves).
        sbin: cell size in pixels.

    Returns:
        ``(B, 1, C-round(H/sbin) − 2, C-round(W/sbin) − 2)`` in ``depth``'s dtype, values in
        ``[0, 1]`` (multiples of ``1/sbin²``): output cell ``(i, j)`` covers pixels
        ``[(i+1)·sbin, (i+2)·sbin) × [(j+1)·sbin, (j+2)·sbin)``, the HOG grid with its 1-cell
        border dropped; pixels of a partial last cell beyond the image count as missing.
    """
    sbin = _hog._check(depth, "depth", sbin, channels=(1,))
    check_depth(depth, "depth")
    layout = _atlas.make_layout(((int(depth.shape[-2]), int(depth.shape[-1])),), sbin)
    canvas = _atlas.paste([depth.to(torch.float64)], layout)
    return _missing_fraction_canvas(canvas, layout)[0].to(depth.dtype)


class DepthHOG(torch.nn.Module):
    """``nn.Module`` twin of :func:`depth_hog`: ``(B, 1, H, W) mm -> (B, 32, h, w)``."""

    def __init__(self, sbin: int = 4, depth_scale: float = DEFAULT_DEPTH_SCALE, fill_iterations: int = 4,
                 fill_radius: int = 2) -> None:
        super().__init__()
        self.sbin = int(sbin)
        self.depth_scale = float(depth_scale)
        self.fill_iterations = int(fill_iterations)
        self.fill_radius = int(fill_radius)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return depth_hog(depth, self.sbin, depth_scale=self.depth_scale, fill_iterations=self.fill_iterations,
                         fill_radius=self.fill_radius)
