"""Algorithm 1 of the paper, per batch of frames: from RGB + depth to the 15 CAD-60 joints.

Martinez et al. (VISIGRAPP 2017), Algorithm 1, lines 7-12, for every frame:

7. read RGB and depth (the caller does: the data loader);
8. apply MSER (section 2.2, eqs. 5-6) when ``segmentation.test`` is on: depth outside the
   foreground mask is set to 0 ("no reading");
9. convert depth pixels to RGB pixels (section 2.3.2) when the rig is not registered;
10. obtain the parts from the DPM (eqs. 2-4, ``estimator.detect``);
11. convert the points to 3-D camera coordinates through the depth (section 2.3.2);
12. apply DH (eqs. 7-16): elbows and knees from inverse kinematics when the model has no
    parts for them (the 10-part model).

Parts are mapped to the 15 dataset joints through the skeleton's joint mapping
(``model.skeleton.Skeleton.joints_from_parts``, ``configs/skeleton/<name>.yaml``
``to_joints``); joints the model has no part for (elbows and knees of the 10-part model)
are NaN until the lifter fills them.

Everything here is orchestration, at the level above the domains it composes: the stages
themselves are other modules' (segmenter, registration, estimator, lifter), passed in as
objects; line 8 is :func:`dpm4d_torch.segmentation.segment_depth`. Conventions: images
``(B, C, H, W)``, pixels 0-based with x right and y down, 3-D points in millimetres in the
RGB camera frame (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Callable, Protocol, Sequence

import torch
from torch import nn

from dpm4d_torch._validation import check_depth, check_image
from dpm4d_torch.geometry.registration import register_depth
from dpm4d_torch.segmentation.foreground import segment_depth

__all__ = [
    "is_registered",
    "joints_from_detections",
    "FramePoses",
    "Lifter",
    "segment_depth",
    "align_depth",
    "estimate_poses",
    "PosePipeline",
]


def is_registered(rig: Any) -> bool:
    """True when depth pixel (x, y) already sees the ray of RGB pixel (x, y).

    Args:
        rig: a ``geometry.camera.CameraRig`` (or ``None``: registered by assumption, as the
            CAD-60 files and the synthetic set are).
    """
    if rig is None:
        return True
    eye = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    return rig.depth == rig.rgb and tuple(tuple(r) for r in rig.rgb_from_depth) == eye


class Lifter(Protocol):
    """Lines 11-12 of Algorithm 1: 2-D joints + depth -> 3-D joints, missing limbs by IK."""

    def __call__(
        self, joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any
    ) -> tuple[torch.Tensor, torch.Tensor] | tuple[torch.Tensor, torch.Tensor, Any]: ...


@dataclass
class FramePoses:
    """What Algorithm 1 gives for a batch of B frames.

    Attributes:
        joints_2d: ``(B, J, 2)`` float, the best detection's dataset joints, RGB pixels
            (0-based, x right, y down); NaN where nothing was detected or a joint is unknown.
            Every tensor is on the device of the frames given (:meth:`to` moves them).
        joints_3d: ``(B, J, 3)`` float millimetres in the RGB camera frame (x right, y down,
            z forward), or ``None`` without a lifter; NaN where the depth gives nothing.
        scores: ``(B,)`` float64, the best detection's score (eq. 2), ``-inf`` without one.
        candidates: per frame ``(D_b, J, 2)`` joints of every detection after NMS (for APK),
            best first; elbows/knees of the 10-part model filled by the lifter for the
            ``lift_candidates`` best ones and NaN below.
        candidate_scores: per frame ``(D_b,)`` float64 scores, descending.
        candidates_3d: per frame ``(D_b, J, 3)`` mm of the lifted detections (NaN for the
            ones below ``lift_candidates``), or ``None`` without a lifter.
        parts_2d: ``(B, P, 2)`` the best detection's part points (box centres), NaN if none.
        depth: ``(B, 1, H, W)`` millimetres as the detector saw it (segmented, registered).
        mask: ``(B, 1, H, W)`` bool foreground mask, or ``None`` without segmentation.
        extras: per frame whatever the lifter returned besides the joints (e.g. the IK
            angles and polisphere body for the pictures), ``None`` where nothing.
        candidate_boxes: per frame ``(D_b, 4)`` float64 ``x1 y1 x2 y2`` of every detection
            (the union of its part boxes, 0-based inclusive pixels), or ``None`` where the
            estimator's detections carry no part boxes.
    """

    joints_2d: torch.Tensor
    joints_3d: torch.Tensor | None
    scores: torch.Tensor
    candidates: list[torch.Tensor]
    candidate_scores: list[torch.Tensor]
    parts_2d: torch.Tensor
    depth: torch.Tensor | None
    mask: torch.Tensor | None = None
    extras: list[Any] = field(default_factory=list)
    candidates_3d: list[torch.Tensor] | None = None
    candidate_boxes: list[torch.Tensor] | None = None

    def to(self, device: torch.device | str) -> "FramePoses":
        """The same poses with every tensor on ``device`` (extras' tensors too)."""
        return FramePoses(**{f.name: _moved(getattr(self, f.name), torch.device(device)) for f in fields(self)})


def _moved(v: Any, device: torch.device) -> Any:
    if isinstance(v, torch.Tensor):
        return v.to(device)
    if isinstance(v, dict):
        return {k: _moved(x, device) for k, x in v.items()}
    if isinstance(v, tuple) and hasattr(v, "_fields"):  # a named tuple
        return type(v)(*(_moved(x, device) for x in v))
    if isinstance(v, (list, tuple)):
        return type(v)(_moved(x, device) for x in v)
    return v


def align_depth(depth: torch.Tensor, rig: Any, out_size: tuple[int, int]) -> torch.Tensor:
    """Line 9 of Algorithm 1: depth pixels to RGB pixels (section 2.3.2).

    Args:
        depth: ``(B, 1, Hd, Wd)`` float millimetres in the depth camera's image.
        rig: a ``geometry.camera.CameraRig`` or ``None``; a registered rig
            (:func:`is_registered`) returns the depth as it is.
        out_size: ``(H, W)`` of the RGB image.

    Returns:
        ``(B, 1, H, W)`` depth on the RGB pixel grid (z-buffered, holes 0), via
        ``geometry.registration.register_depth``.
    """
    depth = check_depth(depth, "depth")
    if is_registered(rig):
        if tuple(depth.shape[-2:]) != tuple(out_size):
            raise ValueError(
                f"depth: a registered rig needs depth of the RGB size {tuple(out_size)}, got {tuple(depth.shape[-2:])}"
            )
        return depth
    return register_depth(
        depth, rig.depth, rig.rgb, rig.transform(dtype=depth.dtype, device=depth.device), tuple(out_size)
    )


def _model_thresh(estimator: Any) -> float | None:
    """The model's own threshold: ``estimator.thresh`` or ``estimator.mixture.thresh``."""
    for obj in (estimator, getattr(estimator, "mixture", None)):
        v = getattr(obj, "thresh", None)
        if v is not None:
            return float(v)
    return None


def _uses_depth(estimator: Any) -> bool:
    v = getattr(estimator, "uses_depth", None)
    if v is None:
        v = getattr(getattr(estimator, "backbone", None), "uses_depth", False)
    return bool(v)


def _lift(lifter: Lifter, joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any, **kw: Any):
    out = lifter(joints_2d, depth, camera, **kw)
    if not isinstance(out, tuple) or len(out) not in (2, 3):
        raise ValueError("lifter: expected (joints_3d, joints_2d) or (joints_3d, joints_2d, extras)")
    j3, j2 = out[0], out[1]
    extras = out[2] if len(out) == 3 else None
    if tuple(j3.shape[:-1]) != tuple(joints_2d.shape[:-1]) or j3.shape[-1] != 3:
        raise ValueError(f"lifter: joints_3d of shape {tuple(j3.shape)}, expected {tuple(joints_2d.shape[:-1]) + (3,)}")
    if tuple(j2.shape) != tuple(joints_2d.shape):
        raise ValueError(f"lifter: joints_2d of shape {tuple(j2.shape)}, expected {tuple(joints_2d.shape)}")
    return j3, j2, extras


def estimate_poses(
    estimator: Any,
    rgb: torch.Tensor,
    depth: torch.Tensor | None,
    skeleton: Any,
    *,
    target: str = "cad60",
    rig: Any = None,
    segmenter: Callable[[torch.Tensor], torch.Tensor] | None = None,
    lifter: Lifter | None = None,
    thresh: float | None = None,
    lift_candidates: int = 1,
    sequence: Sequence[Any] | None = None,
) -> FramePoses:
    """Algorithm 1, lines 8-12, for a batch of equal-size frames.

    Args:
        estimator: a ``model.dpm.DPMPoseEstimator`` (or anything with its ``detect(rgb,
            depth, thresh) -> list[list[Detection]]`` and ``uses_depth`` / ``backbone.uses_depth``).
        rgb: ``(B, 3, H, W)`` float, values 0..255.
        depth: ``(B, 1, Hd, Wd)`` float millimetres (0 = no reading) or ``None`` (RGB only:
            then there is no segmentation, no lifting and no kinematics).
        skeleton: the model's ``model.skeleton.Skeleton`` (parts -> dataset joints).
        target: the dataset joint set (``"cad60"``: the 15 CAD-60 joints).
        rig: a ``geometry.camera.CameraRig``: depth registration (line 9) and the RGB
            camera for 3-D lifting; ``None``: registered and no 3-D.
        segmenter: MSER foreground (line 8) or ``None`` to skip it (``segmentation.test``).
        lifter: lines 11-12, ``lifter(joints_2d (N, J, 2), depth (N, 1, H, W), camera) ->
            (joints_3d (N, J, 3), joints_2d (N, J, 2)[, extras])`` with the missing joints
            (elbows and knees) filled from inverse kinematics; ``None`` skips 3-D.
        thresh: detection threshold on the score of eq. 2 (``None``: the model's own).
        lift_candidates: how many of each frame's best detections are lifted (so that APK
            sees kinematics elbows/knees for them too); the best one always is.
        sequence: ``B`` hashable keys naming each frame's video (e.g. ``(subject, video)``),
            frames in time order, or ``None``. Passed on (as ``sequence=``, one key per
            lifted row, ``None`` for the rows below the best detection) to a lifter that
            declares ``accepts_sequence`` (``kinematics.lifting.KinematicLifter``: temporal
            smoothing of the elbow/knee choice); other lifters never see it.

    Returns:
        :class:`FramePoses`.
    """
    rgb = check_image(rgb, "rgb", channels=3)
    B, _, H, W = rgb.shape
    if sequence is not None and len(sequence) != B:
        raise ValueError(f"sequence: expected {B} keys (one per frame), got {len(sequence)}")
    mask = None
    if depth is not None:
        depth = check_depth(depth, "depth")
        if depth.shape[0] != B:
            raise ValueError(f"depth: batch size {depth.shape[0]} differs from rgb's {B}")
        depth = depth.to(device=rgb.device, dtype=rgb.dtype)
        raw_depth = depth
        if segmenter is not None:
            depth, mask = segment_depth(depth, segmenter)
        depth = align_depth(depth, rig, (H, W))
    if thresh is None:
        thresh = _model_thresh(estimator)
    use_depth = _uses_depth(estimator)
    if use_depth and depth is None:
        raise ValueError("depth: the estimator uses depth (an RGB-D backbone) but depth is None")
    gate = {}
    if use_depth and rig is not None and getattr(estimator, "part_size_range", None) is not None:
        fy = getattr(rig.rgb, "fy", None)  # a pinhole RGB camera (an affine projection has no focal length)
        if fy is not None:
            gate["focal"] = float(fy)  # the size gate (the depth is on the RGB pixel grid by now)
    if use_depth and mask is not None and float(getattr(estimator, "occluded_floor", 0.0) or 0.0) > 0:
        # the occluders MSER removed: a part behind one is scored by its spring
        gate["occluder_depth"] = align_depth(raw_depth, rig, (H, W))
    with torch.no_grad():
        dets = estimator.detect(rgb, depth if use_depth else None, thresh, **gate)
    if len(dets) != B:
        raise ValueError(f"estimator.detect: returned {len(dets)} frames for a batch of {B}")

    P = int(skeleton.num_parts)
    J = int(skeleton.to_joints[target].shape[0])
    dev = rgb.device
    cand_parts: list[torch.Tensor] = []
    cand_scores: list[torch.Tensor] = []
    cand_boxes: list[torch.Tensor] | None = []
    for frame in dets:
        frame = sorted(frame, key=lambda d: -float(d.score))
        if frame:
            parts = torch.stack([torch.as_tensor(d.joints).to(device=dev, dtype=rgb.dtype) for d in frame])
            if parts.shape[1:] != (P, 2):
                raise ValueError(f"estimator.detect: detections with {tuple(parts.shape[1:])} joints, skeleton {skeleton.name!r} has P = {P}")
        else:
            parts = torch.zeros((0, P, 2), dtype=rgb.dtype, device=dev)
        cand_parts.append(parts)
        cand_scores.append(torch.tensor([float(d.score) for d in frame], dtype=torch.float64, device=dev))
        if cand_boxes is not None:
            cand_boxes = _append_boxes(cand_boxes, frame, dev)
    candidates = [joints_from_detections(skeleton, p, target) for p in cand_parts]

    nan = float("nan")
    parts_2d = torch.full((B, P, 2), nan, dtype=rgb.dtype, device=dev)
    for b, p in enumerate(cand_parts):
        if p.shape[0]:
            parts_2d[b] = p[0]
    scores = torch.tensor(
        [float(s[0]) if s.numel() else float("-inf") for s in cand_scores], dtype=torch.float64, device=dev
    )

    joints_3d = None
    candidates_3d = None
    extras: list[Any] = [None] * B
    if lifter is not None and depth is not None and rig is not None:
        joints_3d = torch.full((B, J, 3), nan, dtype=rgb.dtype, device=dev)
        candidates_3d = [torch.full((c.shape[0], J, 3), nan, dtype=rgb.dtype, device=dev) for c in candidates]
        # lift the best `lift_candidates` detections of every frame in one batched call
        flat, owner, rows = [], [], []
        for b, c in enumerate(candidates):
            k = min(max(int(lift_candidates), 1), c.shape[0])
            if k:
                flat.append(c[:k])
                owner.extend([b] * k)
                rows.extend(range(k))
        if flat:
            j2 = torch.cat(flat)
            owner_t = torch.tensor(owner, device=dev)
            kw = {}
            if sequence is not None and getattr(lifter, "accepts_sequence", False):
                kw["sequence"] = [sequence[b] if r == 0 else None for b, r in zip(owner, rows)]
            j3, j2_filled, ex = _lift(lifter, j2, depth[owner_t], rig.rgb, **kw)
            for n, (b, r) in enumerate(zip(owner, rows)):
                candidates[b][r] = j2_filled[n].to(device=dev, dtype=rgb.dtype)
                candidates_3d[b][r] = j3[n].to(device=dev, dtype=rgb.dtype)
                if r == 0:
                    joints_3d[b] = j3[n].to(device=dev, dtype=rgb.dtype)
                    extras[b] = _select_extra(ex, n)
    joints_2d = torch.stack(
        [c[0] if c.shape[0] else torch.full((J, 2), nan, dtype=rgb.dtype, device=dev) for c in candidates]
    )
    return FramePoses(
        joints_2d=joints_2d,
        joints_3d=joints_3d,
        scores=scores,
        candidates=candidates,
        candidate_scores=cand_scores,
        parts_2d=parts_2d,
        depth=depth,
        mask=mask,
        extras=extras,
        candidates_3d=candidates_3d,
        candidate_boxes=cand_boxes,
    )


def _append_boxes(boxes: list[torch.Tensor], frame: Sequence[Any],
                  device: torch.device | None = None) -> list[torch.Tensor] | None:
    """``boxes`` with this frame's ``(D, 4)`` detection boxes (union of the part boxes)
    appended; ``None`` when a detection has no ``(P, 4)`` part boxes."""
    rows = []
    for d in frame:
        b = getattr(d, "boxes", None)
        if not isinstance(b, torch.Tensor) or b.dim() != 2 or b.shape[-1] != 4 or b.shape[0] == 0:
            return None
        b = b.to(device=device, dtype=torch.float64)
        rows.append(torch.cat([b[:, :2].amin(0), b[:, 2:].amax(0)]))
    boxes.append(torch.stack(rows) if rows else torch.zeros((0, 4), dtype=torch.float64, device=device))
    return boxes


def joints_from_detections(skeleton: Any, parts: torch.Tensor, target: str = "cad60") -> torch.Tensor:
    """Dataset joints of a stack of detections (through the skeleton's mapping).

    Args:
        skeleton: a ``model.skeleton.Skeleton``.
        parts: ``(D, P, 2)`` part points (box centres, pixels); ``D`` may be 0.
        target: the dataset joint set.

    Returns:
        ``(D, J, 2)``, NaN at the joints the model has no part for.
    """
    J = int(skeleton.to_joints[target].shape[0])
    if parts.shape[0] == 0:
        return torch.zeros((0, J, parts.shape[-1]), dtype=parts.dtype, device=parts.device)
    return skeleton.joints_from_parts(parts, target=target)


def _select_extra(extras: Any, n: int) -> Any:
    """Row ``n`` of a lifter's extras (a tensor, a dict of tensors, or a list)."""
    if extras is None:
        return None
    if isinstance(extras, torch.Tensor):
        return extras[n]
    if isinstance(extras, dict):
        return {k: _select_extra(v, n) for k, v in extras.items()}
    if isinstance(extras, (list, tuple)):
        return extras[n]
    return extras


class PosePipeline(nn.Module):
    """Algorithm 1 with its stages bound: ``forward(rgb, depth) -> FramePoses``.

    Thin wrapper of :func:`estimate_poses`; see there for shapes and units.
    """

    #: ``evaluation.run.evaluate`` passes ``sequence=`` (video keys) to pipelines that declare this
    accepts_sequence = True

    def __init__(
        self,
        estimator: Any,
        skeleton: Any,
        *,
        target: str = "cad60",
        rig: Any = None,
        segmenter: Callable[[torch.Tensor], torch.Tensor] | None = None,
        lifter: Lifter | None = None,
        thresh: float | None = None,
        lift_candidates: int = 1,
    ) -> None:
        super().__init__()
        self.estimator = estimator
        self.skeleton = skeleton
        self.target = target
        self.rig = rig
        self.segmenter = segmenter
        self.lifter = lifter
        self.thresh = thresh
        self.lift_candidates = lift_candidates

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor | None,
                sequence: Sequence[Any] | None = None) -> FramePoses:  # noqa: D102
        return estimate_poses(
            self.estimator,
            rgb,
            depth,
            self.skeleton,
            target=self.target,
            rig=self.rig,
            segmenter=self.segmenter,
            lifter=self.lifter,
            thresh=self.thresh,
            lift_candidates=self.lift_candidates,
            sequence=sequence,
        )
