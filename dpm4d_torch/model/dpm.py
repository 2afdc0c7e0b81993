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

from typing import Any, Sequence

import torch
from torch import nn

from dpm4d_torch._validation import check_tensor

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
