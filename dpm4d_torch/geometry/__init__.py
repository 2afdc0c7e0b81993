"""geometry: camera models, rigid transforms and depth-to-RGB registration (paper §2.3.2)."""

from .camera import (
    AffineProjection,
    CameraRig,
    PinholeCamera,
    cad60_affine,
    cad60_perspective,
    cad60_rig,
    camera_from_dict,
    load_rig,
    save_rig,
)
from .registration import depth_to_points, register_depth, splat_depth
from .rigid import invert_transform, make_transform, rotation_about_axis, transform_points

__all__ = [
    "AffineProjection",
    "CameraRig",
    "PinholeCamera",
    "cad60_affine",
    "cad60_perspective",
    "cad60_rig",
    "camera_from_dict",
    "load_rig",
    "save_rig",
    "depth_to_points",
    "register_depth",
    "splat_depth",
    "invert_transform",
    "make_transform",
    "rotation_about_axis",
    "transform_points",
]
