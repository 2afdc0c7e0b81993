"""The training's settings: ``configs/train/default.yaml`` is the one source of their defaults.

A ``train`` node that lacks a setting gets the default file's value, once, before any work
(:func:`with_defaults` in :func:`dpm4d_torch.training.run.run` and the trainer); the code then
reads every setting by its key, so that no default written in the code can drift from the
file's. The shipped configs (``configs/train/*.yaml``, composed over ``default``) carry them
all already.
"""

from __future__ import annotations

import copy
from functools import lru_cache
from typing import Any, Mapping

from dpm4d_torch.io import load_yaml
from dpm4d_torch.paths import config_dir

__all__ = ["with_defaults", "train_defaults", "setting"]


@lru_cache(maxsize=1)
def _defaults() -> dict:
    path = config_dir() / "train" / "default.yaml"
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of the training's settings")
    return data


def train_defaults(path: str = "") -> dict:
    """A copy of the default settings of ``path`` (``""``: all of ``train``; ``"negatives"``,
    ``"positives.occluders"`` ...), from ``configs/train/default.yaml``."""
    node: Any = _defaults()
    for k in [p for p in path.split(".") if p]:
        node = node[k]
    return copy.deepcopy(node)


def setting(node: Mapping, key: str, path: str = "") -> Any:
    """``node[key]``, or where ``node`` (the group at ``path`` of the ``train`` settings) lacks
    it, ``configs/train/default.yaml``'s value.

    Example:
        >>> setting({"rounds": 2}, "rounds"), setting({}, "rounds"), setting({}, "cache_size", "negatives")
        (2, 6, 12000)
    """
    return node[key] if key in node else train_defaults(path)[key]


def with_defaults(node: Mapping | None, path: str = "") -> dict:
    """``node`` (the ``train`` settings, or the group at ``path``) with every setting it
    lacks taken from ``configs/train/default.yaml``; groups are completed recursively, a
    group given as ``null`` stays ``null``, settings the file lacks are kept. Returns a new
    dict, ``node``'s keys first in their order (a complete node comes back equal).

    Example:
        >>> with_defaults({"rounds": 2})["rounds"], with_defaults({"rounds": 2})["sgd"]["solver"]
        (2, 'full_batch')
        >>> with_defaults({"copies": 0.0}, "positives.occluders")
        {'copies': 0.0, 'top': [0.5, 0.8], 'margin': [0.05, 0.4]}
    """
    return _merge(dict(node or {}), train_defaults(path))


def _merge(node: dict, default: Any) -> dict:
    out = {}
    for k, v in node.items():
        d = default.get(k) if isinstance(default, dict) else None
        out[k] = _merge(dict(v), d) if isinstance(v, Mapping) and isinstance(d, dict) else v
    if isinstance(default, dict):
        for k, d in default.items():
            if k not in out:
                out[k] = d
    return out
