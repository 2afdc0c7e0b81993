"""The torso from the lifted shoulders and hips: its frame (the limbs' DH base), its length
(the per-frame scale of the link lengths) and shoulders/hips lifted again onto it."""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.kinematics.lifting.depth import _robust_depth, _unit_rays

__all__ = ["torso_frame"]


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
