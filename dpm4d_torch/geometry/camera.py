"""Camera models: pinhole intrinsics, CAD-60's affine formula, and a two-camera RGB-D rig.

Frames and units (the project's convention, ARCHITECTURE.md): 3-D points are millimetres
in the camera frame with **x right, y down, z forward**; pixels are 0-based ``(u, v)`` =
(column, row), the centre of pixel ``(i, j)`` (row i, column j) being ``(u, v) = (j, i)``.
CAD-60's skeleton files store y *up*; the CAD-60 reader negates y at the file boundary, so
every camera here (the CAD-60 presets included) takes points in the y-down frame.

The pinhole model is the projection used for registration (paper §2.3.2, the conversion of
a depth pixel to camera coordinates and back, Figure 2 (c)):

    u = fx * x / z + cx,    v = fy * y / z + cy                       (pinhole)
    x = (u - cx) * z / fx,  y = (v - cy) * z / fy                      (back-projection)

A rig (``CameraRig``) holds the RGB camera, the depth camera and ``rgb_from_depth``, the
4x4 rigid transform mapping depth-camera points to RGB-camera points
(``dpm4d_torch.geometry.rigid`` convention). ``save_rig``/``load_rig`` write/read it as
JSON (``camera.json`` in a CAD-60-format root).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Union

import torch

from .._validation import broadcast_shape, check_last_dim, check_tensor
from ..io import atomic_write_json

__all__ = [
    "PinholeCamera",
    "AffineProjection",
    "Camera",
    "CameraRig",
    "cad60_perspective",
    "cad60_affine",
    "cad60_rig",
    "camera_from_dict",
    "save_rig",
    "load_rig",
]


def _check_number(value: object, name: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(f"{name}: expected a {'positive ' if positive else ''}finite number, got {value!r}")
    return v


def _check_size(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive int (pixels), got {value!r}")
    return int(value)


def _check_depth_like(depth: torch.Tensor, pixels: torch.Tensor) -> None:
    check_tensor(depth, "depth", floating=True, nonempty=False)
    if depth.dtype != pixels.dtype:
        raise ValueError(f"depth: dtype {depth.dtype} differs from pixels' {pixels.dtype}")
    broadcast_shape(depth.shape, pixels.shape[:-1], "depth", "pixels' leading dims")


def _contains(pixels: torch.Tensor, width: int, height: int) -> torch.Tensor:
    u, v = pixels[..., 0], pixels[..., 1]
    return (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` of a ``width x height`` image.

    Args:
        fx, fy: focal lengths in pixels (> 0).
        cx, cy: principal point, 0-based pixels.
        width, height: image size in pixels.

    Points are mm in this camera's frame, x right, y down, z forward; no lens distortion.

    Example:
        >>> cam = PinholeCamera(285.17, 285.12, 160.0, 120.0, 320, 240)
        >>> cam.project(torch.tensor([[0.0, 0.0, 2000.0]]))
        tensor([[160., 120.]])
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    model = "pinhole"

    def __post_init__(self) -> None:
        for n in ("fx", "fy"):
            object.__setattr__(self, n, _check_number(getattr(self, n), n, positive=True))
        for n in ("cx", "cy"):
            object.__setattr__(self, n, _check_number(getattr(self, n), n))
        for n in ("width", "height"):
            object.__setattr__(self, n, _check_size(getattr(self, n), n))

    def matrix(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """The intrinsic matrix ``K`` as a ``(3, 3)`` tensor."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=dtype, device=device
        )

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Project 3-D points to pixels (pinhole equation above).

        Args:
            points: ``(..., 3)`` floating, mm, this camera's frame (y down).

        Returns:
            ``(..., 2)`` pixels ``(u, v)``, same dtype; NaN where ``z <= 0`` (behind the camera).
        """
        check_last_dim(points, "points", 3)
        return _pinhole_project(points, self.fx, self.fy, self.cx, self.cy)

    def backproject(self, pixels: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Lift pixels with their depth ``z`` (mm along the optical axis) to 3-D points.

        Args:
            pixels: ``(..., 2)`` floating ``(u, v)`` 0-based pixels.
            depth: ``(...)`` mm (broadcast against ``pixels``' leading dims), same dtype.

        Returns:
            ``(..., 3)`` points mm in this camera's frame; ``project`` inverts it for ``z > 0``.
        """
        check_last_dim(pixels, "pixels", 2)
        _check_depth_like(depth, pixels)
        return _pinhole_backproject(pixels, depth, self.fx, self.fy, self.cx, self.cy)

    def contains(self, pixels: torch.Tensor) -> torch.Tensor:
        """``(...)`` bool: the pixel rounds to one inside the image (``-0.5 <= u < W - 0.5``, same for v)."""
        check_tensor(pixels, "pixels", floating=True, nonempty=False)
        return _contains(pixels, self.width, self.height)

    def pixel_grid(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """``(H, W, 2)`` pixel centres ``(u, v)`` of the image: ``grid[i, j] = (j, i)``."""
        return _pixel_grid(self.height, self.width, dtype, device)

    def resized(self, width: int, height: int) -> "PinholeCamera":
        """The same camera for an image resampled to ``width x height`` (pixel-centre aligned)."""
        width, height = _check_size(width, "width"), _check_size(height, "height")
        sx, sy = width / self.width, height / self.height
        return PinholeCamera(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5, width, height
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form ``{"model": "pinhole", fx, fy, cx, cy, width, height}``."""
        return {"model": "pinhole", "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}


@dataclass(frozen=True)
class AffineProjection:
    """An affine projection ``[u, v]^T = M @ [x, y, z, 1]^T`` (no division by z).

    This is CAD-60's README formula (FORMAT.md model A) in general form.

    Args:
        matrix: 2 rows of 4 numbers ``[[ux, uy, uz, u0], [vx, vy, vz, v0]]`` acting on points
            in mm **in the frame this projection is defined for** (``cad60_affine()`` takes the
            project's y-down frame).
        width, height: image size in pixels.

    ``backproject`` inverts it for a given ``z``: the 2x2 system in ``(x, y)`` is linear.
    """

    matrix: tuple[tuple[float, float, float, float], tuple[float, float, float, float]]
    width: int
    height: int

    model = "affine"

    def __post_init__(self) -> None:
        m = self.matrix
        if isinstance(m, torch.Tensor):
            m = m.tolist()
        if not isinstance(m, (list, tuple)) or len(m) != 2 or any(
            not isinstance(r, (list, tuple)) or len(r) != 4 for r in m
        ):
            raise ValueError(f"matrix: expected 2 rows of 4 numbers, got {m!r}")
        rows = tuple(tuple(_check_number(v, f"matrix[{i}][{j}]") for j, v in enumerate(r)) for i, r in enumerate(m))
        det = rows[0][0] * rows[1][1] - rows[0][1] * rows[1][0]
        if abs(det) < 1e-300:
            raise ValueError("matrix: the (x, y) block is singular, backprojection is undefined")
        object.__setattr__(self, "matrix", rows)
        for n in ("width", "height"):
            object.__setattr__(self, n, _check_size(getattr(self, n), n))

    def tensor(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """``M`` as a ``(2, 4)`` tensor."""
        return torch.tensor(self.matrix, dtype=dtype, device=device)

    def project(self, points: torch.Tensor) -> torch.Tensor:
        """Project points: ``(..., 3)`` mm → ``(..., 2)`` pixels ``(u, v)``, same dtype."""
        check_last_dim(points, "points", 3)
        m = self.tensor(points.dtype, points.device)
        return points @ m[:, :3].T + m[:, 3]

    def backproject(self, pixels: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """Invert ``project`` given ``z``: ``(..., 2)`` pixels, ``(...)`` mm → ``(..., 3)`` mm."""
        check_last_dim(pixels, "pixels", 2)
        _check_depth_like(depth, pixels)
        m = self.tensor(pixels.dtype, pixels.device)
        z = torch.broadcast_to(depth, pixels.shape[:-1])
        rhs = pixels - m[:, 2] * z.unsqueeze(-1) - m[:, 3]
        a, b, c, d = m[0, 0], m[0, 1], m[1, 0], m[1, 1]
        det = a * d - b * c
        x = (d * rhs[..., 0] - b * rhs[..., 1]) / det
        y = (a * rhs[..., 1] - c * rhs[..., 0]) / det
        return torch.stack([x, y, z], -1)

    def contains(self, pixels: torch.Tensor) -> torch.Tensor:
        """``(...)`` bool: the pixel rounds to one inside the image."""
        check_tensor(pixels, "pixels", floating=True, nonempty=False)
        return _contains(pixels, self.width, self.height)

    def pixel_grid(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """``(H, W, 2)`` pixel centres ``(u, v)``."""
        return _pixel_grid(self.height, self.width, dtype, device)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form ``{"model": "affine", "matrix": [[...4], [...4]], width, height}``."""
        return {"model": "affine", "matrix": [list(r) for r in self.matrix], "width": self.width, "height": self.height}


Camera = Union[PinholeCamera, AffineProjection]


def _pinhole_project(points: torch.Tensor, fx: float, fy: float, cx: float, cy: float) -> torch.Tensor:
    # Not kornia.geometry.camera.project_points: it rounds x * (1/z) * fx, one ulp off ours in ~12 % of
    # pixels (which the CAD-60 joints and the lifting keep), and gives finite pixels for z <= 0.
    x, y, z = points.unbind(-1)
    front = z > 0
    zs = torch.where(front, z, torch.ones_like(z))
    uv = torch.stack([fx * x / zs + cx, fy * y / zs + cy], -1)
    return torch.where(front.unsqueeze(-1), uv, torch.full_like(uv, float("nan")))


def _pinhole_backproject(
    pixels: torch.Tensor, depth: torch.Tensor, fx: float, fy: float, cx: float, cy: float
) -> torch.Tensor:
    # Not kornia.geometry.camera.unproject_points / depth_to_3d_v2: they round (u - cx) / fx before
    # the product with z, one ulp off ours in ~22 % of points (registration and lifting keep their bits).
    z = torch.broadcast_to(depth, pixels.shape[:-1])
    x = (pixels[..., 0] - cx) * z / fx
    y = (pixels[..., 1] - cy) * z / fy
    return torch.stack([x, y, z], -1)


def _pixel_grid(h: int, w: int, dtype: torch.dtype, device: torch.device | str | None) -> torch.Tensor:
    # kornia.geometry.create_meshgrid(h, w, False) gives the same bits (tested) but was measured 10 %
    # slower (59 against 54 us per 320x240 grid, one thread): the arange meshgrid stays
    v, u = torch.meshgrid(
        torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([u, v], -1)


# --- CAD-60 presets (FORMAT.md "Skeleton (mm) -> 320x240 pixel") ------------------------------

#: OpenNI field of view constants of FORMAT.md model B: f = 320 / 1.122133 and 240 / 0.84176.
_CAD60_FX = 320.0 / 1.122133
_CAD60_FY = 240.0 / 0.84176


def cad60_perspective() -> PinholeCamera:
    """CAD-60's OpenNI perspective model (FORMAT.md model B) at 320x240, y-down frame.

    In CAD-60's own (y-up) frame the formula is ``u = 160 + 285.17 x/z``,
    ``v = 120 - 285.12 y/z`` with ``285.17 = 320/1.122133``, ``285.12 = 240/0.84176``; with
    the project's y-down points (``y = -y_file``) it is the pinhole
    ``fx = 285.1721.., fy = 285.1169.., cx = 160, cy = 120``. The constants are used as
    0-based pixels, as published (the source does not say whether they are 0- or 1-based).
    Both the RGB and the depth image of CAD-60 are registered to this camera.
    """
    return PinholeCamera(_CAD60_FX, _CAD60_FY, 160.0, 120.0, 320, 240)


def cad60_affine() -> AffineProjection:
    """CAD-60 README's affine formula (FORMAT.md model A) at 320x240, for **y-down** points.

    The README's formula, for CAD-60's y-up frame, is
    ``u = 156.8584456124928 + 0.0976862095248 x - 0.0006444357104 y + 0.0015715946682 z``,
    ``v = 125.5357201011431 + 0.0002153447766 x - 0.1184874093530 y - 0.0022134485957 z``;
    here the y coefficients are negated so that it takes the project's y-down points and
    gives the same pixels. Approximate: it matches model B only near z ≈ 2.4–2.9 m.
    """
    return AffineProjection(
        (
            (0.0976862095248, 0.0006444357104, 0.0015715946682, 156.8584456124928),
            (0.0002153447766, 0.1184874093530, -0.0022134485957, 125.5357201011431),
        ),
        320,
        240,
    )


# --- rigs and JSON ----------------------------------------------------------------------------


def camera_from_dict(d: object, name: str = "camera") -> Camera:
    """Build a camera from ``to_dict()`` output; ``ValueError`` naming ``name`` and the key otherwise."""
    if not isinstance(d, dict):
        raise ValueError(f"{name}: expected a mapping, got {type(d).__name__}")
    model = d.get("model")
    try:
        if model == "pinhole":
            keys = ("fx", "fy", "cx", "cy", "width", "height")
            missing = [k for k in keys if k not in d]
            if missing:
                raise ValueError(f"missing keys {missing}")
            return PinholeCamera(*(d[k] for k in keys))
        if model == "affine":
            missing = [k for k in ("matrix", "width", "height") if k not in d]
            if missing:
                raise ValueError(f"missing keys {missing}")
            return AffineProjection(d["matrix"], d["width"], d["height"])
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from None
    raise ValueError(f"{name}.model: expected 'pinhole' or 'affine', got {model!r}")


@dataclass(frozen=True)
class CameraRig:
    """An RGB-D rig: the RGB camera, the depth camera and ``rgb_from_depth``.

    Args:
        rgb: the colour camera (``PinholeCamera`` or ``AffineProjection``).
        depth: the depth camera (its pixels index the depth image).
        rgb_from_depth: 4 rows of 4 numbers, the rigid transform mapping points (mm) in the
            depth camera's frame to the RGB camera's frame; identity for registered data.
    """

    rgb: Camera
    depth: Camera
    rgb_from_depth: tuple[tuple[float, ...], ...] = (
        (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0),
    )

    def __post_init__(self) -> None:
        for n in ("rgb", "depth"):
            if not isinstance(getattr(self, n), (PinholeCamera, AffineProjection)):
                raise ValueError(f"{n}: expected a PinholeCamera or AffineProjection, got {type(getattr(self, n)).__name__}")
        t = self.rgb_from_depth
        if isinstance(t, torch.Tensor):
            t = t.tolist()
        if not isinstance(t, (list, tuple)) or len(t) != 4 or any(not isinstance(r, (list, tuple)) or len(r) != 4 for r in t):
            raise ValueError(f"rgb_from_depth: expected 4 rows of 4 numbers, got {t!r}")
        rows = tuple(tuple(_check_number(v, f"rgb_from_depth[{i}][{j}]") for j, v in enumerate(r)) for i, r in enumerate(t))
        if rows[3] != (0.0, 0.0, 0.0, 1.0):
            raise ValueError(f"rgb_from_depth: last row must be [0, 0, 0, 1], got {list(rows[3])}")
        r = torch.tensor([row[:3] for row in rows[:3]], dtype=torch.float64)
        err = float((r @ r.T - torch.eye(3, dtype=torch.float64)).abs().max())
        if err > 1e-6 or float(torch.linalg.det(r)) <= 0:
            raise ValueError(f"rgb_from_depth: the rotation block is not a proper rotation (|R R^T - I| = {err:.3g})")
        object.__setattr__(self, "rgb_from_depth", rows)

    def transform(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """``rgb_from_depth`` as a ``(4, 4)`` tensor."""
        return torch.tensor(self.rgb_from_depth, dtype=dtype, device=device)

    def to_dict(self) -> dict[str, Any]:
        """Plain data: ``{"rgb": {...}, "depth": {...}, "rgb_from_depth": [[4], [4], [4], [4]]}``."""
        return {"rgb": self.rgb.to_dict(), "depth": self.depth.to_dict(),
                "rgb_from_depth": [list(r) for r in self.rgb_from_depth]}

    @staticmethod
    def from_dict(d: object, name: str = "rig") -> "CameraRig":
        """Inverse of ``to_dict``; ``ValueError`` naming the offending key."""
        if not isinstance(d, dict):
            raise ValueError(f"{name}: expected a mapping, got {type(d).__name__}")
        for k in ("rgb", "depth"):
            if k not in d:
                raise ValueError(f"{name}: missing key {k!r}")
        rgb = camera_from_dict(d["rgb"], f"{name}.rgb")
        depth = camera_from_dict(d["depth"], f"{name}.depth")
        try:
            if "rgb_from_depth" in d:
                return CameraRig(rgb, depth, d["rgb_from_depth"])
            return CameraRig(rgb, depth)
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from None


def cad60_rig() -> CameraRig:
    """CAD-60's rig: RGB and depth both ``cad60_perspective()`` (registered), identity extrinsic."""
    return CameraRig(cad60_perspective(), cad60_perspective())


def save_rig(path: str | os.PathLike, rig: CameraRig) -> Path:
    """Write ``rig.to_dict()`` as JSON to ``path`` atomically (temp file + ``os.replace``).

    Floats are written with ``repr`` precision, so ``load_rig`` returns an equal rig.
    """
    if not isinstance(rig, CameraRig):
        raise ValueError(f"rig: expected a CameraRig, got {type(rig).__name__}")
    return atomic_write_json(path, rig.to_dict())


def load_rig(path: str | os.PathLike) -> CameraRig:
    """Read a rig written by ``save_rig``; ``ValueError`` naming the file on bad JSON or content."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path: no such file: {path}")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: line {e.lineno}: invalid JSON ({e.msg})") from None
    return CameraRig.from_dict(d, name=str(path))
