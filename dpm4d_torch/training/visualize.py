"""Pictures of a trained model: HOG glyphs of the templates and the part tree at its anchors.

The paper's Figure 1 shows (a) the local templates of the learned 10-part RGB-D model,
RGB and depth side by side, and (b) the tree structure, parts placed at their rest
positions relative to their parents. This module draws both.

HOG glyphs (the voc-dpm picture): every cell of a template becomes a ``bs × bs`` tile in
which, for each of the 9 contrast-insensitive orientation bins ``o`` (HOG channels
18..26 of a 32-channel group: gradient direction ``o·20°``, x right, y down), a line
segment through the tile's centre along the *edge* direction (perpendicular to the
gradient, ``(-sin, cos)``) is drawn with brightness equal to the positive part of the
weight; the 9 segments add up. A channel group that is not a 32-channel HOG layout (a
learned backbone) is drawn as the per-cell norm of its weights instead.

Images are float ``(H, W)`` in [0, 1] (grey) or uint8 ``(H, W, 3)`` (the tree).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from dpm4d_torch._validation import check_positive, check_tensor
from dpm4d_torch.io import atomic_write_png

__all__ = ["glyph_stencils", "hog_glyphs", "template_picture", "templates_picture", "tree_layout", "tree_picture", "save_image"]

#: HOG channels of the 9 contrast-insensitive bins inside a 32-channel group.
INSENSITIVE = slice(18, 27)


def glyph_stencils(bs: int, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """The 9 line-segment stencils ``(9, bs, bs)`` in [0, 1], one per insensitive bin.

    Stencil o is an anti-aliased segment of length ``bs`` through the tile centre along
    ``(-sin(o·20°), cos(o·20°))`` (x right, y down): bin 0 (horizontal gradient) is a
    vertical bar.
    """
    check_positive(bs, "bs")
    c = (bs - 1) / 2
    ys, xs = torch.meshgrid(torch.arange(bs, dtype=dtype), torch.arange(bs, dtype=dtype), indexing="ij")
    dx, dy = xs - c, ys - c
    out = torch.zeros(9, bs, bs, dtype=dtype)
    for o in range(9):
        t = math.radians(20 * o)
        ex, ey = -math.sin(t), math.cos(t)  # edge direction
        along = dx * ex + dy * ey
        across = (dx * ey - dy * ex).abs()
        out[o] = (1 - across).clamp(min=0) * (along.abs() <= bs / 2).to(dtype)
    return out


def hog_glyphs(weights: torch.Tensor, bs: int = 20) -> torch.Tensor:
    """Glyph image of one 9-bin orientation map.

    Args:
        weights: ``(9, h, w)`` orientation weights (e.g. channels 18..26 of a HOG
            template); negative weights are drawn as 0.
        bs: tile side, pixels.

    Returns:
        ``(h·bs, w·bs)`` float, same dtype, not normalised (sums of weighted stencils).
    """
    weights = check_tensor(weights, "weights", [9, "h", "w"], floating=True)
    st = glyph_stencils(bs, weights.dtype).to(weights.device)
    w = weights.clamp(min=0)
    img = torch.einsum("ohw,oyx->hywx", w, st)
    h, _, ww, _ = img.shape
    return img.reshape(h * bs, ww * bs)


def template_picture(template: torch.Tensor, groups: dict[str, tuple[int, int]], bs: int = 20) -> torch.Tensor:
    """One template drawn group by group, side by side (e.g. RGB | depth).

    Args:
        template: ``(C, fs, fs)`` filter weights over all backbone channels.
        groups: channel ranges ``{"rgb": (0, 32), "depth": (32, 64)}`` (the backbone's).
        bs: tile side.

    Returns:
        ``(fs·bs, n_groups·fs·bs + (n_groups - 1)·gap)`` float in [0, 1], each group
        scaled by its own maximum (a 1-pixel gap of 1s between groups).
    """
    template = check_tensor(template, "template", ["C", "fs1", "fs2"], floating=True)
    tiles = []
    for name, (a, b) in groups.items():
        if not (0 <= a < b <= template.shape[0]):
            raise ValueError(f"groups[{name!r}]: channel range ({a}, {b}) outside the template's {template.shape[0]} channels")
        g = template[a:b]
        if b - a == 32:
            img = hog_glyphs(g[INSENSITIVE], bs)
        else:
            img = torch.linalg.vector_norm(g, dim=0).repeat_interleave(bs, 0).repeat_interleave(bs, 1)
        m = float(img.max())
        tiles.append(img / m if m > 0 else img)
    gap = torch.ones(template.shape[1] * bs, 1, dtype=template.dtype, device=template.device)
    parts = []
    for i, t in enumerate(tiles):
        if i:
            parts.append(gap)
        parts.append(t)
    return torch.cat(parts, dim=1)


def templates_picture(filters: torch.Tensor, groups: dict[str, tuple[int, int]], bs: int = 10, gap: int = 4) -> torch.Tensor:
    """Figure 1a: every (part, type) template, parts across, types down.

    Args:
        filters: ``(P, T, C, fs, fs)`` filter weights.
        groups: the backbone's channel groups (drawn side by side in each tile).
        bs: tile side per cell; gap: pixels between tiles.

    Returns:
        ``(T·(th + gap) - gap, P·(tw + gap) - gap)`` float in [0, 1].
    """
    filters = check_tensor(filters, "filters", ["P", "T", "C", "fs1", "fs2"], floating=True)
    p_num, t_num = filters.shape[:2]
    tiles = [[template_picture(filters[p, t].detach(), groups, bs) for p in range(p_num)] for t in range(t_num)]
    th, tw = tiles[0][0].shape
    out = torch.zeros(t_num * (th + gap) - gap, p_num * (tw + gap) - gap, dtype=filters.dtype)
    for t in range(t_num):
        for p in range(p_num):
            out[t * (th + gap): t * (th + gap) + th, p * (tw + gap): p * (tw + gap) + tw] = tiles[t][p].cpu()
    return out


def tree_layout(parents: list[int] | torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Rest positions of all parts: root at (0, 0), child = parent + anchor.

    Args:
        parents: ``(P,)`` parents, -1 for the root (parents precede children).
        anchors: ``(P, 2)`` 0-based anchors (cells), ``dx = x_par + ax - x_child``.

    Returns:
        ``(P, 2)`` float64 top-left cells, shifted so the minimum is 0.
    """
    anchors = check_tensor(anchors, "anchors", ["P", 2], floating=True)
    par = [int(v) for v in torch.as_tensor(parents).flatten().tolist()]
    if len(par) != anchors.shape[0]:
        raise ValueError(f"parents: expected {anchors.shape[0]} entries, got {len(par)}")
    pos = torch.zeros(len(par), 2, dtype=torch.float64)
    a = anchors.detach().to(torch.float64).cpu()
    for p, q in enumerate(par):
        if q >= 0:
            if q >= p:
                raise ValueError(f"parents: part {p} has parent {q}; parents must precede children")
            pos[p] = pos[q] + a[p]
    return pos - pos.amin(0)


def tree_picture(
    parents: list[int] | torch.Tensor,
    anchors: torch.Tensor,
    filters: torch.Tensor,
    groups: dict[str, tuple[int, int]],
    bs: int = 8,
    group: str | None = None,
) -> np.ndarray:
    """Figure 1b: each part's template glyph at its rest position, lines joining parent and child.

    Args:
        parents: ``(P,)``.
        anchors: ``(P, 2)`` cells (for one choice of types).
        filters: ``(P, C, fs, fs)`` the templates of the chosen types.
        groups: channel groups; ``group`` names the one drawn (default the first).
        bs: pixels per cell.

    Returns:
        ``(H, W, 3)`` uint8 RGB picture.
    """
    import cv2

    filters = check_tensor(filters, "filters", ["P", "C", "fs1", "fs2"], floating=True)
    pos = tree_layout(parents, anchors)
    name = group or next(iter(groups))
    if name not in groups:
        raise ValueError(f"group: {name!r} is not one of {list(groups)}")
    fs = filters.shape[-1]
    size = ((pos.amax(0) + fs) * bs).ceil().to(torch.int64).tolist()
    canvas = np.zeros((int(size[1]), int(size[0]), 3), dtype=np.uint8)
    for p in range(filters.shape[0]):
        g = template_picture(filters[p].detach(), {name: groups[name]}, bs).cpu().numpy()
        x0, y0 = int(round(float(pos[p, 0]) * bs)), int(round(float(pos[p, 1]) * bs))
        tile = (g * 255).astype(np.uint8)
        sl = canvas[y0: y0 + tile.shape[0], x0: x0 + tile.shape[1]]
        np.maximum(sl, tile[: sl.shape[0], : sl.shape[1], None], out=sl)
        cv2.rectangle(canvas, (x0, y0), (x0 + fs * bs - 1, y0 + fs * bs - 1), (80, 80, 255), 1)
    par = [int(v) for v in torch.as_tensor(parents).flatten().tolist()]
    for p, q in enumerate(par):
        if q >= 0:
            c1 = tuple(int(round((float(pos[q, i]) + fs / 2) * bs)) for i in range(2))
            c2 = tuple(int(round((float(pos[p, i]) + fs / 2) * bs)) for i in range(2))
            cv2.line(canvas, c1, c2, (255, 60, 60), 2)
    return canvas


def save_image(path: str | Path, image: torch.Tensor | np.ndarray) -> Path:
    """Write a PNG atomically (temporary file in the same folder, then ``os.replace``).

    Args:
        path: destination ``.png``.
        image: float ``(H, W)`` in [0, 1], or uint8 ``(H, W)`` / ``(H, W, 3)`` RGB.
    """
    path = Path(path)
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if image.dtype != np.uint8:
        image = (np.clip(image, 0, 1) * 255).round().astype(np.uint8)
    if image.ndim == 3:
        image = image[..., ::-1]  # RGB -> BGR for OpenCV
    return atomic_write_png(path, np.ascontiguousarray(image))
