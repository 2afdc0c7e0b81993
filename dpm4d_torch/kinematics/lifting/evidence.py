"""Depth evidence for a candidate limb: its polisphere spheres against the observed depth
(:func:`sphere_evidence_cost`), the torso collision test and a detected elbow/knee."""

from __future__ import annotations

from typing import Any

import torch

from dpm4d_torch._validation import check_depth, check_tensor
from dpm4d_torch.kinematics.body import BodyModel
from dpm4d_torch.kinematics.lifting.settings import LiftingSettings
from dpm4d_torch.kinematics import native
from dpm4d_torch.kinematics.polisphere import (
    _facing,
    body_spheres,
    load_polisphere_spec,
    PART_NAMES,
    polisphere_layout_path,
)

__all__ = ["sphere_evidence_cost"]

#: Polisphere parts scored for each limb (names of polisphere.PART_NAMES).
_LIMB_PARTS = (
    ("left_upper_arm", "left_forearm", "left_hand"),
    ("right_upper_arm", "right_forearm", "right_hand"),
    ("left_thigh", "left_shin", "left_foot"),
    ("right_thigh", "right_shin", "right_foot"),
)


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


def _default_spec(body: BodyModel):
    radii = {k: v / body.height for k, v in body.radii.items()}
    return load_polisphere_spec(polisphere_layout_path(), key=None, radii=radii, height=body.height,
                                joint_names=body.joint_order)


class _LimbEvidence:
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

    def upper_cost(self, S: torch.Tensor, E: torch.Tensor) -> torch.Tensor:
        """Candidate bases and elbows / knees ``S, E (B, 4, K, 3)`` -> ``(B, 4, K)``: the evidence
        cost of the upper arm / thigh alone (its spheres against the depth, and for the arms the
        torso collision test), for a limb whose end is not seen."""
        B, _, K, _ = S.shape
        spheres = []
        for l in range(4):
            # the upper segment's spheres depend on S and E only; any end beyond E will do
            c, r = self._spheres(l, S[:, l], E[:, l], 2 * E[:, l] - S[:, l])
            up = (self.specs[l].part_id == self.specs[l].part_id[0]).to(c.device)
            spheres.append((c[:, :, up], r[:, :, up], up))
        per = _sphere_cost(torch.cat([c for c, _, _ in spheres], 2), torch.cat([r for _, r, _ in spheres], 2),
                           self.depth, self.camera, self.mask, self.st)
        out, a = [], 0
        for c, _, _ in spheres:
            out.append(per[..., a : a + c.shape[2]].sum(-1))
            a += c.shape[2]
        if self.torso is not None:
            free = [self.free[l][spheres[l][2]] for l in range(2)]
            arm_c = torch.cat([spheres[l][0][:, :, free[l]] for l in range(2)], 1)
            arm_r = torch.cat([spheres[l][1][:, :, free[l]] for l in range(2)], 1)
            pen = self.st.collision_weight * _penetration(arm_c, arm_r, *self.torso, self.st.collision_margin)
            out[0], out[1] = out[0] + pen[:, :K], out[1] + pen[:, K:]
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
    """``(specs, layouts, torso spec, free)`` of :class:`_LimbEvidence`, computed once per layout,
    dtype and device: the sub-layout of each limb, its spheres as functions of its three
    joints only (the layout's weights on base, middle, end: ``(W (S, 3), D (S, 3), offset (S,),
    facing (S,), facing function or None, radii (S,))``, or None where the layout reads other
    joints), the torso's sub-layout and the spheres that the collision test checks."""
    import weakref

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

    ids = torch.tensor([PART_NAMES.index(p) for p in parts])
    rows = (spec.part_id.unsqueeze(-1) == ids).any(-1)
    return dataclasses.replace(
        spec, weights=spec.weights[rows], dir_weights=spec.dir_weights[rows], facing=spec.facing[rows],
        offset=spec.offset[rows], part_id=spec.part_id[rows], lam=spec.lam[rows],
    )
