"""The articulated body: a rigid torso carrying four 6-joint DH limbs (paper §2.4-2.5).

Conventions (``configs/body/default.yaml`` holds the numbers):

* Camera frame: mm, x right, y down, z forward (ARCHITECTURE.md).
* Torso frame: origin = the CAD-60 ``TORSO`` joint; x = the person's **left**, y = towards
  the feet, z = from the chest to the back. ``root (B, 4, 4)`` maps torso coordinates to
  camera coordinates; the identity is an upright person facing the camera, whose left is
  on the image right. ``LEFT``/``RIGHT`` always mean the person's own sides (the CAD-60
  caveat about NITE mirroring is the data reader's business, not the body model's).
* Limbs, in this order everywhere: ``left_arm, right_arm, left_leg, right_leg``; joint
  angles ``q (B, 4, 6)`` rad. Each limb's base frame (frame 0 of its DH chain) sits at the
  shoulder / hip with x0 down, y0 = the person's left, z0 forward (joint-1 axis): q1 =
  abduction, q2 = flexion, q3 = elbow / knee, q4..q6 = the spherical wrist / ankle.
* Which DH frame is which joint (see :mod:`dpm4d_torch.kinematics.dh`): frame 0 (= frame 1
  origin) = shoulder / hip, **frame 2 origin = elbow / knee**, frame 3 origin = wrist /
  ankle centre, **frame 6 origin = hand / foot** (equal to the wrist centre when d6 = 0,
  the default).
* Swivel ``(B, 4)`` rad: a DH chain of this structure keeps the elbow in the plane through
  its base z axis and the hand; a human arm can also turn the elbow about the
  shoulder-hand line. The swivel rotates the whole posed chain about the line from its base
  origin to its end effector (positive = right-handed about base->end), keeping the hand
  fixed. Swivel 0 is the plain DH pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from dpm4d_torch._validation import check_finite, check_int, check_positive, check_tensor, check_transform
from dpm4d_torch.kinematics.dh import _forward_kinematics
from dpm4d_torch.io import load_yaml
from dpm4d_torch.joints import CAD60_JOINT_NAMES
from dpm4d_torch.kinematics.dh import limb_chains
from dpm4d_torch.paths import config_dir

__all__ = ["LIMBS", "BodyModel", "load_body", "axis_angle_matrix", "apply_swivel"]

#: The four limbs, in the order of every ``(..., 4, ...)`` axis.
LIMBS = ("left_arm", "right_arm", "left_leg", "right_leg")
_KIND = ("arm", "arm", "leg", "leg")
_SIDE = ("left", "right", "left", "right")


def axis_angle_matrix(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' rotation: ``axis (..., 3)`` unit vectors, ``angle (...)`` rad -> ``(..., 3, 3)``."""
    x, y, z = axis.unbind(-1)
    c, s = torch.cos(angle), torch.sin(angle)
    t = 1 - c
    rows = [
        torch.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s], -1),
        torch.stack([y * x * t + z * s, c + y * y * t, y * z * t - x * s], -1),
        torch.stack([z * x * t - y * s, z * y * t + x * s, c + z * z * t], -1),
    ]
    return torch.stack(rows, -2)


def apply_swivel(frames: torch.Tensor, swivel: torch.Tensor) -> torch.Tensor:
    """Turn posed chain frames about the base -> end-effector line.

    Args:
        frames: ``(..., 7, 4, 4)`` DH frames 0..6 in the limb's base frame (mm).
        swivel: ``(...)`` rad.

    Returns:
        ``(..., 7, 4, 4)``: ``R(u, swivel) · frames`` with ``u`` the unit vector from the
        base origin to frame 6's origin (the axis is undefined when the end effector is at
        the base; the frames are then left unturned).
    """
    end = frames[..., 6, :3, 3]
    n = end.norm(dim=-1, keepdim=True)
    ok = n > 1e-9 * (1 + frames[..., :3, 3].norm(dim=-1).amax(-1, keepdim=True))
    u = torch.where(ok, end / torch.where(ok, n, torch.ones_like(n)), torch.zeros_like(end))
    ang = torch.where(ok[..., 0], swivel, torch.zeros_like(swivel))
    R = axis_angle_matrix(u, ang)
    out = frames.clone()
    out[..., :3, :] = R.unsqueeze(-3) @ frames[..., :3, :]
    return out


def _vec(x: Any, name: str, n: int = 3) -> list[float]:
    if not isinstance(x, (list, tuple)) or len(x) != n:
        raise ValueError(f"{name}: expected a list of {n} numbers, got {x!r}")
    try:
        return [float(v) for v in x]
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers, got {x!r}") from None


def _get(cfg: dict, key: str, where: str) -> Any:
    if key not in cfg:
        raise ValueError(f"{where}: missing key {key!r}")
    return cfg[key]


@dataclass(frozen=True)
class BodyModel:
    """One subject's body: proportions, DH limbs, limits and polisphere radii (float64 data).

    Build it with :func:`load_body` (from ``configs/body/<name>.yaml``) or
    :meth:`BodyModel.from_config`. All stored tensors are float64 on the CPU; the methods
    cast them to the dtype/device of their inputs.

    Attributes:
        name: the config's name.
        height: subject height, mm.
        neck: ``(3,)`` torso-frame neck position, mm.
        head_from_neck: ``(3,)`` head minus neck in the (unturned) head frame, mm.
        bases: ``(4, 4, 4)`` each limb's base frame in the torso frame (origin = shoulder/hip).
        limb_lengths: ``(4, 2)`` ``[a2, a3]`` per limb, mm.
        end_offset: ``(4,)`` d6 per limb, mm.
        dh_template: ``(6, 4)`` DH rows with ``nan`` at a2, a3, d6 (angles rad).
        limits: ``(4, 6, 2)`` joint limits ``[low, high]`` rad.
        natural: ``(4, 6, 2)`` natural sampling ranges rad (inside ``limits``).
        swivel_limits, swivel_natural: ``(4, 2)`` rad.
        radii: articulation radii, mm (keys as in the YAML).
        spheres_per_link: polisphere spheres per link (including both ends).
        surface_offset: mm behind the observed depth surface of each joint lifted from
            depth, by CAD-60 name (missing names: 0).
        joint_order: the 15 joint names of ``pose``'s output (config ``joint_order``; default
            the CAD-60 order, :data:`dpm4d_torch.joints.CAD60_JOINT_NAMES`);
            ``limb_joints (4, 3)`` their indices per limb.
    """

    name: str
    height: float
    neck: torch.Tensor
    head_from_neck: torch.Tensor
    bases: torch.Tensor
    limb_lengths: torch.Tensor
    end_offset: torch.Tensor
    dh_template: torch.Tensor
    limits: torch.Tensor
    natural: torch.Tensor
    swivel_limits: torch.Tensor
    swivel_natural: torch.Tensor
    radii: dict = field(default_factory=dict)
    spheres_per_link: int = 5
    joint_order: tuple = ()
    limb_joints: torch.Tensor = None  # type: ignore[assignment]
    surface_offset: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @staticmethod
    def from_config(cfg: dict, height: float | None = None, where: str = "body config") -> "BodyModel":
        """Build from a parsed YAML mapping (``configs/body/default.yaml`` layout).

        Args:
            cfg: the mapping.
            height: subject height in mm, overriding ``cfg['height']``.
            where: file name for error messages.

        Raises:
            ValueError: a missing or malformed key (named with ``where``).
        """
        if not isinstance(cfg, dict):
            raise ValueError(f"{where}: expected a mapping, got {type(cfg).__name__}")
        h = float(check_positive(float(height if height is not None else _get(cfg, "height", where)), "height"))
        f64 = torch.float64
        neck = torch.tensor(_vec(_get(cfg, "neck", where), f"{where}: neck"), dtype=f64) * h
        head = torch.tensor(_vec(_get(cfg, "head_from_neck", where), f"{where}: head_from_neck"), dtype=f64) * h
        rot = torch.tensor([_vec(r, f"{where}: base_rotation row") for r in _get(cfg, "base_rotation", where)], dtype=f64)
        if rot.shape != (3, 3) or not torch.allclose(rot.T @ rot, torch.eye(3, dtype=f64), atol=1e-9) or torch.det(rot) < 0:
            raise ValueError(f"{where}: base_rotation must be a proper 3x3 rotation, got {rot.tolist()}")
        bases, lengths, d6 = [], [], []
        shoulders, hips = _get(cfg, "shoulders", where), _get(cfg, "hips", where)
        ll, eo = _get(cfg, "limb_lengths", where), _get(cfg, "end_offset", where)
        for limb, kind, side in zip(LIMBS, _KIND, _SIDE):
            pts = shoulders if kind == "arm" else hips
            p = torch.tensor(_vec(_get(pts, side, f"{where}: {'shoulders' if kind == 'arm' else 'hips'}"),
                                  f"{where}: {limb} base"), dtype=f64) * h
            T = torch.eye(4, dtype=f64)
            T[:3, :3], T[:3, 3] = rot, p
            bases.append(T)
            a = _vec(_get(ll, kind, f"{where}: limb_lengths"), f"{where}: limb_lengths.{kind}", 2)
            if min(a) <= 0:
                raise ValueError(f"{where}: limb_lengths.{kind} must be positive, got {a}")
            lengths.append([a[0] * h, a[1] * h])
            d6.append(float(_get(eo, kind, f"{where}: end_offset")) * h)
        dh_rows = _get(cfg, "dh", where)
        if not isinstance(dh_rows, list) or len(dh_rows) != 6:
            raise ValueError(f"{where}: dh must have 6 rows [theta_offset, d, a, alpha], got {dh_rows!r}")
        tmpl = torch.zeros(6, 4, dtype=f64)
        for i, row in enumerate(dh_rows):
            if not isinstance(row, list) or len(row) != 4:
                raise ValueError(f"{where}: dh row {i + 1} must have 4 entries, got {row!r}")
            for j, v in enumerate(row):
                if isinstance(v, str):
                    want = {(1, 2): "a2", (2, 2): "a3", (5, 1): "d6"}.get((i, j))
                    if v != want:
                        raise ValueError(f"{where}: dh row {i + 1} column {j + 1}: unexpected symbol {v!r}")
                    tmpl[i, j] = float("nan")
                else:
                    tmpl[i, j] = math.radians(float(v)) if j in (0, 3) else float(v)
        lim = _angle_table(_get(cfg, "limits", where), f"{where}: limits")
        nat = _angle_table(_get(cfg, "natural", where), f"{where}: natural")
        if bool(((nat[..., 0] < lim[..., 0] - 1e-12) | (nat[..., 1] > lim[..., 1] + 1e-12)).any()):
            raise ValueError(f"{where}: natural ranges must lie inside limits")
        sw_l = _kind_ranges(_get(cfg, "swivel_limits", where), f"{where}: swivel_limits")
        sw_n = _kind_ranges(_get(cfg, "swivel_natural", where), f"{where}: swivel_natural")
        radii = {str(k): float(v) * h for k, v in dict(_get(cfg, "radii", where)).items()}
        order = tuple(str(n) for n in cfg.get("joint_order", CAD60_JOINT_NAMES))
        if len(order) != 15:
            raise ValueError(f"{where}: joint_order must list the 15 CAD-60 joints, got {len(order)}")
        lj = []
        limbs_cfg = _get(cfg, "limbs", where)
        for limb in LIMBS:
            names = _get(limbs_cfg, limb, f"{where}: limbs")
            try:
                lj.append([order.index(n) for n in names])
            except ValueError:
                raise ValueError(f"{where}: limbs.{limb} names a joint not in joint_order: {names}") from None
        so = cfg.get("surface_offset", {}) or {}
        if not isinstance(so, dict) or any(k not in order for k in so):
            raise ValueError(f"{where}: surface_offset must map joint names of joint_order to numbers")
        surface = {str(k): float(v) * h for k, v in so.items()}
        return BodyModel(
            surface_offset=surface,
            name=str(cfg.get("name", "body")), height=h, neck=neck, head_from_neck=head,
            bases=torch.stack(bases), limb_lengths=torch.tensor(lengths, dtype=f64),
            end_offset=torch.tensor(d6, dtype=f64), dh_template=tmpl, limits=lim, natural=nat,
            swivel_limits=sw_l, swivel_natural=sw_n, radii=radii,
            spheres_per_link=int(cfg.get("spheres_per_link", 5)), joint_order=order,
            limb_joints=torch.tensor(lj, dtype=torch.long),
        )

    def with_limb_lengths(self, lengths: torch.Tensor) -> "BodyModel":
        """The same body with other link lengths ``(4, 2)`` ``[a2, a3]`` mm (e.g. estimated per subject)."""
        lengths = check_tensor(lengths, "lengths", [4, 2], floating=True)
        check_finite(lengths, "lengths")
        if bool((lengths <= 0).any()):
            raise ValueError("lengths: link lengths must be positive mm")
        return replace(self, limb_lengths=lengths.detach().to(torch.float64).cpu().clone())

    # ------------------------------------------------------------------ tables
    def dh_tables(self, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None) -> torch.Tensor:
        """``(4, 6, 4)`` DH tables ``[theta_offset, d, a, alpha]`` of the four limbs (mm, rad)."""
        t = self.dh_template.unsqueeze(0).repeat(4, 1, 1)
        t[:, 1, 2] = self.limb_lengths[:, 0]
        t[:, 2, 2] = self.limb_lengths[:, 1]
        t[:, 5, 1] = self.end_offset
        return t.to(dtype=dtype, device=device)

    def chains(self, dtype: torch.dtype = torch.float64) -> tuple:
        """The four limbs as ``pytorch_kinematics.SerialChain`` (``LIMBS`` order) built from
        :meth:`dh_tables` (:func:`~dpm4d_torch.kinematics.dh.limb_chains`, cached); frame names
        ``{limb}_frame0 .. {limb}_frame6`` (frame 2 the elbow / knee, 3 the wrist / ankle centre)."""
        return limb_chains(self.dh_tables(dtype), LIMBS)

    def base_frames(self, root: torch.Tensor) -> torch.Tensor:
        """Each limb's base frame in the camera frame: ``root (B, 4, 4)`` -> ``(B, 4, 4, 4)``."""
        root = check_transform(root, "root")
        return root.unsqueeze(1) @ self.bases.to(root)

    def neutral_q(self, batch: int = 1, dtype: torch.dtype = torch.float64, device=None) -> torch.Tensor:
        """The neutral pose ``(batch, 4, 6)``: all joints 0 (limbs hanging, wrists off singularity)."""
        return torch.zeros(batch, 4, 6, dtype=dtype, device=device)

    def sample_q(
        self, n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float64, natural: bool = True
    ) -> torch.Tensor:
        """Random limb angles ``(n, 4, 6)`` rad, uniform in the natural ranges (or the limits)."""
        n = check_int(n, "n", minimum=1)
        r = (self.natural if natural else self.limits).to(dtype)
        u = torch.rand(n, 4, 6, generator=generator, dtype=dtype)
        return r[..., 0] + u * (r[..., 1] - r[..., 0])

    def sample_swivel(
        self, n: int, generator: torch.Generator | None = None, dtype: torch.dtype = torch.float64, natural: bool = True
    ) -> torch.Tensor:
        """Random swivel angles ``(n, 4)`` rad, uniform in the natural ranges (or the limits)."""
        n = check_int(n, "n", minimum=1)
        r = (self.swivel_natural if natural else self.swivel_limits).to(dtype)
        u = torch.rand(n, 4, generator=generator, dtype=dtype)
        return r[:, 0] + u * (r[:, 1] - r[:, 0])

    def within_limits(self, q: torch.Tensor, tol: float = 1e-9) -> torch.Tensor:
        """``(B, 4)`` bool: every angle of ``q (B, 4, 6)`` rad within its joint limits.

        Angles are compared after wrapping to ``(-pi, pi]``.
        """
        q = check_tensor(q, "q", ["B", 4, 6], floating=True)
        lim = self.limits.to(q)
        w = torch.remainder(q + math.pi, 2 * math.pi) - math.pi
        return ((w >= lim[..., 0] - tol) & (w <= lim[..., 1] + tol)).all(-1)

    # ------------------------------------------------------------------ posing
    def limb_frames(self, root: torch.Tensor, q: torch.Tensor, swivel: torch.Tensor | None = None) -> torch.Tensor:
        """DH frames 0..6 of every limb in the camera frame.

        Args:
            root: ``(B, 4, 4)`` torso pose in the camera frame (mm), floating.
            q: ``(B, 4, 6)`` joint angles rad, same dtype.
            swivel: ``(B, 4)`` rad or ``None`` (0).

        Returns:
            ``(B, 4, 7, 4, 4)``; ``[:, l, 2, :3, 3]`` is limb ``l``'s elbow/knee,
            ``[:, l, 6, :3, 3]`` its hand/foot (mm, camera frame, y down).
        """
        root, q, swivel = self._check_pose_args(root, q, swivel)
        return self._limb_frames(root, q, swivel)

    def _limb_frames(self, root, q, swivel):
        B = q.shape[0]
        dh = self.dh_tables(q.dtype, q.device)
        local = _forward_kinematics(dh.repeat(B, 1, 1), q.reshape(B * 4, 6)).reshape(B, 4, 7, 4, 4)
        if swivel is not None:
            local = apply_swivel(local, swivel)
        base = root.unsqueeze(1) @ self.bases.to(q)
        return base.unsqueeze(2) @ local

    def pose(
        self,
        root: torch.Tensor,
        q: torch.Tensor,
        head_rotation: torch.Tensor | None = None,
        swivel: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The 15 CAD-60 joints of the posed body (forward kinematics, eqs. 7-8, per limb).

        Args:
            root: ``(B, 4, 4)`` torso pose in the camera frame (mm; torso frame as in the
                module docstring), floating.
            q: ``(B, 4, 6)`` joint angles rad ``[left arm, right arm, left leg, right leg]``.
            head_rotation: ``(B, 3, 3)`` rotation of the head about the neck, in the torso
                frame, or ``None`` (upright).
            swivel: ``(B, 4)`` rad, each limb turned about its base -> end line, or ``None``.

        Returns:
            ``(B, 15, 3)`` mm in the camera frame, CAD-60 order (HEAD NECK TORSO
            LEFT_SHOULDER LEFT_ELBOW RIGHT_SHOULDER RIGHT_ELBOW LEFT_HIP LEFT_KNEE RIGHT_HIP
            RIGHT_KNEE LEFT_HAND RIGHT_HAND LEFT_FOOT RIGHT_FOOT), same dtype as ``q``.

        Example:
            >>> body = load_body("default")
            >>> root = torch.eye(4, dtype=torch.float64).unsqueeze(0); root[0, 2, 3] = 2500.0
            >>> body.pose(root, body.neutral_q(1)).shape
            torch.Size([1, 15, 3])
        """
        root, q, swivel = self._check_pose_args(root, q, swivel)
        if head_rotation is not None:
            head_rotation = check_tensor(head_rotation, "head_rotation", [q.shape[0], 3, 3], floating=True)
            check_finite(head_rotation, "head_rotation")
        frames = self._limb_frames(root, q, swivel)
        return self._assemble(root, frames, head_rotation)

    def _assemble(self, root, frames, head_rotation):
        B = root.shape[0]
        R, t = root[:, :3, :3], root[:, :3, 3]
        neck_l = self.neck.to(root)
        head_off = self.head_from_neck.to(root).expand(B, 3)
        if head_rotation is not None:
            head_off = (head_rotation.to(root) @ head_off.unsqueeze(-1)).squeeze(-1)
        neck = t + R @ neck_l
        head = neck + (R @ head_off.unsqueeze(-1)).squeeze(-1)
        out = torch.empty(B, 15, 3, dtype=root.dtype, device=root.device)
        out[:, 0], out[:, 1], out[:, 2] = head, neck, t
        lj = self.limb_joints
        for l in range(4):
            out[:, lj[l, 0]] = frames[:, l, 0, :3, 3]
            out[:, lj[l, 1]] = frames[:, l, 2, :3, 3]
            out[:, lj[l, 2]] = frames[:, l, 6, :3, 3]
        return out

    def joint_orientations(
        self, root: torch.Tensor, q: torch.Tensor, head_rotation: torch.Tensor | None = None,
        swivel: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Orientations of the 11 CAD-60 joints that carry one: ``(B, 11, 3, 3)`` camera frame.

        Our own frames, not NITE's: HEAD = torso · head rotation, NECK and TORSO = torso;
        shoulder/hip = DH frame 1 of its limb (after q1), elbow/knee = DH frame 2 (x along the
        forearm / shin). Order as ``joint_order[:11]``.
        """
        root, q, swivel = self._check_pose_args(root, q, swivel)
        frames = self._limb_frames(root, q, swivel)
        R = root[:, :3, :3]
        out = torch.empty(q.shape[0], 11, 3, 3, dtype=q.dtype, device=q.device)
        out[:, 0] = R if head_rotation is None else R @ check_tensor(head_rotation, "head_rotation", [q.shape[0], 3, 3])
        out[:, 1], out[:, 2] = R, R
        for l in range(4):
            out[:, self.limb_joints[l, 0]] = frames[:, l, 1, :3, :3]
            out[:, self.limb_joints[l, 1]] = frames[:, l, 2, :3, :3]
        return out

    def _check_pose_args(self, root, q, swivel):
        q = check_tensor(q, "q", ["B", 4, 6], floating=True)
        check_finite(q, "q")
        root = check_transform(root, "root")
        if root.dim() != 3 or root.shape[0] != q.shape[0]:
            raise ValueError(f"root: expected shape ({q.shape[0]}, 4, 4) to match q, got {tuple(root.shape)}")
        if root.dtype != q.dtype:
            raise ValueError(f"root: dtype {root.dtype} differs from q's {q.dtype}")
        if swivel is not None:
            swivel = check_tensor(swivel, "swivel", [q.shape[0], 4], floating=True)
            check_finite(swivel, "swivel")
            if swivel.dtype != q.dtype:
                raise ValueError(f"swivel: dtype {swivel.dtype} differs from q's {q.dtype}")
        return root, q, swivel


def _angle_table(x: Any, where: str) -> torch.Tensor:
    if not isinstance(x, dict):
        raise ValueError(f"{where}: expected a mapping limb -> 6 [low, high] pairs")
    out = torch.zeros(4, 6, 2, dtype=torch.float64)
    for l, limb in enumerate(LIMBS):
        rows = _get(x, limb, where)
        if not isinstance(rows, list) or len(rows) != 6:
            raise ValueError(f"{where}.{limb}: expected 6 [low, high] pairs, got {rows!r}")
        for j, r in enumerate(rows):
            lo, hi = _vec(r, f"{where}.{limb}[{j}]", 2)
            if lo > hi:
                raise ValueError(f"{where}.{limb}[{j}]: low {lo} > high {hi}")
            out[l, j, 0], out[l, j, 1] = math.radians(lo), math.radians(hi)
    return out


def _kind_ranges(x: Any, where: str) -> torch.Tensor:
    out = torch.zeros(4, 2, dtype=torch.float64)
    for l, kind in enumerate(_KIND):
        lo, hi = _vec(_get(x, kind, where), f"{where}.{kind}", 2)
        if lo > hi:
            raise ValueError(f"{where}.{kind}: low {lo} > high {hi}")
        out[l, 0], out[l, 1] = math.radians(lo), math.radians(hi)
    return out


def body_config_path(name_or_path: str | Path) -> Path:
    """The YAML file of a body config: ``name_or_path`` itself where it ends in ``.yaml`` /
    ``.yml``, else ``configs/body/<name>.yaml`` (not checked to exist)."""
    p = Path(name_or_path)
    return p if p.suffix in (".yaml", ".yml") else config_dir() / "body" / f"{name_or_path}.yaml"


def load_body(name_or_path: str | Path = "default", height: float | None = None) -> BodyModel:
    """Load ``configs/body/<name>.yaml`` (or a YAML path) as a :class:`BodyModel`.

    Args:
        name_or_path: a config name under ``configs/body/`` or a path to a YAML file.
        height: the subject's height in mm (overrides the file's ``height``; all
            proportions scale with it).

    Raises:
        ValueError: no such file, or a malformed file (the message names it).
    """
    p = body_config_path(name_or_path)
    if not p.is_file():
        raise ValueError(f"name_or_path: no body config {p}")
    cfg = load_yaml(p)
    return BodyModel.from_config(cfg, height=height, where=str(p))
