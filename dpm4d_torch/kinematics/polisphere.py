"""Polisphere body model: spheres along the limbs, a torso grid, a head (paper §2.4, Figs. 3-4).

The paper models each body part "using two points, between these two points we have one
number defined of spheres, the first and the last one represents our articulations", and
the trunk "using 4 points (hips and shoulders)". Here:

* a limb (upper arm, forearm, thigh, shin, neck) is a chain of ``n`` spheres whose centres
  are evenly spaced from joint A to joint B (the first on A, the last on B) and whose radii
  are interpolated linearly from ``r_A`` to ``r_B``;
* an extremity (hand, foot) is a short chain starting on its joint and running ``length`` mm
  along a direction: the forearm direction (elbow to hand) for the hand, the body's facing
  direction for the foot (CAD-60 has no finger or toe joint);
* the torso is a ``rows x cols`` grid of spheres filling the quadrilateral of the two
  shoulders and the two hips (bilinear interpolation; radii interpolated from the
  shoulder row to the hip row);
* the head is one sphere centred on the HEAD joint.

Every sphere centre is a fixed linear combination of the 15 CAD-60 joints (plus, for the
extremities, a fixed length along a unit direction), so a whole batch is one matrix product:
``body_spheres(joints_3d (B, 15, 3), spec) -> centres (B, S, 3), radii (B, S), part_id (S,)``.
The layout (joints, sphere counts, radii) is data: a mapping read from YAML
(``configs/data/synthetic.yaml``, key ``polisphere``), see :func:`polisphere_spec`.

Rendering (the paper's Figures 3, 4 and 8) is exact ray casting: a pixel ``(u, v)`` (0-based
centre) looks along ``d = ((u - cx)/fx, (v - cy)/fy, 1)``; a sphere ``(c, r)`` is hit at the
smallest root ``t`` of ``|t d - c|^2 = r^2`` and the depth is ``z = t`` (Kinect depth is the
z coordinate, not the range). Only each sphere's exact projected bounding box is
rasterised (all spheres at once, vectorised), and a z-buffer keeps the nearest hit.

Frames and units: points in mm in the camera frame, x right, y down, z forward (project
convention, ARCHITECTURE.md). The left/right convention is anatomical: for a person facing
the camera, LEFT_SHOULDER lies at larger x than RIGHT_SHOULDER, and the facing direction is
``normalize(cross(down, left))`` with ``left = l_shoulder - r_shoulder``,
``down = mid_hips - mid_shoulders``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, NamedTuple, Sequence

import torch

from .._validation import check_tensor

__all__ = [
    "PART_NAMES",
    "PolisphereSpec",
    "PolisphereBody",
    "PolisphereRender",
    "polisphere_spec",
    "load_polisphere_spec",
    "body_polisphere_spec",
    "body_spheres",
    "sphere_boxes",
    "render",
    "render_hits",
    "PolisphereHits",
    "render_depth",
    "shade",
    "overlay",
    "part_colours",
    "articulation_colours",
    "collision_pairs",
    "collisions",
]

#: The body parts, in part-id order. ``torso`` is the shoulder/hip grid.
PART_NAMES: tuple[str, ...] = (
    "head",
    "neck",
    "torso",
    "left_upper_arm",
    "left_forearm",
    "left_hand",
    "right_upper_arm",
    "right_forearm",
    "right_hand",
    "left_thigh",
    "left_shin",
    "left_foot",
    "right_thigh",
    "right_shin",
    "right_foot",
)

#: Pairs of parts that touch at an articulation (or are close by construction) and so are
#: never tested for collision.
_ADJACENT: tuple[tuple[str, str], ...] = (
    ("head", "neck"),
    ("neck", "torso"),
    ("torso", "left_upper_arm"),
    ("torso", "right_upper_arm"),
    ("left_upper_arm", "left_forearm"),
    ("left_forearm", "left_hand"),
    ("right_upper_arm", "right_forearm"),
    ("right_forearm", "right_hand"),
    ("torso", "left_thigh"),
    ("torso", "right_thigh"),
    ("left_thigh", "left_shin"),
    ("left_shin", "left_foot"),
    ("right_thigh", "right_shin"),
    ("right_shin", "right_foot"),
    ("left_thigh", "right_thigh"),
    ("neck", "left_upper_arm"),
    ("neck", "right_upper_arm"),
    ("head", "torso"),
)


def _cad60_joint_names() -> tuple[str, ...]:
    from ..data.cad60 import JOINT_NAMES  # the data domain owns the joint list

    return tuple(JOINT_NAMES)


@dataclass(frozen=True)
class PolisphereSpec:
    """A polisphere layout, flattened to tensors (build it with :func:`polisphere_spec`).

    Attributes:
        weights: ``(S, J)`` float64; sphere ``s`` starts at ``weights[s] @ joints``.
        dir_weights: ``(S, J)`` float64; a direction ``dir_weights[s] @ joints`` (limb extremities).
        facing: ``(S,)`` bool; the sphere is offset along the body's facing direction instead.
        offset: ``(S,)`` float64 mm travelled along the (unit) direction.
        part_id: ``(S,)`` int64 index into :data:`PART_NAMES`.
        lam: ``(S,)`` float64 in [0, 1], where the sphere sits between its part's two radii.
        part_radii: ``(P, 2)`` float64 mm, the default radii ``(r_A, r_B)`` of each part.
        adjacent: ``(P, P)`` bool, pairs of parts exempt from the collision test.
    """

    weights: torch.Tensor
    dir_weights: torch.Tensor
    facing: torch.Tensor
    offset: torch.Tensor
    part_id: torch.Tensor
    lam: torch.Tensor
    part_radii: torch.Tensor
    adjacent: torch.Tensor
    joint_names: tuple[str, ...]

    @property
    def num_spheres(self) -> int:
        return int(self.part_id.numel())


def _joint_index(name: object, joint_names: Sequence[str], where: str) -> int:
    if not isinstance(name, str) or name.upper() not in joint_names:
        raise ValueError(f"{where}: unknown joint {name!r}; expected one of {list(joint_names)}")
    return joint_names.index(name.upper())


def _num(value: object, where: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not v == v or (v <= 0 if positive else v < 0):
        raise ValueError(f"{where}: expected a {'positive' if positive else 'non-negative'} number, got {value!r}")
    return v


def _count(value: object, where: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{where}: expected an int >= {minimum}, got {value!r}")
    return int(value)


def _radius(value: object, where: str, named: Mapping[str, float] | None, height: float) -> float:
    if isinstance(value, str):
        if named is None or value not in named:
            raise ValueError(
                f"{where}: unknown radius name {value!r}; known: {sorted(named) if named else []}"
            )
        return _num(named[value], f"radii.{value}") * height
    return _num(value, where) * height


def _radii(value: object, where: str, named: Mapping[str, float] | None, height: float) -> tuple[float, float]:
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ValueError(f"{where}: expected a radius or a pair [r_from, r_to], got {value!r}")
        return _radius(value[0], f"{where}[0]", named, height), _radius(value[1], f"{where}[1]", named, height)
    r = _radius(value, where, named, height)
    return r, r


def polisphere_spec(
    layout: Mapping,
    radii: Mapping[str, float] | None = None,
    height: float = 1750.0,
    joint_names: Sequence[str] | None = None,
) -> PolisphereSpec:
    """Build a :class:`PolisphereSpec` from plain data (paper §2.4, Fig. 4).

    Args:
        layout: mapping with one entry per part name of :data:`PART_NAMES` (the YAML
            ``polisphere`` block of ``configs/data/synthetic.yaml``):

            * ``torso: {rows, cols, radii: [r_shoulder_row, r_hip_row], inset_x, inset_top}``
              — the grid filling LEFT_SHOULDER, RIGHT_SHOULDER, RIGHT_HIP, LEFT_HIP; the
              outer columns sit ``inset_x`` (fraction of the width) inside the joints and the
              top row ``inset_top`` (fraction of the shoulder-hip height) below the shoulders;
            * a chain ``{from: JOINT, to: JOINT, spheres: n, radii: [r_from, r_to]}``, with
              optional ``stop: f`` (the last sphere at fraction ``f`` of the way, default 1);
            * an extremity ``{from: JOINT, along: [JOINT_A, JOINT_B] | facing, length,
              spheres: n, radii}``, running from ``from`` along ``B - A`` (or the body's
              facing direction) for ``length`` (fraction of height);
            * ``head: {from: HEAD, spheres: 1, radii: r}`` (a single sphere on the joint).

            A radius is a number (fraction of ``height``) or the name of an entry of
            ``radii``; lengths are fractions of ``height``.
        radii: named radii, fractions of height (the body config's ``radii`` block:
            head, neck, torso, shoulder, elbow, hand, hip, knee, foot).
        height: the subject's height in mm (scales every radius and length).
        joint_names: the joint order of ``joints_3d``; default CAD-60's ``JOINT_NAMES``.

    Returns:
        the flattened spec (float64 tensors, mm; ``body_spheres`` casts them to the joints' dtype).

    Raises:
        ValueError: a missing or unknown part, unknown joint or radius name, or a bad
            number, named by its key path.
    """
    cfg = layout
    if not isinstance(cfg, Mapping):
        raise ValueError(f"polisphere: expected a mapping of parts, got {type(cfg).__name__}")
    height = _num(height, "height")
    if radii is not None and not isinstance(radii, Mapping):
        raise ValueError(f"radii: expected a mapping of named radii, got {type(radii).__name__}")
    names = tuple(n.upper() for n in (joint_names if joint_names is not None else _cad60_joint_names()))
    unknown = sorted(set(cfg) - set(PART_NAMES))
    if unknown:
        raise ValueError(f"polisphere: unknown parts {unknown}; expected {list(PART_NAMES)}")
    missing = [p for p in PART_NAMES if p not in cfg]
    if missing:
        raise ValueError(f"polisphere: missing parts {missing}")
    J = len(names)
    w_rows, d_rows, facing, offset, pid, lam = [], [], [], [], [], []
    part_radii = []
    for p, part in enumerate(PART_NAMES):
        c = cfg[part]
        where = f"polisphere.{part}"
        if not isinstance(c, Mapping):
            raise ValueError(f"{where}: expected a mapping, got {type(c).__name__}")
        part_radii.append(_radii(c.get("radii"), f"{where}.radii", radii, height))
        if part == "torso":
            rows = _count(c.get("rows"), f"{where}.rows", 2)
            cols = _count(c.get("cols"), f"{where}.cols", 2)
            ls, rs, lh, rh = (
                _joint_index(n, names, f"{where} (the torso grid needs {n})")
                for n in ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP")
            )
            ix = _num(c.get("inset_x", 0.0), f"{where}.inset_x", positive=False)
            it = _num(c.get("inset_top", 0.0), f"{where}.inset_top", positive=False)
            if ix >= 0.5 or it >= 1.0:
                raise ValueError(f"{where}: inset_x must be < 0.5 and inset_top < 1, got {ix}, {it}")
            for i in range(rows):
                a = it + (1 - it) * i / (rows - 1)
                for j in range(cols):
                    b = ix + (1 - 2 * ix) * j / (cols - 1)
                    w = [0.0] * J
                    w[ls] += (1 - a) * (1 - b)
                    w[rs] += (1 - a) * b
                    w[lh] += a * (1 - b)
                    w[rh] += a * b
                    w_rows.append(w)
                    d_rows.append([0.0] * J)
                    facing.append(False)
                    offset.append(0.0)
                    pid.append(p)
                    lam.append(i / (rows - 1))
            continue
        n = _count(c.get("spheres"), f"{where}.spheres")
        start = _joint_index(c.get("from"), names, f"{where}.from")
        if "to" in c:
            end = _joint_index(c["to"], names, f"{where}.to")
            stop = _num(c.get("stop", 1.0), f"{where}.stop")
            for k in range(n):
                f = stop * (k / (n - 1) if n > 1 else 0.0)
                w = [0.0] * J
                w[start] += 1 - f
                w[end] += f
                w_rows.append(w)
                d_rows.append([0.0] * J)
                facing.append(False)
                offset.append(0.0)
                pid.append(p)
                lam.append(k / (n - 1) if n > 1 else 0.0)
        elif "along" in c or n == 1:
            length = _num(c.get("length", 0.0), f"{where}.length", positive=False) * height
            along = c.get("along")
            dvec = [0.0] * J
            is_facing = False
            if along == "facing":
                is_facing = True
            elif along is not None:
                if not isinstance(along, (list, tuple)) or len(along) != 2:
                    raise ValueError(f"{where}.along: expected [JOINT_A, JOINT_B] or 'facing', got {along!r}")
                a_idx = _joint_index(along[0], names, f"{where}.along[0]")
                b_idx = _joint_index(along[1], names, f"{where}.along[1]")
                dvec[b_idx] += 1.0
                dvec[a_idx] -= 1.0
            elif n > 1:
                raise ValueError(f"{where}: a chain of {n} spheres needs 'to' or 'along'")
            for k in range(n):
                f = k / (n - 1) if n > 1 else 0.0
                w = [0.0] * J
                w[start] = 1.0
                w_rows.append(w)
                d_rows.append(list(dvec))
                facing.append(is_facing)
                offset.append(f * length)
                pid.append(p)
                lam.append(f)
        else:
            raise ValueError(f"{where}: expected 'to' (a chain between two joints) or 'along' (an extremity)")
    adjacent = torch.zeros(len(PART_NAMES), len(PART_NAMES), dtype=torch.bool)
    for a, b in _ADJACENT:
        i, j = PART_NAMES.index(a), PART_NAMES.index(b)
        adjacent[i, j] = adjacent[j, i] = True
    adjacent.fill_diagonal_(True)
    f64 = torch.float64
    return PolisphereSpec(
        weights=torch.tensor(w_rows, dtype=f64),
        dir_weights=torch.tensor(d_rows, dtype=f64),
        facing=torch.tensor(facing, dtype=torch.bool),
        offset=torch.tensor(offset, dtype=f64),
        part_id=torch.tensor(pid, dtype=torch.int64),
        lam=torch.tensor(lam, dtype=f64),
        part_radii=torch.tensor(part_radii, dtype=f64),
        adjacent=adjacent,
        joint_names=names,
    )


def load_polisphere_spec(
    path,
    key: str | None = "polisphere",
    radii: Mapping[str, float] | None = None,
    height: float = 1750.0,
    joint_names: Sequence[str] | None = None,
) -> PolisphereSpec:
    """Read a YAML file and build the spec from its ``key`` block (the whole file if ``key`` is None).

    Args:
        path: the YAML file (e.g. ``configs/data/synthetic.yaml``).
        key: the block holding the layout.
        radii, height, joint_names: as :func:`polisphere_spec`.

    Raises:
        ValueError: the file is missing, not YAML, lacks ``key``, or the block is invalid
            (the message names the file).
    """
    from pathlib import Path

    from ..io import load_yaml

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"path: no such file: {p}")
    data = load_yaml(p)
    if key is not None:
        if not isinstance(data, Mapping) or key not in data:
            raise ValueError(f"{p}: no {key!r} block")
        data = data[key]
    try:
        return polisphere_spec(data, radii, height, joint_names)
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None


def body_polisphere_spec(body_cfg: Mapping, layout: Mapping, height: float | None = None) -> PolisphereSpec:
    """The polisphere spec of a body config (``configs/body/*.yaml`` as a plain mapping).

    Uses its ``radii`` (fractions of height), ``height`` (mm; overridden by ``height``) and
    ``joint_order``; ``layout`` is the parts mapping (see :func:`polisphere_spec`).
    """
    if not isinstance(body_cfg, Mapping):
        raise ValueError(f"body_cfg: expected a mapping, got {type(body_cfg).__name__}")
    for k in ("radii", "height"):
        if k not in body_cfg:
            raise ValueError(f"body_cfg: missing key {k!r}")
    h = body_cfg["height"] if height is None else height
    return polisphere_spec(layout, body_cfg["radii"], h, body_cfg.get("joint_order"))


def _facing(joints: torch.Tensor, names: Sequence[str]) -> torch.Tensor:
    ls, rs = joints[:, names.index("LEFT_SHOULDER")], joints[:, names.index("RIGHT_SHOULDER")]
    lh, rh = joints[:, names.index("LEFT_HIP")], joints[:, names.index("RIGHT_HIP")]
    left = ls - rs
    down = 0.5 * (lh + rh) - 0.5 * (ls + rs)
    f = torch.linalg.cross(down, left, dim=-1)
    return f / f.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def body_spheres(
    joints_3d: torch.Tensor,
    spec: PolisphereSpec,
    part_radii: torch.Tensor | None = None,
    radius_scale: float | torch.Tensor = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Place the polisphere body on a batch of skeletons (paper §2.4, Fig. 4).

    Args:
        joints_3d: ``(B, J, 3)`` floating, mm, camera frame (x right, y down, z forward),
            joints in ``spec.joint_names`` order (CAD-60's 15 by default).
        spec: the layout, from :func:`polisphere_spec`.
        part_radii: optional ``(P, 2)`` or ``(B, P, 2)`` mm, per-part radii ``(r_A, r_B)``
            overriding ``spec.part_radii`` (e.g. per subject, from the body config).
        radius_scale: a float or ``(B,)`` tensor multiplying every radius.

    Returns:
        ``centres (B, S, 3)`` mm and ``radii (B, S)`` mm in the joints' dtype, and
        ``part_id (S,)`` int64 (index into :data:`PART_NAMES`).

    Example:
        >>> c, r, pid = body_spheres(joints, spec)   # joints (B, 15, 3)
    """
    J = len(spec.joint_names)
    check_tensor(joints_3d, "joints_3d", ["B", J, 3], floating=True)
    B = joints_3d.shape[0]
    if part_radii is not None:
        check_tensor(part_radii, "part_radii", floating=True)
        if part_radii.shape[-2:] != (len(PART_NAMES), 2) or part_radii.dim() not in (2, 3) or (
            part_radii.dim() == 3 and part_radii.shape[0] != B
        ):
            raise ValueError(
                f"part_radii: expected shape ({len(PART_NAMES)}, 2) or ({B}, {len(PART_NAMES)}, 2), "
                f"got {tuple(part_radii.shape)}"
            )
        if bool((part_radii <= 0).any()):
            raise ValueError("part_radii: radii must be positive (mm)")
    if isinstance(radius_scale, torch.Tensor):
        check_tensor(radius_scale, "radius_scale", [B], floating=True)
    return _body_spheres(joints_3d, spec, part_radii, radius_scale)


def _body_spheres(joints, spec, part_radii, radius_scale):
    dt, dev = joints.dtype, joints.device
    W = spec.weights.to(dt).to(dev)
    centres = torch.einsum("sj,bjc->bsc", W, joints)
    off = spec.offset.to(dt).to(dev)
    if bool((off != 0).any()):
        D = spec.dir_weights.to(dt).to(dev)
        dirs = torch.einsum("sj,bjc->bsc", D, joints)
        dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        if bool(spec.facing.any()):
            f = _facing(joints, spec.joint_names).unsqueeze(1)
            dirs = torch.where(spec.facing.to(dev).view(1, -1, 1), f, dirs)
        centres = centres + off.view(1, -1, 1) * dirs
    pr = (spec.part_radii if part_radii is None else part_radii).to(dt).to(dev)
    lam = spec.lam.to(dt).to(dev)
    pid = spec.part_id.to(dev)
    sel = pr[..., pid, :]  # (S, 2) or (B, S, 2)
    radii = (1 - lam) * sel[..., 0] + lam * sel[..., 1]
    radii = radii.expand(joints.shape[0], -1) if radii.dim() == 1 else radii
    if isinstance(radius_scale, torch.Tensor):
        radii = radii * radius_scale.to(dt).view(-1, 1)
    else:
        radii = radii * float(radius_scale)
    return centres, radii.contiguous(), spec.part_id.clone()


class PolisphereBody(torch.nn.Module):
    """Thin ``nn.Module`` twin of :func:`body_spheres` holding a spec as buffers (so that
    ``.to(device)`` moves it), with :func:`render` and :func:`collisions` on posed joints.

    Args:
        spec: the layout (:func:`polisphere_spec` / :func:`body_polisphere_spec`).

    Example:
        >>> body = PolisphereBody(spec)
        >>> centres, radii, part_id = body(joints_3d)        # (B, S, 3), (B, S), (S,)
        >>> depth = body.render(joints_3d, camera, 240, 320).depth
    """

    _FIELDS = ("weights", "dir_weights", "facing", "offset", "part_id", "lam", "part_radii", "adjacent")

    def __init__(self, spec: PolisphereSpec) -> None:
        super().__init__()
        if not isinstance(spec, PolisphereSpec):
            raise ValueError(f"spec: expected a PolisphereSpec, got {type(spec).__name__}")
        for name in self._FIELDS:
            self.register_buffer(name, getattr(spec, name).clone())
        self.joint_names = spec.joint_names

    @property
    def spec(self) -> PolisphereSpec:
        return PolisphereSpec(*(getattr(self, n) for n in self._FIELDS), joint_names=self.joint_names)

    def forward(self, joints_3d: torch.Tensor, part_radii: torch.Tensor | None = None,
                radius_scale: float | torch.Tensor = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:func:`body_spheres` of ``joints_3d (B, J, 3)`` mm."""
        return body_spheres(joints_3d, self.spec, part_radii, radius_scale)

    def render(self, joints_3d: torch.Tensor, camera, H: int, W: int) -> PolisphereRender:
        """:func:`render` of the body posed at ``joints_3d (B, J, 3)`` mm."""
        c, r, pid = self(joints_3d)
        return render(c, r, pid, camera, H, W)

    def collisions(self, joints_3d: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
        """:func:`collisions` ``(B,)`` bool of the body posed at ``joints_3d``."""
        c, r, pid = self(joints_3d)
        return collisions(c, r, pid, self.adjacent, margin)


# --- rendering ---------------------------------------------------------------------------------


class PolisphereRender(NamedTuple):
    """What :func:`render` returns.

    Attributes:
        depth: ``(B, 1, H, W)`` mm, z of the nearest sphere surface, 0 where no sphere.
        index: ``(B, 1, H, W)`` int64, the nearest sphere's index into ``S``, -1 where none.
        part: ``(B, 1, H, W)`` int64, its part id (:data:`PART_NAMES`), -1 where none.
        normal: ``(B, 3, H, W)`` outward unit surface normal (camera frame), 0 where none.
        points: ``(B, 3, H, W)`` mm, the surface point hit (camera frame), 0 where none.
    """

    depth: torch.Tensor
    index: torch.Tensor
    part: torch.Tensor
    normal: torch.Tensor
    points: torch.Tensor


def _intrinsics(camera) -> tuple[float, float, float, float]:
    try:
        return float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)
    except AttributeError:
        raise ValueError(
            f"camera: expected a pinhole camera with fx, fy, cx, cy, got {type(camera).__name__}"
        ) from None


def _check_spheres(centres, radii) -> None:
    check_tensor(centres, "centres", ["B", "S", 3], floating=True)
    check_tensor(radii, "radii", [centres.shape[0], centres.shape[1]], floating=True)
    if radii.dtype != centres.dtype:
        raise ValueError(f"radii: dtype {radii.dtype} differs from centres' {centres.dtype}")
    if not bool(torch.isfinite(centres).all()) or not bool(torch.isfinite(radii).all()):
        raise ValueError("centres/radii: contain NaN or infinite values")
    if bool((radii <= 0).any()):
        raise ValueError("radii: must be positive (mm)")


def _check_hw(H, W) -> None:
    for n, v in (("H", H), ("W", W)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{n}: expected a positive int (pixels), got {v!r}")


def sphere_boxes(centres: torch.Tensor, radii: torch.Tensor, camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact bounding boxes of the spheres' image silhouettes (before clipping to the image).

    The extreme columns are the planes ``x = k z`` through the optical centre tangent to the
    sphere: ``u = cx + fx tan(atan2(x, z) ± asin(r / sqrt(x^2 + z^2)))`` (rows likewise).

    Args:
        centres: ``(B, S, 3)`` mm, camera frame; radii: ``(B, S)`` mm.
        camera: a pinhole camera (``fx, fy, cx, cy``).

    Returns:
        ``lo (B, S, 2)`` and ``hi (B, S, 2)``, the ``(u, v)`` extremes in pixels; spheres not
        wholly in front of the camera (``z <= r``) get ``lo = +inf, hi = -inf`` (never drawn).
    """
    _check_spheres(centres, radii)
    return _sphere_boxes(centres, radii, *_intrinsics(camera))


def _sphere_boxes(centres, radii, fx, fy, cx, cy):
    x, y, z = centres.unbind(-1)
    front = z > radii
    out = []
    for a, f, c in ((x, fx, cx), (y, fy, cy)):
        dist = torch.sqrt(a * a + z * z)
        ang = torch.atan2(a, z)
        half = torch.asin((radii / dist).clamp(max=1.0))
        out.append((c + f * torch.tan(ang - half), c + f * torch.tan(ang + half)))
    lo = torch.stack([out[0][0], out[1][0]], -1)
    hi = torch.stack([out[0][1], out[1][1]], -1)
    inf = torch.full_like(lo, float("inf"))
    lo = torch.where(front.unsqueeze(-1), lo, inf)
    hi = torch.where(front.unsqueeze(-1), hi, -inf)
    return lo, hi


def _rasterise(centres, radii, fx, fy, cx, cy, H, W):
    """Candidate hits of every sphere over its clipped bounding box; z-buffer with scatter-min.

    Returns ``zbuf (B, H*W)`` (+inf where empty) and ``winner (B, H*W)`` sphere index (-1).
    """
    B, S, _ = centres.shape
    dt, dev = centres.dtype, centres.device
    lo, hi = _sphere_boxes(centres, radii, fx, fy, cx, cy)
    # integer pixel ranges [c0, c1] x [r0, r1], clipped to the image
    c0 = torch.ceil(lo[..., 0]).clamp(0, W)
    c1 = torch.floor(hi[..., 0]).clamp(-1, W - 1)
    r0 = torch.ceil(lo[..., 1]).clamp(0, H)
    r1 = torch.floor(hi[..., 1]).clamp(-1, H - 1)
    wb = (c1 - c0 + 1).clamp_min(0)
    hb = (r1 - r0 + 1).clamp_min(0)
    zbuf = torch.full((B, H * W), float("inf"), dtype=dt, device=dev)
    winner = torch.full((B, H * W), -1, dtype=torch.int64, device=dev)
    if S == 0:
        return zbuf, winner
    Wb, Hb = int(wb.max()), int(hb.max())
    if Wb == 0 or Hb == 0:
        return zbuf, winner
    # group the spheres by box size (half-octaves of the larger side) so that one big
    # sphere does not inflate the work of all the small ones; each group is one batched step
    flat_b = torch.arange(B, device=dev).repeat_interleave(S)
    flat_s = torch.arange(S, device=dev).repeat(B)
    wf, hf = wb.reshape(-1), hb.reshape(-1)
    side = torch.maximum(wf, hf)
    drawn = (wf > 0) & (hf > 0)
    key = torch.where(drawn, torch.ceil(2 * torch.log2(side.clamp_min(1))), torch.full_like(side, -1))
    bounds = []
    for k in torch.unique(key[drawn]).tolist():
        sel = (key == k).nonzero().squeeze(1)
        bounds.append((sel, int(wf[sel].max()), int(hf[sel].max())))
    cand_z, cand_idx, cand_s, cand_b = [], [], [], []
    cflat = centres.reshape(B * S, 3)
    rflat = radii.reshape(B * S)
    c0f, r0f, c1f, r1f = c0.reshape(-1), r0.reshape(-1), c1.reshape(-1), r1.reshape(-1)
    for sel, mw, mh in bounds:
        ju = torch.arange(mw, dtype=dt, device=dev)
        iv = torch.arange(mh, dtype=dt, device=dev)
        u = c0f[sel].view(-1, 1, 1) + ju.view(1, 1, -1)  # (n, 1, mw)
        v = r0f[sel].view(-1, 1, 1) + iv.view(1, -1, 1)  # (n, mh, 1)
        inside = (u <= c1f[sel].view(-1, 1, 1)) & (v <= r1f[sel].view(-1, 1, 1))
        dx = (u - cx) / fx
        dy = (v - cy) / fy
        c = cflat[sel]
        cxs, cys, czs = (c[:, q].view(-1, 1, 1) for q in range(3))
        d2 = dx * dx + dy * dy + 1.0
        s = (dx * cxs + dy * cys + czs) / d2  # parameter of the closest approach
        ex, ey, ez = cxs - s * dx, cys - s * dy, czs - s
        e2 = ex * ex + ey * ey + ez * ez
        r = rflat[sel].view(-1, 1, 1)
        disc = r * r - e2
        hit = inside & (disc >= 0)
        t = s - torch.sqrt(disc.clamp_min(0) / d2)
        t = torch.where(hit, t, torch.full_like(t, float("inf")))
        pix = (v.clamp(0, H - 1) * W + u.clamp(0, W - 1)).to(torch.int64)
        cand_z.append(t.reshape(-1))
        cand_idx.append(pix.reshape(-1))
        cand_s.append(flat_s[sel].view(-1, 1, 1).expand_as(t).reshape(-1))
        cand_b.append(flat_b[sel].view(-1, 1, 1).expand_as(t).reshape(-1))
    if not cand_z:
        return zbuf, winner
    z = torch.cat(cand_z)
    lin = torch.cat(cand_b) * (H * W) + torch.cat(cand_idx)
    sidx = torch.cat(cand_s)
    keep = torch.isfinite(z)
    z, lin, sidx = z[keep], lin[keep], sidx[keep]
    zflat = zbuf.view(-1)
    zflat.scatter_reduce_(0, lin, z, reduce="amin", include_self=True)
    best = z == zflat[lin]
    # ties (exactly equal depth) go to the highest sphere index: deterministic
    winner.view(-1).scatter_reduce_(0, lin[best], sidx[best], reduce="amax", include_self=True)
    return zbuf, winner


def render(centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor | None, camera, H: int, W: int) -> PolisphereRender:
    """Ray-cast the spheres: depth, nearest-sphere index, part map, normals, surface points.

    Args:
        centres: ``(B, S, 3)`` floating, mm, camera frame (x right, y down, z forward).
        radii: ``(B, S)`` mm, same dtype.
        part_id: ``(S,)`` int64 part of each sphere, or None (then ``part`` = ``index``).
        camera: pinhole intrinsics ``fx, fy, cx, cy`` (e.g. ``geometry.camera.PinholeCamera``).
        H, W: image size in pixels.

    Returns:
        a :class:`PolisphereRender`; pixel ``(u, v)`` 0-based, its ray through the pixel centre.
        Spheres not wholly in front of the camera (``z <= r``) are not drawn.
    """
    _check_spheres(centres, radii)
    _check_hw(H, W)
    if part_id is not None:
        check_tensor(part_id, "part_id", [centres.shape[1]], floating=False)
    return _render(centres, radii, part_id, *_intrinsics(camera), H, W)


class PolisphereHits(NamedTuple):
    """The pixels covered by spheres, as flat lists (what :func:`render_hits` returns).

    Attributes (N = number of covered pixels over the batch, in (b, v, u) raster order):
        batch: ``(N,)`` int64 image of the batch; pixel: ``(N,)`` int64 ``v * W + u``;
        index: ``(N,)`` int64 nearest sphere; part: ``(N,)`` int64 its part (or ``index``);
        depth: ``(N,)`` mm; points: ``(N, 3)`` mm surface points; normal: ``(N, 3)`` unit
        outward normals (camera frame), the centres' dtype.
    """

    batch: torch.Tensor
    pixel: torch.Tensor
    index: torch.Tensor
    part: torch.Tensor
    depth: torch.Tensor
    points: torch.Tensor
    normal: torch.Tensor


def render_hits(centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor | None, camera, H: int, W: int) -> PolisphereHits:
    """:func:`render` restricted to the covered pixels (sparse; cheaper for shading a body
    that covers a small part of the image). Arguments as :func:`render`."""
    _check_spheres(centres, radii)
    _check_hw(H, W)
    if part_id is not None:
        check_tensor(part_id, "part_id", [centres.shape[1]], floating=False)
    return _hits(centres, radii, part_id, *_intrinsics(camera), H, W)


def _hits(centres, radii, part_id, fx, fy, cx, cy, H, W) -> PolisphereHits:
    dt, dev = centres.dtype, centres.device
    zbuf, winner = _rasterise(centres, radii, fx, fy, cx, cy, H, W)
    flat = winner.view(-1)
    lin = (flat >= 0).nonzero().squeeze(1)
    b = lin // (H * W)
    pix = lin - b * (H * W)
    s = flat[lin]
    z = zbuf.view(-1)[lin]
    u = (pix % W).to(dt)
    v = (pix // W).to(dt)
    pts = torch.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], -1)
    c = centres[b, s]
    r = radii[b, s]
    nrm = (pts - c) / r.unsqueeze(-1)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    part = s if part_id is None else part_id.to(dev)[s]
    return PolisphereHits(b, pix, s, part, z, pts, nrm)


def _render(centres, radii, part_id, fx, fy, cx, cy, H, W) -> PolisphereRender:
    B = centres.shape[0]
    dt, dev = centres.dtype, centres.device
    h = _hits(centres, radii, part_id, fx, fy, cx, cy, H, W)
    lin = h.batch * (H * W) + h.pixel
    depth = torch.zeros(B * H * W, dtype=dt, device=dev)
    depth[lin] = h.depth
    index = torch.full((B * H * W,), -1, dtype=torch.int64, device=dev)
    index[lin] = h.index
    part = torch.full((B * H * W,), -1, dtype=torch.int64, device=dev)
    part[lin] = h.part
    normal = torch.zeros(B, 3, H * W, dtype=dt, device=dev)
    normal[h.batch, :, h.pixel] = h.normal
    points = torch.zeros(B, 3, H * W, dtype=dt, device=dev)
    points[h.batch, :, h.pixel] = h.points
    return PolisphereRender(
        depth=depth.view(B, 1, H, W),
        index=index.view(B, 1, H, W),
        part=part.view(B, 1, H, W),
        normal=normal.view(B, 3, H, W),
        points=points.view(B, 3, H, W),
    )


def render_depth(centres: torch.Tensor, radii: torch.Tensor, camera, H: int, W: int) -> torch.Tensor:
    """Depth image of the polisphere body: ``(B, 1, H, W)`` mm, 0 where no sphere.

    The front surface (smallest ray parameter) of the nearest sphere along each pixel's ray,
    exact ray-sphere intersection; depth is the camera-frame z. See :func:`render`.
    Differentiable with respect to ``centres`` and ``radii`` wherever the visible sphere of a
    pixel does not change (the silhouettes themselves carry no gradient).

    Args:
        centres: ``(B, S, 3)`` floating mm, camera frame; radii: ``(B, S)`` mm.
        camera: pinhole intrinsics; H, W: image size.
    """
    _check_spheres(centres, radii)
    _check_hw(H, W)
    fx, fy, cx, cy = _intrinsics(camera)
    B = centres.shape[0]
    zbuf, winner = _rasterise(centres, radii, fx, fy, cx, cy, H, W)
    return torch.where(winner >= 0, zbuf, torch.zeros_like(zbuf)).view(B, 1, H, W)


def shade(
    rendered: PolisphereRender,
    albedo: torch.Tensor,
    light: Sequence[float] = (-0.3, -0.6, -0.75),
    ambient: float = 0.35,
    background: torch.Tensor | None = None,
) -> torch.Tensor:
    """Lambert + ambient shading of a rendered polisphere body (the look of Figs. 3, 4).

    ``colour = albedo * (ambient + (1 - ambient) * max(0, n . l))``, with ``l`` the unit
    vector towards the light (camera frame; the default comes from above-left, in front).

    Args:
        rendered: from :func:`render`.
        albedo: ``(B, S, 3)`` per-sphere colour, or ``(B, 3, H, W)`` per-pixel colour, in [0, 1].
        light: direction towards the light, camera frame (normalised here).
        ambient: ambient fraction in [0, 1].
        background: optional ``(B, 3, H, W)`` colour where no sphere is drawn (default 0).

    Returns:
        ``(B, 3, H, W)`` colour in [0, 1], the albedo's dtype.
    """
    n = rendered.normal
    B, _, H, W = n.shape
    if not isinstance(albedo, torch.Tensor) or albedo.dim() not in (3, 4):
        raise ValueError("albedo: expected a tensor (B, S, 3) per sphere or (B, 3, H, W) per pixel")
    if albedo.dim() == 3:
        check_tensor(albedo, "albedo", [B, "S", 3], floating=True)
        idx = rendered.index.clamp_min(0).view(B, H * W, 1).expand(-1, -1, 3)
        col = torch.gather(albedo, 1, idx).permute(0, 2, 1).reshape(B, 3, H, W)
    else:
        check_tensor(albedo, "albedo", [B, 3, H, W], floating=True)
        col = albedo
    if not 0.0 <= float(ambient) <= 1.0:
        raise ValueError(f"ambient: expected a number in [0, 1], got {ambient!r}")
    l = torch.tensor(light, dtype=col.dtype, device=col.device)
    if l.shape != (3,) or float(l.norm()) == 0:
        raise ValueError(f"light: expected a nonzero 3-vector, got {light!r}")
    l = l / l.norm()
    lam = (n.to(col.dtype) * l.view(1, 3, 1, 1)).sum(1, keepdim=True).clamp_min(0)
    out = col * (ambient + (1 - ambient) * lam)
    mask = rendered.index >= 0
    bg = torch.zeros_like(out) if background is None else background.to(out.dtype)
    return torch.where(mask, out, bg)


def part_colours(spec_or_part_id, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A fixed colour per part, ``(S, 3)`` in [0, 1] for a part-id vector (Fig. 4's look:
    green on the articulated joints would need per-sphere flags; here one hue per part)."""
    pid = spec_or_part_id.part_id if isinstance(spec_or_part_id, PolisphereSpec) else spec_or_part_id
    P = len(PART_NAMES)
    hues = torch.arange(P, dtype=torch.float64) / P
    # HSV (h, 0.65, 0.9) -> RGB
    h6 = hues * 6
    k = torch.stack([(5 + h6) % 6, (3 + h6) % 6, (1 + h6) % 6], -1)
    rgb = 0.9 - 0.9 * 0.65 * torch.clamp(torch.minimum(k, 4 - k), 0, 1)
    return rgb[pid.cpu()].to(dtype)


def articulation_colours(spec: PolisphereSpec, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The colours of the paper's Fig. 4, ``(S, 3)`` in [0, 1]: green for a sphere centred on
    an articulated joint (its centre is exactly one joint), yellow for the spheres that fill
    the shape of a part in between."""
    on_joint = ((spec.weights == 1.0).sum(1) == 1) & ((spec.weights != 0).sum(1) == 1) & (spec.offset == 0)
    green = torch.tensor([0.15, 0.75, 0.2], dtype=dtype)
    yellow = torch.tensor([0.95, 0.85, 0.2], dtype=dtype)
    return torch.where(on_joint.unsqueeze(1), green, yellow)


def overlay(image: torch.Tensor, rendered: PolisphereRender, colours: torch.Tensor, alpha: float = 0.6) -> torch.Tensor:
    """Blend the shaded polisphere body onto images (the paper's Fig. 8 style).

    Args:
        image: ``(B, 3, H, W)`` floating in [0, 1] (or 0..255: the result keeps the scale).
        rendered: :func:`render` output of the same ``H, W``.
        colours: ``(B, S, 3)`` or ``(S, 3)`` per-sphere colours in [0, 1].
        alpha: opacity of the model.

    Returns:
        ``(B, 3, H, W)`` in the image's scale and dtype.
    """
    check_tensor(image, "image", ["B", 3, "H", "W"], floating=True)
    B, _, H, W = image.shape
    if rendered.depth.shape != (B, 1, H, W):
        raise ValueError(f"rendered: size {tuple(rendered.depth.shape)} differs from image (B, 1, H, W) = {(B, 1, H, W)}")
    if colours.dim() == 2:
        colours = colours.unsqueeze(0).expand(B, -1, -1)
    scale = 255.0 if float(image.max()) > 1.0 else 1.0
    shaded = shade(rendered, colours.to(image.dtype)) * scale
    mask = rendered.index >= 0
    return torch.where(mask, (1 - alpha) * image + alpha * shaded, image)


# --- collisions --------------------------------------------------------------------------------


def collision_pairs(
    centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor, adjacent: torch.Tensor, margin: float = 0.0
) -> torch.Tensor:
    """Which pairs of non-adjacent parts interpenetrate.

    Two parts collide when some sphere of one and some sphere of the other overlap by more
    than ``margin`` mm: ``|c_i - c_j| < r_i + r_j - margin``. Adjacent parts (sharing an
    articulation, ``adjacent[p, q]``) and a part with itself are never reported.

    Args:
        centres: ``(B, S, 3)`` mm; radii: ``(B, S)`` mm; part_id: ``(S,)`` int64.
        adjacent: ``(P, P)`` bool, e.g. ``spec.adjacent``.
        margin: tolerated overlap in mm (>= 0; soft tissue).

    Returns:
        ``(B, P, P)`` bool, symmetric.
    """
    _check_spheres(centres, radii)
    check_tensor(part_id, "part_id", [centres.shape[1]], floating=False)
    check_tensor(adjacent, "adjacent", ["P", "P"], dtypes=(torch.bool,))
    if int(part_id.max()) >= adjacent.shape[0] or int(part_id.min()) < 0:
        raise ValueError(f"part_id: values must lie in [0, {adjacent.shape[0]})")
    return _collision_pairs(centres, radii, part_id, adjacent, float(margin))


def _collision_pairs(centres, radii, part_id, adjacent, margin):
    B = centres.shape[0]
    P = adjacent.shape[0]
    dev = centres.device
    d = torch.cdist(centres, centres)  # (B, S, S)
    lim = radii.unsqueeze(-1) + radii.unsqueeze(-2) - margin
    pid = part_id.to(dev)
    exempt = adjacent.to(dev)[pid][:, pid]  # (S, S)
    hit = (d < lim) & ~exempt
    # reduce sphere pairs to part pairs
    onehot = torch.nn.functional.one_hot(pid, P).to(centres.dtype)  # (S, P)
    counts = onehot.T @ hit.to(centres.dtype) @ onehot  # (B, P, P)
    return counts > 0


def collisions(
    centres: torch.Tensor, radii: torch.Tensor, part_id: torch.Tensor, adjacent: torch.Tensor, margin: float = 0.0
) -> torch.Tensor:
    """``(B,)`` bool: the body has at least one limb-limb collision (see :func:`collision_pairs`).

    Used to reject kinematically possible but physically impossible solutions.
    """
    return collision_pairs(centres, radii, part_id, adjacent, margin).flatten(1).any(1)
