"""The CAD-60 writer: :class:`CAD60Writer` (the synthetic generator's and the predictions' output layout)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dpm4d_torch.geometry.camera import CameraRig
from dpm4d_torch.io import atomic_write_bytes, atomic_write_png
from dpm4d_torch.geometry.camera import save_rig
from dpm4d_torch.data.cad60.text import (
    JOINT_NAMES,
    MAX_ABS_VALUE,
    MAX_FRAME,
    NUM_JOINTS,
    ORTHONORMAL_TOL,
    _FLIP_Y,
    _VIDEO_ID,
    format_skeleton_line,
)


def _as_numpy(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    if not isinstance(x, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array or torch tensor, got {type(x).__name__}")
    return x


class CAD60Writer:
    """Write frames in CAD-60's format (the layout of the module docstring), atomically.

    Images are written as each frame is added (PNG, temp file + ``os.replace``); skeleton
    files (171 numbers and a trailing comma per line, ``'%.9g'`` so every float32 reads back
    bit-identically, frames sorted, ``END`` last) and ``activityLabel.txt`` files (``<id>,<activity>,``
    lines in the order videos were first added, ``END`` last) are written by ``close()``.

    Args:
        root: output folder (created).
        rig: optional ``CameraRig``, saved as ``root/camera.json`` for the reader.

    Usable as a context manager (``close()`` on a clean exit).
    """

    def __init__(self, root: str | os.PathLike, rig: CameraRig | None = None) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        if rig is not None:
            save_rig(self.root / "camera.json", rig)
        self._videos: dict[tuple[int, str], dict] = {}
        self._closed = False

    def __enter__(self) -> "CAD60Writer":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()

    def add_frame(
        self,
        subject: int,
        video_id: str | int,
        activity: str,
        frame: int,
        rgb: np.ndarray | torch.Tensor,
        depth: np.ndarray | torch.Tensor,
        joints_3d: np.ndarray | torch.Tensor,
        orientations: np.ndarray | torch.Tensor | None = None,
        confidence: np.ndarray | torch.Tensor | None = None,
        *,
        orientation_confidence: np.ndarray | torch.Tensor | None = None,
        mask: np.ndarray | torch.Tensor | None = None,
    ) -> None:
        """Add one frame.

        Args:
            subject: K of ``dataK`` (positive int).
            video_id: the video id (letters, digits, ``_``, ``-``; CAD-60 uses 10 digits).
            activity: the activity string (no comma or newline).
            frame: 1-based frame number (unique within the video).
            rgb: ``(H, W, 3)`` uint8, RGB order.
            depth: ``(H_d, W_d)`` uint16 mm (0 = no reading).
            joints_3d: ``(15, 3)`` mm, project frame (y down), depth camera's frame.
            orientations: ``(11, 3, 3)`` project-frame rotations, or ``None`` (identity, confidence 0).
            confidence: ``(15,)`` position confidences (default all 1).
            orientation_confidence: ``(11,)`` (default 1 if orientations are given, else 0).
            mask: optional ``(H_d, W_d)`` bool/uint8 foreground mask, written as ``Mask_<n>.png`` (0/255).
        """
        if self._closed:
            raise ValueError("CAD60Writer: add_frame after close()")
        if isinstance(subject, bool) or not isinstance(subject, int) or subject < 1:
            raise ValueError(f"subject: expected a positive int, got {subject!r}")
        video_id = str(video_id)
        if not _VIDEO_ID.match(video_id):
            raise ValueError(f"video_id: letters, digits, '_' and '-' only, got {video_id!r}")
        if not isinstance(activity, str) or not activity.strip() or any(c in activity for c in ",\n\r") \
                or activity.strip() == "END":
            raise ValueError(f"activity: a non-empty string without ',' or newlines, got {activity!r}")
        if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or frame < 1:
            raise ValueError(f"frame: expected a positive int, got {frame!r}")
        frame = int(frame)
        rgb = _as_numpy(rgb, "rgb")
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        depth = _as_numpy(depth, "depth")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise ValueError(f"depth: expected (H, W) uint16 mm, got {depth.shape} {depth.dtype}")
        joints = _as_numpy(joints_3d, "joints_3d").astype(np.float64)
        if joints.shape != (NUM_JOINTS, 3) or not np.isfinite(joints).all():
            raise ValueError(f"joints_3d: expected finite (15, 3) mm, got {joints.shape}")
        if orientations is None:
            ori = np.broadcast_to(np.eye(3), (11, 3, 3))
        else:
            ori = _as_numpy(orientations, "orientations").astype(np.float64)
        if ori.shape != (11, 3, 3) or not np.isfinite(ori).all():
            raise ValueError(f"orientations: expected finite (11, 3, 3), got {ori.shape}")
        if orientation_confidence is None:
            ori_conf = np.full(11, 0.0 if orientations is None else 1.0)
        else:
            ori_conf = _as_numpy(orientation_confidence, "orientation_confidence").astype(np.float64)
        if ori_conf.shape != (11,) or not np.isfinite(ori_conf).all():
            raise ValueError(f"orientation_confidence: expected finite (11,), got {ori_conf.shape}")
        conf = np.ones(NUM_JOINTS) if confidence is None else _as_numpy(confidence, "confidence").astype(np.float64)
        if conf.shape != (NUM_JOINTS,) or not np.isfinite(conf).all():
            raise ValueError(f"confidence: expected finite (15,), got {conf.shape}")
        # what the reader would refuse is refused here, before anything is written
        if frame > MAX_FRAME:
            raise ValueError(f"frame: at most {MAX_FRAME}, got {frame}")
        for name, v in (("joints_3d", joints), ("orientations", ori)):
            if np.abs(v).max() > MAX_ABS_VALUE:
                raise ValueError(f"{name}: values beyond ±{MAX_ABS_VALUE:g} (mm for joints)")
        for name, v in (("confidence", conf), ("orientation_confidence", ori_conf)):
            if not np.isin(v, (0.0, 1.0)).all():
                raise ValueError(f"{name}: expected 0 or 1 per joint (CAD-60's flags), got {sorted(set(v.tolist()))}")
        err = np.abs(ori @ ori.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
        if ((ori_conf == 1) & (err > ORTHONORMAL_TOL)).any():
            j = int(np.flatnonzero((ori_conf == 1) & (err > ORTHONORMAL_TOL))[0])
            raise ValueError(f"orientations: {JOINT_NAMES[j]} has confidence 1 but is not orthonormal "
                             f"(max |R R^T - I| = {err[j]:.3g})")
        key = (subject, video_id)
        vid = self._videos.setdefault(key, {"activity": activity, "lines": {}})
        if vid["activity"] != activity:
            raise ValueError(f"activity: video {video_id} was added as {vid['activity']!r}, now {activity!r}")
        if frame in vid["lines"]:
            raise ValueError(f"frame: frame {frame} of video {video_id} added twice")
        folder = self.root / f"data{subject}" / video_id
        atomic_write_png(folder / f"RGB_{frame}.png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        atomic_write_png(folder / f"Depth_{frame}.png", np.ascontiguousarray(depth))
        if mask is not None:
            m = _as_numpy(mask, "mask")
            if m.shape != depth.shape:
                raise ValueError(f"mask: expected shape {depth.shape} (the depth image's), got {m.shape}")
            atomic_write_png(folder / f"Mask_{frame}.png", np.where(m > 0, 255, 0).astype(np.uint8))
        ori_file = ori * _FLIP_Y[:, None] * _FLIP_Y[None, :]
        vid["lines"][frame] = format_skeleton_line(frame, joints * _FLIP_Y, conf, ori_file, ori_conf)

    def close(self) -> None:
        """Write the skeleton and label files (atomically). Idempotent."""
        if self._closed:
            return
        by_subject: dict[int, list[tuple[str, str]]] = {}
        for (s, vid), info in self._videos.items():
            by_subject.setdefault(s, []).append((vid, info["activity"]))
            lines = [info["lines"][f] for f in sorted(info["lines"])]
            atomic_write_bytes(self.root / f"data{s}" / f"{vid}.txt", ("\n".join(lines + ["END"]) + "\n").encode())
        for s, vids in by_subject.items():
            text = "".join(f"{v},{a},\n" for v, a in vids) + "END\n"
            atomic_write_bytes(self.root / f"data{s}" / "activityLabel.txt", text.encode())
        self._closed = True
