"""One way to read a pose model from a file, for every entry point.

``load_estimator(path)`` takes what the project's commands are given as a model:

- a ``model.pt`` written by ``train.py`` (:func:`dpm4d_torch.model.checkpoint.load_checkpoint`;
  tensors and plain data only, ``torch.load(weights_only=True)``), its skeleton named in
  the file;
- a published pose-release ``*_model.mat`` (v1.3 / v1.4, :func:`dpm4d_torch.compat.pose_release.load_model`),
  an RGB model with a HOG backbone of its ``sbin``; its parts map to the CAD-60 joints
  through its skeleton (``configs/skeleton/parse26.yaml`` for the 26-part PARSE tree).

A ``.mat`` name or a MATLAB 5 header (the file starts with ``MATLAB``) is read as a
pose-release model, anything else as a checkpoint. ``shared:REL`` names ``dpm4d_torch.paths.shared_dir() / REL``. Used by
``python -m dpm4d_torch.detect``, ``eval.py`` (``evaluation.run``), ``python -m
dpm4d_torch.predict``, the real-photo check and the benchmarks.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from dpm4d_torch.model.checkpoint import load_checkpoint
from dpm4d_torch.model.skeleton import load_skeleton
from dpm4d_torch.paths import shared_dir

__all__ = ["load_estimator", "resolve_model_path", "is_pose_release_mat"]

_PARTS_TO_SKELETON = {26: "parse26", 18: "buffy18", 14: "dpm14", 10: "dpm10"}


def resolve_model_path(path: str | os.PathLike, argument: str = "checkpoint") -> Path:
    """``path`` as a file path: ``shared:REL`` in the shared folder, ``~`` expanded.

    Raises:
        ValueError: ``shared:`` while the shared folder is absent; no such file (both naming
            ``argument``).
    """
    s = os.fspath(path)
    if s.startswith("shared:"):
        root = shared_dir()
        if root is None:
            raise ValueError(f"{argument}: {s!r} names the shared folder, which is absent (set DPM4D_SHARED)")
        p = root / s[len("shared:"):]
    else:
        p = Path(s).expanduser()
    if not p.is_file():
        raise ValueError(f"{argument}: no such file: {p}")
    return p


def is_pose_release_mat(path: str | os.PathLike) -> bool:
    """True when the file is a MATLAB 5 ``.mat`` (its 128-byte header starts with ``MATLAB``)."""
    with open(path, "rb") as fh:
        return fh.read(6) == b"MATLAB"


def load_estimator(path: str | os.PathLike, cfg: Any | None = None, *,
                   argument: str = "checkpoint") -> tuple[Any, Any, dict]:
    """The estimator, its skeleton and a description of the model, from a file.

    Args:
        path: a ``model.pt`` or a pose-release ``.mat`` (see the module docstring);
            ``shared:REL`` allowed.
        cfg: unused (the config of a ``.pt`` travels in the file); kept so that callers
            holding an eval config can pass it.
        argument: the command-line argument or config key the path came from, for errors.

    Returns:
        ``(estimator, skeleton, info)``: a :class:`~dpm4d_torch.model.dpm.DPMPoseEstimator`
        (parameters in the dtype they were saved in: float64 for the published models), its
        :class:`~dpm4d_torch.model.skeleton.Skeleton`, and ``info`` plain data
        ``{"checkpoint": path, "kind": "model.pt" | "pose-release .mat", "skeleton": name}``.

    Raises:
        ValueError: no such file, not a model file of either kind, a checkpoint that names no
            skeleton (the path named).

    Example:
        >>> est, sk, info = load_estimator("shared:refdata/pose-release/v1.4/PARSE_model.mat")  # doctest: +SKIP
        >>> sk.name, info["kind"]  # doctest: +SKIP
        ('parse26', 'pose-release .mat')
    """
    p = resolve_model_path(path, argument)
    if p.suffix.lower() == ".mat" or is_pose_release_mat(p):
        from dpm4d_torch.compat.pose_release import load_model  # deferred: scipy (compat.pose_release), for .mat models only

        est = load_model(str(p)).to_estimator()
        sk = _skeleton_of(est)
        if sk is None:
            sk = load_skeleton(_PARTS_TO_SKELETON[int(est.mixture.num_parts)])
        return est, sk, {"checkpoint": str(p), "kind": "pose-release .mat", "skeleton": sk.name}

    est, extra = load_checkpoint(p)
    sk = _skeleton_of(est)
    if sk is None:
        extra = extra or {}
        name = extra.get("skeleton") or ((extra.get("config") or {}).get("model") or {}).get("skeleton")
        if name is None:
            raise ValueError(f"{argument}: {p} names no skeleton (neither the estimator nor its extra data)")
        sk = load_skeleton(name)
    elif isinstance(sk, str):
        sk = load_skeleton(sk)
    return est, sk, {"checkpoint": str(p), "kind": "model.pt", "skeleton": sk.name}


def _skeleton_of(est: Any) -> Any:
    return getattr(est, "skeleton", None) or getattr(getattr(est, "mixture", None), "skeleton", None)
