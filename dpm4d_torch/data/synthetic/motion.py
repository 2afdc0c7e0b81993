"""The activities' motion: joint-angle trajectories and the body placed in the room."""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import torch

from dpm4d_torch.kinematics import polisphere as ps
from dpm4d_torch.kinematics.body import LIMBS, BodyModel
from dpm4d_torch.data.synthetic.config import _u
from dpm4d_torch.data.synthetic.subjects import SyntheticSubject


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
