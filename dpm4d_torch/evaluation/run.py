"""``run(cfg)``: evaluate a pose model on a test set (Algorithm 1, then section 3's metrics).

The library side of ``python eval.py``. One evaluation:

1. the test set: ``cfg.data`` (the synthetic set is generated on first use by
   ``data.synthetic.ensure_dataset``), test subjects ``cfg.data.test_subjects``;
2. the model: ``cfg.checkpoint``, a ``model.pt`` of ``train.py`` or a published
   pose-release ``.mat`` (RGB models; their parts are mapped to the CAD-60 joints through
   the skeleton's joint mapping);
3. a torch ``DataLoader`` (``eval.num_workers`` workers, batches of equal-size frames),
   Algorithm 1 per batch (:mod:`dpm4d_torch.evaluation.pipeline`), a tqdm bar;
4. PCK and APK at every ``eval.alphas`` (percent), mean joint errors in pixels and in
   millimetres (section 3), grouped head ... ankle by :mod:`dpm4d_torch.evaluation.metrics`;
5. ``OUT/metrics.json``, ``OUT/report.md`` (the paper's table layout) and the pictures;
   ``OUT/predictions.jsonl``, every frame's predictions (:mod:`dpm4d_torch.evaluation.predictions`),
   from which ``python -m dpm4d_torch.evaluation.score`` recomputes metrics.json.

With ``cfg.experiment`` (``+experiment=table1`` ...; ``configs/experiment/``) it runs the
experiment's rows instead (:func:`run_experiment`): each row's train/eval configs composed
from the experiment's overrides, its model trained by ``training.run.run`` unless one with
the same config hash exists (:func:`train_or_reuse`), every row evaluated as above, then
the table over the rows, the seconds per frame, the comparison with the paper's numbers
(quoted in the YAML) and the two-model pictures.

The library never imports hydra: ``eval.py`` passes a ``composer(config_name, overrides)``
(hydra's compose API) for the experiments, and objects are built from ``_target_`` by the
small :func:`instantiate` below.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

from dpm4d_torch._validation import setting_number
from dpm4d_torch.evaluation.pipeline import FramePoses, PosePipeline
from dpm4d_torch.model.loading import load_estimator  # re-exported: the one loader of every entry point

logger = logging.getLogger(__name__)

__all__ = [
    "run",
    "evaluate",
    "collate_frames",
    "instantiate",
    "resolve_path",
    "config_hash",
    "atomic_write_text",
    "Predictions",
    "Evaluation",
    "evaluate_config",
    "evaluated_poses",
    "metrics_dict",
    "run_experiment",
    "row_configs",
    "train_or_reuse",
    "split_overrides",
    "load_estimator",
    "build_test_set",
    "build_segmenter",
    "build_lifter",
    "depth_lifter",
    "frame_loader",
    "paper_rows",
    "comparison_markdown",
    "polisphere_fits",
    "write_pictures",
    "write_evaluation",
    "write_experiment_report",
    "write_json",
    "write_png",
]


# --------------------------------------------------------------------------------------
# small utilities


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temp file in the same folder + ``os.replace``;
    ``dpm4d_torch.io.atomic_write_text``), creating the folder."""
    from dpm4d_torch.io import atomic_write_text as _write

    return _write(path, text)


def _plain(node: Any) -> Any:
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _locate(path: str) -> Any:
    if not isinstance(path, str) or "." not in path:
        raise ValueError(f"_target_: expected a dotted 'module.name', got {path!r}")
    module, _, name = path.rpartition(".")
    try:
        mod = importlib.import_module(module)
    except ImportError:
        # a nested attribute (module.Class.method)
        obj = _locate(module)
        return getattr(obj, name)
    try:
        return getattr(mod, name)
    except AttributeError:
        raise ValueError(f"_target_: module {module!r} has no attribute {name!r}") from None


def instantiate(node: Any, **kwargs: Any) -> Any:
    """Build the object a config node describes (``_target_`` + keyword arguments).

    Nested nodes with a ``_target_`` are built first; ``_partial_: true`` returns a
    ``functools.partial``. ``kwargs`` override the node's keys. The same contract as hydra's
    ``instantiate`` for the subset used in ``configs/`` (the library does not import hydra).
    """
    import functools

    d = _plain(node)
    if not isinstance(d, dict) or "_target_" not in d:
        raise ValueError(f"instantiate: expected a mapping with a _target_, got {d!r}")
    d = dict(d)
    target = _locate(d.pop("_target_"))
    partial = bool(d.pop("_partial_", False))
    d.pop("_recursive_", None)
    d.pop("_convert_", None)
    d = {k: _build_nested(v) for k, v in d.items()}
    d.update(kwargs)
    if partial:
        return functools.partial(target, **d)
    return target(**d)


def _build_nested(v: Any) -> Any:
    if isinstance(v, dict):
        if "_target_" in v:
            return instantiate(v)
        return {k: _build_nested(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_build_nested(x) for x in v]
    return v


def resolve_path(p: str | os.PathLike | None) -> Path | None:
    """A path from a config: ``shared:REL`` is ``paths.shared_dir() / REL``; ``~`` expanded.

    Raises:
        ValueError: ``shared:`` while the shared folder is absent.
    """
    if p is None:
        return None
    s = str(p)
    if s.startswith("shared:"):
        from dpm4d_torch.paths import shared_dir

        root = shared_dir()
        if root is None:
            raise ValueError(f"checkpoint: {s!r} names the shared folder, which is absent (set DPM4D_SHARED)")
        return root / s[len("shared:") :]
    return Path(s).expanduser()


def config_hash(cfg: Any, ignore: Iterable[str] = ("out_dir",)) -> str:
    """SHA-256 (hex, 16 digits) of a config's resolved plain data, keys sorted.

    Top-level keys in ``ignore`` (where outputs go) do not count.
    """
    d = _plain(cfg)
    if isinstance(d, dict):
        d = {k: v for k, v in d.items() if k not in set(ignore)}
    blob = json.dumps(d, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


# --------------------------------------------------------------------------------------
# data


def _to_chw_float(x: Any, name: str, channels: int) -> torch.Tensor:
    t = torch.as_tensor(x)
    if t.dim() == 2:
        t = t[None]
    elif t.dim() == 3 and t.shape[0] != channels and t.shape[-1] == channels:
        t = t.permute(2, 0, 1)
    if t.dim() != 3 or t.shape[0] != channels:
        raise ValueError(f"{name}: expected ({channels}, H, W) or (H, W, {channels}), got {tuple(t.shape)}")
    return t.to(torch.float64) if not t.is_floating_point() else t


def collate_frames(items: Sequence[dict]) -> list[dict]:
    """Collate dataset items into batches of equal-size frames.

    Args:
        items: dataset items (dicts) with ``rgb`` ``(3, H, W)`` or ``(H, W, 3)`` (uint8 or
            float 0..255), ``depth`` ``(1, H, W)`` / ``(H, W)`` millimetres (optional),
            ``joints_2d`` ``(J, 2)`` pixels and ``joints_3d`` ``(J, 3)`` mm (optional), and
            any other keys (kept as lists).

    Returns:
        One dict per distinct ``(H, W)`` (in order of first appearance), with ``rgb``
        ``(B, 3, H, W)`` float64, ``depth`` ``(B, 1, H, W)`` float64 or ``None``,
        ``joints_2d`` ``(B, J, 2)``, ``joints_3d`` ``(B, J, 3)`` or ``None``, ``index``
        (positions in ``items``) and the other keys as lists.
    """
    groups: dict[tuple[int, int], list[int]] = {}
    rgbs = []
    for i, it in enumerate(items):
        if not isinstance(it, dict) or "rgb" not in it:
            raise ValueError(f"items[{i}]: expected a dict with an 'rgb' entry")
        rgb = _to_chw_float(it["rgb"], f"items[{i}]['rgb']", 3)
        rgbs.append(rgb)
        groups.setdefault(tuple(rgb.shape[-2:]), []).append(i)
    out = []
    for size, idx in groups.items():
        batch: dict[str, Any] = {"rgb": torch.stack([rgbs[i] for i in idx]), "index": idx}
        first = items[idx[0]]
        if first.get("depth") is not None:
            batch["depth"] = torch.stack([_to_chw_float(items[i]["depth"], f"items[{i}]['depth']", 1) for i in idx])
        else:
            batch["depth"] = None
        for key in ("joints_2d", "joints_3d"):
            if first.get(key) is not None:
                batch[key] = torch.stack([torch.as_tensor(items[i][key], dtype=torch.float64) for i in idx])
            else:
                batch[key] = None
        for key in first:
            if key in batch:
                continue
            vals = [items[i].get(key) for i in idx]
            if all(isinstance(v, torch.Tensor) for v in vals) and len({tuple(v.shape) for v in vals}) == 1:
                batch[key] = torch.stack(vals)
            else:
                batch[key] = vals
        out.append(batch)
    return out


# --------------------------------------------------------------------------------------
# evaluation loop


@dataclass
class Predictions:
    """Everything an evaluation produced, for the metrics and the pictures.

    Attributes:
        pred_2d: ``(N, J, 2)`` float64 pixels, the best detection's joints (NaN: none).
        gt_2d: ``(N, J, 2)`` float64 ground-truth pixels.
        pred_3d, gt_3d: ``(N, J, 3)`` float64 millimetres (camera frame, y down) or ``None``.
        bbox: ``(N, 4)`` float64 ground-truth boxes ``x1, y1, x2, y2`` (the PCK/APK scale
            ``max(h, w)``), or ``None`` when the data gives none.
        visible: ``(N, J)`` bool ground-truth joints to count, or ``None`` (all).
        scores: ``(N,)`` float64 best detection score (``-inf``: none).
        candidates: per frame ``(D, J, 2)`` every detection's joints; ``candidate_scores``
            per frame ``(D,)``; ``candidates_3d`` per frame ``(D, J, 3)`` mm (NaN where not
            lifted) or ``None``.
        seconds: wall-clock seconds of Algorithm 1 lines 8-12 over all frames (data reading
            in the loader's workers not included).
        keep: frames kept for the qualitative pictures: dicts with ``rgb`` ``(3, H, W)``,
            ``depth`` ``(1, H, W)`` (as the detector saw it), ``pred_2d``, ``gt_2d``,
            ``pred_3d``, ``extras`` (the lifter's per-frame output), ``frame`` (its index).
    """

    pred_2d: torch.Tensor
    gt_2d: torch.Tensor
    pred_3d: torch.Tensor | None
    gt_3d: torch.Tensor | None
    bbox: torch.Tensor | None
    visible: torch.Tensor | None
    scores: torch.Tensor
    candidates: list[torch.Tensor]
    candidate_scores: list[torch.Tensor]
    seconds: float
    keep: list[dict] = field(default_factory=list)
    candidates_3d: list[torch.Tensor] | None = None

    @property
    def frames(self) -> int:
        return int(self.pred_2d.shape[0])


def _sequence_keys(batch: dict, n: int) -> list | None:
    """``(subject, video)`` per frame of a collated batch (its ``video`` list), else None."""
    videos = batch.get("video")
    if not isinstance(videos, (list, tuple)) or len(videos) != n:
        return None
    subjects = batch.get("subject")
    if not isinstance(subjects, (list, tuple)) or len(subjects) != n:
        subjects = [None] * n
    return [(str(s), str(v)) for s, v in zip(subjects, videos)]


def evaluate(
    pipeline: Callable[[torch.Tensor, torch.Tensor | None], FramePoses],
    batches: Iterable[list[dict] | dict],
    *,
    dtype: torch.dtype = torch.float32,
    keep_frames: Sequence[int] = (),
    progress: bool = False,
    total: int | None = None,
    on_batch: Callable[[dict, FramePoses, int], None] | None = None,
) -> Predictions:
    """Run Algorithm 1 over a stream of collated batches and gather the predictions.

    Args:
        pipeline: ``(rgb (B, 3, H, W), depth (B, 1, H, W) | None) -> FramePoses``
            (a :class:`~dpm4d_torch.evaluation.pipeline.PosePipeline`). One that declares
            ``accepts_sequence`` also gets ``sequence=`` the ``(subject, video)`` key of each
            frame (from the batch's ``video`` / ``subject`` lists; frames come in dataset
            order), for the lifter's temporal smoothing.
        batches: what a ``DataLoader`` with :func:`collate_frames` yields (lists of
            equal-size batches), or single batch dicts.
        dtype: the dtype the images are given to the pipeline in.
        keep_frames: 0-based frame numbers (in stream order) to keep for the pictures.
        progress: show a tqdm bar.
        total: frames expected (for the bar).
        on_batch: called as ``on_batch(batch, poses, offset)`` after each batch, ``offset``
            the data set index of its loader batch's first item (``offset + batch["index"]``
            are the frames' data set indices): the predictions file's records.

    Returns:
        :class:`Predictions`, frames in stream order.
    """
    from tqdm import tqdm

    keep_set = set(int(k) for k in keep_frames)
    pred2, gt2, pred3, gt3, scores, cands, cscores, keep = [], [], [], [], [], [], [], []
    boxes, vis, cands3 = [], [], []
    seconds = 0.0
    n = 0
    offset = 0  # data set index of the loader batch's first item
    bar = tqdm(total=total, unit="frame", disable=not progress, desc="eval")
    try:
        for group in batches:
            group = group if isinstance(group, list) else [group]
            for batch in group:
                rgb = batch["rgb"].to(dtype)
                depth = batch["depth"].to(dtype) if batch.get("depth") is not None else None
                seq = _sequence_keys(batch, rgb.shape[0])
                t0 = time.perf_counter()
                if seq is not None and getattr(pipeline, "accepts_sequence", False):
                    poses = pipeline(rgb, depth, sequence=seq)  # frames in video order: temporal lifting
                else:
                    poses = pipeline(rgb, depth)
                seconds += time.perf_counter() - t0
                B = rgb.shape[0]
                if batch.get("joints_2d") is None:
                    raise ValueError("batches: every frame needs ground-truth 'joints_2d' for the evaluation")
                pred2.append(poses.joints_2d.to(torch.float64))
                gt2.append(batch["joints_2d"].to(torch.float64))
                if poses.joints_3d is not None and batch.get("joints_3d") is not None:
                    pred3.append(poses.joints_3d.to(torch.float64))
                    gt3.append(batch["joints_3d"].to(torch.float64))
                scores.append(poses.scores.to(torch.float64))
                if batch.get("bbox") is not None:
                    boxes.append(torch.as_tensor(batch["bbox"]).to(torch.float64))
                if batch.get("visible") is not None:
                    vis.append(torch.as_tensor(batch["visible"]).to(torch.bool))
                cands.extend(c.to(torch.float64) for c in poses.candidates)
                cscores.extend(s.to(torch.float64) for s in poses.candidate_scores)
                if poses.candidates_3d is not None:
                    cands3.extend(c.to(torch.float64) for c in poses.candidates_3d)
                for b in range(B):
                    if n + b in keep_set:
                        keep.append(
                            {
                                "frame": n + b,
                                "rgb": batch["rgb"][b].to(torch.float64),
                                "depth": (poses.depth[b] if poses.depth is not None else depth[b] if depth is not None else None),
                                "pred_2d": poses.joints_2d[b].to(torch.float64),
                                "gt_2d": batch["joints_2d"][b].to(torch.float64),
                                "pred_3d": None if poses.joints_3d is None else poses.joints_3d[b].to(torch.float64),
                                "extras": poses.extras[b] if poses.extras else None,
                            }
                        )
                if on_batch is not None:
                    on_batch(batch, poses, offset)
                n += B
                bar.update(B)
            offset += sum(len(b.get("index") or range(b["rgb"].shape[0])) for b in group)
    finally:
        bar.close()
    if n == 0:
        raise ValueError("batches: the test set is empty (no frames to evaluate)")
    have3 = len(pred3) > 0 and sum(p.shape[0] for p in pred3) == n
    return Predictions(
        pred_2d=torch.cat(pred2),
        gt_2d=torch.cat(gt2),
        pred_3d=torch.cat(pred3) if have3 else None,
        gt_3d=torch.cat(gt3) if have3 else None,
        bbox=torch.cat(boxes) if boxes and sum(b.shape[0] for b in boxes) == n else None,
        visible=torch.cat(vis) if vis and sum(v.shape[0] for v in vis) == n else None,
        scores=torch.cat(scores),
        candidates=cands,
        candidate_scores=cscores,
        seconds=seconds,
        keep=keep,
        candidates_3d=cands3 if len(cands3) == n else None,
    )


# --------------------------------------------------------------------------------------
# building the stages from the config


def build_test_set(cfg: Any) -> Any:
    """The test set of ``cfg.data``: generated first when ``cfg.data.generate`` is set.

    Returns:
        ``instantiate(cfg.data.dataset, root=cfg.data.root, subjects=cfg.data.test_subjects)``;
        without ``test_subjects`` (photo sets: ``data=coco_keypoints``, ``data=mpii``) no
        ``subjects``.
    """
    data = cfg.data
    root = resolve_path(data.root)
    if data.get("generate") is not None:
        from dpm4d_torch.data.synthetic import ensure_dataset

        ensure_dataset(root, **_plain(data.generate))
    if data.get("test_subjects") is None:
        return instantiate(data.dataset, root=str(root))
    subjects = list(_plain(data.test_subjects))
    return instantiate(data.dataset, root=str(root), subjects=subjects)


def build_segmenter(cfg: Any, rig: Any = None) -> Callable[[torch.Tensor], torch.Tensor] | None:
    """The MSER foreground segmenter of ``cfg.segmentation`` when ``segmentation.test`` is on.

    ``instantiate(cfg.segmentation)`` (``segmentation.mser.MSERSegmenter`` with its
    settings and the train/test switches) bound to the rig's depth camera: a callable
    ``depth (B, 1, H, W) mm -> (B, 1, H, W) bool``.
    """
    import functools

    seg = cfg.get("segmentation")
    if seg is None or not bool(seg.get("test", False)):
        return None
    segmenter = instantiate(seg)
    if rig is not None:
        return functools.partial(segmenter, camera=rig.depth)
    return segmenter


def build_lifter(cfg: Any, skeleton: Any) -> Any:
    """Lines 11-12 of Algorithm 1 for the model's skeleton.

    - a skeleton without elbows/knees (the 10-part model): 3-D through depth and the DH
      inverse kinematics for the elbows and knees, ``kinematics.lifting.make_lifter`` with
      ``cfg.kinematics.body`` (``configs/body/<name>.yaml``) and ``cfg.kinematics.settings``;
    - a skeleton with them (the 26-part RGB DPM): every detected joint lifted through the
      depth (``kinematics.lifting.lift_points``), the 2-D joints kept as detected.
    """
    from dpm4d_torch.kinematics import lifting

    avail = skeleton.joint_available["cad60"]
    from dpm4d_torch.model.skeleton import load_joint_set

    names = list(load_joint_set("cad60").names)
    limbs = [names.index(n) for n in ("LEFT_ELBOW", "RIGHT_ELBOW", "LEFT_KNEE", "RIGHT_KNEE")]
    if bool(avail[limbs].all()):
        return depth_lifter
    kin = (cfg.get("kinematics") if hasattr(cfg, "get") else None) or {}
    kin = _plain(kin)
    return lifting.make_lifter(kin.get("body"), kin.get("settings") or None)


def depth_lifter(joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """Line 11 of Algorithm 1 alone: every joint back-projected with its robust depth
    (``kinematics.lifting.lift_points``); ``(joints_3d (N, J, 3) mm, joints_2d unchanged)``."""
    from dpm4d_torch.kinematics.lifting import lift_points

    pts, _, _ = lift_points(joints_2d.to(depth.dtype), depth, camera)
    return pts, joints_2d


# --------------------------------------------------------------------------------------
# one evaluation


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


@dataclass
class Evaluation:
    """One model evaluated: its predictions, metrics dict (the metrics.json content), name."""

    name: str
    label: str
    predictions: Predictions
    metrics: dict
    out_dir: Path
    rig: Any = None
    report_alpha: float = 0.1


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
    torch.manual_seed(int(ev.get("seed", 0)))
    if estimator is None:
        estimator, skeleton, info = load_estimator(ckpt, cfg)
    else:
        skeleton = estimator.skeleton
        info = {"checkpoint": None, "kind": type(estimator).__name__, "skeleton": skeleton.name}
    if hasattr(estimator, "to"):
        estimator = estimator.to(dtype)
    if hasattr(estimator, "eval"):
        estimator.eval()
    if ev.get("depth_support") is not None and hasattr(estimator, "depth_support"):
        estimator.depth_support = setting_number(ev["depth_support"], "eval.depth_support", low=0, high=1)
    if dataset is None:
        dataset = build_test_set(cfg)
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
    from dpm4d_torch.inference.kernels import use_compiled, warm_up

    if ev.get("compile") is not None:
        use_compiled(bool(ev.get("compile")))
    mixture = getattr(estimator, "mixture", None)
    warm_up(getattr(estimator, "radius", None), dtype, num_types=getattr(mixture, "num_types", None))
    records: list[dict] = []
    on_batch = _recorder(records, skeleton) if write else None
    pred = evaluate(pipeline, loader, dtype=dtype, keep_frames=keep, progress=bool(ev.get("progress", True)), total=n_frames,
                    on_batch=on_batch)
    wall = time.perf_counter() - t0
    if pred.gt_3d is not None and rig is not None:
        from dpm4d_torch.geometry.rigid import transform_points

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
    from dpm4d_torch.evaluation.predictions import frame_records
    from dpm4d_torch.model.skeleton import load_joint_set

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
    from dpm4d_torch.evaluation.predictions import make_header, write_predictions
    from dpm4d_torch.model.skeleton import load_joint_set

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


# --------------------------------------------------------------------------------------
# metrics and outputs


def evaluated_poses(pred: Predictions) -> tuple[torch.Tensor, torch.Tensor | None]:
    """The pose PCK and the errors evaluate per frame: the best-scoring detection that
    overlaps the true person's box (``metrics.select_top_detection``); without boxes, the
    best detection.

    Returns:
        ``(N, J, 2)`` pixels and ``(N, J, 3)`` mm (or ``None`` without 3-D), NaN where no
        detection qualifies.
    """
    from dpm4d_torch.evaluation import metrics as M

    N, J = pred.gt_2d.shape[:2]
    p2 = torch.full((N, J, 2), float("nan"), dtype=torch.float64)
    p3 = torch.full((N, J, 3), float("nan"), dtype=torch.float64) if pred.candidates_3d is not None else None
    for i, (c, s) in enumerate(zip(pred.candidates, pred.candidate_scores)):
        if pred.bbox is not None:
            k = M.select_top_detection(c, s, pred.bbox[i])
        else:
            k = 0 if c.shape[0] else -1
        if k >= 0:
            p2[i] = c[k]
            if p3 is not None:
                p3[i] = pred.candidates_3d[i][k]
    return p2, p3


def metrics_dict(pred: Predictions, alphas: Sequence[float] = (0.1, 0.2)) -> dict:
    """The metrics.json content of one evaluation (section 3 of the paper).

    ``pck@a`` / ``apk@a`` for every ``a`` in ``alphas`` (percent), ``error_px`` (mean 2-D
    error, pixels), ``error_3d_mm`` (mean 3-D error, mm, RGB camera frame; ``None``
    without 3-D): each a dict over the columns head, shoulder, elbow, wrist, hip, knee,
    ankle, ``mean`` (the paper's five columns) and ``mean_all`` (all seven)
    (``metrics.group_joints``); ``per_joint`` the same per CAD-60 joint; ``frames``;
    ``seconds_per_frame`` (Algorithm 1 lines 8-12). PCK and the errors use
    :func:`evaluated_poses`; APK ranks every detection of every frame. All numbers come from
    :mod:`dpm4d_torch.evaluation.metrics`.
    """
    from dpm4d_torch.evaluation import metrics as M
    from dpm4d_torch.model.skeleton import load_joint_set

    names = list(load_joint_set("cad60").names) if pred.gt_2d.shape[1] == 15 else [str(j) for j in range(pred.gt_2d.shape[1])]
    pose2, pose3 = evaluated_poses(pred)
    out: dict[str, Any] = {}
    per_joint: dict[str, Any] = {}

    def put(key: str, values: torch.Tensor) -> None:
        out[key] = _summary(M.group_joints(values))
        per_joint[key] = {n: _num(v) for n, v in zip(names, values.tolist())}

    for a in alphas:
        a = float(a)
        put(f"pck@{a:g}", M.pck(pose2, pred.gt_2d, pred.bbox, alpha=a, visible=pred.visible))
        put(f"apk@{a:g}", M.apk(pred.candidates, pred.candidate_scores, pred.gt_2d, pred.bbox, alpha=a, visible=pred.visible))
    put("error_px", M.joint_errors(pose2, pred.gt_2d, visible=pred.visible))
    if pose3 is not None and pred.gt_3d is not None:
        put("error_3d_mm", M.joint_errors(pose3, pred.gt_3d, visible=pred.visible))
    else:
        out["error_3d_mm"] = None
    out["frames"] = pred.frames
    out["seconds_per_frame"] = pred.seconds / max(pred.frames, 1)
    out["per_joint"] = per_joint
    return out


def _num(v: Any) -> float | None:
    v = float(v)
    return None if math.isnan(v) else v


def _summary(groups: dict) -> dict:
    return {k: _num(v) for k, v in groups.items()}


def write_json(path: str | os.PathLike, data: Any) -> Path:
    """``data`` as indented JSON, atomically; NaN and infinity written as ``null``
    (``dpm4d_torch.io.dumps_json``: strict JSON)."""
    from dpm4d_torch.io import dumps_json

    return atomic_write_text(path, dumps_json(_json_safe(data), indent=2, sort_keys=False) + "\n")


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, torch.Tensor):
        return _json_safe(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


# --------------------------------------------------------------------------------------
# experiments (configs/experiment/*.yaml)

Composer = Callable[[str, Sequence[str]], Any]

# top-level keys of the train config an eval override may carry over to training
_TRAIN_GROUPS = ("data", "model", "features", "segmentation", "train", "body")


def _override_key(o: str) -> str:
    k = o.split("=", 1)[0].lstrip("+~")
    return k.split(".", 1)[0].split("@", 1)[0]


def split_overrides(overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """The command line's overrides an experiment row inherits: ``(for eval, for training)``.

    Drops ``experiment`` (the row composes without it), ``hydra.*`` and ``out_dir``;
    training gets only the groups it shares with evaluation (data, model, features,
    segmentation, train, body).
    """
    ev, tr = [], []
    for o in overrides:
        k = _override_key(o)
        if k in ("experiment", "hydra", "out_dir"):
            continue
        ev.append(o)
        if k in _TRAIN_GROUPS:
            tr.append(o)
    return ev, tr


def train_or_reuse(train_cfg: Any, cache_dir: str | os.PathLike, name: str) -> Path:
    """``model.pt`` for ``train_cfg``: reused when one with the same config hash exists.

    The model lives in ``cache_dir/<name>-<config_hash>/model.pt`` next to the
    ``train_config.json`` it was trained from; otherwise
    ``dpm4d_torch.training.run.run(train_cfg)`` trains it there (``out_dir`` set).
    """
    h = config_hash(train_cfg)
    folder = Path(cache_dir) / f"{name}-{h}"
    model = folder / "model.pt"
    if model.is_file():
        return model
    from dpm4d_torch.training.run import run as train_run

    cfg = OmegaConf.create(_plain(train_cfg))
    OmegaConf.set_struct(cfg, False)
    cfg.out_dir = str(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "train_config.json", {"hash": h, "config": _plain(train_cfg)})
    train_run(cfg)
    if not model.is_file():
        raise ValueError(f"training for {name!r} finished without writing {model}")
    return model


def row_configs(cfg: Any, row: Any, composer: Composer, overrides: Sequence[str] = ()) -> tuple[Any, Any | None]:
    """The eval config of an experiment row and, when it trains, its train config.

    Overrides in this order (later wins): the experiment's ``common``, the command line's
    (:func:`split_overrides`), the row's ``overrides``; evaluation adds the row's ``test``
    (e.g. another ``data=`` than the training's: a cross-domain row), training adds the
    row's ``train`` and ignores ``segmentation.test`` (an evaluation switch), so rows
    differing only there share one model.
    """
    exp = cfg.experiment
    common = list(_plain(exp.get("common", [])) or [])
    cli_eval, cli_train = split_overrides(overrides)
    row_over = list(_plain(row.get("overrides", [])) or [])
    eval_cfg = composer("eval", common + cli_eval + row_over + list(_plain(row.get("test", [])) or []))
    OmegaConf.set_struct(eval_cfg, False)
    eval_cfg.out_dir = cfg.out_dir
    eval_cfg.eval = OmegaConf.merge(eval_cfg.eval, cfg.eval)  # the run's eval settings
    if row.get("checkpoint") is not None:
        return eval_cfg, None
    # segmentation.test is an evaluation switch: rows that differ only there (Table 1's
    # rows 1/2 and 3/4) share one trained model
    train_over = [o for o in common + cli_train + row_over
                  if _override_key(o) in _TRAIN_GROUPS and o.split("=", 1)[0].lstrip("+~") != "segmentation.test"]
    train_over = train_over + list(_plain(row.get("train", [])) or [])
    train_cfg = composer("train", train_over)
    # as train.py: without an explicit features=..., the model's own backbone
    from dpm4d_torch.training.run import features_for_model

    OmegaConf.set_struct(train_cfg, False)
    train_cfg.features = features_for_model(train_cfg, train_over)
    return eval_cfg, train_cfg


def run_experiment(cfg: Any, composer: Composer | None, overrides: Sequence[str] = ()) -> dict:
    """All rows of ``cfg.experiment``: train (or reuse) each model, evaluate, compare.

    ``experiment.only`` (a list of row names, or null for all) selects rows.
    Writes per row ``OUT/<row>/metrics.json`` + ``report.md`` + pictures, and for the
    experiment ``OUT/metrics.json`` (``{"experiment": name, "rows": {row: metrics}}``),
    ``OUT/report.md`` (the table in the paper's layout, every row, and the comparison with
    the paper's numbers quoted in the experiment YAML) and the two-model pictures.
    """
    if composer is None:
        raise ValueError("composer: an experiment needs a composer(config_name, overrides) (eval.py passes hydra's)")
    exp = cfg.experiment
    out = Path(cfg.out_dir)
    cache = resolve_path(exp.get("model_cache")) or out / "models"
    results: list[Evaluation] = []
    only = _plain(exp.get("only"))
    names = [str(r.name) for r in exp.rows]
    if only is not None:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ValueError(f"experiment.only: unknown rows {unknown}; rows: {names}")
    from dpm4d_torch._config_checks import check_eval_config, check_model_file, check_train_config

    rows = [r for r in exp.rows if only is None or str(r.name) in only]
    for row in rows:  # every row's configs checked before the first row's work
        eval_cfg, train_cfg = row_configs(cfg, row, composer, overrides)
        if row.get("checkpoint") is not None:
            check_model_file(row.checkpoint, f"experiment.rows.{row.name}.checkpoint")
        check_eval_config(eval_cfg, checkpoint=False)
        if train_cfg is not None:
            check_train_config(train_cfg)
    for row in rows:
        name = str(row.name)
        eval_cfg, train_cfg = row_configs(cfg, row, composer, overrides)
        ckpt = row.get("checkpoint")
        if ckpt is None:
            ckpt = train_or_reuse(train_cfg, cache, name)
        res = evaluate_config(eval_cfg, out / name, checkpoint=ckpt, name=name, label=str(row.get("label", name)))
        res.metrics["row"] = {"name": name, "label": res.label, "columns": _plain(row.get("columns", {})) or {}}
        results.append(res)
    summary = {
        "experiment": str(exp.name),
        "title": str(exp.get("title", exp.name)),
        "rows": {r.name: r.metrics for r in results},
    }
    write_json(out / "metrics.json", summary)
    write_experiment_report(cfg, results)
    return summary


def run(cfg: Any, *, composer: Composer | None = None, overrides: Sequence[str] = ()) -> dict:
    """Evaluate as ``cfg`` says (``python eval.py``); returns the metrics dict written.

    Args:
        cfg: the composed ``configs/eval.yaml`` (``out_dir`` set: eval.py fills it from
            ``hydra.run.dir``).
        composer: ``composer(config_name, overrides) -> cfg`` (hydra's compose API, passed by
            eval.py), needed by experiments to compose their rows' train/eval configs.
        overrides: the command line's overrides (experiment rows inherit them).

    Returns:
        The metrics.json content: one evaluation's, or ``{"experiment", "rows": {...}}``.
    """
    if cfg.get("out_dir") is None:
        raise ValueError("out_dir: where to write metrics.json / report.md is not set")
    from dpm4d_torch._config_checks import check_eval_config
    from dpm4d_torch.allocator import retain_freed_memory
    from dpm4d_torch.io import output_lock

    check_eval_config(cfg)  # every setting, the model, data and output folders, before any work (ConfigError)
    retain_freed_memory()  # per-frame buffers stay mapped (dpm4d_torch.allocator)
    out = Path(str(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    with output_lock(out, ".eval.lock", "an evaluation"):
        if cfg.get("experiment") is not None:
            return run_experiment(cfg, composer, overrides)
        return evaluate_config(cfg, cfg.out_dir).metrics


# --------------------------------------------------------------------------------------
# report.md and pictures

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

    from dpm4d_torch.io import atomic_write_png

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
        ``configs/data/synthetic.yaml``, radii from ``configs/body/default.yaml``), and the
        frame numbers drawn. A sphere placed from a joint that is not in 3-D (a limb not
        inferred, the hidden foot of a partial leg) is left out; a frame without the torso's
        joints is left out; ``(None, [])`` when no frame is left.
    """
    from dpm4d_torch.kinematics import polisphere as PS
    from dpm4d_torch.paths import config_dir

    if camera is None:
        return None, []
    import yaml

    body = yaml.safe_load((config_dir() / "body" / "default.yaml").read_text())
    layout = yaml.safe_load((config_dir() / "data" / "synthetic.yaml").read_text())["polisphere"]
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
    from dpm4d_torch.evaluation import report

    return report


def _plots_module():
    from dpm4d_torch.evaluation import plots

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
    from dpm4d_torch.evaluation import metrics as M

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
