"""``predictions.jsonl``: what Algorithm 1 predicted, one JSON record per frame.

Written by ``eval.py`` beside ``metrics.json`` (the predictions it scored, so that the
metrics can be recomputed, :mod:`dpm4d_torch.evaluation.score`, and runs compared) and by
``python -m dpm4d_torch.predict`` (the same records, without ground truth). Layout: the
first line is a header, every further line one frame, in the order the frames were
processed::

    {"format": "dpm4d_torch.predictions", "version": 1, "joints": [15 CAD-60 names],
     "limbs": {"left_arm": [3 joint names], ...}, "units": {...}, "model": {...},
     "config": {...} | null, "seconds": s, "seconds_total": s, "frames": N}
    {"index": i, "id": {"subject": 4, "video": "0512150222", "frame": 1, "rgb": "...", ...},
     "score": s | null, "box": [x1, y1, x2, y2] | null,
     "joints_2d": [[x, y] | null] * J, "joints_3d": [[x, y, z] | null] * J | null,
     "visible": [bool] * J, "reasons": [str | null] * J, "limbs": {limb: reason} | null,
     "detections": [{"score": s, "box": [...] | null, "joints_2d": [...],
                     "joints_3d": [...] (only where lifted)}, ...]}

Per frame: ``index`` is the frame's position in its data set (``dataset[index]``) and ``id``
what the data set says of it (subject, video, 1-based frame number, activity, image files;
a photo set's image and person). ``score`` / ``box`` / ``joints_*`` are the best detection's
(eq. 2's score; the box is the union of its part boxes); ``detections`` lists every
detection after NMS, best first (the APK of section 3 ranks them all). ``joints_2d`` are RGB
pixels, 0-based, x right, y down; ``joints_3d`` millimetres in the RGB camera frame (x right,
y down, z forward), ``null`` for the whole frame when nothing was lifted (RGB only) and for
a joint that was not. ``visible[j]``: joint ``j`` is given in 2-D. ``reasons[j]``: ``null``
where joint ``j`` is given (in 2-D and, where the frame was lifted, in 3-D), else why not:
``"no detection"``, ``"the model has no part for it"``, ``"no valid depth around it"``, or
the lifting's reason for its limb (``kinematics.lifting``: ``"left_arm: not inferred: ..."``,
``"left_leg: partial: ..."``). ``limbs``: the lifting's reason per limb (``"ok"`` ...), or
``null`` where the lifter gives none. Missing numbers are ``null``: the file is strict JSON
(``allow_nan=False``), and float64 numbers are written so that they read back bit-identical.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

import torch

from dpm4d_torch.io import atomic_write_bytes, atomic_write_text

__all__ = [
    "FORMAT",
    "VERSION",
    "ID_KEYS",
    "LIMB_JOINTS",
    "UNITS",
    "frame_records",
    "joint_reasons",
    "make_header",
    "dumps_line",
    "predictions_text",
    "write_predictions",
    "read_predictions",
]

FORMAT = "dpm4d_torch.predictions"
VERSION = 1

#: The item keys that identify a frame (kept in a record's ``id`` where an item has them).
ID_KEYS = ("subject", "video", "frame", "activity", "dataset", "image", "person", "annotation", "rgb_file", "depth_file")

#: The joints of each limb (base, middle, end) by CAD-60 name, in ``kinematics.body.LIMBS`` order.
LIMB_JOINTS = {
    "left_arm": ("LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_HAND"),
    "right_arm": ("RIGHT_SHOULDER", "RIGHT_ELBOW", "RIGHT_HAND"),
    "left_leg": ("LEFT_HIP", "LEFT_KNEE", "LEFT_FOOT"),
    "right_leg": ("RIGHT_HIP", "RIGHT_KNEE", "RIGHT_FOOT"),
}

UNITS = {
    "joints_2d": "RGB pixels, 0-based, x right, y down",
    "joints_3d": "millimetres, RGB camera frame, x right, y down, z forward",
    "box": "x1 y1 x2 y2, 0-based inclusive RGB pixels (the union of the detection's part boxes)",
    "score": "the detection score of eq. 2",
}


def _points(t: torch.Tensor | None) -> list | None:
    """``(J, D)`` -> ``[[...] | None] * J`` (a row with a NaN is ``None``)."""
    if t is None:
        return None
    t = t.detach().to(torch.float64)
    ok = torch.isfinite(t).all(-1).tolist()
    return [row if good else None for row, good in zip(t.tolist(), ok)]


def _box(t: torch.Tensor | None) -> list | None:
    if t is None:
        return None
    vals = t.detach().to(torch.float64).tolist()
    return vals if all(math.isfinite(v) for v in vals) else None


def _plain_id(v: Any) -> Any:
    if isinstance(v, torch.Tensor) and v.numel() == 1:
        v = v.item()
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if hasattr(v, "item") and callable(v.item):  # numpy scalars
        return v.item()
    return None


def joint_reasons(
    joints_2d: torch.Tensor,
    joints_3d: torch.Tensor | None,
    names: Sequence[str],
    *,
    detected: bool,
    available: torch.Tensor | None = None,
    limb_reasons: Sequence[str] | None = None,
) -> list[str | None]:
    """Why each joint of one frame's best detection is missing (``None`` where it is given).

    Args:
        joints_2d: ``(J, 2)`` pixels, NaN where missing.
        joints_3d: ``(J, 3)`` mm, NaN where not lifted; ``None`` when the frame was not lifted
            (then only the 2-D joints count).
        names: the ``J`` joint names (CAD-60 names for the limbs to be recognised).
        detected: the frame has a detection at all.
        available: ``(J,)`` bool, the joints the model has a part for
            (``skeleton.joint_available[target]``), or ``None``.
        limb_reasons: the lifter's four reasons (:data:`LIMB_JOINTS` order), or ``None``.

    Returns:
        ``J`` strings or ``None``.
    """
    J = int(joints_2d.shape[0])
    if not detected:
        return ["no detection"] * J
    have2 = torch.isfinite(joints_2d).all(-1).tolist()
    have3 = None if joints_3d is None else torch.isfinite(joints_3d).all(-1).tolist()
    limb_of: dict[int, str] = {}
    if limb_reasons is not None:
        for limb, reason in zip(LIMB_JOINTS, limb_reasons):
            if not str(reason).startswith("ok"):
                for n in LIMB_JOINTS[limb]:
                    if n in names:
                        limb_of[list(names).index(n)] = f"{limb}: {reason}"
    avail = None if available is None else [bool(v) for v in available.tolist()]
    out: list[str | None] = []
    for j in range(J):
        missing2 = not have2[j]
        missing3 = have3 is not None and not have3[j]
        if not (missing2 or missing3):
            out.append(None)
        elif j in limb_of:
            out.append(limb_of[j])
        elif missing2:
            out.append("the model has no part for it" if avail is not None and not avail[j] else "not given by the lifting")
        else:
            out.append("no valid depth around it")
    return out


def frame_records(
    batch: dict,
    poses: Any,
    *,
    names: Sequence[str],
    offset: int = 0,
    available: torch.Tensor | None = None,
) -> list[dict]:
    """The records of one collated batch (``evaluation.run.collate_frames``) and its poses.

    Args:
        batch: the batch dict: ``index`` (positions within the loader's batch) and the items'
            other keys as lists (``subject``, ``video``, ``frame`` ...).
        poses: the batch's :class:`~dpm4d_torch.pipeline.FramePoses`.
        names: the ``J`` joint names.
        offset: the data set index of the loader batch's first item (``index`` is added).
        available: ``(J,)`` bool joints the model has a part for (for the reasons).

    Returns:
        One record dict per frame of the batch (the module docstring's layout).
    """
    B = int(poses.joints_2d.shape[0])
    idx = batch.get("index") or list(range(B))
    lifted = poses.joints_3d is not None
    out = []
    for b in range(B):
        fid = {}
        for k in ID_KEYS:
            vals = batch.get(k)
            if isinstance(vals, (list, tuple)) and len(vals) == B:
                v = _plain_id(vals[b])
                if v is not None:
                    fid[k] = v
            elif isinstance(vals, torch.Tensor) and vals.dim() == 1 and vals.shape[0] == B:
                fid[k] = _plain_id(vals[b])
        cands = poses.candidates[b]
        D = int(cands.shape[0])
        scores = poses.candidate_scores[b].to(torch.float64).tolist()
        boxes = poses.candidate_boxes[b] if poses.candidate_boxes is not None else None
        c3 = poses.candidates_3d[b] if poses.candidates_3d is not None else None
        dets = []
        for k in range(D):
            d = {"score": float(scores[k]), "box": _box(None if boxes is None else boxes[k]),
                 "joints_2d": _points(cands[k])}
            if c3 is not None:
                d["joints_3d"] = _points(c3[k])
            dets.append(d)
        j2 = poses.joints_2d[b]
        j3 = poses.joints_3d[b] if lifted else None
        extra = poses.extras[b] if poses.extras else None
        limb_reasons = extra.get("reasons") if isinstance(extra, dict) else None
        if limb_reasons is not None and len(limb_reasons) != len(LIMB_JOINTS):
            limb_reasons = None
        out.append({
            "index": int(offset + idx[b]),
            "id": fid,
            "score": dets[0]["score"] if D else None,
            "box": dets[0]["box"] if D else None,
            "joints_2d": _points(j2),
            "joints_3d": _points(j3),
            "visible": torch.isfinite(j2).all(-1).tolist(),
            "reasons": joint_reasons(j2, j3, names, detected=D > 0, available=available, limb_reasons=limb_reasons),
            "limbs": None if limb_reasons is None else dict(zip(LIMB_JOINTS, [str(r) for r in limb_reasons])),
            "detections": dets,
        })
    return out


def make_header(names: Sequence[str], *, model: dict, config: Any = None, seconds: float | None = None,
                seconds_total: float | None = None, frames: int | None = None) -> dict:
    """The first line of a predictions file (see the module docstring)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "joints": list(names),
        "limbs": {k: list(v) for k, v in LIMB_JOINTS.items()},
        "units": dict(UNITS),
        "model": model,
        "config": config,
        "seconds": seconds,
        "seconds_total": seconds_total,
        "frames": frames,
    }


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


def dumps_line(data: Any) -> str:
    """One line of strict JSON (``allow_nan=False``; non-finite floats written as ``null``)."""
    return json.dumps(_json_safe(data), allow_nan=False, separators=(",", ":"))


def predictions_text(header: dict, records: Iterable[dict]) -> str:
    """The whole file: the header line, then one line per record."""
    return "".join(dumps_line(x) + "\n" for x in [header, *records])


def write_predictions(path: str | os.PathLike, header: dict, records: Iterable[dict], *, overwrite: bool = True) -> Path:
    """Write a predictions file atomically (``dpm4d_torch.io``: temp file + rename, the
    umask's mode).

    Args:
        overwrite: ``False`` never replaces an existing file: the finished file is linked to
            ``path``, which fails if something is there (``FileExistsError``), so a file
            that appears while writing is not clobbered either.
    """
    path = Path(path)
    text = predictions_text(header, records)
    if overwrite:
        return atomic_write_text(path, text)
    return write_new_file(path, text.encode("utf-8"))


def write_new_file(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path``, which must not exist, atomically: written in full to a
    temp file beside it (``dpm4d_torch.io.atomic_write_bytes``, the umask's mode), then
    hard-linked to ``path`` (``FileExistsError`` if something is there by then) and unlinked."""
    import tempfile

    path = Path(path)
    fd, stage = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".new", dir=path.parent)
    os.close(fd)
    try:
        atomic_write_bytes(stage, data)
        os.link(stage, path)
    finally:
        if os.path.exists(stage):
            os.unlink(stage)
    return path


class _NonStandard(Exception):
    pass


def _refuse_constant(name: str) -> Any:
    raise _NonStandard(name)


def read_predictions(path: str | os.PathLike) -> tuple[dict, list[dict]]:
    """``(header, records)`` of a predictions file; each record also gets ``_line``, its
    1-based line number (for error messages).

    Raises:
        ValueError: no such file, a line that is not JSON, a header of another format, or a
            record without the fields the metrics need (the file and 1-based line named).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such predictions file")
    header = None
    records = []
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                obj = json.loads(line, parse_constant=_refuse_constant)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: line {n}: not JSON ({e.msg})") from None
            except _NonStandard as e:
                raise ValueError(f"{path}: line {n}: not strict JSON ({e.args[0]} where a number or null belongs)") from None
            if not isinstance(obj, dict):
                raise ValueError(f"{path}: line {n}: expected a JSON object")
            if header is None:
                if obj.get("format") != FORMAT:
                    raise ValueError(f"{path}: line {n}: expected a header with format {FORMAT!r}, got {obj.get('format')!r}")
                if obj.get("version") != VERSION:
                    raise ValueError(f"{path}: line {n}: version {obj.get('version')!r}, this reader knows {VERSION}")
                header = obj
                continue
            for key in ("index", "joints_2d", "detections"):
                if key not in obj:
                    raise ValueError(f"{path}: line {n}: a frame record without {key!r}")
            obj["_line"] = n
            records.append(obj)
    if header is None:
        raise ValueError(f"{path}: empty (no header line)")
    return header, records
