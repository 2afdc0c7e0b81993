"""The training's config helpers: plain containers, ``_target_`` objects, the model's features node, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import torch
from omegaconf import OmegaConf

from dpm4d_torch._config_checks import _merge_settings  # noqa: F401  (the trainer's train.by_skeleton)
from dpm4d_torch.config import _plain
from dpm4d_torch.config import atomic_write_text as _atomic_text
from dpm4d_torch.config import instantiate as _instantiate
from dpm4d_torch.paths import config_dir


STATE_FILE = "train_state.pt"
_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def features_for_model(cfg: Any, overrides: Sequence[str] = (), *, explicit: bool | None = None) -> Any:
    """The features node to train with: ``cfg.features``, or the model's expected one.

    ``configs/model/<name>.yaml`` names the backbone it expects (``features: hog``). When the
    user did not choose ``features=NAME`` (among ``overrides``, the whole task override list;
    or ``explicit`` False) and the model names one, that ``configs/features/<name>.yaml`` is
    used, so that ``model=dpm26_rgb`` trains the RGB baseline on RGB HOG; the command line's
    own ``features.<key>=<value>`` overrides are then applied to it, so that none is lost
    (others are ignored). Returns a plain dict.
    """
    if explicit is None:
        explicit = any(str(o).split("=", 1)[0].lstrip("+~") == "features" for o in overrides)

    model = _plain(cfg.get("model")) or {}
    want = model.get("features") if isinstance(model, dict) else None
    if explicit or not want:
        return _plain(cfg.get("features"))
    f = config_dir() / "features" / f"{want}.yaml"
    if not f.is_file():
        raise ValueError(f"model.features: no features config {f}")
    node = OmegaConf.load(f)
    for o in overrides:
        key, eq, value = str(o).partition("=")
        name = key.lstrip("+~")
        if not name.startswith("features."):
            continue
        sub = name[len("features."):]
        if key.startswith("~"):
            parent, _, leaf = sub.rpartition(".")
            target = OmegaConf.select(node, parent) if parent else node
            if target is None or leaf not in target:
                raise ValueError(f"override {o!r}: features config {f.name} has no key {sub!r}")
            target.pop(leaf)
        elif eq:
            node = OmegaConf.merge(node, OmegaConf.from_dotlist([f"{sub}={value}"]))
    return _plain(node)


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
