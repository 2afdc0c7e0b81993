"""Exact ray casting of spheres (the paper's Figures 3, 4 and 8): depth, part ids, shading and overlays."""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.kinematics.polisphere.spec import PART_NAMES, PolisphereSpec


class PolisphereRender(NamedTuple):
    """What :func:`render` returns.

    Attributes:
        depth: ``(B, 1, H, W)`` mm, z of the nearest sphere surface, 0 where no sphere.
        index: ``(B, 1, H, W)`` int64, the nearest sphere's index into ``S``, -1 where none.
        part: ``(B, 1, H, W)`` int64, its part id (:data:`PART_NAMES`), -1 where none.
        normal: ``(B, 3, H, W)`` outward unit surface normal (camera frame), 0 where none.
        points: ``(B, 3, H, W)`` mm, the surface point hit (camera frame), 0 where none.
    """

    depth: torch.Tensor
    index: torch.Tensor
    part: torch.Tensor
    normal: torch.Tensor
    points: torch.Tensor


def _intrinsics(camera) -> tuple[float, float, float, float]:
    try:
        return float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)
    except AttributeError:
        raise ValueError(
            f"camera: expected a pinhole camera with fx, fy, cx, cy, got {type(camera).__name__}"
        ) from None


def _check_spheres(centres, radii) -> None:
    check_tensor(centres, "centres", ["B", "S", 3], floating=True)
    check_tensor(radii, "radii", [centres.shape[0], centres.shape[1]], floating=True)
    if radii.dtype != centres.dtype:
        raise ValueError(f"radii: dtype {radii.dtype} differs from centres' {centres.dtype}")
    if not bool(torch.isfinite(centres).all()) or not bool(torch.isfinite(radii).all()):
        raise ValueError("centres/radii: contain NaN or infinite values")
    if bool((radii <= 0).any()):
        raise ValueError("radii: must be positive (mm)")


def _check_hw(H, W) -> None:
    for n, v in (("H", H), ("W", W)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{n}: expected a positive int (pixels), got {v!r}")


def sphere_boxes(centres: torch.Tensor, radii: torch.Tensor, camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact bounding boxes of the spheres' image silhouettes (before clipping to the image).

    The extreme columns are the planes ``x = k z`` through the optical centre tangent to the
    sphere: ``u = cx + fx tan(atan2(x, z) ± asin(r / sqrt(x^2 + z^2)))`` (rows likewise).

    Args:
        centres: ``(B, S, 3)`` mm, camera frame; radii: ``(B, S)`` mm.
        camera: a pinhole camera (``fx, fy, cx, cy``).

    Returns:
        ``lo (B, S, 2)`` and ``hi (B, S, 2)``, the ``(u, v)`` extremes in pixels; spheres not
        wholly in front of the camera (``z <= r``) get ``lo = +inf, hi = -inf`` (never drawn).
    """
    _check_spheres(centres, radii)
    return _sphere_boxes(centres, radii, *_intrinsics(camera))


def _sphere_boxes(centres, radii, fx, fy, cx, cy):
    x, y, z = centres.unbind(-1)
    front = z > radii
    out = []
    for a, f, c in ((x, fx, cx), (y, fy, cy)):
        dist = torch.sqrt(a * a + z * z)
        ang = torch.atan2(a, z)
        half = torch.asin((radii / dist).clamp(max=1.0))
        out.append((c + f * torch.tan(ang - half), c + f * torch.tan(ang + half)))
    lo = torch.stack([out[0][0], out[1][0]], -1)
    hi = torch.stack([out[0][1], out[1][1]], -1)
    inf = torch.full_like(lo, float("inf"))
    lo = torch.where(front.unsqueeze(-1), lo, inf)
    hi = torch.where(front.unsqueeze(-1), hi, -inf)
    return lo, hi


def _rasterise(centres, radii, fx, fy, cx, cy, H, W):
    """Candidate hits of every sphere over its clipped bounding box; z-buffer with scatter-min.

    Returns ``zbuf (B, H*W)`` (+inf where empty) and ``winner (B, H*W)`` sphere index (-1).
    """
    B, S, _ = centres.shape
    dt, dev = centres.dtype, centres.device
    lo, hi = _sphere_boxes(centres, radii, fx, fy, cx, cy)
    # integer pixel ranges [c0, c1] x [r0, r1], clipped to the image
    c0 = torch.ceil(lo[..., 0]).clamp(0, W)
    c1 = torch.floor(hi[..., 0]).clamp(-1, W - 1)
    r0 = torch.ceil(lo[..., 1]).clamp(0, H)
    r1 = torch.floor(hi[..., 1]).clamp(-1, H - 1)
    wb = (c1 - c0 + 1).clamp_min(0)
    hb = (r1 - r0 + 1).clamp_min(0)
    zbuf = torch.full((B, H * W), float("inf"), dtype=dt, device=dev)
    winner = torch.full((B, H * W), -1, dtype=torch.int64, device=dev)
    if S == 0:
        return zbuf, winner
    Wb, Hb = int(wb.max()), int(hb.max())
    if Wb == 0 or Hb == 0:
        return zbuf, winner
    # group the spheres by box size (half-octaves of the larger side) so that one big
    # sphere does not inflate the work of all the small ones; each group is one batched step
    flat_b = torch.arange(B, device=dev).repeat_interleave(S)
    flat_s = torch.arange(S, device=dev).repeat(B)
    wf, hf = wb.reshape(-1), hb.reshape(-1)
    side = torch.maximum(wf, hf)
    drawn = (wf > 0) & (hf > 0)
    key = torch.where(drawn, torch.ceil(2 * torch.log2(side.clamp_min(1))), torch.full_like(side, -1))
    bounds = []
    for k in torch.unique(key[drawn]).tolist():
        sel = (key == k).nonzero().squeeze(1)
        bounds.append((sel, int(wf[sel].max()), int(hf[sel].max())))
    cand_z, cand_idx, cand_s, cand_b = [], [], [], []
    cflat = centres.reshape(B * S, 3)
    rflat = radii.reshape(B * S)
    c0f, r0f, c1f, r1f = c0.reshape(-1), r0.reshape(-1), c1.reshape(-1), r1.reshape(-1)
    for sel, mw, mh in bounds:
        ju = torch.arange(mw, dtype=dt, device=dev)
        iv = torch.arange(mh, dtype=dt, device=dev)
        u = c0f[sel].view(-1, 1, 1) + ju.view(1, 1, -1)  # (n, 1, mw)
        v = r0f[sel].view(-1, 1, 1) + iv.view(1, -1, 1)  # (n, mh, 1)
        inside = (u <= c1f[sel].view(-1, 1, 1)) & (v <= r1f[sel].view(-1, 1, 1))
        dx = (u - cx) / fx
        dy = (v - cy) / fy
        c = cflat[sel]
        cxs, cys, czs = (c[:, q].view(-1, 1, 1) for q in range(3))
        d2 = dx * dx + dy * dy + 1.0
        s = (dx * cxs + dy * cys + czs) / d2  # parameter of the closest approach
        ex, ey, ez = cxs - s * dx, cys - s * dy, czs - s
        e2 = ex * ex + ey * ey + ez * ez
        r = rflat[sel].view(-1, 1, 1)
        disc = r * r - e2
        hit = inside & (disc >= 0)
        t = s - torch.sqrt(disc.clamp_min(0) / d2)
        t = torch.where(hit, t, torch.full_like(t, float("inf")))
        pix = (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).to(torch.int64)
        cand_z.append(t.reshape(-1))
        cand_idx.append(pix.reshape(-1))
        cand_s.append(flat_s[sel].view(-1, 1, 1).expand_as(t).reshape(-1))
        cand_b.append(flat_b[sel].view(-1, 1, 1).expand_as(t).reshape(-1))
    if not cand_z:
        return zbuf, winner
    z = torch.cat(cand_z)
    lin = torch.cat(cand_b) * (H * W) + torch.cat(cand_idx)
    sidx = torch.cat(cand_s)
    keep = torch.isfinite(z)
    z, lin, sidx = z[keep], lin[keep], sidx[keep]
    zflat = zbuf.view(-1)
    zflat.scatter_reduce_(0, lin, z, reduce="amin", include_self=True)
    best = z == zflat[lin]
    # ties (exactly equal depth) go to the highest sphere index: deterministic
    winner.view(-1).scatter_reduce_(0, lin[best], sidx[best], reduce="amax", include_self=True)
    return zbuf, winner


def render(centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor | None, camera, H: int, W: int) -> PolisphereRender:
    """Ray-cast the spheres: depth, nearest-sphere index, part map, normals, surface points.

    Args:
        centres: ``(B, S, 3)`` floating, mm, camera frame (x right, y down, z forward).
        radii: ``(B, S)`` mm, same dtype.
        part_id: ``(S,)`` int64 part of each sphere, or None (then ``part`` = ``index``).
        camera: pinhole intrinsics ``fx, fy, cx, cy`` (e.g. ``geometry.camera.PinholeCamera``).
        H, W: image size in pixels.

    Returns:
        a :class:`PolisphereRender`; pixel ``(u, v)`` 0-based, its ray through the pixel centre.
        Spheres not wholly in front of the camera (``z <= r``) are not drawn.
    """
    _check_spheres(centres, radii)
    _check_hw(H, W)
    if part_id is not None:
        check_tensor(part_id, "part_id", [centres.shape[1]], floating=False)
    return _render(centres, radii, part_id, *_intrinsics(camera), H, W)


class PolisphereHits(NamedTuple):
    """The pixels covered by spheres, as flat lists (what :func:`render_hits` returns).

    Attributes (N = number of covered pixels over the batch, in (b, v, u) raster order):
        batch: ``(N,)`` int64 image of the batch; pixel: ``(N,)`` int64 ``v * W + u``;
        index: ``(N,)`` int64 nearest sphere; part: ``(N,)`` int64 its part (or ``index``);
        depth: ``(N,)`` mm; points: ``(N, 3)`` mm surface points; normal: ``(N, 3)`` unit
        outward normals (camera frame), the centres' dtype.
    """

    batch: torch.Tensor
    pixel: torch.Tensor
    index: torch.Tensor
    part: torch.Tensor
    depth: torch.Tensor
    points: torch.Tensor
    normal: torch.Tensor


def render_hits(centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor | None, camera, H: int, W: int) -> PolisphereHits:
    """:func:`render` restricted to the covered pixels (sparse; cheaper for shading a body
    that covers a small part of the image). Arguments as :func:`render`."""
    _check_spheres(centres, radii)
    _check_hw(H, W)
    if part_id is not None:
        check_tensor(part_id, "part_id", [centres.shape[1]], floating=False)
    return _hits(centres, radii, part_id, *_intrinsics(camera), H, W)


def _hits(centres, radii, part_id, fx, fy, cx, cy, H, W) -> PolisphereHits:
    dt, dev = centres.dtype, centres.device
    zbuf, winner = _rasterise(centres, radii, fx, fy, cx, cy, H, W)
    flat = winner.view(-1)
    lin = (flat >= 0).nonzero().squeeze(1)
    b = lin // (H * W)
    pix = lin - b * (H * W)
    s = flat[lin]
    z = zbuf.view(-1)[lin]
    u = (pix % W).to(dt)
    v = (pix // W).to(dt)
    pts = torch.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], -1)
    c = centres[b, s]
    r = radii[b, s]
    nrm = (pts - c) / r.unsqueeze(-1)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    part = s if part_id is None else part_id.to(dev)[s]
    return PolisphereHits(b, pix, s, part, z, pts, nrm)


def _render(centres, radii, part_id, fx, fy, cx, cy, H, W) -> PolisphereRender:
    B = centres.shape[0]
    dt, dev = centres.dtype, centres.device
    h = _hits(centres, radii, part_id, fx, fy, cx, cy, H, W)
    lin = h.batch * (H * W) + h.pixel
    depth = torch.zeros(B * H * W, dtype=dt, device=dev)
    depth[lin] = h.depth
    index = torch.full((B * H * W,), -1, dtype=torch.int64, device=dev)
    index[lin] = h.index
    part = torch.full((B * H * W,), -1, dtype=torch.int64, device=dev)
    part[lin] = h.part
    normal = torch.zeros(B, 3, H * W, dtype=dt, device=dev)
    normal[h.batch, :, h.pixel] = h.normal
    points = torch.zeros(B, 3, H * W, dtype=dt, device=dev)
    points[h.batch, :, h.pixel] = h.points
    return PolisphereRender(
        depth=depth.view(B, 1, H, W),
        index=index.view(B, 1, H, W),
        part=part.view(B, 1, H, W),
        normal=normal.view(B, 3, H, W),
        points=points.view(B, 3, H, W),
    )


def render_depth(centres: torch.Tensor, radii: torch.Tensor, camera, H: int, W: int) -> torch.Tensor:
    """Depth image of the polisphere body: ``(B, 1, H, W)`` mm, 0 where no sphere.

    The front surface (smallest ray parameter) of the nearest sphere along each pixel's ray,
    exact ray-sphere intersection; depth is the camera-frame z. See :func:`render`.
    Differentiable with respect to ``centres`` and ``radii`` wherever the visible sphere of a
    pixel does not change (the silhouettes themselves carry no gradient).

    Args:
        centres: ``(B, S, 3)`` floating mm, camera frame; radii: ``(B, S)`` mm.
        camera: pinhole intrinsics; H, W: image size.
    """
    _check_spheres(centres, radii)
    _check_hw(H, W)
    fx, fy, cx, cy = _intrinsics(camera)
    B = centres.shape[0]
    zbuf, winner = _rasterise(centres, radii, fx, fy, cx, cy, H, W)
    return torch.where(winner >= 0, zbuf, torch.zeros_like(zbuf)).view(B, 1, H, W)


def shade(
    rendered: PolisphereRender,
    albedo: torch.Tensor,
    light: Sequence[float] = (-0.3, -0.6, -0.75),
    ambient: float = 0.35,
    background: torch.Tensor | None = None,
) -> torch.Tensor:
    """Lambert + ambient shading of a rendered polisphere body (the look of Figs. 3, 4).

    ``colour = albedo * (ambient + (1 - ambient) * max(0, n . l))``, with ``l`` the unit
    vector towards the light (camera frame; the default comes from above-left, in front).

    Args:
        rendered: from :func:`render`.
        albedo: ``(B, S, 3)`` per-sphere colour, or ``(B, 3, H, W)`` per-pixel colour, in [0, 1].
        light: direction towards the light, camera frame (normalised here).
        ambient: ambient fraction in [0, 1].
        background: optional ``(B, 3, H, W)`` colour where no sphere is drawn (default 0).

    Returns:
        ``(B, 3, H, W)`` colour in [0, 1], the albedo's dtype.
    """
    n = rendered.normal
    B, _, H, W = n.shape
    if not isinstance(albedo, torch.Tensor) or albedo.dim() not in (3, 4):
        raise ValueError("albedo: expected a tensor (B, S, 3) per sphere or (B, 3, H, W) per pixel")
    if albedo.dim() == 3:
        check_tensor(albedo, "albedo", [B, "S", 3], floating=True)
        idx = rendered.index.clamp_min(0).view(B, H * W, 1).expand(-1, -1, 3)
        col = torch.gather(albedo, 1, idx).permute(0, 2, 1).reshape(B, 3, H, W)
    else:
        check_tensor(albedo, "albedo", [B, 3, H, W], floating=True)
        col = albedo
    if not 0.0 <= float(ambient) <= 1.0:
        raise ValueError(f"ambient: expected a number in [0, 1], got {ambient!r}")
    l = torch.tensor(light, dtype=col.dtype, device=col.device)
    if l.shape != (3,) or float(l.norm()) == 0:
        raise ValueError(f"light: expected a nonzero 3-vector, got {light!r}")
    l = l / l.norm()
    lam = (n.to(col.dtype) * l.view(1, 3, 1, 1)).sum(1, keepdim=True).clamp_min(0)
    out = col * (ambient + (1 - ambient) * lam)
    mask = rendered.index >= 0
    bg = torch.zeros_like(out) if background is None else background.to(out.dtype)
    return torch.where(mask, out, bg)


def part_colours(spec_or_part_id, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A fixed colour per part, ``(S, 3)`` in [0, 1] for a part-id vector (Fig. 4's look:
    green on the articulated joints would need per-sphere flags; here one hue per part)."""
    pid = spec_or_part_id.part_id if isinstance(spec_or_part_id, PolisphereSpec) else spec_or_part_id
    P = len(PART_NAMES)
    hues = torch.arange(P, dtype=torch.float64) / P
    # HSV (h, 0.65, 0.9) -> RGB
    h6 = hues * 6
    k = torch.stack([(5 + h6) % 6, (3 + h6) % 6, (1 + h6) % 6], -1)
    rgb = 0.9 - 0.9 * 0.65 * torch.clamp(torch.minimum(k, 4 - k), 0, 1)
    return rgb[pid.cpu()].to(dtype)


def articulation_colours(spec: PolisphereSpec, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The colours of the paper's Fig. 4, ``(S, 3)`` in [0, 1]: green for a sphere centred on
    an articulated joint (its centre is exactly one joint), yellow for the spheres that fill
    the shape of a part in between."""
    on_joint = ((spec.weights == 1.0).sum(1) == 1) & ((spec.weights != 0).sum(1) == 1) & (spec.offset == 0)
    green = torch.tensor([0.15, 0.75, 0.2], dtype=dtype)
    yellow = torch.tensor([0.95, 0.85, 0.2], dtype=dtype)
    return torch.where(on_joint.unsqueeze(1), green, yellow)


def overlay(image: torch.Tensor, rendered: PolisphereRender, colours: torch.Tensor, alpha: float = 0.6) -> torch.Tensor:
    """Blend the shaded polisphere body onto images (the paper's Fig. 8 style).

    Args:
        image: ``(B, 3, H, W)`` floating in [0, 1] (or 0..255: the result keeps the scale).
        rendered: :func:`render` output of the same ``H, W``.
        colours: ``(B, S, 3)`` or ``(S, 3)`` per-sphere colours in [0, 1].
        alpha: opacity of the model.

    Returns:
        ``(B, 3, H, W)`` in the image's scale and dtype.
    """
    check_tensor(image, "image", ["B", 3, "H", "W"], floating=True)
    B, _, H, W = image.shape
    if rendered.depth.shape != (B, 1, H, W):
        raise ValueError(f"rendered: size {tuple(rendered.depth.shape)} differs from image (B, 1, H, W) = {(B, 1, H, W)}")
    if colours.dim() == 2:
        colours = colours.unsqueeze(0).expand(B, -1, -1)
    scale = 255.0 if float(image.max()) > 1.0 else 1.0
    shaded = shade(rendered, colours.to(image.dtype)) * scale
    mask = rendered.index >= 0
    return torch.where(mask, (1 - alpha) * image + alpha * shaded, image)
