"""Building and loading the package's small C kernels (``inference/native``, ``features/native``,
``kinematics/native``).

Each kernel is one C file (with the headers it includes), compiled once per machine with the
system C compiler (``$CC``, else ``cc``/``gcc``/``clang``) into ``$DPM4D_CACHE`` (default
``$XDG_CACHE_HOME/dpm4d_torch`` or ``~/.cache/dpm4d_torch``) under a name keyed by the
sources, the compiler, the flags and the CPU (``-march=native`` code only runs on a CPU with
the same features), and loaded with ctypes. The build is atomic: a temporary file, then a
rename, so concurrent builders each install a whole library. No ``-ffast-math``:
``-ffp-contract=off`` keeps every operation the tensor code's own (no fused multiply-add).

A wheel carries the kernels prebuilt (``setup.py``'s ``build_ext``: the same compiler flags,
portable instruction sets instead of ``-march=native``, one library per x86-64 level, see
:data:`WHEEL_LEVELS`), beside the sources, named by the sources' hash
(``window_dt.x86-64-v3.<hash>.so``); :func:`load` takes the best one the CPU runs, and
compiles at first use only where none matches (an editable install or a clone, a changed
source, another machine). ``DPM4D_NATIVE=compile`` always compiles (the ``-march=native``
build, where a compiler exists). Neither build fuses or reorders float operations, so both
give the tensor code's answers.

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

#: Every kernel: its stem and its sources relative to the package (the C file first, then the
#: headers it includes: all of them key the library).
KERNELS: dict[str, tuple[str, ...]] = {
    "window_dt": ("inference/native/window_dt.c", "inference/native/window_dt_impl.h"),
    "hog_native": ("features/native/hog_native.c",),
    "sphere_cost": ("kinematics/native/sphere_cost.c",),
}

#: The instruction-set levels a wheel ships per machine, best first: ``(level, compiler flags,
#: CPU flags of /proc/cpuinfo it needs)``. Three x86-64 micro-architecture levels (psABI): v4
#: AVX-512, v3 AVX2 (the window kernel takes each level's own vector width),
#: the baseline SSE2 (v2 gained little over it: ``python -m dpm4d_torch.bench kernels``);
#: ``-mtune=generic``, as a wheel runs anywhere. Other machines get one library with the
#: compiler's defaults.
_V3 = ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave", "sse4_1", "sse4_2", "ssse3", "popcnt")
WHEEL_LEVELS: dict[str, list[tuple[str, list[str], tuple[str, ...]]]] = {
    "x86_64": [
        ("x86-64-v4", ["-march=x86-64-v4", "-mtune=generic"],
         _V3 + ("avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl")),
        ("x86-64-v3", ["-march=x86-64-v3", "-mtune=generic"], _V3),
        ("x86-64", ["-march=x86-64", "-mtune=generic"], ()),
    ],
}
WHEEL_LEVELS["AMD64"] = WHEEL_LEVELS["x86_64"]
_GENERIC_LEVEL = [("generic", [], ())]


def sources(stem: str) -> list[Path]:
    """The absolute paths of a kernel's sources (:data:`KERNELS`)."""
    root = Path(__file__).resolve().parent
    return [root / rel for rel in KERNELS[stem]]


def source_key(srcs: Sequence[Path]) -> str:
    """16 hex digits of the sources' SHA-256: names a wheel's library of exactly these sources."""
    return hashlib.sha256(b"\0".join(p.read_bytes() for p in srcs)).hexdigest()[:16]


def wheel_levels(machine: str | None = None) -> list[tuple[str, list[str], tuple[str, ...]]]:
    """:data:`WHEEL_LEVELS` of ``machine`` (default this one), best first."""
    return WHEEL_LEVELS.get(machine or platform.machine(), _GENERIC_LEVEL)


def wheel_library_name(stem: str, level: str, key: str) -> str:
    """The file name of a wheel's prebuilt library (beside its C file)."""
    return f"{stem}.{level}.{key}{'.dll' if sys.platform == 'win32' else '.so'}"


def _cpu_flags() -> set[str]:
    line = _cpu_tag()
    return set(line.split(":", 1)[1].split()) if ":" in line else set()


def cpu_levels() -> list[str]:
    """The levels of :func:`wheel_levels` this CPU runs, best first (on x86-64 without
    ``/proc/cpuinfo``: the baseline alone)."""
    flags = _cpu_flags()
    return [name for name, _, needs in wheel_levels() if all(f in flags for f in needs)]


def prebuilt_libraries(stem: str, srcs: Sequence[Path]) -> list[tuple[str, Path]]:
    """``(level, path)`` of every prebuilt library of exactly these sources beside them that
    this CPU runs, best first."""
    key = source_key(srcs)
    found = [(level, srcs[0].parent / wheel_library_name(stem, level, key)) for level in cpu_levels()]
    return [(level, p) for level, p in found if p.is_file()]


def prebuilt(stem: str, srcs: Sequence[Path]) -> Path | None:
    """The best prebuilt library of exactly these sources that this CPU runs, or None."""
    libs = prebuilt_libraries(stem, srcs)
    return libs[0][1] if libs else None


def _mode() -> str:
    return os.environ.get("DPM4D_NATIVE", "1").strip().lower()


def enabled(state: dict) -> bool:
    """Whether a kernel module with this state tries its kernel (and it has not failed to build)."""
    if state["failed"]:
        return False
    if state["enabled"] is not None:
        return state["enabled"]
    return _mode() not in ("0", "false", "no", "off")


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


def compile_library(source: Path, path: Path, archs: Sequence[Sequence[str]], mode: int,
                    compiler: str | None = None) -> list[str]:
    """Compile ``source`` into the shared library ``path`` (file mode ``mode``) with
    :data:`FLAGS` and the first of ``archs`` (instruction-set flags) the compiler takes;
    atomic (a temporary file, then a rename: concurrent builders each install a whole
    library). Returns the command that worked; raises ``RuntimeError`` with the compiler's
    message where none did."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix)
    os.close(fd)
    try:
        for arch in archs:
            cmd = [compiler or _compiler(), *FLAGS, *arch, str(source), "-o", tmp, "-lm"]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode == 0:
                break
        else:
            raise RuntimeError(f"{' '.join(cmd)} failed: {res.stderr.strip()[:500]}")
        os.chmod(tmp, mode)  # not mkstemp's 0600
        os.replace(tmp, path)
        return cmd
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def build(stem: str, sources: Sequence[Path]) -> ctypes.CDLL:
    """The loaded library: the wheel's prebuilt one for this CPU (:func:`prebuilt`) unless
    ``DPM4D_NATIVE=compile``, else compiled from ``sources[0]`` with ``-march=native`` into
    the cache first where the cache lacks it."""
    if _mode() != "compile":
        p = prebuilt(stem, sources)
        if p is not None:
            try:
                return ctypes.CDLL(str(p))
            except OSError:  # a damaged or foreign file: compile as without a wheel
                pass
    return ctypes.CDLL(str(native_library(stem, sources)))


def native_library(stem: str, sources: Sequence[Path]) -> Path:
    """The ``-march=native`` library in the cache (:func:`library_path`), compiled first where
    the cache lacks it (a compiler without ``-march=native`` still gives SSE2 code)."""
    path = library_path(stem, sources)
    if not path.is_file():
        # deferred: torch (through the package), which setup.py, loading this file by path, must not need
        from dpm4d_torch.io import dir_mode  # 0o777 less the umask, as the linker's own output

        compile_library(sources[0], path, (NATIVE_ARCH, []), dir_mode())
    return path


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
