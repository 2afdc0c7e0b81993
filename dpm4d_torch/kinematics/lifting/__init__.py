"""Lines 11-12 of Algorithm 1: detected 2-D parts + registered depth -> 3-D body by DH IK.

Per frame (everything batched over frames and the four limbs):

1. **Lift** each detected part that the body's ends need (HEAD, NECK, TORSO, shoulders,
   hands, hips, feet; CAD-60 order) to 3-D: a robust depth in a window around the pixel
   (:func:`robust_depth`: valid readings only, the nearer mode preferred, so holes and
   background behind a thin limb do not matter), back-projected through the camera, then
   pushed further along the ray by the body's ``surface_offset`` of that joint (depth sees
   the surface; the joint lies inside the body).
2. **Torso frame** from the lifted shoulders and hips (x = the person's left, y towards the
   feet, z = chest to back; the body model's torso frame), which fixes each limb's DH base
   frame (:class:`~dpm4d_torch.kinematics.body.BodyModel`).
3. **IK** per limb (:mod:`~dpm4d_torch.kinematics.ik`, eqs. 9-11): the hand / foot is the
   target, giving the plain DH elbow of each elbow branch; the arm's remaining freedom,
   the swivel about the shoulder-hand line (the circle of elbows of radius
   ``a2·a3·sin(q3)/|hand - shoulder|``), is sampled over the body's swivel limits for both
   branches, and candidates whose angles break the joint limits are dropped.
4. **Evidence**: each candidate limb is turned into its polisphere spheres
   (:func:`~dpm4d_torch.kinematics.polisphere.body_spheres`, the synthetic engineer's
   layout) and every sphere's front depth is compared with the observed depth at its
   projected centre (:func:`sphere_evidence_cost`): spheres in free space in front of the
   observed surface, or projecting onto background, cost much; spheres behind the observed
   surface (occluded) cost little, spheres on the surface earn a small reward. Because the
   lifted shoulder/hip and hand/foot depths are uncertain (the joint lies an unknown
   distance behind the visible surface), the search also moves each end along its viewing
   ray (``base_depth_search`` / ``depth_search`` mm): one joint grid of branch x swivel x
   base depth x end depth, then a finer grid around the cheapest candidate. An arm whose
   spheres sink into the torso's (the polisphere collision test) costs its penetration
   (``collision_weight``).
5. **Output**: the 15 CAD-60 joints in 3-D (elbows/knees from IK) and their projections,
   the 24 joint angles with a mask of which of them the input determines, and per limb a
   flag and a reason string.

**Video** (``sequence`` keys, frames in time order, ``temporal_weight > 0``): the branch x
swivel choice of one video's frames is made jointly, a Viterbi over the coarse candidates
(:func:`smooth_choices`) with a robust cost on the change of the elbow/knee relative to the
shoulder/hip between frames; :class:`KinematicLifter` carries the last frame's choice into
its next call. The evaluation pipeline passes ``(subject, video)`` keys.

A limb whose shoulder/hip or hand/foot is missing (NaN) or outside the image, or whose
shoulder/hip has no valid depth around it, or one of them lifted **off the body** (its depth
puts it more than ``far_depth`` mm beyond what its limb, or the torso, can reach along its
viewing ray: a reading of the wall behind or of an object before it), is **not inferred**:
its elbow/knee and angles are NaN (its off-body joint too) and the reason says why; its 2-D
elbow/knee follows ``mid_2d_fallback``. No joint far from the detected body is output, and
a joint placed here that projects outside the image is NaN in 2-D (not visible), never
clamped to the border. A hand/foot without valid depth in its window is lifted again
with the wider ``retry_window``; one without any reading even then (hidden behind an
occluder that segmentation removed, e.g. legs behind a box) is searched along its viewing
ray (``occluded_ends="search"``, the default): the limb is not inferred (no end, no angles:
never a made-up joint), but where the upper arm / thigh is seen on the observed surface the
elbow/knee it places is given (``partial``, with the reason); ``"none"`` gives nothing, and
``"base"`` places the end at its shoulder's/hip's depth (an assumed depth, the reason says so). A target beyond reach is clamped (eq. 10's ``D`` to [-1, 1]): the elbow lies on the
shoulder -> hand ray, the limb is flagged ``reachable = False`` but inferred.

**The 24 angles** (``q (B, 4, 6)``, ``q_determined (B, 4, 6)``): q1..q3 of every inferred
limb come from IK. The wrist/ankle angles q4..q6 need the hand's / foot's orientation, which
2-D parts do not give: they are NaN and marked not determined (no rest value is made up),
unless ``end_rotations`` (all three) or ``end_directions`` (a hand-tip / toe direction: q4 and
q5; the roll q6 stays NaN) are passed.

Units and frames: pixels 0-based (x right, y down); depth mm (0 = no reading), registered
to the camera that ``camera`` describes; 3-D points mm in that camera's frame (x right,
y down, z forward).

The package, one concept a module:

* :mod:`.settings` — :class:`LiftingSettings`, :func:`load_lifting_settings`;
* :mod:`.result` — :class:`LiftResult` and the reason strings;
* :mod:`.depth` — :func:`robust_depth`, :func:`lift_points` (step 1);
* :mod:`.torso` — :func:`torso_frame`, the torso's length, shoulders/hips lifted onto it (step 2);
* :mod:`.evidence` — :func:`sphere_evidence_cost`, the collision and detected-part costs (step 4);
* :mod:`.search` — the candidate limbs and the coarse-to-fine search (steps 3-4);
* :mod:`.temporal` — :func:`smooth_choices` (the video path);
* :mod:`.pose` — :func:`lift_pose`, the steps put together;
* :mod:`.lifter` — :func:`lift_joints`, :class:`KinematicLifter`, :func:`make_lifter`.
"""

from dpm4d_torch.kinematics.lifting.depth import lift_points, robust_depth
from dpm4d_torch.kinematics.lifting.evidence import (  # noqa: F401  (private names the tests and benchmarks use)
    _LIMB_PARTS,
    _default_spec,
    _penetration,
    _self_hidden,
    _sphere_cost,
    _sub_spec,
    sphere_evidence_cost,
)
from dpm4d_torch.kinematics.lifting.lifter import KinematicLifter, lift_joints, make_lifter
from dpm4d_torch.kinematics.lifting.pose import _mirror_permutation, lift_pose  # noqa: F401
from dpm4d_torch.kinematics.lifting.result import LiftResult
from dpm4d_torch.kinematics.lifting.settings import LiftingSettings, load_lifting_settings
from dpm4d_torch.kinematics.lifting.temporal import smooth_choices
from dpm4d_torch.kinematics.lifting.torso import torso_frame

__all__ = [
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
]
