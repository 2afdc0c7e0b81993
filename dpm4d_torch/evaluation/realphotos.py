"""The real-photo check of an RGB model: PCK on labelled people of public benchmarks.

Every accuracy figure of the synthetic set comes from the project's own renderer; this
check runs a model on real photos: the small samples of ``shared/realdata`` (MPII Human
Pose, COCO keypoints, JHMDB; 20 labelled people; see its README) or any folder with the same
layout (``mpii/*.json`` in the MPII list format, ``coco/*.json`` and ``jhmdb/*.json`` in the
COCO keypoints format, images beside them).

Protocol: one crop per person around its labelled keypoints, scaled to a person height of
200 px (``data.photos``); the model's best detection per crop that overlaps the person's box
(``metrics.select_top_detection``, as ``eval.py``); PCK at ``alpha`` (0.2) with the scale
``max(h, w)`` of the person's labelled-keypoint box (``metrics.pck``), per joint, then per
group (shoulder, elbow, wrist, hip, knee, ankle: left and right averaged,
``metrics.group_joints``); ``mean`` is the mean of the six groups and ``pooled`` the
percentage of all counted joints of the six groups (every labelled joint weighs the same).

Command line::

    python -m dpm4d_torch.evaluation.realphotos --model shared:refdata/pose-release/v1.4/PARSE_model.mat
    python -m dpm4d_torch.evaluation.realphotos --model OUT/model.pt --out OUT/realphotos.json

``--model``: a pose-release ``.mat`` or a ``model.pt`` of ``train.py``
(``model.loading.load_estimator``); RGB models only (the photos have no depth).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any, Sequence

import torch

from dpm4d_torch.config import _locate
from dpm4d_torch.evaluation import metrics as M
from dpm4d_torch.evaluation.run import collate_frames, evaluate, evaluated_poses, Predictions, write_json
from dpm4d_torch.model.loading import load_estimator
from dpm4d_torch.model.skeleton import load_joint_set
from dpm4d_torch.paths import shared_dir
from dpm4d_torch.pipeline import PosePipeline

__all__ = ["JOINT_GROUPS", "REALDATA_SETS", "realdata_sets", "score_predictions", "realphoto_check", "format_table", "main"]

#: The groups of the real-photo metric (the head, neck and torso are not scored).
JOINT_GROUPS = ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")

#: The sub-folders of a real-data root: ``(name, folder, dataset class)``.
REALDATA_SETS = (
    ("mpii", "mpii", "dpm4d_torch.data.mpii.MPIIDataset"),
    ("coco", "coco", "dpm4d_torch.data.coco.COCOKeypointsDataset"),
    ("jhmdb", "jhmdb", "dpm4d_torch.data.coco.COCOKeypointsDataset"),
)


def _default_root() -> Path:
    s = shared_dir()
    if s is None:
        raise ValueError("root: not given and the shared folder (../shared, DPM4D_SHARED) is absent")
    return s / "realdata"


def realdata_sets(root: str | os.PathLike | None = None, **dataset_kwargs: Any) -> dict[str, Any]:
    """The datasets of a real-data root, ``{name: dataset}`` in :data:`REALDATA_SETS` order.

    Args:
        root: the folder (default ``shared/realdata``); a sub-folder that is absent is left out.
        dataset_kwargs: passed to every dataset (``height``, ``margin``).

    Raises:
        ValueError: the root is absent or holds none of the sub-folders.
    """
    root = Path(root) if root is not None else _default_root()
    if not root.is_dir():
        raise ValueError(f"root: no such folder: {root}")
    out = {}
    for name, folder, target in REALDATA_SETS:
        if (root / folder).is_dir():
            out[name] = _locate(target)(root / folder, **dataset_kwargs)
    if not out:
        raise ValueError(f"root: {root} holds none of the folders {[f for _, f, _ in REALDATA_SETS]}")
    return out


def score_predictions(pred: Any, alpha: float = 0.2, joint_set: str = "cad60") -> dict[str, Any]:
    """The real-photo metric of gathered predictions (``evaluation.run.Predictions``).

    Returns:
        ``{"people", "per_joint": {joint: PCK}, "groups": {group: PCK}, "mean", "pooled",
        "counted": {joint: labelled joints}}``, percent, ``None`` where nothing is counted.
    """
    js = load_joint_set(joint_set)
    pose, _ = evaluated_poses(pred)
    per_joint = M.pck(pose, pred.gt_2d, pred.bbox, alpha=alpha, visible=pred.visible)
    vis = torch.isfinite(pred.gt_2d).all(-1)
    if pred.visible is not None:
        vis = vis & pred.visible
    counted = vis.sum(0)
    groups = M.group_joints(per_joint, js.name)
    scored = [j for j, g in enumerate(js.groups) if g in JOINT_GROUPS]
    hits = sum(float(per_joint[j]) * int(counted[j]) / 100.0 for j in scored if int(counted[j]))
    total = sum(int(counted[j]) for j in scored)
    six = [groups[g] for g in JOINT_GROUPS]

    def num(v: float) -> float | None:
        return None if v is None or math.isnan(v) else float(v)

    return {
        "people": int(pred.gt_2d.shape[0]),
        "per_joint": {js.names[j]: num(float(per_joint[j])) for j in scored},
        "counted": {js.names[j]: int(counted[j]) for j in scored},
        "groups": {g: num(groups[g]) for g in JOINT_GROUPS},
        "mean": num(sum(six) / len(six)) if not any(math.isnan(v) for v in six) else None,
        "pooled": 100.0 * hits / total if total else None,
    }


def _concat(preds: Sequence[Any]) -> Any:
    cat = lambda xs: torch.cat(xs) if all(x is not None for x in xs) else None  # noqa: E731
    return Predictions(
        pred_2d=cat([p.pred_2d for p in preds]), gt_2d=cat([p.gt_2d for p in preds]), pred_3d=None, gt_3d=None,
        bbox=cat([p.bbox for p in preds]), visible=cat([p.visible for p in preds]),
        scores=cat([p.scores for p in preds]), candidates=[c for p in preds for c in p.candidates],
        candidate_scores=[s for p in preds for s in p.candidate_scores], seconds=sum(p.seconds for p in preds),
    )


def realphoto_check(
    model: str | os.PathLike | Any,
    root: str | os.PathLike | None = None,
    *,
    alpha: float = 0.2,
    thresh: float | None = -math.inf,
    dtype: torch.dtype = torch.float32,
    batch_size: int = 4,
    progress: bool = False,
) -> dict[str, Any]:
    """PCK of an RGB model on the real photos of ``root``, per dataset and over all.

    Args:
        model: a checkpoint path (``.mat`` of pose-release or ``model.pt``; ``shared:REL``
            allowed) or an estimator with ``detect`` and ``skeleton``.
        root: the real-data folder (default ``shared/realdata``; see :func:`realdata_sets`).
        alpha: the PCK threshold factor.
        thresh: detection threshold (``-inf``, the default: every root location is a
            candidate, so the best detection of each crop always exists; ``None``: the model's
            own threshold, under which a crop may get no detection, a miss).
        dtype: float32 or float64 images and model.
        batch_size: crops per ``detect`` call (equal-size crops only).
        progress: a tqdm bar per dataset.

    Returns:
        ``{"model": info, "alpha", "thresh", "sets": {name: score}, "overall": score,
        "skipped": {name: [(where, reason)]}, "predictions": {name: [per-person records]}}``
        with ``score`` as :func:`score_predictions` returns it.
    """
    if isinstance(model, (str, os.PathLike)):
        est, skeleton, info = load_estimator(model)
    else:
        est, skeleton = model, model.skeleton
        info = {"checkpoint": None, "kind": type(model).__name__, "skeleton": skeleton.name}
    uses_depth = bool(getattr(est, "uses_depth", getattr(getattr(est, "backbone", None), "uses_depth", False)))
    if uses_depth:
        raise ValueError(f"model: {info.get('checkpoint') or info['kind']} uses depth (an RGB-D backbone); "
                         "the real photos have none (RGB models only)")
    sets = realdata_sets(root)
    if hasattr(est, "to"):
        est = est.to(dtype)
    if hasattr(est, "eval"):
        est.eval()
    out: dict[str, Any] = {"model": dict(info, skeleton=skeleton.name), "alpha": float(alpha),
                           "thresh": None if thresh is None else float(thresh),
                           "sets": {}, "skipped": {}, "predictions": {}}
    preds = []
    for name, ds in sets.items():
        pipe = PosePipeline(est, skeleton, target=ds.joint_set, thresh=thresh)
        loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0,
                                             collate_fn=collate_frames)
        p = evaluate(pipe, loader, dtype=dtype, progress=progress, total=len(ds))
        preds.append(p)
        out["sets"][name] = score_predictions(p, alpha, ds.joint_set)
        out["skipped"][name] = [list(s) for s in ds.skipped]
        out["predictions"][name] = _records(ds, p)
    out["overall"] = score_predictions(_concat(preds), alpha, sets[next(iter(sets))].joint_set)
    return out


def _records(ds: Any, pred: Any) -> list[dict]:
    """Per person: what was scored (crop-pixel joints, truth, box, score), for recomputing."""
    pose, _ = evaluated_poses(pred)
    recs = []
    for i, person in enumerate(ds.people):
        recs.append({"where": person.where, "image": str(person.image), **{k: v for k, v in person.info.items()},
                     "pred_2d": pose[i].tolist(), "gt_2d": pred.gt_2d[i].tolist(),
                     "visible": pred.visible[i].tolist() if pred.visible is not None else None,
                     "bbox": pred.bbox[i].tolist() if pred.bbox is not None else None,
                     "best_score": float(pred.scores[i])})
    return recs


def format_table(result: dict) -> str:
    """The check as a markdown table: one row per dataset and one for all, PCK per group."""
    a = result["alpha"]
    cols = list(JOINT_GROUPS) + ["mean", "pooled"]
    lines = [f"PCK@{a:g} (%), {result['model'].get('checkpoint') or result['model'].get('kind')} "
             f"(skeleton {result['model'].get('skeleton')})", "",
             "| set | people | " + " | ".join(cols) + " |", "|---|---|" + "---|" * len(cols)]

    def cell(v: float | None) -> str:
        return "n/a" if v is None else f"{v:.1f}"

    rows = list(result["sets"].items()) + [("all", result["overall"])]
    for name, s in rows:
        vals = [s["groups"][g] for g in JOINT_GROUPS] + [s["mean"], s["pooled"]]
        lines.append(f"| {name} | {s['people']} | " + " | ".join(cell(v) for v in vals) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dpm4d_torch.evaluation.realphotos --model PATH [--root DIR] [--out FILE]``."""
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.evaluation.realphotos", description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="pose-release .mat or model.pt (shared:REL allowed)")
    ap.add_argument("--root", default=None, help="real-data folder (default: shared/realdata)")
    ap.add_argument("--alpha", type=float, default=0.2, help="PCK threshold factor (default 0.2)")
    ap.add_argument("--thresh", default="-inf", help="detection threshold; 'model': the model's own (default -inf)")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--out", default=None, help="write the result (scores and per-person predictions) as JSON here")
    args = ap.parse_args(argv)
    if args.out is not None and Path(args.out).exists():
        ap.error(f"--out: {args.out} exists (not overwritten)")
    try:
        thresh = None if args.thresh == "model" else float(args.thresh)
    except ValueError:
        ap.error(f"--thresh: expected a number or 'model', got {args.thresh!r}")
    if not args.alpha > 0:
        ap.error(f"--alpha: expected a positive number, got {args.alpha}")
    try:
        res = realphoto_check(args.model, args.root, alpha=args.alpha, thresh=thresh,
                              dtype=getattr(torch, args.dtype))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table(res))
    skipped = sum(len(v) for v in res["skipped"].values())
    if skipped:
        print(f"\n{skipped} annotation(s) gave no crop (no or one labelled keypoint, crowds): see 'skipped' in --out")
    if args.out is not None:
        write_json(args.out, res)
        print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
