"""The CAD-60 joints, the project's joint order: read from the one file that writes them.

``configs/skeleton/joint_sets/cad60.yaml`` lists the 15 joints in the order of the CAD-60
skeleton files (``../shared/refdata/cad60/FORMAT.md``). Every module that needs the names
takes them from here: the data reader (``data.cad60.JOINT_NAMES``), the body model's
joint order (``configs/body/*.yaml`` may give another ``joint_order``), the polisphere
layout and the skeletons' joint sets (:func:`dpm4d_torch.model.skeleton.load_joint_set`).
"""

from __future__ import annotations

from dpm4d_torch.io import load_yaml
from dpm4d_torch.paths import config_dir

__all__ = ["CAD60_JOINT_NAMES"]


def _joint_names() -> tuple[str, ...]:
    path = config_dir() / "skeleton" / "joint_sets" / "cad60.yaml"
    data = load_yaml(path)
    try:
        names = tuple(str(j["name"]) for j in data["joints"])
    except (KeyError, TypeError):
        raise ValueError(f"{path}: expected 'joints: [{{name: ...}}, ...]'") from None
    if len(names) != 15 or len(set(names)) != 15:
        raise ValueError(f"{path}: expected the 15 distinct CAD-60 joints, got {names}")
    return names


#: The 15 joints in file order (``HEAD`` ... ``RIGHT_FOOT``; FORMAT.md, 1-based there, 0-based here).
CAD60_JOINT_NAMES: tuple[str, ...] = _joint_names()
