"""Command line: 2-D and 3-D poses of the people in RGB-D frames (Algorithm 1), as JSON lines.

    python -m dpm4d_torch.predict MODEL (--cad60 ROOT [--subjects K ...] | --pairs LIST.txt
        | --images IMAGE ...) --out FILE.jsonl [--skeletons DIR] [--camera camera.json]
        [--depth-scale S] [--thresh T] [--no-segmentation] [--batch-size N] [--dtype float32|float64]
        [--device cpu|cuda|cuda:N|auto]

MODEL is a ``model.pt`` of ``train.py`` or a published pose-release ``.mat``
(:func:`dpm4d_torch.model.loading.load_estimator`). The frames:

- ``--cad60 ROOT``: a folder in CAD-60's layout (``shared/refdata/cad60/FORMAT.md``, read by
  :class:`dpm4d_torch.data.cad60.CAD60Dataset`; its ``camera.json`` if present), subjects
  ``--subjects`` (default every ``dataK`` there), frames in video order (the lifting smooths
  each video's elbow/knee choices over time);
- ``--pairs LIST.txt``: one frame per line, ``RGB DEPTH`` (separated by whitespace or a
  comma; relative paths from the list's folder; ``#`` comments and blank lines skipped):
  an 8-bit RGB image and its registered depth image, 16-bit millimetres (8-bit: CAD-60's
  ``mm = value * 20000 / 255``; ``--depth-scale`` mm per stored unit overrides both), seen
  by ``--camera`` (a ``geometry.camera.save_rig`` JSON; default CAD-60's Kinect, 320 x 240);
- ``--images IMAGE ...``: RGB images alone (RGB models only): 2-D joints, no 3-D.

Per frame: MSER on the depth (``configs/segmentation/mser.yaml``; ``--no-segmentation``
skips it), the detector (eqs. 2-4), the 15 CAD-60 joints through the model's skeleton,
3-D through the depth and, for a model without elbows/knees, the DH inverse kinematics
(``configs/body/``) — as ``eval.py`` does. ``--out`` gets the records of eval.py's
``predictions.jsonl`` (:mod:`dpm4d_torch.evaluation.predictions`: pixels 0-based x right y
down, millimetres in the RGB camera frame, ``null`` for what is missing, with the reason).
``--skeletons DIR`` also writes the 3-D joints as CAD-60 skeleton files
(``DIR/dataK/<video>.txt`` and ``activityLabel.txt``, in the depth camera's frame, y up as
in the files; a missing joint has confidence 0; ``DIR/camera.json`` the rig), which the
CAD-60 reader reads back; ``--pairs`` frames are one video, ``data1/0000000001``, frame
``n`` the ``n``-th pair.

Every input is checked before the model runs; ``--out`` and ``--skeletons`` must not exist
(``--skeletons`` may be an empty folder): nothing is overwritten. Files are written whole,
at the end (temp file, then linked / renamed into place).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from dpm4d_torch.allocator import retain_freed_memory
from dpm4d_torch.data.cad60 import (
    _FLIP_Y,
    CAD60Dataset,
    DEPTH_8BIT_MM_PER_UNIT,
    format_skeleton_line,
    NUM_JOINTS,
)
from dpm4d_torch.evaluation.predictions import frame_records, make_header, predictions_text, write_new_file
from dpm4d_torch.evaluation.run import (
    _sequence_keys,
    build_lifter,
    build_segmenter,
    collate_frames,
    depth_lifter,
)
from dpm4d_torch.geometry.camera import cad60_rig, load_rig, save_rig
from dpm4d_torch.geometry.rigid import invert_transform, transform_points
from dpm4d_torch.inference.occluded_parts import OCCLUDED_MARGIN
from dpm4d_torch.io import atomic_write_text
from dpm4d_torch.model.loading import load_estimator
from dpm4d_torch.model.skeleton import load_joint_set
from dpm4d_torch.paths import config_dir
from dpm4d_torch.pipeline import PosePipeline
from dpm4d_torch._validation import resolve_device

__all__ = ["main", "build_parser", "read_pairs", "PairFrames", "ImageFrames", "predict_frames", "skeleton_files",
           "write_skeleton_dir"]

logger = logging.getLogger(__name__)

_SEP = re.compile(r"\s*,\s*|\s+")


# --------------------------------------------------------------------------------------
# frame sources


def read_pairs(list_file: str | os.PathLike) -> list[tuple[Path, Path, int]]:
    """The ``(rgb, depth, line)`` of a pairs list (see the module docstring); every file checked.

    Raises:
        ValueError: no such list, a line without exactly two paths, a missing file (the list
            and its 1-based line named), or no pair at all.
    """
    p = Path(list_file)
    if not p.is_file():
        raise ValueError(f"--pairs: no such file: {p}")
    out = []
    for n, raw in enumerate(p.read_text().splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f for f in _SEP.split(line) if f]
        if len(fields) != 2:
            raise ValueError(f"{p}: line {n}: expected 'RGB DEPTH' (two paths), got {raw!r}")
        files = []
        for kind, f in zip(("RGB", "depth"), fields):
            q = Path(f).expanduser()
            q = q if q.is_absolute() else p.parent / q
            if not q.is_file():
                raise ValueError(f"{p}: line {n}: no such {kind} image: {q}")
            files.append(q)
        out.append((files[0], files[1], n))
    if not out:
        raise ValueError(f"--pairs: {p} lists no frame")
    return out


def _read_rgb(path: Path, where: str) -> np.ndarray:
    import cv2

    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"{where}: {path} is not a readable image")
    return np.ascontiguousarray(im[:, :, ::-1])


def _read_depth(path: Path, where: str, scale: float | None) -> np.ndarray:
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise ValueError(f"{where}: {path} is not a readable image")
    if d.ndim != 2:
        raise ValueError(f"{where}: {path} has {d.shape[2]} channels; expected a single-channel depth image (mm)")
    if d.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"{where}: {path} is {d.dtype}; expected 8- or 16-bit depth")
    if scale is None:
        scale = 1.0 if d.dtype == np.uint16 else DEPTH_8BIT_MM_PER_UNIT
    return d.astype(np.float32) * np.float32(scale)


class PairFrames(torch.utils.data.Dataset):
    """Items of a pairs list: ``rgb (3, H, W)`` uint8, ``depth (1, Hd, Wd)`` float32 mm,
    ``rgb_file`` / ``depth_file`` (str), ``line`` (the list's 1-based line).

    Args:
        pairs: :func:`read_pairs` output.
        camera: the rig (its RGB and depth image sizes are checked per frame).
        depth_scale: mm per stored depth unit (``None``: 1 for 16-bit, 20000/255 for 8-bit).
    """

    def __init__(self, pairs: Sequence[tuple[Path, Path, int]], camera: Any, depth_scale: float | None = None,
                 list_file: str = "--pairs") -> None:
        self.pairs = list(pairs)
        self.camera = camera
        self.depth_scale = depth_scale
        self.list_file = list_file

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> dict:
        rgb_p, dep_p, line = self.pairs[i]
        where = f"{self.list_file}: line {line}"
        rgb = _read_rgb(rgb_p, where)
        depth = _read_depth(dep_p, where, self.depth_scale)
        rc, dc = self.camera.rgb, self.camera.depth
        if rgb.shape[:2] != (rc.height, rc.width):
            raise ValueError(f"{where}: {rgb_p} is {rgb.shape[1]}x{rgb.shape[0]}, the camera's RGB image "
                             f"{rc.width}x{rc.height} (give --camera for another rig)")
        if depth.shape != (dc.height, dc.width):
            raise ValueError(f"{where}: {dep_p} is {depth.shape[1]}x{depth.shape[0]}, the camera's depth image "
                             f"{dc.width}x{dc.height} (give --camera for another rig)")
        return {"rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
                "depth": torch.from_numpy(depth)[None], "rgb_file": str(rgb_p), "depth_file": str(dep_p), "line": line}


class ImageFrames(torch.utils.data.Dataset):
    """Items of RGB images alone: ``rgb (3, H, W)`` uint8 and ``rgb_file``."""

    has_depth = False

    def __init__(self, paths: Sequence[str | os.PathLike]) -> None:
        self.paths = [Path(p) for p in paths]
        for p in self.paths:
            if not p.is_file():
                raise ValueError(f"--images: no such file: {p}")

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> dict:
        rgb = _read_rgb(self.paths[i], "--images")
        return {"rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))), "rgb_file": str(self.paths[i])}


# --------------------------------------------------------------------------------------
# Algorithm 1 over the frames


def predict_frames(
    estimator: Any,
    skeleton: Any,
    frames: Any,
    *,
    rig: Any = None,
    segmenter: Any = None,
    lifter: Any = None,
    thresh: float | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    batch_size: int = 4,
    lift_candidates: int = 1,
    sequences: bool = False,
    progress: bool = False,
) -> tuple[list[dict], float]:
    """Algorithm 1 (lines 8-12, :class:`~dpm4d_torch.pipeline.PosePipeline`) on
    every frame, in order; the predictions records of each.

    Args:
        estimator, skeleton: the model (:func:`dpm4d_torch.model.loading.load_estimator`).
        frames: a data set of items with ``rgb (3, H, W)`` uint8 and, for RGB-D, ``depth
            (1, Hd, Wd)`` mm; their ``subject`` / ``video`` / ``frame`` / ``activity`` /
            ``rgb_file`` / ``depth_file`` entries become the records' ``id``.
        rig: the camera rig (registration and lifting), ``None`` for RGB only.
        segmenter, lifter: line 8 and lines 11-12 (``None``: skipped).
        thresh: detection threshold (``None``: the model's).
        dtype: what the images are given to the model in.
        device: where the frames are given to the model (``None``: the CPU, where the frames
            are read); the estimator must be there already.
        batch_size: frames per detect() call (equal-size frames are batched).
        lift_candidates: detections per frame lifted to 3-D.
        sequences: pass ``(subject, video)`` keys to the lifter (temporal smoothing; the
            frames must come in video order).
        progress: a tqdm bar.

    Returns:
        ``(records, seconds)``: one record per frame in ``frames`` order
        (:func:`dpm4d_torch.evaluation.predictions.frame_records`), and the seconds spent in
        Algorithm 1.
    """
    from tqdm import tqdm

    names = list(load_joint_set("cad60").names)
    available = skeleton.joint_available.get("cad60") if hasattr(skeleton, "joint_available") else None
    pipeline = PosePipeline(estimator, skeleton, target="cad60", rig=rig, segmenter=segmenter, lifter=lifter,
                            thresh=thresh, lift_candidates=lift_candidates)
    loader = torch.utils.data.DataLoader(frames, batch_size=max(1, int(batch_size)), shuffle=False, num_workers=0,
                                         collate_fn=collate_frames)
    records: list[dict] = []
    seconds = 0.0
    offset = 0
    with tqdm(total=len(frames), unit="frame", desc="predict", disable=not progress) as bar:
        for group in loader:
            for batch in group:
                rgb = batch["rgb"].to(device=device, dtype=dtype)
                depth = batch["depth"].to(device=device, dtype=dtype) if batch.get("depth") is not None else None
                seq = _sequence_keys(batch, rgb.shape[0]) if sequences else None
                t0 = time.perf_counter()
                poses = pipeline(rgb, depth, sequence=seq)
                if device is not None:
                    _synchronize(rgb.device)  # the seconds include the device's queued work
                    poses = poses.to("cpu")
                seconds += time.perf_counter() - t0
                records.extend(frame_records(batch, poses, names=names, offset=offset, available=available))
                bar.update(rgb.shape[0])
            offset += sum(len(b["index"]) for b in group)
    records.sort(key=lambda r: r["index"])  # frames of other sizes were batched apart
    return records, seconds


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


# --------------------------------------------------------------------------------------
# CAD-60 skeleton files


def skeleton_files(records: Sequence[dict], rig: Any) -> dict[str, str]:
    """The CAD-60 skeleton and label files of the records' 3-D joints: ``{relative path: text}``.

    Joints go from the RGB camera's frame (the records') to the depth camera's (CAD-60's
    skeletons) through ``rig``, then to the file frame (y up,
    :func:`dpm4d_torch.data.cad60.format_skeleton_line`); a joint without 3-D is written as
    0, 0, 0 with confidence 0; orientations identity with confidence 0. Records without an
    ``id`` subject / video / frame (``--pairs``) are frame ``index + 1`` of video
    ``data1/0000000001``.

    Raises:
        ValueError: a record without 3-D joints (the frames had no depth).
    """
    depth_from_rgb = invert_transform(rig.transform(torch.float64)) if rig is not None else None
    videos: dict[tuple[int, str], dict] = {}
    for r in records:
        if r.get("joints_3d") is None:
            raise ValueError("--skeletons: the frames have no 3-D joints (no depth)")
        fid = r.get("id") or {}
        subject = int(fid.get("subject", 1))
        video = str(fid.get("video", "0000000001"))
        frame = int(fid.get("frame", r["index"] + 1))
        activity = str(fid.get("activity", "unknown"))
        j3 = torch.tensor([p if p is not None else [math.nan] * 3 for p in r["joints_3d"]], dtype=torch.float64)
        if j3.shape != (NUM_JOINTS, 3):
            raise ValueError(f"--skeletons: frame {r['index']}: {tuple(j3.shape)} joints, CAD-60 has {NUM_JOINTS}")
        ok = torch.isfinite(j3).all(-1)
        j3 = torch.where(ok[:, None], j3, torch.zeros_like(j3))
        if depth_from_rgb is not None:
            j3 = torch.where(ok[:, None], transform_points(depth_from_rgb, j3), j3)
        pos = j3.numpy() * _FLIP_Y
        line = format_skeleton_line(frame, pos, ok.numpy().astype(np.float64), np.broadcast_to(np.eye(3), (11, 3, 3)),
                                    np.zeros(11))
        v = videos.setdefault((subject, video), {"activity": activity, "lines": {}})
        if frame in v["lines"]:
            raise ValueError(f"--skeletons: frame {frame} of video {video} twice")
        v["lines"][frame] = line
    files: dict[str, str] = {}
    labels: dict[int, list[str]] = {}
    for (s, vid), info in videos.items():
        lines = [info["lines"][f] for f in sorted(info["lines"])]
        files[f"data{s}/{vid}.txt"] = "\n".join(lines + ["END"]) + "\n"
        labels.setdefault(s, []).append(f"{vid},{info['activity']},\n")
    for s, rows in labels.items():
        files[f"data{s}/activityLabel.txt"] = "".join(rows) + "END\n"
    return files


def _check_new_dir(path: Path, argument: str) -> None:
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise ValueError(f"{argument}: {path} exists and is not an empty folder; not writing into it")
    if not path.parent.is_dir():
        raise ValueError(f"{argument}: folder {path.parent} does not exist")


def write_skeleton_dir(path: str | os.PathLike, files: dict[str, str], rig: Any = None) -> Path:
    """Write ``files`` (and ``camera.json``, the rig) into a new folder ``path``, atomically:
    staged beside it, then renamed into place (an existing *empty* folder is replaced; one
    that is not empty by then makes the rename fail, nothing is lost)."""
    import shutil
    import tempfile

    path = Path(path)
    _check_new_dir(path, "--skeletons")
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        os.chmod(stage, 0o777 & ~_umask())
        for rel, text in files.items():
            atomic_write_text(stage / rel, text)
        if rig is not None:
            save_rig(stage / "camera.json", rig)
        os.rename(stage, path)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return path


def _umask() -> int:
    """The process umask (for the staged folder's mode; ``mkdtemp`` makes it 0700)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


# --------------------------------------------------------------------------------------
# the command line


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m dpm4d_torch.predict",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Estimate the 15 CAD-60 joints (2-D pixels, 3-D mm) of the person in each RGB-D frame with a\n"
                    "trained model (Algorithm 1: MSER, the parts detector, depth lifting, DH inverse kinematics).\n"
                    "Writes one JSON record per frame (the layout of eval.py's predictions.jsonl) and, with\n"
                    "--skeletons, CAD-60 skeleton files. Frames: --cad60 ROOT, --pairs LIST or --images.",
        epilog="examples:\n"
               "  python -m dpm4d_torch.predict outputs/train/model.pt --cad60 data/synthetic --subjects 4 "
               "--out poses.jsonl --skeletons poses_skeletons\n"
               "  python -m dpm4d_torch.predict model.pt --pairs frames.txt --camera camera.json --out poses.jsonl\n"
               "  python -m dpm4d_torch.predict PARSE_model.mat --images a.jpg b.jpg --out poses.jsonl",
    )
    ap.add_argument("model", help="model.pt of train.py or a pose-release .mat")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--cad60", metavar="ROOT", help="a folder in CAD-60's layout (dataK/...)")
    src.add_argument("--pairs", metavar="LIST", help="a text file: 'RGB DEPTH' image paths per line")
    src.add_argument("--images", metavar="IMAGE", nargs="+", help="RGB images (RGB models; 2-D only)")
    ap.add_argument("--subjects", type=int, nargs="+", default=None, help="with --cad60: the K of dataK (default all)")
    ap.add_argument("--out", required=True, help="output JSON lines (must not exist)")
    ap.add_argument("--skeletons", metavar="DIR", default=None, help="also write CAD-60 skeleton files into DIR (new)")
    ap.add_argument("--camera", default=None, help="with --pairs: the rig JSON (geometry.camera.save_rig); default CAD-60's")
    ap.add_argument("--depth-scale", type=float, default=None,
                    help="mm per stored depth unit (default: 1 for 16-bit, 20000/255 for 8-bit)")
    ap.add_argument("--thresh", type=float, default=None, help="detection threshold (default: the model's)")
    ap.add_argument("--no-segmentation", action="store_true", help="skip MSER on the depth")
    ap.add_argument("--parts-on-depth", type=float, default=None, metavar="F",
                    help="RGB-D models: place the hands only where a depth reading lies within F x their box side "
                         "of their box centre, or beyond the image (default: eval.parts_on_depth of configs/eval.yaml; 0: off)")
    ap.add_argument("--occluded-floor", type=float, default=None, metavar="Q",
                    help="hidden feet score >= quantile Q (default: eval.yaml)")
    ap.add_argument("--lift-candidates", type=int, default=1, help="detections per frame lifted to 3-D (default 1)")
    ap.add_argument("--batch-size", type=int, default=4, help="frames per detector call (default 4)")
    ap.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    ap.add_argument("--device", default="cpu",
                    help="where the model runs: cpu (default), cuda, cuda:N, or auto (cuda when there is one); "
                         "CUDA runs the tensor code (the C kernels are CPU only), MSER stays on the CPU")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def _cad60_subjects(root: Path) -> list[int]:
    ks = sorted(int(m.group(2)) for p in root.iterdir() if p.is_dir() and (m := re.fullmatch(r"(data|Person)(\d+)", p.name)))
    if not ks:
        raise ValueError(f"--cad60: {root} has no dataK folder (FORMAT.md layout)")
    return ks


def _check_args(args: argparse.Namespace) -> torch.device:
    """Everything the arguments alone decide, before any file is read; returns ``--device``'s device."""
    device = resolve_device(getattr(args, "device", "cpu"), "--device")
    out = Path(args.out)
    if out.exists():
        raise ValueError(f"--out: {out} exists; not overwriting it")
    if not out.parent.is_dir():
        raise ValueError(f"--out: folder {out.parent} does not exist")
    if args.skeletons is not None:
        _check_new_dir(Path(args.skeletons), "--skeletons")
        if args.images:
            raise ValueError("--skeletons: --images gives no depth, so no 3-D joints to write")
        if Path(args.skeletons).resolve() == out.resolve():
            raise ValueError("--skeletons: the same path as --out")
    if args.subjects is not None and args.cad60 is None:
        raise ValueError("--subjects: only with --cad60")
    if args.camera is not None and args.pairs is None:
        raise ValueError("--camera: only with --pairs (--cad60 reads ROOT/camera.json)")
    if args.depth_scale is not None and not (math.isfinite(args.depth_scale) and args.depth_scale > 0):
        raise ValueError(f"--depth-scale: expected a positive number of mm per unit, got {args.depth_scale}")
    if args.thresh is not None and not math.isfinite(args.thresh):
        raise ValueError(f"--thresh: expected a finite number, got {args.thresh}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size: expected at least 1, got {args.batch_size}")
    if args.lift_candidates < 1:
        raise ValueError(f"--lift-candidates: expected at least 1, got {args.lift_candidates}")
    pod = getattr(args, "parts_on_depth", None)
    if pod is not None and not (math.isfinite(pod) and 0 <= pod <= 4):
        raise ValueError(f"--parts-on-depth: expected a fraction of the part box side in [0, 4] (0: off), got {pod}")
    occ = getattr(args, "occluded_floor", None)
    if occ is not None and not (math.isfinite(occ) and 0 <= occ <= 1):
        raise ValueError(f"--occluded-floor: expected a quantile in [0, 1] (0: off), got {occ}")
    return device


def _frames(args: argparse.Namespace) -> tuple[Any, Any, bool]:
    """``(frames, rig, sequences)`` of the chosen source, every file checked."""
    if args.cad60 is not None:
        root = Path(args.cad60)
        if not root.is_dir():
            raise ValueError(f"--cad60: no such folder: {root}")
        subjects = args.subjects or _cad60_subjects(root)
        ds = CAD60Dataset(root, subjects=subjects, depth_scale=args.depth_scale)
        if len(ds) == 0:
            raise ValueError(f"--cad60: {root} has no frame for subjects {subjects}")
        return ds, ds.camera, True
    if args.pairs is not None:
        rig = load_rig(args.camera) if args.camera else cad60_rig()
        return PairFrames(read_pairs(args.pairs), rig, args.depth_scale, list_file=str(args.pairs)), rig, False
    return ImageFrames(args.images), None, False


def run(args: argparse.Namespace) -> tuple[dict, list[dict]]:
    """Check, predict, write; returns ``(header, records)``."""
    import yaml

    device = _check_args(args)
    frames, rig, sequences = _frames(args)
    with_depth = rig is not None
    if args.dtype not in ("float32", "float64"):
        raise ValueError(f"--dtype: float32 or float64, got {args.dtype!r}")
    dtype = getattr(torch, args.dtype)
    est, skeleton, info = load_estimator(args.model, argument="MODEL")
    uses_depth = bool(getattr(est, "uses_depth", False))
    if uses_depth and not with_depth:
        raise ValueError("--images: this model uses depth (RGB-D); give --cad60 or --pairs")
    min_side = 5 * int(est.mixture.sbin)
    if rig is not None and min(rig.rgb.width, rig.rgb.height) < min_side:
        raise ValueError(f"the frames are {rig.rgb.width} x {rig.rgb.height}; the model needs at least {min_side} "
                         "pixels on the short side")
    est = est.to(device=device, dtype=dtype).eval()
    seg_cfg = yaml.safe_load((config_dir() / "segmentation" / "mser.yaml").read_text())
    seg_cfg["test"] = with_depth and not args.no_segmentation
    eval_defaults = yaml.safe_load((config_dir() / "eval.yaml").read_text())
    cfg = {"segmentation": seg_cfg, "kinematics": eval_defaults.get("kinematics") or {}}
    segmenter = build_segmenter(cfg, rig) if with_depth else None
    lifter = build_lifter(cfg, skeleton) if with_depth else None
    if uses_depth and with_depth:  # as eval.py: the hands on the depth
        ev = eval_defaults.get("eval") or {}
        pod = getattr(args, "parts_on_depth", None)
        est.set_parts_on_depth(float(ev.get("parts_on_depth") or 0.0) if pod is None else pod,
                               ev.get("parts_on_depth_joints") or None)
        occ = getattr(args, "occluded_floor", None)
        est.set_occluded(float(ev.get("occluded_floor") or 0.0) if occ is None else occ,
                         ev.get("occluded_joints") or None, float(ev.get("occluded_margin", OCCLUDED_MARGIN)))
    logger.info("predicting %d frames with %s (%s, skeleton %s)", len(frames), info["checkpoint"], info["kind"],
                skeleton.name)
    t0 = time.perf_counter()
    records, seconds = predict_frames(est, skeleton, frames, rig=rig, segmenter=segmenter, lifter=lifter,
                                      thresh=args.thresh, dtype=dtype, device=device, batch_size=args.batch_size,
                                      lift_candidates=args.lift_candidates, sequences=sequences,
                                      progress=not args.quiet and len(frames) > 1)
    files = getattr(frames, "frame_files", None)
    if callable(files):
        for r in records:
            r["id"].update(files(r["index"]))
    settings = {"source": {"cad60": args.cad60, "subjects": args.subjects, "pairs": args.pairs,
                           "images": args.images, "camera": args.camera, "depth_scale": args.depth_scale},
                "thresh": args.thresh, "segmentation": segmenter is not None, "lift_candidates": args.lift_candidates,
                "dtype": args.dtype, "device": str(device), "batch_size": args.batch_size}
    info = dict(info, uses_depth=uses_depth, parts=int(skeleton.num_parts), segmentation_test=segmenter is not None,
                lifting=("none" if lifter is None else "depth" if lifter is depth_lifter
                         else "depth + DH inverse kinematics (elbows, knees)"))
    header = make_header(list(load_joint_set("cad60").names), model=info, config={"predict": settings},
                         seconds=seconds, seconds_total=time.perf_counter() - t0, frames=len(records))
    skel = skeleton_files(records, rig) if args.skeletons is not None else None
    write_new_file(Path(args.out), predictions_text(header, records).encode("utf-8"))
    if skel is not None:
        write_skeleton_dir(args.skeletons, skel, rig)
    return header, records


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dpm4d_torch.predict`` / ``dpm4d-predict``; 0 on success, 2 on bad input."""
    args = build_parser().parse_args(argv)

    retain_freed_memory()  # per-frame buffers stay mapped (dpm4d_torch.allocator)
    try:
        header, records = run(args)
    except (ValueError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    found = sum(r["score"] is not None for r in records)
    print(f"{len(records)} frames, a person detected in {found}: {args.out}"
          + (f"; skeletons in {args.skeletons}" if args.skeletons else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
