"""data: the data sets, as ``(B, C, H, W)`` frames with joint labels.

* :mod:`.cad60` — the Cornell CAD-60 layout (reader :class:`CAD60Dataset`, writer, skeleton
  lines); joint names :data:`JOINT_NAMES` (:mod:`dpm4d_torch.joints`).
* :mod:`.synthetic` — Kinect-like RGB-D people generated in CAD-60 layout.
* :mod:`.coco`, :mod:`.mpii`, :mod:`.photos` — RGB photo sets (person crops) for RGB models.
* :mod:`.joint_maps` — other data sets' joints mapped to CAD-60's.
* :mod:`.negatives` — person-free frames and photos for hard-negative mining.
* :mod:`.clutter` — generated dead-leaves clutter images (negatives that ship with the code).
"""

from .cad60 import (
    CAD60Dataset,
    CAD60Writer,
    DEPTH_8BIT_MM_PER_UNIT,
    estimate_depth_scale,
    format_skeleton_line,
    JOINT_NAMES,
    MAX_ABS_VALUE,
    MAX_FRAME,
    NUM_FIELDS,
    ORIENTED_JOINTS,
    ORTHONORMAL_TOL,
    parse_activity_labels,
    parse_skeleton_file,
    parse_skeleton_line,
)
from .clutter import clutter_image, clutter_images
from .coco import COCOKeypointsDataset, parse_coco_keypoints
from .joint_maps import find_joint_map, JOINT_MAP_DIR, JointMap, load_joint_map
from .mpii import MPIIDataset, parse_mpii
from .negatives import NegativeFrames, NegativePhotos, PHOTO_SUFFIXES
from .photos import (
    crop_box,
    crop_person,
    DEFAULT_HEIGHT,
    DEFAULT_MARGIN,
    find_annotation_file,
    is_number,
    PersonCrops,
    PersonLabel,
    read_json,
    read_photo,
    usable_people,
)
from .synthetic import (
    activity_motion,
    check_dataset_root,
    ensure_dataset,
    generate_dataset,
    generate_video,
    kinect_depth,
    load_generator_config,
    make_rig,
    make_room,
    make_subject,
    MANIFEST,
    render_room,
    Room,
    SyntheticSubject,
    SyntheticVideo,
)

__all__ = [
    "JOINT_NAMES",
    "ORIENTED_JOINTS",
    "NUM_FIELDS",
    "DEPTH_8BIT_MM_PER_UNIT",
    "MAX_ABS_VALUE",
    "MAX_FRAME",
    "ORTHONORMAL_TOL",
    "CAD60Dataset",
    "CAD60Writer",
    "parse_activity_labels",
    "parse_skeleton_line",
    "format_skeleton_line",
    "parse_skeleton_file",
    "estimate_depth_scale",
    "parse_coco_keypoints",
    "COCOKeypointsDataset",
    "JOINT_MAP_DIR",
    "JointMap",
    "load_joint_map",
    "find_joint_map",
    "parse_mpii",
    "MPIIDataset",
    "NegativeFrames",
    "NegativePhotos",
    "PHOTO_SUFFIXES",
    "clutter_image",
    "clutter_images",
    "PersonLabel",
    "PersonCrops",
    "crop_box",
    "crop_person",
    "read_photo",
    "usable_people",
    "read_json",
    "find_annotation_file",
    "is_number",
    "DEFAULT_HEIGHT",
    "DEFAULT_MARGIN",
    "MANIFEST",
    "load_generator_config",
    "SyntheticSubject",
    "Room",
    "make_subject",
    "make_room",
    "make_rig",
    "activity_motion",
    "render_room",
    "kinect_depth",
    "SyntheticVideo",
    "generate_video",
    "generate_dataset",
    "ensure_dataset",
    "check_dataset_root",
]
