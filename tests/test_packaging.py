"""The installable package: declared dependencies = imports, console scripts, --help, the wheel."""

from __future__ import annotations

import ast
import importlib
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from dpm4d_torch.paths import CONFIG_DIR, REPO_ROOT

tomllib = pytest.importorskip("tomllib")

PYPROJECT = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())

#: import name -> distribution name, where they differ
DISTRIBUTION = {
    "cv2": "opencv-python-headless",
    "yaml": "pyyaml",
    "hydra": "hydra-core",
    "pytorch_kinematics": "pytorch-kinematics",
    "PIL": "pillow",
    "sklearn": "scikit-learn",
    "skimage": "scikit-image",
}

SCRIPTS = {
    "dpm4d-detect": "dpm4d_torch.detect:main",
    "dpm4d-predict": "dpm4d_torch.predict:main",
    "dpm4d-synth": "dpm4d_torch.data.synthetic:main",
    "dpm4d-train": "dpm4d_torch.apps.train:main",
    "dpm4d-eval": "dpm4d_torch.apps.eval:main",
}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _imported_top_level() -> dict[str, str]:
    """Top-level names of the absolute imports in dpm4d_torch/**/*.py -> a file importing it."""
    out: dict[str, str] = {}
    for f in sorted((REPO_ROOT / "dpm4d_torch").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                out.setdefault(n.split(".")[0], f.relative_to(REPO_ROOT).as_posix())
    return out


def test_declared_dependencies_are_the_imports():
    """Every third-party package the library imports is declared, and nothing else is."""
    declared = {_norm(re.split(r"[<>=!~;\[ ]", d, maxsplit=1)[0]) for d in PYPROJECT["project"]["dependencies"]}
    imported = {
        top: where for top, where in _imported_top_level().items()
        if top not in sys.stdlib_module_names and top not in ("dpm4d_torch", "__future__")
    }
    needed = {_norm(DISTRIBUTION.get(top, top)): where for top, where in imported.items()}
    missing = {d: w for d, w in needed.items() if d not in declared}
    assert not missing, f"imported but not declared in pyproject.toml (distribution: a file importing it): {missing}"
    unused = declared - set(needed)
    assert not unused, f"declared in pyproject.toml but never imported by dpm4d_torch: {sorted(unused)}"
    assert "omegaconf" in declared and "hydra-core" in declared


def test_console_scripts_and_their_modules():
    assert PYPROJECT["project"]["scripts"] == SCRIPTS
    for name, target in SCRIPTS.items():
        module, func = target.split(":")
        mod = importlib.import_module(module)
        assert callable(getattr(mod, func)), name
        # python -m <module> runs the same function
        assert re.search(r'^if __name__ == "__main__":\n.*\bmain\(', Path(mod.__file__).read_text(), re.M | re.S), module
    assert (REPO_ROOT / "dpm4d_torch" / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["dpm4d_torch"]


def _run(args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *args], cwd=kw.pop("cwd", REPO_ROOT), env=env, capture_output=True,
                          text=True, timeout=120, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("module,words", [
    ("dpm4d_torch.detect", ["model", "images", "--out", "--depth"]),
    ("dpm4d_torch.predict", ["--cad60", "--pairs", "--images", "--out", "--skeletons"]),
    ("dpm4d_torch.data.synthetic", ["--subjects", "--frames", "--seed"]),
    ("dpm4d_torch.evaluation.score", ["predictions", "--data", "--root"]),
])
def test_module_help_is_short_and_names_the_options(module, words):
    p = _run(["-m", module, "--help"])
    assert p.returncode == 0, p.stderr
    for w in words:
        assert w in p.stdout, (module, w)
    assert len(p.stdout.splitlines()) < 60


def _groups_of(config_name: str) -> list[str]:
    import yaml

    defaults = yaml.safe_load((CONFIG_DIR / f"{config_name}.yaml").read_text())["defaults"]
    return [next(iter(d)) for d in defaults if isinstance(d, dict) and not next(iter(d)).startswith("override")]


@pytest.mark.slow
@pytest.mark.parametrize("app", ["train", "eval"])
def test_hydra_help_describes_the_groups(app, tmp_path):
    """train.py / eval.py --help (and python -m dpm4d_torch.apps.X --help, run from another
    folder): a short description, every config group of the defaults list with every option
    it has in configs/ — not hydra's dump of the whole config."""
    from_clone = _run([f"{app}.py", "--help"])
    as_module = _run(["-m", f"dpm4d_torch.apps.{app}", "--help"], cwd=tmp_path)
    assert from_clone.returncode == 0 and as_module.returncode == 0, from_clone.stderr + as_module.stderr
    text = from_clone.stdout
    assert text == as_module.stdout
    assert len(text.splitlines()) < 60 and "_target_" not in text
    assert f"dpm4d-{app}" in text and "hydra.run.dir=OUT" in text and "--cfg job" in text
    groups = _groups_of(app) + (["experiment"] if app == "eval" else [])
    lines = {m.group(1): m.group(2) for m in re.finditer(r"^  (\w+) {2,}(.*)$", text, re.M)}
    for g in groups:
        assert g in lines, (app, g)
        options = {p.stem for p in (CONFIG_DIR / g).glob("*.yaml")}
        listed = set(re.findall(r"[a-z0-9_]+", lines[g].split(":")[0]))
        assert options <= listed, (app, g, options - listed)
    if app == "eval":
        assert "not chosen for an evaluation" in lines["train"]


@pytest.mark.slow
def test_wheel_has_the_package_data_and_scripts(wheel, tmp_path):
    """A wheel built from the sources (no dependencies fetched) holds py.typed, the C kernels'
    sources and the five console scripts; installed with --no-deps into a throwaway folder,
    dpm4d-predict --help runs from it."""
    whl = wheel
    with zipfile.ZipFile(whl) as z:
        names = set(z.namelist())
        assert "dpm4d_torch/py.typed" in names
        assert {"dpm4d_torch/inference/native/__init__.py", "dpm4d_torch/apps/train.py"} <= names
        assert any(n.startswith("dpm4d_torch/inference/native/") and n.endswith(".c") for n in names)
        meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
        assert "Requires-Dist: omegaconf" in z.read(meta).decode()
        eps = z.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    for name, target in SCRIPTS.items():
        assert f"{name} = {target}" in eps
    target = tmp_path / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target",
                        str(target), str(whl)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    env = dict(os.environ, PYTHONPATH=str(target))
    p = subprocess.run([str(target / "bin" / "dpm4d-predict"), "--help"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "--skeletons" in p.stdout, p.stderr[-2000:]
