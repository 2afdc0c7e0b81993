"""The evaluation pictures: precision-recall curves, per-joint bars, qualitative grids.

Section 3 of Martinez et al. (VISIGRAPP 2017): the APK precision-recall curves (3.1), the
per-joint comparison of two models (Tables 1-3 as a chart) and the qualitative comparison
of Figures 6-7 (rows = models, the skeleton drawn on the RGB and on the depth image).

Figures are built with matplotlib's object API on the Agg canvas (no pyplot, no global
state, no display needed); :func:`save_png` writes one atomically and :func:`figure_png`
returns the PNG bytes. Sizes are given in pixels and the PNG has exactly that size.
Image conventions: RGB ``(3, H, W)`` values 0..255 (float or uint8), depth ``(1, H, W)`` or
``(H, W)`` millimetres (0 = no reading), joints ``(J, 2)`` 0-based pixels ``x, y``
(NaN = not drawn).
"""

from __future__ import annotations

import io
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.io import atomic_write_bytes
from dpm4d_torch.evaluation.metrics import GROUPS, PRCurve
from dpm4d_torch.model.skeleton import load_joint_set

__all__ = [
    "QualitativeFrame",
    "new_figure",
    "figure_png",
    "save_png",
    "plot_pr_curves",
    "plot_bars",
    "plot_qualitative",
]

_DPI = 100


def new_figure(width: int, height: int, dpi: int = _DPI) -> Figure:
    """An Agg-backed figure of ``width x height`` pixels."""
    if width < 16 or height < 16:
        raise ValueError(f"size: expected at least 16 x 16 pixels, got {width} x {height}")
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def figure_png(fig: Figure) -> bytes:
    """The figure as PNG bytes, at its own size and dpi."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return buf.getvalue()


def save_png(fig: Figure, path: str | os.PathLike) -> Path:
    """Write the figure to ``path`` as a PNG, atomically (temp file + ``os.replace``)."""
    return atomic_write_bytes(path, figure_png(fig))


def _names(joint_names: Sequence[str] | str, J: int) -> tuple[tuple[str, ...], tuple[str | None, ...]]:
    if isinstance(joint_names, str):
        js = load_joint_set(joint_names)
        names, groups = js.names, js.groups
    else:
        names = tuple(joint_names)
        groups = tuple(_guess_group(n) for n in names)
    if len(names) != J:
        raise ValueError(f"joint_names: {len(names)} names for {J} curves")
    return names, groups


def _guess_group(name: str) -> str | None:
    n = name.lower()
    for g, keys in (
        ("head", ("head",)), ("shoulder", ("shoulder",)), ("elbow", ("elbow",)), ("wrist", ("wrist", "hand")),
        ("hip", ("hip",)), ("knee", ("knee",)), ("ankle", ("ankle", "foot")),
    ):
        if any(k in n for k in keys):
            return g
    return None


def plot_pr_curves(
    curves: Sequence[PRCurve],
    joint_names: Sequence[str] | str = "cad60",
    *,
    title: str | None = None,
    size: tuple[int, int] = (1200, 600),
) -> Figure:
    """Precision-recall curves of the APK evaluation, one panel per joint group.

    Args:
        curves: ``J`` curves from :func:`dpm4d_torch.evaluation.metrics.precision_recall`.
        joint_names: a joint set name (``"cad60"``, ``"parse"``) or ``J`` names; joints are
            grouped into the seven columns (head ... ankle), left and right in one panel.
        title: figure title.
        size: ``(width, height)`` pixels.

    Returns:
        The figure (``save_png`` to write it).
    """
    names, groups = _names(joint_names, len(curves))
    fig = new_figure(*size)
    axes = fig.subplots(2, 4, squeeze=False).ravel()
    for ax, g in zip(axes, GROUPS):
        members = [k for k, gg in enumerate(groups) if gg == g]
        for k in members:
            c = curves[k]
            if c.positives == 0 or c.recall.numel() == 0:
                ax.plot([], [], label=f"{names[k]} (no data)")
                continue
            ap = "n/a" if math.isnan(c.ap) else f"{c.ap:.1f}"
            ax.plot(c.recall.numpy(), c.precision.numpy(), drawstyle="steps-post", label=f"{names[k]} AP {ap}")
        ax.set_title(g)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.grid(True, alpha=0.3)
        if members:
            ax.legend(fontsize=7, loc="lower left")
    axes[-1].set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_bars(
    values: Mapping[str, Mapping[str, float | None]],
    columns: Sequence[str] | None = None,
    *,
    ylabel: str = "PCK (%)",
    title: str | None = None,
    size: tuple[int, int] = (900, 420),
) -> Figure:
    """Per-joint bars of two or more models side by side (the tables as a chart).

    Args:
        values: ``{model label: {column: value}}``, e.g. :func:`metrics.group_joints`
            outputs; ``None``/NaN values draw no bar and are marked ``n/a``.
        columns: the columns, in order (default: the first model's keys).
        ylabel, title: axis label and title.
        size: ``(width, height)`` pixels.
    """
    if not values:
        raise ValueError("values: expected at least one model")
    models = list(values)
    cols = list(columns) if columns is not None else list(next(iter(values.values())))
    fig = new_figure(*size)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(models)
    x = np.arange(len(cols), dtype=np.float64)
    for m, model in enumerate(models):
        v = np.array([_num(values[model].get(c)) for c in cols], dtype=np.float64)
        pos = x - 0.4 + width * (m + 0.5)
        bars = ax.bar(pos, np.nan_to_num(v, nan=0.0), width, label=model)
        for b, val in zip(bars, v):
            txt = "n/a" if math.isnan(val) else f"{val:.1f}"
            ax.annotate(txt, (b.get_x() + b.get_width() / 2, b.get_height()), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x)
    ax.set_xticklabels(cols)
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig


def _num(v: object) -> float:
    return float("nan") if v is None else float(v)


@dataclass
class QualitativeFrame:
    """One frame of a qualitative grid.

    Attributes:
        rgb: ``(3, H, W)`` RGB 0..255 (float or uint8).
        joints: ``(J, 2)`` predicted joints, pixels (NaN: not drawn).
        depth: ``(1, H, W)`` or ``(H, W)`` depth in mm (0 = no reading), or ``None``.
        truth: ``(J, 2)`` ground-truth joints drawn dashed, or ``None``.
        caption: text in the panel's corner (e.g. the frame number).
    """

    rgb: torch.Tensor
    joints: torch.Tensor
    depth: torch.Tensor | None = None
    truth: torch.Tensor | None = None
    caption: str = ""


def _rgb_image(rgb: torch.Tensor, name: str) -> np.ndarray:
    rgb = check_tensor(rgb, name, [3, "H", "W"])
    return rgb.detach().to(torch.float64).clamp(0, 255).round().to(torch.uint8).permute(1, 2, 0).cpu().numpy()


def _depth_image(depth: torch.Tensor, name: str) -> np.ndarray:
    d = check_tensor(depth, name, None, floating=None)
    if d.dim() == 3 and d.shape[0] == 1:
        d = d[0]
    if d.dim() != 2:
        raise ValueError(f"{name}: expected (1, H, W) or (H, W), got shape {tuple(depth.shape)}")
    d = d.detach().to(torch.float64).cpu().numpy()
    valid = d > 0
    out = np.zeros(d.shape, dtype=np.float64)
    if valid.any():
        lo, hi = d[valid].min(), d[valid].max()
        out[valid] = 1.0 - 0.8 * (d[valid] - lo) / max(hi - lo, 1e-9)  # near = bright, none = black
    return out


def _draw_pose(ax, pts: torch.Tensor | None, bones: Sequence[tuple[int, int]], colour: str, dashed: bool, name: str) -> None:
    if pts is None:
        return
    p = check_tensor(pts, name, ["J", 2]).detach().to(torch.float64).cpu().numpy()
    for a, b in bones:
        if a < len(p) and b < len(p) and np.isfinite(p[[a, b]]).all():
            ax.plot(p[[a, b], 0], p[[a, b], 1], color=colour, linewidth=1.5, linestyle="--" if dashed else "-")
    ok = np.isfinite(p).all(axis=1)
    ax.scatter(p[ok, 0], p[ok, 1], s=9, c=colour, zorder=3)


def plot_qualitative(
    rows: Sequence[tuple[str, Sequence[QualitativeFrame]]],
    bones: Sequence[tuple[int, int]] | str = "cad60",
    *,
    panel_size: tuple[int, int] = (320, 240),
    colour: str = "yellow",
    truth_colour: str = "cyan",
) -> Figure:
    """A grid of qualitative results (Figures 6-7): one row per model, skeletons drawn.

    Args:
        rows: ``[(model label, frames), ...]``; every row has the same number of frames.
            Each frame gives one RGB panel and, when its ``depth`` is set, a depth panel
            beside it; the label is written in the row's first panel.
        bones: joint index pairs to join, or a joint set name (its ``bones``).
        panel_size: ``(width, height)`` pixels of one panel; the figure is
            ``columns * width`` by ``rows * height`` pixels.
        colour, truth_colour: line colours of the prediction and the truth.
    """
    if not rows:
        raise ValueError("rows: expected at least one (label, frames) row")
    if isinstance(bones, str):
        bones = load_joint_set(bones).bones
    counts = {len(frames) for _, frames in rows}
    if len(counts) != 1 or 0 in counts:
        raise ValueError(f"rows: every row needs the same, non-zero number of frames; got {sorted(counts)}")
    nf = counts.pop()
    with_depth = [any(fr[i].depth is not None for _, fr in rows) for i in range(nf)]
    ncols = nf + sum(with_depth)
    pw, ph = panel_size
    fig = new_figure(ncols * pw, len(rows) * ph)
    for r, (label, frames) in enumerate(rows):
        col = 0
        for i, fr in enumerate(frames):
            panels = [("rgb", _rgb_image(fr.rgb, f"rows[{r}].frames[{i}].rgb"))]
            if with_depth[i]:
                if fr.depth is not None:
                    panels.append(("depth", _depth_image(fr.depth, f"rows[{r}].frames[{i}].depth")))
                else:
                    panels.append(("depth", None))
            for kind, img in panels:
                ax = fig.add_axes((col / ncols, 1 - (r + 1) / len(rows), 1 / ncols, 1 / len(rows)))
                ax.set_axis_off()
                if img is not None:
                    if kind == "rgb":
                        ax.imshow(img, interpolation="nearest")
                    else:
                        ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
                    h, w = img.shape[:2]
                    ax.set_xlim(-0.5, w - 0.5)
                    ax.set_ylim(h - 0.5, -0.5)
                    _draw_pose(ax, fr.truth, bones, truth_colour, True, f"rows[{r}].frames[{i}].truth")
                    _draw_pose(ax, fr.joints, bones, colour, False, f"rows[{r}].frames[{i}].joints")
                text = label if col == 0 else ""
                if fr.caption and kind == "rgb":
                    text = f"{text}  {fr.caption}".strip()
                if text:
                    ax.text(0.02, 0.97, text, transform=ax.transAxes, va="top", ha="left", fontsize=9,
                            color="white", bbox=dict(facecolor="black", alpha=0.6, pad=2, edgecolor="none"))
                col += 1
    return fig
