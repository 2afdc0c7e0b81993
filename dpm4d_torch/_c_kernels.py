"""Building and loading the package's small C kernels (``inference/native``, ``features/native``,
``kinematics/native``).

Each kernel is one C file (with the headers it includes), compiled once per machine with the
system C compiler (``$CC``, else ``cc``/``gcc``/``clang``) into ``$DPM4D_CACHE`` (default
``$XDG_CACHE_HOME/dpm4d_torch`` or ``~/.cache/dpm4d_torch``) under a name keyed by the
sources, the compiler, the flags and the CPU (``-march=native`` code only runs on a CPU with
the same features), and loaded with ctypes. The build is atomic: a temporary file, then a
rename, so concurrent builders each install a whole library. No ``-ffast-math``:
``-ffp-contract=off`` keeps every operation the tensor code's own (no fused multiply-add).

Each kernel module keeps its own state dict ``{"enabled", "lib", "failed"}``: ``enabled``
``None`` follows ``DPM4D_NATIVE`` (on unless ``0``/``false``/``no``/``off``); a failed build
warns once and sets ``failed``, after which the module's tensor code runs.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Callable, Sequence

FLAGS = ["-O3", "-std=gnu99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno", "-Wno-psabi"]
NATIVE_ARCH = ["-march=native"]


def enabled(state: dict) -> bool:
    """Whether a kernel module with this state tries its kernel (and it has not failed to build)."""
    if state["failed"]:
        return False
    if state["enabled"] is not None:
        return state["enabled"]
    return os.environ.get("DPM4D_NATIVE", "1").strip().lower() not in ("0", "false", "no", "off")


def _cache_dir() -> Path:
    env = os.environ.get("DPM4D_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dpm4d_torch"


def _cpu_tag() -> str:
    # -march=native code is only valid on a CPU with the same features
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if not cc:
        raise RuntimeError("no C compiler found (set CC)")
    return cc


def library_path(stem: str, sources: Sequence[Path]) -> Path:
    """Where the library built from ``sources`` (the C file first, then the headers it
    includes) with this compiler, these flags and this CPU lives."""
    src = b"".join(p.read_bytes() for p in sources)
    key = hashlib.sha256(b"\0".join([src, _compiler().encode(), " ".join(FLAGS + NATIVE_ARCH).encode(),
                                     _cpu_tag().encode(), platform.machine().encode()])).hexdigest()[:16]
    return _cache_dir() / f"{stem}_{key}{'.dll' if sys.platform == 'win32' else '.so'}"


def build(stem: str, sources: Sequence[Path]) -> ctypes.CDLL:
    """The loaded library, compiled from ``sources[0]`` first where the cache lacks it."""
    path = library_path(stem, sources)
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix)
        os.close(fd)
        try:
            for arch in (NATIVE_ARCH, []):  # a compiler without -march=native still gets SSE2 code
                cmd = [_compiler(), *FLAGS, *arch, str(sources[0]), "-o", tmp, "-lm"]
                res = subprocess.run(cmd, capture_output=True, text=True)
                if res.returncode == 0:
                    break
            else:
                raise RuntimeError(f"{' '.join(cmd)} failed: {res.stderr.strip()[:500]}")
            os.replace(tmp, path)  # atomic: concurrent builders each install a whole file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return ctypes.CDLL(str(path))


def load(state: dict, stem: str, sources: Sequence[Path], declare: Callable[[ctypes.CDLL], None],
         what: str) -> ctypes.CDLL | None:
    """The module's library (built and its functions declared on first use), or None after a
    failed build (warned once, naming ``what``)."""
    if state["lib"] is None and not state["failed"]:
        try:
            lib = build(stem, sources)
            declare(lib)
            state["lib"] = lib
        except Exception as e:  # no compiler, read-only cache, ...: the tensor code from now on
            state["failed"] = True
            warnings.warn(f"dpm4d_torch: the C {what} could not be built ({type(e).__name__}: "
                          f"{str(e).splitlines()[0] if str(e) else ''}); using the tensor code "
                          f"(DPM4D_NATIVE=0 skips the attempt)", RuntimeWarning, stacklevel=4)
    return state["lib"]
