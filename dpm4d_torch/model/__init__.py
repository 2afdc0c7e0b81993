"""model: the mixture of parts (equation 2), its skeletons, checkpoints and loading.

* :mod:`.skeleton` — the part trees (``configs/skeleton/*.yaml``), parts from joints and back.
* :mod:`.dpm` — :class:`MixtureOfParts` (filters, biases, springs) and the estimator
  :class:`DPMPoseEstimator` (backbone + mixture + skeleton).
* :mod:`.checkpoint` — project checkpoints (tensors and plain data, ``weights_only`` loads).
* :mod:`.loading` — one loader of every entry point: a checkpoint or a published ``.mat``
  (above :mod:`dpm4d_torch.compat`, which builds on this package: import it as
  ``dpm4d_torch.model.loading``).
"""

from .checkpoint import FORMAT, load_checkpoint, save_checkpoint
from .dpm import FORBIDDEN, Detection, DPMPoseEstimator, MixtureOfParts, build_estimator, mixture_from_skeleton, tree_depths
from .skeleton import JointSet, Skeleton, flip_points, joints_from_parts, load_joint_set, load_skeleton, part_points

__all__ = [
    "MixtureOfParts",
    "DPMPoseEstimator",
    "Detection",
    "FORBIDDEN",
    "build_estimator",
    "mixture_from_skeleton",
    "tree_depths",
    "save_checkpoint",
    "load_checkpoint",
    "FORMAT",
    "Skeleton",
    "JointSet",
    "load_skeleton",
    "load_joint_set",
    "part_points",
    "joints_from_parts",
    "flip_points",
]
