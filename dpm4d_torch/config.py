"""The config toolkit of the library: ``_target_`` objects, ``shared:`` paths, config hashes, atomic text writes.

The hydra helpers of training, evaluation and the experiments, in one module below them all.
The library never imports hydra: it reads composed configs (``DictConfig`` or plain
mappings) and builds objects from ``_target_`` with :func:`instantiate`.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
from pathlib import Path
from typing import Any, Iterable

from omegaconf import DictConfig, ListConfig, OmegaConf

from dpm4d_torch.io import atomic_write_text as _write
from dpm4d_torch.paths import config_dir, shared_dir


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temp file in the same folder + ``os.replace``;
    ``dpm4d_torch.io.atomic_write_text``), creating the folder."""
    return _write(path, text)


def _plain(node: Any) -> Any:
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _locate(path: str) -> Any:
    if not isinstance(path, str) or "." not in path:
        raise ValueError(f"_target_: expected a dotted 'module.name', got {path!r}")
    module, _, name = path.rpartition(".")
    try:
        mod = importlib.import_module(module)
    except ImportError:
        # a nested attribute (module.Class.method)
        obj = _locate(module)
        return getattr(obj, name)
    try:
        return getattr(mod, name)
    except AttributeError:
        raise ValueError(f"_target_: module {module!r} has no attribute {name!r}") from None


def instantiate(node: Any, **kwargs: Any) -> Any:
    """Build the object a config node describes (``_target_`` + keyword arguments).

    Nested nodes with a ``_target_`` are built first; ``_partial_: true`` returns a
    ``functools.partial``. ``kwargs`` override the node's keys. The same contract as hydra's
    ``instantiate`` for the subset used in ``configs/`` (the library does not import hydra).

    Example:
        >>> instantiate({"_target_": "collections.OrderedDict", "a": 1})
        OrderedDict([('a', 1)])
        >>> instantiate({"_target_": "dpm4d_torch.features.backbone.HogBackbone", "sbin": 4}).sbin
        4
    """
    import functools

    d = _plain(node)
    if not isinstance(d, dict) or "_target_" not in d:
        raise ValueError(f"instantiate: expected a mapping with a _target_, got {d!r}")
    d = dict(d)
    target = _locate(d.pop("_target_"))
    partial = bool(d.pop("_partial_", False))
    d.pop("_recursive_", None)
    d.pop("_convert_", None)
    d = {k: _build_nested(v) for k, v in d.items()}
    d.update(kwargs)
    if partial:
        return functools.partial(target, **d)
    return target(**d)


def _build_nested(v: Any) -> Any:
    if isinstance(v, dict):
        if "_target_" in v:
            return instantiate(v)
        return {k: _build_nested(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_build_nested(x) for x in v]
    return v


def resolve_path(p: str | os.PathLike | None) -> Path | None:
    """A path from a config: ``shared:REL`` is ``paths.shared_dir() / REL``; ``~`` expanded.

    Raises:
        ValueError: ``shared:`` while the shared folder is absent.
    """
    if p is None:
        return None
    s = str(p)
    if s.startswith("shared:"):
        root = shared_dir()
        if root is None:
            raise ValueError(f"checkpoint: {s!r} names the shared folder, which is absent (set DPM4D_SHARED)")
        return root / s[len("shared:") :]
    return Path(s).expanduser()


def load_data_config(data: str, key: str = "--data") -> dict:
    """A data config as plain containers, interpolations resolved: a name (``configs/data/<data>.yaml``)
    or a YAML file.

    Raises:
        ValueError: an unknown name, a missing file, a YAML that is not a mapping (``key`` names
        where the name was given).
    """
    p = Path(str(data)).expanduser()
    if not p.suffix:
        p = config_dir() / "data" / f"{data}.yaml"
        if not p.is_file():
            known = sorted(q.stem for q in (config_dir() / "data").glob("*.yaml"))
            raise ValueError(f"{key}: no data config {data!r} (known: {known})")
    elif not p.is_file():
        raise ValueError(f"{key}: no such file: {p}")
    d = OmegaConf.to_container(OmegaConf.load(p), resolve=True)
    if not isinstance(d, dict):
        raise ValueError(f"{key}: {p} is not a mapping")
    return d


def config_hash(cfg: Any, ignore: Iterable[str] = ("out_dir",)) -> str:
    """SHA-256 (hex, 16 digits) of a config's resolved plain data, keys sorted.

    Top-level keys in ``ignore`` (where outputs go) do not count.
    """
    d = _plain(cfg)
    if isinstance(d, dict):
        d = {k: v for k, v in d.items() if k not in set(ignore)}
    blob = json.dumps(d, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
