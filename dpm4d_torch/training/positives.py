"""Positive examples: part boxes from labelled joints, flips and small rotations, label placements.

Positives of the flexible-mixtures-of-parts training (fmp-reference "Training"): each
labelled person gives part points (the model skeleton's mapping of the dataset's joints,
midpoints where the model needs them, done by ``model.skeleton.Skeleton.part_points``),
one box per part whose side is a fixed fraction of the person's size, and augmented
copies: a left/right mirror (image flipped, points mirrored, parts swapped through the
skeleton's flip permutation) and rotations by small angles (±7.5°, ±15°), so that one
frame gives 10 positives as the reference's 100 PARSE images give 1000.

Conventions: images ``(C, H, W)`` (one example) or ``(B, C, H, W)``; points ``(P, 2)``
pixels ``(x, y)``, 0-based, x right, y down; boxes ``(P, 4)`` ``x1 y1 x2 y2`` 0-based
inclusive pixel coordinates (area ``(x2 - x1 + 1)·(y2 - y1 + 1)``, the reference's
convention); angles in degrees, positive = counter-clockwise as seen on the screen.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = [
    "box_size_from_joints",
    "part_boxes",
    "box_iou",
    "flip_example",
    "rotate_example",
    "augment_example",
    "label_placement",
    "overlap_masks",
    "background_boxes",
    "warp_crop",
    "crop_inside",
    "pad_beyond_frame",
    "occlude_lower_body",
    "DEFAULT_ANGLES",
]

#: The rotation angles of the augmentation (degrees), besides 0.
DEFAULT_ANGLES = (-15.0, -7.5, 7.5, 15.0)


def box_size_from_joints(joints: torch.Tensor, fraction: float, visible: torch.Tensor | None = None) -> torch.Tensor:
    """Side of the square part boxes of a person: ``fraction · max(width, height)`` of its joint box.

    The reference sizes part boxes relative to the body; a fixed fraction of the joint
    box's larger side does the same for any skeleton.

    Args:
        joints: ``(N, J, 2)`` pixels (x, y).
        fraction: e.g. 0.2.
        visible: optional ``(N, J)`` bool, the joints to use (all where None).

    Returns:
        ``(N,)`` box sides in pixels, same dtype as ``joints``.
    """
    joints = check_tensor(joints, "joints", ["N", "J", 2], floating=True)
    check_positive(fraction, "fraction")
    if visible is None:
        visible = torch.ones(joints.shape[:2], dtype=torch.bool, device=joints.device)
    visible = check_tensor(visible, "visible", [joints.shape[0], joints.shape[1]])
    if bool((visible.sum(1) < 2).any()):
        raise ValueError("visible: every person needs at least 2 visible joints to size its parts")
    big = torch.finfo(joints.dtype).max
    v = visible[..., None]
    lo = torch.where(v, joints, torch.full_like(joints, big)).amin(1)
    hi = torch.where(v, joints, torch.full_like(joints, -big)).amax(1)
    side = (hi - lo).amax(1)
    if bool((side <= 0).any()):
        raise ValueError("joints: a person's joints all coincide; cannot size its part boxes")
    return fraction * side


def part_boxes(points: torch.Tensor, size: torch.Tensor | float) -> torch.Tensor:
    """Square boxes of side ``size`` centred on each point.

    Args:
        points: ``(..., P, 2)`` pixels.
        size: scalar or ``(...)`` (one size per person) pixels.

    Returns:
        ``(..., P, 4)`` ``x1 y1 x2 y2`` inclusive, centre ``(x1 + x2) / 2`` = the point.
    """
    points = check_tensor(points, "points", None, floating=True)
    if points.shape[-1] != 2:
        raise ValueError(f"points: last dimension must be 2 (x, y), got shape {tuple(points.shape)}")
    s = torch.as_tensor(size, dtype=points.dtype, device=points.device)
    half = ((s - 1) / 2)[..., None, None] if s.dim() else (s - 1) / 2
    return torch.cat([points - half, points + half], dim=-1)


def box_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Intersection over union of inclusive pixel boxes, broadcasting over leading dims.

    Args:
        a, b: ``(..., 4)`` ``x1 y1 x2 y2`` inclusive.

    Returns:
        ``(...)`` IoU in [0, 1] with areas ``(x2 - x1 + 1)(y2 - y1 + 1)``.
    """
    iw = (torch.minimum(a[..., 2], b[..., 2]) - torch.maximum(a[..., 0], b[..., 0]) + 1).clamp(min=0)
    ih = (torch.minimum(a[..., 3], b[..., 3]) - torch.maximum(a[..., 1], b[..., 1]) + 1).clamp(min=0)
    inter = iw * ih
    area_a = (a[..., 2] - a[..., 0] + 1) * (a[..., 3] - a[..., 1] + 1)
    area_b = (b[..., 2] - b[..., 0] + 1) * (b[..., 3] - b[..., 1] + 1)
    return inter / (area_a + area_b - inter)


def flip_example(
    rgb: torch.Tensor, depth: torch.Tensor | None, points: torch.Tensor, flip_perm: torch.Tensor | list[int]
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Left/right mirror of one example.

    The image is flipped along x, a point's x becomes ``W - 1 - x`` and part ``p`` of
    the mirror takes the mirrored point of part ``flip_perm[p]`` (its left/right twin;
    the skeleton's flip permutation, an involution).

    Args:
        rgb: ``(C, H, W)`` any dtype.
        depth: ``(1, H, W)`` or None.
        points: ``(P, 2)`` pixels.
        flip_perm: ``(P,)`` int.

    Returns:
        ``(rgb, depth, points)`` of the mirror.
    """
    rgb = check_tensor(rgb, "rgb", ["C", "H", "W"])
    points = check_tensor(points, "points", ["P", 2], floating=True)
    perm = torch.as_tensor(flip_perm, dtype=torch.int64, device=points.device)
    if perm.shape != (points.shape[0],) or not torch.equal(torch.sort(perm).values, torch.arange(points.shape[0], device=perm.device)):
        raise ValueError(f"flip_perm: expected a permutation of {points.shape[0]} parts, got {perm.tolist()}")
    if depth is not None:
        depth = check_tensor(depth, "depth", [1, rgb.shape[1], rgb.shape[2]])
    w = rgb.shape[-1]
    pts = points.clone()
    pts[:, 0] = (w - 1) - pts[:, 0]
    return rgb.flip(-1), (depth.flip(-1) if depth is not None else None), pts[perm]


def _rotation_grid(h: int, w: int, angle: float, center: torch.Tensor, dtype, device) -> torch.Tensor:
    # output pixel q takes source p = R^-1 (q - c) + c, R the on-screen counter-clockwise rotation
    t = math.radians(angle)
    c, s = math.cos(t), math.sin(t)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij")
    dx, dy = xs - center[0], ys - center[1]
    # forward (y down): x' = c dx + s dy, y' = -s dx + c dy; inverse is the transpose
    sx = c * dx - s * dy + center[0]
    sy = s * dx + c * dy + center[1]
    gx = 2 * sx / max(w - 1, 1) - 1
    gy = 2 * sy / max(h - 1, 1) - 1
    return torch.stack([gx, gy], dim=-1)[None]


def rotate_example(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    points: torch.Tensor,
    angle: float,
    center: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """Rotate one example by ``angle`` degrees about ``center`` (counter-clockwise on screen).

    Points map by ``x' = cx + cos·(x - cx) + sin·(y - cy)``,
    ``y' = cy - sin·(x - cx) + cos·(y - cy)`` (y down). The colour image is resampled
    bilinearly, the depth map by nearest neighbour (so that no depth is invented
    across object edges); pixels from outside the frame are 0 (no reading).

    Args:
        rgb: ``(C, H, W)``; uint8 comes back rounded to uint8.
        depth: ``(1, H, W)`` float mm or None.
        points: ``(P, 2)`` pixels.
        angle: degrees.
        center: ``(2,)`` pixels; default the centre of the points' box.

    Returns:
        ``(rgb, depth, points)`` rotated, same dtypes and sizes.
    """
    rgb = check_tensor(rgb, "rgb", ["C", "H", "W"])
    points = check_tensor(points, "points", ["P", 2], floating=True)
    if depth is not None:
        depth = check_tensor(depth, "depth", [1, rgb.shape[1], rgb.shape[2]], floating=True)
    if center is None:
        center = (points.amin(0) + points.amax(0)) / 2
    center = torch.as_tensor(center, dtype=torch.float64, device=points.device)
    if angle == 0:
        return rgb.clone(), (depth.clone() if depth is not None else None), points.clone()
    h, w = rgb.shape[-2:]
    work = torch.float64 if points.dtype == torch.float64 else torch.float32
    grid = _rotation_grid(h, w, float(angle), center, work, rgb.device)
    im = F.grid_sample(rgb[None].to(work), grid, mode="bilinear", padding_mode="zeros", align_corners=True)[0]
    if rgb.dtype == torch.uint8:
        im = im.round().clamp(0, 255).to(torch.uint8)
    else:
        im = im.to(rgb.dtype)
    dep = None
    if depth is not None:
        dep = F.grid_sample(depth[None].to(work), grid, mode="nearest", padding_mode="zeros", align_corners=True)[0].to(depth.dtype)
    t = math.radians(float(angle))
    c, s = math.cos(t), math.sin(t)
    d = points.to(torch.float64) - center
    out = torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], dim=1) + center
    return im, dep, out.to(points.dtype)


def augment_example(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    points: torch.Tensor,
    flip_perm: torch.Tensor | list[int] | None,
    angles: tuple[float, ...] = DEFAULT_ANGLES,
) -> list[tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]]:
    """The example, its rotations by ``angles``, and (with ``flip_perm``) the mirror of each.

    Returns:
        list of ``(rgb, depth, points)``: ``(1 + len(angles)) · (2 if flip_perm else 1)``
        entries, the unrotated original first.
    """
    base = [(rgb, depth, points)]
    if flip_perm is not None:
        base.append(flip_example(rgb, depth, points, flip_perm))
    out = []
    for r, d, p in base:
        out.append((r, d, p))
        for a in angles:
            out.append(rotate_example(r, d, p, a))
    return out


def label_placement(
    points: torch.Tensor, size: float, scales: torch.Tensor, padx: int, pady: int, filter_size: int
) -> tuple[int, torch.Tensor]:
    """Pyramid level and top-left padded cells of the labelled part boxes.

    The level is the one whose cell size (``scales[l]`` image pixels per cell) is
    nearest, in log scale, to ``size / filter_size``; each part's window top-left cell
    inverts the box placement of detection (0-based: box ``x1 = (x - padx)·scale``,
    centre ``x1 + (filter_size·scale - 1)/2``), rounded to the nearest cell.

    Args:
        points: ``(P, 2)`` pixels.
        size: part box side, pixels.
        scales: ``(L,)`` pixels per cell of the levels.
        padx, pady: pyramid padding, cells.
        filter_size: window side, cells.

    Returns:
        ``(level, cells (P, 2) int64 (x, y))``.
    """
    points = check_tensor(points, "points", ["P", 2], floating=True)
    scales = check_tensor(scales, "scales", ["L"], floating=True)
    check_positive(float(size), "size")
    want = math.log(float(size) / filter_size)
    level = int(torch.argmin((torch.log(scales.to(torch.float64)) - want).abs()))
    sc = float(scales[level])
    c = points.to(torch.float64) - (filter_size * sc - 1) / 2
    cells = torch.round(c / sc) + torch.tensor([padx, pady], dtype=torch.float64, device=points.device)
    return level, cells.to(torch.int64)


def overlap_masks(
    label_boxes: torch.Tensor,
    level_shapes: list[tuple[int, int]],
    scales: torch.Tensor,
    padx: int,
    pady: int,
    filter_size: int,
    thresh: float = 0.3,
) -> list[torch.Tensor]:
    """Allowed window positions of every part: IoU with its label box above ``thresh``.

    The latent positives of stage 2 (fmp-reference "Training": the parts required to
    overlap their labels, IoU > 0.3) are the best configuration among these positions.

    Args:
        label_boxes: ``(P, 4)`` inclusive pixel boxes.
        level_shapes: ``(h_l, w_l)`` of each padded pyramid level (cells).
        scales: ``(L,)`` pixels per cell.
        padx, pady: padding, cells.
        filter_size: window side, cells.
        thresh: IoU threshold (strict).

    Returns:
        list over levels of ``(P, h_l - fs + 1, w_l - fs + 1)`` bool: entry ``[p, y, x]``
        says part p's window with top-left padded cell (x, y) may be used.
    """
    label_boxes = check_tensor(label_boxes, "label_boxes", ["P", 4], floating=True)
    scales = check_tensor(scales, "scales", [len(level_shapes)], floating=True)
    out = []
    lb = label_boxes.to(torch.float64)
    for (h, w), sc in zip(level_shapes, scales.tolist()):
        ny, nx = max(h - filter_size + 1, 0), max(w - filter_size + 1, 0)
        xs = (torch.arange(nx, dtype=torch.float64, device=lb.device) - padx) * sc
        ys = (torch.arange(ny, dtype=torch.float64, device=lb.device) - pady) * sc
        ext = filter_size * sc - 1
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        boxes = torch.stack([xx, yy, xx + ext, yy + ext], dim=-1)  # (ny, nx, 4)
        iou = box_iou(boxes[None], lb[:, None, None, :])
        out.append(iou > thresh)
    return out


def background_boxes(height: int, width: int, person_box: torch.Tensor | list[float], min_size: int, margin: float = 0.0) -> list[tuple[int, int, int, int]]:
    """Regions of a frame away from its labelled person: the strips left, right, above and below.

    Args:
        height, width: frame size, pixels.
        person_box: ``(4,)`` ``x1 y1 x2 y2`` pixels of the person (e.g. its joint box).
        min_size: both sides of a kept strip must be at least this (pixels).
        margin: pixels added around the person box before cutting.

    Returns:
        list of ``(x1, y1, x2, y2)`` int inclusive boxes inside the frame, each not
        intersecting the (enlarged) person box.
    """
    b = [float(v) for v in torch.as_tensor(person_box, dtype=torch.float64).flatten().tolist()]
    if len(b) != 4:
        raise ValueError(f"person_box: expected 4 numbers x1 y1 x2 y2, got {len(b)}")
    x1 = int(math.floor(b[0] - margin))
    y1 = int(math.floor(b[1] - margin))
    x2 = int(math.ceil(b[2] + margin))
    y2 = int(math.ceil(b[3] + margin))
    cand = [
        (0, 0, x1 - 1, height - 1),
        (x2 + 1, 0, width - 1, height - 1),
        (0, 0, width - 1, y1 - 1),
        (0, y2 + 1, width - 1, height - 1),
    ]
    out = []
    for a in cand:
        a = (max(a[0], 0), max(a[1], 0), min(a[2], width - 1), min(a[3], height - 1))
        if a[2] - a[0] + 1 >= min_size and a[3] - a[1] + 1 >= min_size:
            out.append(a)
    return out


def crop_inside(
    height: int, width: int, center: torch.Tensor, factor: float, out_size: int, angle: float = 0.0
) -> torch.Tensor:
    """``(1, S, S)`` float64 in [0, 1]: how much of each pixel of :func:`warp_crop`'s crop
    (same ``center``, ``factor``, ``out_size``, ``angle``) shows the ``height x width`` frame:
    1 inside it, 0 beyond it, between at its edge: :func:`warp_crop` of an image of ones, so
    the sampling is the crop's own.

    With ``warp_crop(..., outside="border")`` it marks the part of a truncated person's crop that the test
    image does not have: there the feature pyramid has its padding
    (:func:`pad_beyond_frame`)."""
    ones = torch.ones((1, int(height), int(width)), dtype=torch.float64)
    return warp_crop(ones, None, torch.zeros(1, 2, dtype=torch.float64), center, factor, out_size, angle)[0]


def pad_beyond_frame(
    levels: list[torch.Tensor], scales: torch.Tensor, padx: int, pady: int, inside: torch.Tensor,
    truncation_channels: list[int], min_inside: float = 0.5, fill: str = "padding",
) -> list[torch.Tensor]:
    """The cells of a crop's feature pyramid that lie beyond the source frame, made padding.

    A truncated person's positive crop reaches beyond the frame, where a test image has none:
    there the test pyramid holds its padding (0, the truncation channels 1; fmp-reference
    "Feature pyramid"), so a part placed beyond the frame (``positives.keep_truncated``) should
    see the same in training. Every cell less than ``min_inside`` of whose pixels show the
    frame gets that vector.

    Args:
        levels: ``(B, C, h_l, w_l)`` padded levels of the crops (``FeaturePyramid.levels``).
        scales: ``(L,)`` crop pixels per cell; padded cell ``x`` starts at pixel
            ``(x - padx)·scales[l]`` (``features.pyramid``).
        padx, pady: the pyramid's pads.
        inside: ``(B, 1, S, S)`` the crops' :func:`crop_inside` maps.
        truncation_channels: the backbone's truncation channels.
        min_inside: the least fraction inside for a cell to keep its features.
        fill: ``positives.beyond_frame``: ``"padding"`` (that vector) or ``"blank"`` (the
            computed cells beyond the frame become 0, no feature and no truncation, so a part
            placed there learns nothing of its appearance; the pyramid's own padding stays).

    Returns:
        New level tensors (the inputs are not changed).
    """
    if fill not in ("padding", "blank"):
        raise ValueError(f"fill: expected 'padding' or 'blank', got {fill!r}")
    B, _, S, S2 = inside.shape
    ii = F.pad(inside.to(torch.float64)[:, 0].cumsum(1).cumsum(2), (1, 0, 1, 0))  # (B, S+1, S2+1) integral image
    out = []
    for lv, sc in zip(levels, scales.tolist()):
        h, w = lv.shape[-2:]
        y0 = ((torch.arange(h, dtype=torch.float64) - pady) * sc).round().clamp(0, S).long()
        y1 = ((torch.arange(h, dtype=torch.float64) - pady + 1) * sc).round().clamp(0, S).long()
        x0 = ((torch.arange(w, dtype=torch.float64) - padx) * sc).round().clamp(0, S2).long()
        x1 = ((torch.arange(w, dtype=torch.float64) - padx + 1) * sc).round().clamp(0, S2).long()
        tot = (ii[:, y1][:, :, x1] - ii[:, y0][:, :, x1] - ii[:, y1][:, :, x0] + ii[:, y0][:, :, x0])
        area = ((y1 - y0)[:, None] * (x1 - x0)[None, :]).to(torch.float64)
        frac = torch.where(area > 0, tot / area.clamp_min(1), torch.zeros_like(tot))
        beyond = (frac < min_inside).to(lv.device)[:, None]  # (B, 1, h, w)
        pad_vec = torch.zeros((1, lv.shape[1], 1, 1), dtype=lv.dtype, device=lv.device)
        if fill == "blank":
            beyond = beyond & (lv[:, truncation_channels] == 0).all(1, keepdim=True)  # not the pyramid's padding
        else:
            pad_vec[:, truncation_channels] = 1
        out.append(torch.where(beyond, pad_vec, lv))
    return out


def warp_crop(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    points: torch.Tensor,
    center: torch.Tensor,
    factor: float,
    out_size: int,
    angle: float = 0.0,
    outside: str = "zeros",
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """A square, scale-normalised crop of one example, optionally rotated (one resampling).

    The output pixel ``q`` shows the source point ``p = c + R^T (q - (S - 1)/2) / f``
    (``R`` the on-screen counter-clockwise rotation by ``angle``, ``f = factor`` output
    pixels per source pixel, ``S = out_size``), so a point maps to
    ``q = R (p - c)·f + (S - 1)/2``. Colour is sampled bilinearly (at twice the resolution
    and averaged over 2 × 2 when ``f < 0.75``, against aliasing), depth the same way over
    its readings only (bilinear weights times validity, normalised by the valid weight; 0
    where no reading contributes), as the feature pyramid averages depth at test time: with
    nearest-neighbour depth crops (sharp, aliased) the RGB-D model preferred finer pyramid
    levels at test time, and its skeletons came out compressed towards the root (neck-to-feet
    0.79 of the truth; 0.93 with this); outside the frame is 0. These are the reference's
    "warped positives":
    every person at the same scale, so that all positives share one image size and
    batch through one pyramid.

    Args:
        rgb: ``(C, H, W)`` (uint8 comes back rounded to uint8).
        depth: ``(1, H, W)`` float mm or None.
        points: ``(P, 2)`` pixels.
        center: ``(2,)`` source pixel at the crop centre.
        factor: output pixels per source pixel.
        out_size: side of the square output.
        angle: degrees.
        outside: the colour beyond the frame: ``"zeros"`` (black, the default) or
            ``"border"`` (the nearest frame pixel repeated, so the frame's edge draws no edge
            in the crop; :func:`crop_inside` then says which pixels lie beyond it). Depth
            is 0 (no reading) beyond the frame either way.

    Returns:
        ``(rgb (C, S, S), depth (1, S, S) | None, points (P, 2))``.
    """
    if outside not in ("zeros", "border"):
        raise ValueError(f"outside: expected 'zeros' or 'border', got {outside!r}")
    rgb = check_tensor(rgb, "rgb", ["C", "H", "W"])
    points = check_tensor(points, "points", ["P", 2], floating=True)
    if depth is not None:
        depth = check_tensor(depth, "depth", [1, rgb.shape[1], rgb.shape[2]], floating=True)
    check_positive(float(factor), "factor")
    check_positive(out_size, "out_size")
    h, w = rgb.shape[-2:]
    c64 = torch.as_tensor(center, dtype=torch.float64).flatten().cpu()
    t = math.radians(float(angle))
    cs, sn = math.cos(t), math.sin(t)
    work = torch.float64 if points.dtype == torch.float64 else torch.float32
    s_out = int(out_size)

    def grid(n: int, sub: int) -> torch.Tensor:
        q = (torch.arange(n * sub, dtype=torch.float64) - (sub - 1) / 2) / sub
        yy, xx = torch.meshgrid(q, q, indexing="ij")
        u, v = (xx - (s_out - 1) / 2) / factor, (yy - (s_out - 1) / 2) / factor
        sx = c64[0] + cs * u - sn * v
        sy = c64[1] + sn * u + cs * v
        g = torch.stack([2 * sx / max(w - 1, 1) - 1, 2 * sy / max(h - 1, 1) - 1], dim=-1)
        return g[None].to(work).to(rgb.device)

    sub = 2 if factor < 0.75 else 1
    im = F.grid_sample(rgb[None].to(work), grid(s_out, sub), mode="bilinear", padding_mode=outside,
                       align_corners=True)
    if sub > 1:
        im = F.avg_pool2d(im, sub)
    im = im[0]
    im = im.round().clamp(0, 255).to(torch.uint8) if rgb.dtype == torch.uint8 else im.to(rgb.dtype)
    dep = None
    if depth is not None:
        # as the pyramid resamples depth: readings averaged by area, weighted by validity
        # (0 = no reading), so that the crops look like the test-time pyramid levels
        gd = grid(s_out, sub)
        d0 = depth[None].to(work)
        valid = (d0 > 0).to(work)
        num = F.grid_sample(d0 * valid, gd, mode="bilinear", padding_mode="zeros", align_corners=True)
        den = F.grid_sample(valid, gd, mode="bilinear", padding_mode="zeros", align_corners=True)
        if sub > 1:
            num, den = F.avg_pool2d(num, sub), F.avg_pool2d(den, sub)
        dep = torch.where(den > 0, num / den.clamp_min(1e-12), torch.zeros_like(num))[0].to(depth.dtype)
    d = points.to(torch.float64).cpu() - c64
    q = torch.stack([cs * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + cs * d[:, 1]], dim=1) * factor + (s_out - 1) / 2
    return im, dep, q.to(points.dtype).to(points.device)


def occlude_lower_body(
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    points: torch.Tensor,
    generator: torch.Generator,
    top: tuple[float, float] = (0.5, 0.8),
    margin: tuple[float, float] = (0.05, 0.4),
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A copy of a positive with a box standing in front of the person's lower body.

    The test scenes of the synthetic set (and rooms in general) have furniture between the
    camera and the legs; after MSER segmentation the box is no reading in the depth, and the
    colour shows its front. A positive without such occlusion teaches the feet to sit where
    the silhouette ends; this copy keeps the labels (the feet behind the box) and paints a
    box: its top at a fraction ``U(top)`` of the points' vertical extent below the highest
    point, down to the bottom of the image, and horizontally over the points below its top,
    widened on either side by ``U(margin)`` x that extent. Colour: one random flat colour with
    a vertical shading, a lighter top face of 2-4 px and pixel noise; depth 0 (no reading).

    Args:
        rgb: ``(3, H, W)`` uint8 (or float, 0-255) crop.
        depth: ``(1, H, W)`` mm or None.
        points: ``(P, 2)`` pixels ``(x, y)`` of the parts.
        generator: the random source (the training seed's).
        top, margin: ranges of the box's top (fraction of the extent) and side margins.

    Returns:
        ``(rgb, depth)``: new tensors, same shapes and dtypes.
    """
    rgb = check_tensor(rgb, "rgb", [3, "H", "W"])
    points = check_tensor(points, "points", ["P", 2], floating=True)
    if depth is not None:
        depth = check_tensor(depth, "depth", [1, rgb.shape[1], rgb.shape[2]], floating=True)
    for name, (a, b) in (("top", top), ("margin", margin)):
        if not 0 <= a <= b:
            raise ValueError(f"{name}: expected a range 0 <= low <= high, got {(a, b)}")
    h, w = rgb.shape[-2:]

    def u(a, b):
        return a + (b - a) * float(torch.rand((), generator=generator, dtype=torch.float64))

    p = points.to(torch.float64).cpu()
    y0, y1 = float(p[:, 1].min()), float(p[:, 1].max())
    ext = max(y1 - y0, 1.0)
    yt = y0 + u(*top) * ext
    below = p[p[:, 1] >= yt]
    if below.shape[0] == 0:
        below = p[p[:, 1].argmax()][None]
    xa = float(below[:, 0].min()) - u(*margin) * ext
    xb = float(below[:, 0].max()) + u(*margin) * ext
    r0, c0, c1 = max(int(round(yt)), 0), max(int(math.floor(xa)), 0), min(int(math.ceil(xb)), w - 1)
    out = rgb.clone()
    dep = None if depth is None else depth.clone()
    if r0 >= h or c1 < c0:
        return out, dep
    colour = torch.tensor([u(30, 200) for _ in range(3)], dtype=torch.float64)
    rows = h - r0
    shade = torch.linspace(1.0, 0.75, rows, dtype=torch.float64)[:, None]
    face = min(rows, 2 + int(u(0, 2.999)))
    shade[:face] = 1.25
    box = colour[:, None, None] * shade[None]
    box = box + 4.0 * torch.randn((3, rows, c1 - c0 + 1), generator=generator, dtype=torch.float64)
    out[:, r0:, c0:c1 + 1] = box.clamp(0, 255).round().to(out.dtype).to(out.device)
    if dep is not None:
        dep[:, r0:, c0:c1 + 1] = 0
    return out, dep
