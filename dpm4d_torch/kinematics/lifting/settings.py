"""The lifting's settings: :class:`LiftingSettings` and their YAML file (``configs/body/lifting.yaml``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from dpm4d_torch.io import load_yaml
from dpm4d_torch.paths import config_dir

__all__ = ["LiftingSettings", "load_lifting_settings"]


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
        far_depth: mm; no joint far from the detected body is output. The 2-D detection fixes a
            joint's viewing ray, so only its depth can be wrong: a hand / foot is **off the body**
            where it lies more than ``far_depth`` mm farther from its shoulder / hip than the
            nearest point of its ray that the limb can reach (``a2 + a3``, the lengths used; where
            the ray passes out of reach, its closest approach), and a shoulder / hip likewise from
            the TORSO joint (reach ``4/3 ·`` the model's TORSO -> base distance, the largest torso
            scale). Such a reading is of the background or of an object before the body (a depth
            sample on the wall behind the hand); the joint is NaN with that reason and its limb is
            not inferred. ``inf`` turns the test off.
        short_arm, short_leg: a hand / foot lifted nearer its shoulder / hip than this fraction of
            the limb's reach ``a2 + a3`` is taken for no end of the limb (the detection stopped short
            of it: a foot placed where an occluder or the segmentation cut the shin) and handled as
            an end without depth (``occluded_ends``; the reason says "lifted too near its base").
            0 (default): off; a bent limb comes as near (the natural knee range down to 0.64).
        partial_search: how the elbow / knee of a limb whose end is hidden (``occluded_ends =
            "search"``) is placed: ``"upper"`` (default) from the upper arm / thigh alone,
            :func:`~dpm4d_torch.kinematics.lifting.search._search_upper` (joints 1-2 over a grid
            within the limits, the hidden end giving nothing); ``"ray"``: the whole limb with the
            end's depth searched along its detected ray (which is the detection that failed).
        upper_steps, upper_prior: the ``q1 x q2`` grid size of ``"upper"`` and its cost
            ``upper_prior · Σ ((q - m) / w)²`` towards the middle ``m`` of the body's natural
            range (half-width ``w``).
        mid_2d_fallback: the 2-D elbow / knee of a limb that is not inferred (nor ``partial``):
            ``"none"`` (NaN), ``"detected"`` (the input's elbow / knee where it has one, else NaN)
            or ``"midpoint"`` (that, else the midpoint of the detected shoulder / hip and hand /
            foot). Either way inside the image or NaN.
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
    far_depth: float = 300.0
    short_arm: float = 0.0
    short_leg: float = 0.0
    partial_search: str = "upper"
    upper_steps: int = 9
    upper_prior: float = 0.3
    mid_2d_fallback: str = "none"
    collision_weight: float = 1.0
    collision_margin: float = 20.0
    temporal_weight: float = 2.0
    temporal_sigma: float = 40.0
    temporal_cap: float = 4.0


def load_lifting_settings(path: str | Path | None = None) -> LiftingSettings:
    """:class:`LiftingSettings` from a YAML mapping (default ``configs/body/lifting.yaml``).

    Raises:
        ValueError: no such file, not YAML, or a key that is not a setting (named with the file).
    """
    p = config_dir() / "body" / "lifting.yaml" if path is None else Path(path)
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
