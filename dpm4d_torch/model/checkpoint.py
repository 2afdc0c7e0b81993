"""Project checkpoints of a :class:`DPMPoseEstimator`: tensors and plain data only.

The file is a ``torch.save`` of a dict of tensors, numbers, strings, lists and dicts, read
back with ``torch.load(weights_only=True)`` (no pickled classes). Layout::

    {"format": "dpm4d_torch.dpm", "version": 1,
     "mixture": {"state": {name: tensor}, "config": MixtureOfParts.config()},
     "backbone": {"name": "hog" | "hog_rgbd" | "conv" | class name, "kwargs": {...},
                  "state": {name: tensor}},
     "estimator": {"radius": [rx, ry] | int | None, "nms_overlap": float, "nms_variant": str},
     "skeleton": name | None, "extra": {...}}

Writes are atomic (temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path

import torch

from dpm4d_torch._validation import check_file
from dpm4d_torch.features.backbone import BACKBONES
from dpm4d_torch.io import atomic_path
from dpm4d_torch.model.dpm import DPMPoseEstimator, MixtureOfParts
from dpm4d_torch.model.skeleton import load_skeleton

__all__ = ["save_checkpoint", "load_checkpoint", "FORMAT"]

FORMAT = "dpm4d_torch.dpm"
_PLAIN = (type(None), bool, int, float, str)


def _plain(x, where: str):
    if isinstance(x, _PLAIN):
        return x
    if isinstance(x, (list, tuple)):
        return [_plain(v, where) for v in x]
    if isinstance(x, dict):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in x.items()}
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().clone()
    if hasattr(x, "item") and callable(x.item):  # numpy scalars
        return x.item()
    raise ValueError(f"{where}: {type(x).__name__} is not plain data (tensors, numbers, strings, lists, dicts)")


def _backbone_spec(bb) -> dict:
    name = next((k for k, c in BACKBONES.items() if type(bb) is c), type(bb).__name__)
    kwargs = {}
    for pname, par in inspect.signature(type(bb).__init__).parameters.items():
        if pname == "self" or par.kind in (par.VAR_POSITIONAL, par.VAR_KEYWORD):
            continue
        attr = "uses_depth" if pname == "use_depth" and not hasattr(bb, pname) else pname
        if hasattr(bb, attr):
            v = getattr(bb, attr)
            if isinstance(v, _PLAIN) or isinstance(v, (list, tuple)):
                kwargs[pname] = _plain(v, f"backbone.{pname}")
    return {"name": name, "kwargs": kwargs, "state": {k: v.detach().cpu().clone() for k, v in bb.state_dict().items()}}


def save_checkpoint(path: str | os.PathLike, estimator, extra: dict | None = None) -> None:
    """Write ``estimator`` (a :class:`dpm4d_torch.model.dpm.DPMPoseEstimator`) to ``path``.

    Args:
        path: output file (``.pt``); its folder must exist.
        estimator: the estimator (backbone + mixture + skeleton).
        extra: plain data to keep with it (e.g. the training config).

    Raises:
        ValueError: ``extra`` holds something that is not plain data; the folder is missing.
    """
    mix = estimator.mixture
    p = Path(path)
    if not p.parent.is_dir():
        raise ValueError(f"path: folder {p.parent} does not exist")
    blob = {
        "format": FORMAT,
        "version": 1,
        "mixture": {
            "state": {k: v.detach().cpu().clone() for k, v in mix.state_dict().items()},
            "config": _plain(mix.config(), "mixture.config"),
        },
        "backbone": _backbone_spec(estimator.backbone),
        "estimator": {
            "radius": None if estimator.radius is None else [int(r) for r in estimator.radius],
            "nms_overlap": float(estimator.nms_overlap),
            "depth_support": float(getattr(estimator, "depth_support", 0.0)),
            "nms_variant": str(estimator.nms_variant),
            "centre_offsets": None if getattr(estimator, "centre_offsets", None) is None else estimator.centre_offsets.clone(),
            "part_size_range": None if getattr(estimator, "part_size_range", None) is None else [float(v) for v in estimator.part_size_range],
        },
        "skeleton": getattr(estimator.skeleton, "name", estimator.skeleton if isinstance(estimator.skeleton, str) else None),
        "extra": _plain(extra or {}, "extra"),
    }
    with atomic_path(p) as tmp:
        torch.save(blob, tmp)


def load_checkpoint(path: str | os.PathLike):
    """Read a checkpoint written by :func:`save_checkpoint`.

    Returns:
        ``(estimator, extra)``: a :class:`DPMPoseEstimator` (parameters in the dtype they were
        saved in) and the ``extra`` plain data.

    Raises:
        ValueError: missing file, not a checkpoint of this kind, missing or inconsistent
            fields (named with the file).

    Example:
        >>> import tempfile
        >>> from dpm4d_torch.model import build_estimator
        >>> path = f"{tempfile.mkdtemp()}/model.pt"
        >>> save_checkpoint(path, build_estimator("dpm10", num_types=2), {"note": "example"})
        >>> est, extra = load_checkpoint(path)
        >>> est.mixture.num_parts, extra["note"]
        (10, 'example')
    """
    p = check_file(path, "path")
    try:
        blob = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{p}: not a readable dpm4d_torch checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"{p}: field 'format': expected {FORMAT!r} (not a dpm4d_torch estimator checkpoint)")
    try:
        mixd, bbd, estd = blob["mixture"], blob["backbone"], blob["estimator"]
        st, cfg = mixd["state"], mixd["config"]
        skeleton = blob.get("skeleton")
        sk = None
        if skeleton is not None:
            sk = load_skeleton(skeleton)
        mix = MixtureOfParts(
            cfg["parents"],
            st["filters"],
            st["biases"],
            st["springs"],
            st["anchors"],
            st["filter_index"],
            st["root_bias_index"],
            st["bias_index"],
            st["def_index"],
            sbin=cfg["sbin"],
            interval=cfg["interval"],
            thresh=cfg["thresh"],
            spring_layout=cfg["spring_layout"],
            groups={k: tuple(v) for k, v in cfg["groups"].items()},
            skeleton=sk,
            meta=cfg.get("meta") or {},
        )
        name = bbd["name"]
        if name not in BACKBONES:
            raise ValueError(f"field 'backbone.name': unknown backbone {name!r}")
        bb = BACKBONES[name](**bbd["kwargs"])
        bb.load_state_dict(bbd["state"])
        est = DPMPoseEstimator(
            bb, mix, sk, radius=estd["radius"], nms_overlap=estd["nms_overlap"], nms_variant=estd["nms_variant"],
            depth_support=float(estd.get("depth_support", 0.0)), centre_offsets=estd.get("centre_offsets"),
            part_size_range=estd.get("part_size_range"),
        )
    except KeyError as e:
        raise ValueError(f"{p}: missing field {e.args[0]!r}") from None
    except (ValueError, TypeError, RuntimeError) as e:
        raise ValueError(f"{p}: inconsistent checkpoint: {e}") from None
    return est, blob.get("extra", {})
