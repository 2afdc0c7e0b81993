"""One evaluation: the model of ``cfg.checkpoint`` on the test set of ``cfg.data``, its metrics and predictions."""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any, Callable

import torch

from dpm4d_torch._validation import resolve_device, setting_number
from dpm4d_torch.evaluation import sharding
from dpm4d_torch.inference.occluded_parts import OCCLUDED_MARGIN
from dpm4d_torch.pipeline import FramePoses, PosePipeline
from dpm4d_torch.model.loading import load_estimator
from dpm4d_torch.config import _plain
from dpm4d_torch.evaluation.run.frames import collate_frames
from dpm4d_torch.evaluation.run.records import Evaluation, Predictions
from dpm4d_torch.evaluation.run.loop import evaluate
from dpm4d_torch.evaluation.run.builders import build_lifter, build_segmenter, build_test_set, depth_lifter
from dpm4d_torch.evaluation.run.outputs import metrics_dict
from dpm4d_torch.evaluation.run.reporting import write_evaluation
from dpm4d_torch.evaluation.predictions import frame_records, make_header, write_predictions
from dpm4d_torch.geometry.rigid import transform_points
from dpm4d_torch.inference.kernels import use_compiled, warm_up
from dpm4d_torch.inference.part_size import check_size_range
from dpm4d_torch.model.skeleton import load_joint_set

logger = logging.getLogger(__package__)  # the evaluation's messages keep the name dpm4d_torch.evaluation.run


def frame_loader(dataset: Any, cfg: Any) -> torch.utils.data.DataLoader:
    """A DataLoader over ``dataset`` yielding lists of equal-size batches (:func:`collate_frames`).

    ``eval.batch_size`` frames per batch, ``eval.num_workers`` worker processes, frames in
    dataset order; ``eval.max_frames`` keeps the first N.
    """
    ev = cfg.eval
    if ev.get("max_frames") is not None:
        n = min(int(ev.max_frames), len(dataset))
        dataset = torch.utils.data.Subset(dataset, list(range(n)))
    workers = int(ev.get("num_workers", 0))
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=max(1, int(ev.get("batch_size", 1))),
        shuffle=False,
        num_workers=workers,
        collate_fn=collate_frames,
        persistent_workers=False,
    )


_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _keep_indices(n: int, k: int) -> list[int]:
    if k <= 0 or n <= 0:
        return []
    if k >= n:
        return list(range(n))
    return sorted({round(i * (n - 1) / (k - 1)) for i in range(k)}) if k > 1 else [0]


def _set_joint_parts(estimator: Any, setter: Any, amount: float, joints: Any, key: str) -> None:
    """``setter(amount, joints)`` for an ``eval.<key>`` list of CAD-60 joints (``None``: every part),
    naming the setting in the error, and refusing a list that maps to none of the model's parts."""
    if joints is not None and (isinstance(joints, str) or not all(isinstance(j, str) for j in joints)):
        raise ValueError(f"eval.{key}: expected a list of CAD-60 joint names, got {joints!r}")
    try:
        parts = setter(amount, None if joints is None else list(joints))
    except ValueError as e:
        raise ValueError(f"eval.{key}: {e}") from None
    if parts is not None and not parts:
        raise ValueError(f"eval.{key}: no part of skeleton {estimator.skeleton.name!r} maps to {list(joints)}")


def evaluate_config(
    cfg: Any, out_dir: str | os.PathLike, *, checkpoint: str | os.PathLike | None = None,
    name: str = "model", label: str | None = None, write: bool = True,
    estimator: Any = None, dataset: Any = None,
) -> Evaluation:
    """Evaluate the model of ``checkpoint`` (default ``cfg.checkpoint``) as ``cfg`` says.

    Args:
        cfg: the eval config (``data``, ``segmentation``, ``kinematics``, ``eval``).
        out_dir: where metrics.json, report.md and the pictures go (when ``write``).
        checkpoint: overrides ``cfg.checkpoint``.
        name, label: the model's short name and display label.
        estimator: an already built estimator (with ``detect`` and ``skeleton``) instead of
            loading ``checkpoint``; dataset: an already built test set instead of ``cfg.data``.

    Returns:
        :class:`Evaluation`.
    """
    out_dir = Path(out_dir)
    ckpt = checkpoint if checkpoint is not None else cfg.get("checkpoint")
    if ckpt is None and estimator is None:
        raise ValueError("checkpoint: no model to evaluate (give checkpoint=OUT/model.pt or a pose-release .mat)")
    ev = cfg.eval
    dtype = _DTYPES.get(str(ev.get("dtype", "float32")))
    if dtype is None:
        raise ValueError(f"eval.dtype: expected float32 or float64, got {ev.get('dtype')!r}")
    device = resolve_device(ev.get("device", "cpu"), "eval.device")
    torch.manual_seed(int(ev.get("seed", 0)))
    if estimator is None:
        estimator, skeleton, info = load_estimator(ckpt, cfg)
    else:
        skeleton = estimator.skeleton
        info = {"checkpoint": None, "kind": type(estimator).__name__, "skeleton": skeleton.name}
    if hasattr(estimator, "to"):
        estimator = estimator.to(device=device, dtype=dtype)
    if hasattr(estimator, "eval"):
        estimator.eval()
    if ev.get("depth_support") is not None and hasattr(estimator, "depth_support"):
        estimator.depth_support = setting_number(ev["depth_support"], "eval.depth_support", low=0, high=1)
    if ev.get("parts_on_depth") is not None and hasattr(estimator, "parts_on_depth"):
        estimator.parts_on_depth = setting_number(ev["parts_on_depth"], "eval.parts_on_depth", low=0, high=4)
    joints = ev.get("parts_on_depth_joints")
    if joints is not None and getattr(estimator, "uses_depth", False) and hasattr(estimator, "set_parts_on_depth"):
        _set_joint_parts(estimator, estimator.set_parts_on_depth, estimator.parts_on_depth, joints, "parts_on_depth_joints")
    if getattr(estimator, "uses_depth", False) and hasattr(estimator, "set_occluded"):
        floor = setting_number(ev.get("occluded_floor") or 0.0, "eval.occluded_floor", low=0, high=1)
        margin = setting_number(ev.get("occluded_margin", OCCLUDED_MARGIN), "eval.occluded_margin", low=0)
        _set_joint_parts(estimator, lambda f, j: estimator.set_occluded(f, j, margin), floor,
                         ev.get("occluded_joints"), "occluded_joints")
    if hasattr(estimator, "part_size_range"):
        ps = ev.get("part_size", "auto")
        if ps != "auto":
            estimator.part_size_range = check_size_range(ps, "eval.part_size")
    if dataset is None:  # under torchrun rank 0 first: it generates a synthetic set once
        dataset = sharding.main_first(lambda: build_test_set(cfg), "building the test set")
    rig = getattr(dataset, "camera", None)
    # a photo set (data.photos: has_depth False) gives RGB only: no MSER, no lifting
    with_depth = bool(getattr(dataset, "has_depth", True))
    pipeline = PosePipeline(
        estimator,
        skeleton,
        target="cad60",
        rig=rig,
        segmenter=build_segmenter(cfg, rig) if with_depth else None,
        lifter=build_lifter(cfg, skeleton) if with_depth else None,
        thresh=ev.get("thresh"),
        lift_candidates=int(ev.get("lift_candidates", 1)),
    )
    loader = frame_loader(dataset, cfg)
    n_frames = len(loader.dataset)
    logger.info("evaluating %s (%s, skeleton %s) on %d frames", name, info.get("checkpoint") or info.get("kind"),
                skeleton.name, n_frames)
    keep = _keep_indices(n_frames, int(ev.get("qualitative_frames", 6)) if ev.get("pictures", True) else 0)
    t0 = time.perf_counter()
    # eval.compile: the fused message-passing loops, compiled before the clock starts
    # (seconds_per_frame)

    if ev.get("compile") is not None:
        use_compiled(bool(ev.get("compile")))
    mixture = getattr(estimator, "mixture", None)
    warm_up(getattr(estimator, "radius", None), dtype, device, num_types=getattr(mixture, "num_types", None))
    records: list[dict] = []
    on_batch = _recorder(records, skeleton) if write else None
    shard = sharding.plan(loader, keep, pipeline)  # under torchrun this rank's frames, else all of them
    pred = shard.gather(lambda ld, kp, cb: evaluate(pipeline, ld, dtype=dtype, device=device, keep_frames=kp,
                                                    progress=bool(ev.get("progress", True)), total=shard.frames,
                                                    on_batch=cb), on_batch, records)
    write = write and shard.main
    wall = time.perf_counter() - t0
    if pred.gt_3d is not None and rig is not None:
        # ground truth is in the depth camera's frame, predictions in the RGB camera's
        pred.gt_3d = transform_points(rig.transform(torch.float64), pred.gt_3d)
    info = dict(info)
    info.update(
        skeleton=skeleton.name,
        parts=int(skeleton.num_parts),
        uses_depth=bool(getattr(estimator, "uses_depth", getattr(getattr(estimator, "backbone", None), "uses_depth", False))),
        segmentation_test=pipeline.segmenter is not None,
        lifting=("none" if pipeline.lifter is None else "depth" if pipeline.lifter is depth_lifter
                 else "depth + DH inverse kinematics (elbows, knees)"),
    )
    metrics = metrics_dict(pred, alphas=_plain(ev.alphas))
    metrics["seconds_total"] = wall
    metrics["model"] = info
    metrics["config"] = _plain(cfg)
    if label is None:
        label = f"{skeleton.name} ({'RGB-D' if info['uses_depth'] else 'RGB'})"
    result = Evaluation(name=name, label=label, predictions=pred, metrics=metrics, out_dir=out_dir, rig=rig,
                        report_alpha=float(ev.get("report_alpha", 0.1)))
    if write:
        write_evaluation(result, float(ev.get("report_alpha", 0.1)), pictures=bool(ev.get("pictures", True)))
        _write_predictions(out_dir / "predictions.jsonl", records, dataset, metrics, pred)
        logger.info("%s: %d frames, %.3f s/frame; metrics.json, report.md, predictions.jsonl in %s", name,
                    pred.frames, metrics["seconds_per_frame"], out_dir)
    return result


def _recorder(records: list, skeleton: Any) -> Callable[[dict, FramePoses, int], None]:
    """An ``on_batch`` for :func:`evaluate` appending each frame's predictions record
    (:func:`dpm4d_torch.evaluation.predictions.frame_records`) to ``records``."""
    names = list(load_joint_set("cad60").names)
    available = skeleton.joint_available.get("cad60") if hasattr(skeleton, "joint_available") else None

    def on_batch(batch: dict, poses: FramePoses, offset: int) -> None:
        J = int(poses.joints_2d.shape[1])
        records.extend(frame_records(batch, poses, names=names if J == len(names) else [str(j) for j in range(J)],
                                     offset=offset, available=available if J == len(names) else None))

    return on_batch


def _write_predictions(path: Path, records: list[dict], dataset: Any, metrics: dict, pred: Predictions) -> None:
    """``predictions.jsonl`` of one evaluation (:mod:`dpm4d_torch.evaluation.predictions`):
    the header carries what metrics.json holds besides the metrics (model, config, timings),
    so that ``python -m dpm4d_torch.evaluation.score`` rebuilds metrics.json from it."""
    files = getattr(dataset, "frame_files", None)
    if callable(files):
        for r in records:
            r["id"].update(files(r["index"]))
    J = int(pred.gt_2d.shape[1])
    names = list(load_joint_set("cad60").names)
    header = make_header(names if J == len(names) else [str(j) for j in range(J)], model=metrics["model"],
                         config=metrics["config"], seconds=pred.seconds, seconds_total=metrics["seconds_total"],
                         frames=pred.frames)
    write_predictions(path, header, records)
