"""training: the latent-SVM training of a mixture of parts (paper section 2.1).

* :mod:`.positives` (warped, augmented positives), :mod:`.clustering` (part types),
  :mod:`.rigid` (stage 1's rigid templates), :mod:`.initial_model`;
* :mod:`.latent` (latent positives, hard negatives), :mod:`.negatives` (the bounded cache),
  :mod:`.examples`, :mod:`.latent_svm` (the objective and its solvers), :mod:`.structured`
  (wrong-pose constraints); :mod:`.visualize` (Figure 1's pictures);
* :mod:`.run` — the whole training from a config (:func:`dpm4d_torch.training.run.run`,
  ``python train.py``), and :mod:`.distributed` (torchrun).

``run`` names the submodule here; the function is ``training.run.run``.
"""

from .positives import (
    augment_example,
    background_boxes,
    box_iou,
    box_size_from_joints,
    crop_inside,
    DEFAULT_ANGLES,
    flip_example,
    label_placement,
    occlude_lower_body,
    overlap_masks,
    pad_beyond_frame,
    part_boxes,
    rotate_example,
    warp_crop,
)
from .clustering import (
    cluster_part_types,
    cooccurrence,
    init_anchors,
    kmeans,
    KMeansResult,
    part_offsets,
    PartTypes,
    round_half_away,
    SPRING_INIT,
)
from .rigid import train_rigid_templates
from .initial_model import initial_mixture
from .examples import (
    crop_configurations,
    ExampleBank,
    LinearExamples,
    pad_crops,
    recrop_configuration,
    score_batch,
)
from .latent import best_configurations, hard_negatives, latent_positives, MASKED, most_violated, specialise
from .negatives import HardNegativeCache, random_placements
from .latent_svm import (
    dual_coordinate_descent,
    DualSettings,
    full_batch_round,
    FullBatchSettings,
    hinge_loss,
    objective,
    positive_threshold,
    project_springs_,
    regularizer,
    sgd_round,
    SGDSettings,
    slack_hinge,
)
from .structured import pair_hinge, PoseConstraints, StructuredSettings
from .visualize import (
    glyph_stencils,
    hog_glyphs,
    save_image,
    template_picture,
    templates_picture,
    tree_layout,
    tree_picture,
)
from .run import features_for_model, STATE_FILE

__all__ = [
    "box_size_from_joints",
    "part_boxes",
    "box_iou",
    "flip_example",
    "rotate_example",
    "augment_example",
    "label_placement",
    "overlap_masks",
    "background_boxes",
    "warp_crop",
    "crop_inside",
    "pad_beyond_frame",
    "occlude_lower_body",
    "DEFAULT_ANGLES",
    "KMeansResult",
    "PartTypes",
    "kmeans",
    "part_offsets",
    "cluster_part_types",
    "cooccurrence",
    "init_anchors",
    "round_half_away",
    "SPRING_INIT",
    "train_rigid_templates",
    "initial_mixture",
    "crop_configurations",
    "recrop_configuration",
    "ExampleBank",
    "LinearExamples",
    "pad_crops",
    "score_batch",
    "latent_positives",
    "hard_negatives",
    "most_violated",
    "best_configurations",
    "specialise",
    "MASKED",
    "HardNegativeCache",
    "random_placements",
    "hinge_loss",
    "regularizer",
    "objective",
    "project_springs_",
    "SGDSettings",
    "sgd_round",
    "FullBatchSettings",
    "full_batch_round",
    "slack_hinge",
    "DualSettings",
    "dual_coordinate_descent",
    "positive_threshold",
    "StructuredSettings",
    "PoseConstraints",
    "pair_hinge",
    "glyph_stencils",
    "hog_glyphs",
    "template_picture",
    "templates_picture",
    "tree_layout",
    "tree_picture",
    "save_image",
    "features_for_model",
    "STATE_FILE",
]
