"""The wheel installed into a fresh virtual environment outside the clone: its configs come
from the package (``dpm4d_torch/_configs``), its C kernels are the prebuilt portable ones
and give the tensor code's answers (the kernels' exactness tests, run against the installed
package), and ``dpm4d-detect`` / ``dpm4d-eval`` run from another folder.

The environment reuses this interpreter's third-party packages (torch, hydra, ...) through a
``.pth`` file instead of downloading them again; the project itself comes only from the
wheel (an editable install's ``.pth`` in those site-packages is not processed from there).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from dpm4d_torch import _c_kernels
from dpm4d_torch.paths import REPO_ROOT, config_dir

pytestmark = pytest.mark.slow

EXACTNESS = ["tests/features/test_native.py", "tests/inference/test_native.py", "tests/kinematics/test_native.py"]


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory):
    """``(python, bin folder, clean environment, empty kernel cache)`` of the installed wheel."""
    root = tmp_path_factory.mktemp("venv")
    env_dir = root / "env"
    p = subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    py = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "_third_party.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    cache = root / "kernel-cache"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "DPM4D_NATIVE", "DPM4D_CACHE", "VIRTUAL_ENV")}
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", DPM4D_CACHE=str(cache), DPM4D_COMPILE="0",
               PATH=f"{env_dir / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    shared = REPO_ROOT.parent / "shared"
    if "DPM4D_SHARED" not in env and shared.is_dir():
        env["DPM4D_SHARED"] = str(shared)  # an installed package has no clone beside it
    p = subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "-q", str(wheel)], env=env,
                       cwd=root, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return py, env_dir / "bin", env, cache


def _run(cmd, env, cwd, timeout=300):
    p = subprocess.run([str(c) for c in cmd], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{cmd}: exit {p.returncode}\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p.stdout


def test_wheel_carries_configs_and_portable_kernels(wheel):
    """Every file of configs/ as dpm4d_torch/_configs/..., and every kernel at every level of
    WHEEL_LEVELS, named by the current sources' hash."""
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    want = {"dpm4d_torch/_configs/" + p.relative_to(config_dir()).as_posix()
            for p in config_dir().rglob("*") if p.is_file() and "__pycache__" not in p.parts}
    assert want and want <= names, sorted(want - names)[:5]
    for stem in _c_kernels.KERNELS:
        srcs = _c_kernels.sources(stem)
        folder = srcs[0].parent.relative_to(REPO_ROOT).as_posix()
        key = _c_kernels.source_key(srcs)
        for level, _, _ in _c_kernels.wheel_levels():
            assert f"{folder}/{_c_kernels.wheel_library_name(stem, level, key)}" in names, (stem, level)
    assert "-linux_" in wheel.name or sys.platform != "linux"  # a platform wheel: it holds binaries


def test_installed_package_reads_its_own_configs_and_kernels(venv, tmp_path):
    py, _, env, cache = venv
    code = """
import json
import dpm4d_torch, dpm4d_torch.paths as P
from dpm4d_torch import _c_kernels
from dpm4d_torch.model.skeleton import load_skeleton
from dpm4d_torch.kinematics.body import load_body
from dpm4d_torch.data.synthetic import load_generator_config
from dpm4d_torch.features import native as f
from dpm4d_torch.inference import native as i
from dpm4d_torch.kinematics import native as k
print(json.dumps({
    "package": dpm4d_torch.__file__, "configs": str(P.config_dir()),
    "parts": load_skeleton("dpm10").num_parts, "body": type(load_body("default")).__name__,
    "generator": sorted(load_generator_config())[:3],
    "libs": [m._lib()._name for m in (f, i, k)], "levels": _c_kernels.cpu_levels()}))
"""
    out = json.loads(_run([py, "-c", code], env, tmp_path).strip().splitlines()[-1])
    site = Path(py).parent.parent
    assert Path(out["package"]).is_relative_to(site), out["package"]
    assert Path(out["configs"]) == Path(out["package"]).parent / "_configs"
    assert out["parts"] == 10 and out["body"] == "BodyModel" and out["generator"]
    best = out["levels"][0]
    for lib in out["libs"]:  # the wheel's library for this CPU, nothing compiled
        assert Path(lib).is_relative_to(site) and f".{best}." in Path(lib).name, lib
    assert not cache.exists() or not any(cache.iterdir())


def test_installed_kernels_equal_the_tensor_code(venv, tmp_path):
    """The kernels' exactness tests (C kernel == tensor code bit for bit), run with the
    installed package from a copy of the tests outside the clone, on the wheel's libraries."""
    py, _, env, cache = venv
    tests = tmp_path / "tests"
    for rel in ["tests/conftest.py"] + EXACTNESS:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO_ROOT / rel, tmp_path / rel)
    for pkg in ("features", "inference"):  # their helpers and conftests
        for f in (REPO_ROOT / "tests" / pkg).glob("[_c]*.py"):
            shutil.copy(f, tests / pkg / f.name)
    out = _run([py, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-x", *EXACTNESS], env, tmp_path, timeout=600)
    assert " passed" in out and "skipped" not in out.splitlines()[-1], out[-2000:]
    # nothing was compiled for them, beyond the tests that build on purpose (in their own caches)
    assert not cache.exists() or not any(cache.iterdir())


def test_detect_and_eval_from_the_installed_package(venv, tmp_path, small_cad60, random_dpm10):
    """dpm4d-eval of two frames and dpm4d-detect of a demo image, run in an empty folder."""
    py, bin_dir, env, _ = venv
    out = tmp_path / "eval"
    _run([bin_dir / "dpm4d-eval", "data=cad60", f"data.root={small_cad60}", "data.test_subjects=[4]",
          f"checkpoint={random_dpm10}", f"hydra.run.dir={out}", "eval.num_workers=0", "eval.progress=false",
          "eval.pictures=false"], env, tmp_path)
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 2 and m["model"]["skeleton"] == "dpm10" and (out / "report.md").is_file()
    shared = env.get("DPM4D_SHARED")
    release = Path(shared) / "refdata" / "pose-release" if shared else None
    if release is None or not (release / "v1.4" / "PARSE_model.mat").is_file():
        pytest.skip("../shared/refdata/pose-release is absent: dpm4d-detect on the demo image not run")
    _run([bin_dir / "dpm4d-detect", release / "v1.4" / "PARSE_model.mat", release / "v1.4" / "images" / "im0110.jpg",
          "--out", tmp_path / "det.json", "--dtype", "float64"], env, tmp_path)
    dets = json.loads((tmp_path / "det.json").read_text())["images"][0]["detections"]
    ref = json.loads((release / "oracle" / "im0110_v14_PARSE_detections.json").read_text())["images"][0]
    assert len(dets) == ref["num_after_nms"]
    assert abs(dets[0]["score"] - ref["top_detections_after_nms"][0]["score"]) <= 1e-6
