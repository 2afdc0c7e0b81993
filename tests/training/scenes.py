"""A tiny CAD-60-layout folder of stick-figure people (160 x 120) for fast training tests.

Not a dataset generator: a few frames drawn with OpenCV (thick limbs on a textured wall,
the person 2 m away in front of a 3.5 m wall), written with ``data.cad60.CAD60Writer`` so
that the real reader, skeleton mapping and training pipeline run on them in seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import torch

from dpm4d_torch.data.cad60 import CAD60Writer
from dpm4d_torch.geometry.camera import CameraRig, cad60_perspective

W, H = 160, 120
Z_PERSON, Z_WALL = 2000.0, 3500.0
LIMBS = [(0, 1), (1, 2), (1, 3), (3, 4), (4, 11), (1, 5), (5, 6), (6, 12), (2, 7), (7, 8), (8, 13), (2, 9), (9, 10), (10, 14)]


def pose(rng: np.random.Generator, cx: float) -> np.ndarray:
    """15 CAD-60 joints (pixels) of a standing figure centred at x = cx, arms at random angles."""
    top = 18 + rng.uniform(-3, 3)
    j = np.zeros((15, 2))
    j[0] = [cx, top]                 # head
    j[1] = [cx, top + 12]            # neck
    j[2] = [cx, top + 32]            # torso
    j[3] = [cx - 10, top + 14]       # left shoulder (image left)
    j[5] = [cx + 10, top + 14]
    for sh, el, hand, sgn in ((3, 4, 11, -1), (5, 6, 12, 1)):
        a = math.radians(rng.uniform(20, 160))
        b = a + math.radians(rng.uniform(-40, 40))
        j[el] = j[sh] + 13 * np.array([sgn * math.sin(a), math.cos(a)])
        j[hand] = j[el] + 12 * np.array([sgn * math.sin(b), math.cos(b)])
    j[7] = [cx - 6, top + 44]
    j[9] = [cx + 6, top + 44]
    for hip, knee, foot, sgn in ((7, 8, 13, -1), (9, 10, 14, 1)):
        a = math.radians(rng.uniform(0, 20))
        j[knee] = j[hip] + 17 * np.array([sgn * math.sin(a), math.cos(a)])
        j[foot] = j[knee] + 17 * np.array([sgn * math.sin(a / 2), math.cos(a / 2)])
    return j


def render(joints: np.ndarray, rng: np.random.Generator, person: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """RGB (H, W, 3) uint8 and depth (H, W) uint16 mm of one frame."""
    noise = rng.normal(0, 1, (H // 4, W // 4, 3))
    wall = cv2.resize(noise, (W, H), interpolation=cv2.INTER_CUBIC)
    rgb = np.clip(150 + 25 * wall, 0, 255).astype(np.uint8)
    depth = np.full((H, W), Z_WALL, dtype=np.float64)
    if person:
        p = [tuple(int(round(v)) for v in q) for q in joints]
        for a, b in LIMBS:
            cv2.line(rgb, p[a], p[b], (40, 60, 160), 4)
            cv2.line(depth, p[a], p[b], Z_PERSON, 5)
        cv2.circle(rgb, p[0], 6, (200, 160, 120), -1)
        cv2.circle(depth, p[0], 7, Z_PERSON, -1)
    return rgb, depth.astype(np.uint16)


def write_scenes(root: str | Path, frames_per_subject: int = 6, subjects: int = 2, seed: int = 0,
                 empty: int = 0) -> list[np.ndarray]:
    """Write the folder (and ``empty`` person-free frames in ``root/negatives``, the layout
    ``data.negatives.NegativeFrames`` reads); returns the 2-D joints of every frame."""
    rng = np.random.default_rng(seed)
    cam = cad60_perspective().resized(W, H)
    rig = CameraRig(cam, cam)
    out = []
    with CAD60Writer(root, rig) as w:
        for s in range(1, subjects + 1):
            for f in range(1, frames_per_subject + 1):
                j2 = pose(rng, rng.uniform(40, 120))
                rgb, depth = render(j2, rng)
                z = torch.full((15,), Z_PERSON, dtype=torch.float64)
                j3 = cam.backproject(torch.from_numpy(j2), z)
                w.add_frame(s, f"{s:02d}00000001", "random", f, rgb, depth, j3.numpy())
                out.append(j2)
    if empty:
        neg = Path(root) / "negatives"
        neg.mkdir(parents=True, exist_ok=True)
        for n in range(1, empty + 1):
            rgb, depth = render(np.zeros((15, 2)), rng, person=False)
            cv2.imwrite(str(neg / f"RGB_{n}.png"), rgb[:, :, ::-1])
            cv2.imwrite(str(neg / f"Depth_{n}.png"), depth)
    return out
