"""Depth at detected parts: the near mode of a window (:func:`robust_depth`), back-projection
(:func:`lift_points`, Algorithm 1 line 11) and the nearest surface around a pixel."""

from __future__ import annotations

from typing import Any

import torch

from dpm4d_torch._validation import check_depth, check_finite, check_tensor

__all__ = ["robust_depth", "lift_points"]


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
