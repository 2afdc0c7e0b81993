"""CAD-60's images: PNG headers checked before decoding, RGB and depth read at the expected size."""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np


_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


def _png_header(path: Path) -> tuple[int, int, int, int]:
    """``(width, height, bit_depth, colour_type)`` from the IHDR chunk, without decoding."""
    try:
        with open(path, "rb") as f:
            head = f.read(33)
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    if len(head) < 33 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    w, h, bit, ctype = struct.unpack(">IIBB", head[16:26])
    return w, h, bit, ctype


def _check_png(path: Path, kind: str, width: int, height: int) -> int:
    """Check a frame PNG's header; returns its bit depth. ``kind`` in {'rgb', 'depth', 'mask'}."""
    if not path.is_file():
        raise ValueError(f"{path}: missing {kind} image")
    w, h, bit, ctype = _png_header(path)
    if (w, h) != (width, height):
        raise ValueError(f"{path}: {kind} image is {w}x{h}, expected {width}x{height}")
    if kind == "rgb" and (ctype != 2 or bit != 8):
        raise ValueError(f"{path}: rgb image must be 3-channel 8-bit, got {_PNG_CHANNELS.get(ctype, '?')} "
                         f"channel(s) at {bit} bits (PNG colour type {ctype})")
    if kind == "depth" and (ctype != 0 or bit not in (8, 16)):
        raise ValueError(f"{path}: depth image must be 1-channel 8- or 16-bit, got "
                         f"{_PNG_CHANNELS.get(ctype, '?')} channel(s) at {bit} bits (PNG colour type {ctype})")
    if kind == "mask" and (ctype != 0 or bit != 8):
        raise ValueError(f"{path}: mask image must be 1-channel 8-bit, got colour type {ctype} at {bit} bits")
    return bit


def _read_png(path: Path, kind: str, width: int, height: int) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot decode {kind} image")
    want = (height, width, 3) if kind == "rgb" else (height, width)
    if img.shape != want:
        raise ValueError(f"{path}: {kind} image has shape {img.shape}, expected {want}")
    if kind == "rgb":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img
