"""report.md and the pictures of an evaluation or an experiment; the comparison with the paper's numbers."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Sequence

import torch

from dpm4d_torch.config import _plain, atomic_write_text
from dpm4d_torch.evaluation.run.records import Evaluation
from dpm4d_torch.evaluation.run.outputs import write_json
from dpm4d_torch.evaluation import metrics as M, report
from dpm4d_torch.io import atomic_write_png
from dpm4d_torch.kinematics import polisphere as PS
from dpm4d_torch.paths import config_dir


PAPER_COLUMNS = ("head", "shoulder", "wrist", "hip", "ankle", "mean")


def paper_rows(metrics: dict, alpha: float = 0.1) -> dict[str, dict[str, float | None]]:
    """The paper's table rows of one evaluation: ``{"APK": {col: v}, "PCK": ..., "error": ...}``.

    APK/PCK at ``alpha`` in percent, ``error`` the mean 2-D error in pixels; columns
    :data:`PAPER_COLUMNS`.
    """
    a = f"{float(alpha):g}"
    src = {"APK": metrics.get(f"apk@{a}"), "PCK": metrics.get(f"pck@{a}"), "error": metrics.get("error_px")}
    out = {}
    for k, block in src.items():
        if block is None:
            raise ValueError(f"metrics: no {k} at alpha {a} (alphas evaluated: {[m for m in metrics if '@' in m]})")
        out[k] = {c: block.get(c) for c in PAPER_COLUMNS}
    return out


def _fmt(v: Any) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{float(v):.2f}"


def comparison_markdown(measured: dict[str, dict], paper: dict, labels: dict[str, str] | None = None) -> str:
    """Markdown comparing measured numbers with the paper's (quoted in the experiment YAML).

    Args:
        measured: ``{row: paper_rows(...)}``.
        paper: ``{row: {"APK": {col: v}, "PCK": ..., "error": ...}}`` (``experiment.paper.rows``).
        labels: row display names.

    Returns:
        One table per row present in both: ``keypoint | column | paper | measured | measured - paper``.
    """
    labels = labels or {}
    lines = []
    for row, table in measured.items():
        if row not in paper:
            continue
        lines.append(f"**{labels.get(row, row)}**\n")
        lines.append("| keypoint | " + " | ".join(PAPER_COLUMNS) + " |")
        lines.append("|---|" + "---|" * len(PAPER_COLUMNS))
        for kp in ("APK", "PCK", "error"):
            if kp not in paper[row]:
                continue
            cells = []
            for c in PAPER_COLUMNS:
                p, m = paper[row][kp].get(c), table[kp].get(c)
                d = "" if p is None or m is None else f" ({float(m) - float(p):+.2f})"
                cells.append(f"{_fmt(p)} / {_fmt(m)}{d}")
            lines.append(f"| {kp} paper / measured (diff) | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_png(path: str | os.PathLike, image: torch.Tensor) -> Path:
    """``(3, H, W)`` float 0..255 RGB (or ``(H, W)`` grey) as a PNG, atomically
    (``dpm4d_torch.io.atomic_write_png``)."""
    import numpy as np

    img = image.detach().to(torch.float64).clamp(0, 255).round().to(torch.uint8)
    arr = img.permute(1, 2, 0).numpy()[..., ::-1] if img.dim() == 3 else img.numpy()
    return atomic_write_png(path, np.ascontiguousarray(arr))


def polisphere_fits(keep: Sequence[dict], camera: Any) -> tuple[torch.Tensor | None, list[int]]:
    """The polisphere body (paper section 2.4, Fig. 8) on the kept frames' 3-D joints.

    Args:
        keep: :attr:`Predictions.keep` entries with ``pred_3d`` ``(15, 3)`` mm (RGB camera
            frame) and ``rgb`` ``(3, H, W)``.
        camera: the RGB camera (pinhole intrinsics).

    Returns:
        ``(B, 3, H, W)`` float 0..255 RGB with the shaded spheres blended in
        (``kinematics.polisphere.render`` + ``overlay``; layout from
        ``configs/body/polisphere.yaml``, radii from ``configs/body/default.yaml``), and the
        frame numbers drawn. A sphere placed from a joint that is not in 3-D (a limb not
        inferred, the hidden foot of a partial leg) is left out; a frame without the torso's
        joints is left out; ``(None, [])`` when no frame is left.
    """
    if camera is None:
        return None, []
    import yaml

    body = yaml.safe_load((config_dir() / "body" / "default.yaml").read_text())
    layout = PS.load_polisphere_layout()
    spec = PS.body_polisphere_spec(body, layout)
    used = ((spec.weights != 0) | (spec.dir_weights != 0)).to(torch.float64)  # (S, J): joints each sphere uses
    torso = (spec.part_id == PS.PART_NAMES.index("torso")).to(torch.float64)
    rows, placeable = [], []
    for k in keep:
        j = k.get("pred_3d")
        if j is None:
            continue
        missing = (~torch.isfinite(j).all(-1)).to(torch.float64)
        ok = (used @ missing) == 0  # (S,) spheres from finite joints only
        if bool(ok[torso.bool()].all()):
            rows.append(k)
            placeable.append(ok)
    if not rows:
        return None, []
    joints = torch.nan_to_num(torch.stack([k["pred_3d"] for k in rows]).to(torch.float64), nan=0.0)
    centres, radii, pid = PS.body_spheres(joints, spec)
    # the spheres of joints not in 3-D go behind the camera (render skips them)
    behind = torch.tensor([0.0, 0.0, -1e4], dtype=centres.dtype)
    centres = torch.where(torch.stack(placeable).unsqueeze(-1), centres, behind)
    H, W = rows[0]["rgb"].shape[-2:]
    rendered = PS.render(centres, radii, pid, camera, int(H), int(W))
    images = torch.stack([k["rgb"] for k in rows]).to(torch.float64)
    return PS.overlay(images, rendered, PS.part_colours(pid, torch.float64)), [int(k["frame"]) for k in rows]


def _report_module():
    return report


def _plots_module():
    from dpm4d_torch.evaluation import plots  # deferred: matplotlib, for the pictures only

    return plots


def write_evaluation(result: Evaluation, report_alpha: float = 0.1, *, pictures: bool = True) -> None:
    """``metrics.json``, ``report.md`` and the pictures of one evaluation, in ``result.out_dir``."""
    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    figs: list[str] = []
    if pictures:
        figs, notes = write_pictures([result], out)
    write_json(out / "metrics.json", result.metrics)
    m = result.metrics
    table = paper_rows(m, report_alpha)
    lines = [
        f"# Evaluation: {result.label}",
        "",
        f"- model: `{m['model'].get('checkpoint')}` ({m['model'].get('kind')}, skeleton {m['model'].get('skeleton')}, "
        f"{m['model'].get('parts')} parts, depth {'yes' if m['model'].get('uses_depth') else 'no'}, "
        f"MSER at test {'yes' if m['model'].get('segmentation_test') else 'no'}, "
        f"3-D lifting: {m['model'].get('lifting')})",
        f"- frames: {m['frames']}; seconds per frame (Algorithm 1 lines 8-12): {m['seconds_per_frame']:.4f}",
        f"- APK/PCK at alpha = {report_alpha:g} (percent), error = mean 2-D joint error (pixels)",
        "",
        _report_module().paper_table({result.label: table}),
        "",
    ]
    if m.get("error_3d_mm"):
        lines += [f"Mean 3-D joint error (mm): " + ", ".join(f"{k} {_fmt(v)}" for k, v in m["error_3d_mm"].items()), ""]
        if m.get("given_3d"):
            lines += ["Joints given in 3-D (percent of the counted true joints; the error is over these): "
                      + ", ".join(f"{k} {_fmt(v)}" for k, v in m["given_3d"].items()), ""]
    lines += [f"![{f}]({f})" for f in figs] + [""] + [f"- {n}" for n in notes]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")


def write_experiment_report(cfg: Any, results: Sequence[Evaluation]) -> Path:
    """``OUT/report.md`` of an experiment: the paper-layout table over its rows, the
    comparison with the paper's numbers, timing, and the two-model pictures."""
    exp = cfg.experiment
    out = Path(cfg.out_dir)
    alpha = float(cfg.eval.get("report_alpha", 0.1))
    by_name = {r.name: r for r in results}
    labels = {r.name: r.label for r in results}
    measured = {r.name: paper_rows(r.metrics, alpha) for r in results}
    paper = _plain(exp.get("paper", {})) or {}
    lines = [f"# {exp.get('title', exp.name)}", ""]
    if exp.get("data_note"):
        lines += [f"> {str(exp.data_note).strip()}", ""]
    lines += [
        f"APK/PCK at alpha = {alpha:g} (percent), error = mean 2-D joint error (pixels); "
        f"{results[0].metrics['frames']} test frames per model.",
        "",
    ]
    columns = list(_plain(exp.get("columns", [])) or [])
    extra = {r.label: {c: (r.metrics.get("row", {}).get("columns", {}) or {}).get(c, "") for c in columns} for r in results}
    lines += [_report_module().paper_table({labels[n]: t for n, t in measured.items()}, extra_columns=extra if columns else None), ""]
    lines += ["## Seconds per frame (Algorithm 1 lines 8-12, this machine)", ""]
    lines += ["| model | frames | seconds per frame | paper |", "|---|---|---|---|"]
    paper_spf = paper.get("seconds_per_frame", {}) or {}
    for r in results:
        p = paper_spf.get(r.name)
        lines.append(f"| {r.label} | {r.metrics['frames']} | {r.metrics['seconds_per_frame']:.4f} | {'' if p is None else p} |")
    if len(results) >= 2 and paper_spf:
        a, b = results[0], results[1]
        if a.name in paper_spf and b.name in paper_spf:
            ratio = a.metrics["seconds_per_frame"] / max(b.metrics["seconds_per_frame"], 1e-12)
            lines += ["", f"Measured speed-up {b.label} over {a.label}: {ratio:.2f}x "
                          f"(paper: {paper_spf[a.name] / paper_spf[b.name]:.2f}x)."]
    lines.append("")
    if paper.get("rows"):
        lines += [f"## Measured against the paper ({paper.get('source', 'the paper')})", "",
                  "Each cell: paper / measured (measured - paper).", "",
                  comparison_markdown(measured, paper["rows"], labels), ""]
    compare = [n for n in (_plain(exp.get("compare", [])) or []) if n in by_name] or [r.name for r in results[:2]]
    if bool(cfg.eval.get("pictures", True)):
        figs, notes = write_pictures([by_name[n] for n in compare], out)
        lines += ["## Pictures", ""] + [f"![{f}]({f})" for f in figs] + [""] + [f"- {n}" for n in notes] + [""]
    lines += ["Per-model reports: " + ", ".join(f"[{r.label}]({r.name}/report.md)" for r in results), ""]
    return atomic_write_text(out / "report.md", "\n".join(lines) + "\n")


def write_pictures(results: Sequence[Evaluation], out: str | os.PathLike) -> tuple[list[str], list[str]]:
    """The pictures of one or two evaluations, in ``out``; returns ``(file names, notes)``.

    - ``pr_<model>.png``: precision-recall curves per joint (APK, section 3);
    - ``qualitative.png``: skeletons on RGB and on depth, one row per model (Figs. 6-7);
    - ``polisphere.png``: the polisphere body on each model's 3-D joints (Fig. 8);
    - ``bars.png`` (two or more models): per-joint PCK side by side.
    The curves, grids and bars are drawn by :mod:`dpm4d_torch.evaluation.plots`.
    """
    out = Path(out)
    figs: list[str] = []
    notes: list[str] = []
    for r in results:
        cam = getattr(r.rig, "rgb", None)
        img, frames = polisphere_fits(r.predictions.keep, cam)
        name = "polisphere.png" if len(results) == 1 else f"polisphere_{r.name}.png"
        if img is None:
            notes.append(f"{name}: not drawn, {r.label} has no kept frame with the body's joints in 3-D")
        else:
            write_png(out / name, torch.cat(list(img), dim=-1))
            figs.append(name)
    try:
        plots = _plots_module()
    except ImportError:
        notes.append("PR curves, qualitative grid, bar chart: not drawn, dpm4d_torch.evaluation.plots is not in the package yet")
        return figs, notes
    figs_p, notes_p = _plots_pictures(plots, results, out)
    return figs_p + figs, notes + notes_p


def _plots_pictures(plots: Any, results: Sequence[Evaluation], out: Path) -> tuple[list[str], list[str]]:
    figs: list[str] = []
    notes: list[str] = []
    single = len(results) == 1
    for r in results:
        p = r.predictions
        a = r.report_alpha
        curves = M.precision_recall(p.candidates, p.candidate_scores, p.gt_2d, p.bbox, alpha=a, visible=p.visible)
        name = "pr_curves.png" if single else f"pr_curves_{r.name}.png"
        plots.save_png(plots.plot_pr_curves(curves, "cad60", title=f"{r.label}: precision-recall per joint (APK, alpha {a:g})"), out / name)
        figs.append(name)
    # qualitative grid: the frames every model kept, one row per model (Figs. 6-7)
    common = sorted(set.intersection(*[{k["frame"] for k in r.predictions.keep} for r in results]))
    if common:
        rows = []
        for r in results:
            by = {k["frame"]: k for k in r.predictions.keep}
            frames = [
                plots.QualitativeFrame(rgb=by[f]["rgb"], joints=by[f]["pred_2d"], depth=by[f]["depth"],
                                       truth=by[f]["gt_2d"], caption=f"frame {f}")
                for f in common
            ]
            rows.append((r.label, frames))
        plots.save_png(plots.plot_qualitative(rows, "cad60"), out / "qualitative.png")
        figs.append("qualitative.png")
    else:
        notes.append("qualitative.png: not drawn, no frame kept (eval.qualitative_frames = 0)")
    if len(results) >= 2:
        a = results[0].report_alpha
        key = f"pck@{a:g}"
        values = {r.label: {c: r.metrics[key].get(c) for c in PAPER_COLUMNS} for r in results}
        plots.save_png(plots.plot_bars(values, list(PAPER_COLUMNS), ylabel=f"PCK@{a:g} (%)",
                                       title=" vs ".join(r.label for r in results)), out / "bars.png")
        figs.append("bars.png")
    return figs, notes
