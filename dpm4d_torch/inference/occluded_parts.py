"""Occluded parts: a part behind a nearer surface is scored by the springs, not its template.

A person behind a counter or a box shows the sensor the occluder's front where its feet are.
After MSER segmentation (Algorithm 1 line 8) that front reads 0, and the foot templates of
eq. 2 find nothing there: the max-sum inference then draws the feet up to the counter's top
edge, shortening the legs (a skeleton too small, and knees from the kinematics 200-300 mm
off). The depth says where that is: where the raw depth (before MSER) holds a surface nearer
than the segmented person by a margin, a part may be hidden. There each constrained part's
appearance score is raised to a floor, the ``quantile`` of that part and type's own responses
over the frame's pyramid, so a hidden foot costs what an ordinary match costs and the springs
(eq. 3) place it at its rest position below the hip. Where the template scores better than
the floor, nothing changes; a frame without an occluder is untouched.

Not the paper's: ``DPMPoseEstimator.occluded_floor`` (0: off, the reference) turns it on;
the pipeline passes the registered raw depth as ``occluder_depth``.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from dpm4d_torch._validation import check_depth, check_tensor
from dpm4d_torch.inference.parts_on_depth import cell_centres

__all__ = [
    "occluder_masks",
    "raise_occluded",
    "OCCLUDED_FLOOR",
    "OCCLUDED_MARGIN",
    "OCCLUDED_JOINTS",
]

#: The measured setting: the floor's quantile (``eval.occluded_floor``, the default of eval and predict), the
#: margin in mm by which an occluder is nearer than the person (``eval.occluded_margin``) and the
#: CAD-60 joints whose parts it applies to (``eval.occluded_joints``: the feet). The quantile and
#: the parts were chosen on a tuning draw of the generator (``docs/results/crossdomain.md``).
OCCLUDED_FLOOR = 0.9
OCCLUDED_MARGIN = 150.0
OCCLUDED_JOINTS = ("LEFT_FOOT", "RIGHT_FOOT")


def _person_depth(depth: torch.Tensor) -> torch.Tensor:
    """``(B,)`` median of each segmented map's readings (NaN where it has none).

    The lower median (``torch.median``'s), so the value is one of the readings: exact in any
    dtype and on any CPU.
    """
    out = torch.full((depth.shape[0],), float("nan"), dtype=torch.float64, device=depth.device)
    for b in range(depth.shape[0]):
        d = depth[b, 0]
        d = d[d > 0]
        if d.numel():
            out[b] = d.to(torch.float64).median()
    return out


def occluder_masks(
    occluder_depth: torch.Tensor,
    depth: torch.Tensor,
    scales: torch.Tensor,
    level_shapes: Sequence[tuple[int, int]],
    padx: int,
    pady: int,
    filter_size: int,
    margin: float,
) -> list[torch.Tensor]:
    """Per level, the part cells whose box centre lies on a surface in front of the person.

    Args:
        occluder_depth: ``(B, 1, H, W)`` mm, the raw depth (before segmentation) on the image's
            pixel grid, 0 = no reading.
        depth: ``(B, 1, H, W)`` mm, the same frames segmented (the person; background 0).
        scales: ``(L,)`` image pixels per cell of each level (``FeaturePyramid.scales``).
        level_shapes: ``L`` padded level sizes ``(h_l, w_l)`` in cells.
        padx, pady: the pyramid's padding in cells.
        filter_size: template side ``fs`` in cells.
        margin: mm, >= 0: how much nearer than the person (the median of the segmented
            readings) a surface must be to hide a part.

    Returns:
        per level a ``(B, h_l − fs + 1, w_l − fs + 1)`` bool mask: the cell's box centre
        ``((x − padx)·s + (fs·s − 1)/2, …)``, rounded to the nearest pixel, lies inside the image
        where the segmented depth has no reading and the raw depth reads nearer than the person
        by more than ``margin``. All False for a frame whose segmented depth is empty.
    """
    occluder_depth = check_depth(occluder_depth, "occluder_depth")
    depth = check_depth(depth, "depth")
    if occluder_depth.shape != depth.shape:
        raise ValueError(f"occluder_depth: shape {tuple(occluder_depth.shape)} differs from depth's {tuple(depth.shape)}")
    scales = check_tensor(scales, "scales", [len(level_shapes)], floating=True)
    margin = float(margin)
    if not margin >= 0:
        raise ValueError(f"margin: expected millimetres >= 0, got {margin!r}")
    B, _, H, W = depth.shape
    dev = depth.device
    person = _person_depth(depth)
    raw = occluder_depth[:, 0].to(torch.float64)
    # a pixel hides a part: no person there, and a reading nearer than the person by the margin
    hides = (depth[:, 0] == 0) & (raw > 0) & (raw < (person - margin).view(B, 1, 1))
    out = []
    for (h, w), s in zip(level_shapes, scales.tolist()):
        rows, cols, cx, cy = cell_centres(h, w, s, padx, pady, filter_size, dev)
        if rows <= 0 or cols <= 0:
            out.append(torch.zeros(B, max(rows, 0), max(cols, 0), dtype=torch.bool, device=dev))
            continue
        inside = ((cy >= -0.5) & (cy < H - 0.5))[:, None] & ((cx >= -0.5) & (cx < W - 0.5))[None, :]
        u = torch.floor(cx + 0.5).clamp(0, W - 1).long()
        v = torch.floor(cy + 0.5).clamp(0, H - 1).long()
        out.append(hides[:, v][:, :, u] & inside[None])
    return out


def raise_occluded(responses: torch.Tensor, hidden: torch.Tensor, quantile: float,
                   parts: torch.Tensor | None = None) -> torch.Tensor:
    """Raise the responses of the occluded cells to a floor, in place.

    Args:
        responses: ``(B, P, T, R, C)`` packed part responses (``part_responses``; -inf outside
            the levels).
        hidden: ``(B, R, C)`` bool, the packed :func:`occluder_masks`.
        quantile: in (0, 1]: each (image, part, type)'s floor is the response at that rank
            among its finite cells (the ``ceil(quantile · n)``-th smallest: a value of the map,
            exact in any order).
        parts: ``(P,)`` bool, the parts raised (``None``: all).

    Returns:
        ``responses``, with ``max(response, floor)`` on the hidden cells of the chosen parts.
    """
    responses = check_tensor(responses, "responses", ["B", "P", "T", "R", "C"], floating=True)
    B, P, T, R, C = responses.shape
    hidden = check_tensor(hidden, "hidden", [B, R, C], dtypes=(torch.bool,))
    q = float(quantile)
    if not 0 < q <= 1:
        raise ValueError(f"quantile: expected a fraction in (0, 1], got {quantile!r}")
    if parts is None:
        chosen = range(P)
    else:
        parts = check_tensor(parts, "parts", [P], dtypes=(torch.bool,))
        chosen = parts.nonzero().flatten().tolist()
    for b in range(B):
        m = hidden[b]
        if not bool(m.any()):
            continue
        for p in chosen:
            for t in range(T):
                x = responses[b, p, t]
                fin = x[torch.isfinite(x)]
                if fin.numel() == 0:
                    continue
                k = min(max(math.ceil(q * fin.numel()), 1), fin.numel())
                floor = fin.kthvalue(k).values
                x[m] = torch.maximum(x[m], floor)
    return responses
