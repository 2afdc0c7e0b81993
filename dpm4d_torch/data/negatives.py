"""Frames with no person in them (training negatives), as written by the synthetic generator.

Layout (``dpm4d_torch.data.synthetic``)::

    ROOT/negatives/RGB_<n>.png      3-channel 8-bit colour
    ROOT/negatives/Depth_<n>.png    1-channel 16-bit depth, millimetres (0 = no reading)

``n`` = 1, 2, ...; every RGB file must have its depth file and vice versa.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

__all__ = ["NegativeFrames"]

_NAME = re.compile(r"^(RGB|Depth)_(\d+)\.png$")


class NegativeFrames(Dataset):
    """The empty scenes of a synthetic root, as a torch Dataset.

    Args:
        root: the dataset root holding ``negatives/`` (or the ``negatives`` folder itself).
        transform: optional callable applied to each item dict.

    Items (dicts): ``rgb`` (3, H, W) uint8 RGB; ``depth`` (1, H, W) float32 mm (0 = no
    reading); ``index`` int (the ``n`` of the file names). Frames are in increasing ``n``.

    Raises:
        ValueError: the folder is missing, an RGB file lacks its depth file (or the reverse),
            or (on reading) a PNG cannot be decoded or has the wrong channels / bit depth;
            the message names the file.

    Example:
        >>> neg = NegativeFrames("data/synthetic")
        >>> neg[0]["depth"].shape
        torch.Size([1, 240, 320])
    """

    def __init__(self, root: str | os.PathLike, transform: Callable[[dict], Any] | None = None) -> None:
        root = Path(root)
        folder = root if root.name == "negatives" and not (root / "negatives").is_dir() else root / "negatives"
        if not folder.is_dir():
            raise ValueError(f"root: no negatives folder {folder}")
        if transform is not None and not callable(transform):
            raise ValueError("transform: expected a callable")
        found: dict[str, set[int]] = {"RGB": set(), "Depth": set()}
        for p in folder.iterdir():
            m = _NAME.match(p.name)
            if m:
                found[m.group(1)].add(int(m.group(2)))
        for a, b in (("RGB", "Depth"), ("Depth", "RGB")):
            lone = sorted(found[a] - found[b])
            if lone:
                raise ValueError(f"{folder / f'{a}_{lone[0]}.png'}: no matching {b}_{lone[0]}.png")
        self.folder = folder
        self.indices = sorted(found["RGB"])
        self.transform = transform

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> Any:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} negative frames")
        n = self.indices[i]
        rp, dp = self.folder / f"RGB_{n}.png", self.folder / f"Depth_{n}.png"
        bgr = cv2.imread(str(rp), cv2.IMREAD_UNCHANGED)
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError(f"{rp}: expected a 3-channel 8-bit PNG")
        depth = cv2.imread(str(dp), cv2.IMREAD_UNCHANGED)
        if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
            raise ValueError(f"{dp}: expected a 1-channel 16-bit PNG (mm)")
        if depth.shape != bgr.shape[:2]:
            raise ValueError(f"{dp}: size {depth.shape[::-1]} differs from {rp.name}'s {bgr.shape[1::-1]}")
        rgb = np.ascontiguousarray(bgr[:, :, ::-1].transpose(2, 0, 1))
        item = {
            "rgb": torch.from_numpy(rgb),
            "depth": torch.from_numpy(depth.astype(np.float32))[None],
            "index": n,
        }
        return self.transform(item) if self.transform is not None else item
