"""The stages of Algorithm 1 built from the config: the test set, the segmenter, the lifter."""

from __future__ import annotations

from typing import Any, Callable

import torch
from dpm4d_torch.config import _plain, instantiate, resolve_path
from dpm4d_torch.data.synthetic import ensure_dataset
from dpm4d_torch.kinematics import lifting
from dpm4d_torch.kinematics.lifting import lift_points
from dpm4d_torch.model.skeleton import load_joint_set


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
    avail = skeleton.joint_available["cad60"]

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
    pts, _, _ = lift_points(joints_2d.to(depth.dtype), depth, camera)
    return pts, joints_2d
