"""Data sets in CAD-60 layout: generated once, with a manifest, and regenerated only when asked for a different one."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

import cv2
import numpy as np
import torch

from dpm4d_torch.io import atomic_write_json, atomic_write_png, make_temp_dir
from dpm4d_torch.data.synthetic.config import _config, _gen, _threads
from dpm4d_torch.data.synthetic.subjects import make_rig, make_subject
from dpm4d_torch.data.synthetic.videos import _CHUNK, _plan_video, _render_chunk, generate_video
from dpm4d_torch._validation import ConfigError
from dpm4d_torch.data.cad60 import CAD60Writer

logger = logging.getLogger(__package__)  # the generator's messages keep the name dpm4d_torch.data.synthetic


#: Name of the manifest file in a generated root.
MANIFEST = "synthetic.json"
_VERSION = 1


def empty_rooms(count: int, seed: int = 0, config: Mapping | str | os.PathLike | None = None,
                unregistered: bool = False) -> list[dict[str, torch.Tensor]]:
    """``count`` person-free frames, each its own room (negatives for a training set that has
    none, as real CAD-60), in memory: the frames ``generate_dataset`` writes to ``negatives/``.

    Args:
        count: number of rooms (>= 0).
        seed: the rooms' seed; config: as :func:`generate_dataset`.
        unregistered: render with the offset depth camera (:func:`make_rig`).

    Returns:
        ``[{"rgb": (3, H, W) uint8, "depth": (1, H, W) float32 mm (0: no reading)}, ...]``.
    """
    count = _check_count(count, "count", 0)
    cfg = _config(config)
    rig = make_rig(unregistered, cfg)
    act = next(iter(cfg["generator"]["activities"]))
    out = []
    with _threads(1):
        for r in range(count):
            vid = generate_video(make_subject(1, seed, cfg), act, 1, _gen(seed, "negatives", r), rig, cfg, person=False)
            out.append({"rgb": vid.rgb[0], "depth": vid.depth[0].float()})
    return out


def _video_id(subject: int, seed: int, video: int) -> str:
    return f"{subject:02d}{seed % 10000:04d}{video:04d}"


def _check_count(v: object, name: str, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {v!r}")
    return int(v)


def _params(subjects, videos, frames, seed, empty_frames, unregistered, config) -> dict:
    cfg_text = json.dumps(config, sort_keys=True, default=str)
    return {
        "subjects": subjects, "videos": videos, "frames": frames, "seed": seed, "empty_frames": empty_frames,
        "unregistered": bool(unregistered), "version": _VERSION,
        "config_sha256": hashlib.sha256(cfg_text.encode()).hexdigest(),
    }


def generate_dataset(
    out: str | os.PathLike,
    subjects: int = 4,
    videos: int = 2,
    frames: int = 25,
    seed: int = 0,
    empty_frames: int = 0,
    unregistered: bool = False,
    config: Mapping | None = None,
    progress: bool = False,
) -> Path:
    """Write a synthetic dataset in CAD-60 layout into ``out`` (module docstring).

    Deterministic: the same arguments and configs give the same bytes. Subject K's body and
    clothes depend only on ``(seed, K)``, video v's motion and room on ``(seed, K, v)``.

    Args:
        out: output folder (created; existing files with the same names are replaced).
        subjects: number of subjects (``data1`` .. ``dataS``); videos: per subject;
        frames: per video; seed: the dataset seed; empty_frames: negatives (no person).
        unregistered: write an offset depth camera (:func:`make_rig`).
        config: :func:`load_generator_config` output, a YAML path or the name of a file
            under ``configs/data`` (default: ``configs/data/synthetic.yaml``).
        progress: log one line per video (INFO, this module's logger).

    Returns:
        ``Path(out)``.
    """
    subjects = _check_count(subjects, "subjects", 1)
    videos = _check_count(videos, "videos", 1)
    frames = _check_count(frames, "frames", 1)
    empty_frames = _check_count(empty_frames, "empty_frames", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected a non-negative int, got {seed!r}")
    cfg = _config(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _threads(1):
        _generate(out, subjects, videos, frames, seed, empty_frames, unregistered, cfg, progress)
    return out


def _generate(out, subjects, videos, frames, seed, empty_frames, unregistered, cfg, progress) -> None:
    rig = make_rig(unregistered, cfg)
    activities = list(cfg["generator"]["activities"])
    writer = CAD60Writer(out, rig=rig)
    for k in range(1, subjects + 1):
        subj = make_subject(k, seed, cfg)
        order = torch.randperm(len(activities), generator=_gen(seed, "activities", k)).tolist()
        for v in range(videos):
            act = activities[order[v % len(order)]]
            t0 = time.perf_counter()
            plan = _plan_video(subj, act, frames, _gen(seed, "video", k, v), rig, cfg, True)
            vid_id = _video_id(k, seed, v + 1)
            for s in range(0, frames, _CHUNK):
                part = _render_chunk(plan, s, min(frames, s + _CHUNK))
                for i in range(part["rgb"].shape[0]):
                    n = s + i
                    writer.add_frame(
                        k, vid_id, act, n + 1,
                        part["rgb"][i].permute(1, 2, 0).numpy(),
                        part["depth"][i, 0].numpy().astype(np.uint16),
                        plan.joints_3d[n].numpy(),
                        plan.orientations[n].numpy(),
                        np.ones(15),
                        mask=part["mask"][i, 0].numpy(),
                    )
            if progress:
                logger.info("data%d/%s %r: %d frames in %.2f s", k, vid_id, act, frames, time.perf_counter() - t0)
    writer.close()
    if empty_frames:
        neg = out / "negatives"
        for n, room in enumerate(empty_rooms(empty_frames, seed, cfg, unregistered), 1):
            atomic_write_png(neg / f"RGB_{n}.png", cv2.cvtColor(room["rgb"].permute(1, 2, 0).numpy(), cv2.COLOR_RGB2BGR))
            atomic_write_png(neg / f"Depth_{n}.png", room["depth"][0].numpy().astype(np.uint16))


_GENERATOR = "dpm4d_torch.data.synthetic"


def _listing(root: Path) -> dict[str, int]:
    """Every file under ``root`` but the manifest: relative POSIX path -> size in bytes."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() or p.is_symlink() or not p.is_dir():
            rel = p.relative_to(root).as_posix()
            if rel != MANIFEST:
                out[rel] = p.lstat().st_size
    return out


# what the generator writes (manifests written before the file list was recorded)
_LAYOUT = re.compile(r"camera\.json|negatives/(RGB|Depth)_\d+\.png|data\d+/(activityLabel\.txt|\d+\.txt"
                     r"|\d+/(RGB|Depth|Mask)_\d+\.png)")


def _foreign(root: Path, manifest: dict) -> list[str]:
    """The files (and empty folders) under ``root`` that the generator did not write: not in
    the manifest's file list, or of another size; without a list, not in its layout."""
    listed = manifest.get("files")
    have = _listing(root)
    if isinstance(listed, dict):
        extra = [k for k, n in have.items() if listed.get(k) != n]
    else:
        extra = [k for k in have if not _LAYOUT.fullmatch(k)]
    parents = {q.as_posix() for k in have for q in Path(k).parents}
    extra += [p.relative_to(root).as_posix() + "/" for p in sorted(root.rglob("*"))
              if p.is_dir() and not p.is_symlink() and p.relative_to(root).as_posix() not in parents]
    return extra


def _differences(have: Any, want: dict) -> str:
    if not isinstance(have, dict):
        return "its manifest has no parameters"
    keys = sorted(set(have) | set(want))
    return ", ".join(f"{k} {have.get(k)!r} -> {want.get(k)!r}" if k != "config_sha256" else "the generator config"
                     for k in keys if have.get(k) != want.get(k))


def _read_manifest(man: Path) -> dict | None:
    try:
        data = json.loads(man.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def check_dataset_root(root: str | os.PathLike, params: dict) -> bool:
    """Whether ``root`` already holds the dataset of ``params`` (:func:`_params`).

    Returns ``False`` when :func:`ensure_dataset` may (re)generate it: ``root`` absent or
    an empty folder, or a dataset this generator wrote (its manifest says so) with other
    parameters and nothing in the folder but what the generator wrote.

    Raises:
        ConfigError: ``root`` is a file, a folder of someone else's (no manifest of this
            generator), or a generated dataset with other files in it; the message names the
            folder, what differs and the files in the way. Nothing is deleted.
    """
    root = Path(root)
    if not root.exists():
        if root.is_symlink():
            raise ConfigError(f"data.root: {root} is a broken symbolic link")
        return False
    if not root.is_dir():
        raise ConfigError(f"data.root: {root} is not a folder")
    man = root / MANIFEST
    if not man.is_file():
        if any(root.iterdir()):
            raise ConfigError(f"data.root: {root} exists and is not a synthetic dataset (no {MANIFEST}); refusing to "
                              "replace it (choose an empty or new folder for the generated data, or data=cad60 for your own)")
        return False
    manifest = _read_manifest(man)
    if manifest is None or manifest.get("generator") != _GENERATOR:
        raise ConfigError(f"data.root: {root}/{MANIFEST} is not a manifest of {_GENERATOR}; refusing to replace the folder")
    if manifest.get("params") == params:
        return True
    extra = _foreign(root, manifest)
    if extra:
        shown = ", ".join(extra[:5]) + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
        raise ConfigError(
            f"data.root: {root} holds a synthetic dataset of other parameters ({_differences(manifest.get('params'), params)}) "
            f"and files the generator did not write ({shown}); refusing to replace it: move those files away, or "
            "choose another data.root")
    return False


def ensure_dataset(
    root: str | os.PathLike,
    subjects: int = 4,
    videos: int = 2,
    frames: int = 25,
    seed: int = 0,
    empty_frames: int = 0,
    unregistered: bool = False,
    config: Mapping | None = None,
    progress: bool = False,
) -> Path:
    """Generate the dataset at ``root`` unless a complete one with the same parameters is there.

    The parameters (and a hash of the generator, polisphere and body configs) and the list
    of the files written (with their sizes) are stored in ``root/synthetic.json``, written
    last; a root whose manifest matches is returned as is. A generated dataset of other
    parameters is replaced only when nothing but the generator's files is in it
    (:func:`check_dataset_root`; anything else is refused, nothing of the user's is ever
    deleted). The dataset is generated into a temporary sibling folder and renamed into place
    (an old ``root`` is moved aside first and then deleted), so a crash never leaves a
    half-written dataset that looks complete.

    Args: as :func:`generate_dataset`.

    Returns:
        ``Path(root)``.

    Raises:
        ConfigError: as :func:`check_dataset_root`.
    """
    root = Path(root)
    cfg = _config(config)
    params = _params(subjects, videos, frames, seed, empty_frames, unregistered, cfg)
    if check_dataset_root(root, params):
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(f".{root.name}.tmp-", root.parent)
    try:
        generate_dataset(tmp, subjects, videos, frames, seed, empty_frames, unregistered, cfg, progress)
        atomic_write_json(tmp / MANIFEST, {"generator": _GENERATOR, "params": params, "files": _listing(tmp)},
                          sort_keys=True)
        old = None
        if root.exists():
            # checked again just before the move: nothing written into it meanwhile is lost
            if check_dataset_root(root, params):
                shutil.rmtree(tmp, ignore_errors=True)
                return root
            old = Path(tempfile.mkdtemp(prefix=f".{root.name}.old-", dir=root.parent))
            os.replace(root, old / root.name)
        os.replace(tmp, root)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root
