"""The flexible mixture of parts (equation 2) and the pose estimator built on it.

:class:`MixtureOfParts` holds the parameters of the score of equation 2 of the paper
(Yang & Ramanan's model, extended to RGB-D by the backbone's channel groups):

    S(I, p, t) = b_root^{t_1} + Σ_i <F_i^{t_i}, φ(I, p_i)>
                 + Σ_{i>1} [ b_i^{t_par, t_i} − w_i^{t_par, t_i} · (dx², dx, dy², dy) ]
    dx = x_par + ax − 1 − x_i,   dy = y_par + ay − 1 − y_i           (0-based cells)

with ``(x_i, y_i)`` the 0-based top-left cell of part i's ``fs × fs`` window on a padded
pyramid level, ``(ax, ay)`` the spring anchor (1-based offsets of the reference). The
per-channel templates of eq. 2 (``ω_rgb``, ``ω_depth``) are the channel-group slices
(``backbone.groups``) of one filter over all backbone channels.

Parameters are kept flat, as in the published ``.mat`` models, with integer index tables:

- ``filters (F, C, fs, fs)``, ``biases (NB,)``, ``springs (ND, 4)`` (trainable);
- ``filter_index (P, T)``: filter of (part, type);
- ``root_bias_index (T,)``: bias of each root type;
- ``bias_index (P, T, T)``, ``def_index (P, T, T)``: bias / spring of child part i for
  (parent type l, child type k); ``-1`` = forbidden pair (scored −1e10, as the
  reference). Row 0 (the root) is all −1.
- ``anchors (ND, 3)`` int64 ``(ax, ay, ds)``; only ``ds = 0`` is supported (every shipped
  model: parent and child on the same level).

Two spring layouts (``spring_layout``): ``"pair"`` (v1.4: one spring per (parent type,
child type), some pairs forbidden) and ``"child_type"`` (v1.3: one spring per child type,
``def_index[i, l, k]`` independent of ``l``; biases still per pair).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import torch
from torch import nn

from dpm4d_torch._validation import check_positive, check_tensor
from dpm4d_torch.features.backbone import build_backbone, HogBackbone
from dpm4d_torch.features.pyramid import feature_pyramid
from dpm4d_torch.inference.detect import detect_pyramid, RawDetections
from dpm4d_torch.inference.distance_transform import window_radii
from dpm4d_torch.inference.nms import nms as _nms
from dpm4d_torch.inference.part_size import check_size_range, depth_at_points, detection_part_size_mm, size_gate
from dpm4d_torch.inference.parts_on_depth import parts_on_depth_masks
from dpm4d_torch.inference.occluded_parts import OCCLUDED_MARGIN, occluder_masks
from dpm4d_torch.model.skeleton import load_skeleton

__all__ = [
    "FORBIDDEN",
    "MixtureOfParts",
    "DPMPoseEstimator",
    "Detection",
    "tree_depths",
    "mixture_from_skeleton",
    "build_estimator",
]

FORBIDDEN = -1e10  # score of a (parent type, child type) pair that never co-occurred


def tree_depths(parents: Sequence[int], name: str = "parents") -> list[int]:
    """Depth of every part of a tree given 0-based parents (-1 = root, parents first).

    Raises ``ValueError`` naming ``name`` if it is not a tree whose only root is part 0
    and whose parents precede their children.
    """
    p = [int(v) for v in parents]
    if not p or p[0] != -1:
        raise ValueError(f"{name}: part 0 must be the root (parent -1), got {p[:1]}")
    depth = [0] * len(p)
    for i in range(1, len(p)):
        if not 0 <= p[i] < i:
            raise ValueError(
                f"{name}: part {i} has parent {p[i]}; expected a tree with one root (part 0) "
                "whose parents precede their children"
            )
        depth[i] = depth[p[i]] + 1
    return depth


class MixtureOfParts(nn.Module):
    """Tree of parts with T types each, templates, biases and switching springs (eq. 2).

    Args:
        parents: 0-based parent of each part, -1 for the root (part 0); parents precede
            children. Length P.
        filters: ``(F, C, fs, fs)`` templates over the backbone's C channels (row-major
            window: ``filters[f, c, dy, dx]``).
        biases: ``(NB,)`` bias values.
        springs: ``(ND, 4)`` spring weights on ``(dx², dx, dy², dy)``.
        anchors: ``(ND, 3)`` integer ``(ax, ay, ds)``.
        filter_index: ``(P, T)`` int64 into ``filters``.
        root_bias_index: ``(T,)`` int64 into ``biases``.
        bias_index, def_index: ``(P, T, T)`` int64 (parent type, child type), -1 forbidden.
        sbin: backbone cell size in pixels.
        interval: pyramid levels per octave.
        thresh: the model's detection threshold (score units).
        spring_layout: ``"pair"`` or ``"child_type"``.
        groups: channel groups of the backbone (``{"rgb": (0, 32)}``), plain data.
        skeleton: optional :class:`dpm4d_torch.model.skeleton.Skeleton` (part names, flips).
        meta: plain data kept for writing back the published format (``.i`` offsets,
            ``len``, ``maxsize``, extra fields); see ``compat.pose_release.models``.
    """

    def __init__(
        self,
        parents: Sequence[int],
        filters: torch.Tensor,
        biases: torch.Tensor,
        springs: torch.Tensor,
        anchors: torch.Tensor,
        filter_index: torch.Tensor,
        root_bias_index: torch.Tensor,
        bias_index: torch.Tensor,
        def_index: torch.Tensor,
        *,
        sbin: int,
        interval: int,
        thresh: float,
        spring_layout: str = "pair",
        groups: dict[str, tuple[int, int]] | None = None,
        skeleton: Any = None,
        meta: dict | None = None,
    ) -> None:
        super().__init__()
        depths = tree_depths(parents)
        p = len(parents)
        filters = check_tensor(filters, "filters", ["F", "C", "fs", "fs"], floating=True)
        nf = filters.shape[0]
        biases = check_tensor(biases, "biases", ["NB"], floating=True)
        springs = check_tensor(springs, "springs", ["ND", 4], floating=True, nonempty=False)
        nd = springs.shape[0]
        anchors = check_tensor(anchors, "anchors", [nd, 3], nonempty=False)
        filter_index = check_tensor(filter_index, "filter_index", [p, "T"], floating=False)
        t = filter_index.shape[1]
        root_bias_index = check_tensor(root_bias_index, "root_bias_index", [t], floating=False)
        bias_index = check_tensor(bias_index, "bias_index", [p, t, t], floating=False)
        def_index = check_tensor(def_index, "def_index", [p, t, t], floating=False)
        _check_range(filter_index, nf, "filter_index", allow_forbidden=False)
        _check_range(root_bias_index, biases.shape[0], "root_bias_index", allow_forbidden=False)
        _check_range(bias_index, biases.shape[0], "bias_index", allow_forbidden=True)
        _check_range(def_index, nd, "def_index", allow_forbidden=True)
        if bool((bias_index[0] != -1).any()) or bool((def_index[0] != -1).any()):
            raise ValueError("bias_index/def_index: row 0 (the root) must be -1 (no parent)")
        if p > 1 and bool(((bias_index[1:] < 0) != (def_index[1:] < 0)).any()):
            raise ValueError("bias_index/def_index: forbidden pairs (-1) must agree")
        if nd and bool((anchors[:, 2] != 0).any()):
            raise ValueError("anchors: only ds = 0 (parent and child on the same level) is supported")
        if spring_layout not in ("pair", "child_type"):
            raise ValueError(f"spring_layout: expected 'pair' or 'child_type', got {spring_layout!r}")
        self.num_parts = p
        self.num_types = t
        self.filter_size = int(filters.shape[2])
        self.sbin = int(sbin)
        self.interval = int(interval)
        self.thresh = float(thresh)
        self.spring_layout = spring_layout
        self.groups = dict(groups) if groups else {"all": (0, int(filters.shape[1]))}
        self.skeleton = skeleton
        self.meta = dict(meta or {})
        self.depths = depths
        self.filters = nn.Parameter(filters.clone())
        self.biases = nn.Parameter(biases.clone())
        self.springs = nn.Parameter(springs.clone())
        self.register_buffer("parents", torch.tensor([int(v) for v in parents], dtype=torch.long))
        self.register_buffer("anchors", anchors.long().clone())
        self.register_buffer("filter_index", filter_index.long().clone())
        self.register_buffer("root_bias_index", root_bias_index.long().clone())
        self.register_buffer("bias_index", bias_index.long().clone())
        self.register_buffer("def_index", def_index.long().clone())

    # ------------------------------------------------------------------ properties
    @property
    def channels(self) -> int:
        """Feature channels C the templates expect."""
        return int(self.filters.shape[1])

    @property
    def pad(self) -> int:
        """Pyramid padding in cells used by the reference (``maxsize − 2``; 3 for 5×5)."""
        return max(self.filter_size - 2, 0)

    def levels_by_depth(self) -> list[list[int]]:
        """Parts grouped by tree depth, root first: ``[[0], [1], ...]``."""
        out: list[list[int]] = [[] for _ in range(max(self.depths) + 1)]
        for i, d in enumerate(self.depths):
            out[d].append(i)
        return out

    def config(self) -> dict:
        """Plain-data description (everything but the tensors), for checkpoints."""
        return {
            "parents": [int(v) for v in self.parents.tolist()],
            "sbin": self.sbin,
            "interval": self.interval,
            "thresh": self.thresh,
            "spring_layout": self.spring_layout,
            "groups": {k: [int(a), int(b)] for k, (a, b) in self.groups.items()},
            "skeleton": getattr(self.skeleton, "name", None),
            "meta": self.meta,
        }

    # ------------------------------------------------------------------ scoring
    def score_configuration(
        self,
        levels: Sequence[torch.Tensor],
        image_index: torch.Tensor,
        level_index: torch.Tensor,
        positions: torch.Tensor,
        types: torch.Tensor,
    ) -> torch.Tensor:
        """Score of equation 2 for given configurations (differentiable).

        Args:
            levels: padded pyramid levels, each ``(B, C, h_l, w_l)`` (``FeaturePyramid.levels``).
            image_index: ``(N,)`` int64 image of the batch for each configuration.
            level_index: ``(N,)`` int64 pyramid level (0-based).
            positions: ``(N, P, 2)`` int64 0-based ``(x, y)`` top-left cell of each part's
                window on that padded level.
            types: ``(N, P)`` int64 part types in ``0 .. T-1``.

        Returns:
            ``(N,)`` scores in the dtype of ``levels``; gradients flow to the filters,
            biases, springs and the features. A forbidden type pair contributes −1e10.
        """
        if len(levels) == 0:
            raise ValueError("levels: empty pyramid")
        n = check_tensor(image_index, "image_index", ["N"], floating=False).shape[0]
        check_tensor(level_index, "level_index", [n], floating=False)
        check_tensor(positions, "positions", [n, self.num_parts, 2], floating=False)
        check_tensor(types, "types", [n, self.num_parts], floating=False)
        if bool((types < 0).any()) or bool((types >= self.num_types).any()):
            raise ValueError(f"types: expected values in 0..{self.num_types - 1}")
        if bool((level_index < 0).any()) or bool((level_index >= len(levels)).any()):
            raise ValueError(f"level_index: expected values in 0..{len(levels) - 1}")
        fs = self.filter_size
        for l in level_index.unique().tolist():
            h, w = levels[l].shape[-2:]
            sel = level_index == l
            pos = positions[sel]
            if bool((pos < 0).any()) or bool((pos[..., 0] > w - fs).any()) or bool((pos[..., 1] > h - fs).any()):
                raise ValueError(f"positions: a window leaves level {l} ({h} x {w} cells)")
            if bool((image_index[sel] < 0).any()) or bool((image_index[sel] >= levels[l].shape[0]).any()):
                raise ValueError("image_index: out of range of the batch")
        return _score_configuration(self, levels, image_index, level_index, positions, types)

    def forward(self, levels, image_index, level_index, positions, types) -> torch.Tensor:  # noqa: D102
        return self.score_configuration(levels, image_index, level_index, positions, types)


def _check_range(idx: torch.Tensor, n: int, name: str, *, allow_forbidden: bool) -> None:
    lo = -1 if allow_forbidden else 0
    if idx.numel() and (int(idx.min()) < lo or int(idx.max()) >= n):
        raise ValueError(f"{name}: indices must lie in {lo}..{n - 1}, got {int(idx.min())}..{int(idx.max())}")


def _score_configuration(model: MixtureOfParts, levels, image_index, level_index, positions, types):
    dt = levels[0].dtype
    n, p = types.shape
    fs = model.filter_size
    dev = levels[0].device
    app = torch.zeros(n, dtype=dt, device=dev)
    filt = model.filters.to(dt)[model.filter_index[torch.arange(p, device=dev)[None, :], types]]  # (N,P,C,fs,fs)
    ar = torch.arange(fs, device=dev)
    for l in level_index.unique().tolist():
        sel = (level_index == l).nonzero(as_tuple=True)[0]
        lv = levels[l]
        pos = positions[sel]  # (n_l, P, 2)
        ys = pos[..., 1, None] + ar  # (n_l, P, fs)
        xs = pos[..., 0, None] + ar
        img = image_index[sel]
        # windows (n_l, P, C, fs, fs): lv[b, :, y, x]
        win = lv[img[:, None, None, None], :, ys[:, :, :, None], xs[:, :, None, :]]  # (n_l,P,fs,fs,C)
        win = win.permute(0, 1, 4, 2, 3)
        contrib = (win * filt[sel]).sum(dim=(1, 2, 3, 4))
        app = app.index_add(0, sel, contrib)
    root_b = model.biases.to(dt)[model.root_bias_index[types[:, 0]]]
    total = app + root_b
    if p > 1:
        child = torch.arange(1, p, device=dev)
        par = model.parents[1:]
        tl = types[:, par]  # parent types (N, P-1)
        tk = types[:, 1:]
        bidx = model.bias_index[child[None, :], tl, tk]
        didx = model.def_index[child[None, :], tl, tk]
        forb = bidx < 0
        b = model.biases.to(dt)[bidx.clamp(min=0)]
        w = model.springs.to(dt)[didx.clamp(min=0)]  # (N, P-1, 4)
        anc = model.anchors[didx.clamp(min=0)]
        dx = (positions[:, par, 0] + anc[..., 0] - 1 - positions[:, 1:, 0]).to(dt)
        dy = (positions[:, par, 1] + anc[..., 1] - 1 - positions[:, 1:, 1]).to(dt)
        defo = w[..., 0] * dx * dx + w[..., 1] * dx + w[..., 2] * dy * dy + w[..., 3] * dy
        pair = torch.where(forb, torch.full_like(b, FORBIDDEN), b - defo)
        total = total + pair.sum(dim=1)
    return total


# ---------------------------------------------------------------------------- construction


def mixture_from_skeleton(
    skeleton: Any,
    channels: int,
    sbin: int,
    *,
    num_types: int = 6,
    filter_size: int = 5,
    interval: int = 5,
    groups: dict[str, tuple[int, int]] | None = None,
    thresh: float = -1.0,
    dtype: torch.dtype = torch.float64,
) -> MixtureOfParts:
    """A fresh ``"pair"``-layout model for training, from a skeleton and a backbone's layout.

    Every (part, type) gets its own zero template ``(channels, fs, fs)`` (filter ``p·T + t``),
    the root one bias (shared by its types, as the published models), every (parent type,
    child type) pair of every child its own bias (0) and spring ``[.01 0 .01 0]`` with anchor
    ``(0, 0, 0)`` (anchors are set by training from the part offsets); no pair is forbidden.

    Args:
        skeleton: a :class:`dpm4d_torch.model.skeleton.Skeleton` (``parents``) or a name
            for :func:`dpm4d_torch.model.skeleton.load_skeleton`.
        channels: backbone feature channels C.
        sbin: backbone cell size (pixels).
        num_types, filter_size, interval, groups, thresh: see :class:`MixtureOfParts`.
        dtype: parameter dtype.
    """
    if isinstance(skeleton, str):
        skeleton = load_skeleton(skeleton)
    parents = [int(v) for v in skeleton.parents]
    p, t, fs = len(parents), int(num_types), int(filter_size)
    if t < 1 or fs < 1 or int(channels) < 1:
        raise ValueError(f"num_types, filter_size, channels: expected positive integers, got {t}, {fs}, {channels}")
    nd = (p - 1) * t * t
    bias_index = torch.full((p, t, t), -1, dtype=torch.long)
    def_index = torch.full((p, t, t), -1, dtype=torch.long)
    if p > 1:
        bias_index[1:] = 1 + torch.arange(nd).view(p - 1, t, t)
        def_index[1:] = torch.arange(nd).view(p - 1, t, t)
    springs = torch.tensor([0.01, 0.0, 0.01, 0.0], dtype=dtype).repeat(nd, 1)
    return MixtureOfParts(
        parents,
        torch.zeros(p * t, int(channels), fs, fs, dtype=dtype),
        torch.zeros(1 + nd, dtype=dtype),
        springs,
        torch.zeros(nd, 3, dtype=torch.long),
        torch.arange(p * t).view(p, t),
        torch.zeros(t, dtype=torch.long),
        bias_index,
        def_index,
        sbin=int(sbin),
        interval=int(interval),
        thresh=float(thresh),
        spring_layout="pair",
        groups=groups,
        skeleton=skeleton,
    )


# ---------------------------------------------------------------------------- estimator


@dataclass
class Detection:
    """One detected person.

    Attributes:
        score: score of eq. 2 (float).
        boxes: ``(P, 4)`` float64 part boxes ``x1 y1 x2 y2``, 0-based inclusive image pixels
            (x right, y down).
        joints: ``(P, 2)`` float64 part points ``(x, y)``, 0-based pixels: the box centres
            (moved by the estimator's ``centre_offsets`` where it has them).
        types: ``(P,)`` int64 part types (0-based).
        level: pyramid level (0-based).
        cells: ``(P, 2)`` int64 ``(x, y)`` top-left window cells on the padded level.
    """

    score: float
    boxes: torch.Tensor
    joints: torch.Tensor
    types: torch.Tensor
    level: int
    cells: torch.Tensor = field(default=None)


class DPMPoseEstimator(nn.Module):
    """Backbone + :class:`MixtureOfParts` (+ skeleton): multi-scale, multi-person detection.

    Args:
        backbone: a :class:`dpm4d_torch.features.backbone.Backbone` (``channels`` and ``sbin``
            must match the mixture's).
        mixture: the :class:`MixtureOfParts`.
        skeleton: optional skeleton (default ``mixture.skeleton``).
        radius: distance-transform window before the exactness certificate: one int for
            both passes or ``(rx, ry)`` (default ``(7, 8)``: the y pass runs on the x pass's
            smoother output, where a wider window saves more fallbacks than it costs);
            ``None`` searches exhaustively. Exact in every case.
        nms_overlap: NMS threshold (0.1 as the reference demo).
        nms_variant: ``"v1.4"`` or ``"v1.3"`` (default from the model's origin).
        depth_support: RGB-D models: a detection is kept (before NMS) only when at least
            this fraction of its parts has a depth reading at its box centre (0: off; not
            the paper's). A person is a surface in front of the sensor: a pose laid over
            the empty part of an MSER-segmented map, or over the sky of an outdoor frame,
            has no depth under it, while HOG of a blank depth map scores 0 and cannot veto.
        centre_offsets: optional ``(P, T, 2)`` float64 ``(dx, dy)`` from each part box's centre
            to its part point, in units of the box side, per part and type (``None``: zeros,
            the reference's box centres). Latent training lets parts settle off their labels
            (a hip box on the belt line); :func:`dpm4d_torch.training.centre_offsets.fit_centre_offsets`
            measures the shift on the training frames. Not in the pose-release format.
        part_size_range: optional ``(low, high)`` mm: RGB-D models, given the camera's focal
            length (``detect(..., focal=)``), keep (before NMS) only detections whose part box
            side at the depth under their parts lies in it
            (:func:`dpm4d_torch.inference.part_size.detection_part_size_mm`; all of them where
            none does). ``train.part_size`` measures it on the training labels; ``None``: off
            (the reference). Not the paper's.
        parts_on_depth: RGB-D models: > 0 places every part, inside the max-sum inference, only
            where a depth reading lies within this fraction of its box side of the box centre, or
            beyond the image (:func:`dpm4d_torch.inference.parts_on_depth.parts_on_depth_masks`);
            a hand drawn to a poster on the segmented-away wall moves back onto the person.
            0: off (the reference). Not the paper's.
        parts_on_depth_parts: the names of the parts it constrains (the skeleton's), or
            ``None``: all.
        occluded_floor: RGB-D models, given the raw depth (``detect(..., occluder_depth=)``):
            > 0 raises, inside the max-sum inference, the appearance score of each part of
            ``occluded_parts`` (``None``: all) to this quantile of its own responses wherever
            its box centre lies on a surface nearer than the segmented person by
            ``occluded_margin`` mm (:mod:`dpm4d_torch.inference.occluded_parts`): a foot
            behind a counter is placed by its spring, not drawn to the counter's edge. 0: off
            (the reference). Not the paper's.
    """

    def __init__(
        self,
        backbone: nn.Module,
        mixture: MixtureOfParts,
        skeleton: Any = None,
        *,
        radius: int | tuple[int, int] | None = (7, 8),
        nms_overlap: float = 0.1,
        nms_variant: str | None = None,
        depth_support: float = 0.0,
        centre_offsets: torch.Tensor | None = None,
        part_size_range: tuple[float, float] | None = None,
        parts_on_depth: float = 0.0,
        parts_on_depth_parts: Sequence[str] | None = None,
        occluded_floor: float = 0.0,
        occluded_margin: float = OCCLUDED_MARGIN,
        occluded_parts: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if int(backbone.channels) != mixture.channels:
            raise ValueError(f"backbone: {backbone.channels} channels, the mixture's templates have {mixture.channels}")
        if int(backbone.sbin) != mixture.sbin:
            raise ValueError(f"backbone: sbin {backbone.sbin} differs from the mixture's {mixture.sbin}")
        self.backbone = backbone
        self.mixture = mixture
        self.skeleton = skeleton if skeleton is not None else mixture.skeleton

        self.radius = window_radii(radius)
        self.nms_overlap = float(nms_overlap)
        if nms_variant is None:
            nms_variant = "v1.3" if str(mixture.meta.get("format", "")).endswith("v1.3") else "v1.4"
        self.nms_variant = nms_variant
        self.depth_support = float(depth_support)
        if not 0.0 <= self.depth_support <= 1.0:
            raise ValueError(f"depth_support: expected a fraction in [0, 1], got {depth_support!r}")
        self.centre_offsets = centre_offsets
        self.part_size_range = part_size_range
        self.parts_on_depth = parts_on_depth
        self.parts_on_depth_parts = parts_on_depth_parts
        self.occluded_floor = occluded_floor
        self.occluded_margin = occluded_margin
        self.occluded_parts = occluded_parts

    @property
    def part_size_range(self) -> tuple[float, float] | None:
        """``(low, high)`` mm of a person's part box side (the size gate of :meth:`detect`), or ``None``."""
        return self._part_size_range

    @part_size_range.setter
    def part_size_range(self, value: tuple[float, float] | None) -> None:
        self._part_size_range = check_size_range(value, "part_size_range")

    @property
    def centre_offsets(self) -> torch.Tensor | None:
        """``(P, T, 2)`` float64 box-centre-to-part-point offsets (box sides), or ``None``."""
        return self._centre_offsets

    @centre_offsets.setter
    def centre_offsets(self, value: torch.Tensor | None) -> None:
        if value is not None:
            value = check_tensor(value, "centre_offsets", [self.mixture.num_parts, self.mixture.num_types, 2], floating=True)
            if not bool(torch.isfinite(value).all()):
                raise ValueError("centre_offsets: expected finite values")
            value = value.detach().to(device="cpu", dtype=torch.float64).clone()
        self._centre_offsets = value

    def part_points(self, boxes: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
        """``(..., P, 2)`` float64 part points of detections' part boxes ``(..., P, 4)`` and types
        ``(..., P)``: the box centres, moved by :attr:`centre_offsets` where set."""
        bx = boxes.double()
        pts = torch.stack([(bx[..., 0] + bx[..., 2]) / 2, (bx[..., 1] + bx[..., 3]) / 2], dim=-1)
        if self._centre_offsets is None:
            return pts
        off = self._centre_offsets.to(bx.device)
        parts = torch.arange(off.shape[0], device=bx.device).expand_as(types)
        side = (bx[..., 2] - bx[..., 0] + 1).unsqueeze(-1)
        return pts + off[parts, types.long().to(bx.device)] * side

    @property
    def parts_on_depth(self) -> float:
        """Radius (fraction of the part box side) of the parts-on-depth constraint; 0: off."""
        return self._parts_on_depth

    @parts_on_depth.setter
    def parts_on_depth(self, value: float) -> None:
        v = float(value)
        if not 0.0 <= v <= 4.0:
            raise ValueError(f"parts_on_depth: expected a fraction of the part box side in [0, 4] (0: off), got {value!r}")
        self._parts_on_depth = v

    @property
    def parts_on_depth_parts(self) -> tuple[str, ...] | None:
        """The part names :attr:`parts_on_depth` constrains (``None``: all)."""
        return self._pod_parts

    @parts_on_depth_parts.setter
    def parts_on_depth_parts(self, value: Sequence[str] | None) -> None:
        self._pod_parts, self._pod_mask = self._part_selection(value, "parts_on_depth_parts")

    def _part_selection(self, value: Sequence[str] | None, name: str) -> tuple[tuple[str, ...] | None, torch.Tensor | None]:
        """``(names, (P,) bool mask)`` of a list of the skeleton's part names (``None``: all parts)."""
        if value is None:
            return None, None
        if isinstance(value, str) or not all(isinstance(n, str) for n in value):
            raise ValueError(f"{name}: expected a list of part names, got {value!r}")
        names = list(getattr(self.skeleton, "part_names", None) or [])
        unknown = [n for n in value if n not in names]
        if unknown or not value:
            raise ValueError(f"{name}: {unknown or 'an empty list'} not among the skeleton's parts {names}")
        return tuple(value), torch.tensor([n in value for n in names], dtype=torch.bool)

    def _parts_of_joints(self, joints: Sequence[str] | None) -> tuple[str, ...] | None:
        """The parts the skeleton maps to the CAD-60 ``joints`` (``None``: every part)."""
        return None if joints is None else self.skeleton.parts_for_joints(list(joints))

    def set_parts_on_depth(self, radius: float, joints: Sequence[str] | None) -> tuple[str, ...] | None:
        """Set :attr:`parts_on_depth` to ``radius`` on the parts that the skeleton maps to the CAD-60
        ``joints`` (:meth:`Skeleton.parts_for_joints`; ``None``: every part). Returns those parts:
        ``()`` where none maps, and then the constraint is off."""
        self.parts_on_depth = radius
        parts = self._parts_of_joints(joints)
        if parts is None or parts:
            self.parts_on_depth_parts = parts
        else:
            self.parts_on_depth = 0.0
        return parts

    @property
    def occluded_floor(self) -> float:
        """Quantile of a part's own responses that it scores at least behind an occluder; 0: off."""
        return self._occluded_floor

    @occluded_floor.setter
    def occluded_floor(self, value: float) -> None:
        v = float(value)
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"occluded_floor: expected a quantile in [0, 1] (0: off), got {value!r}")
        self._occluded_floor = v

    @property
    def occluded_margin(self) -> float:
        """mm by which a surface must be nearer than the segmented person to hide a part."""
        return self._occluded_margin

    @occluded_margin.setter
    def occluded_margin(self, value: float) -> None:
        v = float(value)
        if not v >= 0.0:
            raise ValueError(f"occluded_margin: expected millimetres >= 0, got {value!r}")
        self._occluded_margin = v

    @property
    def occluded_parts(self) -> tuple[str, ...] | None:
        """The part names :attr:`occluded_floor` applies to (``None``: all)."""
        return self._occ_parts

    @occluded_parts.setter
    def occluded_parts(self, value: Sequence[str] | None) -> None:
        self._occ_parts, self._occ_mask = self._part_selection(value, "occluded_parts")

    def set_occluded(self, floor: float, joints: Sequence[str] | None, margin: float | None = None) -> tuple[str, ...] | None:
        """Set :attr:`occluded_floor` to ``floor`` on the parts that the skeleton maps to the CAD-60
        ``joints`` (``None``: every part), and :attr:`occluded_margin` unless ``None``. Returns
        those parts: ``()`` where none maps, and then the floor is off."""
        self.occluded_floor = floor
        if margin is not None:
            self.occluded_margin = margin
        parts = self._parts_of_joints(joints)
        if parts is None or parts:
            self.occluded_parts = parts
        else:
            self.occluded_floor = 0.0
        return parts

    @property
    def uses_depth(self) -> bool:
        """Whether :meth:`detect` needs a depth map (RGB-D backbone)."""
        return bool(getattr(self.backbone, "uses_depth", False))

    def pyramid(self, rgb: torch.Tensor, depth: torch.Tensor | None = None):
        """The padded feature pyramid (``FeaturePyramid``) of ``rgb (B, 3, H, W)`` 0..255 and
        ``depth (B, 1, H, W)`` mm, in ``rgb``'s dtype."""
        if self.uses_depth and depth is None:
            raise ValueError("depth: this model's backbone uses depth; give depth (B, 1, H, W) in mm")
        return feature_pyramid(self.backbone, rgb, depth, interval=self.mixture.interval, pad=self.mixture.pad)

    def detect_raw(
        self,
        rgb: torch.Tensor,
        depth: torch.Tensor | None = None,
        thresh: float | None = None,
        *,
        allowed: Sequence[torch.Tensor] | None = None,
        drop_single_level: bool = False,
        occluder_depth: torch.Tensor | None = None,
    ):
        """Every root cell over ``thresh`` backtracked, before NMS (per image a
        :class:`dpm4d_torch.inference.detect.RawDetections`). ``allowed``: per level
        ``(B, P, h_l − fs + 1, w_l − fs + 1)`` bool masks of allowed part cells;
        ``occluder_depth``: see :meth:`detect`."""
        thresh = self.mixture.thresh if thresh is None else float(thresh)
        with torch.no_grad():
            pyr = self.pyramid(rgb, depth)
            mix = self.mixture
            shapes = [tuple(lv.shape[-2:]) for lv in pyr.levels]
            if self._parts_on_depth > 0 and depth is not None and self.uses_depth:
                on_depth = parts_on_depth_masks(
                    depth, pyr.scales, shapes, pyr.padx, pyr.pady,
                    mix.filter_size, mix.num_parts, self._parts_on_depth, self._pod_mask)
                allowed = on_depth if allowed is None else [a & m.to(a.device) for a, m in zip(allowed, on_depth)]
            hidden = None
            if self._occluded_floor > 0 and occluder_depth is not None and depth is not None and self.uses_depth:
                hidden = occluder_masks(occluder_depth, depth, pyr.scales, shapes, pyr.padx, pyr.pady,
                                        mix.filter_size, self._occluded_margin)
            return detect_pyramid(
                mix, pyr.levels, pyr.scales, pyr.padx, pyr.pady, thresh,
                radius=self.radius, allowed=allowed, drop_single_level=drop_single_level,
                hidden=hidden, hidden_floor=self._occluded_floor, hidden_parts=self._occ_mask,
            )

    def detect(
        self,
        rgb: torch.Tensor,
        depth: torch.Tensor | None = None,
        thresh: float | None = None,
        *,
        allowed: Sequence[torch.Tensor] | None = None,
        nms: bool = True,
        focal: float | None = None,
        occluder_depth: torch.Tensor | None = None,
    ) -> list[list[Detection]]:
        """Detect people: pyramid, eqs. 2-4, backtracking, NMS.

        Args:
            rgb: ``(B, 3, H, W)`` float 0..255 (float64 reproduces the reference; float32 is
                the fast default with the same answers).
            depth: ``(B, 1, H, W)`` mm registered to ``rgb`` (required by RGB-D models).
            thresh: root score threshold (default the model's ``thresh``).
            allowed: optional constrained inference masks (see :meth:`detect_raw`).
            nms: apply non-maximum suppression (``nms_overlap``, ``nms_variant``).
            focal: the RGB camera's focal length in pixels; with :attr:`part_size_range` and
                depth, the size gate runs before NMS (``None``: no gate).
            occluder_depth: ``(B, 1, H, W)`` mm, the raw depth before segmentation on the same
                grid as ``depth``: with :attr:`occluded_floor` > 0, the parts behind a nearer
                surface are scored by their springs (``None``: off).

        Returns:
            per image a list of :class:`Detection`, best first.
        """
        if not isinstance(rgb, torch.Tensor) or rgb.dim() != 4 or rgb.shape[0] == 0:
            raise ValueError(f"rgb: expected a non-empty batch (B, 3, H, W), got {getattr(rgb, 'shape', type(rgb))}")
        if focal is not None:
            check_positive(focal, "focal")
        gate = self.part_size_range is not None and focal is not None and depth is not None and self.uses_depth
        out = []
        for b, raw in enumerate(self.detect_raw(rgb, depth, thresh, allowed=allowed, occluder_depth=occluder_depth)):
            if len(raw) and self.depth_support > 0 and depth is not None and self.uses_depth:
                raw = _with_depth_support(raw, depth[b, 0], self.depth_support)
            if len(raw) and gate:
                raw = _select(raw, size_gate(detection_part_size_mm(raw.boxes, depth[b, 0], focal),
                                             self.part_size_range).nonzero().flatten())
            if len(raw) == 0:
                out.append([])
                continue
            if nms:
                keep = _nms(raw.boxes, raw.scores.double(), self.nms_overlap, self.nms_variant)
            else:
                keep = torch.argsort(raw.scores, descending=True, stable=True)
            dets = []
            for i in keep.tolist():
                bx = raw.boxes[i]
                dets.append(
                    Detection(
                        score=float(raw.scores[i]),
                        boxes=bx,
                        joints=self.part_points(bx, raw.types[i]),
                        types=raw.types[i],
                        level=int(raw.level[i]),
                        cells=raw.cells[i],
                    )
                )
            out.append(dets)
        return out

    def score_configuration(self, levels, image_index, level_index, positions, types) -> torch.Tensor:
        """:meth:`MixtureOfParts.score_configuration` (eq. 2) on pyramid levels (a
        ``FeaturePyramid`` or its ``levels``); differentiable to the parameters and to the
        features (hence to a learned backbone)."""
        levels = getattr(levels, "levels", levels)
        return self.mixture.score_configuration(levels, image_index, level_index, positions, types)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor | None = None) -> list[list[Detection]]:  # noqa: D102
        return self.detect(rgb, depth)


def part_depth_support(boxes: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """``(N,)`` fraction of each detection's parts with a depth reading at its box centre.

    Args:
        boxes: ``(N, P, 4)`` part boxes ``x1, y1, x2, y2`` (pixels, 0-based).
        depth: ``(H, W)`` mm, 0 = no reading; a centre outside the image has none.
    """
    centres = torch.stack([(boxes[..., 0] + boxes[..., 2]) / 2, (boxes[..., 1] + boxes[..., 3]) / 2], dim=-1)
    return (depth_at_points(centres, depth) > 0).to(torch.float64).mean(-1)


def _with_depth_support(raw, depth: torch.Tensor, fraction: float):
    return _select(raw, (part_depth_support(raw.boxes, depth.to(raw.boxes.device)) >= fraction).nonzero().flatten())


def _select(raw, keep: torch.Tensor):
    keep = keep.to(raw.scores.device)
    return RawDetections(raw.scores[keep], raw.types[keep], raw.level[keep], raw.cells[keep], raw.boxes[keep])


def _to_estimator(self: MixtureOfParts, skeleton: Any = None) -> DPMPoseEstimator:
    """A :class:`DPMPoseEstimator` with a HOG backbone of the model's ``sbin`` (RGB models,
    e.g. the published ones). ``skeleton`` defaults to ``self.skeleton``, else the
    published skeleton of the same part count (parse26, buffy18)."""
    if skeleton is None:
        skeleton = self.skeleton
    if skeleton is None and self.num_parts in (26, 18):
        skeleton = load_skeleton({26: "parse26", 18: "buffy18"}[self.num_parts])
    if isinstance(skeleton, str):
        skeleton = load_skeleton(skeleton)
    bb = HogBackbone(self.sbin)
    if bb.channels != self.channels:
        raise ValueError(f"model: {self.channels} channels; a HOG backbone gives {bb.channels} (use DPMPoseEstimator)")
    return DPMPoseEstimator(bb, self, skeleton)


MixtureOfParts.to_estimator = _to_estimator


def build_estimator(
    skeleton: Any,
    num_types: int = 6,
    filter_size: int = 5,
    interval: int = 5,
    features: str | None = "hog",
    backbone: nn.Module | None = None,
    thresh: float = -1.0,
) -> DPMPoseEstimator:
    """A fresh estimator from a skeleton and a backbone (``_target_`` of ``configs/model``).

    Args:
        skeleton: a skeleton or its name (``configs/skeleton/<name>.yaml``).
        num_types, filter_size, interval: model settings (6, 5, 5 in the configs).
        features: name of the backbone (``configs/features/<name>.yaml``, via
            :func:`dpm4d_torch.features.backbone.build_backbone` with defaults) used when
            ``backbone`` is not given.
        backbone: an instantiated backbone (hydra: ``instantiate(cfg.features)``).
        thresh: initial detection threshold.

    Example:
        >>> est = build_estimator("dpm10", num_types=2, features="hog_rgbd")
        >>> est.mixture.num_parts, est.uses_depth
        (10, True)
    """
    if isinstance(skeleton, str):
        skeleton = load_skeleton(skeleton)
    if backbone is None:
        if features is None:
            raise ValueError("features: give a backbone name or backbone=")

        backbone = build_backbone(str(features))
    mix = mixture_from_skeleton(
        skeleton, backbone.channels, backbone.sbin, num_types=num_types, filter_size=filter_size,
        interval=interval, groups=getattr(backbone, "groups", None), thresh=thresh,
    )
    return DPMPoseEstimator(backbone, mix, skeleton)
