"""The polisphere layout: parts, sphere counts and radii as a :class:`PolisphereSpec` of linear weights on the joints (paper §2.4)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import torch

from dpm4d_torch.io import load_yaml
from dpm4d_torch.joints import CAD60_JOINT_NAMES
from dpm4d_torch.paths import config_dir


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


def polisphere_layout_path() -> Path:
    """``configs/body/polisphere.yaml``: the body's polisphere layout (parts, sphere counts,
    radii), read by inference and the synthetic generator alike (:func:`load_polisphere_layout`)."""
    return config_dir() / "body" / "polisphere.yaml"


def _cad60_joint_names() -> tuple[str, ...]:
    return CAD60_JOINT_NAMES


def load_polisphere_layout(path: str | os.PathLike | None = None) -> dict:
    """The polisphere layout mapping (parts -> chains) of ``path`` (default
    ``configs/body/polisphere.yaml``), for :func:`polisphere_spec` / :func:`body_polisphere_spec`.

    Raises:
        ValueError: a missing file, not YAML or not a mapping (the message names the file).

    Example:
        >>> sorted(load_polisphere_layout())[:3]
        ['head', 'left_foot', 'left_forearm']
    """
    p = Path(path) if path is not None else polisphere_layout_path()
    if not p.is_file():
        raise ValueError(f"path: no such file: {p}")
    data = load_yaml(p)
    if not isinstance(data, Mapping):
        raise ValueError(f"{p}: expected a mapping of body parts to sphere chains")
    return dict(data)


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
            ``configs/body/polisphere.yaml``, :func:`load_polisphere_layout`):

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
        path: the YAML file (e.g. ``configs/body/polisphere.yaml`` with ``key=None``).
        key: the block holding the layout (None: the whole file).
        radii, height, joint_names: as :func:`polisphere_spec`.

    Raises:
        ValueError: the file is missing, not YAML, lacks ``key``, or the block is invalid
            (the message names the file).
    """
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
