"""Analytic test scenes for the foreground segmentation: a sphere-built person in a room.

A person made of spheres (head, torso grid, limb chains) stands on a floor plane in front of
a wall, optionally beside a low box; the scene is ray cast exactly from a pinhole depth
camera placed ``camera_height`` mm above the floor and pitched down. Kinect-v1-like
artefacts are added: the IR projector's shadow (projector 75 mm to the camera's right:
background points the projector cannot see read 0), depth noise growing with ``z**2``
(``sigma = noise * (z / 1000)**2`` mm) quantised to mm, missing readings at depth edges,
random speckle drop-outs and a few hole blobs on the person, and no reading beyond
``max_range`` mm. The true foreground mask is the person's silhouette (holes included).

This is test/benchmark data for ``segmentation.mser``, independent of the synthetic
dataset generator (``data/synthetic.py``) so that the segmenter can be checked on its own.
Frames: points in mm, camera frame x right, y down, z forward (ARCHITECTURE.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry.camera import PinholeCamera, cad60_perspective

__all__ = ["Scene", "render_person_scene"]


@dataclass
class Scene:
    """One rendered frame.

    Attributes:
        depth: ``(H, W)`` float64 mm, 0 = no reading (after the Kinect artefacts).
        clean_depth: ``(H, W)`` float64 mm of the exact ray cast (0 where the ray hits nothing).
        mask: ``(H, W)`` bool, the person's silhouette.
        camera: the depth camera.
        person_distance: horizontal distance camera → person (mm).
    """

    depth: np.ndarray
    clean_depth: np.ndarray
    mask: np.ndarray
    camera: PinholeCamera
    person_distance: float


def _person_spheres(rng: np.random.Generator, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres (S, 3) and radii (S,) of a person in a local frame: X right, Y up, Z
    towards the camera's far side, feet on Y = 0, centred on X = Z = 0 (mm)."""
    s = height / 1750.0
    cs, rs = [], []

    def chain(a, b, r0, r1, n):
        for t in np.linspace(0.0, 1.0, n):
            cs.append(np.asarray(a) * (1 - t) + np.asarray(b) * t)
            rs.append(r0 * (1 - t) + r1 * t)

    hip_y, sh_y = 900 * s, 1430 * s
    # torso: a 4 x 5 grid of spheres between hips and shoulders
    for y in np.linspace(hip_y + 40 * s, sh_y - 20 * s, 5):
        for x in np.linspace(-120 * s, 120 * s, 4):
            cs.append(np.array([x, y, 0.0]))
            rs.append(85 * s)
    chain([0, sh_y, 0], [0, sh_y + 110 * s, 0], 55 * s, 50 * s, 3)  # neck
    cs.append(np.array([0.0, sh_y + 220 * s, 0.0]))  # head
    rs.append(105 * s)
    for side in (-1.0, 1.0):
        sh = np.array([side * 190 * s, sh_y - 30 * s, 0.0])
        # arm: random abduction (from hanging) and forward swing
        ab = rng.uniform(0.05, 1.6)
        fw = rng.uniform(-0.4, 0.9)
        up_len, lo_len = 300 * s, 280 * s
        d1 = np.array([side * math.sin(ab), -math.cos(ab) * math.cos(fw), -math.cos(ab) * math.sin(fw)])
        el = sh + up_len * d1
        bend = rng.uniform(0.0, 1.4)
        d2 = d1 * math.cos(bend) + np.array([0.0, math.sin(bend) * 0.7, -math.sin(bend) * 0.7])
        d2 /= np.linalg.norm(d2)
        ha = el + lo_len * d2
        chain(sh, el, 55 * s, 45 * s, 6)
        chain(el, ha, 45 * s, 35 * s, 6)
        cs.append(ha + 50 * s * d2)
        rs.append(45 * s)
        # leg
        hip = np.array([side * 95 * s, hip_y, 0.0])
        spread = rng.uniform(0.0, 0.25)
        kn = hip + np.array([side * 420 * s * math.sin(spread), -420 * s * math.cos(spread), rng.uniform(-60, 60) * s])
        ft = np.array([kn[0] + side * rng.uniform(0, 60) * s, 60 * s, kn[2] + rng.uniform(-40, 40) * s])
        chain(hip, kn, 80 * s, 60 * s, 8)
        chain(kn, ft, 60 * s, 50 * s, 8)
        chain(ft, ft + np.array([0.0, -10 * s, -150 * s]), 50 * s, 45 * s, 3)
    return np.array(cs), np.array(rs)


def _ray_spheres(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """Nearest positive ray parameter t of rays o + t d (d (N, 3)) against spheres; inf if none.

    Rays outside the cone around the spheres' bounding sphere seen from ``o`` are culled.
    """
    out = np.full(d.shape[0], np.inf)
    centre = c.mean(0)
    big = float(np.max(np.linalg.norm(c - centre, axis=1) + r))
    oc0 = centre - o
    dist0 = float(np.linalg.norm(oc0))
    if dist0 > big:
        cosang = (d @ oc0) / (np.linalg.norm(d, axis=1) * dist0)
        keep = np.nonzero(cosang >= math.cos(math.asin(big / dist0)))[0]
        if len(keep) == 0:
            return out
        out[keep] = _ray_spheres_all(o, d[keep], c, r, chunk)
        return out
    return _ray_spheres_all(o, d, c, r, chunk)


def _ray_spheres_all(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: np.ndarray, chunk: int) -> np.ndarray:
    out = np.full(d.shape[0], np.inf)
    oc = o[None, :] - c  # (S, 3)
    cc = (oc * oc).sum(-1) - r * r  # (S,)
    for i in range(0, d.shape[0], chunk):
        dd = d[i:i + chunk]
        a = (dd * dd).sum(-1)[:, None]
        b = dd @ oc.T  # (n, S)
        disc = b * b - a * cc[None, :]
        ok = disc >= 0
        sq = np.sqrt(np.where(ok, disc, 0.0))
        t = (-b - sq) / a
        t = np.where(ok & (t > 1e-6), t, np.inf)
        out[i:i + chunk] = t.min(1)
    return out


def render_person_scene(
    seed: int,
    camera: PinholeCamera | None = None,
    *,
    person_distance: tuple[float, float] = (1800.0, 3400.0),
    wall_gap: tuple[float, float] = (700.0, 2000.0),
    camera_height: tuple[float, float] = (800.0, 1300.0),
    pitch_deg: tuple[float, float] = (3.0, 15.0),
    box: bool = True,
    noise: float = 1.5,
    max_range: float = 6000.0,
    holes: bool = True,
    person: bool = True,
) -> Scene:
    """Render one random person-in-a-room depth frame (see the module docstring).

    Args:
        seed: random seed (the scene is a deterministic function of it and the settings).
        camera: the depth camera; default ``cad60_perspective()`` (320x240 Kinect v1).
        person_distance: range of the horizontal camera → person distance, mm.
        wall_gap: range of the person → wall distance, mm.
        camera_height, pitch_deg: camera height above the floor (mm) and downward pitch.
        box: add a low box (400 mm tall) on the floor beside the person.
        noise: depth noise at 1 m, mm (grows with ``z**2``).
        max_range: no reading beyond this z, mm.
        holes: add the Kinect artefacts (shadow, edges, speckles, blobs); ``False`` only noise.
        person: ``False`` renders the empty room (same random layout), mask all False.

    Returns:
        a :class:`Scene`.
    """
    with_person = bool(person)
    rng = np.random.default_rng(seed)
    cam = camera if camera is not None else cad60_perspective()
    h, w = cam.height, cam.width
    th = math.radians(rng.uniform(*pitch_deg))
    hc = rng.uniform(*camera_height)
    up = np.array([0.0, -math.cos(th), -math.sin(th)])  # world up in camera coordinates
    fwd = np.array([0.0, -math.sin(th), math.cos(th)])  # horizontal forward
    ex = np.array([1.0, 0.0, 0.0])
    origin = -hc * up  # floor point below the camera, camera frame

    dist = rng.uniform(*person_distance)
    lateral = rng.uniform(-0.25, 0.25) * dist * w / (2 * cam.fx)
    yaw = rng.uniform(-0.7, 0.7)
    c_loc, r = _person_spheres(rng, rng.uniform(1550.0, 1900.0))
    cy, sy = math.cos(yaw), math.sin(yaw)
    xl = c_loc[:, 0] * cy + c_loc[:, 2] * sy
    zl = -c_loc[:, 0] * sy + c_loc[:, 2] * cy
    centres = origin + (lateral + xl)[:, None] * ex + c_loc[:, 1:2] * up + (dist + zl)[:, None] * fwd

    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1).reshape(-1, 3)
    o = np.zeros(3)
    t_person = _ray_spheres(o, d, centres, r) if with_person else np.full(d.shape[0], np.inf)
    # floor: up . p = up . origin  (t > 0 only where the ray goes down)
    du = d @ up
    t_floor = np.where(du < -1e-9, (up @ origin) / np.where(du < -1e-9, du, 1.0), np.inf)
    wall_d = dist + rng.uniform(*wall_gap)
    df = d @ fwd
    t_wall = np.where(df > 1e-9, (wall_d + fwd @ origin) / np.where(df > 1e-9, df, 1.0), np.inf)
    t_box = np.full_like(t_person, np.inf)
    if box:
        side = 1.0 if lateral < 0 else -1.0
        bx = lateral + side * rng.uniform(700.0, 1100.0)
        bz = dist + rng.uniform(-300.0, 500.0)
        lo = np.array([bx - 250.0, 0.0, bz - 250.0])
        hi = np.array([bx + 250.0, 400.0, bz + 250.0])
        # box in the world frame (X, Y up, Z forward): transform the rays
        basis = np.stack([ex, up, fwd])  # rows: world axes in camera coords
        ow = basis @ (o - origin)
        dw = d @ basis.T
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / dw
            t0 = (lo - ow) * inv
            t1 = (hi - ow) * inv
        tmin = np.nanmax(np.minimum(t0, t1), -1)
        tmax = np.nanmin(np.maximum(t0, t1), -1)
        t_box = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
    t_bg = np.minimum(np.minimum(t_floor, t_wall), t_box)
    t = np.minimum(t_person, t_bg)
    person = (t_person <= t_bg) & np.isfinite(t_person)
    clean = np.where(np.isfinite(t), t, 0.0).reshape(h, w)  # d has z = 1: t is z
    mask = person.reshape(h, w)

    z = clean.copy()
    z = z + rng.normal(size=z.shape) * noise * (z / 1000.0) ** 2
    z = np.round(z)
    z[(clean <= 0) | (clean > max_range) | (clean < 400)] = 0.0
    if holes:
        # projector shadow: background points hidden from a projector 75 mm to the right
        bg = (~person) & np.isfinite(t)
        idx = np.nonzero(bg)[0]
        pts = d[idx] * t[idx, None]
        proj = np.array([75.0, 0.0, 0.0])
        dd = pts - proj
        ts = _ray_spheres(proj, dd, centres, r)
        shadow = np.zeros(h * w, dtype=bool)
        if with_person:
            shadow[idx[ts < 1.0 - 1e-6]] = True
        z.reshape(-1)[shadow] = 0.0
        # missing readings at depth edges (half of the edge pixels)
        jump = np.zeros((h, w), dtype=bool)
        dz_x = np.abs(np.diff(clean, axis=1)) > 80
        dz_y = np.abs(np.diff(clean, axis=0)) > 80
        jump[:, 1:] |= dz_x
        jump[:, :-1] |= dz_x
        jump[1:, :] |= dz_y
        jump[:-1, :] |= dz_y
        z[jump & (rng.uniform(size=(h, w)) < 0.5)] = 0.0
        # speckles
        z[rng.uniform(size=(h, w)) < 0.01] = 0.0
        # a few hole blobs on the person (hair, dark clothes)
        ys, xs = np.nonzero(mask)
        for _ in range(3):
            if len(ys) == 0:
                break
            k = rng.integers(len(ys))
            rad = rng.uniform(1.5, 4.0)
            z[(v - ys[k]) ** 2 + (u - xs[k]) ** 2 <= rad * rad] = 0.0
    return Scene(depth=z, clean_depth=clean, mask=mask, camera=cam, person_distance=dist)
