"""The spheres of posed joints (one matrix product per batch) and :class:`PolisphereBody`, their ``nn.Module`` twin."""

from __future__ import annotations

from typing import Sequence

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.kinematics.polisphere.spec import PART_NAMES, PolisphereSpec
from dpm4d_torch.kinematics.polisphere.rendering import PolisphereRender, render
from dpm4d_torch.kinematics.polisphere.collisions import collisions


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
        >>> from dpm4d_torch.io import load_yaml
        >>> from dpm4d_torch.kinematics.polisphere import body_polisphere_spec, load_polisphere_layout
        >>> from dpm4d_torch.paths import config_dir
        >>> spec = body_polisphere_spec(load_yaml(config_dir() / "body" / "default.yaml"), load_polisphere_layout())
        >>> joints = torch.rand(2, 15, 3, dtype=torch.float64) * 300 + torch.tensor([0.0, 0.0, 2500.0], dtype=torch.float64)
        >>> c, r, pid = body_spheres(joints, spec)   # joints (B, 15, 3) mm
        >>> c.shape, r.shape, pid.shape
        (torch.Size([2, 84, 3]), torch.Size([2, 84]), torch.Size([84]))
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
        >>> from dpm4d_torch.geometry.camera import cad60_perspective
        >>> from dpm4d_torch.io import load_yaml
        >>> from dpm4d_torch.kinematics.polisphere import body_polisphere_spec, load_polisphere_layout
        >>> from dpm4d_torch.paths import config_dir
        >>> spec = body_polisphere_spec(load_yaml(config_dir() / "body" / "default.yaml"), load_polisphere_layout())
        >>> joints_3d = torch.rand(2, 15, 3, dtype=torch.float64) * 300 + torch.tensor([0.0, 0.0, 2500.0], dtype=torch.float64)
        >>> body = PolisphereBody(spec)
        >>> centres, radii, part_id = body(joints_3d)        # (B, S, 3), (B, S), (S,)
        >>> body.render(joints_3d, cad60_perspective(), 240, 320).depth.shape
        torch.Size([2, 1, 240, 320])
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
