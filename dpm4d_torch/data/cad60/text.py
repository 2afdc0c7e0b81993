"""CAD-60's text files: the skeleton lines (171 numbers: frame, 11 oriented joints, 4 positions) and the activity labels, read and written; the format's constants."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from dpm4d_torch.joints import CAD60_JOINT_NAMES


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
