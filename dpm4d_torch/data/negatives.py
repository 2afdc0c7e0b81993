"""Images with no person in them (training negatives): the synthetic generator's empty
frames (:class:`NegativeFrames`) and a folder of real person-free photos
(:class:`NegativePhotos`).

Layout of the generator's (``dpm4d_torch.data.synthetic``)::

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

# the labelled sets' photo reader: one decoding rule for every photo
from dpm4d_torch.data.photos import read_photo

__all__ = ["NegativeFrames", "NegativePhotos", "PHOTO_SUFFIXES"]

_NAME = re.compile(r"^(RGB|Depth)_(\d+)\.png$")

#: the file name endings :class:`NegativePhotos` reads (lower case)
PHOTO_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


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
        >>> import tempfile
        >>> from dpm4d_torch.data.synthetic import generate_dataset
        >>> root = generate_dataset(tempfile.mkdtemp(), subjects=1, videos=1, frames=1, seed=0, empty_frames=1)
        >>> NegativeFrames(root)[0]["depth"].shape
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


class NegativePhotos(Dataset):
    """Real person-free photos in a folder (the role of the reference's 1,218 INRIA
    negatives), as RGB-only training negatives.

    Every file of ``folder`` whose name ends in one of :data:`PHOTO_SUFFIXES` (any case) is
    read, in sorted name order; sub-folders are not entered. Photos larger than
    ``max_side`` on their longer side are shrunk to it by area averaging (OpenCV's
    ``INTER_AREA``, deterministic), so that a folder of multi-megapixel photos costs what a
    folder of frames costs; smaller ones keep their size.

    Args:
        folder: the folder of photos.
        max_side: the longest side kept, pixels (>= 16).

    Items (dicts): ``rgb`` (3, H, W) uint8 RGB (grey photos repeated); ``depth``
    (1, H, W) float32 zeros (no reading: photos have no depth, so only RGB models take
    them); ``name`` the file name.

    Raises:
        ValueError: the folder is missing or holds no photo, ``max_side`` is not an integer
            >= 16, or (on reading) a file cannot be decoded; the message names the file.

    Example:
        >>> import tempfile, cv2, numpy as np
        >>> d = tempfile.mkdtemp()
        >>> _ = cv2.imwrite(f"{d}/wall.png", np.full((60, 400, 3), 128, np.uint8))
        >>> NegativePhotos(d, max_side=200)[0]["rgb"].shape
        torch.Size([3, 30, 200])
    """

    def __init__(self, folder: str | os.PathLike, max_side: int = 320) -> None:
        folder = Path(folder)
        if not folder.is_dir():
            raise ValueError(f"negative photos: no folder {folder}")
        if isinstance(max_side, bool) or not isinstance(max_side, int) or max_side < 16:
            raise ValueError(f"negative photos: max_side: expected an integer >= 16, got {max_side!r}")
        self.files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in PHOTO_SUFFIXES)
        if not self.files:
            raise ValueError(f"negative photos: no {'/'.join(PHOTO_SUFFIXES)} file in {folder}")
        self.folder = folder
        self.max_side = max_side

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} negative photos")
        p = self.files[i]
        rgb = read_photo(p, "negative photos")
        h, w = rgb.shape[:2]
        if max(h, w) > self.max_side:
            f = self.max_side / max(h, w)
            size = (max(1, round(w * f)), max(1, round(h * f)))
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        rgb = np.ascontiguousarray(rgb.transpose(2, 0, 1))
        return {"rgb": torch.from_numpy(rgb), "depth": torch.zeros((1,) + rgb.shape[1:], dtype=torch.float32), "name": p.name}
