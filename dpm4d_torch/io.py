"""Atomic file writes and safe config reads, shared by every domain.

Every output of the package (checkpoints, ``.mat`` models, PNGs, JSON, reports, datasets) is
written to a temp file in the destination folder and moved into place with ``os.replace``,
so a reader sees the old file or the new one, never a half-written one. YAML is read with
``yaml.safe_load`` only (plain data, no code).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_write_png",
    "atomic_replace_dir",
    "load_yaml",
]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temp path beside ``path``; on success it replaces ``path``, on error it is removed.

    For writers that take a file name (``torch.save``, ``scipy.io.savemat``)::

        with atomic_path("model.pt") as tmp:
            torch.save(blob, tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, data: Any, **dump_kwargs: Any) -> Path:
    """Write ``data`` as JSON (``indent=2`` unless given) plus a newline, atomically."""
    dump_kwargs.setdefault("indent", 2)
    return atomic_write_text(path, json.dumps(data, **dump_kwargs) + "\n")


def atomic_write_png(path: str | os.PathLike, img: Any) -> Path:
    """Encode ``img`` (numpy, OpenCV layout: ``(H, W)`` or ``(H, W, 3)`` BGR, uint8/uint16) as PNG."""
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"{path}: PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes())


def atomic_replace_dir(staged: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Put the fully written folder ``staged`` in place of ``target``.

    ``staged`` must be in the same parent folder as ``target``. A missing ``target`` is a
    single ``os.replace``; an existing one is first renamed aside, then removed, so that
    readers see either the old folder or the new one, never a half-written one.
    """
    staged, target = Path(staged), Path(target)
    if target.exists():
        aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
        os.rmdir(aside)
        os.replace(target, aside)
        try:
            os.replace(staged, target)
        except BaseException:
            os.replace(aside, target)
            raise
        shutil.rmtree(aside, ignore_errors=True)
    else:
        os.replace(staged, target)
    return target


def load_yaml(path: str | os.PathLike) -> Any:
    """``yaml.safe_load`` of an existing file; ``ValueError`` naming the file if it is not YAML."""
    import yaml

    p = Path(path)
    try:
        return yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ValueError(f"{p}: not valid YAML: {e}") from None
