"""segmentation: MSER person foreground of depth maps (paper §2.2, eqs. 5-6)."""

from .foreground import segment_depth
from .mser import MSERSegmenter, MSERSettings, apply_mask, foreground_mask, mask_iou

__all__ = ["MSERSegmenter", "MSERSettings", "apply_mask", "foreground_mask", "mask_iou", "segment_depth"]
