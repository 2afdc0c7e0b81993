"""inference: detection with a mixture of parts (equations 2-4).

* :mod:`.convolution` — part filter responses; :mod:`.distance_transform` — the generalised
  distance transform of the springs (:func:`dpm4d_torch.inference.distance_transform.distance_transform`);
  :mod:`.message_passing` — messages up the tree, deepest level first; :mod:`.detect` —
  root scores, backtracking and part boxes; :mod:`.nms` — non-maximum suppression
  (:func:`dpm4d_torch.inference.nms.nms`); :mod:`.kernels` — the fused loops' switch;
  :mod:`.part_size` — a detection's part box side in mm through the depth (the size gate);
  :mod:`.parts_on_depth` — the cells where a part may lie on the segmented depth;
  :mod:`.occluded_parts` — a part behind a nearer surface scored by the springs.

``distance_transform`` and ``nms`` name submodules here; their functions are
``inference.distance_transform.distance_transform`` and ``inference.nms.nms``.
"""

from .convolution import filter_responses, pyramid_responses
from .distance_transform import (
    DTStats,
    packed_argmax_at,
    packed_distance_transform,
    packed_distance_transform_values,
    PackedCanvas,
    window_radii,
)
from .message_passing import child_cells, MessageTrace, pass_messages, repass_messages
from .detect import backtrack, detect_pyramid, pack_masks, part_boxes, part_responses, RawDetections
from .nms import part_overlaps, VARIANT_CAPS
from .part_size import check_size_range, depth_at_points, detection_part_size_mm, size_gate
from .parts_on_depth import parts_on_depth_masks, PARTS_ON_DEPTH, PARTS_ON_DEPTH_JOINTS
from .occluded_parts import occluder_masks, raise_occluded, OCCLUDED_FLOOR, OCCLUDED_JOINTS, OCCLUDED_MARGIN
from .kernels import best_child, compiled_enabled, use_compiled, warm_up, window_max, window_size

__all__ = [
    "filter_responses",
    "pyramid_responses",
    "packed_distance_transform",
    "packed_distance_transform_values",
    "packed_argmax_at",
    "window_radii",
    "PackedCanvas",
    "DTStats",
    "MessageTrace",
    "pass_messages",
    "repass_messages",
    "child_cells",
    "RawDetections",
    "part_responses",
    "backtrack",
    "part_boxes",
    "detect_pyramid",
    "pack_masks",
    "VARIANT_CAPS",
    "part_overlaps",
    "window_max",
    "window_size",
    "best_child",
    "use_compiled",
    "compiled_enabled",
    "warm_up",
    "depth_at_points",
    "detection_part_size_mm",
    "check_size_range",
    "size_gate",
    "parts_on_depth_masks",
    "PARTS_ON_DEPTH",
    "PARTS_ON_DEPTH_JOINTS",
    "occluder_masks",
    "raise_occluded",
    "OCCLUDED_FLOOR",
    "OCCLUDED_MARGIN",
    "OCCLUDED_JOINTS",
]
