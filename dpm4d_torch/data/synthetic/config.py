"""The generator's settings (``configs/data/synthetic.yaml``) and its seeded random streams."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from dpm4d_torch.io import load_yaml
from dpm4d_torch.joints import CAD60_JOINT_NAMES
from dpm4d_torch.kinematics.polisphere import load_polisphere_layout
from dpm4d_torch.paths import config_dir


_CONFIG = config_dir() / "data" / "synthetic.yaml"


def load_generator_config(path: str | os.PathLike | None = None) -> dict:
    """The generator's settings: ``{"generator": ..., "polisphere": ..., "body": ...}``.

    Args:
        path: a YAML file with a ``generator`` block (default
            ``configs/data/synthetic.yaml``); the body config named by ``generator.body`` is
            read from ``configs/body/<name>.yaml`` (or a path), the polisphere layout from
            ``configs/body/polisphere.yaml`` unless the file has a ``polisphere`` block.

    Raises:
        ValueError: missing file or block, invalid YAML (the message names the file).
    """
    p = Path(path) if path is not None else _CONFIG
    if not p.is_file():
        raise ValueError(f"path: no such file: {p}")
    data = load_yaml(p)
    if not isinstance(data, dict) or not isinstance(data.get("generator"), dict):
        raise ValueError(f"{p}: missing the 'generator' block")
    if "polisphere" in data and not isinstance(data["polisphere"], dict):
        raise ValueError(f"{p}: 'polisphere': expected a mapping of body parts (or none: configs/body/polisphere.yaml)")
    gen = data["generator"]
    name = gen.get("body", "default")
    bp = Path(name) if str(name).endswith((".yaml", ".yml")) else config_dir() / "body" / f"{name}.yaml"
    if not bp.is_file():
        raise ValueError(f"{p}: generator.body: no such body config {bp}")
    body = load_yaml(bp)
    if isinstance(body, dict):
        # the joint order the body model uses, spelled out (the data set's config hash covers it)
        body.setdefault("joint_order", list(CAD60_JOINT_NAMES))
    layout = data["polisphere"] if "polisphere" in data else load_polisphere_layout()
    return {"generator": gen, "polisphere": layout, "body": body}


def _config(config: Mapping | str | os.PathLike | None) -> dict:
    """The generator settings from :func:`load_generator_config` output (as is), a YAML path,
    or the name of one under ``configs/data`` (``synthetic_b``: ``configs/data/synthetic_b.yaml``);
    None: the default file."""
    if config is None or isinstance(config, Mapping):
        return load_generator_config() if config is None else config
    p = Path(config)
    if p.suffix not in (".yaml", ".yml") and not p.is_file():
        p = config_dir() / "data" / f"{config}.yaml"
    return load_generator_config(p)


def _seed(*parts: object) -> int:
    h = hashlib.sha256(repr(parts).encode()).digest()
    return int.from_bytes(h[:8], "little") & ((1 << 62) - 1)


def _gen(*parts: object) -> torch.Generator:
    return torch.Generator().manual_seed(_seed(*parts))


def _u(g: torch.Generator, lo: float, hi: float) -> float:
    return float(lo) + (float(hi) - float(lo)) * float(torch.rand((), generator=g, dtype=torch.float64))


def _rng(g: torch.Generator, pair: Sequence[float]) -> float:
    return _u(g, pair[0], pair[1])


def _pick(g: torch.Generator, seq: Sequence[Any]) -> Any:
    return seq[int(torch.randint(len(seq), (), generator=g))]


def _bern(g: torch.Generator, p: float) -> bool:
    return float(torch.rand((), generator=g, dtype=torch.float64)) < float(p)


class _threads:
    """Run with ``n`` torch threads and restore the old count: the generator's image-sized
    element-wise work gains nothing from intra-op threads and suffers badly from them on a
    shared machine (measured 50x slower with 2 threads under load)."""

    def __init__(self, n: int = 1) -> None:
        self.n = n

    def __enter__(self) -> None:
        self.old = torch.get_num_threads()
        torch.set_num_threads(self.n)

    def __exit__(self, *exc) -> None:
        torch.set_num_threads(self.old)
