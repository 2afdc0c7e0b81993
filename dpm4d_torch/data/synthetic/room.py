"""The furnished room: its layout and the ray-cast rendering of its RGB and depth."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import torch

from dpm4d_torch.data.synthetic.config import _bern, _pick, _rng, _u
from dpm4d_torch.data.synthetic.subjects import _cam_from_room


@dataclass(frozen=True)
class Room:
    """A static scene, in the room frame (mm; origin on the floor below the camera, x right,
    y down, z forward horizontally).

    Attributes:
        camera_height: mm above the floor; pitch: rad, camera tilted down.
        back_wall: z of the back wall; side_wall: x of the side wall (signed) or None.
        ceiling: height of the ceiling above the floor.
        boxes: ``(N, 2, 3)`` float64 furniture boxes ``[min corner, max corner]``.
        box_colours: ``(N, 3)``; wall, floor: colours; floor_pattern: ``planks`` / ``tiles``.
        light: ``(3,)`` unit vector towards the light (room frame); ambient: fraction.
        pattern_seed: seed of the texture noise.
    """

    camera_height: float
    pitch: float
    back_wall: float
    side_wall: float | None
    ceiling: float
    boxes: torch.Tensor
    box_colours: torch.Tensor
    wall: tuple
    floor: tuple
    floor_pattern: str
    light: torch.Tensor
    ambient: float
    pattern_seed: int

    def cam_from_room(self) -> torch.Tensor:
        """``(4, 4)`` float64 transform from the room frame to the (RGB) camera frame."""
        return _cam_from_room(self.camera_height, self.pitch)


def make_room(
    g: torch.Generator, config: Mapping, person_x: float, person_z: float, occluder: bool | None = None,
    aim_height: float = 850.0,
) -> Room:
    """Draw a room around a person standing at ``(person_x, person_z)`` (room frame, mm).

    Args:
        g: the random generator (consumed deterministically).
        config: :func:`load_generator_config` output.
        person_x, person_z: where the person stands; the back wall is behind them and an
            occluding box (probability ``scene.occluder``) stands between them and the camera.
        occluder: force (True) or forbid (False) the occluding box.
        aim_height: the camera is pitched to look at this height above the floor at the
            person's distance (half the subject's height centres the body), plus
            ``scene.camera_pitch`` degrees of jitter.
    """
    sc = config["generator"]["scene"]
    h = _rng(g, sc["camera_height"])
    pitch = math.atan2(h - float(aim_height), math.hypot(person_x, person_z)) + math.radians(_rng(g, sc["camera_pitch"]))
    back = person_z + _rng(g, sc["back_wall_gap"])
    side = None
    if _bern(g, sc["side_wall"]):
        side = _rng(g, sc["side_wall_x"]) * (1 if _bern(g, 0.5) else -1)
    boxes, cols = [], []
    wood = sc["wood"]
    if _bern(g, sc["furniture"]):
        # a table or cabinet against the back wall, to one side of the person
        w, d, ht = _u(g, 600, 1200), _u(g, 400, 700), _u(g, 450, 900)
        sgn = 1 if _bern(g, 0.5) else -1
        x0 = person_x + sgn * _u(g, 500, 1100)
        boxes.append([[x0 - w / 2, -ht, back - d], [x0 + w / 2, 0.0, back]])
        cols.append(_pick(g, wood))
    occ = _bern(g, sc["occluder"]) if occluder is None else occluder
    if occ:
        # a low table or a chair between the camera and the legs
        x0 = person_x + _u(g, -350, 350)
        zb = person_z - _u(g, 320, 500)
        colour = _pick(g, wood)
        if _bern(g, 0.5):
            w, d, ht = _u(g, 450, 900), _u(g, 300, 500), _u(g, 400, 650)
            boxes.append([[x0 - w / 2, -ht, zb - d], [x0 + w / 2, 0.0, zb]])
            cols.append(colour)
        else:  # seat block and a backrest on its near or far side
            w, ht, hb, tb = _u(g, 400, 500), _u(g, 420, 480), _u(g, 820, 950), _u(g, 40, 60)
            boxes.append([[x0 - w / 2, -ht, zb - w], [x0 + w / 2, 0.0, zb]])
            zr = zb - tb if _bern(g, 0.5) else zb - w
            boxes.append([[x0 - w / 2, -hb, zr], [x0 + w / 2, -ht, zr + tb]])
            cols += [colour, colour]
    if float(sc.get("counter", 0.0)) > 0 and _bern(g, float(sc["counter"])):
        # a kitchen counter or desk between the camera and the person, up to about the waist
        x0 = person_x + _u(g, -250, 250)
        zb = person_z - _u(g, 330, 520)
        w, d, ht = _u(g, 1000, 1800), _u(g, 450, 700), _rng(g, sc.get("counter_height", [850, 1000]))
        boxes.append([[x0 - w / 2, -ht, zb - d], [x0 + w / 2, 0.0, zb]])
        cols.append(_pick(g, wood))
    az = math.radians(_rng(g, sc["light_azimuth"]))
    el = math.radians(_rng(g, sc["light_elevation"]))
    # towards the light: up (-y) by the elevation, towards the camera (-z) turned by the azimuth
    light = torch.tensor([math.sin(az) * math.cos(el), -math.sin(el), -math.cos(az) * math.cos(el)], dtype=torch.float64)
    return Room(
        camera_height=h, pitch=pitch, back_wall=back, side_wall=side, ceiling=float(sc["ceiling"]),
        boxes=torch.tensor(boxes, dtype=torch.float64).reshape(-1, 2, 3),
        box_colours=torch.tensor(cols, dtype=torch.float64).reshape(-1, 3),
        wall=tuple(_pick(g, sc["wall"])), floor=tuple(_pick(g, sc["floor"])),
        floor_pattern=str(_pick(g, ["planks", "tiles"])), light=light, ambient=_rng(g, sc["ambient"]),
        pattern_seed=int(torch.randint(1 << 20, (), generator=g)),
    )


def _hash2(i: torch.Tensor, j: torch.Tensor, seed: float) -> torch.Tensor:
    v = torch.sin(i * 12.9898 + j * 78.233 + seed * 0.1234567) * 43758.5453
    return v - torch.floor(v)


def _value_noise(a: torch.Tensor, b: torch.Tensor, seed: float) -> torch.Tensor:
    """Smooth value noise in [0, 1] of two coordinates (lattice period 1)."""
    ia, ib = torch.floor(a), torch.floor(b)
    fa, fb = a - ia, b - ib
    fa, fb = fa * fa * (3 - 2 * fa), fb * fb * (3 - 2 * fb)
    v00, v10 = _hash2(ia, ib, seed), _hash2(ia + 1, ib, seed)
    v01, v11 = _hash2(ia, ib + 1, seed), _hash2(ia + 1, ib + 1, seed)
    return (v00 * (1 - fa) + v10 * fa) * (1 - fb) + (v01 * (1 - fa) + v11 * fa) * fb


def _rays(camera, dtype) -> torch.Tensor:
    """``(H, W, 3)`` ray directions ``((u - cx)/fx, (v - cy)/fy, 1)`` of every pixel centre."""
    H, W = camera.height, camera.width
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    return torch.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, torch.ones_like(u)], -1)


def render_room(
    room: Room, camera, cam_from_room: torch.Tensor, dtype: torch.dtype = torch.float32, colour: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Ray-cast the room: depth and shaded colour.

    Planes (floor ``y = 0``, ceiling, back wall ``z = back_wall``, side wall ``x = side_wall``)
    and axis-aligned boxes (slab test) are intersected exactly; the nearest hit wins. The
    surfaces are textured (floor planks or tiles, wall paint noise and a picture, wood grain)
    and shaded Lambert + ambient.

    Args:
        room: the scene.
        camera: pinhole camera (``fx, fy, cx, cy, width, height``).
        cam_from_room: ``(4, 4)`` this camera's pose (room to camera).
        dtype: output dtype.
        colour: also shade the colour image (False: depth only, ``rgb`` is None).

    Returns:
        ``depth (1, H, W)`` mm (camera z; 0 where no surface) and ``rgb (3, H, W)`` in [0, 1].
    """
    f64 = torch.float64
    d_cam = _rays(camera, f64).reshape(-1, 3)
    room_from_cam = torch.linalg.inv(cam_from_room.to(f64))
    D = d_cam @ room_from_cam[:3, :3].T  # (HW, 3)
    O = room_from_cam[:3, 3]
    H, W = camera.height, camera.width
    inf = torch.full((H * W,), float("inf"), dtype=f64)
    best = inf.clone()
    kind = torch.full((H * W,), -1, dtype=torch.int64)  # 0 floor, 1 ceiling, 2 back, 3 side, 4+k box k
    normals = [(0.0, -1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)]
    planes = [(1, 0.0), (1, -room.ceiling), (2, room.back_wall)]
    if room.side_wall is not None:
        planes.append((0, room.side_wall))
        normals.append((-math.copysign(1.0, room.side_wall), 0.0, 0.0))
    for k, (axis, value) in enumerate(planes):
        den = D[:, axis]
        ok = den.abs() > 1e-12
        t = (value - O[axis]) / torch.where(ok, den, torch.ones_like(den))
        t = torch.where((t > 0) & ok, t, inf)
        closer = t < best
        best = torch.where(closer, t, best)
        kind = torch.where(closer, torch.full_like(kind, k), kind)
    box_axis = []
    safe = torch.where(D.abs() > 1e-12, D, torch.full_like(D, 1e-12))
    for b in range(room.boxes.shape[0]):
        lo, hi = room.boxes[b, 0], room.boxes[b, 1]
        t1, t2 = (lo - O) / safe, (hi - O) / safe
        tnear, ax = torch.minimum(t1, t2).max(-1)
        tfar = torch.maximum(t1, t2).min(-1).values
        t = torch.where((tnear <= tfar) & (tnear > 0), tnear, inf)
        closer = t < best
        best = torch.where(closer, t, best)
        kind = torch.where(closer, torch.full_like(kind, 4 + b), kind)
        box_axis.append(ax)
    has = torch.isfinite(best)
    t = torch.where(has, best, torch.zeros_like(best))
    depth = t.view(1, H, W).to(dtype)
    if not colour:
        return depth, None
    col = torch.zeros(H * W, 3, dtype=f64)
    light = room.light.to(f64)
    s = float(room.pattern_seed)
    for k in range(4 + room.boxes.shape[0]):
        idx = (kind == k).nonzero().squeeze(1)
        if idx.numel() == 0:
            continue
        P = O + D[idx] * t[idx].unsqueeze(-1)  # room-frame hit points
        x, y, z = P.unbind(-1)
        if k == 0:
            fl = torch.tensor(room.floor, dtype=f64)
            if room.floor_pattern == "planks":
                plank = torch.floor(x / 180.0)
                var = 0.8 + 0.35 * _hash2(plank, torch.floor((z + 700 * _hash2(plank, plank, s)) / 1400.0), s)
                grain = 0.9 + 0.1 * _value_noise(x / 25.0, z / 400.0, s)
                seam = ((x / 180.0 - plank) < 0.03).to(f64)
                c = fl * (var * grain * (1 - 0.4 * seam)).unsqueeze(-1)
            else:
                ti, tj = torch.floor(x / 400.0), torch.floor(z / 400.0)
                chk = ((ti + tj) % 2 == 0).to(f64)
                grout = (((x / 400.0 - ti) < 0.02) | ((z / 400.0 - tj) < 0.02)).to(f64)
                c = fl * ((0.85 + 0.25 * chk) * (1 - 0.35 * grout)
                          * (0.95 + 0.1 * _value_noise(x / 60, z / 60, s))).unsqueeze(-1)
        elif k == 1:
            c = torch.tensor([0.92, 0.92, 0.9], dtype=f64).expand(idx.numel(), 3)
        elif k in (2, 3):
            wl = torch.tensor(room.wall, dtype=f64)
            a = x if k == 2 else z
            paint = (0.88 + 0.12 * _value_noise(a / 300.0, y / 300.0, s + k)
                     + 0.05 * _value_noise(a / 30.0, y / 30.0, s + 2 * k))
            c = wl * paint.unsqueeze(-1)
            c = torch.where((y > -90.0).unsqueeze(-1), wl * 0.55, c)  # skirting board
            if k == 2:  # a picture in a frame on the back wall
                px = 700.0 * (1 if room.pattern_seed % 2 else -1)
                pic = ((x - px).abs() < 350) & (y > -1800) & (y < -1250)
                pcol = torch.stack([_value_noise(x / 80, y / 80, s + 7), _value_noise(x / 90, y / 70, s + 8),
                                    _value_noise(x / 70, y / 90, s + 9)], -1) * 0.8 + 0.1
                frame = pic & (((x - px).abs() > 320) | (y < -1770) | (y > -1280))
                c = torch.where(pic.unsqueeze(-1), pcol, c)
                c = torch.where(frame.unsqueeze(-1), torch.tensor([0.2, 0.15, 0.1], dtype=f64), c)
        else:
            b = k - 4
            grain = 0.85 + 0.2 * _value_noise((x + z) / 15.0, y / 250.0, s + 11 + b)
            c = room.box_colours[b].to(f64) * grain.unsqueeze(-1)
        if k < 4:
            n = torch.tensor(normals[k], dtype=f64)
            lam = (n @ light).clamp_min(0).expand(idx.numel())
        else:
            ax = box_axis[k - 4][idx]
            sign = -torch.sign(torch.gather(D[idx], 1, ax.unsqueeze(1))).squeeze(1)
            lam = (light[ax] * sign).clamp_min(0)
        col[idx] = c * (room.ambient + (1 - room.ambient) * lam).unsqueeze(-1)
    rgb = col.T.reshape(3, H, W).clamp(0, 1).to(dtype)
    return depth, rgb
