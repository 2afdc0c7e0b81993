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
"""
