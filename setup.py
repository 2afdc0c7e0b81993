"""The wheel's two build steps beyond ``pyproject.toml`` (which holds all the metadata).

1. ``build_py`` copies the repository's top-level ``configs/`` into the package as
   ``dpm4d_torch/_configs``, which :func:`dpm4d_torch.paths.config_dir` reads in an
   installed package (a clone reads ``configs/`` itself).
2. ``build_ext`` compiles the C kernels (``dpm4d_torch._c_kernels.KERNELS``) into shared
   libraries beside their sources, one per instruction-set level of
   ``_c_kernels.WHEEL_LEVELS`` (x86-64: v4, v3 and the baseline; no ``-march=native``: a
   wheel runs on other CPUs), with the same flags as the first-use build and through the
   same function (``_c_kernels.compile_library``), each named by the sources' hash. They are
   loaded with ctypes, not imported. A level the compiler cannot build is left out with a
   warning; without a compiler the wheel has no libraries and the kernels compile at first use.

An editable install (``pip install -e .``) does neither: it reads the clone's ``configs/``
and compiles the kernels at first use with ``-march=native``.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
PACKAGE = ROOT / "dpm4d_torch"


def _load_c_kernels():
    # by path: importing the package would need its dependencies (torch) at build time
    spec = importlib.util.spec_from_file_location("_dpm4d_c_kernels", PACKAGE / "_c_kernels.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


CK = _load_c_kernels()


class BuildPyWithConfigs(build_py):
    """``build_py``, then ``configs/`` copied to ``<build_lib>/dpm4d_torch/_configs``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        src = ROOT / "configs"
        if not (src / "eval.yaml").is_file():
            raise SystemExit(f"setup.py: {src} lacks eval.yaml: build from a clone or a complete sdist")
        dst = Path(self.build_lib) / "dpm4d_torch" / "_configs"
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*"))


def _extensions() -> list[Extension]:
    exts = []
    for stem, rels in CK.KERNELS.items():
        srcs = [PACKAGE / r for r in rels]
        key = CK.source_key(srcs)
        package = "dpm4d_torch." + rels[0].rsplit("/", 1)[0].replace("/", ".")
        for level, flags, _ in CK.wheel_levels():
            ext = Extension(f"{package}.{stem}__{level.replace('-', '_')}",
                            sources=[os.path.relpath(srcs[0], ROOT)], depends=[os.path.relpath(p, ROOT) for p in srcs[1:]])
            ext.dpm4d_file = CK.wheel_library_name(stem, level, key)
            ext.dpm4d_flags = flags
            exts.append(ext)
    return exts


class BuildKernels(build_ext):
    """The kernels' libraries by ``_c_kernels.compile_library``, in parallel; skipped in editable mode."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if not self.parallel:
            self.parallel = True  # os.cpu_count() workers: a dozen one-second compiles

    def run(self) -> None:
        if getattr(self, "editable_mode", False):
            print("build_ext: editable install, the C kernels compile at first use (-march=native)")
            return
        super().run()

    def get_ext_filename(self, fullname: str) -> str:
        # asked with the dotted name or its last part: the same file name beside the sources
        parts = fullname.split(".")
        for ext in self.extensions:
            if ext.name.split(".")[-1] == parts[-1] and hasattr(ext, "dpm4d_file"):
                return os.path.join(*parts[:-1], ext.dpm4d_file)
        return super().get_ext_filename(fullname)

    def build_extension(self, ext: Extension) -> None:
        out = Path(self.get_ext_fullpath(ext.name))
        try:
            CK.compile_library(ROOT / ext.sources[0], out, [ext.dpm4d_flags], 0o755)
        except (RuntimeError, OSError) as e:
            print(f"build_ext: WARNING: {out.name} left out ({e}); the kernel compiles at first use where "
                  f"no other level fits")


setup(ext_modules=_extensions(), cmdclass={"build_py": BuildPyWithConfigs, "build_ext": BuildKernels})
