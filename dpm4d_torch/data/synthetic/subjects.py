"""Synthetic subjects (body proportions, polisphere, clothes) and the Kinect rig that films them."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Mapping

import torch

from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera, cad60_perspective
from dpm4d_torch.kinematics import polisphere as ps
from dpm4d_torch.kinematics.body import BodyModel
from dpm4d_torch.data.synthetic.config import _bern, _gen, _pick, _rng, _u, load_generator_config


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
