"""Atomic file writes and safe config reads, shared by every domain.

Every output of the package (checkpoints, ``.mat`` models, PNGs, JSON, reports, datasets) is
written to a temp file in the destination folder and moved into place with ``os.replace``,
so a reader sees the old file or the new one, never a half-written one. ``mkstemp`` and
``mkdtemp`` create their files 0600 and folders 0700 whatever the umask; every file and
folder made here is given the mode an ordinary ``open`` / ``mkdir`` would have (0666 / 0777
less the process umask). JSON is written strictly: a missing number (NaN, infinity) is
``null``, never the non-standard ``NaN`` / ``Infinity``. YAML is read with
``yaml.safe_load`` only (plain data, no code). :func:`output_lock` keeps two runs out of one
output folder.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any, Iterator

from dpm4d_torch._validation import ConfigError

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_write_png",
    "atomic_replace_dir",
    "make_temp_dir",
    "json_safe",
    "dumps_json",
    "file_mode",
    "dir_mode",
    "output_lock",
    "OutputLocked",
    "load_yaml",
]

_UMASK: int | None = None
_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask, read once: from ``/proc/self/status`` where the kernel gives it (no
    change to the process state), else by the ``os.umask`` round trip under a lock."""
    global _UMASK
    if _UMASK is None:
        with _UMASK_LOCK:
            if _UMASK is None:
                value = None
                try:
                    with open("/proc/self/status", encoding="ascii") as fh:
                        for line in fh:
                            if line.startswith("Umask:"):
                                value = int(line.split()[1], 8)
                                break
                except (OSError, ValueError):
                    value = None
                if value is None:
                    value = os.umask(0o022)
                    os.umask(value)
                _UMASK = value
    return _UMASK


def file_mode() -> int:
    """The mode of a new file: ``0o666 & ~umask``."""
    return 0o666 & ~_umask()


def dir_mode() -> int:
    """The mode of a new folder: ``0o777 & ~umask``."""
    return 0o777 & ~_umask()


def make_temp_dir(prefix: str, dir: str | os.PathLike) -> Path:
    """``tempfile.mkdtemp`` in ``dir``, given the mode of an ordinary new folder (not 0700),
    so that a staged folder renamed into place keeps the umask."""
    path = Path(tempfile.mkdtemp(prefix=prefix, dir=dir))
    os.chmod(path, dir_mode())
    return path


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
    try:
        os.fchmod(fd, file_mode())  # mkstemp's 0600 would survive the rename
    finally:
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


def json_safe(x: Any) -> Any:
    """``x`` as plain JSON data: non-finite floats become ``None``; tensors, numpy arrays and
    scalars become lists / numbers; paths strings; tuples lists; dict keys strings."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    if hasattr(x, "tolist") and callable(x.tolist):  # torch tensors, numpy arrays and scalars
        return json_safe(x.tolist())
    return x


def dumps_json(data: Any, **dump_kwargs: Any) -> str:
    """``json.dumps`` of :func:`json_safe` ``(data)`` with ``allow_nan=False``: a missing
    number is ``null``, and anything that still is not JSON raises instead of being written."""
    dump_kwargs["allow_nan"] = False
    return json.dumps(json_safe(data), **dump_kwargs)


def atomic_write_json(path: str | os.PathLike, data: Any, **dump_kwargs: Any) -> Path:
    """Write ``data`` as JSON (``indent=2`` unless given) plus a newline, atomically
    (:func:`dumps_json`: NaN / infinity written as ``null``)."""
    dump_kwargs.setdefault("indent", 2)
    return atomic_write_text(path, dumps_json(data, **dump_kwargs) + "\n")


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
        aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))  # a free name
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


class OutputLocked(ConfigError):
    """Another live process holds the output folder's lock file."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    except OSError:
        return False
    return True


def _holder(lock: Path) -> str:
    try:
        text = lock.read_text(encoding="ascii", errors="replace").split()
    except OSError:
        return "another process"
    return f"process {text[0]}" if text and text[0].isdigit() else "another process"


@contextlib.contextmanager
def output_lock(folder: str | os.PathLike, name: str = ".lock", what: str = "a run") -> Iterator[Path]:
    """Hold ``folder/name`` while the block runs, so that two runs never share one folder.

    The lock file holds the holder's pid and an exclusive ``flock``; the kernel drops the
    ``flock`` when its process dies, so the lock file of a killed run (a dead pid) is simply
    taken over. Where ``flock`` is not available the pid alone decides (a live pid holds it).
    The file is removed on exit.

    Raises:
        OutputLocked: the lock is held by a live process (the message names the file, the pid).
    """
    folder = Path(folder)
    lock = folder / name
    try:
        import fcntl
    except ImportError:  # pragma: no cover  (not POSIX)
        fcntl = None
    busy = lambda: OutputLocked(  # noqa: E731
        f"{folder}: in use by {what} of {_holder(lock)} (lock file {lock}); wait for it to end, or choose another "
        "output folder")
    for _ in range(16):
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, file_mode())
        try:
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise busy() from None
                # the holder removes the file before it lets go: ours must still be the one in place
                try:
                    same = os.fstat(fd).st_ino == os.stat(lock).st_ino
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            else:  # pragma: no cover
                text = os.read(fd, 64).decode("ascii", "replace").split()
                if text and text[0].isdigit() and int(text[0]) != os.getpid() and _pid_alive(int(text[0])):
                    raise busy()
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        except BaseException:
            os.close(fd)
            raise
        break
    else:
        raise busy()
    try:
        yield lock
    finally:
        try:
            lock.unlink()
        except OSError:
            pass
        os.close(fd)


def load_yaml(path: str | os.PathLike) -> Any:
    """``yaml.safe_load`` of an existing file; ``ValueError`` naming the file if it is not YAML."""
    import yaml

    p = Path(path)
    try:
        return yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ValueError(f"{p}: not valid YAML: {e}") from None
