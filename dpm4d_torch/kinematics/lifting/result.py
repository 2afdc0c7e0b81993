"""What the lifting returns: :class:`LiftResult` and the per-limb reason strings."""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["LiftResult"]


class LiftResult(NamedTuple):
    """What :func:`lift_pose` returns for ``B`` frames.

    Attributes:
        joints_3d: ``(B, 15, 3)`` mm camera frame, CAD-60 order; NaN where not inferred.
        joints_2d: ``(B, 15, 2)`` pixels: the input parts, with elbows/knees (and any joint
            lifted) replaced by the projection of the 3-D result; NaN where unknown and where
            that projection falls outside the image (not visible; never clamped to the border).
            Elbows/knees of limbs not inferred: ``settings.mid_2d_fallback``.
        q: ``(B, 4, 6)`` joint angles rad (limbs ``left_arm, right_arm, left_leg,
            right_leg``); NaN where not inferred, q4..q6 NaN without ``end_rotations``.
        swivel: ``(B, 4)`` rad about the base -> end line (NaN where not inferred).
        inferred: ``(B, 4)`` bool.
        reachable: ``(B, 4)`` bool (False also where not inferred).
        cost: ``(B, 4)`` the chosen candidate's evidence cost (NaN where not inferred).
        reasons: ``B`` lists of 4 strings, ``"ok"``, ``"ok: out of reach, clamped ..."`` or
            ``"not inferred: ..."`` (e.g. ``"LEFT_HAND off the body: ..."``, see
            ``LiftingSettings.far_depth``), ``"partial: ..."``.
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


_STATUS = {1: "not detected (NaN)", 2: "outside the image", 3: "no valid depth around it", 4: "off the body",
           5: "lifted too near its base for the limb (the detection stopped short of it)"}


def _reasons(jstatus, lj, names, inferred, reach_ok, admissible, placed=None, partial=None, searched=None,
             off=None, unseen=None):
    """``B`` lists of 4 reason strings. ``off (B, J)``: mm a joint of status 4 lies beyond its
    reach (NaN elsewhere); ``unseen (B, J)`` bool: joints the lifting placed that project
    outside the image (reported NaN in 2-D)."""
    out = []
    js, inf_, ro, ad = jstatus.tolist(), inferred.tolist(), reach_ok.tolist(), admissible.tolist()
    none4 = [[False] * 4 for _ in js]
    pl = placed.tolist() if placed is not None else none4
    pa = partial.tolist() if partial is not None else none4
    se = searched.tolist() if searched is not None else none4
    of = off.tolist() if off is not None else None
    un = unseen.tolist() if unseen is not None else None

    def status(b, l, j):
        if js[b][j] != 4:
            return f"{names[j]} {_STATUS[js[b][j]]}"
        ref = "TORSO" if j == int(lj[l, 0]) else names[int(lj[l, 0])]
        return (f"{names[j]} off the body: its depth puts it {of[b][j]:.0f} mm beyond what {ref} reaches along "
                "its viewing ray (a reading of the background or of an object before it)")

    def not_visible(b, l):
        js_ = [j for j in (int(lj[l, 1]), int(lj[l, 2])) if un is not None and un[b][j]]
        return [f"{names[j]} projects outside the image (not visible: NaN in 2-D)" for j in js_]

    for b in range(len(js)):
        row = []
        for l in range(4):
            if not inf_[b][l]:
                bad = [status(b, l, j) for j in (int(lj[l, 0]), int(lj[l, 2])) if js[b][j] != 0]
                mid = names[int(lj[l, 1])]
                if pa[b][l]:
                    row.append("partial: " + "; ".join(bad + [f"{mid} alone, from the depth of the segment to it "
                               "(the end's depth searched along its ray)"] + not_visible(b, l)))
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
            notes += not_visible(b, l)
            row.append("ok: " + "; ".join(notes) if notes else "ok")
        out.append(row)
    return out
