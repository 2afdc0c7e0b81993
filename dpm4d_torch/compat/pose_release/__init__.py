"""The published Yang & Ramanan pose-release code's conventions, as a thin adapter.

numpy arrays, H x W x C float64 images, 1-based indices where the reference is 1-based.
Each submodule is a thin layer over the torch core of the package.
"""
from dpm4d_torch.compat.pose_release.nms import nms  # noqa: F401  (skeleton/metrics)
from dpm4d_torch.compat.pose_release.models import load_model, save_model  # noqa: F401  (inference)
from dpm4d_torch.compat.pose_release.detection import detect_fast, shiftdt  # noqa: F401  (inference)
from dpm4d_torch.compat.pose_release.features import featpyramid, features, reduce, resize  # noqa: F401  (features)
