"""Parts on the depth: the cells where a part may lie, from the segmented depth map.

A person is a surface in front of the sensor. After MSER segmentation (Algorithm 1 line 8)
the walls, posters and furniture behind a person read 0, and a hand template that scores well
on a poster's texture beside a close person lies on no depth at all. ``depth_support`` drops a
whole detection with too few parts on depth after the fact; this constraint acts inside the
max-sum inference (eqs. 2-4): each part is placed only where its box centre has a depth
reading within ``radius`` (a fraction of the part box side) or lies outside the image (a
truncated person's part in the pyramid's padding), so the tree's other parts stay where they
were and only the part that strayed moves back onto the person.

Not the paper's: ``DPMPoseEstimator.parts_on_depth`` (0: off, the reference) turns it on.
"""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_depth, check_tensor

__all__ = ["cell_centres", "parts_on_depth_masks", "PARTS_ON_DEPTH", "PARTS_ON_DEPTH_JOINTS"]

#: The default radius (fraction of the part box side) of ``dpm4d-detect`` and ``eval.parts_on_depth``
#: (``configs/eval.yaml`` holds the same value), and the CAD-60 joints whose parts it constrains:
#: the hands. Chosen on a tuning draw of the generator (``docs/results/crossdomain.md``); on every
#: part it loses more at the hips and feet (legs behind a segmented-away counter) than it gains.
PARTS_ON_DEPTH = 0.1
PARTS_ON_DEPTH_JOINTS = ("LEFT_HAND", "RIGHT_HAND")


def _window_bounds(centre: torch.Tensor, r: float, size: int) -> tuple[torch.Tensor, torch.Tensor]:
    """First and last pixel (inclusive, clamped to the image) of ``[c - r, c + r]`` per centre."""
    lo = torch.ceil(centre - r).clamp(0, size - 1).long()
    hi = torch.floor(centre + r).clamp(0, size - 1).long()
    return lo, hi


def cell_centres(h: int, w: int, scale: float, padx: int, pady: int, filter_size: int,
                 device=None) -> tuple[int, int, torch.Tensor, torch.Tensor]:
    """``(rows, cols, cx, cy)`` of a padded level of ``(h, w)`` cells: the part cells' count per
    axis and their box centres in image pixels, ``cx (cols,)`` = ``(x − padx)·s + (fs·s − 1)/2``,
    ``cy (rows,)`` likewise, float64 (``rows`` or ``cols`` <= 0: the level holds no part cell,
    and ``cx`` / ``cy`` are empty)."""
    rows, cols = h - filter_size + 1, w - filter_size + 1
    half = (filter_size * scale - 1) / 2
    cx = (torch.arange(max(cols, 0), device=device, dtype=torch.float64) - padx) * scale + half
    cy = (torch.arange(max(rows, 0), device=device, dtype=torch.float64) - pady) * scale + half
    return rows, cols, cx, cy


def parts_on_depth_masks(
    depth: torch.Tensor,
    scales: torch.Tensor,
    level_shapes: Sequence[tuple[int, int]],
    padx: int,
    pady: int,
    filter_size: int,
    num_parts: int,
    radius: float,
    parts: torch.Tensor | None = None,
) -> list[torch.Tensor]:
    """Per level, the part cells whose box centre lies on depth or outside the image.

    Args:
        depth: ``(B, 1, H, W)`` mm on the image's pixel grid (segmented: background 0), 0 = no
            reading.
        scales: ``(L,)`` image pixels per cell of each level (``FeaturePyramid.scales``).
        level_shapes: ``L`` padded level sizes ``(h_l, w_l)`` in cells.
        padx, pady: the pyramid's padding in cells.
        filter_size: template side ``fs`` in cells.
        num_parts: ``P``.
        radius: > 0, half-side of the square searched for a reading around the box centre, as
            a fraction of the part box side ``fs · scale`` (0.25: the box's central half).
        parts: ``(P,)`` bool, the parts constrained (the others are allowed everywhere), or
            ``None``: all.

    Returns:
        per level a ``(B, P, h_l − fs + 1, w_l − fs + 1)`` bool mask (the ``allowed`` of
        :func:`dpm4d_torch.inference.detect.detect_pyramid`; the same for every constrained
        part, True everywhere for the others): the
        cell's box centre ``((x − padx)·s + (fs·s − 1)/2, …)`` lies outside ``[0, W−1] x [0, H−1]``
        or the square around it holds a reading. A frame with no reading at all is left
        unconstrained (all True).
    """
    depth = check_depth(depth, "depth")
    scales = check_tensor(scales, "scales", [len(level_shapes)], floating=True)
    if not float(radius) > 0:
        raise ValueError(f"radius: expected a fraction of the part box side > 0, got {radius!r}")
    B, _, H, W = depth.shape
    dev = depth.device
    if parts is not None:
        parts = check_tensor(parts, "parts", [num_parts], dtypes=[torch.bool]).to(dev)
    valid = (depth[:, 0] > 0).to(torch.float64)
    # integral image: counts are small integers, exact in float64 whatever the summation order
    integral = torch.zeros(B, H + 1, W + 1, dtype=torch.float64, device=dev)
    integral[:, 1:, 1:] = valid.cumsum(1).cumsum(2)
    empty = integral[:, -1, -1] == 0
    out = []
    for (h, w), s in zip(level_shapes, scales.tolist()):
        rows, cols, cx, cy = cell_centres(h, w, s, padx, pady, filter_size, dev)
        if rows <= 0 or cols <= 0:
            out.append(torch.zeros(B, num_parts, max(rows, 0), max(cols, 0), dtype=torch.bool, device=dev))
            continue
        r = float(radius) * filter_size * s
        u0, u1 = _window_bounds(cx, r, W)
        v0, v1 = _window_bounds(cy, r, H)
        count = (integral[:, v1[:, None] + 1, u1[None, :] + 1] - integral[:, v0[:, None], u1[None, :] + 1]
                 - integral[:, v1[:, None] + 1, u0[None, :]] + integral[:, v0[:, None], u0[None, :]])
        outside = (cy[:, None] < 0) | (cy[:, None] > H - 1) | (cx[None, :] < 0) | (cx[None, :] > W - 1)
        ok = ((count > 0) | outside[None] | empty[:, None, None])[:, None].expand(B, num_parts, rows, cols)
        if parts is not None:
            ok = ok | ~parts.view(1, -1, 1, 1)
        out.append(ok)
    return out
