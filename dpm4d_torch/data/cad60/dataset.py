"""The CAD-60 reader: :class:`CAD60Dataset` (frames, labels, the camera rig) and the depth unit of a folder."""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from dpm4d_torch.geometry.camera import CameraRig, cad60_rig, load_rig
from dpm4d_torch.geometry.rigid import _transform_points
from dpm4d_torch.data.cad60.text import (
    DEPTH_8BIT_MM_PER_UNIT,
    NUM_JOINTS,
    _FLIP_Y,
    _ORI_COLS,
    _ORI_CONF_COLS,
    _POS_COLS,
    _POS_CONF_COLS,
    _TORSO,
    parse_activity_labels,
    parse_skeleton_file,
)
from dpm4d_torch.data.cad60.png import _check_png, _read_png


@dataclass(frozen=True)
class _Frame:
    subject: int
    video: str
    activity: str
    frame: int
    folder: Path
    skeleton_file: Path
    line: int
    values: np.ndarray  # (171,) float64, file frame
    depth_bits: int
    has_mask: bool


def _subject_dir(root: Path, k: int) -> Path | None:
    for name in (f"data{k}", f"Person{k}"):
        if (root / name).is_dir():
            return root / name
    return None


class CAD60Dataset(Dataset):
    """A torch Dataset over CAD-60-format frames (see the module docstring for the layout).

    Args:
        root: folder holding ``data1`` .. ``data4`` (and optionally ``camera.json``).
        subjects: which subjects (the K of ``dataK``) to read, in order.
        strict: ``True`` raises ``ValueError`` (naming file and line) on the first malformed
            label line, skeleton line, missing / wrong-size / wrong-format PNG or frame
            without images; ``False`` skips such frames (or videos, subjects), lists them in
            ``self.skipped`` as ``(file, line, reason)`` and emits one ``warnings.warn`` summary.
        depth_scale: mm per depth-PNG unit, overriding the defaults (16-bit: 1; 8-bit: 20000/255).
        camera: a ``CameraRig`` for the 2-D projections; default ``root/camera.json`` if present,
            else ``cad60_rig()`` (FORMAT.md model B for both images, identity extrinsic).
        transform: optional callable applied to each item dict.

    Items (dicts):
        ``rgb`` (3, H, W) uint8; ``depth`` (1, H_d, W_d) float32 mm, 0 = no reading;
        ``joints_3d`` (15, 3) float32 mm, depth-camera frame, y down; ``joints_2d`` (15, 2)
        float32 0-based RGB pixels (NaN where z <= 0); ``joints_2d_depth`` (15, 2) the same in
        the depth image; ``confidence`` (15,) float32 position confidences; ``visible`` (15,)
        bool = confidence > 0, z > 0 and inside the RGB image; ``bbox`` (4,) float32
        ``x1, y1, x2, y2`` tight around the visible joints' ``joints_2d`` (zeros if none);
        ``orientations`` (11, 3, 3) float32 (project frame: ``F R F`` with ``F = diag(1, -1, 1)``);
        ``orientation_confidence`` (11,) float32; ``mask`` (1, H_d, W_d) bool when a
        ``Mask_<n>.png`` exists; ``subject`` int, ``video`` str (the id), ``frame`` int
        (1-based), ``activity`` str.

    Example:
        >>> import tempfile
        >>> from dpm4d_torch.data.synthetic import generate_dataset
        >>> root = generate_dataset(tempfile.mkdtemp(), subjects=1, videos=1, frames=2, seed=0)
        >>> ds = CAD60Dataset(root, subjects=[1])
        >>> it = ds[0]
        >>> len(ds), tuple(it["rgb"].shape), tuple(it["depth"].shape), tuple(it["joints_2d"].shape)
        (2, (3, 240, 320), (1, 240, 320), (15, 2))
    """

    def __init__(
        self,
        root: str | os.PathLike,
        subjects: Sequence[int] = (1, 2, 3, 4),
        strict: bool = True,
        depth_scale: float | None = None,
        camera: CameraRig | None = None,
        transform: Callable[[dict], Any] | None = None,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise ValueError(f"root: no such folder: {self.root}")
        if isinstance(subjects, int):
            subjects = [subjects]
        subjects = list(subjects)
        for s in subjects:
            if isinstance(s, bool) or not isinstance(s, int) or s < 1:
                raise ValueError(f"subjects: expected positive ints (the K of dataK), got {s!r}")
        if depth_scale is not None:
            if isinstance(depth_scale, bool) or not isinstance(depth_scale, (int, float)) or not (
                math.isfinite(depth_scale) and depth_scale > 0
            ):
                raise ValueError(f"depth_scale: expected a positive number (mm per PNG unit), got {depth_scale!r}")
            depth_scale = float(depth_scale)
        if camera is None:
            cam_file = self.root / "camera.json"
            camera = load_rig(cam_file) if cam_file.is_file() else cad60_rig()
        elif not isinstance(camera, CameraRig):
            raise ValueError(f"camera: expected a CameraRig, got {type(camera).__name__}")
        if transform is not None and not callable(transform):
            raise ValueError("transform: expected a callable")
        self.subjects = subjects
        self.strict = bool(strict)
        self.depth_scale = depth_scale
        self.camera = camera
        self.transform = transform
        self.skipped: list[tuple[str, int, str]] = []
        self.frames: list[_Frame] = []
        for s in subjects:
            self._index_subject(s)
        if self.skipped:
            warnings.warn(
                f"CAD60Dataset({self.root}): skipped {len(self.skipped)} malformed entr"
                f"{'y' if len(self.skipped) == 1 else 'ies'} (see dataset.skipped); first: "
                f"{self.skipped[0][0]}: line {self.skipped[0][1]}: {self.skipped[0][2]}",
                stacklevel=2,
            )

    # -- indexing --
    def _fail(self, file: Path | str, line: int, reason: str) -> None:
        if self.strict:
            raise ValueError(reason)
        self.skipped.append((str(file), line, reason))

    def _index_subject(self, s: int) -> None:
        sdir = _subject_dir(self.root, s)
        if sdir is None:
            self._fail(self.root, 0, f"{self.root}: subject folder data{s} not found")
            return
        label_file = sdir / "activityLabel.txt"
        try:
            labels = parse_activity_labels(label_file)
        except ValueError as e:
            self._fail(label_file, _line_of(str(e)), str(e))
            return
        rgb_cam, dep_cam = self.camera.rgb, self.camera.depth
        for vid, activity, label_line in labels:
            skel = sdir / f"{vid}.txt"
            folder = sdir / vid
            if not skel.is_file():
                self._fail(label_file, label_line, f"{label_file}: line {label_line}: skeleton file {skel} not found")
                continue
            rows = parse_skeleton_file(skel, strict=self.strict, skipped=self.skipped)
            for line, vals in rows:
                f = int(vals[0])
                try:
                    _check_png(folder / f"RGB_{f}.png", "rgb", rgb_cam.width, rgb_cam.height)
                    bits = _check_png(folder / f"Depth_{f}.png", "depth", dep_cam.width, dep_cam.height)
                    mask = folder / f"Mask_{f}.png"
                    has_mask = mask.is_file()
                    if has_mask:
                        _check_png(mask, "mask", dep_cam.width, dep_cam.height)
                except ValueError as e:
                    self._fail(skel, line, f"{skel}: line {line} (frame {f}): {e}")
                    continue
                self.frames.append(_Frame(s, vid, activity, f, folder, skel, line, vals, bits, has_mask))

    def __len__(self) -> int:
        return len(self.frames)

    # -- items --
    def mm_per_unit(self, index: int) -> float:
        """The depth scale (mm per PNG unit) used for frame ``index``."""
        if self.depth_scale is not None:
            return self.depth_scale
        return 1.0 if self.frames[index].depth_bits == 16 else DEPTH_8BIT_MM_PER_UNIT

    def read_depth_raw(self, index: int) -> np.ndarray:
        """The depth PNG of frame ``index`` as stored: ``(H_d, W_d)`` uint8 or uint16."""
        fr = self.frames[index]
        return _read_png(fr.folder / f"Depth_{fr.frame}.png", "depth", self.camera.depth.width, self.camera.depth.height)

    def frame_files(self, index: int) -> dict[str, str]:
        """The image files of frame ``index``, relative to ``root`` (``/``-separated):
        ``{"rgb_file": "dataK/<id>/RGB_<n>.png", "depth_file": "dataK/<id>/Depth_<n>.png"}``."""
        fr = self.frames[index]
        rel = fr.folder.relative_to(self.root).as_posix()
        return {"rgb_file": f"{rel}/RGB_{fr.frame}.png", "depth_file": f"{rel}/Depth_{fr.frame}.png"}

    def skeleton(self, index: int) -> dict[str, torch.Tensor]:
        """The skeleton of frame ``index`` in the project frame (no image reading); see the class docstring."""
        fr = self.frames[index]
        v = fr.values
        pos = v[_POS_COLS] * _FLIP_Y
        ori = v[_ORI_COLS].reshape(11, 3, 3) * _FLIP_Y[:, None] * _FLIP_Y[None, :]
        joints = torch.from_numpy(pos.astype(np.float32))
        conf = torch.from_numpy(v[_POS_CONF_COLS].astype(np.float32))
        t = self.camera.transform(torch.float32)
        in_rgb = _transform_points(t, joints)
        j2d = self.camera.rgb.project(in_rgb)
        j2d_depth = self.camera.depth.project(joints)
        visible = (conf > 0) & (joints[:, 2] > 0) & self.camera.rgb.contains(j2d)
        if bool(visible.any()):
            pv = j2d[visible]
            bbox = torch.cat([pv.min(0).values, pv.max(0).values])
        else:
            bbox = torch.zeros(4, dtype=torch.float32)
        return {
            "joints_3d": joints,
            "joints_2d": j2d,
            "joints_2d_depth": j2d_depth,
            "confidence": conf,
            "visible": visible,
            "bbox": bbox,
            "orientations": torch.from_numpy(ori.astype(np.float32)),
            "orientation_confidence": torch.from_numpy(v[_ORI_CONF_COLS].astype(np.float32)),
        }

    def __getitem__(self, index: int) -> Any:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} frames")
        index = index % len(self)
        fr = self.frames[index]
        rc, dc = self.camera.rgb, self.camera.depth
        rgb = _read_png(fr.folder / f"RGB_{fr.frame}.png", "rgb", rc.width, rc.height)
        raw = self.read_depth_raw(index)
        item: dict[str, Any] = {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
            "depth": torch.from_numpy((raw.astype(np.float32) * np.float32(self.mm_per_unit(index)))[None]),
        }
        item.update(self.skeleton(index))
        if fr.has_mask:
            m = _read_png(fr.folder / f"Mask_{fr.frame}.png", "mask", dc.width, dc.height)
            item["mask"] = torch.from_numpy(m > 0)[None]
        item.update(subject=fr.subject, video=fr.video, frame=fr.frame, activity=fr.activity)
        return self.transform(item) if self.transform is not None else item


def _line_of(msg: str) -> int:
    m = re.search(r": line (\d+)", msg)
    return int(m.group(1)) if m else 0


def estimate_depth_scale(
    dataset: CAD60Dataset, joints: Iterable[int] = (_TORSO,), max_frames: int | None = 200
) -> float:
    """Fit the depth-PNG scale (mm per PNG unit) from the skeleton, as FORMAT.md suggests.

    ``median(z_joint / png(u, v))`` over frames (evenly spaced, at most ``max_frames``) and the
    given joints (default: TORSO) with position confidence > 0 whose projection into the
    depth image lands on a non-zero pixel; ``(u, v)`` rounded to the nearest pixel.

    Returns:
        the scale as a float (1.0 for mm PNGs; ~78.4 for Cornell's 8-bit tool). The skeleton z
        lies a few cm behind the body's surface, so expect a ratio a few percent above truth.

    Raises:
        ValueError: no usable joint in the frames looked at.
    """
    if not isinstance(dataset, CAD60Dataset):
        raise ValueError(f"dataset: expected a CAD60Dataset, got {type(dataset).__name__}")
    joints = list(joints)
    for j in joints:
        if not isinstance(j, int) or not 0 <= j < NUM_JOINTS:
            raise ValueError(f"joints: expected 0-based joint indices in 0..14, got {j!r}")
    n = len(dataset)
    if max_frames is None or max_frames >= n:
        idx = range(n)
    else:
        idx = sorted({int(i) for i in np.linspace(0, n - 1, max_frames)})
    ratios: list[float] = []
    dc = dataset.camera.depth
    for i in idx:
        sk = dataset.skeleton(i)
        raw = None
        for j in joints:
            if not sk["confidence"][j] > 0 or not sk["joints_3d"][j, 2] > 0:
                continue
            u, v = (float(c) for c in sk["joints_2d_depth"][j])
            if not (math.isfinite(u) and math.isfinite(v)):
                continue
            ui, vi = int(math.floor(u + 0.5)), int(math.floor(v + 0.5))
            if not (0 <= ui < dc.width and 0 <= vi < dc.height):
                continue
            if raw is None:
                raw = dataset.read_depth_raw(i)
            d = float(raw[vi, ui])
            if d > 0:
                ratios.append(float(sk["joints_3d"][j, 2]) / d)
    if not ratios:
        raise ValueError("dataset: no confident joint fell on a non-zero depth pixel; cannot estimate depth_scale")
    return float(np.median(ratios))
