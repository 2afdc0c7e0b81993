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
shoulder/hip has no valid depth around it, is **not inferred**: its elbow/knee and angles are
NaN and the reason says why. A hand/foot without valid depth in its window is lifted again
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
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Hashable, Mapping, NamedTuple, Sequence

import torch
from torch import nn

from dpm4d_torch._validation import check_depth, check_finite, check_tensor
from dpm4d_torch.kinematics.body import LIMBS, BodyModel, axis_angle_matrix, load_body
from dpm4d_torch.kinematics.ik import _orientation_ik, _position_ik
from dpm4d_torch.paths import CONFIG_DIR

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

#: Polisphere parts scored for each limb (names of polisphere.PART_NAMES).
_LIMB_PARTS = (
    ("left_upper_arm", "left_forearm", "left_hand"),
    ("right_upper_arm", "right_forearm", "right_hand"),
    ("left_thigh", "left_shin", "left_foot"),
    ("right_thigh", "right_shin", "right_foot"),
)
#: The joints lifted from depth (CAD-60 names); elbows and knees come from IK.
_LIFTED = ("HEAD", "NECK", "TORSO", "LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HAND", "RIGHT_HAND",
           "LEFT_HIP", "RIGHT_HIP", "LEFT_FOOT", "RIGHT_FOOT")


@dataclass(frozen=True)
class LiftingSettings:
    """Settings of :func:`lift_pose` (mm, pixels, rad).

    Attributes:
        window: side (pixels, odd) of the window for :func:`robust_depth`.
        band: mm; readings up to this far behind the near mode's anchor belong to it.
        near_quantile: the anchor is this quantile of the window's valid readings.
        swivel_steps: coarse swivel samples per elbow branch over the swivel limits.
        occluded_free: mm a sphere may lie hidden behind the observed surface at no cost.
        surface_bonus: reward ``surface_bonus · exp(-e² / 2 tolerance²)`` for a sphere on the surface.
        refine_steps: samples of the fine grid around the best coarse candidate.
        refine_rounds: fine grids, each half the size of the one before.
        free_scale: mm; a sphere ``e`` mm in front of the observed surface costs
            ``min(e, free_cap) / free_scale``.
        free_cap: mm, saturation of the free-space and occlusion costs.
        occluded_weight: cost per ``free_scale`` mm a sphere lies behind the surface.
        hole_cost: cost of a sphere over a pixel without depth (0) or outside the image.
        background_cost: cost of a sphere over a pixel that ``mask`` marks background.
        tolerance: mm, width of the on-surface reward.
        swivel_prior: cost ``swivel_prior · (swivel / pi)²`` (tie-break towards the plain DH elbow).
        depth_search: mm; the shoulder/hip and hand/foot are also moved up to this far along
            their viewing rays (``depth_steps`` values), the limb fit correcting the lifted depth.
        base_depth_search: mm, the same for the shoulder / hip (often hidden in the torso's
            silhouette, so less well lifted than the hand / foot).
        depth_prior: cost ``depth_prior · ((ds² + dh²) / depth_search²)`` of moving the ends.
        scale_to_torso: scale the body's link lengths per frame by the observed torso length
            (mid-shoulders to mid-hips, lifted) over the model's, clamped to [0.75, 1.33]
            (1 where shoulders or hips are missing): for a body of unknown size.
        torso_length: how ``scale_to_torso`` measures the observed torso: ``"3d"`` the lifted
            mid-shoulders -> mid-hips distance; ``"image"`` (default) the smaller of that and
            the 2-D segment back-projected at the torso's median lifted depth (robust to a
            shoulder or hip lifted off the body, e.g. behind crossed arms, which lengthens the
            3-D segment only).
        torso_band: mm; a shoulder or hip whose lifted surface lies further than this from
            the torso's (median of the TORSO, shoulder and hip surface depths) is lifted again
            from the readings within the band (an arm across or ahead of the chest, a hand
            before the hip hid it); 0: off.
        detected_weight, detected_sigma, detected_cap: where ``joints_2d`` also holds a
            detected elbow/knee (a model with those parts), a candidate costs
            ``detected_weight · min(reprojection distance / detected_sigma px, detected_cap)``;
            0 turns this evidence off.
        mirrored_labels: the input's LEFT_/RIGHT_ joints name the image side, not the
            person's (NITE's mirrored convention, FORMAT.md caveat); they are swapped for the
            solve (the body model's LEFT is the person's left) and swapped back in the output.
        retry_window, implausible: an end lifted more than ``implausible · (a2 + a3)`` from
            its base is lifted again with a ``retry_window`` window (the near mode then finds
            the limb the pixel just missed); kept where that brings it within that distance.
        push_to_centre: add the body's ``surface_offset`` along the ray when lifting parts.
        empty_retry: a hand / foot whose ``window`` holds no valid reading (the part's pixel
            just off a thin limb, or at the cut of the segmentation mask) is lifted again with
            the ``retry_window`` window.
        occluded_ends: what becomes of a hand / foot that has no valid reading even then
            (hidden behind an occluder that segmentation removed, or off the person's mask)
            while its shoulder / hip was lifted: ``"search"`` (default): its depth along its
            viewing ray is searched (``± occluded_search`` mm about the shoulder's / hip's) with
            the rest of the candidate, and where at least ``occluded_min_spheres`` spheres of the
            upper arm / thigh (the first sits at the joint) lie on the observed surface the
            elbow / knee alone is given (``partial``; the limb is not inferred: its end, angles
            and swivel stay NaN, the reason says so), else nothing; ``"none"``: the limb is not
            inferred; ``"base"`` places the end on its ray at the depth of the lifted shoulder /
            hip (an assumed depth: the limb is inferred, its reason says so).
        occluded_search, occluded_min_spheres: see ``occluded_ends``.
        collision_weight, collision_margin: the polisphere collision test (§2.4) as evidence:
            an arm candidate costs ``collision_weight · Σ_s max(0, r_s + r_t - margin - |c_s - c_t|) / 50``
            over its spheres ``s`` (all but the upper arm's half at the shoulder) and their
            deepest torso sphere ``t`` (the torso from the lifted shoulders and hips): an
            elbow inside the chest is impossible, however well it fits the depth behind the
            surface. 0 turns it off. Legs are not tested (a thigh is jointed to the torso).
        self_occlusion: a sphere seen behind another sphere of the same candidate (a forearm
            pointing at the camera behind its hand) pays no occlusion cost (default off).
        near_window, near_band, near_feet: ``near_window > 0`` adds a second hand hypothesis
            (feet too with ``near_feet``): the nearest surface in the ``near_window`` window
            (readings within ``near_band`` mm of the nearest; their mean pixel at their median
            depth), searched like the first; where it wins, the hand's reported 2-D point
            moves there (a hand held before the chest that the part's pixel just misses has
            the torso behind as its depth). 0 (default): off.
        temporal_weight, temporal_sigma, temporal_cap: temporal smoothing of the elbow/knee
            choice over a video (used only where ``lift_pose`` is given ``sequence``): the
            branch x swivel choice of consecutive frames of one sequence is made jointly
            (:func:`smooth_choices`, a Viterbi over the coarse candidates) with the
            transition cost ``temporal_weight · min(|v_t - v_{t-1}|² / temporal_sigma², temporal_cap)``,
            ``v`` the elbow/knee minus the shoulder/hip (mm, camera frame); the fine grid
            then adds the same term towards the neighbours' choices. 0 turns it off (the
            default 2.0, sigma 40 mm, cap 4: chosen on the synthetic generator's videos).
    """

    window: int = 5
    band: float = 150.0
    near_quantile: float = 0.1
    swivel_steps: int = 13
    refine_steps: int = 9
    refine_rounds: int = 1
    free_scale: float = 50.0
    free_cap: float = 300.0
    occluded_weight: float = 0.1
    hole_cost: float = 1.0
    background_cost: float = 6.0
    tolerance: float = 15.0
    occluded_free: float = 0.0
    surface_bonus: float = 0.5
    swivel_prior: float = 0.05
    depth_search: float = 40.0
    depth_steps: int = 5
    depth_prior: float = 0.0
    base_depth_search: float = 80.0
    scale_to_torso: bool = False
    torso_length: str = "image"
    torso_band: float = 150.0
    mirrored_labels: bool = False
    retry_window: int = 15
    implausible: float = 1.3
    detected_weight: float = 2.0
    detected_sigma: float = 5.0
    detected_cap: float = 10.0
    push_to_centre: bool = True
    empty_retry: bool = True
    occluded_ends: str = "search"
    occluded_search: float = 400.0
    occluded_min_spheres: int = 2
    near_window: int = 0
    near_band: float = 60.0
    near_feet: bool = False
    self_occlusion: bool = False
    collision_weight: float = 1.0
    collision_margin: float = 20.0
    temporal_weight: float = 2.0
    temporal_sigma: float = 40.0
    temporal_cap: float = 4.0


class LiftResult(NamedTuple):
    """What :func:`lift_pose` returns for ``B`` frames.

    Attributes:
        joints_3d: ``(B, 15, 3)`` mm camera frame, CAD-60 order; NaN where not inferred.
        joints_2d: ``(B, 15, 2)`` pixels: the input parts, with elbows/knees (and any joint
            lifted) replaced by the projection of the 3-D result; NaN where unknown.
        q: ``(B, 4, 6)`` joint angles rad (limbs ``left_arm, right_arm, left_leg,
            right_leg``); NaN where not inferred, q4..q6 NaN without ``end_rotations``.
        swivel: ``(B, 4)`` rad about the base -> end line (NaN where not inferred).
        inferred: ``(B, 4)`` bool.
        reachable: ``(B, 4)`` bool (False also where not inferred).
        cost: ``(B, 4)`` the chosen candidate's evidence cost (NaN where not inferred).
        reasons: ``B`` lists of 4 strings, ``"ok"``, ``"ok: out of reach, clamped ..."`` or
            ``"not inferred: ..."``.
        root: ``(B, 4, 4)`` the torso frame used (camera frame): each limb's DH base frame
            is ``root @ body.bases[l]`` with its origin moved to the output shoulder / hip,
            so ``apply_swivel(forward_kinematics(dh[l], q[:, l]), swivel[:, l])`` in that
            frame gives the output elbow / knee and hand / foot.
        lengths: ``(B, 4, 2)`` the link lengths ``[a2, a3]`` used (mm).
        q_determined: ``(B, 4, 6)`` bool, which of the 24 angles ``q`` the input determines:
            q1..q3 where the limb is inferred; q4, q5 only where ``end_rotations`` or
            ``end_directions`` were given (finite); q6 only with ``end_rotations``. An angle
            not determined is NaN in ``q`` (never a made-up value): 2-D parts fix the
            elbow/knee, not the wrist/ankle.
        partial: ``(B, 4)`` bool, limbs not inferred whose elbow/knee alone is given
            (``occluded_ends="search"``: the hand / foot hidden, the upper arm / thigh seen);
            their end, angles and swivel are NaN. None from code that predates it.
    """

    joints_3d: torch.Tensor
    joints_2d: torch.Tensor
    q: torch.Tensor
    swivel: torch.Tensor
    inferred: torch.Tensor
    reachable: torch.Tensor
    cost: torch.Tensor
    reasons: list
    root: torch.Tensor
    lengths: torch.Tensor
    q_determined: torch.Tensor
    partial: torch.Tensor | None = None


# ---------------------------------------------------------------------------------- depth
def _window_readings(depth, pixels, window, mask=None):
    """The ``window x window`` pixels around each rounded pixel: ``u, v (B, N, w²)`` int64,
    their depths ``(B, N, w²)`` and ``valid`` (a reading > 0, inside the image and ``mask``)."""
    B, _, H, W = depth.shape
    N = pixels.shape[1]
    r = window // 2
    finite = torch.isfinite(pixels).all(-1)
    pix = torch.where(finite.unsqueeze(-1), pixels, torch.zeros_like(pixels))
    u0 = torch.round(pix[..., 0]).long()
    v0 = torch.round(pix[..., 1]).long()
    off = torch.arange(-r, r + 1, device=depth.device)
    du, dv = torch.meshgrid(off, off, indexing="xy")
    u = u0.unsqueeze(-1) + du.reshape(1, 1, -1)
    v = v0.unsqueeze(-1) + dv.reshape(1, 1, -1)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H) & finite.unsqueeze(-1)
    idx = (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).reshape(B, -1)
    vals = torch.gather(depth.reshape(B, -1), 1, idx).reshape(B, N, -1)
    valid = inside & (vals > 0)
    if mask is not None:
        valid = valid & torch.gather(mask.reshape(B, -1), 1, idx).reshape(B, N, -1)
    return u, v, vals, valid


def _robust_depth(depth, pixels, window, band, near_quantile, mask=None, zrange=None):
    _, _, vals, valid = _window_readings(depth, pixels, window, mask)
    if zrange is not None:  # (B, N) each: only readings within [lo, hi] mm count
        valid = valid & (vals >= zrange[0].unsqueeze(-1)) & (vals <= zrange[1].unsqueeze(-1))
    inf = torch.full_like(vals, float("inf"))
    s, _ = torch.sort(torch.where(valid, vals, inf), dim=-1)
    n = valid.sum(-1)
    k = ((n - 1).clamp_min(0).to(vals.dtype) * near_quantile).floor().long()
    anchor = torch.gather(s, -1, k.unsqueeze(-1))
    c = ((s <= anchor + band) & torch.isfinite(s)).sum(-1)
    med = torch.gather(s, -1, ((c - 1).clamp_min(0) // 2).unsqueeze(-1)).squeeze(-1)
    return torch.where(n > 0, med, torch.zeros_like(med))


def robust_depth(
    depth: torch.Tensor, pixels: torch.Tensor, window: int = 5, band: float = 150.0, near_quantile: float = 0.1,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """A hole-tolerant depth at each pixel: the median of the near mode of a window.

    In the ``window x window`` pixels around each (rounded) pixel, take the valid readings
    (``> 0``, inside the image), their ``near_quantile`` quantile as the anchor, and return
    the median of the readings no more than ``band`` mm behind it. A thin limb in front of
    a farther background or torso thus gets the limb's depth.

    Args:
        depth: ``(B, 1, H, W)`` mm, 0 = no reading.
        pixels: ``(B, N, 2)`` 0-based ``(u, v)``, same dtype; NaN rows allowed.
        window: odd window side, pixels. band: mm. near_quantile: in [0, 1].
        mask: ``(B, 1, H, W)`` bool foreground, or None; readings outside it are ignored.

    Returns:
        ``(B, N)`` mm; 0 where the window has no valid reading, the pixel is NaN, or the
        window lies wholly outside the image.
    """
    depth = check_depth(depth, "depth")
    pixels = check_tensor(pixels, "pixels", [depth.shape[0], "N", 2], floating=True)
    if pixels.dtype != depth.dtype:
        raise ValueError(f"pixels: dtype {pixels.dtype} differs from depth's {depth.dtype}")
    if not isinstance(window, int) or window < 1 or window % 2 == 0:
        raise ValueError(f"window: expected an odd positive int, got {window!r}")
    if not 0.0 <= float(near_quantile) <= 1.0:
        raise ValueError(f"near_quantile: expected a value in [0, 1], got {near_quantile}")
    if mask is not None:
        check_tensor(mask, "mask", list(depth.shape), dtypes=[torch.bool])
    return _robust_depth(depth, pixels, window, float(band), float(near_quantile), mask)


def _near_surface_points(pixels, depth, camera, radii, window, band, mask=None):
    """The nearest surface around each pixel, as a 3-D point: in the ``window x window``
    pixels, the readings no more than ``band`` mm behind the nearest one; their mean pixel,
    back-projected at their median depth and pushed ``radii`` further along its ray.

    Args: ``pixels (B, N, 2)``, ``depth (B, 1, H, W)`` mm, ``radii (N,)`` mm, ``window`` odd px.

    Returns:
        ``points (B, N, 3)`` mm (NaN where the window has no reading) and ``ok (B, N)`` bool.
    """
    u, v, vals, valid = _window_readings(depth, pixels, window, mask)
    inf = torch.full_like(vals, float("inf"))
    near = torch.where(valid, vals, inf).min(-1, keepdim=True).values
    blob = valid & (vals <= near + band)
    n = blob.sum(-1)
    ok = n > 0
    cnt = n.clamp_min(1).to(vals.dtype)
    uv = torch.stack([(u.to(vals.dtype) * blob).sum(-1) / cnt, (v.to(vals.dtype) * blob).sum(-1) / cnt], -1)
    s, _ = torch.sort(torch.where(blob, vals, inf), dim=-1)
    z = torch.gather(s, -1, ((n - 1).clamp_min(0) // 2).unsqueeze(-1)).squeeze(-1)
    z = torch.where(ok, z, torch.ones_like(z))
    pts = camera.backproject(uv, z) + radii.to(vals).view(1, -1, 1) * _unit_rays(camera, uv)
    return torch.where(ok.unsqueeze(-1), pts, torch.full_like(pts, float("nan"))), ok


def _unit_rays(camera, pixels):
    """Unit viewing rays ``(..., 3)`` through pixels (back-projection at z = 1)."""
    ones = torch.ones(pixels.shape[:-1], dtype=pixels.dtype, device=pixels.device)
    d = camera.backproject(pixels, ones)
    return d / d.norm(dim=-1, keepdim=True)


def lift_points(
    pixels: torch.Tensor,
    depth: torch.Tensor,
    camera: Any,
    radii: torch.Tensor | None = None,
    window: int = 5,
    band: float = 150.0,
    near_quantile: float = 0.1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Back-project parts with their robust depth (Algorithm 1 line 11).

    Args:
        pixels: ``(B, N, 2)`` 0-based pixels, NaN where not detected.
        depth: ``(B, 1, H, W)`` mm, registered to ``camera``'s image, same dtype.
        camera: with ``backproject(pixels (..., 2), z (...)) -> (..., 3)`` and ``contains``
            (``geometry.camera.PinholeCamera``).
        radii: ``(N,)`` mm pushed along the viewing ray (surface -> joint centre), or None.
        window, band, near_quantile: as :func:`robust_depth`.

    Returns:
        ``points (B, N, 3)`` mm (NaN where not lifted), ``status (B, N)`` int64
        (0 ok, 1 not detected / NaN, 2 outside the image, 3 no depth), ``z (B, N)`` the
        surface depth used (mm, 0 where none).
    """
    depth = check_depth(depth, "depth")
    pixels = check_tensor(pixels, "pixels", [depth.shape[0], "N", 2], floating=True)
    if radii is not None:
        radii = check_tensor(radii, "radii", [pixels.shape[1]], floating=True)
        check_finite(radii, "radii")
    return _lift_points(pixels, depth, camera, radii, window, float(band), float(near_quantile))


def _lift_points(pixels, depth, camera, radii, window, band, near_quantile, mask=None):
    finite = torch.isfinite(pixels).all(-1)
    safe = torch.where(finite.unsqueeze(-1), pixels, torch.zeros_like(pixels))
    inside = camera.contains(safe) & finite
    z = _robust_depth(depth, torch.where(inside.unsqueeze(-1), safe, torch.full_like(safe, float("nan"))),
                      window, band, near_quantile, mask)
    status = torch.zeros(pixels.shape[:2], dtype=torch.long, device=pixels.device)
    status = torch.where(z <= 0, torch.full_like(status, 3), status)
    status = torch.where(~inside, torch.full_like(status, 2), status)
    status = torch.where(~finite, torch.full_like(status, 1), status)
    ok = status == 0
    pts = camera.backproject(safe, torch.where(ok, z, torch.ones_like(z)))
    if radii is not None:
        pts = pts + radii.to(pts).view(1, -1, 1) * _unit_rays(camera, safe)
    pts = torch.where(ok.unsqueeze(-1), pts, torch.full_like(pts, float("nan")))
    return pts, status, torch.where(ok, z, torch.zeros_like(z))


# ---------------------------------------------------------------------------------- torso
def torso_frame(joints_3d: torch.Tensor, joint_order) -> tuple[torch.Tensor, torch.Tensor]:
    """The torso pose ``(B, 4, 4)`` (body-model torso frame) from lifted shoulders and hips.

    The paper's trunk is "modelled using 4 points (hips and shoulders)" (§2.4); this is the
    frame those four points fix, the base of the four DH limbs (§2.5.1).

    x = the person's left: ``(LS - RS) + (LH - RH)`` (whichever pairs are present), y =
    towards the feet (mid-hips minus mid-shoulders, orthogonalised), z = x × y; origin =
    the TORSO joint if present, else the mean of the present shoulders and hips.

    Args:
        joints_3d: ``(B, 15, 3)`` mm, NaN where missing. joint_order: the 15 names.

    Returns:
        ``root (B, 4, 4)`` and ``ok (B,)`` bool; where not ok (no left-right pair, or no
        shoulder-hip pair) the rotation is the identity (upright, facing the camera).
    """
    check_tensor(joints_3d, "joints_3d", ["B", len(joint_order), 3], floating=True)
    o = {n: i for i, n in enumerate(joint_order)}
    J = joints_3d
    ls, rs, lh, rh = (J[:, o[n]] for n in ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP"))

    def ok(x):
        return torch.isfinite(x).all(-1, keepdim=True)

    z3 = torch.zeros_like(ls)
    left = torch.where(ok(ls) & ok(rs), ls - rs, z3) + torch.where(ok(lh) & ok(rh), lh - rh, z3)
    sh = _nanmean(torch.stack([ls, rs], 1))
    hp = _nanmean(torch.stack([lh, rh], 1))
    down = torch.where(ok(sh) & ok(hp), hp - sh, z3)
    x_ok = left.norm(dim=-1) > 1e-6
    x = left / left.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    y = down - (down * x).sum(-1, keepdim=True) * x
    y_ok = y.norm(dim=-1) > 1e-6
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    good = x_ok & y_ok
    z = torch.linalg.cross(x, y, dim=-1)
    R = torch.stack([x, y, z], -1)
    eye = torch.eye(3, dtype=J.dtype, device=J.device).expand_as(R)
    R = torch.where(good.view(-1, 1, 1), R, eye)
    t = J[:, o["TORSO"]]
    mean = _nanmean(torch.stack([ls, rs, lh, rh], 1))
    t = torch.where(ok(t), t, mean)
    root = torch.eye(4, dtype=J.dtype, device=J.device).repeat(J.shape[0], 1, 1)
    root[:, :3, :3] = R
    root[:, :3, 3] = torch.nan_to_num(t, nan=0.0)
    return root, good


def _torso_scale(joints_3d, body):
    """``(B,)`` observed torso length / the model's (mid-shoulders to mid-hips), clamped; 1 if unknown."""
    o = {n: i for i, n in enumerate(body.joint_order)}
    J = joints_3d
    sh = 0.5 * (J[:, o["LEFT_SHOULDER"]] + J[:, o["RIGHT_SHOULDER"]])
    hp = 0.5 * (J[:, o["LEFT_HIP"]] + J[:, o["RIGHT_HIP"]])
    t = (hp - sh).norm(dim=-1)
    b = body.bases[:, :3, 3].to(J)
    model = (0.5 * (b[2] + b[3]) - 0.5 * (b[0] + b[1])).norm()
    scale = (t / model).clamp(0.75, 4.0 / 3.0)
    return torch.where(torch.isfinite(t), scale, torch.ones_like(t))


def _torso_scale_image(joints_3d, joints_2d, camera, body):
    """``(B,)`` like :func:`_torso_scale` but with the observed torso length the smaller of the
    lifted 3-D one and the image one: the 2-D mid-shoulders -> mid-hips segment back-projected
    at the median depth of the lifted shoulders, hips and TORSO. A shoulder or hip lifted off
    the body (behind crossed arms the near mode is the forearm) lengthens the 3-D segment, not
    the image one; 1 where the 2-D segment or every depth is missing."""
    o = {n: i for i, n in enumerate(body.joint_order)}
    sh2 = 0.5 * (joints_2d[:, o["LEFT_SHOULDER"]] + joints_2d[:, o["RIGHT_SHOULDER"]])
    hp2 = 0.5 * (joints_2d[:, o["LEFT_HIP"]] + joints_2d[:, o["RIGHT_HIP"]])
    ids = [o[n] for n in ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP", "TORSO")]
    zr = torch.nanmedian(joints_3d[:, ids, 2], dim=1).values
    ok = torch.isfinite(zr) & torch.isfinite(sh2).all(-1) & torch.isfinite(hp2).all(-1)
    zs = torch.where(ok, zr, torch.ones_like(zr))
    a = camera.backproject(torch.where(ok.unsqueeze(-1), sh2, torch.zeros_like(sh2)), zs)
    b = camera.backproject(torch.where(ok.unsqueeze(-1), hp2, torch.zeros_like(hp2)), zs)
    bb = body.bases[:, :3, 3].to(joints_3d)
    model = (0.5 * (bb[2] + bb[3]) - 0.5 * (bb[0] + bb[1])).norm()
    scale = torch.minimum(((b - a).norm(dim=-1) / model).clamp(0.75, 4.0 / 3.0), _torso_scale(joints_3d, body))
    return torch.where(ok, scale, _torso_scale(joints_3d, body))


def _nanmean(x):
    """Mean over dim 1 of ``(B, K, 3)`` ignoring rows with NaN; NaN where none."""
    m = torch.isfinite(x).all(-1, keepdim=True)
    s = torch.where(m, x, torch.zeros_like(x)).sum(1)
    n = m.sum(1)
    return torch.where(n > 0, s / n.clamp_min(1), torch.full_like(s, float("nan")))


# ---------------------------------------------------------------------------------- evidence
def sphere_evidence_cost(
    centres: torch.Tensor,
    radii: torch.Tensor,
    depth: torch.Tensor,
    camera: Any,
    mask: torch.Tensor | None = None,
    settings: LiftingSettings = LiftingSettings(),
) -> torch.Tensor:
    """How badly each sphere disagrees with the observed depth (lower is better).

    The polisphere limb (paper §2.4, Fig. 4) as evidence for the IK solution (§2.5): spheres
    belong on the observed surface, not in free space in front of it.

    For a sphere ``(c, r)`` projecting to pixel ``p`` with observed depth ``D`` (nearest
    pixel) and front depth ``z_f = c_z (1 - r / |c|)``, let ``e = D - z_f``:

    * ``e > 0`` (the sphere floats in free space in front of the surface, or over the far
      background): ``min(e, free_cap) / free_scale``;
    * ``e < -occluded_free`` (the sphere is hidden behind the surface):
      ``occluded_weight · min(-e - occluded_free, free_cap) / free_scale``;
    * minus ``surface_bonus · exp(-e² / (2 tolerance²))`` (the sphere is on the surface);
    * no reading at ``p`` or ``p`` outside the image: ``hole_cost``; ``mask`` False at ``p``
      (background): ``background_cost``.

    Args:
        centres: ``(B, K, S, 3)`` mm camera frame (K candidates of S spheres per frame).
        radii: ``(B, K, S)`` mm. depth: ``(B, 1, H, W)`` mm, same dtype.
        camera: with ``project`` and ``contains``. mask: ``(B, 1, H, W)`` bool foreground or None.
        settings: the cost constants.

    Returns:
        ``(B, K, S)`` cost per sphere (0 for a non-finite centre).
    """
    check_tensor(centres, "centres", ["B", "K", "S", 3], floating=True)
    check_tensor(radii, "radii", list(centres.shape[:3]), floating=True)
    depth = check_depth(depth, "depth")
    if mask is not None:
        check_tensor(mask, "mask", list(depth.shape), dtypes=[torch.bool])
    return _sphere_cost(centres, radii, depth, camera, mask, settings)


def _pinhole(camera) -> bool:
    return all(hasattr(camera, a) for a in ("fx", "fy", "cx", "cy"))


def _surface_gap(centres, radii, depth, camera):
    """Each sphere against the observed depth at its projected centre (nearest pixel):
    ``e = D - z_front`` ``(B, K, S)``, ``D``, ``inside`` (in front of the camera and in the image),
    the flat pixel index ``(B, K·S)`` and ``fin`` (finite centre and radius)."""
    B, K, S, _ = centres.shape
    _, _, H, W = depth.shape
    fin = torch.isfinite(centres).all(-1) & torch.isfinite(radii)
    c = torch.where(fin.unsqueeze(-1), centres, torch.ones_like(centres))
    if _pinhole(camera):
        # pinhole: the camera's projection without its per-call validation (hot loop)
        z = c[..., 2]
        front = z > 0
        zs = torch.where(front, z, torch.ones_like(z))
        u = camera.fx * c[..., 0] / zs + camera.cx
        v = camera.fy * c[..., 1] / zs + camera.cy
    else:
        uv = camera.project(c)
        front = torch.isfinite(uv).all(-1)
        u = torch.nan_to_num(uv[..., 0], nan=-10.0)
        v = torch.nan_to_num(uv[..., 1], nan=-10.0)
    ur, vr = torch.round(u), torch.round(v)
    inside = front & (ur >= 0) & (ur <= W - 1) & (vr >= 0) & (vr <= H - 1)
    ui = torch.where(inside, ur, torch.zeros_like(ur)).long()
    vi = torch.where(inside, vr, torch.zeros_like(vr)).long()
    flat = (vi * W + ui).reshape(B, -1)
    D = torch.gather(depth.reshape(B, -1), 1, flat).reshape(B, K, S)
    zf = c[..., 2] * (1 - radii / c.norm(dim=-1))
    return D - zf, D, inside, flat, fin


def _sphere_cost(centres, radii, depth, camera, mask, st, hidden=None):
    if _pinhole(camera):
        from dpm4d_torch.kinematics import native

        out = native.sphere_cost(centres, radii, depth, mask, camera,
                                 (st.free_cap, st.free_scale, st.occluded_weight, st.occluded_free, st.surface_bonus,
                                  st.tolerance, st.hole_cost, st.background_cost), hidden)
        if out is not None:
            return out
    B, K, S, _ = centres.shape
    e, D, inside, flat, fin = _surface_gap(centres, radii, depth, camera)
    free = e.clamp_min(0).clamp_max(st.free_cap) / st.free_scale
    occ = st.occluded_weight * (-e - st.occluded_free).clamp_min(0).clamp_max(st.free_cap) / st.free_scale
    if hidden is not None:  # behind the candidate's own nearer spheres: its occlusion is explained
        occ = torch.where(hidden, torch.zeros_like(occ), occ)
    cost = free + occ - st.surface_bonus * torch.exp(-0.5 * (e / st.tolerance) ** 2)
    cost = torch.where(D > 0, cost, torch.full_like(cost, st.hole_cost))
    if mask is not None:
        fg = torch.gather(mask.reshape(B, -1), 1, flat).reshape(B, K, S)
        cost = torch.where(fg | (D <= 0), cost, torch.full_like(cost, st.background_cost))
    cost = torch.where(inside, cost, torch.full_like(cost, st.hole_cost))
    return torch.where(fin, cost, torch.zeros_like(cost))


# ---------------------------------------------------------------------------------- pipeline
def _default_spec(body: BodyModel):
    from dpm4d_torch.kinematics.polisphere import load_polisphere_spec

    radii = {k: v / body.height for k, v in body.radii.items()}
    return load_polisphere_spec(CONFIG_DIR / "data" / "synthetic.yaml", radii=radii, height=body.height,
                                joint_names=body.joint_order)


def lift_pose(
    joints_2d: torch.Tensor,
    depth: torch.Tensor,
    camera: Any,
    body: BodyModel | None = None,
    *,
    mask: torch.Tensor | None = None,
    spec: Any = None,
    end_rotations: torch.Tensor | None = None,
    end_directions: torch.Tensor | None = None,
    settings: LiftingSettings = LiftingSettings(),
    sequence: Sequence[Hashable | None] | None = None,
    previous: torch.Tensor | None = None,
) -> LiftResult:
    """Algorithm 1 lines 11-12: 3-D joints through depth, elbows and knees by DH IK.

    Args:
        joints_2d: ``(B, 15, 2)`` 0-based pixels in CAD-60 order (``body.joint_order``),
            NaN where a joint was not detected. HEAD, NECK, TORSO, shoulders, hands, hips
            and feet are lifted; elbows/knees are inferred by IK (a detected elbow/knee, when
            given, is one more piece of evidence for the choice, see ``detected_weight``).
        depth: ``(B, 1, H, W)`` mm registered to ``camera``'s image (0 = no reading), same dtype.
        camera: the image's camera (``geometry.camera.PinholeCamera``: ``project``,
            ``backproject``, ``contains``, ``fx, fy, cx, cy``).
        body: the subject's :class:`BodyModel` (link lengths, limits, radii); default
            ``load_body("default")``. Use :class:`~dpm4d_torch.kinematics.limb_lengths.LimbLengthEstimator`
            and ``body.with_limb_lengths`` for per-subject lengths.
        mask: ``(B, 1, H, W)`` bool foreground (e.g. MSER), or None.
        spec: a ``polisphere.PolisphereSpec`` (default: ``configs/data/synthetic.yaml``'s
            layout with the body's radii).
        end_rotations: ``(B, 4, 3, 3)`` hand/foot orientations ⁰R₆ in the camera frame, or
            None (then q4..q6 are NaN).
        end_directions: ``(B, 4, 3)`` the hand/foot pointing directions in the camera frame
            (e.g. wrist -> hand tip; frame 6's z axis, which is the forearm / shin direction
            for a straight wrist / ankle), any length, NaN rows where unknown; or None. They
            determine q4 and q5 (the wrist's flexion and deviation); q6, the roll about that
            direction, stays NaN. Not together with ``end_rotations``.
        settings: :class:`LiftingSettings`.
        sequence: ``B`` hashable keys (e.g. ``(subject, video)``) or None per row, the rows
            in time order: rows with the same key are consecutive frames of one video and,
            where ``settings.temporal_weight > 0``, their elbow/knee choices are smoothed
            jointly (:func:`smooth_choices`); None rows (and ``sequence=None``) are solved
            alone.
        previous: ``(4, 3)`` mm, the elbow/knee minus shoulder/hip of each limb in the frame
            just before the first keyed row of ``sequence`` (NaN where unknown), or None:
            carries the smoothing across calls (:class:`KinematicLifter` does this).

    Returns:
        :class:`LiftResult`.
    """
    body = load_body("default") if body is None else body
    depth = check_depth(depth, "depth")
    J = len(body.joint_order)
    joints_2d = check_tensor(joints_2d, "joints_2d", [depth.shape[0], J, 2], floating=True)
    if joints_2d.dtype != depth.dtype:
        raise ValueError(f"joints_2d: dtype {joints_2d.dtype} differs from depth's {depth.dtype}")
    if bool(torch.isinf(joints_2d).any()):
        raise ValueError("joints_2d: contains infinite values (use NaN for joints not detected)")
    if mask is not None:
        check_tensor(mask, "mask", list(depth.shape), dtypes=[torch.bool])
    if end_rotations is not None:
        check_tensor(end_rotations, "end_rotations", [depth.shape[0], 4, 3, 3], floating=True)
    if end_directions is not None:
        if end_rotations is not None:
            raise ValueError("end_directions: give end_rotations (all three wrist angles) or end_directions, not both")
        check_tensor(end_directions, "end_directions", [depth.shape[0], 4, 3], floating=True)
        if bool(torch.isinf(end_directions).any()):
            raise ValueError("end_directions: contains infinite values (use NaN rows for unknown directions)")
    if sequence is not None:
        sequence = list(sequence)
        if len(sequence) != depth.shape[0]:
            raise ValueError(f"sequence: expected {depth.shape[0]} keys (one per row), got {len(sequence)}")
    if previous is not None:
        previous = check_tensor(previous, "previous", [4, 3], floating=True)
        if bool(torch.isinf(previous).any()):
            raise ValueError("previous: contains infinite values (use NaN where unknown)")
    for n in ("HEAD", "NECK", "TORSO"):
        if n not in body.joint_order:
            raise ValueError(f"body: joint_order lacks {n}")
    if settings.occluded_ends not in ("base", "none", "search"):
        raise ValueError(f"settings.occluded_ends: expected 'none', 'search' or 'base', got {settings.occluded_ends!r}")
    if settings.torso_length not in ("3d", "image"):
        raise ValueError(f"settings.torso_length: expected '3d' or 'image', got {settings.torso_length!r}")
    spec = _default_spec(body) if spec is None else spec
    temporal = None
    if sequence is not None and settings.temporal_weight > 0:
        temporal = (sequence, previous)
    if not settings.mirrored_labels:
        return _lift_pose(joints_2d, depth, camera, body, mask, spec, end_rotations, end_directions, settings,
                          temporal)
    # labels name the image side (NITE's mirrored convention): swap LEFT/RIGHT around the solve
    jperm = _mirror_permutation(body.joint_order).to(joints_2d.device)
    lperm = torch.tensor([1, 0, 3, 2], device=joints_2d.device)
    er = None if end_rotations is None else end_rotations[:, lperm]
    ed = None if end_directions is None else end_directions[:, lperm]
    if temporal is not None and previous is not None:
        temporal = (sequence, previous[lperm.to(previous.device)])
    r = _lift_pose(joints_2d[:, jperm], depth, camera, body, mask, spec, er, ed, settings, temporal)
    return LiftResult(
        r.joints_3d[:, jperm], r.joints_2d[:, jperm], r.q[:, lperm], r.swivel[:, lperm], r.inferred[:, lperm],
        r.reachable[:, lperm], r.cost[:, lperm], [[row[i] for i in (1, 0, 3, 2)] for row in r.reasons], r.root,
        r.lengths[:, lperm], r.q_determined[:, lperm], r.partial[:, lperm],
    )


def _mirror_permutation(names) -> torch.Tensor:
    """Index mapping each joint to its LEFT_/RIGHT_ twin (itself for the midline joints)."""
    out = []
    for n in names:
        twin = "RIGHT_" + n[5:] if n.startswith("LEFT_") else "LEFT_" + n[6:] if n.startswith("RIGHT_") else n
        out.append(names.index(twin))
    return torch.tensor(out)


def _rotate_about(v, axis, angle):
    """Rotate ``v (..., 3)`` about unit ``axis (..., 3)`` by ``angle (...)``."""
    return (axis_angle_matrix(axis, angle) @ v.unsqueeze(-1)).squeeze(-1)


def _lift_pose(joints_2d, depth, camera, body, mask, spec, end_rotations, end_directions, st, temporal=None):
    B, J, _ = joints_2d.shape
    dt, dev = depth.dtype, depth.device
    names = body.joint_order
    lj = body.limb_joints.to(dev)  # (4, 3) base, middle, end
    nan = float("nan")

    # 1. lift the observed joints (not elbows/knees)
    lift_ids = [i for i, n in enumerate(names) if n in _LIFTED]
    radii = torch.tensor([body.surface_offset.get(names[i], 0.0) if st.push_to_centre else 0.0
                          for i in lift_ids], dtype=dt, device=dev)
    pts, status, zsurf = _lift_points(joints_2d[:, lift_ids], depth, camera, radii, st.window, st.band,
                                      st.near_quantile, mask)
    if st.torso_band > 0:
        pts = _corners_on_torso(pts, status, zsurf, joints_2d, lift_ids, names, radii, depth, camera, mask, st)
    joints_3d = torch.full((B, J, 3), nan, dtype=dt, device=dev)
    joints_3d[:, lift_ids] = pts
    jstatus = torch.full((B, J), 1, dtype=torch.long, device=dev)
    jstatus[:, lift_ids] = status
    ends = [lift_ids.index(int(j)) for j in lj[:, 2]]  # the hands' / feet's rows of the lifted joints
    if st.retry_window > st.window:
        # an end lifted far out of reach (the part's pixel missed the thin limb): retry it with
        # a wider window, keep the retry where it brings the end back within reach
        far = ((joints_3d[:, lj[:, 2]] - joints_3d[:, lj[:, 0]]).norm(dim=-1)
               > st.implausible * body.limb_lengths.to(dt).to(dev).sum(-1))  # NaN compares False
        if bool(far.any()):
            p2, s2, _ = _lift_points(joints_2d[:, lj[:, 2]], depth, camera, radii[ends], st.retry_window, st.band,
                                     st.near_quantile, mask)
            ok2 = (s2 == 0) & ((p2 - joints_3d[:, lj[:, 0]]).norm(dim=-1)
                               <= st.implausible * body.limb_lengths.to(dt).to(dev).sum(-1))
            use = far & ok2
            joints_3d[:, lj[:, 2]] = torch.where(use.unsqueeze(-1), p2, joints_3d[:, lj[:, 2]])
    placed = torch.zeros(B, 4, dtype=torch.bool, device=dev)  # ends placed at their base's depth
    empty = jstatus[:, lj[:, 2]] == 3
    if st.empty_retry and st.retry_window > st.window and bool(empty.any()):
        # an end with no reading in its window: the wider window (a thin limb just missed)
        p2, s2, _ = _lift_points(joints_2d[:, lj[:, 2]], depth, camera, radii[ends], st.retry_window, st.band,
                                 st.near_quantile, mask)
        use = empty & (s2 == 0)
        joints_3d[:, lj[:, 2]] = torch.where(use.unsqueeze(-1), p2, joints_3d[:, lj[:, 2]])
        jstatus[:, lj[:, 2]] = torch.where(use, torch.zeros_like(s2), jstatus[:, lj[:, 2]])
    if st.occluded_ends in ("base", "search"):
        # an end still without depth whose base was lifted (hidden behind an occluder): on its
        # viewing ray at the base's depth ("search": only a start, see below)
        placed = (jstatus[:, lj[:, 2]] == 3) & (jstatus[:, lj[:, 0]] == 0)
        if bool(placed.any()):
            zb = torch.nan_to_num(joints_3d[:, lj[:, 0], 2], nan=1.0)
            pe = camera.backproject(torch.nan_to_num(joints_2d[:, lj[:, 2]], nan=0.0), torch.where(placed, zb, torch.ones_like(zb)))
            joints_3d[:, lj[:, 2]] = torch.where(placed.unsqueeze(-1), pe, joints_3d[:, lj[:, 2]])
            if st.occluded_ends == "base":  # "search" keeps the status: the limb is not inferred
                jstatus[:, lj[:, 2]] = torch.where(placed, torch.zeros_like(jstatus[:, lj[:, 2]]), jstatus[:, lj[:, 2]])

    # 2. torso frame -> limb base frames
    root, _ = torso_frame(joints_3d, names)
    Rb = root[:, None, :3, :3] @ body.bases.to(dt).to(dev)[None, :, :3, :3]  # (B, 4, 3, 3)
    S = joints_3d[:, lj[:, 0]]  # (B, 4, 3)
    Hd = joints_3d[:, lj[:, 2]]
    searched = placed & (st.occluded_ends == "search")  # hidden ends searched along their rays
    inferred = ((jstatus[:, lj[:, 0]] == 0) & (jstatus[:, lj[:, 2]] == 0)) | searched  # the search runs for them
    S0 = torch.where(inferred.unsqueeze(-1), torch.nan_to_num(S, nan=0.0), torch.full_like(S, 1000.0))
    H0 = torch.where(inferred.unsqueeze(-1), torch.nan_to_num(Hd, nan=0.0), S0 + 1.0)
    ray_s = S0 / S0.norm(dim=-1, keepdim=True)

    # 3-4. IK candidates (branch, swivel, end-point depth corrections) scored by the evidence
    lengths = body.limb_lengths.to(dt).to(dev).expand(B, 4, 2)
    if st.scale_to_torso:
        if st.torso_length == "image":
            scale = _torso_scale_image(joints_3d, joints_2d, camera, body)
        else:
            scale = _torso_scale(joints_3d, body)
        lengths = lengths * scale.view(B, 1, 1)
    mid_2d = joints_2d[:, lj[:, 1]] if st.detected_weight > 0 else None  # detected elbows/knees, if any
    prep = _Prep(joints_3d, lj, spec, depth, camera, mask, st, mid_2d)
    ends_h = [H0]
    if st.near_window > 0:
        # a second hand / foot: the nearest surface around the part (a hand held before the
        # chest that the part's pixel just misses: that pixel's depth is the torso behind it)
        alt, ok_alt = _near_surface_points(joints_2d[:, lj[:, 2]], depth, camera, radii[ends], st.near_window,
                                           st.near_band, mask)
        use = inferred & ok_alt
        if not st.near_feet:  # feet stand on the floor: their nearest surface is more often the other leg
            use = use & torch.tensor([True, True, False, False], device=dev)
        ends_h.append(torch.where(use.unsqueeze(-1), alt, H0))
    search = _Search(body, lengths, Rb, S0, torch.stack(ends_h, 2), ray_s, prep, st)
    swl = search.swl
    t = torch.linspace(0, 1, st.swivel_steps, dtype=dt, device=dev)
    grid = swl[:, :1] + t * (swl[:, 1:] - swl[:, :1])  # (4, N)
    d = torch.linspace(-st.depth_search, st.depth_search, st.depth_steps, dtype=dt, device=dev) \
        if st.depth_steps > 1 else torch.zeros(1, dtype=dt, device=dev)
    step = (swl[:, 1:] - swl[:, :1]) / max(st.swivel_steps - 1, 1)  # (4, 1)
    # stage A: both branches x the coarse swivel grid x the end hypotheses x the base- and
    # end-depth grids
    N, M, G = grid.shape[1], d.numel(), search.hypotheses
    P, BR, HY, DS, DH = torch.meshgrid(torch.arange(N, device=dev), torch.arange(2, device=dev),
                                       torch.arange(G, device=dev), torch.arange(M, device=dev),
                                       torch.arange(M, device=dev), indexing="ij")
    phi = grid[:, P.flatten()].expand(B, 4, -1)
    branch = BR.flatten().expand(B, 4, -1)
    hyp = HY.flatten().expand(B, 4, -1)
    bscale = st.base_depth_search / st.depth_search if st.depth_search > 0 else 1.0
    # "search": a hidden end's depth along its ray is searched over +- occluded_search mm
    escale = torch.where(searched, torch.full_like(S0[..., 0], st.occluded_search / max(st.depth_search, 1e-9)),
                         torch.ones_like(S0[..., 0])).unsqueeze(-1)  # (B, 4, 1)
    ds, dh_ = (d * bscale)[DS.flatten()].expand(B, 4, -1), d[DH.flatten()].expand(B, 4, -1) * escale
    chooser = None
    if temporal is not None:
        chooser = _TemporalChooser(temporal[0], temporal[1], inferred, N, G * M * M, st)
    best = search.best(phi, branch, hyp, ds, dh_, index=chooser)
    any_adm = best.admissible
    refine_extra = None if chooser is None else chooser.neighbour_cost
    three = torch.tensor([-1.0, 0.0, 1.0], dtype=dt, device=dev)
    # stage C: finer grids around the best: swivel +- one (then half, ...) coarse step, depth
    # +- half (then a quarter, ...) of a depth step; refine_rounds rounds
    dstep = (d[1] - d[0]) / 2 if d.numel() > 1 else torch.zeros((), dtype=dt, device=dev)
    if st.refine_steps > 1:
        f = torch.linspace(-1, 1, st.refine_steps, dtype=dt, device=dev)
        g3 = three if d.numel() > 1 else torch.zeros(1, dtype=dt, device=dev)
        F, A, C = torch.meshgrid(f, g3, g3, indexing="ij")
        for r in range(max(st.refine_rounds, 1)):
            shrink = 0.5 ** r
            phi2 = (best.phi.unsqueeze(-1) + F.flatten() * step * shrink).clamp(swl[:, :1], swl[:, 1:])
            ds2 = best.ds.unsqueeze(-1) + A.flatten() * dstep * bscale * shrink
            dh2 = best.dh.unsqueeze(-1) + C.flatten() * dstep * shrink * escale
            br2 = best.branch.unsqueeze(-1).expand_as(phi2)
            hy2 = best.hyp.unsqueeze(-1).expand_as(phi2)
            best = search.best(phi2, br2, hy2, ds2, dh2, any_adm, extra=refine_extra)
    reach_ok = best.reach
    phi_b = torch.where(reach_ok, best.phi, torch.zeros_like(best.phi))
    q123, Eb, cbest = best.q, best.E, best.cost
    joints_3d[:, lj[:, 0]] = torch.where(inferred.unsqueeze(-1), best.S, joints_3d[:, lj[:, 0]])
    joints_3d[:, lj[:, 2]] = torch.where(inferred.unsqueeze(-1), best.H, joints_3d[:, lj[:, 2]])

    # 5. angles: q123 of the chosen branch; wrist from the end rotation if given
    q = torch.cat([q123, torch.full_like(q123, nan)], -1)
    if end_rotations is not None:
        # undo the swivel, then express in the base frame: R06 = Rbᵀ R(u, -phi) R_cam
        axis = best.H - best.S
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        Rs = axis_angle_matrix(axis, -phi_b)
        R06 = Rb.transpose(-1, -2) @ Rs @ end_rotations.to(dt)
        dhb = body.dh_tables(dt, dev).unsqueeze(0).expand(B, 4, 6, 4).reshape(B * 4, 6, 4)
        q456 = _orientation_ik(dhb, q123.reshape(B * 4, 3), R06.reshape(B * 4, 3, 3),
                               torch.ones(B * 4, dtype=dt, device=dev))
        q = torch.cat([q123, q456.reshape(B, 4, 3)], -1)
    det = torch.zeros(B, 4, 6, dtype=torch.bool, device=dev)
    det[..., :3] = True
    if end_rotations is not None:
        det[..., 3:] = True
    if end_directions is not None:
        # the pointing direction is frame 6's z axis, which only q4, q5 move (Z-Y-Z wrist):
        # any rotation with that z column gives them; its roll (q6) is not determined
        axis = best.H - best.S
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        Rs = axis_angle_matrix(axis, -phi_b)
        dvec = end_directions.to(dt)
        dn = dvec.norm(dim=-1, keepdim=True)
        dok = torch.isfinite(dvec).all(-1) & (dn.squeeze(-1) > 1e-9)
        dvec = torch.where(dok.unsqueeze(-1), dvec / dn.clamp_min(1e-9), torch.zeros_like(dvec))
        z = (Rb.transpose(-1, -2) @ Rs @ dvec.unsqueeze(-1)).squeeze(-1)
        R06 = _frame_with_z(z)
        dhb = body.dh_tables(dt, dev).unsqueeze(0).expand(B, 4, 6, 4).reshape(B * 4, 6, 4)
        q456 = _orientation_ik(dhb, q123.reshape(B * 4, 3), R06.reshape(B * 4, 3, 3),
                               torch.ones(B * 4, dtype=dt, device=dev)).reshape(B, 4, 3)
        q45 = torch.where(dok.unsqueeze(-1), q456[..., :2], torch.full_like(q456[..., :2], nan))
        q = torch.cat([q123, q45, torch.full_like(q123[..., :1], nan)], -1)
        det[..., 3:5] = dok.unsqueeze(-1)
    det = det & inferred.unsqueeze(-1)

    partial = torch.zeros_like(inferred)
    if bool(searched.any()):
        # a hidden end searched along its ray: only the elbow / knee is kept, and only where
        # enough of the upper arm / thigh lies on the observed surface (the evidence that
        # placed it); the end's depth, hence the end and the angles, stay unknown
        seen = prep.upper_on_surface(best.S, Eb, best.H)
        partial = searched & (seen >= st.occluded_min_spheres)
        inferred = inferred & ~searched
        det = det & inferred.unsqueeze(-1)
        joints_3d[:, lj[:, 2]] = torch.where(searched.unsqueeze(-1), torch.full_like(Hd, nan), joints_3d[:, lj[:, 2]])
    inf_m = inferred.unsqueeze(-1)
    Eb = torch.where(inf_m | partial.unsqueeze(-1), Eb, torch.full_like(Eb, nan))
    joints_3d[:, lj[:, 1]] = Eb
    q = torch.where(inf_m, q, torch.full_like(q, nan))
    swivel = torch.where(inferred, phi_b, torch.full_like(phi_b, nan))
    cbest = torch.where(inferred, cbest, torch.full_like(cbest, nan))
    reachable = inferred & reach_ok

    proj = camera.project(torch.where(torch.isfinite(joints_3d), joints_3d, torch.ones_like(joints_3d)))
    proj = torch.where(torch.isfinite(joints_3d).all(-1, keepdim=True), proj, torch.full_like(proj, nan))
    out_2d = joints_2d.clone()
    out_2d[:, lj[:, 1]] = proj[:, lj[:, 1]]
    # a hand / foot moved to its nearest-surface hypothesis is reported where the fit put it
    moved = inferred & (best.hyp > 0)
    out_2d[:, lj[:, 2]] = torch.where(moved.unsqueeze(-1), proj[:, lj[:, 2]], out_2d[:, lj[:, 2]])

    reasons = _reasons(jstatus, lj, names, inferred, reach_ok, any_adm, placed, partial, searched)
    return LiftResult(joints_3d, out_2d, q, swivel, inferred, reachable, cbest, reasons, root, lengths, det, partial)


def _corners_on_torso(pts, status, zsurf, joints_2d, lift_ids, names, radii, depth, camera, mask, st):
    """Shoulders and hips whose surface depth lies more than ``torso_band`` mm from the
    torso's (the median of the TORSO, shoulder and hip surface depths: robust to two of the
    five being off) are lifted again from the readings within that band only, in a
    ``max(window, retry_window)`` window: in front of the torso they were an arm held across
    or ahead of the chest or a hand before the hip (the near mode of the pixel), and the
    joint lies on the torso. Kept where such readings exist; the rest is unchanged."""
    pos = {names[j]: k for k, j in enumerate(lift_ids)}
    corners = ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP")
    ref_ids = [pos[n] for n in ("TORSO",) + corners if n in pos]
    sh_ids = [pos[n] for n in corners if n in pos]
    if not ref_ids or not sh_ids:
        return pts
    zr = zsurf[:, ref_ids]
    ref = torch.nanmedian(torch.where(zr > 0, zr, torch.full_like(zr, float("nan"))), dim=1).values  # (B,)
    zs = zsurf[:, sh_ids]
    off = (status[:, sh_ids] == 0) & torch.isfinite(ref).unsqueeze(-1) & ((zs - ref.unsqueeze(-1)).abs() > st.torso_band)
    if not bool(off.any()):
        return pts
    refs = torch.nan_to_num(ref, nan=0.0).unsqueeze(-1).expand_as(zs)
    pix = joints_2d[:, [lift_ids[k] for k in sh_ids]]
    z2 = _robust_depth(depth, pix, max(st.window, st.retry_window), st.band, st.near_quantile, mask,
                       (refs - st.torso_band, refs + st.torso_band))
    use = off & (z2 > 0)
    p2 = camera.backproject(torch.nan_to_num(pix, nan=0.0), torch.where(use, z2, torch.ones_like(z2)))
    p2 = p2 + radii[sh_ids].to(p2).view(1, -1, 1) * _unit_rays(camera, torch.nan_to_num(pix, nan=0.0))
    out = pts.clone()
    out[:, sh_ids] = torch.where(use.unsqueeze(-1), p2, pts[:, sh_ids])
    return out


def _frame_with_z(z):
    """A rotation ``(..., 3, 3)`` whose third column is the unit vector ``z (..., 3)``."""
    ex = torch.zeros_like(z)
    ex[..., 0] = 1.0
    ey = torch.zeros_like(z)
    ey[..., 1] = 1.0
    helper = torch.where((z[..., :1].abs() < 0.9), ex, ey)
    y = torch.linalg.cross(z, helper, dim=-1)
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x = torch.linalg.cross(y, z, dim=-1)
    return torch.stack([x, y, z], -1)


_STATUS = {1: "not detected (NaN)", 2: "outside the image", 3: "no valid depth around it"}


def _reasons(jstatus, lj, names, inferred, reach_ok, admissible, placed=None, partial=None, searched=None):
    out = []
    js, inf_, ro, ad = jstatus.tolist(), inferred.tolist(), reach_ok.tolist(), admissible.tolist()
    none4 = [[False] * 4 for _ in js]
    pl = placed.tolist() if placed is not None else none4
    pa = partial.tolist() if partial is not None else none4
    se = searched.tolist() if searched is not None else none4
    for b in range(len(js)):
        row = []
        for l in range(4):
            if not inf_[b][l]:
                bad = [f"{names[j]} {_STATUS[js[b][j]]}" for j in (int(lj[l, 0]), int(lj[l, 2])) if js[b][j] != 0]
                mid = names[int(lj[l, 1])]
                if pa[b][l]:
                    row.append("partial: " + "; ".join(bad) + f"; {mid} alone, from the depth of the segment to it "
                               "(the end's depth searched along its ray)")
                    continue
                if se[b][l]:
                    bad.append(f"too little of the segment to {mid} on the observed surface")
                row.append("not inferred: " + "; ".join(bad))
                continue
            notes = []
            if pl[b][l]:
                notes.append(f"{names[int(lj[l, 2])]} no valid depth around it (occluded?), placed at "
                             f"{names[int(lj[l, 0])]}'s depth")
            if not ro[b][l]:
                notes.append("out of reach, clamped along the base->end ray")
            elif not ad[b][l]:
                notes.append("no candidate within the joint limits (limits relaxed)")
            row.append("ok: " + "; ".join(notes) if notes else "ok")
        out.append(row)
    return out


class _Best(NamedTuple):
    phi: torch.Tensor  # (B, 4)
    branch: torch.Tensor
    hyp: torch.Tensor  # which end hypothesis
    ds: torch.Tensor
    dh: torch.Tensor
    cost: torch.Tensor
    E: torch.Tensor  # (B, 4, 3)
    S: torch.Tensor
    H: torch.Tensor
    q: torch.Tensor  # (B, 4, 3)
    reach: torch.Tensor  # (B, 4)
    admissible: torch.Tensor  # (B, 4) some candidate within the limits


class _Search:
    """Candidate limbs: IK elbow of a branch, turned by the swivel, ends moved along their rays."""

    def __init__(self, body, lengths, Rb, S0, ends, ray_s, prep, st):
        dt, dev = S0.dtype, S0.device
        self.Rb, self.S0, self.ray_s, self.prep, self.st = Rb, S0, ray_s, prep, st
        self.ends = ends  # (B, 4, G, 3): the end hypotheses, each moved along its own ray
        self.end_rays = ends / ends.norm(dim=-1, keepdim=True)
        self.hypotheses = ends.shape[2]
        dh = body.dh_tables(dt, dev).unsqueeze(0).repeat(lengths.shape[0], 1, 1, 1)  # (B, 4, 6, 4)
        dh[:, :, 1, 2], dh[:, :, 2, 2] = lengths[..., 0], lengths[..., 1]
        self.dh = dh.unsqueeze(2)  # (B, 4, 1, 6, 4): broadcasts over (B, 4, K)
        self.lim = body.limits.to(dt).to(dev)[:, None, :3]  # (4, 1, 3, 2)
        self.len = lengths  # (B, 4, 2)
        self.swl = body.swivel_limits.to(dt).to(dev)  # (4, 2)

    def evaluate(self, phi, branch, hyp, ds, dh):
        """All ``(B, 4, K)`` -> cost (B, 4, K), E, S, H (B, 4, K, 3), q123 (B, 4, K, 3), reach, admissible."""
        S = self.S0.unsqueeze(2) + ds.unsqueeze(-1) * self.ray_s.unsqueeze(2)
        if self.hypotheses == 1:
            H = self.ends + dh.unsqueeze(-1) * self.end_rays
        else:
            ix = hyp.unsqueeze(-1).expand(*hyp.shape, 3)
            H = torch.gather(self.ends, 2, ix) + dh.unsqueeze(-1) * torch.gather(self.end_rays, 2, ix)
        v = H - S
        Rb = self.Rb.unsqueeze(2)
        p = (Rb.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
        e = torch.where(branch == 0, 1.0, -1.0).to(p.dtype)
        # the elbow point of branch e: (elbow e, shoulder +1) or, the same point, (elbow -e, shoulder -1)
        qs, within = [], []
        for ee, sgn in ((e, 1.0), (-e, -1.0)):
            q123, ok, D = _position_ik(self.dh, p, ee, torch.full_like(e, sgn))
            w = torch.remainder(q123 + math.pi, 2 * math.pi) - math.pi
            within.append(((w >= self.lim[..., 0] - 1e-9) & (w <= self.lim[..., 1] + 1e-9)).all(-1))
            qs.append(q123)
        q = torch.where(within[0].unsqueeze(-1), qs[0], qs[1])
        adm = within[0] | within[1]
        reach = ok
        th1 = qs[0][..., 0] + self.dh[..., 0, 0]
        th2 = qs[0][..., 1] + self.dh[..., 1, 0]
        a2 = self.len[..., :1]  # (B, 4, 1)
        eb = a2.unsqueeze(-1) * torch.stack(
            [torch.cos(th1) * torch.cos(th2), torch.sin(th1) * torch.cos(th2), torch.sin(th2)], -1)
        e0 = (Rb @ eb.unsqueeze(-1)).squeeze(-1)
        axis = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        E = S + _rotate_about(e0, axis, phi)
        adm = adm & (phi >= self.swl[:, :1] - 1e-9) & (phi <= self.swl[:, 1:] + 1e-9)
        cost = self.prep.cost(S, E, H) + self.prep.detected_cost(E) + self.st.swivel_prior * (phi / math.pi) ** 2
        if self.st.depth_search > 0:
            cost = cost + self.st.depth_prior * ((ds / self.st.depth_search) ** 2 + (dh / self.st.depth_search) ** 2)
        return cost, E, S, H, q, reach, adm

    def best(self, phi, branch, hyp, ds, dh, any_adm=None, extra=None, index=None) -> _Best:
        """The cheapest candidate; ``any_adm (B, 4)``: False where the limits are relaxed
        (default: where no candidate given here is within them). ``extra(S, E) -> (B, 4, K)``
        adds a cost; ``index(cost, E, S) -> (B, 4, 1)`` picks the candidate instead of the
        argmin (the temporal smoothing)."""
        cost, E, S, H, q, reach, adm = self.evaluate(phi, branch, hyp, ds, dh)
        total = cost if extra is None else cost + extra(S, E)
        if any_adm is None:
            any_adm = adm.any(-1)
        adm = adm | ~any_adm.unsqueeze(-1)
        total = torch.where(adm, total, torch.full_like(total, float("inf")))
        k = total.argmin(-1, keepdim=True) if index is None else index(total, E, S)

        def pick(x):
            if x.dim() == 3:
                return torch.gather(x, -1, k).squeeze(-1)
            return torch.gather(x, 2, k.unsqueeze(-1).expand(*k.shape, x.shape[-1])).squeeze(2)

        return _Best(pick(phi), pick(branch), pick(hyp), pick(ds), pick(dh), pick(cost), pick(E), pick(S), pick(H), pick(q),
                     pick(reach), any_adm)


# ---------------------------------------------------------------------------------- temporal
def _transition(a, b, weight, sigma, cap):
    """``weight · min(|a - b|² / sigma², cap)`` over the last dim; 0 where either is NaN."""
    c = weight * (((a - b) ** 2).sum(-1) / (sigma * sigma)).clamp_max(cap)
    return torch.where(torch.isnan(c), torch.zeros_like(c), c)


def _chain_links(sequence) -> list[int]:
    """``pred[t]``: the last earlier row with the same non-None key, else -1."""
    last: dict = {}
    pred = []
    for t, key in enumerate(sequence):
        if key is None:
            pred.append(-1)
            continue
        pred.append(last.get(key, -1))
        last[key] = t
    return pred


def smooth_choices(
    unary: torch.Tensor,
    offsets: torch.Tensor,
    pred: Sequence[int] | torch.Tensor,
    weight: float,
    sigma: float,
    cap: float = float("inf"),
) -> torch.Tensor:
    """Jointly chosen candidates over video frames (Viterbi): the temporal smoothing of the
    elbow/knee choice.

    Minimises, per limb, ``sum_t unary[t, k_t] + sum_{t: pred[t] >= 0} w · min(|offsets[t, k_t]
    - offsets[pred[t], k_pred]|² / sigma², cap)`` exactly (dynamic programming along each
    chain of rows linked by ``pred``). A transition with a NaN offset costs 0 (the chain is
    cut there for that limb, e.g. a limb not inferred).

    Args:
        unary: ``(T, L, K)`` cost of candidate ``k`` of limb ``l`` in row ``t`` (``inf``:
            excluded; each row needs a finite one), floating.
        offsets: ``(T, L, K, 3)`` mm, what the transition compares (in :func:`lift_pose`: the
            elbow/knee minus the shoulder/hip, camera frame), same dtype; NaN allowed.
        pred: ``T`` ints, the previous row (earlier, ``< t``) of row ``t``'s chain, or -1;
            each row is the predecessor of at most one row (chains, not trees).
        weight, sigma (mm), cap: the transition cost (``weight >= 0``, ``sigma > 0``).

    Returns:
        ``(T, L)`` int64 chosen candidates (the argmin of ``unary`` where ``weight == 0`` or
        no row is linked).
    """
    check_tensor(unary, "unary", ["T", "L", "K"], floating=True)
    check_tensor(offsets, "offsets", list(unary.shape) + [3], floating=True)
    if offsets.dtype != unary.dtype:
        raise ValueError(f"offsets: dtype {offsets.dtype} differs from unary's {unary.dtype}")
    T = unary.shape[0]
    pred = [int(p) for p in (pred.tolist() if isinstance(pred, torch.Tensor) else pred)]
    if len(pred) != T:
        raise ValueError(f"pred: expected {T} entries, got {len(pred)}")
    if any(not -1 <= p < t for t, p in enumerate(pred)):
        raise ValueError("pred: every entry must be -1 or an earlier row")
    linked = [p for p in pred if p >= 0]
    if len(linked) != len(set(linked)):
        raise ValueError("pred: a row is the predecessor of several rows (chains only)")
    if not float(weight) >= 0 or not float(sigma) > 0:
        raise ValueError(f"weight, sigma: expected weight >= 0 and sigma > 0, got {weight}, {sigma}")
    return _smooth_choices(unary, offsets, pred, float(weight), float(sigma), float(cap))


def _smooth_choices(unary, offsets, pred, weight, sigma, cap):
    T, L, K = unary.shape
    u = torch.where(torch.isnan(unary), torch.full_like(unary, float("inf")), unary)
    D = u.clone()
    back = torch.zeros((T, L, K), dtype=torch.long, device=unary.device)
    for t in range(T):
        p = pred[t]
        if p < 0:
            continue
        tr = _transition(offsets[p].unsqueeze(2), offsets[t].unsqueeze(1), weight, sigma, cap)  # (L, Kp, Kt)
        m, arg = (D[p].unsqueeze(-1) + tr).min(1)
        D[t] = u[t] + m
        back[t] = arg
    has_succ = set(p for p in pred if p >= 0)
    out = torch.zeros((T, L), dtype=torch.long, device=unary.device)
    for t in reversed(range(T)):
        if t in has_succ:
            continue
        k = D[t].argmin(-1)  # (L,)
        r = t
        while True:
            out[r] = k
            if pred[r] < 0:
                break
            k = torch.gather(back[r], 1, k.unsqueeze(-1)).squeeze(-1)
            r = pred[r]
    return out


class _TemporalChooser:
    """Stage A's choice for keyed rows: the Viterbi over the (swivel x branch) states, each
    state's cost the cheapest of its end-depth corrections; then the neighbours' choices
    as a cost for the fine grid."""

    def __init__(self, sequence, previous, inferred, n_swivel, inner, st):
        self.pred = _chain_links(sequence)
        self.succ = [-1] * len(self.pred)
        for t, p in enumerate(self.pred):
            if p >= 0:
                self.succ[p] = t
        self.first = next((t for t, k in enumerate(sequence) if k is not None), None)
        self.previous, self.inferred = previous, inferred
        self.states, self.inner, self.st = 2 * n_swivel, inner, st
        self.prev_off = self.next_off = None

    def _tr(self, a, b):
        st = self.st
        return _transition(a, b, st.temporal_weight, st.temporal_sigma, st.temporal_cap)

    def __call__(self, cost, E, S):
        B = cost.shape[0]
        U = cost.reshape(B, 4, self.states, self.inner)
        u, j = U.min(-1)  # (B, 4, states): each state's best end-depth correction
        V = (E - S).reshape(B, 4, self.states, self.inner, 3)
        V = torch.gather(V, 3, j[..., None, None].expand(B, 4, self.states, 1, 3)).squeeze(3)
        V = torch.where(self.inferred[..., None, None], V, torch.full_like(V, float("nan")))
        if self.previous is not None and self.first is not None:
            u = u.clone()
            u[self.first] = u[self.first] + self._tr(self.previous.to(V).unsqueeze(1), V[self.first])
        k = _smooth_choices(u, V, self.pred, self.st.temporal_weight, self.st.temporal_sigma, self.st.temporal_cap)
        chosen = torch.gather(V, 2, k[..., None, None].expand(B, 4, 1, 3)).squeeze(2)  # (B, 4, 3)
        nanv = torch.full_like(chosen[0], float("nan"))
        prev = [chosen[p] if p >= 0 else nanv for p in self.pred]
        if self.previous is not None and self.first is not None:
            prev[self.first] = self.previous.to(chosen)
        self.prev_off = torch.stack(prev)
        self.next_off = torch.stack([chosen[n] if n >= 0 else nanv for n in self.succ])
        return (k * self.inner + torch.gather(j, 2, k.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1)

    def neighbour_cost(self, S, E):
        v = E - S  # (B, 4, K, 3)
        return self._tr(self.prev_off.unsqueeze(2), v) + self._tr(self.next_off.unsqueeze(2), v)


class _Prep:
    """The frame-constant parts of the candidate scoring: one polisphere sub-layout per limb."""

    def __init__(self, joints_3d, lj, spec, depth, camera, mask, st, mid_2d=None):
        self.base = torch.nan_to_num(joints_3d, nan=0.0)
        self.lj = lj
        static = _static_layouts(spec, lj, self.base.dtype, self.base.device)
        self.specs, self.layouts, torso_spec, self.free = static
        # the torso's spheres (from the lifted shoulders and hips) and, per limb, the spheres
        # that must stay out of them (self.free): all but the half of the upper arm at the joint
        self.torso = None
        if st.collision_weight > 0:
            from dpm4d_torch.kinematics.polisphere import body_spheres

            tc, tr, _ = body_spheres(self.base, torso_spec)
            self.torso = (tc, tr)
        self.depth, self.camera, self.mask, self.st = depth, camera, mask, st
        self.mid_2d = None
        if mid_2d is not None and bool(torch.isfinite(mid_2d).all(-1).any()):
            self.mid_2d = mid_2d  # (B, 4, 2) px, NaN where not detected

    def detected_cost(self, E: torch.Tensor) -> torch.Tensor:
        """``(B, 4, K)``: ``detected_weight · min(|project(E) - detected| / detected_sigma, detected_cap)``."""
        st = self.st
        if self.mid_2d is None:
            return torch.zeros(E.shape[:3], dtype=E.dtype, device=E.device)
        uv = self.camera.project(E)
        d = (uv - self.mid_2d.unsqueeze(2)).norm(dim=-1) / st.detected_sigma
        c = st.detected_weight * d.clamp_max(st.detected_cap)
        return torch.where(torch.isfinite(c), c, torch.zeros_like(c))

    def _spheres(self, l: int, S, E, H):
        """``(B, K, S, 3)`` centres and ``(B, K, S)`` radii of limb ``l`` for candidates ``(B, K, 3)``."""
        from dpm4d_torch.kinematics.polisphere import body_spheres

        B, K, _ = E.shape
        lay = self.layouts[l]
        if lay is None:
            J = self.base.shape[1]
            sk = self.base.unsqueeze(1).repeat(1, K, 1, 1)  # (B, K, J, 3)
            sk[:, :, self.lj[l, 0]], sk[:, :, self.lj[l, 1]], sk[:, :, self.lj[l, 2]] = S, E, H
            c, r, _ = body_spheres(sk.reshape(B * K, J, 3), self.specs[l])
            return c.reshape(B, K, -1, 3), r.reshape(B, K, -1)
        W, D, off, facing, f, r = lay
        j3 = torch.stack([S, E, H], 2)  # (B, K, 3, 3)
        c = torch.einsum("sj,bkjc->bksc", W, j3)
        if bool((off != 0).any()):
            d = torch.einsum("sj,bkjc->bksc", D, j3)
            d = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-9)
            if f is not None:
                fn, names, jb = f
                sk = self.base.unsqueeze(1).expand(B, K, -1, -1).clone()
                sk[:, :, jb] = S
                fv = fn(sk.reshape(B * K, -1, 3), names).reshape(B, K, 1, 3)
                d = torch.where(facing.view(1, 1, -1, 1), fv, d)
            c = c + off.view(1, 1, -1, 1) * d
        return c, r.expand(B, K, -1)

    def upper_on_surface(self, S: torch.Tensor, E: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
        """``(B, 4)`` int: how many spheres of each limb's upper arm / thigh (for ``S, E, H (B, 4, 3)``)
        lie on the observed surface (their front within ``2 · tolerance`` of a reading)."""
        out = []
        for l in range(4):
            c, r = self._spheres(l, S[:, l : l + 1], E[:, l : l + 1], H[:, l : l + 1])
            up = self.specs[l].part_id == self.specs[l].part_id[0]
            c, r = c[:, :, up.to(c.device)], r[:, :, up.to(c.device)]
            e, D, inside, _, fin = _surface_gap(c, r, self.depth, self.camera)
            on = fin & inside & (D > 0) & (e.abs() <= 2 * self.st.tolerance)
            out.append(on.sum(-1)[:, 0])
        return torch.stack(out, 1)

    def cost(self, S: torch.Tensor, E: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
        """Candidate ``S, E, H (B, 4, K, 3)`` (base, elbow/knee, end) -> ``(B, 4, K)`` evidence cost."""
        spheres = [self._spheres(l, S[:, l], E[:, l], H[:, l]) for l in range(4)]
        hidden = None
        if self.st.self_occlusion:
            hidden = torch.cat([_self_hidden(c, r, self.camera) for c, r in spheres], -1)
        # the four limbs' spheres side by side: one pass of the per-sphere cost (elementwise)
        per = _sphere_cost(torch.cat([c for c, _ in spheres], 2), torch.cat([r for _, r in spheres], 2),
                           self.depth, self.camera, self.mask, self.st, hidden)
        out, a = [], 0
        for c, _ in spheres:
            out.append(per[..., a : a + c.shape[2]].sum(-1))
            a += c.shape[2]
        if self.torso is not None:  # arms: a thigh is jointed to the torso, a shin seldom reaches it
            K = S.shape[2]
            arm_c = torch.cat([spheres[l][0][:, :, self.free[l]] for l in range(2)], 1)
            arm_r = torch.cat([spheres[l][1][:, :, self.free[l]] for l in range(2)], 1)
            pen = self.st.collision_weight * _penetration(arm_c, arm_r, *self.torso, self.st.collision_margin)
            out[0], out[1] = out[0] + pen[:, :K], out[1] + pen[:, K:]
        return torch.stack(out, 1)


#: per polisphere layout (by identity): its limb sub-layouts and their 3-joint forms
_STATIC: dict = {}


def _static_layouts(spec, lj, dt, dev):
    """``(specs, layouts, torso spec, free)`` of :class:`_Prep`, computed once per layout,
    dtype and device: the sub-layout of each limb, its spheres as functions of its three
    joints only (the layout's weights on base, middle, end: ``(W (S, 3), D (S, 3), offset (S,),
    facing (S,), facing function or None, radii (S,))``, or None where the layout reads other
    joints), the torso's sub-layout and the spheres that the collision test checks."""
    import weakref

    from dpm4d_torch.kinematics.polisphere import _facing, body_spheres

    key = (id(spec), tuple(int(j) for j in lj.flatten()), dt, str(dev))
    hit = _STATIC.get(key)
    if hit is not None and hit[0]() is spec:
        return hit[1]
    specs = [_sub_spec(spec, parts) for parts in _LIMB_PARTS]
    layouts = []
    for l, sp in enumerate(specs):
        cols = [int(j) for j in lj[l]]
        rest = torch.ones(sp.weights.shape[1], dtype=torch.bool)
        rest[cols] = False
        lay = None
        if not bool((sp.weights[:, rest] != 0).any()) and not bool((sp.dir_weights[:, rest] != 0).any()):
            f = None
            if bool(sp.facing.any()):  # the body's facing: the torso's, with this limb's base moved
                if sp.joint_names[cols[0]] in ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP"):
                    f = (_facing, sp.joint_names, cols[0])
                else:
                    layouts.append(None)
                    continue
            _, r, _ = body_spheres(torch.zeros(1, sp.weights.shape[1], 3, dtype=dt, device=dev), sp)
            lay = (sp.weights[:, cols].to(dt).to(dev), sp.dir_weights[:, cols].to(dt).to(dev),
                   sp.offset.to(dt).to(dev), sp.facing.to(dev), f, r[0])
        layouts.append(lay)
    free = [~((sp.part_id == sp.part_id[0]) & (sp.lam < 0.5)).to(dev) for sp in specs]
    out = (specs, layouts, _sub_spec(spec, ("torso",)), free)
    if len(_STATIC) > 64:
        _STATIC.clear()
    _STATIC[key] = (weakref.ref(spec), out)
    return out


def _self_hidden(c, r, camera):
    """``(B, K, S)`` bool: sphere ``i``'s centre is seen behind another sphere ``j`` of the same
    candidate (its projected centre within ``j``'s projected radius, ``j`` nearer): the observed
    surface in front of ``i`` is the limb itself (a forearm pointing at the camera behind its
    hand), not an occluder."""
    z = c[..., 2].clamp_min(1.0)
    u = camera.fx * c[..., 0] / z
    v = camera.fy * c[..., 1] / z
    rp = camera.fx * r / z  # projected radius (px)
    du = u.unsqueeze(-1) - u.unsqueeze(-2)  # (B, K, S_i, S_j)
    dv = v.unsqueeze(-1) - v.unsqueeze(-2)
    cover = (du * du + dv * dv < (rp * rp).unsqueeze(-2)) & (z.unsqueeze(-2) + r.unsqueeze(-2) < z.unsqueeze(-1))
    return cover.any(-1)


def _penetration(c, r, tc, tr, margin):
    """``(B, K)`` mm / 50: how deep the spheres ``c, r (B, K, S)`` sink into the torso spheres
    ``tc (B, T, 3), tr (B, T)`` beyond ``margin`` mm, summed over the limb's spheres (each its
    deepest); the polisphere collision test as a cost."""
    from dpm4d_torch.kinematics import native

    out = native.penetration(c, r, tc, tr, margin)
    if out is not None:
        return out
    B, K, S, _ = c.shape
    d = torch.cdist(c.reshape(B, K * S, 3), tc).reshape(B, K, S, -1)  # (B, K, S, T)
    pen = (r.unsqueeze(-1) + tr[:, None, None] - margin - d).clamp_min(0)
    return pen.amax(-1).sum(-1) / 50.0


def _sub_spec(spec, parts):
    """The rows of a polisphere spec that belong to the named parts (same joint layout)."""
    import dataclasses

    from dpm4d_torch.kinematics.polisphere import PART_NAMES

    ids = torch.tensor([PART_NAMES.index(p) for p in parts])
    rows = (spec.part_id.unsqueeze(-1) == ids).any(-1)
    return dataclasses.replace(
        spec, weights=spec.weights[rows], dir_weights=spec.dir_weights[rows], facing=spec.facing[rows],
        offset=spec.offset[rows], part_id=spec.part_id[rows], lam=spec.lam[rows],
    )


# ---------------------------------------------------------------------------------- wrappers
def lift_joints(joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any, body: BodyModel | None = None, **kw):
    """The evaluation pipeline's lifter (``evaluation.pipeline.Lifter``): see :func:`lift_pose`.

    Returns:
        ``(joints_3d (B, 15, 3), joints_2d (B, 15, 2), extras)`` with ``extras`` a dict of
        ``q (B, 4, 6)``, ``swivel (B, 4)``, ``inferred (B, 4)``, ``reachable (B, 4)``,
        ``cost (B, 4)``, ``root (B, 4, 4)``, ``lengths (B, 4, 2)``, ``q_determined (B, 4, 6)``
        (which angles of ``q`` the input determines; the others are NaN, see
        :class:`LiftResult`) and ``reasons`` (B lists of 4 strings). Detected elbows/knees in
        ``joints_2d`` are replaced by the IK ones.
    """
    r = lift_pose(joints_2d, depth, camera, body, **kw)
    extras = {"q": r.q, "swivel": r.swivel, "inferred": r.inferred, "reachable": r.reachable,
              "cost": r.cost, "reasons": r.reasons, "root": r.root, "lengths": r.lengths,
              "q_determined": r.q_determined, "partial": r.partial}
    return r.joints_3d, r.joints_2d, extras


class KinematicLifter(nn.Module):
    """A configured lifter: ``lifter(joints_2d, depth, camera) -> (joints_3d, joints_2d, extras)``.

    The thin ``nn.Module`` twin of :func:`lift_joints` (it holds the body, the polisphere
    layout, the settings and an optional length estimator; no parameters).

    Holds a body model, the polisphere layout and settings, and optionally a
    :class:`~dpm4d_torch.kinematics.limb_lengths.LimbLengthEstimator` that is updated from every
    call's lifted shoulders/hands/hips/feet (for one subject's video; leave it ``None`` when
    a batch mixes subjects) and supplies the link lengths. Without an estimator and without
    explicit ``settings``, the lengths are scaled per frame by the torso (``scale_to_torso``).

    Video path: called with ``sequence`` (one key per row, rows in time order, e.g.
    ``(subject, video)``; ``evaluation.pipeline`` passes them because ``accepts_sequence``)
    and ``settings.temporal_weight > 0``, the elbow/knee choices of each sequence's frames
    are smoothed jointly within the call (:func:`smooth_choices`) and, across calls, towards
    the last keyed frame of the previous call when the key continues (an online carry:
    earlier calls are not revisited). :meth:`reset` forgets the carry.
    """

    #: the evaluation pipeline passes ``sequence=`` to lifters that declare this
    accepts_sequence = True

    def __init__(self, body: BodyModel | None = None, settings: LiftingSettings | None = None,
                 estimator: Any = None, spec: Any = None):
        super().__init__()
        self.body = load_body("default") if body is None else body
        # without a length estimator the subject's size is unknown: scale lengths by the torso
        self.settings = LiftingSettings(scale_to_torso=estimator is None) if settings is None else settings
        self.estimator = estimator
        self.spec = _default_spec(self.body) if spec is None else spec
        self._carry: tuple | None = None  # (key, (4, 3) elbow/knee - shoulder/hip of its last frame)

    def reset(self) -> None:
        """Forget the temporal carry (and the length estimator's frames, if any)."""
        self._carry = None
        if self.estimator is not None:
            self.estimator.reset()

    def forward(self, joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any, mask: torch.Tensor | None = None,
                sequence: Sequence[Hashable | None] | None = None):
        """Lift one batch; ``depth`` is cast to ``joints_2d``'s dtype (the pipeline may mix them).

        ``sequence``: None, or one key per row (None for rows outside any video chain), see
        :func:`lift_pose`."""
        if isinstance(depth, torch.Tensor) and isinstance(joints_2d, torch.Tensor) and joints_2d.is_floating_point():
            depth = depth.to(joints_2d.dtype)
        body = self.body
        if self.estimator is not None:
            pts = lift_pose(joints_2d, depth, camera, body, spec=self.spec, mask=mask, settings=self.settings)
            self.estimator.update(pts.joints_3d)
            body = body.with_limb_lengths(self.estimator.lengths())
        previous = None
        keys = None if sequence is None or self.settings.temporal_weight <= 0 else list(sequence)
        if keys is not None:
            first = next((k for k in keys if k is not None), None)
            if first is not None and self._carry is not None and self._carry[0] == first:
                previous = self._carry[1].to(joints_2d.dtype)
        out = lift_joints(joints_2d, depth, camera, body, spec=self.spec, mask=mask, settings=self.settings,
                          sequence=keys, previous=previous)
        if keys is not None:
            last = max((t for t, k in enumerate(keys) if k is not None), default=None)
            if last is not None:
                lj = body.limb_joints.to(out[0].device)
                self._carry = (keys[last], (out[0][last, lj[:, 1]] - out[0][last, lj[:, 0]]).detach())
        return out


def make_lifter(body: Any = None, settings: Mapping | None = None) -> KinematicLifter:
    """A :class:`KinematicLifter` from a config value (used by ``evaluation.run.build_lifter``).

    Args:
        body: None (``configs/body/default.yaml``), a config name or YAML path, a mapping
            ``{name: ..., height: ...}``, or a :class:`BodyModel`.
        settings: optional mapping of :class:`LiftingSettings` fields overriding
            ``configs/body/lifting.yaml`` (where ``scale_to_torso`` is true: one body config
            for subjects of any size).
    """
    if body is None or isinstance(body, BodyModel):
        bm = load_body("default") if body is None else body
    elif isinstance(body, (str, Path)):
        bm = load_body(body)
    elif isinstance(body, Mapping) or hasattr(body, "get"):
        bm = load_body(body.get("name", "default"), height=body.get("height", None))
    else:
        raise ValueError(f"body: expected None, a name/path, a mapping or a BodyModel, got {type(body).__name__}")
    kw = dataclasses.asdict(load_lifting_settings())
    kw.update(dict(settings or {}))
    try:
        st = LiftingSettings(**kw)
    except TypeError as e:
        raise ValueError(f"settings: {e}") from None
    return KinematicLifter(bm, st)


def load_lifting_settings(path: str | Path | None = None) -> LiftingSettings:
    """:class:`LiftingSettings` from a YAML mapping (default ``configs/body/lifting.yaml``).

    Raises:
        ValueError: no such file, not YAML, or a key that is not a setting (named with the file).
    """
    from dpm4d_torch.io import load_yaml

    p = CONFIG_DIR / "body" / "lifting.yaml" if path is None else Path(path)
    if not p.is_file():
        raise ValueError(f"path: no lifting settings file {p}")
    data = load_yaml(p) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping of settings")
    fields = {f.name for f in dataclasses.fields(LiftingSettings)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ValueError(f"{p}: unknown lifting settings {unknown}")
    return LiftingSettings(**data)
