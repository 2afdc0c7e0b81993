"""Recompute an evaluation's metrics from its ``predictions.jsonl`` and the test set.

    python -m dpm4d_torch.evaluation.score OUT/predictions.jsonl [--data NAME|FILE.yaml]
        [--root DIR] [--subjects K ...] [--out metrics.json]

The predictions file (:mod:`dpm4d_torch.evaluation.predictions`, written by ``eval.py``)
holds every detection of every frame and, in its header, the evaluation's config, model
and timings; the ground truth is read again from the test set. Without ``--data`` the test
set is the header config's ``data`` (``data.root``, ``data.test_subjects``); ``--data``
names a data config (``configs/data/NAME.yaml``) or a YAML file of the same layout,
``--root`` and ``--subjects`` override its root and test subjects. The data set is not
generated here: it must exist. The metrics are those of eval.py's metrics.json
(:func:`dpm4d_torch.evaluation.run.metrics_dict`, section 3 of the paper), computed from the
same numbers in the same order, so the two files hold the same dict.

Without ``--out`` the metrics JSON goes to standard output; ``--out`` never replaces an
existing file.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any, Sequence

import torch

from dpm4d_torch.evaluation.predictions import _json_safe, read_predictions, write_new_file
from dpm4d_torch.evaluation.run import build_test_set, metrics_dict, Predictions
from dpm4d_torch.geometry.rigid import transform_points
from dpm4d_torch.config import load_data_config

__all__ = ["score", "predictions_from_records", "data_config", "main"]

logger = logging.getLogger(__name__)


def data_config(header_config: dict | None, data: str | None = None, root: str | None = None,
                subjects: Sequence[int] | None = None) -> dict:
    """The plain ``data`` config node of the test set to score against.

    Args:
        header_config: the predictions header's ``config`` (the evaluation's), or ``None``.
        data: a data config name (``configs/data/<data>.yaml``) or a YAML file; ``None``: the
            header config's ``data``.
        root: replaces ``data.root``; subjects: replaces ``data.test_subjects``.

    Raises:
        ValueError: no data config to be had, an unknown name, a YAML without a ``dataset``.
    """
    if data is None:
        node = (header_config or {}).get("data")
        if not isinstance(node, dict):
            raise ValueError("--data: the predictions header has no data config; name one (e.g. --data cad60 --root DIR)")
        d = dict(node)
    else:
        d = load_data_config(data, "--data")
    if not isinstance(d.get("dataset"), dict) or "_target_" not in d["dataset"]:
        raise ValueError(f"--data: the data config has no dataset with a _target_ ({data or 'the header config'})")
    if root is not None:
        d["root"] = str(root)
    if subjects is not None:
        d["test_subjects"] = [int(s) for s in subjects]
    d["generate"] = None  # score against what exists: never generate a data set here
    return d


def _tensor(rows: list, J: int, dim: int, where: str) -> torch.Tensor:
    """``[[...] | None] * J`` -> ``(J, dim)`` float64, NaN for ``None``."""
    if not isinstance(rows, list) or len(rows) != J:
        raise ValueError(f"{where}: expected {J} joints, got {len(rows) if isinstance(rows, list) else type(rows).__name__}")
    out = torch.full((J, dim), float("nan"), dtype=torch.float64)
    for j, r in enumerate(rows):
        if r is not None:
            if not isinstance(r, list) or len(r) != dim:
                raise ValueError(f"{where}: joint {j}: expected {dim} numbers or null, got {r!r}")
            out[j] = torch.tensor([float(v) for v in r], dtype=torch.float64)
    return out


def _ground_truth(dataset: Any, index: int, record: dict, where: str) -> dict:
    """The item of frame ``index`` (its skeleton alone where the data set reads one without
    the images), checked against the record's ``id``."""
    fast = callable(getattr(dataset, "skeleton", None)) and getattr(dataset, "transform", None) is None
    if fast:
        item = dict(dataset.skeleton(index))
        files = getattr(dataset, "frame_files", None)
        if callable(files):
            item.update(files(index))
        frames = getattr(dataset, "frames", None)
        if frames is not None:
            fr = frames[index]
            item.update(subject=getattr(fr, "subject", None), video=getattr(fr, "video", None),
                        frame=getattr(fr, "frame", None))
    else:
        item = dataset[index]
    rid = record.get("id") or {}
    for k, v in rid.items():
        have = item.get(k)
        if have is None:
            continue
        if isinstance(have, torch.Tensor):
            have = have.item() if have.numel() == 1 else None
        if have is not None and have != v:
            raise ValueError(f"{where}: frame {index} of the test set has {k} = {have!r}, the record says {v!r} "
                             "(another test set than the evaluation's: check --data, --root, --subjects)")
    return item


def predictions_from_records(header: dict, records: Sequence[dict], dataset: Any, where: str = "predictions"):
    """An :class:`~dpm4d_torch.evaluation.run.Predictions` from a predictions file's records
    and the test set's ground truth, frames in the file's order (the evaluation's).

    Raises:
        ValueError: a record whose index is outside the test set, whose id differs from the
            test set's frame, or whose joints are malformed (the line named).
    """
    J = len(header.get("joints") or [])
    if J == 0:
        raise ValueError(f"{where}: the header names no joints")
    if not records:
        raise ValueError(f"{where}: no frame records")
    n = len(dataset)
    pred2, gt2, pred3, gt3, boxes, vis, scores = [], [], [], [], [], [], []
    cands, cscores, cands3 = [], [], []
    lifted_all = all(r.get("joints_3d") is not None for r in records)
    for r in records:
        at = f"{where}: line {r.get('_line', '?')}"
        i = r["index"]
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < n:
            raise ValueError(f"{at}: index {i!r} outside the test set's {n} frames")
        item = _ground_truth(dataset, i, r, at)
        if item.get("joints_2d") is None:
            raise ValueError(f"{at}: frame {i} of the test set has no ground-truth joints_2d")
        pred2.append(_tensor(r["joints_2d"], J, 2, f"{at}: joints_2d"))
        gt2.append(torch.as_tensor(item["joints_2d"], dtype=torch.float64))
        if r.get("joints_3d") is not None and item.get("joints_3d") is not None:
            pred3.append(_tensor(r["joints_3d"], J, 3, f"{at}: joints_3d"))
            gt3.append(torch.as_tensor(item["joints_3d"], dtype=torch.float64))
        if item.get("bbox") is not None:
            boxes.append(torch.as_tensor(item["bbox"]).to(torch.float64))
        if item.get("visible") is not None:
            vis.append(torch.as_tensor(item["visible"]).to(torch.bool))
        dets = r["detections"]
        if not isinstance(dets, list):
            raise ValueError(f"{at}: detections: expected a list")
        s = torch.tensor([float(d["score"]) for d in dets], dtype=torch.float64)
        scores.append(float(s[0]) if len(dets) else float("-inf"))
        cscores.append(s)
        cands.append(torch.stack([_tensor(d["joints_2d"], J, 2, f"{at}: detection {k}") for k, d in enumerate(dets)])
                     if dets else torch.zeros((0, J, 2), dtype=torch.float64))
        if lifted_all:
            cands3.append(torch.stack([_tensor(d.get("joints_3d"), J, 3, f"{at}: detection {k} joints_3d")
                                       for k, d in enumerate(dets)])
                          if dets else torch.zeros((0, J, 3), dtype=torch.float64))
    N = len(records)
    have3 = len(pred3) == N
    gt_3d = torch.stack(gt3) if have3 else None
    rig = getattr(dataset, "camera", None)
    if gt_3d is not None and rig is not None:
        # as evaluate_config: ground truth in the depth camera's frame, predictions in the RGB camera's
        gt_3d = transform_points(rig.transform(torch.float64), gt_3d)
    return Predictions(
        pred_2d=torch.stack(pred2),
        gt_2d=torch.stack(gt2),
        pred_3d=torch.stack(pred3) if have3 else None,
        gt_3d=gt_3d,
        bbox=torch.stack(boxes) if len(boxes) == N else None,
        visible=torch.stack(vis) if len(vis) == N else None,
        scores=torch.tensor(scores, dtype=torch.float64),
        candidates=cands,
        candidate_scores=cscores,
        seconds=float(header.get("seconds") or 0.0),
        candidates_3d=cands3 if lifted_all else None,
    )


def score(path: str | Path, *, data: str | None = None, root: str | None = None,
          subjects: Sequence[int] | None = None, alphas: Sequence[float] | None = None) -> dict:
    """The metrics.json content of a predictions file (see the module docstring).

    Args:
        path: the ``predictions.jsonl``.
        data, root, subjects: the test set (:func:`data_config`).
        alphas: the PCK / APK thresholds; default the header config's ``eval.alphas``.

    Returns:
        The dict eval.py wrote to metrics.json: the metrics, ``seconds_total``, ``model`` and
        ``config`` (the header's).
    """
    from omegaconf import OmegaConf

    header, records = read_predictions(path)
    cfg = header.get("config") or {}
    d = data_config(cfg, data, root, subjects)
    if alphas is None:
        alphas = ((cfg.get("eval") or {}).get("alphas")) or (0.1, 0.2)
    dataset = build_test_set(OmegaConf.create({"data": d}))
    logger.info("scoring %d frames of %s against %s (%d frames)", len(records), path, d.get("root"), len(dataset))
    pred = predictions_from_records(header, records, dataset, where=str(path))
    metrics = metrics_dict(pred, alphas=list(alphas))
    metrics["seconds_total"] = header.get("seconds_total")
    metrics["model"] = header.get("model")
    metrics["config"] = header.get("config")
    return metrics


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m dpm4d_torch.evaluation.score",
        description="Recompute eval.py's metrics.json (PCK, APK, joint errors) from its predictions.jsonl "
                    "and the test set's ground truth.",
    )
    ap.add_argument("predictions", help="predictions.jsonl written by eval.py")
    ap.add_argument("--data", default=None,
                    help="data config name (configs/data/NAME.yaml) or YAML file; default: the evaluation's")
    ap.add_argument("--root", default=None, help="the test set's folder (replaces data.root)")
    ap.add_argument("--subjects", type=int, nargs="+", default=None, help="test subjects (replaces data.test_subjects)")
    ap.add_argument("--out", default=None, help="write the metrics JSON here (never over an existing file); default stdout")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    import json

    try:
        out = Path(args.out) if args.out else None
        if out is not None:
            if out.exists():
                raise ValueError(f"--out: {out} exists; not overwriting it")
            if not out.parent.is_dir():
                raise ValueError(f"--out: folder {out.parent} does not exist")
        m = score(args.predictions, data=args.data, root=args.root, subjects=args.subjects)
        text = json.dumps(_json_safe(m), indent=2, sort_keys=False, allow_nan=False) + "\n"
        if out is None:
            sys.stdout.write(text)
        else:
            write_new_file(out, text.encode("utf-8"))
    except (ValueError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
