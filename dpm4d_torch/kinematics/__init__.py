"""kinematics: the articulated body and its DH kinematics (paper §2.4-2.5, Algorithm 1 lines 11-12).

* :mod:`.dh` — batched forward kinematics of a 6-joint DH limb (eqs. 7-8), the
  pytorch-kinematics chain of a DH table.
* :mod:`.ik` — closed-form inverse kinematics (eqs. 9-16, corrected), branches, reach flags.
* :mod:`.body` — :class:`~.body.BodyModel` (``configs/body/*.yaml``): torso, four limbs,
  limits, sampling, ``pose`` in CAD-60 joint order.
* :mod:`.polisphere` — spheres along the body, depth/overlay rendering, collisions.
* :mod:`.lifting` — 2-D parts + depth -> 3-D joints, elbows/knees by IK scored by depth.
* :mod:`.limb_lengths` — per-subject link lengths over a video.
* :mod:`.surface_offsets` — a body config's surface offsets fitted to a model's lifted joints
  on labelled frames (``python -m dpm4d_torch.evaluation.surface_offsets`` writes it).

Each module's public names are exported here (``from dpm4d_torch.kinematics import lift_pose``).
"""

from .dh import build_chain, ChainPoints, DH_COLUMNS, dh_matrices, forward_kinematics, limb_chains, sub_chain
from .ik import (
    check_ik_structure,
    elbow_circle_radius,
    IKResult,
    inverse_kinematics,
    orientation_ik,
    position_ik,
    refine_position_ik,
    swivel_angle,
)
from .body import apply_swivel, axis_angle_matrix, body_config_path, BodyModel, LIMBS, load_body
from .polisphere import (
    articulation_colours,
    body_polisphere_spec,
    body_spheres,
    collision_pairs,
    collisions,
    load_polisphere_layout,
    load_polisphere_spec,
    overlay,
    part_colours,
    PART_NAMES,
    polisphere_layout_path,
    polisphere_spec,
    PolisphereBody,
    PolisphereHits,
    PolisphereRender,
    PolisphereSpec,
    render,
    render_depth,
    render_hits,
    shade,
    sphere_boxes,
)
from .lifting import (
    KinematicLifter,
    lift_joints,
    lift_points,
    lift_pose,
    LiftingSettings,
    LiftResult,
    load_lifting_settings,
    make_lifter,
    robust_depth,
    smooth_choices,
    sphere_evidence_cost,
    torso_frame,
)
from .limb_lengths import LimbLengthEstimator
from .surface_offsets import fit_surface_offsets, fitted_body_config, TORSO_GROUPS

__all__ = [
    "fit_surface_offsets",
    "fitted_body_config",
    "TORSO_GROUPS",
    "dh_matrices",
    "forward_kinematics",
    "build_chain",
    "limb_chains",
    "sub_chain",
    "ChainPoints",
    "DH_COLUMNS",
    "IKResult",
    "check_ik_structure",
    "position_ik",
    "orientation_ik",
    "inverse_kinematics",
    "swivel_angle",
    "elbow_circle_radius",
    "refine_position_ik",
    "LIMBS",
    "BodyModel",
    "load_body",
    "body_config_path",
    "axis_angle_matrix",
    "apply_swivel",
    "PART_NAMES",
    "PolisphereSpec",
    "PolisphereBody",
    "PolisphereRender",
    "polisphere_spec",
    "load_polisphere_spec",
    "load_polisphere_layout",
    "polisphere_layout_path",
    "body_polisphere_spec",
    "body_spheres",
    "sphere_boxes",
    "render",
    "render_hits",
    "PolisphereHits",
    "render_depth",
    "shade",
    "overlay",
    "part_colours",
    "articulation_colours",
    "collision_pairs",
    "collisions",
    "LiftingSettings",
    "LiftResult",
    "robust_depth",
    "lift_points",
    "torso_frame",
    "sphere_evidence_cost",
    "lift_pose",
    "smooth_choices",
    "lift_joints",
    "KinematicLifter",
    "make_lifter",
    "load_lifting_settings",
    "LimbLengthEstimator",
]
