"""The evaluation loop: Algorithm 1 over a loader's batches, gathered into :class:`Predictions`."""

from __future__ import annotations

import time
from typing import Callable, Iterable, Sequence

import torch

from dpm4d_torch.pipeline import FramePoses
from dpm4d_torch.evaluation.run.records import Predictions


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
    device: torch.device | str | None = None,
    keep_frames: Sequence[int] = (),
    progress: bool = False,
    total: int | None = None,
    on_batch: Callable[[dict, FramePoses, int], None] | None = None,
) -> Predictions:
    """Run Algorithm 1 over a stream of collated batches and gather the predictions.

    Args:
        pipeline: ``(rgb (B, 3, H, W), depth (B, 1, H, W) | None) -> FramePoses``
            (a :class:`~dpm4d_torch.pipeline.PosePipeline`). One that declares
            ``accepts_sequence`` also gets ``sequence=`` the ``(subject, video)`` key of each
            frame (from the batch's ``video`` / ``subject`` lists; frames come in dataset
            order), for the lifter's temporal smoothing.
        batches: what a ``DataLoader`` with :func:`collate_frames` yields (lists of
            equal-size batches), or single batch dicts.
        dtype: the dtype the images are given to the pipeline in.
        device: where the images are given to the pipeline (``None``: where the loader made
            them, the CPU); the poses come back to the CPU for the metrics.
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
                rgb = batch["rgb"].to(device=device, dtype=dtype)
                depth = batch["depth"].to(device=device, dtype=dtype) if batch.get("depth") is not None else None
                seq = _sequence_keys(batch, rgb.shape[0])
                t0 = time.perf_counter()
                if seq is not None and getattr(pipeline, "accepts_sequence", False):
                    poses = pipeline(rgb, depth, sequence=seq)  # frames in video order: temporal lifting
                else:
                    poses = pipeline(rgb, depth)
                if device is not None and rgb.device.type == "cuda":
                    torch.cuda.synchronize(rgb.device)  # the seconds include the queued kernels
                seconds += time.perf_counter() - t0
                if device is not None:
                    poses = poses.to("cpu")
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
