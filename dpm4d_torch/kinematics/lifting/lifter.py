"""The lifting as the evaluation pipeline uses it: :func:`lift_joints`, the configured
:class:`KinematicLifter` (with the temporal carry across calls) and :func:`make_lifter`."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Hashable, Mapping, Sequence

import torch
from torch import nn

from dpm4d_torch.kinematics.body import BodyModel, load_body
from dpm4d_torch.kinematics.lifting.evidence import _default_spec
from dpm4d_torch.kinematics.lifting.pose import lift_pose
from dpm4d_torch.kinematics.lifting.settings import LiftingSettings, load_lifting_settings

__all__ = ["lift_joints", "KinematicLifter", "make_lifter"]


def lift_joints(joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any, body: BodyModel | None = None, **kw):
    """The evaluation pipeline's lifter (``dpm4d_torch.pipeline.Lifter``): see :func:`lift_pose`.

    Returns:
        ``(joints_3d (B, 15, 3), joints_2d (B, 15, 2), extras)`` with ``extras`` a dict of
        ``q (B, 4, 6)``, ``swivel (B, 4)``, ``inferred (B, 4)``, ``reachable (B, 4)``,
        ``cost (B, 4)``, ``root (B, 4, 4)``, ``lengths (B, 4, 2)``, ``q_determined (B, 4, 6)``
        (which angles of ``q`` the input determines; the others are NaN, see
        :class:`LiftResult`) and ``reasons`` (B lists of 4 strings). Detected elbows/knees in
        ``joints_2d`` are replaced by the IK ones.
    """
    r = lift_pose(joints_2d, depth, camera, body, **kw)
    extras = {"q": r.q, "swivel": r.swivel, "inferred": r.inferred, "reachable": r.reachable,
              "cost": r.cost, "reasons": r.reasons, "root": r.root, "lengths": r.lengths,
              "q_determined": r.q_determined, "partial": r.partial}
    return r.joints_3d, r.joints_2d, extras


class KinematicLifter(nn.Module):
    """A configured lifter: ``lifter(joints_2d, depth, camera) -> (joints_3d, joints_2d, extras)``.

    The thin ``nn.Module`` twin of :func:`lift_joints` (it holds the body, the polisphere
    layout, the settings and an optional length estimator; no parameters).

    Holds a body model, the polisphere layout and settings, and optionally a
    :class:`~dpm4d_torch.kinematics.limb_lengths.LimbLengthEstimator` that is updated from every
    call's lifted shoulders/hands/hips/feet (for one subject's video; leave it ``None`` when
    a batch mixes subjects) and supplies the link lengths. Without an estimator and without
    explicit ``settings``, the lengths are scaled per frame by the torso (``scale_to_torso``).

    Video path: called with ``sequence`` (one key per row, rows in time order, e.g.
    ``(subject, video)``; ``dpm4d_torch.pipeline`` passes them because ``accepts_sequence``)
    and ``settings.temporal_weight > 0``, the elbow/knee choices of each sequence's frames
    are smoothed jointly within the call (:func:`smooth_choices`) and, across calls, towards
    the last keyed frame of the previous call when the key continues (an online carry:
    earlier calls are not revisited). :meth:`reset` forgets the carry.
    """

    #: the evaluation pipeline passes ``sequence=`` to lifters that declare this
    accepts_sequence = True

    def __init__(self, body: BodyModel | None = None, settings: LiftingSettings | None = None,
                 estimator: Any = None, spec: Any = None):
        super().__init__()
        self.body = load_body("default") if body is None else body
        # without a length estimator the subject's size is unknown: scale lengths by the torso
        self.settings = LiftingSettings(scale_to_torso=estimator is None) if settings is None else settings
        self.estimator = estimator
        self.spec = _default_spec(self.body) if spec is None else spec
        self._carry: tuple | None = None  # (key, (4, 3) elbow/knee - shoulder/hip of its last frame)

    def reset(self) -> None:
        """Forget the temporal carry (and the length estimator's frames, if any)."""
        self._carry = None
        if self.estimator is not None:
            self.estimator.reset()

    def forward(self, joints_2d: torch.Tensor, depth: torch.Tensor, camera: Any, mask: torch.Tensor | None = None,
                sequence: Sequence[Hashable | None] | None = None):
        """Lift one batch; ``depth`` is cast to ``joints_2d``'s dtype (the pipeline may mix them).

        ``sequence``: None, or one key per row (None for rows outside any video chain), see
        :func:`lift_pose`."""
        if isinstance(depth, torch.Tensor) and isinstance(joints_2d, torch.Tensor) and joints_2d.is_floating_point():
            depth = depth.to(joints_2d.dtype)
        body = self.body
        if self.estimator is not None:
            pts = lift_pose(joints_2d, depth, camera, body, spec=self.spec, mask=mask, settings=self.settings)
            self.estimator.update(pts.joints_3d)
            body = body.with_limb_lengths(self.estimator.lengths())
        previous = None
        keys = None if sequence is None or self.settings.temporal_weight <= 0 else list(sequence)
        if keys is not None:
            first = next((k for k in keys if k is not None), None)
            if first is not None and self._carry is not None and self._carry[0] == first:
                previous = self._carry[1].to(joints_2d.dtype)
        out = lift_joints(joints_2d, depth, camera, body, spec=self.spec, mask=mask, settings=self.settings,
                          sequence=keys, previous=previous)
        if keys is not None:
            last = max((t for t, k in enumerate(keys) if k is not None), default=None)
            if last is not None:
                lj = body.limb_joints.to(out[0].device)
                self._carry = (keys[last], (out[0][last, lj[:, 1]] - out[0][last, lj[:, 0]]).detach())
        return out


def make_lifter(body: Any = None, settings: Mapping | None = None) -> KinematicLifter:
    """A :class:`KinematicLifter` from a config value (used by ``evaluation.run.build_lifter``).

    Args:
        body: None (``configs/body/default.yaml``), a config name or YAML path, a mapping
            ``{name: ..., height: ...}``, or a :class:`BodyModel`.
        settings: optional mapping of :class:`LiftingSettings` fields overriding
            ``configs/body/lifting.yaml`` (where ``scale_to_torso`` is true: one body config
            for subjects of any size).
    """
    if body is None or isinstance(body, BodyModel):
        bm = load_body("default") if body is None else body
    elif isinstance(body, (str, Path)):
        bm = load_body(body)
    elif isinstance(body, Mapping) or hasattr(body, "get"):
        bm = load_body(body.get("name", "default"), height=body.get("height", None))
    else:
        raise ValueError(f"body: expected None, a name/path, a mapping or a BodyModel, got {type(body).__name__}")
    kw = dataclasses.asdict(load_lifting_settings())
    kw.update(dict(settings or {}))
    try:
        st = LiftingSettings(**kw)
    except TypeError as e:
        raise ValueError(f"settings: {e}") from None
    return KinematicLifter(bm, st)
