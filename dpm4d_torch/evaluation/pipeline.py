"""Algorithm 1 of the paper: :mod:`dpm4d_torch.pipeline` (the level above the domains it
composes), its names importable from here too."""

from dpm4d_torch.pipeline import (  # noqa: F401
    FramePoses,
    Lifter,
    PosePipeline,
    align_depth,
    estimate_poses,
    is_registered,
    joints_from_detections,
    segment_depth,
)
from dpm4d_torch.pipeline import __all__  # noqa: F401
