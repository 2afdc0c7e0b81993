"""data."""

from .cad60 import JOINT_NAMES, CAD60Dataset, CAD60Writer, estimate_depth_scale  # noqa: F401
