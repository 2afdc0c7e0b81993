"""CAD-60 (Cornell Activity Dataset) reader and writer, in the format of
``shared/refdata/cad60/FORMAT.md``.

Layout of a root (``dataK`` = subject K; ``PersonK`` is accepted too)::

    ROOT/camera.json                 optional rig (geometry.camera.save_rig); else CAD-60's
    ROOT/dataK/activityLabel.txt     "<id>,<activity>," per line, optional last line "END"
    ROOT/dataK/<id>.txt              skeleton: one line per frame, 171 numbers + ",", "END"
    ROOT/dataK/<id>/RGB_<n>.png      320x240 (or the rig's RGB size), 3-channel 8-bit
    ROOT/dataK/<id>/Depth_<n>.png    the depth camera's size, 1 channel, 16-bit mm or 8-bit
    ROOT/dataK/<id>/Mask_<n>.png     optional (our extension): 1 channel 8-bit, >0 = person,
                                     in the depth image's frame (the synthetic set writes it)

Skeleton line (0-based columns of the 171 values): frame = 0; for joint j = 1..11:
orientation (3x3 row-major) at 1+14(j-1) .. 9+14(j-1), its confidence at 10+14(j-1),
x, y, z at 11+14(j-1) .. 13+14(j-1), position confidence at 14+14(j-1); for j = 12..15:
x, y, z at 155+4(j-12) .. 157+4(j-12), confidence at 158+4(j-12). Millimetres, sensor
frame with **y up** in the file: the reader negates y (and conjugates the orientations by
``diag(1, -1, 1)``) so that items are in the project's frame (x right, y down, z forward);
the writer undoes it. The joints are in the *depth* camera's frame (what the sensor's
skeleton tracker reports); ``joints_2d`` is their projection into the RGB image through the
rig (``rgb.project(rgb_from_depth @ p)``); for CAD-60 both cameras are
``cad60_perspective()`` (FORMAT.md model B) and the extrinsic is the identity.

Depth PNG units: 16-bit PNGs are millimetres; 8-bit PNGs are taken as Cornell's tool wrote
them, ``png = min(255, mm * 255 / 20000)``, i.e. ``mm = png * 20000 / 255`` — FORMAT.md
flags both the bit depth and this scale as unverified, so ``depth_scale`` (mm per PNG unit,
applied to any bit depth) overrides it and ``estimate_depth_scale`` fits it from the skeleton.
"""

from __future__ import annotations

import math
import os
import re
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from ..geometry.camera import CameraRig, cad60_rig, load_rig
from ..geometry.rigid import _transform_points
from ..io import atomic_write_bytes, atomic_write_png
from ..joints import CAD60_JOINT_NAMES
from dpm4d_torch.geometry.camera import save_rig

__all__ = [
    "JOINT_NAMES",
    "ORIENTED_JOINTS",
    "NUM_JOINTS",
    "NUM_FIELDS",
    "DEPTH_8BIT_MM_PER_UNIT",
    "MAX_ABS_VALUE",
    "MAX_FRAME",
    "ORTHONORMAL_TOL",
    "CAD60Dataset",
    "CAD60Writer",
    "parse_activity_labels",
    "parse_skeleton_line",
    "format_skeleton_line",
    "parse_skeleton_file",
    "estimate_depth_scale",
]

#: The 15 joints in file order (FORMAT.md, 1-based there, 0-based here): :mod:`dpm4d_torch.joints`.
JOINT_NAMES: tuple[str, ...] = CAD60_JOINT_NAMES
NUM_JOINTS = 15
#: Joints 1..11 (0-based 0..10) carry an orientation.
ORIENTED_JOINTS = 11
#: Numbers per skeleton line: frame + 11 * (9 + 1 + 3 + 1) + 4 * (3 + 1).
NUM_FIELDS = 171
#: Cornell's raw-text-to-PNG tool: 8-bit value = min(255, mm * 255 / 20000).
DEPTH_8BIT_MM_PER_UNIT = 20000.0 / 255.0

#: Largest magnitude of any skeleton value but the frame number (mm for positions; 100 m is
#: far beyond any depth sensor, and keeps every value finite in float32).
MAX_ABS_VALUE = 1e5
#: Largest frame number (``RGB_<n>.png``).
MAX_FRAME = 2**31 - 1
#: A confident orientation ``R`` must have ``max |R Rᵀ − I| <=`` this (the files print
#: rotations to a few digits; a reflection is orthonormal too and passes).
ORTHONORMAL_TOL = 1e-2

_FLIP_Y = np.array([1.0, -1.0, 1.0])
_VIDEO_ID = re.compile(r"^[A-Za-z0-9_\-]+$")
_TORSO = JOINT_NAMES.index("TORSO")


def _columns() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Column indices: orientation (11, 9), orientation conf (11,), position (15, 3), position conf (15,)."""
    ori = np.array([[1 + 14 * j + k for k in range(9)] for j in range(11)])
    ori_conf = np.array([10 + 14 * j for j in range(11)])
    pos = np.array([[11 + 14 * j + k for k in range(3)] for j in range(11)]
                   + [[155 + 4 * j + k for k in range(3)] for j in range(4)])
    pos_conf = np.array([14 + 14 * j for j in range(11)] + [158 + 4 * j for j in range(4)])
    return ori, ori_conf, pos, pos_conf


_ORI_COLS, _ORI_CONF_COLS, _POS_COLS, _POS_CONF_COLS = _columns()


# --- text formats -----------------------------------------------------------------------------


def _text_lines(path: Path, what: str) -> list[tuple[int, str | ValueError]]:
    """The lines of a text file, 1-based: ``(n, text)``, or ``(n, ValueError)`` for a line
    that is not UTF-8 (its file, line, byte and column named); a UTF-8 byte-order mark is
    dropped. Lines end at LF, CRLF or CR."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ValueError(f"{path}: cannot read {what} ({e.strerror or e})") from None
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    out: list[tuple[int, str | ValueError]] = []
    for n, raw in enumerate(data.splitlines(), start=1):
        try:
            out.append((n, raw.decode("utf-8")))
        except UnicodeDecodeError as e:
            out.append((n, ValueError(f"{path}: line {n}: not UTF-8 text (byte 0x{raw[e.start]:02x} at column "
                                      f"{e.start + 1}); is this a {what}?")))
    return out


def parse_activity_labels(path: str | os.PathLike) -> list[tuple[str, str, int]]:
    """Parse an ``activityLabel.txt``: ``[(video_id, activity, line_number), ...]``.

    Lines are ``<id>,<activity>`` with or without a trailing comma; an ``END`` line ends the
    file (optional); blank lines are ignored. ``ValueError`` naming the file and the 1-based
    line for a line without an id and an activity, a bad id, a repeated id, or bytes that
    are not UTF-8 text.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: activity label file not found")
    out: list[tuple[str, str, int]] = []
    seen: set[str] = set()
    for n, raw in _text_lines(path, "activity label file"):
        if isinstance(raw, ValueError):
            raise raw
        line = raw.strip()
        if not line:
            continue
        if line == "END":
            break
        fields = [f.strip() for f in line.split(",")]
        if fields and fields[-1] == "":
            fields = fields[:-1]
        if len(fields) != 2 or not fields[0] or not fields[1]:
            raise ValueError(f"{path}: line {n}: expected '<video id>,<activity>,', got {raw!r}")
        vid, act = fields
        if not _VIDEO_ID.match(vid):
            raise ValueError(f"{path}: line {n}: bad video id {vid!r}")
        if vid in seen:
            raise ValueError(f"{path}: line {n}: video id {vid} listed twice")
        seen.add(vid)
        out.append((vid, act, n))
    return out


def parse_skeleton_line(line: str, where: str = "line") -> np.ndarray:
    """Parse one skeleton line into ``(171,)`` float64 (frame number first).

    The trailing comma is expected (a missing one is tolerated). ``ValueError`` naming
    ``where`` (``"<file>: line <n>"``) for a wrong count, a non-numeric or non-finite field,
    a frame number that is not an integer in 1..``MAX_FRAME``, any other value beyond
    ``±MAX_ABS_VALUE``, a confidence other than 0 or 1 (FORMAT.md: a boolean flag), or a
    confident orientation that is not orthonormal (``ORTHONORMAL_TOL``).
    """
    fields = [f.strip() for f in line.strip().split(",")]
    if fields and fields[-1] == "":
        fields = fields[:-1]
    if len(fields) != NUM_FIELDS:
        raise ValueError(f"{where}: expected {NUM_FIELDS} numbers, got {len(fields)}")
    vals = np.empty(NUM_FIELDS, dtype=np.float64)
    for i, f in enumerate(fields):
        try:
            vals[i] = float(f)
        except ValueError:
            raise ValueError(f"{where}: field {i + 1} is not a number: {f!r}") from None
        if not math.isfinite(vals[i]):
            raise ValueError(f"{where}: field {i + 1} is not finite: {f!r}")
    if vals[0] < 1 or vals[0] != int(vals[0]) or vals[0] > MAX_FRAME:
        raise ValueError(f"{where}: frame number must be a positive integer (at most {MAX_FRAME}), got {fields[0]!r}")
    _check_values(vals, fields, where)
    return vals


def _check_values(vals: np.ndarray, fields: list[str], where: str) -> None:
    """Magnitudes, 0/1 confidences and orthonormal confident orientations of one parsed line."""
    big = np.flatnonzero(np.abs(vals[1:]) > MAX_ABS_VALUE)
    if big.size:
        i = int(big[0]) + 1
        raise ValueError(f"{where}: field {i + 1} = {fields[i]!r} is beyond ±{MAX_ABS_VALUE:g} "
                         "(positions are mm; not a CAD-60 value)")
    for cols, kind in ((_POS_CONF_COLS, "position"), (_ORI_CONF_COLS, "orientation")):
        c = vals[cols]
        bad = np.flatnonzero((c != 0) & (c != 1))
        if bad.size:
            j = int(bad[0])
            raise ValueError(f"{where}: {JOINT_NAMES[j]} {kind} confidence (field {cols[j] + 1}) is "
                             f"{fields[cols[j]]!r}, expected 0 or 1")
    rot = vals[_ORI_COLS].reshape(ORIENTED_JOINTS, 3, 3)
    err = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((vals[_ORI_CONF_COLS] == 1) & (err > ORTHONORMAL_TOL))
    if bad.size:
        j = int(bad[0])
        raise ValueError(f"{where}: {JOINT_NAMES[j]} orientation (fields {_ORI_COLS[j, 0] + 1}-{_ORI_COLS[j, -1] + 1}) "
                         f"has confidence 1 but is not orthonormal (max |R R^T - I| = {err[j]:.3g} > "
                         f"{ORTHONORMAL_TOL:g})")


def _fmt(v: float) -> str:
    # '%.9g' round-trips every float32 exactly; integers print without a decimal point.
    return "%.9g" % v


def format_skeleton_line(
    frame: int,
    joints_3d_file: np.ndarray,
    confidence: np.ndarray,
    orientations_file: np.ndarray,
    orientation_confidence: np.ndarray,
) -> str:
    """Format one skeleton line (171 numbers and a trailing comma), values in the **file** frame (y up).

    Args:
        frame: the 1-based frame number.
        joints_3d_file: ``(15, 3)`` mm, file frame.
        confidence: ``(15,)`` position confidences.
        orientations_file: ``(11, 3, 3)`` rotations, file frame, written row-major.
        orientation_confidence: ``(11,)``.
    """
    vals = np.zeros(NUM_FIELDS, dtype=np.float64)
    vals[0] = frame
    vals[_ORI_COLS] = np.asarray(orientations_file, dtype=np.float64).reshape(11, 9)
    vals[_ORI_CONF_COLS] = orientation_confidence
    vals[_POS_COLS] = joints_3d_file
    vals[_POS_CONF_COLS] = confidence
    return ",".join([str(int(frame))] + [_fmt(v) for v in vals[1:]]) + ","


def parse_skeleton_file(path: str | os.PathLike, *, strict: bool = True,
                        skipped: list | None = None) -> list[tuple[int, np.ndarray]]:
    """Read a skeleton file: ``[(line_number, values (171,) float64), ...]`` in file order.

    Stops at an ``END`` line; blank lines are ignored. A repeated frame number is an error,
    and so is a line that is not UTF-8 text (see :func:`parse_skeleton_line` for the rest).
    With ``strict=False`` bad lines are appended to ``skipped`` as ``(file, line, reason)``
    (``CAD60Dataset`` then warns once) and the other lines are read.
    """
    path = Path(path)
    rows: list[tuple[int, np.ndarray]] = []
    frames: dict[int, int] = {}
    for n, raw in _text_lines(path, "skeleton file"):
        if isinstance(raw, str) and not raw.strip():
            continue
        if isinstance(raw, str) and raw.strip() == "END":
            break
        try:
            if isinstance(raw, ValueError):
                raise raw
            vals = parse_skeleton_line(raw, f"{path}: line {n}")
            f = int(vals[0])
            if f in frames:
                raise ValueError(f"{path}: line {n}: frame {f} already given on line {frames[f]}")
        except ValueError as e:
            if strict:
                raise
            if skipped is not None:
                skipped.append((str(path), n, str(e)))
            continue
        frames[f] = n
        rows.append((n, vals))
    return rows


# --- PNG ------------------------------------------------------------------------------------

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


def _png_header(path: Path) -> tuple[int, int, int, int]:
    """``(width, height, bit_depth, colour_type)`` from the IHDR chunk, without decoding."""
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    if len(head) < 33 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    w, h, bit, ctype = struct.unpack(">IIBB", head[16:26])
    return w, h, bit, ctype


def _check_png(path: Path, kind: str, width: int, height: int) -> int:
    """Check a frame PNG's header; returns its bit depth. ``kind`` in {'rgb', 'depth', 'mask'}."""
    if not path.is_file():
        raise ValueError(f"{path}: missing {kind} image")
    w, h, bit, ctype = _png_header(path)
    if (w, h) != (width, height):
        raise ValueError(f"{path}: {kind} image is {w}x{h}, expected {width}x{height}")
    if kind == "rgb" and (ctype != 2 or bit != 8):
        raise ValueError(f"{path}: rgb image must be 3-channel 8-bit, got {_PNG_CHANNELS.get(ctype, '?')} "
                         f"channel(s) at {bit} bits (PNG colour type {ctype})")
    if kind == "depth" and (ctype != 0 or bit not in (8, 16)):
        raise ValueError(f"{path}: depth image must be 1-channel 8- or 16-bit, got "
                         f"{_PNG_CHANNELS.get(ctype, '?')} channel(s) at {bit} bits (PNG colour type {ctype})")
    if kind == "mask" and (ctype != 0 or bit != 8):
        raise ValueError(f"{path}: mask image must be 1-channel 8-bit, got colour type {ctype} at {bit} bits")
    return bit


def _read_png(path: Path, kind: str, width: int, height: int) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot decode {kind} image")
    want = (height, width, 3) if kind == "rgb" else (height, width)
    if img.shape != want:
        raise ValueError(f"{path}: {kind} image has shape {img.shape}, expected {want}")
    if kind == "rgb":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img




# --- the dataset ------------------------------------------------------------------------------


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


# --- the writer -----------------------------------------------------------------------------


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
