"""data."""

from .cad60 import JOINT_NAMES, CAD60Dataset, CAD60Writer, estimate_depth_scale  # noqa: F401
from .coco import COCOKeypointsDataset, parse_coco_keypoints  # noqa: F401
from .joint_maps import JointMap, find_joint_map, load_joint_map  # noqa: F401
from .mpii import MPIIDataset, parse_mpii  # noqa: F401
from .negatives import NegativeFrames, NegativePhotos  # noqa: F401
from .photos import PersonCrops, PersonLabel, crop_person  # noqa: F401
