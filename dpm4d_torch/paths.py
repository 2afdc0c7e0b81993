"""Where the project's shared reference data lives.

The reference models, oracle arrays and the paper sit in ``../shared`` beside the
repository checkout (override with the ``DPM4D_SHARED`` environment variable).
"""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "configs"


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
