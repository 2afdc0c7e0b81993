"""Joint maps: a labelled dataset's keypoints -> one of the project's joint sets.

A joint map is data, ``configs/data/joint_maps/<name>.yaml``::

    name: coco17
    target: cad60                    # configs/skeleton/joint_sets/<target>.yaml
    source: [nose, left_eye, ...]    # the dataset's K keypoint names, in its order
    joints:                          # every target joint: {source keypoint: weight} or null
      LEFT_SHOULDER: {left_shoulder: 1}
      NECK: {left_shoulder: 1/2, right_shoulder: 1/2}
      ...

Each target joint is a weighted mean of source keypoints (weights positive, summing to 1,
written as numbers or ``a/b``, the skeleton files' rule), labelled only where every
keypoint it uses is labelled; ``null`` where the dataset has nothing for it. The YAML is
read once into a ``(J, K)`` float64 weight matrix; :meth:`JointMap.apply` then works on
tensors only.

Example:
    >>> jm = load_joint_map("coco17")
    >>> jm.target.name, jm.num_source, jm.weights.shape
    ('cad60', 17, torch.Size([15, 17]))
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.model.skeleton import JointSet, _read_yaml, _resolve, _weights_table, load_joint_set
from dpm4d_torch.paths import config_dir

__all__ = ["JOINT_MAP_DIR", "JointMap", "load_joint_map", "find_joint_map"]

JOINT_MAP_DIR = config_dir() / "data" / "joint_maps"


@dataclass(frozen=True, eq=False)
class JointMap:
    """A dataset's keypoints mapped to a joint set (flattened, immutable).

    Attributes:
        name: the map's name (``coco17``, ``mpii16``, ``jhmdb15``).
        source: ``(K,)`` the dataset's keypoint names, in its order.
        target: the :class:`~dpm4d_torch.model.skeleton.JointSet` mapped to (``cad60``).
        weights: ``(J, K)`` float64; row ``j`` sums to 1, or is all zero where unavailable.
        available: ``(J,)`` bool, target joints the dataset can give.
        path: the YAML file it was read from.
    """

    name: str
    source: tuple[str, ...]
    target: JointSet
    weights: torch.Tensor
    available: torch.Tensor
    path: Path | None = None

    @property
    def num_source(self) -> int:
        return len(self.source)

    def apply(self, keypoints: torch.Tensor, labelled: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Target joints from source keypoints.

        Args:
            keypoints: ``(N, K, 2)`` floating, pixels (0-based, x right, y down); values at
                unlabelled keypoints are ignored (NaN allowed there).
            labelled: ``(N, K)`` bool.

        Returns:
            ``(joints (N, J, 2), visible (N, J) bool)``, same dtype as ``keypoints``; a joint
            is visible where it is available and all its keypoints are labelled, NaN elsewhere.
        """
        keypoints = check_tensor(keypoints, "keypoints", ["N", self.num_source, 2], floating=True, nonempty=False)
        labelled = check_tensor(labelled, "labelled", [keypoints.shape[0], self.num_source], dtypes=[torch.bool],
                                nonempty=False)
        w = self.weights.to(device=keypoints.device)
        uses = w > 0  # (J, K)
        # a joint is visible where none of the keypoints it uses is unlabelled
        missing = (~labelled).to(torch.float64) @ uses.to(torch.float64).T  # (N, J) exact small integers
        visible = (missing == 0) & self.available.to(keypoints.device)
        kp = torch.where(labelled[..., None], keypoints.to(torch.float64), torch.zeros((), dtype=torch.float64))
        # weighted mean term by term in source order (no matmul: same sums on every CPU)
        joints = torch.zeros(keypoints.shape[0], w.shape[0], 2, dtype=torch.float64, device=keypoints.device)
        for k in range(self.num_source):
            col = w[:, k]
            if bool((col > 0).any()):
                joints = joints + col[None, :, None] * kp[:, k : k + 1, :]
        joints = torch.where(visible[..., None], joints, torch.full((), float("nan"), dtype=torch.float64))
        return joints.to(keypoints.dtype), visible


@lru_cache(maxsize=None)
def _load_cached(path: str) -> JointMap:
    p = Path(path)
    data = _read_yaml(p)
    source = data.get("source")
    if not isinstance(source, list) or not source or not all(isinstance(s, str) for s in source):
        raise ValueError(f"{p}: field 'source' must be a non-empty list of keypoint names")
    if len(set(source)) != len(source):
        dup = next(s for s in source if source.count(s) > 1)
        raise ValueError(f"{p}: source: keypoint {dup!r} listed twice")
    target = data.get("target")
    if not isinstance(target, str):
        raise ValueError(f"{p}: field 'target' must name a joint set (e.g. cad60)")
    try:
        js = load_joint_set(target)
    except ValueError as e:
        raise ValueError(f"{p}: target: {e}") from None
    w, ok = _weights_table(data.get("joints"), js.names, tuple(source), f"{p}: joints", "joint", "keypoint", True)
    return JointMap(name=str(data.get("name", p.stem)), source=tuple(source), target=js, weights=w, available=ok, path=p)


def load_joint_map(name_or_path: str | Path | JointMap) -> JointMap:
    """Load a joint map: a name in ``configs/data/joint_maps/`` or a path to such a YAML file.

    Raises:
        ValueError: unknown name, missing file, unknown target joint set, joint or keypoint
            names, weights not summing to 1; the message names the file and the field.
    """
    if isinstance(name_or_path, JointMap):
        return name_or_path
    return _load_cached(str(_resolve(name_or_path, JOINT_MAP_DIR, "joint_map").resolve()))


def find_joint_map(names: Sequence[str], where: str = "keypoints") -> JointMap:
    """The joint map in ``configs/data/joint_maps/`` whose ``source`` is exactly ``names``.

    Raises:
        ValueError: naming ``where`` when no map (or more than one) lists these keypoints.
    """
    names = tuple(str(n) for n in names)
    hits = [m for m in (load_joint_map(p) for p in sorted(JOINT_MAP_DIR.glob("*.yaml"))) if m.source == names]
    if len(hits) != 1:
        known = {m.name: len(m.source) for m in (load_joint_map(p) for p in sorted(JOINT_MAP_DIR.glob("*.yaml")))}
        what = "no joint map lists" if not hits else f"{len(hits)} joint maps list"
        raise ValueError(f"{where}: {what} these {len(names)} keypoints {list(names)} in this order; "
                         f"known maps (keypoints): {known}; give one with joint_map=NAME or a YAML path")
    return hits[0]
