"""Features: what the part filters of equation 2 are applied to.

- ``hog``: the reference's 32-d Felzenszwalb HOG (``hog``, ``gradients``, ``hog_levels``),
  differentiable; image gradients from ``kornia.filters.spatial_gradient``.
- ``frontend``: the learnable image front-end of the ``hog_learned`` backbone.
- ``resample``: the reference's area-averaging ``resize`` and 5-tap ``reduce``.
- ``depth``: depth HOG with hole filling/masking, hole-aware resampling.
- ``atlas``: all pyramid levels of HOG in one batched canvas (used by the HOG backbones).
- ``backbone``: ``Backbone`` and ``HogBackbone`` / ``HogRGBDBackbone`` / ``HogLearnedBackbone`` /
  ``ConvBackbone``.
- ``pyramid``: the padded ``feature_pyramid`` for any backbone.
- ``scratch``: the per-thread scratch memory of the pyramids (``clear_scratch``).

``hog`` names the submodule here; the function is ``features.hog.hog``.
"""

from .hog import gradients, HOG, hog_cells, hog_from_gradients, hog_levels, NUM_FEATURES, TRUNCATION_CHANNEL
from .depth import (
    DEFAULT_DEPTH_SCALE,
    depth_gradients,
    depth_hog,
    DepthHOG,
    fill_holes,
    missing_fraction,
    reduce_depth,
    resize_depth,
)
from .resample import reduce, Reduce, reduce_size, reduce_table, resize, Resize, resize_size, resize_table
from .backbone import (
    Backbone,
    BACKBONES,
    build_backbone,
    ConvBackbone,
    HogBackbone,
    HogLearnedBackbone,
    HogRGBDBackbone,
)
from .pyramid import (
    example_levels,
    feature_pyramid,
    FeaturePyramid,
    level_image_scales,
    level_sizes,
    num_levels,
    pad_features,
    PyramidBuilder,
)
from .frontend import front_end, ImageFrontEnd
from .atlas import (
    clear_scratch,
    hog_bands,
    hog_canvas,
    hog_graph,
    Layout,
    make_layout,
    native_hog,
    needs_graph,
    orientation_bins,
    orientation_bins_scan,
    paste,
)
from .scratch import thread_local, Workspace

__all__ = [
    "hog_cells",
    "gradients",
    "hog_from_gradients",
    "hog_levels",
    "HOG",
    "NUM_FEATURES",
    "TRUNCATION_CHANNEL",
    "DEFAULT_DEPTH_SCALE",
    "fill_holes",
    "depth_gradients",
    "depth_hog",
    "resize_depth",
    "reduce_depth",
    "missing_fraction",
    "DepthHOG",
    "resize",
    "reduce",
    "resize_size",
    "reduce_size",
    "resize_table",
    "reduce_table",
    "Resize",
    "Reduce",
    "Backbone",
    "HogBackbone",
    "HogRGBDBackbone",
    "HogLearnedBackbone",
    "ConvBackbone",
    "BACKBONES",
    "build_backbone",
    "FeaturePyramid",
    "example_levels",
    "feature_pyramid",
    "num_levels",
    "level_image_scales",
    "level_sizes",
    "pad_features",
    "PyramidBuilder",
    "front_end",
    "ImageFrontEnd",
    "Layout",
    "make_layout",
    "orientation_bins",
    "orientation_bins_scan",
    "hog_bands",
    "hog_canvas",
    "hog_graph",
    "needs_graph",
    "native_hog",
    "paste",
    "clear_scratch",
    "Workspace",
    "thread_local",
]
