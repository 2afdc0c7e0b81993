"""Lines 11-12 of Algorithm 1 for a batch of frames: :func:`lift_pose`, step by step.

1. :func:`_lift_observed`: the detected shoulders, hands, hips, feet (and head, neck, torso)
   lifted through depth, with the retries for ends that missed their limb or have no depth;
2. the torso frame (:func:`~dpm4d_torch.kinematics.lifting.torso.torso_frame`) and from it
   each limb's DH base frame;
3. :func:`_link_lengths` and :func:`_end_hypotheses`, then the candidate search
   (:mod:`~dpm4d_torch.kinematics.lifting.search`) scored by the depth evidence
   (:mod:`~dpm4d_torch.kinematics.lifting.evidence`);
4. :func:`_joint_angles`: q1..q3 of the chosen candidates, the wrist/ankle angles where the
   end's orientation is given; then the outputs and their reasons.
"""

from __future__ import annotations

from typing import Any, Hashable, Sequence

import torch

from dpm4d_torch._validation import check_depth, check_tensor
from dpm4d_torch.kinematics.body import BodyModel, axis_angle_matrix, load_body
from dpm4d_torch.kinematics.ik import _orientation_ik
from dpm4d_torch.kinematics.lifting.depth import _lift_points, _near_surface_points
from dpm4d_torch.kinematics.lifting.evidence import _default_spec, _LimbEvidence
from dpm4d_torch.kinematics.lifting.result import LiftResult, _reasons
from dpm4d_torch.kinematics.lifting.search import _CandidateSearch, _search_limbs, _search_upper
from dpm4d_torch.kinematics.lifting.settings import LiftingSettings
from dpm4d_torch.kinematics.lifting.torso import _corners_on_torso, _torso_scale, _torso_scale_image, torso_frame

__all__ = ["lift_pose"]

#: The joints lifted from depth (CAD-60 names); elbows and knees come from IK.
_LIFTED = ("HEAD", "NECK", "TORSO", "LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HAND", "RIGHT_HAND",
           "LEFT_HIP", "RIGHT_HIP", "LEFT_FOOT", "RIGHT_FOOT")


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
        spec: a ``polisphere.PolisphereSpec`` (default: ``configs/body/polisphere.yaml``'s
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
    if settings.mid_2d_fallback not in ("none", "detected", "midpoint"):
        raise ValueError("settings.mid_2d_fallback: expected 'none', 'detected' or 'midpoint', "
                         f"got {settings.mid_2d_fallback!r}")
    if not settings.far_depth > 0:
        raise ValueError(f"settings.far_depth: expected a positive number of mm (inf: off), got {settings.far_depth!r}")
    if settings.partial_search not in ("ray", "upper"):
        raise ValueError(f"settings.partial_search: expected 'ray' or 'upper', got {settings.partial_search!r}")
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



def _lift_pose(joints_2d, depth, camera, body, mask, spec, end_rotations, end_directions, st, temporal=None):
    dt, dev = depth.dtype, depth.device
    names = body.joint_order
    lj = body.limb_joints.to(dev)  # (4, 3) base, middle, end
    nan = float("nan")

    # 1. lift the observed joints (not elbows/knees); shoulders / hips lifted off the body dropped
    joints_3d, jstatus, placed, end_radii = _lift_observed(joints_2d, depth, camera, body, mask, st, lj)
    off = torch.full(jstatus.shape, nan, dtype=dt, device=dev)  # mm beyond reach of the joints off the body
    _drop_off_body(joints_3d, jstatus, off, lj[:, 0], names.index("TORSO"),
                   4.0 / 3.0 * body.bases[:, :3, 3].norm(dim=-1).to(dt).to(dev).expand(joints_3d.shape[0], 4),
                   st.far_depth)
    if bool((jstatus[:, lj[:, 0]] == 4).any()):  # an end placed at an off-body base's depth is no placement
        unplace = placed & (jstatus[:, lj[:, 0]] == 4)
        jstatus[:, lj[:, 2]] = torch.where(unplace, torch.full_like(jstatus[:, lj[:, 2]], 3), jstatus[:, lj[:, 2]])
        joints_3d[:, lj[:, 2]] = torch.where(unplace.unsqueeze(-1), torch.full_like(joints_3d[:, lj[:, 2]], nan),
                                             joints_3d[:, lj[:, 2]])
        placed = placed & ~unplace
    # hands / feet lifted off the body (beyond their limb's reach along their rays) dropped
    lengths, scale = _link_lengths(body, joints_3d, joints_2d, camera, st)
    for l in range(4):
        _drop_off_body(joints_3d, jstatus, off, lj[l : l + 1, 2], int(lj[l, 0]), lengths[:, l : l + 1].sum(-1),
                       st.far_depth)
    # hands / feet lifted too near their shoulder / hip for the limb: their detection missed it
    placed = _hide_short_ends(joints_3d, jstatus, placed, joints_2d, camera, lengths, lj, st)

    # 2. torso frame -> limb base frames
    root, _ = torso_frame(joints_3d, names)
    base_rot = root[:, None, :3, :3] @ body.bases.to(dt).to(dev)[None, :, :3, :3]  # (B, 4, 3, 3)
    bases = joints_3d[:, lj[:, 0]]  # (B, 4, 3)
    ends = joints_3d[:, lj[:, 2]]
    searched = placed & (st.occluded_ends == "search")  # hidden ends searched along their rays
    inferred = ((jstatus[:, lj[:, 0]] == 0) & (jstatus[:, lj[:, 2]] == 0)) | searched  # the search runs for them
    # limbs not inferred get a harmless stand-in (a base 1 m ahead, the end 1 mm beside it)
    base0 = torch.where(inferred.unsqueeze(-1), torch.nan_to_num(bases, nan=0.0), torch.full_like(bases, 1000.0))
    end0 = torch.where(inferred.unsqueeze(-1), torch.nan_to_num(ends, nan=0.0), base0 + 1.0)
    base_ray = base0 / base0.norm(dim=-1, keepdim=True)

    # 3-4. IK candidates (branch, swivel, end-point depth corrections) scored by the evidence
    mid_2d = joints_2d[:, lj[:, 1]] if st.detected_weight > 0 else None  # detected elbows/knees, if any
    evidence = _LimbEvidence(joints_3d, lj, spec, depth, camera, mask, st, mid_2d)
    hypotheses = _end_hypotheses(end0, inferred, joints_2d[:, lj[:, 2]], depth, camera, end_radii, mask, st)
    search = _CandidateSearch(body, lengths, base_rot, base0, hypotheses, base_ray, evidence, st, scale)
    best = _search_limbs(search, searched, inferred, temporal, st)
    best, _ = search.check(best, inferred)  # the closed form against the chains (refined where it misses)
    any_adm = best.admissible
    reach_ok = best.reachable
    swivel = torch.where(reach_ok, best.swivel, torch.zeros_like(best.swivel))
    q123, middle, cbest = best.q123, best.middle, best.cost
    joints_3d[:, lj[:, 0]] = torch.where(inferred.unsqueeze(-1), best.base, joints_3d[:, lj[:, 0]])
    joints_3d[:, lj[:, 2]] = torch.where(inferred.unsqueeze(-1), best.end, joints_3d[:, lj[:, 2]])

    # 5. angles: q123 of the chosen branch; wrist from the end rotation if given
    q, det = _joint_angles(body, best, q123, swivel, base_rot, end_rotations, end_directions)
    det = det & inferred.unsqueeze(-1)

    partial = torch.zeros_like(inferred)
    if bool(searched.any()):
        # a hidden end searched along its ray: only the elbow / knee is kept, and only where
        # enough of the upper arm / thigh lies on the observed surface (the evidence that
        # placed it); the end's depth, hence the end and the angles, stay unknown
        if st.partial_search == "upper":  # the upper arm / thigh alone places the elbow / knee
            up = _search_upper(search, body, st)
            sm = searched.unsqueeze(-1)
            middle = torch.where(sm, up.middle, middle)
            joints_3d[:, lj[:, 0]] = torch.where(sm, up.base, joints_3d[:, lj[:, 0]])
            seen = evidence.upper_on_surface(up.base, up.middle, 2 * up.middle - up.base)
        else:
            seen = evidence.upper_on_surface(best.base, middle, best.end)
        partial = searched & (seen >= st.occluded_min_spheres)
        inferred = inferred & ~searched
        det = det & inferred.unsqueeze(-1)
        joints_3d[:, lj[:, 2]] = torch.where(searched.unsqueeze(-1), torch.full_like(ends, nan), joints_3d[:, lj[:, 2]])
    inf_m = inferred.unsqueeze(-1)
    middle = torch.where(inf_m | partial.unsqueeze(-1), middle, torch.full_like(middle, nan))
    joints_3d[:, lj[:, 1]] = middle
    q = torch.where(inf_m, q, torch.full_like(q, nan))
    swivel = torch.where(inferred, swivel, torch.full_like(swivel, nan))
    cbest = torch.where(inferred, cbest, torch.full_like(cbest, nan))
    reachable = inferred & reach_ok

    proj = camera.project(torch.where(torch.isfinite(joints_3d), joints_3d, torch.ones_like(joints_3d)))
    proj = torch.where(torch.isfinite(joints_3d).all(-1, keepdim=True), proj, torch.full_like(proj, nan))
    out_2d = joints_2d.clone()
    out_2d[:, lj[:, 1]] = proj[:, lj[:, 1]]
    # a hand / foot moved to its nearest-surface hypothesis is reported where the fit put it
    moved = inferred & (best.end_hypothesis > 0)
    out_2d[:, lj[:, 2]] = torch.where(moved.unsqueeze(-1), proj[:, lj[:, 2]], out_2d[:, lj[:, 2]])
    lifted = inferred | partial
    if st.mid_2d_fallback != "none":  # a limb not lifted: its detected elbow / knee, or the midpoint
        fallback = _fallback_middles(joints_2d, lj, st.mid_2d_fallback)
        out_2d[:, lj[:, 1]] = torch.where(lifted.unsqueeze(-1), out_2d[:, lj[:, 1]], fallback)
    # the joints placed here (elbows / knees, moved ends) that fall outside the image are not
    # visible: NaN in 2-D (never clamped to the border); their 3-D stays
    placed_2d = torch.zeros(jstatus.shape, dtype=torch.bool, device=dev)
    placed_2d[:, lj[:, 1]] = True
    placed_2d[:, lj[:, 2]] = moved
    finite = torch.isfinite(out_2d).all(-1)
    unseen = placed_2d & finite & ~camera.contains(torch.where(finite.unsqueeze(-1), out_2d, torch.zeros_like(out_2d)))
    out_2d = torch.where(unseen.unsqueeze(-1), torch.full_like(out_2d, nan), out_2d)
    unseen[:, lj[:, 1]] &= lifted

    reasons = _reasons(jstatus, lj, names, inferred, reach_ok, any_adm, placed, partial, searched, off, unseen)
    return LiftResult(joints_3d, out_2d, q, swivel, inferred, reachable, cbest, reasons, root, lengths, det, partial)


def _drop_off_body(joints_3d, jstatus, off, joints, ref, reach, far_depth):
    """Joints lifted off the body, in place: ``joints`` (indices, ``(n,)``) whose lifted point
    lies more than ``far_depth`` mm farther from the joint ``ref`` than the nearest point of
    its viewing ray within ``reach (B, n)`` mm of it (where the ray passes farther, its closest
    approach): the 2-D detection fixes the ray, so the excess is an error of depth (a reading
    of the wall behind, of an object before the body). They become NaN, status 4, and ``off``
    holds the excess (mm). Only lifted joints (status 0) with a lifted ``ref`` are judged."""
    if not far_depth < float("inf"):
        return
    P = joints_3d[:, joints]  # (B, n, 3)
    C = joints_3d[:, ref].unsqueeze(1)  # (B, 1, 3)
    ok = (jstatus[:, joints] == 0) & (jstatus[:, ref] == 0).unsqueeze(1)
    Ps, Cs = torch.nan_to_num(P, nan=1.0), torch.nan_to_num(C, nan=0.0)
    u = Ps / Ps.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    along = (Cs * u).sum(-1)
    d_ray = ((Cs * Cs).sum(-1) - along * along).clamp_min(0).sqrt()  # ref's distance from the ray
    excess = (Ps - Cs).norm(dim=-1) - torch.maximum(reach, d_ray)
    far = ok & (excess > far_depth)
    if not bool(far.any()):
        return
    jstatus[:, joints] = torch.where(far, torch.full_like(jstatus[:, joints], 4), jstatus[:, joints])
    joints_3d[:, joints] = torch.where(far.unsqueeze(-1), torch.full_like(P, float("nan")), P)
    off[:, joints] = torch.where(far, excess, off[:, joints])


def _hide_short_ends(joints_3d, jstatus, placed, joints_2d, camera, lengths, lj, st):
    """Hands / feet lifted closer to their shoulder / hip than ``short_arm`` / ``short_leg``
    times the limb's reach ``a2 + a3`` (``lengths (B, 4, 2)`` mm), in place: status 5 and NaN,
    then handled as an end without depth (``occluded_ends``: with ``"search"`` put on its ray at
    the base's depth and searched, the returned ``placed (B, 4)`` marking it; else not inferred).

    Such an end is no limb's end: the detection stopped short of it (a foot placed where an
    occluder or the segmentation cut the leg, a hand on the arm's own elbow or on the chest),
    and an IK solution through it folds the limb to fit a point that is not its end."""
    frac = torch.tensor([st.short_arm, st.short_arm, st.short_leg, st.short_leg], dtype=lengths.dtype,
                        device=lengths.device)
    if not bool((frac > 0).any()):
        return placed
    S, H = joints_3d[:, lj[:, 0]], joints_3d[:, lj[:, 2]]
    lifted = (jstatus[:, lj[:, 0]] == 0) & (jstatus[:, lj[:, 2]] == 0) & ~placed
    short = lifted & ((H - S).norm(dim=-1) < frac * lengths.sum(-1))  # NaN compares False
    if not bool(short.any()):
        return placed
    jstatus[:, lj[:, 2]] = torch.where(short, torch.full_like(jstatus[:, lj[:, 2]], 5), jstatus[:, lj[:, 2]])
    if st.occluded_ends != "search":
        joints_3d[:, lj[:, 2]] = torch.where(short.unsqueeze(-1), torch.full_like(H, float("nan")), H)
        return placed
    zb = torch.where(short, torch.nan_to_num(S[..., 2], nan=1.0), torch.ones_like(S[..., 2]))
    pe = camera.backproject(torch.nan_to_num(joints_2d[:, lj[:, 2]], nan=0.0), zb)
    joints_3d[:, lj[:, 2]] = torch.where(short.unsqueeze(-1), pe, H)
    return placed | short


def _fallback_middles(joints_2d, lj, how):
    """``(B, 4, 2)`` px: the 2-D elbow / knee of limbs that are not lifted: the input's detected
    one; with ``how == "midpoint"`` where there is none, the midpoint of the detected shoulder /
    hip and hand / foot; else NaN."""
    mid = joints_2d[:, lj[:, 1]]
    if how == "midpoint":
        half = 0.5 * (joints_2d[:, lj[:, 0]] + joints_2d[:, lj[:, 2]])  # NaN where either is missing
        mid = torch.where(torch.isfinite(mid).all(-1, keepdim=True), mid, half)
    return mid


def _lift_observed(joints_2d, depth, camera, body, mask, st, lj):
    """Step 1: the joints that 2-D parts and depth give (``_LIFTED``), with the retries.

    Returns:
        ``joints_3d (B, J, 3)`` mm (NaN where not lifted and at the elbows/knees), ``jstatus
        (B, J)`` int64 (:func:`~dpm4d_torch.kinematics.lifting.depth.lift_points`'s codes; 1
        for the joints not lifted), ``placed (B, 4)`` bool (ends without depth put on their ray
        at the base's depth) and ``end_radii (4,)`` mm (the ends' surface offsets).
    """
    B, J, _ = joints_2d.shape
    dt, dev = depth.dtype, depth.device
    names = body.joint_order
    nan = float("nan")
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
    end_radii = radii[ends]
    if st.retry_window > st.window:
        # an end lifted far out of reach (the part's pixel missed the thin limb): retry it with
        # a wider window, keep the retry where it brings the end back within reach
        far = ((joints_3d[:, lj[:, 2]] - joints_3d[:, lj[:, 0]]).norm(dim=-1)
               > st.implausible * body.limb_lengths.to(dt).to(dev).sum(-1))  # NaN compares False
        if bool(far.any()):
            p2, s2, _ = _lift_points(joints_2d[:, lj[:, 2]], depth, camera, end_radii, st.retry_window, st.band,
                                     st.near_quantile, mask)
            ok2 = (s2 == 0) & ((p2 - joints_3d[:, lj[:, 0]]).norm(dim=-1)
                               <= st.implausible * body.limb_lengths.to(dt).to(dev).sum(-1))
            use = far & ok2
            joints_3d[:, lj[:, 2]] = torch.where(use.unsqueeze(-1), p2, joints_3d[:, lj[:, 2]])
    placed = torch.zeros(B, 4, dtype=torch.bool, device=dev)  # ends placed at their base's depth
    empty = jstatus[:, lj[:, 2]] == 3
    if st.empty_retry and st.retry_window > st.window and bool(empty.any()):
        # an end with no reading in its window: the wider window (a thin limb just missed)
        p2, s2, _ = _lift_points(joints_2d[:, lj[:, 2]], depth, camera, end_radii, st.retry_window, st.band,
                                 st.near_quantile, mask)
        use = empty & (s2 == 0)
        joints_3d[:, lj[:, 2]] = torch.where(use.unsqueeze(-1), p2, joints_3d[:, lj[:, 2]])
        jstatus[:, lj[:, 2]] = torch.where(use, torch.zeros_like(s2), jstatus[:, lj[:, 2]])
    if st.occluded_ends in ("base", "search"):
        # an end still without depth whose base was lifted (hidden behind an occluder): on its
        # viewing ray at the base's depth ("search": only a start, see _search_limbs)
        placed = (jstatus[:, lj[:, 2]] == 3) & (jstatus[:, lj[:, 0]] == 0)
        if bool(placed.any()):
            zb = torch.nan_to_num(joints_3d[:, lj[:, 0], 2], nan=1.0)
            pe = camera.backproject(torch.nan_to_num(joints_2d[:, lj[:, 2]], nan=0.0),
                                    torch.where(placed, zb, torch.ones_like(zb)))
            joints_3d[:, lj[:, 2]] = torch.where(placed.unsqueeze(-1), pe, joints_3d[:, lj[:, 2]])
            if st.occluded_ends == "base":  # "search" keeps the status: the limb is not inferred
                jstatus[:, lj[:, 2]] = torch.where(placed, torch.zeros_like(jstatus[:, lj[:, 2]]), jstatus[:, lj[:, 2]])
    return joints_3d, jstatus, placed, end_radii


def _link_lengths(body, joints_3d, joints_2d, camera, st):
    """``lengths (B, 4, 2)`` mm, the ``[a2, a3]`` of each limb: the body's, scaled per frame by
    the observed torso where ``scale_to_torso``; and that ``scale (B,)`` (None: not scaled)."""
    B = joints_3d.shape[0]
    lengths = body.limb_lengths.to(joints_3d.dtype).to(joints_3d.device).expand(B, 4, 2)
    scale = None
    if st.scale_to_torso:
        if st.torso_length == "image":
            scale = _torso_scale_image(joints_3d, joints_2d, camera, body)
        else:
            scale = _torso_scale(joints_3d, body)
        lengths = lengths * scale.view(B, 1, 1)
    return lengths, scale


def _end_hypotheses(end0, inferred, end_2d, depth, camera, end_radii, mask, st):
    """``(B, 4, G, 3)`` mm: the lifted hand / foot and, with ``near_window > 0``, a second
    hypothesis, the nearest surface around the part (a hand held before the chest that the
    part's pixel just misses: that pixel's depth is the torso behind it)."""
    hypotheses = [end0]
    if st.near_window > 0:
        alt, ok_alt = _near_surface_points(end_2d, depth, camera, end_radii, st.near_window, st.near_band, mask)
        use = inferred & ok_alt
        if not st.near_feet:  # feet stand on the floor: their nearest surface is more often the other leg
            use = use & torch.tensor([True, True, False, False], device=depth.device)
        hypotheses.append(torch.where(use.unsqueeze(-1), alt, end0))
    return torch.stack(hypotheses, 2)


def _joint_angles(body, best, q123, swivel, base_rot, end_rotations, end_directions):
    """Step 5: ``q (B, 4, 6)`` rad and ``q_determined (B, 4, 6)`` bool (before the mask of
    inferred limbs): q1..q3 of the chosen candidates; q4..q6 from ``end_rotations``, q4, q5
    from ``end_directions``; NaN where not determined."""
    B = q123.shape[0]
    dt, dev = q123.dtype, q123.device
    nan = float("nan")
    q = torch.cat([q123, torch.full_like(q123, nan)], -1)
    if end_rotations is not None:
        # undo the swivel, then express in the base frame: R06 = Rbᵀ R(u, -phi) R_cam
        axis = best.end - best.base
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        Rs = axis_angle_matrix(axis, -swivel)
        R06 = base_rot.transpose(-1, -2) @ Rs @ end_rotations.to(dt)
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
        axis = best.end - best.base
        axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        Rs = axis_angle_matrix(axis, -swivel)
        dvec = end_directions.to(dt)
        dn = dvec.norm(dim=-1, keepdim=True)
        dok = torch.isfinite(dvec).all(-1) & (dn.squeeze(-1) > 1e-9)
        dvec = torch.where(dok.unsqueeze(-1), dvec / dn.clamp_min(1e-9), torch.zeros_like(dvec))
        z = (base_rot.transpose(-1, -2) @ Rs @ dvec.unsqueeze(-1)).squeeze(-1)
        R06 = _frame_with_z(z)
        dhb = body.dh_tables(dt, dev).unsqueeze(0).expand(B, 4, 6, 4).reshape(B * 4, 6, 4)
        q456 = _orientation_ik(dhb, q123.reshape(B * 4, 3), R06.reshape(B * 4, 3, 3),
                               torch.ones(B * 4, dtype=dt, device=dev)).reshape(B, 4, 3)
        q45 = torch.where(dok.unsqueeze(-1), q456[..., :2], torch.full_like(q456[..., :2], nan))
        q = torch.cat([q123, q45, torch.full_like(q123[..., :1], nan)], -1)
        det[..., 3:5] = dok.unsqueeze(-1)
    return q, det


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
