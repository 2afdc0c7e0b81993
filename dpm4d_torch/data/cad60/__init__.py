"""CAD-60 (Cornell Activity Dataset) reader and writer, in the format of
``shared/refdata/cad60/FORMAT.md``.

Layout of a root (``dataK`` = subject K; ``PersonK`` is accepted too)::

    ROOT/camera.json                 optional rig (geometry.camera.save_rig); else CAD-60's
    ROOT/dataK/activityLabel.txt     "<id>,<activity>," per line, optional last line "END"
    ROOT/dataK/<id>.txt              skeleton: one line per frame, 171 numbers + ",", "END"
    ROOT/dataK/<id>/RGB_<n>.png      320x240 (or the rig's RGB size), 3-channel 8-bit
    ROOT/dataK/<id>/Depth_<n>.png    the depth camera's size, 1 channel, 16-bit mm or 8-bit
    ROOT/dataK/<id>/Mask_<n>.png     optional (our extension): 1 channel 8-bit, >0 = person,
                                     in the depth image's frame (the synthetic set writes it)

Skeleton line (0-based columns of the 171 values): frame = 0; for joint j = 1..11:
orientation (3x3 row-major) at 1+14(j-1) .. 9+14(j-1), its confidence at 10+14(j-1),
x, y, z at 11+14(j-1) .. 13+14(j-1), position confidence at 14+14(j-1); for j = 12..15:
x, y, z at 155+4(j-12) .. 157+4(j-12), confidence at 158+4(j-12). Millimetres, sensor
frame with **y up** in the file: the reader negates y (and conjugates the orientations by
``diag(1, -1, 1)``) so that items are in the project's frame (x right, y down, z forward);
the writer undoes it. The joints are in the *depth* camera's frame (what the sensor's
skeleton tracker reports); ``joints_2d`` is their projection into the RGB image through the
rig (``rgb.project(rgb_from_depth @ p)``); for CAD-60 both cameras are
``cad60_perspective()`` (FORMAT.md model B) and the extrinsic is the identity.

Depth PNG units: 16-bit PNGs are millimetres; 8-bit PNGs are taken as Cornell's tool wrote
them, ``png = min(255, mm * 255 / 20000)``, i.e. ``mm = png * 20000 / 255`` — FORMAT.md
flags both the bit depth and this scale as unverified, so ``depth_scale`` (mm per PNG unit,
applied to any bit depth) overrides it and ``estimate_depth_scale`` fits it from the skeleton.

The package's modules: :mod:`.text` (skeleton lines, activity labels, the format's
constants), :mod:`.png` (image headers and reading), :mod:`.dataset` (the reader) and
:mod:`.writer`.
"""

from __future__ import annotations

from dpm4d_torch.data.cad60.text import (  # noqa: F401  (the names callers and tests import from here)
    _check_values,
    _columns,
    DEPTH_8BIT_MM_PER_UNIT,
    _FLIP_Y,
    _fmt,
    format_skeleton_line,
    JOINT_NAMES,
    MAX_ABS_VALUE,
    MAX_FRAME,
    NUM_FIELDS,
    NUM_JOINTS,
    _ORI_COLS,
    _ORI_CONF_COLS,
    ORIENTED_JOINTS,
    ORTHONORMAL_TOL,
    parse_activity_labels,
    parse_skeleton_file,
    parse_skeleton_line,
    _POS_COLS,
    _POS_CONF_COLS,
    _text_lines,
    _TORSO,
    _VIDEO_ID,
)
from dpm4d_torch.data.cad60.png import (  # noqa: F401
    _check_png,
    _PNG_CHANNELS,
    _png_header,
    _PNG_SIG,
    _read_png,
)
from dpm4d_torch.data.cad60.dataset import (  # noqa: F401
    CAD60Dataset,
    estimate_depth_scale,
    _Frame,
    _line_of,
    _subject_dir,
)
from dpm4d_torch.data.cad60.writer import (  # noqa: F401
    _as_numpy,
    CAD60Writer,
)


__all__ = [
    "JOINT_NAMES",
    "ORIENTED_JOINTS",
    "NUM_JOINTS",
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
]
