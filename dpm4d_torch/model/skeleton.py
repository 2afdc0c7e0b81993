"""Part trees (skeletons) of the mixture-of-parts models, read from ``configs/skeleton/``.

A skeleton is data: ``configs/skeleton/<name>.yaml`` names the parts of a model, the parent
of each (the tree of equation 2's relational graph G = (V, E)), its side, the left/right
flip pairs, and how part points are made from dataset joints (``from_joints``: each part a
weighted mean of joints, e.g. the 26-part model's midpoints) and how evaluation joints are
read back from parts (``to_joints``; ``null`` where the model has no part for that joint,
e.g. the 10-part model's elbows and knees, which come from kinematics).
The dataset joint sets (names, order, evaluation group) are
``configs/skeleton/joint_sets/<dataset>.yaml`` (``cad60``: 15 joints, ``parse``: 14).

The YAML is flattened once, at load time, into index tuples (parents, children, depth
levels for a by-depth message schedule, the flip permutation) and float64 weight matrices;
the functions then only see tensors.

Example:
    >>> sk = load_skeleton("parse26")
    >>> sk.num_parts, sk.parents[:4]
    (26, (-1, 0, 1, 2))
    >>> joints = torch.zeros(1, 15, 2)
    >>> sk.part_points(joints, "cad60").shape
    torch.Size([1, 26, 2])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Mapping, Sequence

import torch
import yaml

from dpm4d_torch._validation import check_in, check_tensor
from dpm4d_torch.paths import config_dir

__all__ = [
    "SKELETON_DIR",
    "JointSet",
    "Skeleton",
    "load_joint_set",
    "load_skeleton",
    "part_points",
    "joints_from_parts",
    "flip_points",
]

SKELETON_DIR = config_dir() / "skeleton"
JOINT_SET_DIR = SKELETON_DIR / "joint_sets"
_SIDES = ("left", "right", "center")
_WEIGHT_TOL = 1e-9


# ----------------------------------------------------------------------------------------
# Joint sets (dataset joints)
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class JointSet:
    """The joints a dataset annotates.

    Attributes:
        name: ``"cad60"`` or ``"parse"`` (the YAML file's stem).
        names: joint names in the dataset's order, ``(J,)``.
        groups: per joint, its evaluation column (``"head"``, ``"shoulder"``, ``"elbow"``,
            ``"wrist"``, ``"hip"``, ``"knee"``, ``"ankle"``) or ``None`` (not evaluated).
        bones: pairs of 0-based joint indices joined by a line in the pictures.
    """

    name: str
    names: tuple[str, ...]
    groups: tuple[str | None, ...]
    bones: tuple[tuple[int, int], ...] = ()

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, joint: str) -> int:
        """0-based index of ``joint`` (``ValueError`` naming the set if unknown)."""
        try:
            return self.names.index(joint)
        except ValueError:
            raise ValueError(f"joint set {self.name!r}: unknown joint {joint!r}; known: {self.names}") from None


def _read_yaml(path: Path) -> dict:
    try:
        with open(path, "r", encoding="utf-8") as f:
            data = yaml.safe_load(f)
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _resolve(name_or_path: str | Path, folder: Path, what: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ValueError(f"{what}: no such file: {p}")
        return p
    cand = folder / f"{name_or_path}.yaml"
    if not cand.is_file():
        known = sorted(q.stem for q in folder.glob("*.yaml"))
        raise ValueError(f"{what}: unknown name {str(name_or_path)!r}; known in {folder}: {known}")
    return cand


@lru_cache(maxsize=None)
def _load_joint_set_cached(path: str) -> JointSet:
    p = Path(path)
    data = _read_yaml(p)
    joints = data.get("joints")
    if not isinstance(joints, list) or not joints:
        raise ValueError(f"{p}: field 'joints' must be a non-empty list")
    names, groups = [], []
    for i, j in enumerate(joints):
        if not isinstance(j, dict) or not isinstance(j.get("name"), str):
            raise ValueError(f"{p}: joints[{i}]: expected a mapping with a string 'name'")
        if j["name"] in names:
            raise ValueError(f"{p}: joints[{i}].name: duplicate joint {j['name']!r}")
        g = j.get("group")
        if g is not None and not isinstance(g, str):
            raise ValueError(f"{p}: joints[{i}].group: expected a string or null, got {g!r}")
        names.append(j["name"])
        groups.append(g)
    bones = []
    for i, b in enumerate(data.get("bones") or []):
        if not isinstance(b, list) or len(b) != 2 or any(q not in names for q in b):
            raise ValueError(f"{p}: bones[{i}]: expected a pair of joint names from 'joints', got {b!r}")
        bones.append((names.index(b[0]), names.index(b[1])))
    return JointSet(name=str(data.get("name", p.stem)), names=tuple(names), groups=tuple(groups), bones=tuple(bones))


def load_joint_set(name_or_path: str | Path) -> JointSet:
    """Load a dataset joint set: ``"cad60"``, ``"parse"`` or a path to such a YAML file."""
    return _load_joint_set_cached(str(_resolve(name_or_path, JOINT_SET_DIR, "joint set").resolve()))


# ----------------------------------------------------------------------------------------
# Skeleton
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Skeleton:
    """A model's part tree and its mappings to dataset joints (flattened, immutable).

    Attributes:
        name: skeleton name (``parse26``, ``buffy18``, ``dpm14``, ``dpm10``).
        part_names: ``(P,)`` part names; part ``k`` is the model's ``k``-th part.
        parents: ``(P,)`` 0-based parent index, ``-1`` for the root (part 0); every parent
            precedes its children (``parents[k] < k``), as in the published models.
        sides: ``(P,)`` ``"left"``, ``"right"`` or ``"center"`` (the person's own side).
        children: per part, the tuple of its children, ascending.
        depth: ``(P,)`` depth in the tree (root 0).
        levels: parts grouped by depth, ``levels[d]`` = parts at depth ``d`` (ascending);
            messages of equation 4 can be passed for a whole level at once, deepest first.
        flip: ``(P,)`` permutation swapping each left part with its right twin (identity on
            centre parts); ``flip[flip[k]] == k``.
        from_joints: dataset name -> ``(P, J)`` float64 weights, rows summing to 1.
        to_joints: dataset name -> ``(J, P)`` float64 weights; rows of joints the model
            has no part for are all zero and flagged in ``joint_available``.
        joint_available: dataset name -> ``(J,)`` bool.
        source: the YAML file it was read from.
    """

    name: str
    part_names: tuple[str, ...]
    parents: tuple[int, ...]
    sides: tuple[str, ...]
    children: tuple[tuple[int, ...], ...]
    depth: tuple[int, ...]
    levels: tuple[tuple[int, ...], ...]
    flip: tuple[int, ...]
    from_joints: Mapping[str, torch.Tensor]
    to_joints: Mapping[str, torch.Tensor]
    joint_available: Mapping[str, torch.Tensor]
    source: Path | None = field(default=None)

    @property
    def num_parts(self) -> int:
        return len(self.part_names)

    def parents_tensor(self, device: torch.device | str | None = None) -> torch.Tensor:
        """``(P,)`` int64 parents (``-1`` for the root)."""
        return torch.tensor(self.parents, dtype=torch.long, device=device)

    def flip_tensor(self, device: torch.device | str | None = None) -> torch.Tensor:
        """``(P,)`` int64 left/right flip permutation."""
        return torch.tensor(self.flip, dtype=torch.long, device=device)

    def index(self, part: str) -> int:
        """0-based index of the part named ``part``."""
        try:
            return self.part_names.index(part)
        except ValueError:
            raise ValueError(f"skeleton {self.name!r}: unknown part {part!r}; parts: {self.part_names}") from None

    def parts_for_joints(self, joints: Sequence[str], target: str = "cad60") -> tuple[str, ...]:
        """The names of the parts that ``to_joints[target]`` maps to any of the dataset joints
        ``joints`` (e.g. ``["LEFT_HAND", "RIGHT_HAND"]`` -> dpm10's hands, dpm14's wrists), in
        part order. ``ValueError`` naming an unknown joint or target."""
        if target not in self.to_joints:
            raise ValueError(f"skeleton {self.name!r}: no joint mapping to {target!r}; known: {sorted(self.to_joints)}")
        js = load_joint_set(target)
        rows = [js.index(j) for j in joints]
        w = self.to_joints[target][rows]
        return tuple(n for k, n in enumerate(self.part_names) if bool((w[:, k] != 0).any()))

    def part_points(self, joints: torch.Tensor, source: str = "cad60") -> torch.Tensor:
        """Part points from dataset joints; see :func:`part_points`."""
        return part_points(self, joints, source)

    def joints_from_parts(self, parts: torch.Tensor, target: str = "cad60") -> torch.Tensor:
        """Evaluation joints from part points; see :func:`joints_from_parts`."""
        return joints_from_parts(self, parts, target)

    def flip_points(self, points: torch.Tensor, width: int | float) -> torch.Tensor:
        """Mirror part points left-right; see :func:`flip_points`."""
        return flip_points(self, points, width)


def _weight(value: object, where: str) -> Fraction:
    if isinstance(value, bool):
        raise ValueError(f"{where}: weight must be a number or 'a/b', got {value!r}")
    if isinstance(value, int):
        return Fraction(value)
    if isinstance(value, float):
        return Fraction(value)
    if isinstance(value, str):
        try:
            return Fraction(value.strip())
        except (ValueError, ZeroDivisionError):
            pass
    raise ValueError(f"{where}: weight must be a number or 'a/b', got {value!r}")


def _weights_table(
    table: object,
    rows: tuple[str, ...],
    cols: tuple[str, ...],
    where: str,
    row_kind: str,
    col_kind: str,
    allow_null: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Parse {row name: {col name: weight} | null} into a (R, C) float64 matrix + row mask."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a mapping of {row_kind} -> {{{col_kind}: weight}}")
    unknown = [r for r in table if r not in rows]
    if unknown:
        raise ValueError(f"{where}: unknown {row_kind} {unknown[0]!r}; expected one of {rows}")
    missing = [r for r in rows if r not in table]
    if missing:
        raise ValueError(f"{where}: no entry for {row_kind} {missing[0]!r} (write null if it has none)")
    w = torch.zeros(len(rows), len(cols), dtype=torch.float64)
    ok = torch.zeros(len(rows), dtype=torch.bool)
    for r, entry in table.items():
        i = rows.index(r)
        if entry is None:
            if not allow_null:
                raise ValueError(f"{where}.{r}: null is not allowed here (every part needs a point)")
            continue
        if not isinstance(entry, dict) or not entry:
            raise ValueError(f"{where}.{r}: expected a non-empty mapping {{{col_kind}: weight}}, got {entry!r}")
        total = Fraction(0)
        for c, val in entry.items():
            if c not in cols:
                raise ValueError(f"{where}.{r}: unknown {col_kind} {c!r}; expected one of {cols}")
            f = _weight(val, f"{where}.{r}.{c}")
            if f <= 0:
                raise ValueError(f"{where}.{r}.{c}: weight must be positive, got {val!r}")
            total += f
            w[i, cols.index(c)] = float(f)
        if abs(float(total) - 1.0) > _WEIGHT_TOL:
            raise ValueError(f"{where}.{r}: weights sum to {float(total)!r}, expected 1")
        ok[i] = True
    return w, ok


@lru_cache(maxsize=None)
def _load_skeleton_cached(path: str) -> Skeleton:
    p = Path(path)
    data = _read_yaml(p)
    name = data.get("name", p.stem)
    parts = data.get("parts")
    if not isinstance(parts, list) or not parts:
        raise ValueError(f"{p}: field 'parts' must be a non-empty list")
    names: list[str] = []
    for k, part in enumerate(parts):
        if not isinstance(part, dict) or not isinstance(part.get("name"), str):
            raise ValueError(f"{p}: parts[{k}]: expected a mapping with a string 'name'")
        if part["name"] in names:
            raise ValueError(f"{p}: parts[{k}].name: duplicate part {part['name']!r}")
        names.append(part["name"])
    names_t = tuple(names)
    parents: list[int] = []
    sides: list[str] = []
    for k, part in enumerate(parts):
        par = part.get("parent", "<missing>")
        if par == "<missing>":
            raise ValueError(f"{p}: parts[{k}].parent: missing (write null for the root)")
        if par is None:
            if k != 0:
                raise ValueError(f"{p}: parts[{k}].parent: only the first part may be the root (null); "
                                 f"the parents do not form a single tree")
            parents.append(-1)
        else:
            if par not in names_t:
                raise ValueError(f"{p}: parts[{k}].parent: unknown part {par!r}")
            j = names_t.index(par)
            if j >= k:
                raise ValueError(
                    f"{p}: parts[{k}].parent: {par!r} does not precede {names_t[k]!r}; parents must be "
                    f"listed before their children (otherwise the parents may not form a tree)"
                )
            parents.append(j)
        if k == 0 and par is not None:
            raise ValueError(f"{p}: parts[0].parent: the first part is the root; expected null, got {par!r}")
        side = part.get("side")
        if side not in _SIDES:
            raise ValueError(f"{p}: parts[{k}].side: expected one of {_SIDES}, got {side!r}")
        sides.append(side)

    P = len(names_t)
    children = tuple(tuple(c for c in range(P) if parents[c] == k) for k in range(P))
    depth: list[int] = []
    for k in range(P):
        depth.append(0 if parents[k] < 0 else depth[parents[k]] + 1)
    levels = tuple(tuple(k for k in range(P) if depth[k] == d) for d in range(max(depth) + 1))

    # Flip pairs.
    flip = list(range(P))
    pairs = data.get("flip_pairs") or []
    if not isinstance(pairs, list):
        raise ValueError(f"{p}: field 'flip_pairs' must be a list of [left, right] name pairs")
    seen: set[int] = set()
    for i, pair in enumerate(pairs):
        if not isinstance(pair, list) or len(pair) != 2:
            raise ValueError(f"{p}: flip_pairs[{i}]: expected a pair [name, name], got {pair!r}")
        for q in pair:
            if q not in names_t:
                raise ValueError(f"{p}: flip_pairs[{i}]: unknown part {q!r}")
        a, b = names_t.index(pair[0]), names_t.index(pair[1])
        if a in seen or b in seen or a == b:
            raise ValueError(f"{p}: flip_pairs[{i}]: part appears in more than one pair (or twice): {pair!r}")
        if {sides[a], sides[b]} != {"left", "right"}:
            raise ValueError(f"{p}: flip_pairs[{i}]: {pair!r} must be one left and one right part")
        seen.update((a, b))
        flip[a], flip[b] = b, a
    for k in range(P):
        if sides[k] != "center" and k not in seen:
            raise ValueError(f"{p}: flip_pairs: {sides[k]} part {names_t[k]!r} has no twin")
    for k in range(1, P):
        if flip[parents[k]] != parents[flip[k]]:
            raise ValueError(f"{p}: flip_pairs: flipping does not preserve the tree at part {names_t[k]!r}")

    # Joint mappings.
    frm, to, avail = {}, {}, {}
    from_tab = data.get("from_joints", {})
    to_tab = data.get("to_joints", {})
    if not isinstance(from_tab, dict) or not isinstance(to_tab, dict):
        raise ValueError(f"{p}: fields 'from_joints' and 'to_joints' must be mappings dataset -> table")
    for ds, tab in from_tab.items():
        js = load_joint_set(ds) if (JOINT_SET_DIR / f"{ds}.yaml").is_file() else None
        if js is None:
            raise ValueError(f"{p}: from_joints.{ds}: unknown joint set {ds!r} (no {JOINT_SET_DIR / (str(ds) + '.yaml')})")
        w, _ = _weights_table(tab, names_t, js.names, f"{p}: from_joints.{ds}", "part", "joint", False)
        frm[ds] = w
    for ds, tab in to_tab.items():
        js = load_joint_set(ds) if (JOINT_SET_DIR / f"{ds}.yaml").is_file() else None
        if js is None:
            raise ValueError(f"{p}: to_joints.{ds}: unknown joint set {ds!r} (no {JOINT_SET_DIR / (str(ds) + '.yaml')})")
        w, ok = _weights_table(tab, js.names, names_t, f"{p}: to_joints.{ds}", "joint", "part", True)
        to[ds] = w
        avail[ds] = ok
    return Skeleton(
        name=str(name),
        part_names=names_t,
        parents=tuple(parents),
        sides=tuple(sides),
        children=children,
        depth=tuple(depth),
        levels=levels,
        flip=tuple(flip),
        from_joints=MappingProxyType(frm),
        to_joints=MappingProxyType(to),
        joint_available=MappingProxyType(avail),
        source=p,
    )


def load_skeleton(name_or_path: str | Path) -> Skeleton:
    """Load a skeleton: a name in ``configs/skeleton/`` (``"parse26"``, ``"buffy18"``,
    ``"dpm14"``, ``"dpm10"``) or a path to a YAML file of the same layout.

    Raises:
        ValueError: unknown name, missing file, or a file whose parents do not form a tree
            (listed parents-first, single root first), unknown part or joint names, weights
            not summing to 1, unpaired left/right parts; the message names file and field.
    """
    if isinstance(name_or_path, Skeleton):  # convenience: pass-through
        return name_or_path
    return _load_skeleton_cached(str(_resolve(name_or_path, SKELETON_DIR, "skeleton").resolve()))


# ----------------------------------------------------------------------------------------
# Functions
# ----------------------------------------------------------------------------------------
def _weighted_mean(w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """out[n, r] = sum_c w[r, c] x[n, c]; NaN where a contributing (w != 0) input is not finite.

    Inputs with weight 0 never contaminate the result (0 * NaN is avoided).
    """
    w = w.to(device=x.device, dtype=x.dtype)
    finite = torch.isfinite(x).all(dim=-1)  # (N, C)
    x0 = torch.where(finite.unsqueeze(-1), x, torch.zeros((), dtype=x.dtype, device=x.device))
    out = torch.einsum("rc,ncd->nrd", w, x0)
    bad = ((w != 0).to(x.dtype) @ (~finite).to(x.dtype).transpose(0, 1)).transpose(0, 1) > 0  # (N, R)
    return out.masked_fill(bad.unsqueeze(-1), float("nan"))


def part_points(skeleton: Skeleton | str, joints: torch.Tensor, source: str = "cad60") -> torch.Tensor:
    """Part points as weighted means of dataset joints (the midpoints of the 26-part model).

    Args:
        skeleton: a :class:`Skeleton` or its name.
        joints: ``(N, J, D)`` floating, the dataset's joints in its order (``J = 15`` for
            ``cad60``, 14 for ``parse``), any coordinates (pixels ``D = 2``, mm ``D = 3``).
            Non-finite entries mark missing joints.
        source: the joint set, ``"cad60"`` or ``"parse"`` (a key of the skeleton's
            ``from_joints``).

    Returns:
        ``(N, P, D)``, same dtype/device; a part is NaN if a joint it uses is missing.
    """
    sk = load_skeleton(skeleton)
    check_in(source, "source", tuple(sk.from_joints))
    w = sk.from_joints[source]
    check_tensor(joints, "joints", ["N", w.shape[1], "D"], floating=True)
    return _weighted_mean(w, joints)


def joints_from_parts(skeleton: Skeleton | str, parts: torch.Tensor, target: str = "cad60") -> torch.Tensor:
    """Evaluation joints from part points (inverse direction of :func:`part_points`).

    Args:
        skeleton: a :class:`Skeleton` or its name.
        parts: ``(N, P, D)`` floating part points (e.g. detected box centres, pixels).
        target: joint set to produce, ``"cad60"`` or ``"parse"``.

    Returns:
        ``(N, J, D)``; joints the model has no part for (``skeleton.joint_available[target]``
        False, e.g. elbows and knees of ``dpm10``) are NaN.
    """
    sk = load_skeleton(skeleton)
    check_in(target, "target", tuple(sk.to_joints))
    check_tensor(parts, "parts", ["N", sk.num_parts, "D"], floating=True)
    out = _weighted_mean(sk.to_joints[target], parts)
    avail = sk.joint_available[target].to(parts.device)
    return out.masked_fill(~avail.view(1, -1, 1), float("nan"))


def flip_points(skeleton: Skeleton | str, points: torch.Tensor, width: int | float) -> torch.Tensor:
    """Mirror part points about the vertical image axis and swap left/right parts.

    Args:
        skeleton: a :class:`Skeleton` or its name.
        points: ``(N, P, D)`` with ``D >= 1``, ``x`` first, 0-based pixels.
        width: image width ``W`` in pixels; ``x' = W - 1 - x`` (pixel centres mirror onto
            pixel centres).

    Returns:
        ``(N, P, D)``: ``out[:, k] = mirrored(points[:, flip[k]])``.
    """
    sk = load_skeleton(skeleton)
    check_tensor(points, "points", ["N", sk.num_parts, "D"], floating=True)
    out = points[:, list(sk.flip)].clone()
    out[..., 0] = (width - 1) - out[..., 0]
    return out
