"""Synthetic Kinect-like RGB-D people in CAD-60 layout.

A person is the polisphere body of :mod:`dpm4d_torch.kinematics.polisphere` (paper §2.4)
posed by the project's kinematic body model (:class:`dpm4d_torch.kinematics.body.BodyModel`,
DH limbs, paper §2.5, eqs. 7-8) along smooth joint-angle trajectories (sums of sinusoids per
degree of freedom, clipped to the body's joint limits; one activity per video), with a
per-subject height, limb proportions, build and clothes (shirt / trousers colours and a
surface texture, skin for the head, hands and bare forearms, hair). The person stands on the
floor of a room (floor, back wall, optional side wall, ceiling, furniture boxes that may
occlude the legs), 2-4 m from a static camera and wholly in view. Colour is Lambert +
ambient shading of the textured surfaces; depth is a Kinect v1 model:

* disparity ``d = f b / z`` (``f = 580`` px of the 640x480 IR camera, baseline ``b = 75``
  mm) with Gaussian noise ``sigma_d = 0.05`` px, quantised to 1/8 px: ``sigma_z ≈ 1.42e-6
  z^2`` mm (12.8 mm at 3 m); the result is rounded to whole millimetres (uint16 PNG);
* the projector's shadow: a point is lost where a nearer surface, seen to its right in the
  image, blocks the projector ray (projector ``b`` to the right of the IR camera);
* readings lost along depth edges (neighbours more than ``edge_jump_mm`` apart, each with
  probability ``edge_drop``), at random (``random_drop``) and outside [``min_mm``, ``max_mm``];
* zero bands along the top and right edges (``border_px``), as CAD-60's registered depth has.

The colour image gets a slight Gaussian blur (``rgb_blur``) and Gaussian sensor noise
(``rgb_noise``, 8-bit levels).

All constants live in ``configs/data/synthetic.yaml`` (``generator``). The room is rendered
once per video (static camera) and the person per frame; the two are composited by depth.
Labels: ``joints_3d`` from the body model (the depth camera's frame, y down), confidences 1,
orientations of the 11 CAD-60 oriented joints from the body model's frames
(``BodyModel.joint_orientations``: torso / head / DH frames 1 and 2), the true foreground mask
= depth-image pixels where the person is the nearest surface (before sensor dropout).

Output (through :class:`dpm4d_torch.data.cad60.CAD60Writer`)::

    OUT/camera.json                      the rig (registered by default)
    OUT/dataK/activityLabel.txt, <id>.txt, <id>/RGB_n.png, Depth_n.png, Mask_n.png
    OUT/negatives/RGB_n.png, Depth_n.png empty scenes (no person), n = 1..E
    OUT/synthetic.json                   manifest of the parameters (written last)

Command line::

    python -m dpm4d_torch.data.synthetic OUT --subjects S --videos V --frames N --seed K \\
        [--empty E] [--unregistered]
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import logging
import math
import os
import re
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import cv2
import numpy as np
import torch

from ..geometry.camera import CameraRig, PinholeCamera, cad60_perspective
from ..kinematics import polisphere as ps
from ..kinematics.body import LIMBS, BodyModel
from ..io import atomic_write_json, atomic_write_png, load_yaml, make_temp_dir
from ..paths import config_dir

__all__ = [
    "MANIFEST",
    "load_generator_config",
    "SyntheticSubject",
    "Room",
    "make_subject",
    "make_room",
    "make_rig",
    "activity_motion",
    "render_room",
    "kinect_depth",
    "SyntheticVideo",
    "generate_video",
    "generate_dataset",
    "ensure_dataset",
    "check_dataset_root",
    "main",
]

#: Name of the manifest file in a generated root.
MANIFEST = "synthetic.json"

logger = logging.getLogger(__name__)
_VERSION = 1
_CONFIG = config_dir() / "data" / "synthetic.yaml"


# --- configuration -------------------------------------------------------------------------------


def load_generator_config(path: str | os.PathLike | None = None) -> dict:
    """The generator's settings: ``{"generator": ..., "polisphere": ..., "body": ...}``.

    Args:
        path: a YAML file with ``generator`` and ``polisphere`` blocks (default
            ``configs/data/synthetic.yaml``); the body config named by ``generator.body`` is
            read from ``configs/body/<name>.yaml`` (or a path).

    Raises:
        ValueError: missing file or block, invalid YAML (the message names the file).
    """
    p = Path(path) if path is not None else _CONFIG
    if not p.is_file():
        raise ValueError(f"path: no such file: {p}")
    data = load_yaml(p)
    for key in ("generator", "polisphere"):
        if not isinstance(data, dict) or not isinstance(data.get(key), dict):
            raise ValueError(f"{p}: missing the {key!r} block")
    gen = data["generator"]
    name = gen.get("body", "default")
    bp = Path(name) if str(name).endswith((".yaml", ".yml")) else config_dir() / "body" / f"{name}.yaml"
    if not bp.is_file():
        raise ValueError(f"{p}: generator.body: no such body config {bp}")
    body = load_yaml(bp)
    return {"generator": gen, "polisphere": data["polisphere"], "body": body}


def _config(config: Mapping | str | os.PathLike | None) -> dict:
    """The generator settings from :func:`load_generator_config` output (as is), a YAML path,
    or the name of one under ``configs/data`` (``synthetic_b``: ``configs/data/synthetic_b.yaml``);
    None: the default file."""
    if config is None or isinstance(config, Mapping):
        return load_generator_config() if config is None else config
    p = Path(config)
    if p.suffix not in (".yaml", ".yml") and not p.is_file():
        p = config_dir() / "data" / f"{config}.yaml"
    return load_generator_config(p)


def _seed(*parts: object) -> int:
    h = hashlib.sha256(repr(parts).encode()).digest()
    return int.from_bytes(h[:8], "little") & ((1 << 62) - 1)


def _gen(*parts: object) -> torch.Generator:
    return torch.Generator().manual_seed(_seed(*parts))


def _u(g: torch.Generator, lo: float, hi: float) -> float:
    return float(lo) + (float(hi) - float(lo)) * float(torch.rand((), generator=g, dtype=torch.float64))


def _rng(g: torch.Generator, pair: Sequence[float]) -> float:
    return _u(g, pair[0], pair[1])


def _pick(g: torch.Generator, seq: Sequence[Any]) -> Any:
    return seq[int(torch.randint(len(seq), (), generator=g))]


def _bern(g: torch.Generator, p: float) -> bool:
    return float(torch.rand((), generator=g, dtype=torch.float64)) < float(p)


class _threads:
    """Run with ``n`` torch threads and restore the old count: the generator's image-sized
    element-wise work gains nothing from intra-op threads and suffers badly from them on a
    shared machine (measured 50x slower with 2 threads under load)."""

    def __init__(self, n: int = 1) -> None:
        self.n = n

    def __enter__(self) -> None:
        self.old = torch.get_num_threads()
        torch.set_num_threads(self.n)

    def __exit__(self, *exc) -> None:
        torch.set_num_threads(self.old)


# --- subjects ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticSubject:
    """One synthetic person: body, polisphere layout and clothes.

    Attributes:
        index: the subject number K (``dataK``).
        height: mm.
        body: the posed kinematic model (limb lengths scaled per subject).
        spec: the polisphere layout for this height (radii scaled by ``radius_scale``).
        radius_scale: build factor on every sphere radius.
        skin, hair, shirt, shirt2, trousers, shoes: RGB colours in [0, 1].
        texture: shirt texture, one of ``plain, stripes, checks, noise``.
        period: texture period, mm on the body surface.
        short_sleeves: forearms bare.
    """

    index: int
    height: float
    body: BodyModel
    spec: ps.PolisphereSpec
    radius_scale: float
    skin: tuple
    hair: tuple
    shirt: tuple
    shirt2: tuple
    trousers: tuple
    shoes: tuple
    texture: str
    period: float
    short_sleeves: bool


def make_subject(index: int, seed: int, config: Mapping | None = None) -> SyntheticSubject:
    """Draw subject ``index`` of the dataset with ``seed`` (deterministic).

    Height, shoulder and hip widths, arm and leg lengths, build (radius scale) and clothes are
    drawn from ``generator.subject``; the body model is the body config with those changes.

    Args:
        index: K of ``dataK`` (positive int).
        seed: dataset seed.
        config: :func:`load_generator_config` output (default: the repository's).
    """
    if isinstance(index, bool) or not isinstance(index, int) or index < 1:
        raise ValueError(f"index: expected a positive int, got {index!r}")
    cfg = load_generator_config() if config is None else config
    sc = cfg["generator"]["subject"]
    g = _gen(seed, "subject", index)
    height = _rng(g, sc["height"])
    # per-subject shoulder and hip widths (the x of the body config's torso points)
    body_cfg = copy.deepcopy(cfg["body"])
    for key, rng in (("shoulders", sc.get("shoulder_scale", [1, 1])), ("hips", sc.get("hip_scale", [1, 1]))):
        f = _rng(g, rng)
        for side in ("left", "right"):
            pt = list(body_cfg[key][side])
            pt[0] = float(pt[0]) * f
            body_cfg[key][side] = pt
    body = BodyModel.from_config(body_cfg, height=height)
    scale = torch.tensor([[_rng(g, sc["limb_scale"]) for _ in range(2)] for _ in range(2)], dtype=torch.float64)
    # same proportions left and right
    lengths = body.limb_lengths * torch.cat([scale[:1], scale[:1], scale[1:], scale[1:]])
    body = body.with_limb_lengths(lengths)
    rscale = _rng(g, sc["radius_scale"])
    spec = ps.body_polisphere_spec(cfg["body"], cfg["polisphere"], height)
    spec = _scaled_spec(spec, rscale)
    skin = tuple(_pick(g, sc["skin"]))
    shirt = tuple(_pick(g, sc["shirt"]))
    shirt2 = tuple(_pick(g, [c for c in sc["shirt"] if tuple(c) != shirt]))
    hair_v = _u(g, 0.05, 0.45)
    hair = (hair_v, hair_v * 0.8, hair_v * 0.6)
    return SyntheticSubject(
        index=index, height=height, body=body, spec=spec, radius_scale=rscale, skin=skin, hair=hair,
        shirt=shirt, shirt2=shirt2, trousers=tuple(_pick(g, sc["trousers"])), shoes=tuple(_pick(g, sc["shoes"])),
        texture=str(_pick(g, sc["textures"])), period=_rng(g, sc["texture_period"]),
        short_sleeves=_bern(g, sc["short_sleeves"]),
    )


def _scaled_spec(spec: ps.PolisphereSpec, s: float) -> ps.PolisphereSpec:
    from dataclasses import replace

    return replace(spec, part_radii=spec.part_radii * s)


# --- cameras -------------------------------------------------------------------------------------


def make_rig(unregistered: bool = False, config: Mapping | None = None) -> CameraRig:
    """The rig the generator renders with.

    Registered (default): both cameras ``cad60_perspective()`` (fx ≈ 285, 320x240), identity
    extrinsic — CAD-60's own. Unregistered: the depth camera is offset by
    ``generator.unregistered.offset_mm`` (depth camera centre in the RGB frame) with its focal
    length scaled and principal point shifted; ``rgb_from_depth`` = translation by the offset.
    """
    rgb = cad60_perspective()
    if not unregistered:
        return CameraRig(rgb, rgb)
    cfg = load_generator_config() if config is None else config
    u = cfg["generator"]["unregistered"]
    fs = float(u["focal_scale"])
    dx, dy = (float(v) for v in u["principal_offset_px"])
    depth = PinholeCamera(rgb.fx * fs, rgb.fy * fs, rgb.cx + dx, rgb.cy + dy, rgb.width, rgb.height)
    ox, oy, oz = (float(v) for v in u["offset_mm"])
    T = ((1.0, 0.0, 0.0, ox), (0.0, 1.0, 0.0, oy), (0.0, 0.0, 1.0, oz), (0.0, 0.0, 0.0, 1.0))
    return CameraRig(rgb, depth, T)


def _cam_from_room(height: float, pitch: float) -> torch.Tensor:
    """Room frame: origin on the floor below the camera, x right, y down, z forward (horizontal)."""
    c, s = math.cos(pitch), math.sin(pitch)
    R = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]], dtype=torch.float64)
    C = torch.tensor([0.0, -height, 0.0], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R
    T[:3, 3] = -R @ C
    return T


# --- the room ------------------------------------------------------------------------------------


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


# --- motion --------------------------------------------------------------------------------------


def _rot_y(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    z, o = torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([torch.stack([c, z, s], -1), torch.stack([z, o, z], -1), torch.stack([-s, z, c], -1)], -2)


def _rot_x(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    z, o = torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([torch.stack([o, z, z], -1), torch.stack([z, c, -s], -1), torch.stack([z, s, c], -1)], -2)


def activity_motion(
    activity: str, body: BodyModel, frames: int, fps: float, g: torch.Generator, config: Mapping, scale: float = 1.0
) -> dict[str, torch.Tensor]:
    """Smooth joint-angle trajectories of one activity (sums of sinusoids, clipped to the
    body's joint limits; ``random`` draws sinusoids over the natural ranges).

    Args:
        activity: a key of ``generator.activities``.
        body: the subject's body model (natural ranges).
        frames: number of frames T; fps: frames per second.
        g: random generator (phases, jitter, sway).
        config: :func:`load_generator_config` output.
        scale: factor on every amplitude and on the offsets from ``rest`` (used to soften a
            motion whose extremes collide).

    Returns:
        ``q (T, 4, 6)`` rad (limbs in ``body.LIMBS`` order), ``swivel (T, 4)`` rad,
        ``yaw, lean, x (T,)`` (rad, rad, mm: torso turn about the vertical, forward lean,
        sideways shift) and ``head (T, 3, 3)`` rotation of the head in the torso frame.
        float64.
    """
    gc = config["generator"]
    acts = gc["activities"]
    if activity not in acts:
        raise ValueError(f"activity: unknown {activity!r}; expected one of {list(acts)}")
    spec = acts[activity]
    f64 = torch.float64
    t = torch.arange(frames, dtype=f64) / float(fps) + _u(g, 0.0, 10.0)
    jit = float(gc["jitter"])
    rest = torch.tensor([gc["rest"][l] for l in LIMBS], dtype=f64)
    nat = body.natural.to(f64)

    def wave(p: Sequence[float], base: float = 0.0) -> torch.Tensor:
        mean, amp, freq = float(p[0]), float(p[1]), float(p[2])
        ph = math.radians(float(p[3])) if len(p) > 3 else 0.0
        mean = base + (mean - base) * (1 + jit * _u(g, -1, 1)) * scale
        amp = amp * (1 + jit * _u(g, -1, 1)) * scale
        freq = freq * (1 + 0.5 * jit * _u(g, -1, 1))
        return mean + amp * torch.sin(2 * math.pi * freq * t + ph)

    def sway(base: float, amount: float) -> torch.Tensor:
        return base + amount * torch.sin(2 * math.pi * _u(g, 0.1, 0.4) * t + _u(g, 0, 2 * math.pi))

    q = torch.zeros(frames, 4, 6, dtype=f64)
    sw = float(gc["sway"])
    for l, limb in enumerate(LIMBS):
        lspec = spec.get(limb, {}) if isinstance(spec, Mapping) else {}
        for k in range(6):
            key = f"q{k + 1}"
            if spec == "random" and k < 3:
                lo, hi = (math.degrees(float(v)) for v in nat[l, k])
                mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
                deg = wave([mid, 0.6 * half, _u(g, 0.15, 0.7), _u(g, 0, 360)], float(rest[l, k]))
            elif key in lspec:
                deg = wave(lspec[key], float(rest[l, k]))
            else:
                deg = sway(float(rest[l, k]), sw * scale)
            q[:, l, k] = torch.deg2rad(deg)
    lim = body.limits.to(f64)
    q = torch.maximum(torch.minimum(q, lim[..., 1]), lim[..., 0])
    swn = body.swivel_natural.to(f64)
    swivel = torch.stack([torch.deg2rad(sway(0.0, 5.0 * scale)) for _ in range(4)], -1)
    swivel = torch.maximum(torch.minimum(swivel, swn[:, 1]), swn[:, 0])
    root = spec.get("root", {}) if isinstance(spec, Mapping) else {}
    head = spec.get("head", {}) if isinstance(spec, Mapping) else {}
    yaw = torch.deg2rad(wave(root["yaw"]) if "yaw" in root else sway(_u(g, -15, 15), 3.0))
    lean = torch.deg2rad(wave(root["lean"]) if "lean" in root else sway(0.0, 1.5))
    x = wave(root["x"]) if "x" in root else sway(0.0, 15.0)
    hy = torch.deg2rad(wave(head["yaw"]) if "yaw" in head else sway(0.0, 5.0))
    hp = torch.deg2rad(wave(head["pitch"]) if "pitch" in head else sway(0.0, 3.0))
    return {"q": q, "swivel": swivel, "yaw": yaw, "lean": lean, "x": x, "head": _rot_y(hy) @ _rot_x(hp)}


def _pose_in_room(subject: SyntheticSubject, motion: Mapping[str, torch.Tensor], px: float, pz: float):
    """Pose the body in the room frame standing on the floor: joints (T, 15, 3), orientations
    (T, 11, 3, 3), spheres (T, S, 3) + radii (T, S), all float64."""
    T = motion["q"].shape[0]
    R = _rot_y(motion["yaw"]) @ _rot_x(motion["lean"])
    root = torch.eye(4, dtype=torch.float64).repeat(T, 1, 1)
    root[:, :3, :3] = R
    root[:, 0, 3] = px + motion["x"]
    root[:, 2, 3] = pz
    body = subject.body
    joints = body.pose(root, motion["q"], head_rotation=motion["head"], swivel=motion["swivel"])
    c, r, _ = ps.body_spheres(joints, subject.spec)
    lowest = (c[..., 1] + r).amax(1)  # y down: the largest y is the lowest point
    shift = torch.zeros(T, 3, dtype=torch.float64)
    shift[:, 1] = -lowest
    joints = joints + shift.unsqueeze(1)
    c = c + shift.unsqueeze(1)
    root[:, :3, 3] += shift
    ori = body.joint_orientations(root, motion["q"], head_rotation=motion["head"], swivel=motion["swivel"])
    return joints, ori, c, r, root


def _transform(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return p @ T[:3, :3].T + T[:3, 3]


# --- the Kinect depth model -----------------------------------------------------------------------


def kinect_depth(
    depth: torch.Tensor,
    fx: float,
    generator: torch.Generator | None = None,
    *,
    focal_px: float = 580.0,
    baseline_mm: float = 75.0,
    disparity_step_px: float = 0.125,
    disparity_noise_px: float = 0.05,
    min_mm: float = 500.0,
    max_mm: float = 4500.0,
    shadow: bool = True,
    edge_jump_mm: float = 80.0,
    edge_drop: float = 0.5,
    random_drop: float = 0.003,
) -> torch.Tensor:
    """Turn a true depth image into a Kinect v1-like reading (module docstring).

    Args:
        depth: ``(B, 1, H, W)`` floating mm, the true z of the nearest surface (0 = none).
        fx: the depth image's focal length in pixels (for the projector shadow).
        generator: random generator (noise and dropout).
        focal_px, baseline_mm: the IR camera focal length (640x480 pixels) and the projector
            baseline of the disparity model ``d = f b / z``.
        disparity_step_px, disparity_noise_px: quantisation step and Gaussian sigma of ``d``.
        min_mm, max_mm: readable range.
        shadow: drop points the projector cannot see (projector ``baseline_mm`` to the right).
        edge_jump_mm, edge_drop: depth edges, and the probability of losing a pixel on one.
        random_drop: probability of a random missing pixel.

    Returns:
        ``(B, 1, H, W)`` mm, whole millimetres, 0 = no reading; same dtype.
    """
    from .._validation import check_depth

    check_depth(depth, "depth")
    return _kinect_depth(depth, float(fx), generator, focal_px, baseline_mm, disparity_step_px, disparity_noise_px,
                         min_mm, max_mm, shadow, edge_jump_mm, edge_drop, random_drop)


def _kinect_depth(depth, fx, g, focal_px, baseline_mm, step, sigma, min_mm, max_mm, shadow, edge_jump, edge_drop, random_drop):
    # written with in-place ops: this runs on every frame of the generator
    z = depth
    valid = z > 0
    invalid = ~valid
    inv = torch.reciprocal(z).masked_fill_(invalid, 0.0)  # 1 / z, 0 where no surface
    drop = invalid.clone()
    if shadow:
        W = z.shape[-1]
        u = torch.arange(W, dtype=z.dtype, device=z.device)
        # projector coordinate of every point (projector baseline_mm to the right)
        up = (inv * (-fx * baseline_mm)).add_(u).masked_fill_(invalid, float("inf"))
        # the smallest projector coordinate at or right of each pixel; a pixel is hidden when
        # a pixel strictly to its right has a smaller one (a nearer surface blocks the ray)
        suffix = torch.flip(torch.cummin(torch.flip(up, [-1]), -1).values, [-1])
        drop[..., :-1] |= suffix[..., 1:] < up[..., :-1]
    # disparity d = f b / z with Gaussian noise, quantised to `step`
    fb = focal_px * baseline_mm
    d = torch.randn(z.shape, generator=g, dtype=z.dtype).mul_(sigma).add_(inv * fb)
    d.div_(step).round_().mul_(step).clamp_min_(step)
    zn = torch.reciprocal(d).mul_(fb)
    # one uniform per pixel: a random dropout (u > 1 - random_drop) and, on a depth edge
    # (4-neighbours whose true depths differ by more than edge_jump), an edge dropout (u < edge_drop)
    uni = torch.rand(z.shape, generator=g, dtype=z.dtype)
    if edge_drop > 0:
        jump = torch.zeros_like(valid)
        dx = (z[..., :, 1:] - z[..., :, :-1]).abs_() > edge_jump
        dy = (z[..., 1:, :] - z[..., :-1, :]).abs_() > edge_jump
        jump[..., :, 1:] |= dx
        jump[..., :, :-1] |= dx
        jump[..., 1:, :] |= dy
        jump[..., :-1, :] |= dy
        drop |= jump & (uni < edge_drop)
    if random_drop > 0:
        drop |= uni > 1 - random_drop
    drop |= (zn < min_mm) | (zn > max_mm)
    return zn.round_().masked_fill_(drop, 0.0)


def _kinect_kwargs(config: Mapping) -> dict:
    k = config["generator"]["kinect"]
    return dict(
        focal_px=float(k["focal_px"]), baseline_mm=float(k["baseline_mm"]),
        disparity_step_px=float(k["disparity_step_px"]), disparity_noise_px=float(k["disparity_noise_px"]),
        min_mm=float(k["min_mm"]), max_mm=float(k["max_mm"]), shadow=bool(k["shadow"]),
        edge_jump_mm=float(k["edge_jump_mm"]), edge_drop=float(k["edge_drop"]), random_drop=float(k["random_drop"]),
    )


# --- the person's appearance ----------------------------------------------------------------------

_SKIN_PARTS = ("head", "neck", "left_hand", "right_hand")
_SHIRT_PARTS = ("torso", "left_upper_arm", "right_upper_arm", "left_forearm", "right_forearm")
_TROUSER_PARTS = ("left_thigh", "left_shin", "right_thigh", "right_shin")
_SHOE_PARTS = ("left_foot", "right_foot")


def _person_albedo(subject: SyntheticSubject, hits: ps.PolisphereHits, root_cam: torch.Tensor,
                   head_centre: torch.Tensor, head_radius: torch.Tensor, head_rot: torch.Tensor) -> torch.Tensor:
    """Albedo ``(N, 3)`` of the covered pixels: clothes textured in the torso frame (so the
    texture moves with the body), skin, hair on the top and back of the head, shoes."""
    dt = hits.points.dtype
    b, P, part = hits.batch, hits.points, hits.part
    R, t = root_cam[b, :3, :3].to(dt), root_cam[b, :3, 3].to(dt)
    L = ((P - t).unsqueeze(-2) @ R).squeeze(-2)  # torso frame: x left, y down, z back
    lx, ly, lz = L.unbind(-1)
    per = float(subject.period)

    def c(v):
        return torch.tensor(v, dtype=dt)

    shirt, shirt2 = c(subject.shirt), c(subject.shirt2)
    if subject.texture == "stripes":
        m = (torch.sin(2 * math.pi * ly / per) > 0).unsqueeze(-1)
        shirt_col = torch.where(m, shirt, shirt2)
    elif subject.texture == "checks":
        m = ((torch.sin(2 * math.pi * ly / per) > 0) ^ (torch.sin(2 * math.pi * (lx + lz) / per) > 0)).unsqueeze(-1)
        shirt_col = torch.where(m, shirt, 0.6 * shirt + 0.4 * shirt2)
    elif subject.texture == "noise":
        n = (_value_noise(lx / per, ly / per, float(subject.index)) * 0.7
             + 0.3 * _value_noise(lz / per, ly / per, 3.0)).unsqueeze(-1)
        shirt_col = shirt * (1 - n) + shirt2 * n
    else:
        shirt_col = shirt * (0.93 + 0.07 * _value_noise(lx / 20.0, ly / 20.0, 1.0)).unsqueeze(-1)
    trousers = c(subject.trousers) * (0.9 + 0.1 * _value_noise(lx / 15.0, ly / 60.0, 5.0)).unsqueeze(-1)
    N = P.shape[0]
    cands = torch.stack([shirt_col, trousers, c(subject.skin).expand(N, 3), c(subject.shoes).expand(N, 3),
                         c(subject.hair).expand(N, 3)])  # (5, N, 3)
    cat = torch.zeros(len(ps.PART_NAMES), dtype=torch.int64)
    for name in _TROUSER_PARTS:
        cat[ps.PART_NAMES.index(name)] = 1
    for name in _SKIN_PARTS + (("left_forearm", "right_forearm") if subject.short_sleeves else ()):
        cat[ps.PART_NAMES.index(name)] = 2
    for name in _SHOE_PARTS:
        cat[ps.PART_NAMES.index(name)] = 3
    k = cat[part]
    # hair: the top and back of the head
    rel = P - head_centre.to(dt)[b]
    Rh = head_rot.to(dt)[b]  # the head's frame (turns with the head): y down, z to the back
    up = -Rh[:, :, 1]
    back = Rh[:, :, 2]
    hr = head_radius.to(dt)[b]
    hair = (part == ps.PART_NAMES.index("head")) & (((rel * up).sum(-1) > 0.3 * hr) | ((rel * back).sum(-1) > -0.1 * hr))
    k = torch.where(hair, torch.full_like(k, 4), k)
    return cands[k, torch.arange(N)]


# --- videos --------------------------------------------------------------------------------------


@dataclass
class SyntheticVideo:
    """One generated video, everything as tensors (T frames).

    Attributes:
        activity: the activity name.
        rgb: ``(T, 3, H, W)`` uint8; depth: ``(T, 1, H_d, W_d)`` float32 mm (Kinect model,
            whole mm, 0 = no reading); true_depth: the same before the sensor model;
        mask: ``(T, 1, H_d, W_d)`` bool, person is the nearest surface (depth image);
        mask_rgb: ``(T, 1, H, W)`` bool, the same in the RGB image;
        joints_3d: ``(T, 15, 3)`` float64 mm, depth camera frame (y down);
        orientations: ``(T, 11, 3, 3)`` float64, depth camera frame;
        room: the scene; person_distance: TORSO z (mm) in the RGB camera at frame 0.
    """

    activity: str
    rgb: torch.Tensor
    depth: torch.Tensor
    true_depth: torch.Tensor
    mask: torch.Tensor
    mask_rgb: torch.Tensor
    joints_3d: torch.Tensor
    orientations: torch.Tensor
    room: Room
    person_distance: float


def _fits(c: torch.Tensor, r: torch.Tensor, camera, margin: float) -> bool:
    lo, hi = ps.sphere_boxes(c, r, camera)
    return bool(
        (lo[..., 0] >= margin).all() and (lo[..., 1] >= margin).all()
        and (hi[..., 0] <= camera.width - 1 - margin).all() and (hi[..., 1] <= camera.height - 1 - margin).all()
    )


def generate_video(
    subject: SyntheticSubject,
    activity: str,
    frames: int,
    g: torch.Generator,
    rig: CameraRig,
    config: Mapping,
    person: bool = True,
) -> SyntheticVideo:
    """Generate one video of ``subject`` doing ``activity`` (or, ``person=False``, the empty room).

    Args:
        subject: from :func:`make_subject`.
        activity: a key of ``generator.activities``.
        frames: number of frames T (>= 1).
        g: random generator (consumed deterministically).
        rig: cameras (:func:`make_rig`).
        config: :func:`load_generator_config` output.
        person: render the person (False: empty scene, e.g. for negatives).

    Returns:
        a :class:`SyntheticVideo`.

    Runs with one torch thread (see ``_threads``) and restores the caller's setting.
    """
    with _threads(1):
        return _generate_video(subject, activity, frames, g, rig, config, person)


def _generate_video(subject, activity, frames, g, rig, config, person) -> SyntheticVideo:
    plan = _plan_video(subject, activity, frames, g, rig, config, person)
    parts = [_render_chunk(plan, s, min(frames, s + _CHUNK)) for s in range(0, frames, _CHUNK)]
    cat = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
    return SyntheticVideo(
        activity=activity, rgb=cat["rgb"], depth=cat["depth"], true_depth=cat["true_depth"], mask=cat["mask"],
        mask_rgb=cat["mask_rgb"], joints_3d=plan.joints_3d, orientations=plan.orientations, room=plan.room,
        person_distance=plan.person_distance,
    )


_CHUNK = 16  # frames rendered at once


@dataclass
class _Plan:
    """Everything fixed for a video before its frames are rendered (chunk by chunk)."""

    subject: SyntheticSubject
    rig: CameraRig
    g: torch.Generator
    person: bool
    room: Room
    cfr: torch.Tensor
    cfd: torch.Tensor
    registered: bool
    c_room: torch.Tensor
    r_room: torch.Tensor
    root: torch.Tensor
    head_room: torch.Tensor
    joints_3d: torch.Tensor
    orientations: torch.Tensor
    person_distance: float
    room_rgb: torch.Tensor
    room_d_rgb: torch.Tensor
    room_d_dep: torch.Tensor
    noise_bank: torch.Tensor
    blur: torch.Tensor | None
    border: tuple
    light: torch.Tensor
    kinect: dict


def _plan_video(subject, activity, frames, g, rig, config, person) -> _Plan:
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames: expected a positive int, got {frames!r}")
    gc = config["generator"]
    sc = gc["scene"]
    fps = float(gc["fps"])
    depth_from_rgb = torch.linalg.inv(rig.transform(torch.float64))
    margin = float(sc["margin_px"])
    coll_margin = float(gc["collision_margin"])
    # motion, softened until no two non-adjacent parts interpenetrate
    mg = torch.Generator().manual_seed(int(torch.randint(1 << 62, (), generator=g)))
    state = mg.get_state()
    scale = 1.0
    for _ in range(6):
        mg.set_state(state)
        motion = activity_motion(activity, subject.body, frames, fps, mg, config, scale)
        joints, ori, c, r, root = _pose_in_room(subject, motion, 0.0, 3000.0)
        if not bool(ps.collisions(c, r, subject.spec.part_id, subject.spec.adjacent, coll_margin).any()):
            break
        scale *= 0.8
    # a close person (scene.close) may leave the frame (head, hands or feet): only the torso
    # must be in view; otherwise the whole body
    close = person and float(sc.get("close", 0.0)) > 0 and _bern(g, float(sc["close"]))
    in_view = _torso_spheres(subject) if close else slice(None)
    # placement: push the person back until what must be in view is, in both cameras
    for attempt in range(40):
        px = _rng(g, sc["lateral"])
        pz = _rng(g, sc["close_distance"] if close else sc["distance"])
        room = make_room(g, config, px, pz, aim_height=0.5 * subject.height)
        while True:
            cfr = room.cam_from_room()
            cfd = depth_from_rgb @ cfr
            _, _, c_room, r_room, _ = _pose_in_room(subject, motion, px, pz)
            c_in, r_in = c_room[:, in_view], r_room[:, in_view]
            ok = not person or (_fits(_transform(cfr, c_in), r_in, rig.rgb, margin)
                                and _fits(_transform(cfd, c_in), r_in, rig.depth, margin))
            if ok or pz >= float(sc["max_distance"]):
                break
            pz += 150.0
            px *= 0.85
        if ok:
            break
    else:
        raise ValueError(f"could not place subject {subject.index} ({activity}) wholly in view; widen generator.scene")
    room = _refit_room(room, pz, config)
    joints, ori, c_room, r_room, root = _pose_in_room(subject, motion, px, pz)
    spec = gc["activities"][activity]
    if person and isinstance(spec, Mapping) and spec.get("seat"):
        room = _with_seat(room, subject, c_room, r_room, g, config)
    cfr = room.cam_from_room()
    cfd = depth_from_rgb @ cfr
    f32 = torch.float32
    room_d_rgb, room_rgb = render_room(room, rig.rgb, cfr, f32)
    if rig.depth == rig.rgb and torch.equal(cfd, cfr):
        room_d_dep = room_d_rgb
    else:
        room_d_dep, _ = render_room(room, rig.depth, cfd, f32, colour=False)
    H, W = rig.rgb.height, rig.rgb.width
    registered = rig.depth == rig.rgb and torch.equal(cfd, cfr)
    noise_bank = float(gc["rgb_noise"]) * torch.randn(3, H, W, generator=g, dtype=f32)
    sb = float(gc.get("rgb_blur", 0.0))
    blur = None
    if sb > 0:
        k = torch.exp(-torch.tensor([1.0, 0.0, 1.0], dtype=f32) / (2 * sb * sb))
        blur = k / k.sum()
    border = tuple(int(v) for v in gc["kinect"].get("border_px", [0, 0])) if registered else (0, 0)
    light = (cfr[:3, :3] @ room.light).to(f32)
    return _Plan(
        subject=subject, rig=rig, g=g, person=person, room=room, cfr=cfr, cfd=cfd, registered=registered,
        c_room=c_room, r_room=r_room, root=root, head_room=ori[:, 0], joints_3d=_transform(cfd, joints), orientations=cfd[:3, :3] @ ori,
        person_distance=float(_transform(cfr, joints[:1])[0, 2, 2]), room_rgb=room_rgb.reshape(3, H * W),
        room_d_rgb=room_d_rgb.reshape(H * W), room_d_dep=room_d_dep.reshape(-1), noise_bank=noise_bank,
        blur=blur, border=border, light=light / light.norm(), kinect=_kinect_kwargs(config),
    )


def _render_chunk(plan: _Plan, s: int, e: int) -> dict[str, torch.Tensor]:
    """Frames ``s .. e-1`` of a planned video: rgb, depth, true_depth, mask, mask_rgb."""
    f32 = torch.float32
    rig, subject, g = plan.rig, plan.subject, plan.g
    H, W = rig.rgb.height, rig.rgb.width
    Hd, Wd = rig.depth.height, rig.depth.width
    n = e - s
    amb = float(plan.room.ambient)
    head_idx = int((subject.spec.part_id == ps.PART_NAMES.index("head")).nonzero()[0, 0])
    rgb = plan.room_rgb.expand(n, 3, H * W).clone()
    d_true = plan.room_d_dep.expand(n, Hd * Wd).clone()
    m = torch.zeros(n, Hd * Wd, dtype=torch.bool)
    m_rgb = torch.zeros(n, H * W, dtype=torch.bool)
    if plan.person:
        cc = _transform(plan.cfr, plan.c_room[s:e]).to(f32)
        rr = plan.r_room[s:e].to(f32)
        hits = ps.render_hits(cc, rr, subject.spec.part_id, rig.rgb, H, W)
        root_cam = (plan.cfr.unsqueeze(0) @ plan.root[s:e]).to(f32)
        head_rot = (plan.cfr[:3, :3] @ plan.head_room[s:e]).to(f32)
        alb = _person_albedo(subject, hits, root_cam, cc[:, head_idx], rr[:, head_idx], head_rot)
        lam = (hits.normal @ plan.light).clamp_min(0)
        shaded = alb * (amb + (1 - amb) * lam).unsqueeze(-1)
        bg = plan.room_d_rgb[hits.pixel]
        front = (bg == 0) | (hits.depth < bg)
        rgb[hits.batch[front], :, hits.pixel[front]] = shaded[front]
        m_rgb[hits.batch[front], hits.pixel[front]] = True
        if plan.registered:
            hd = hits
        else:
            hd = ps.render_hits(_transform(plan.cfd, plan.c_room[s:e]).to(f32), rr, None, rig.depth, Hd, Wd)
        bgd = plan.room_d_dep[hd.pixel]
        fd = (bgd == 0) | (hd.depth < bgd)
        d_true[hd.batch[fd], hd.pixel[fd]] = hd.depth[fd]
        m[hd.batch[fd], hd.pixel[fd]] = True
    d_true = d_true.view(n, 1, Hd, Wd)
    rgb = rgb.view(n, 3, H, W)
    if plan.blur is not None:  # the colour camera's softness (separable 3-tap Gaussian)
        k = plan.blur
        rgb = torch.nn.functional.pad(rgb, (1, 1, 1, 1), mode="replicate")
        rgb = torch.nn.functional.conv2d(rgb, k.view(1, 1, 1, 3).expand(3, 1, 1, 3), groups=3)
        rgb = torch.nn.functional.conv2d(rgb, k.view(1, 1, 3, 1).expand(3, 1, 3, 1), groups=3)
    # sensor noise: a bank of Gaussian noise drawn once per video, cyclically shifted by a
    # random offset per frame (cheaper than fresh draws, still different in every frame)
    rgb_out = torch.empty(n, 3, H, W, dtype=torch.uint8)
    for i in range(n):
        dy, dx = (int(v) for v in torch.randint(0, 1 << 16, (2,), generator=g))
        noise = torch.roll(plan.noise_bank, (dy % H, dx % W), (1, 2))
        rgb_out[i] = (rgb[i] * 255.0 + noise).round_().clamp_(0, 255).to(torch.uint8)
    kin = plan.kinect
    depth = _kinect_depth(d_true, float(rig.depth.fx), g, kin["focal_px"], kin["baseline_mm"],
                          kin["disparity_step_px"], kin["disparity_noise_px"], kin["min_mm"], kin["max_mm"],
                          kin["shadow"], kin["edge_jump_mm"], kin["edge_drop"], kin["random_drop"])
    top, right = plan.border
    if top > 0:  # the zero bands a registered Kinect leaves at the top and right
        depth[:, :, :top] = 0
    if right > 0:
        depth[:, :, :, Wd - right:] = 0
    return {"rgb": rgb_out, "depth": depth, "true_depth": d_true, "mask": m.view(n, 1, Hd, Wd),
            "mask_rgb": m_rgb.view(n, 1, H, W)}


def _torso_spheres(subject: SyntheticSubject) -> torch.Tensor:
    """Indices of the torso's spheres (what a close, truncated person keeps in view)."""
    return (subject.spec.part_id == ps.PART_NAMES.index("torso")).nonzero().squeeze(1)


def _with_seat(room: Room, subject: SyntheticSubject, c_room: torch.Tensor, r_room: torch.Tensor,
               g: torch.Generator, config: Mapping) -> Room:
    """A chair under a seated person (an activity with ``seat: true``): a seat block whose top
    touches the lowest point of the thighs over the video, and a backrest behind the hips."""
    from dataclasses import replace

    thighs = [ps.PART_NAMES.index(n) for n in ("left_thigh", "right_thigh")]
    sel = torch.isin(subject.spec.part_id, torch.tensor(thighs))
    c, r = c_room[:, sel], r_room[:, sel]
    top = float((c[..., 1] + r).amax())  # y down: the thighs' lowest point
    x0, x1 = float((c[..., 0] - r).amin()) - 60.0, float((c[..., 0] + r).amax()) + 60.0
    z0, z1 = float((c[..., 2] - r).amin()) + 40.0, float((c[..., 2] + r).amax()) + 80.0
    back = _u(g, 380, 520)
    seat = [[x0, top, z0], [x1, 0.0, z1]]
    rest = [[x0, top - back, z1], [x1, top, z1 + 50.0]]
    colour = _pick(g, config["generator"]["scene"]["wood"])
    boxes = torch.cat([room.boxes, torch.tensor([seat, rest], dtype=torch.float64)])
    cols = torch.cat([room.box_colours, torch.tensor([colour, colour], dtype=torch.float64)])
    return replace(room, boxes=boxes, box_colours=cols)


def _refit_room(room: Room, pz: float, config: Mapping) -> Room:
    """Keep the back wall (and what stands against it) behind a person that was pushed back.
    Occluders need no change: the person only ever moves away from the camera."""
    from dataclasses import replace

    sc = config["generator"]["scene"]
    lo = float(sc["back_wall_gap"][0])
    back = max(room.back_wall, pz + lo)
    boxes = room.boxes.clone()
    for b in range(boxes.shape[0]):
        if float(boxes[b, 1, 2]) >= room.back_wall - 1e-6:  # against the back wall: follow it
            d = float(boxes[b, 1, 2] - boxes[b, 0, 2])
            boxes[b, 1, 2] = back
            boxes[b, 0, 2] = back - d
    return replace(room, back_wall=back, boxes=boxes)


# --- datasets ------------------------------------------------------------------------------------


def empty_rooms(count: int, seed: int = 0, config: Mapping | str | os.PathLike | None = None,
                unregistered: bool = False) -> list[dict[str, torch.Tensor]]:
    """``count`` person-free frames, each its own room (negatives for a training set that has
    none, as real CAD-60), in memory: the frames ``generate_dataset`` writes to ``negatives/``.

    Args:
        count: number of rooms (>= 0).
        seed: the rooms' seed; config: as :func:`generate_dataset`.
        unregistered: render with the offset depth camera (:func:`make_rig`).

    Returns:
        ``[{"rgb": (3, H, W) uint8, "depth": (1, H, W) float32 mm (0: no reading)}, ...]``.
    """
    count = _check_count(count, "count", 0)
    cfg = _config(config)
    rig = make_rig(unregistered, cfg)
    act = next(iter(cfg["generator"]["activities"]))
    out = []
    with _threads(1):
        for r in range(count):
            vid = generate_video(make_subject(1, seed, cfg), act, 1, _gen(seed, "negatives", r), rig, cfg, person=False)
            out.append({"rgb": vid.rgb[0], "depth": vid.depth[0].float()})
    return out


def _video_id(subject: int, seed: int, video: int) -> str:
    return f"{subject:02d}{seed % 10000:04d}{video:04d}"


def _check_count(v: object, name: str, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {v!r}")
    return int(v)


def _params(subjects, videos, frames, seed, empty_frames, unregistered, config) -> dict:
    cfg_text = json.dumps(config, sort_keys=True, default=str)
    return {
        "subjects": subjects, "videos": videos, "frames": frames, "seed": seed, "empty_frames": empty_frames,
        "unregistered": bool(unregistered), "version": _VERSION,
        "config_sha256": hashlib.sha256(cfg_text.encode()).hexdigest(),
    }


def generate_dataset(
    out: str | os.PathLike,
    subjects: int = 4,
    videos: int = 2,
    frames: int = 25,
    seed: int = 0,
    empty_frames: int = 0,
    unregistered: bool = False,
    config: Mapping | None = None,
    progress: bool = False,
) -> Path:
    """Write a synthetic dataset in CAD-60 layout into ``out`` (module docstring).

    Deterministic: the same arguments and configs give the same bytes. Subject K's body and
    clothes depend only on ``(seed, K)``, video v's motion and room on ``(seed, K, v)``.

    Args:
        out: output folder (created; existing files with the same names are replaced).
        subjects: number of subjects (``data1`` .. ``dataS``); videos: per subject;
        frames: per video; seed: the dataset seed; empty_frames: negatives (no person).
        unregistered: write an offset depth camera (:func:`make_rig`).
        config: :func:`load_generator_config` output, a YAML path or the name of a file
            under ``configs/data`` (default: ``configs/data/synthetic.yaml``).
        progress: log one line per video (INFO, this module's logger).

    Returns:
        ``Path(out)``.
    """
    subjects = _check_count(subjects, "subjects", 1)
    videos = _check_count(videos, "videos", 1)
    frames = _check_count(frames, "frames", 1)
    empty_frames = _check_count(empty_frames, "empty_frames", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected a non-negative int, got {seed!r}")
    cfg = _config(config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _threads(1):
        _generate(out, subjects, videos, frames, seed, empty_frames, unregistered, cfg, progress)
    return out


def _generate(out, subjects, videos, frames, seed, empty_frames, unregistered, cfg, progress) -> None:
    from .cad60 import CAD60Writer

    rig = make_rig(unregistered, cfg)
    activities = list(cfg["generator"]["activities"])
    writer = CAD60Writer(out, rig=rig)
    for k in range(1, subjects + 1):
        subj = make_subject(k, seed, cfg)
        order = torch.randperm(len(activities), generator=_gen(seed, "activities", k)).tolist()
        for v in range(videos):
            act = activities[order[v % len(order)]]
            t0 = time.perf_counter()
            plan = _plan_video(subj, act, frames, _gen(seed, "video", k, v), rig, cfg, True)
            vid_id = _video_id(k, seed, v + 1)
            for s in range(0, frames, _CHUNK):
                part = _render_chunk(plan, s, min(frames, s + _CHUNK))
                for i in range(part["rgb"].shape[0]):
                    n = s + i
                    writer.add_frame(
                        k, vid_id, act, n + 1,
                        part["rgb"][i].permute(1, 2, 0).numpy(),
                        part["depth"][i, 0].numpy().astype(np.uint16),
                        plan.joints_3d[n].numpy(),
                        plan.orientations[n].numpy(),
                        np.ones(15),
                        mask=part["mask"][i, 0].numpy(),
                    )
            if progress:
                logger.info("data%d/%s %r: %d frames in %.2f s", k, vid_id, act, frames, time.perf_counter() - t0)
    writer.close()
    if empty_frames:
        neg = out / "negatives"
        for n, room in enumerate(empty_rooms(empty_frames, seed, cfg, unregistered), 1):
            atomic_write_png(neg / f"RGB_{n}.png", cv2.cvtColor(room["rgb"].permute(1, 2, 0).numpy(), cv2.COLOR_RGB2BGR))
            atomic_write_png(neg / f"Depth_{n}.png", room["depth"][0].numpy().astype(np.uint16))


_GENERATOR = "dpm4d_torch.data.synthetic"


def _listing(root: Path) -> dict[str, int]:
    """Every file under ``root`` but the manifest: relative POSIX path -> size in bytes."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() or p.is_symlink() or not p.is_dir():
            rel = p.relative_to(root).as_posix()
            if rel != MANIFEST:
                out[rel] = p.lstat().st_size
    return out


# what the generator writes (manifests written before the file list was recorded)
_LAYOUT = re.compile(r"camera\.json|negatives/(RGB|Depth)_\d+\.png|data\d+/(activityLabel\.txt|\d+\.txt"
                     r"|\d+/(RGB|Depth|Mask)_\d+\.png)")


def _foreign(root: Path, manifest: dict) -> list[str]:
    """The files (and empty folders) under ``root`` that the generator did not write: not in
    the manifest's file list, or of another size; without a list, not in its layout."""
    listed = manifest.get("files")
    have = _listing(root)
    if isinstance(listed, dict):
        extra = [k for k, n in have.items() if listed.get(k) != n]
    else:
        extra = [k for k in have if not _LAYOUT.fullmatch(k)]
    parents = {q.as_posix() for k in have for q in Path(k).parents}
    extra += [p.relative_to(root).as_posix() + "/" for p in sorted(root.rglob("*"))
              if p.is_dir() and not p.is_symlink() and p.relative_to(root).as_posix() not in parents]
    return extra


def _differences(have: Any, want: dict) -> str:
    if not isinstance(have, dict):
        return "its manifest has no parameters"
    keys = sorted(set(have) | set(want))
    return ", ".join(f"{k} {have.get(k)!r} -> {want.get(k)!r}" if k != "config_sha256" else "the generator config"
                     for k in keys if have.get(k) != want.get(k))


def _read_manifest(man: Path) -> dict | None:
    try:
        data = json.loads(man.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


def check_dataset_root(root: str | os.PathLike, params: dict) -> bool:
    """Whether ``root`` already holds the dataset of ``params`` (:func:`_params`).

    Returns ``False`` when :func:`ensure_dataset` may (re)generate it: ``root`` absent or
    an empty folder, or a dataset this generator wrote (its manifest says so) with other
    parameters and nothing in the folder but what the generator wrote.

    Raises:
        ConfigError: ``root`` is a file, a folder of someone else's (no manifest of this
            generator), or a generated dataset with other files in it; the message names the
            folder, what differs and the files in the way. Nothing is deleted.
    """
    from .._validation import ConfigError

    root = Path(root)
    if not root.exists():
        if root.is_symlink():
            raise ConfigError(f"data.root: {root} is a broken symbolic link")
        return False
    if not root.is_dir():
        raise ConfigError(f"data.root: {root} is not a folder")
    man = root / MANIFEST
    if not man.is_file():
        if any(root.iterdir()):
            raise ConfigError(f"data.root: {root} exists and is not a synthetic dataset (no {MANIFEST}); refusing to "
                              "replace it (choose an empty or new folder for the generated data, or data=cad60 for your own)")
        return False
    manifest = _read_manifest(man)
    if manifest is None or manifest.get("generator") != _GENERATOR:
        raise ConfigError(f"data.root: {root}/{MANIFEST} is not a manifest of {_GENERATOR}; refusing to replace the folder")
    if manifest.get("params") == params:
        return True
    extra = _foreign(root, manifest)
    if extra:
        shown = ", ".join(extra[:5]) + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
        raise ConfigError(
            f"data.root: {root} holds a synthetic dataset of other parameters ({_differences(manifest.get('params'), params)}) "
            f"and files the generator did not write ({shown}); refusing to replace it: move those files away, or "
            "choose another data.root")
    return False


def ensure_dataset(
    root: str | os.PathLike,
    subjects: int = 4,
    videos: int = 2,
    frames: int = 25,
    seed: int = 0,
    empty_frames: int = 0,
    unregistered: bool = False,
    config: Mapping | None = None,
    progress: bool = False,
) -> Path:
    """Generate the dataset at ``root`` unless a complete one with the same parameters is there.

    The parameters (and a hash of the generator, polisphere and body configs) and the list
    of the files written (with their sizes) are stored in ``root/synthetic.json``, written
    last; a root whose manifest matches is returned as is. A generated dataset of other
    parameters is replaced only when nothing but the generator's files is in it
    (:func:`check_dataset_root`; anything else is refused, nothing of the user's is ever
    deleted). The dataset is generated into a temporary sibling folder and renamed into place
    (an old ``root`` is moved aside first and then deleted), so a crash never leaves a
    half-written dataset that looks complete.

    Args: as :func:`generate_dataset`.

    Returns:
        ``Path(root)``.

    Raises:
        ConfigError: as :func:`check_dataset_root`.
    """
    root = Path(root)
    cfg = _config(config)
    params = _params(subjects, videos, frames, seed, empty_frames, unregistered, cfg)
    if check_dataset_root(root, params):
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(f".{root.name}.tmp-", root.parent)
    try:
        generate_dataset(tmp, subjects, videos, frames, seed, empty_frames, unregistered, cfg, progress)
        atomic_write_json(tmp / MANIFEST, {"generator": _GENERATOR, "params": params, "files": _listing(tmp)},
                          sort_keys=True)
        old = None
        if root.exists():
            # checked again just before the move: nothing written into it meanwhile is lost
            if check_dataset_root(root, params):
                shutil.rmtree(tmp, ignore_errors=True)
                return root
            old = Path(tempfile.mkdtemp(prefix=f".{root.name}.old-", dir=root.parent))
            os.replace(root, old / root.name)
        os.replace(tmp, root)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root


def main(argv: list[str] | None = None) -> int:
    """``python -m dpm4d_torch.data.synthetic OUT --subjects S --videos V --frames N --seed K [--empty E] [--unregistered]``."""
    p = argparse.ArgumentParser(
        prog="python -m dpm4d_torch.data.synthetic",
        description="Generate synthetic Kinect-like RGB-D people (polisphere bodies posed by the DH body model, "
                    "in furnished rooms, with Kinect v1 depth noise) in CAD-60 layout, with joint labels and masks "
                    "(also dpm4d-synth). A folder already holding the same data set is left as it is.")
    p.add_argument("out", help="output folder (CAD-60 layout)")
    p.add_argument("--subjects", type=int, default=4, help="subjects data1..dataS (default 4)")
    p.add_argument("--videos", type=int, default=2, help="videos per subject (default 2)")
    p.add_argument("--frames", type=int, default=25, help="frames per video (default 25)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed, the same data set")
    p.add_argument("--empty", type=int, default=0, help="empty scenes written to OUT/negatives")
    p.add_argument("--unregistered", action="store_true", help="offset depth camera (rig in camera.json)")
    p.add_argument("--config", default=None, help="YAML with generator/polisphere blocks (default configs/data/synthetic.yaml)")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    if not a.quiet:  # the per-video progress lines of the library's logger, as plain lines
        logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    cfg = load_generator_config(a.config)
    t0 = time.perf_counter()
    ensure_dataset(a.out, a.subjects, a.videos, a.frames, a.seed, a.empty, a.unregistered, cfg, progress=not a.quiet)
    if not a.quiet:
        n = a.subjects * a.videos * a.frames + a.empty
        print(f"{a.out}: {n} frames in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
