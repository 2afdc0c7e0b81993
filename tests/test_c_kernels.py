"""dpm4d_torch._c_kernels: which library a kernel loads (a wheel's prebuilt one for this CPU,
else the first-use -march=native build), and the instruction-set levels of a CPU."""

from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

import pytest

from dpm4d_torch import _c_kernels as ck
from dpm4d_torch.features import native as fnative
from dpm4d_torch.inference import native as inative
from dpm4d_torch.kinematics import native as knative

V3 = ck._V3
V4 = V3 + ("avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl")


def _compiler_or_skip():
    try:
        return ck._compiler()
    except RuntimeError as e:
        pytest.skip(str(e))


def test_kernel_table_is_what_the_modules_load():
    assert fnative._SOURCES == ck.sources("hog_native")
    assert inative._SOURCES == ck.sources("window_dt")
    assert knative._SOURCES == ck.sources("sphere_cost")
    for stem in ck.KERNELS:
        srcs = ck.sources(stem)
        assert all(p.is_file() for p in srcs) and srcs[0].suffix == ".c", stem
        for h in srcs[1:]:  # every header listed is one the C file includes
            assert f'#include "{h.name}"' in srcs[0].read_text(), (stem, h.name)


@pytest.mark.parametrize("flags,levels", [
    (V4, ["x86-64-v4", "x86-64-v3", "x86-64"]),
    (V3, ["x86-64-v3", "x86-64"]),
    (V4[:-1], ["x86-64-v3", "x86-64"]),  # AVX-512 without VL is not v4
    (("sse2",), ["x86-64"]),
])
def test_cpu_levels_follow_the_cpu_flags(monkeypatch, flags, levels):
    monkeypatch.setattr(ck.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(ck, "_cpu_tag", lambda: "flags\t\t: fpu " + " ".join(flags) + "\n")
    assert ck.cpu_levels() == levels


def test_other_machines_have_one_generic_level(monkeypatch):
    monkeypatch.setattr(ck.platform, "machine", lambda: "aarch64")
    assert [n for n, _, _ in ck.wheel_levels()] == ["generic"] and ck.cpu_levels() == ["generic"]


@pytest.fixture
def kernel_copy(tmp_path, monkeypatch):
    """A private copy of the sphere-cost kernel's source and an empty cache."""
    _compiler_or_skip()
    src = tmp_path / "pkg" / "sphere_cost.c"
    src.parent.mkdir()
    shutil.copy(ck.sources("sphere_cost")[0], src)
    monkeypatch.setenv("DPM4D_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("DPM4D_NATIVE", raising=False)
    return [src]


def _prebuild(srcs, level: str) -> Path:
    flags = {n: f for n, f, _ in ck.wheel_levels()}[level]
    out = srcs[0].parent / ck.wheel_library_name("sphere_cost", level, ck.source_key(srcs))
    ck.compile_library(srcs[0], out, [flags], 0o755)
    return out


def test_prebuilt_library_is_loaded_instead_of_compiling(kernel_copy, monkeypatch, tmp_path):
    base = ck.cpu_levels()[-1]  # the baseline: every CPU of this machine type runs it
    lib_path = _prebuild(kernel_copy, base)
    assert ck.prebuilt("sphere_cost", kernel_copy) == lib_path
    monkeypatch.setattr(ck.subprocess, "run", lambda *a, **k: pytest.fail("a prebuilt kernel must not be compiled"))
    lib = ck.build("sphere_cost", kernel_copy)
    assert Path(lib._name) == lib_path and hasattr(lib, "sphere_cost_f32")
    assert not (tmp_path / "cache").exists()


def test_the_best_level_the_cpu_runs_wins(kernel_copy, monkeypatch):
    if len(ck.cpu_levels()) < 2:
        pytest.skip("this CPU runs one level only")
    best, base = ck.cpu_levels()[0], ck.cpu_levels()[-1]
    p_base, p_best = _prebuild(kernel_copy, base), _prebuild(kernel_copy, best)
    assert ck.prebuilt("sphere_cost", kernel_copy) == p_best
    monkeypatch.setattr(ck, "cpu_levels", lambda: [base])  # a CPU without the better level
    assert ck.prebuilt("sphere_cost", kernel_copy) == p_base
    assert [lv for lv, _ in ck.prebuilt_libraries("sphere_cost", kernel_copy)] == [base]


def test_changed_source_or_compile_mode_compiles_natively(kernel_copy, monkeypatch, tmp_path):
    lib_path = _prebuild(kernel_copy, ck.cpu_levels()[-1])
    monkeypatch.setenv("DPM4D_NATIVE", "compile")
    lib = ck.build("sphere_cost", kernel_copy)
    assert Path(lib._name) == ck.library_path("sphere_cost", kernel_copy) and Path(lib._name).parent == tmp_path / "cache"
    monkeypatch.delenv("DPM4D_NATIVE")
    kernel_copy[0].write_text(kernel_copy[0].read_text() + "\n/* edited */\n")
    assert ck.prebuilt("sphere_cost", kernel_copy) is None  # a stale library is never loaded
    lib = ck.build("sphere_cost", kernel_copy)
    assert Path(lib._name) == ck.library_path("sphere_cost", kernel_copy) and lib_path.is_file()


def test_compile_mode_keeps_the_kernel_on():
    state = {"enabled": None, "lib": None, "failed": False}
    mp = pytest.MonkeyPatch()
    try:
        for value, on in (("compile", True), ("1", True), ("0", False), ("off", False)):
            mp.setenv("DPM4D_NATIVE", value)
            assert ck.enabled(state) is on, value
    finally:
        mp.undo()


def test_damaged_prebuilt_file_falls_back_to_compiling(kernel_copy):
    bad = kernel_copy[0].parent / ck.wheel_library_name("sphere_cost", ck.cpu_levels()[-1], ck.source_key(kernel_copy))
    bad.write_bytes(b"not a library")
    lib = ck.build("sphere_cost", kernel_copy)
    assert isinstance(lib, ctypes.CDLL) and Path(lib._name) == ck.library_path("sphere_cost", kernel_copy)


def test_compiled_library_has_an_ordinary_files_mode(kernel_copy, tmp_path):
    out = tmp_path / "lib.so"
    ck.compile_library(kernel_copy[0], out, [[]], 0o755)
    assert out.stat().st_mode & 0o777 == 0o755
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".so"] == ["lib.so"]  # no temporary left


def test_compile_error_names_the_command(kernel_copy, tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text("this is not C\n")
    with pytest.raises(RuntimeError, match="bad.c"):
        ck.compile_library(bad, tmp_path / "bad.so", [[]], 0o755)
    assert not (tmp_path / "bad.so").exists() and not list(tmp_path.glob("tmp*"))
