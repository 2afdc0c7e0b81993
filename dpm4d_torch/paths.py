"""Where the package's configs and the project's shared reference data live.

Configs (skeletons, bodies, joint sets, the generator's settings, the hydra apps' groups)
are the repository's top-level ``configs/`` folder; a wheel carries a copy of it as
``dpm4d_torch/_configs`` (``setup.py``'s ``build_py``). :func:`config_dir` is the one way the
package finds them: the clone's folder where the package runs from a clone (an editable
install, or ``PYTHONPATH``), else the installed copy, through :mod:`importlib.resources`.

The reference models, oracle arrays and the paper sit in ``../shared`` beside the
repository checkout (override with the ``DPM4D_SHARED`` environment variable).
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

__all__ = ["REPO_ROOT", "PACKAGE_CONFIGS", "config_dir", "shared_dir", "pose_release_dir"]

#: The clone's root where the package runs from a clone; in an installed package, the folder
#: holding ``dpm4d_torch`` (site-packages), which has no ``configs/`` of ours.
REPO_ROOT = Path(__file__).resolve().parent.parent

#: The name of the configs' copy inside the installed package.
PACKAGE_CONFIGS = "_configs"


def config_dir() -> Path:
    """The configs folder: ``REPO_ROOT/configs`` in a clone, else the wheel's ``dpm4d_torch/_configs``.

    A clone is recognised by its ``pyproject.toml`` beside ``configs/eval.yaml`` (another
    distribution's top-level ``configs`` folder in site-packages is not ours). Raises
    ``FileNotFoundError`` naming both places where neither holds the configs (a package
    installed without them, or imported from a zip archive, which hydra cannot read).
    """
    clone = REPO_ROOT / "configs"
    if (clone / "eval.yaml").is_file() and (REPO_ROOT / "pyproject.toml").is_file():
        return clone
    installed = importlib.resources.files("dpm4d_torch") / PACKAGE_CONFIGS
    if isinstance(installed, Path) and (installed / "eval.yaml").is_file():
        return installed
    raise FileNotFoundError(f"dpm4d_torch: no configs in {clone} (a clone) nor in {installed} (an installed "
                            "package: reinstall it from a wheel built by its setup.py)")


def __getattr__(name: str) -> Path:
    # CONFIG_DIR: config_dir() when asked, so importing this module never fails
    if name == "CONFIG_DIR":
        return config_dir()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def shared_dir() -> Path | None:
    """The shared folder, or ``None`` where it is absent."""
    env = os.environ.get("DPM4D_SHARED")
    p = Path(env) if env else REPO_ROOT.parent / "shared"
    return p if p.is_dir() else None


def pose_release_dir() -> Path | None:
    """``shared/refdata/pose-release`` (published models, demo images, oracle), or ``None``."""
    s = shared_dir()
    if s is None:
        return None
    p = s / "refdata" / "pose-release"
    return p if p.is_dir() else None
