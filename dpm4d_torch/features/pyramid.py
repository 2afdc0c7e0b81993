"""The padded multi-scale feature pyramid (the scale search over which equation 2 is maximised).

Order of the reference's ``featpyramid`` (``../shared/docs/fmp-reference.md``): with
``sc = 2^(1/interval)`` and ``L = 1 + floor(log(min(H, W) / (5·sbin)) / log(sc))`` levels, level
``i`` (0-based, ``i < interval``) is ``resize(image, sc^−i)``; levels ``i + interval``,
``i + 2·interval``, … are repeated ``reduce`` of that image, the image scale halving each
time. Every level goes through the backbone at its own resolution, is zero-padded by
``pad + 1`` cells on each side (``+1`` because the backbones' cell grid drops a 1-cell border,
see ``features/backbone.py``) and the backbone's truncation channels are set to 1 in that
padding. ``scales[l] = sbin / imscale[l]`` are image pixels per cell.

Padding and coordinates: ``pad`` is the reference's ``max(maxsize − 2, 0)`` (``maxsize = 5`` →
``pad = 3``); ``FeaturePyramid.padx = pady = pad`` while the arrays carry ``pad + 1`` cells of
padding. The 0-based top-left image pixel of padded cell ``x`` at level ``l`` is
``(x − padx)·scales[l]`` (the reference's 1-based ``x1 = (x − 1 − padx)·scale + 1``).

Depth (for backbones that use it) first goes through ``backbone.prepare_depth`` (hole
filling, at full resolution), then is resampled hole-aware: the pair ``(depth·valid, valid)``
follows the same resize/reduce chain as the image and each level's depth is their ratio
(0 where no valid reading contributes), so holes never bleed into valid depth as zeros.
Levels 0..interval−1 equal ``depth.resize_depth`` of the prepared depth; the reduced levels
weight each reading by its validity mass along the whole chain.

Fast path (HOG backbones, which define ``canvas_features``; not under autograd): the
levels are resampled straight into their slots of the atlas canvas
(``features/atlas.py``) and come back already padded; the same numbers as the generic path
(resample level by level, ``level_features``, :func:`pad_features`), which the tests check.
The exact float64 resampling passes, the depth fill and the per-pixel HOG loops (gradients,
bins, magnitudes, votes) run in the C kernel of ``features/native`` where it builds (the
same numbers bit for bit; ``DPM4D_NATIVE=0`` for the tensor code).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from dpm4d_torch._validation import check_int
from dpm4d_torch.features import resample as _rs
from dpm4d_torch.features import atlas as _atlas

__all__ = ["FeaturePyramid", "feature_pyramid", "example_levels", "num_levels", "level_image_scales", "level_sizes",
           "pad_features", "PyramidBuilder"]


@dataclass
class FeaturePyramid:
    """A padded feature pyramid.

    Attributes:
        levels: ``L`` tensors ``(B, C, h_l, w_l)`` (padded by ``pady + 1`` rows and
            ``padx + 1`` columns of cells on each side).
        scales: ``(L,)`` float64, image pixels per cell at each level (``sbin / imscale``).
        padx, pady: the reference's pad in cells (see the module doc for the ``+1``).
        image_size: ``(H, W)`` of the input image in pixels.
        interval: levels per octave.
        sbin: the backbone's cell size.
    """

    levels: list[torch.Tensor]
    scales: torch.Tensor
    padx: int
    pady: int
    image_size: tuple[int, int]
    interval: int
    sbin: int

    def __len__(self) -> int:
        return len(self.levels)


def num_levels(height: int, width: int, sbin: int, interval: int) -> int:
    """``1 + floor(log(min(H, W) / (5·sbin)) / log(2^(1/interval)))``, the reference's level count."""
    sc = 2.0 ** (1.0 / interval)
    return 1 + int(math.floor(math.log(min(height, width) / (5.0 * sbin)) / math.log(sc)))


def level_image_scales(n: int, interval: int) -> list[float]:
    """Image scale of each level as the reference computes it: ``1/sc^i``, then halved per octave."""
    sc = 2.0 ** (1.0 / interval)
    s = [0.0] * n
    for i in range(min(interval, n)):
        s[i] = 1.0 / sc**i
        for j in range(i + interval, n, interval):
            s[j] = 0.5 * s[j - interval]
    return s


def pad_features(feat: torch.Tensor, pady: int, padx: int, truncation_channels: list[int]) -> torch.Tensor:
    """Zero-pad ``(B, C, h, w)`` by ``pady + 1`` / ``padx + 1`` cells and set truncation channels to 1 there.

    Returns ``(B, C, h + 2·(pady+1), w + 2·(padx+1))`` (a new contiguous tensor; differentiable).
    """
    py, px = pady + 1, padx + 1
    B, C, h, w = feat.shape
    out = feat.new_zeros(B, C, h + 2 * py, w + 2 * px)
    if truncation_channels:
        border = feat.new_ones(h + 2 * py, w + 2 * px)
        border[py : py + h, px : px + w] = 0.0
        for t in truncation_channels:
            out[:, t] = border
    out[:, :, py : py + h, px : px + w] = feat
    return out


def _parse_pad(pad: object) -> tuple[int, int]:
    if isinstance(pad, (tuple, list)):
        if len(pad) != 2:
            raise ValueError(f"pad: expected an int or a pair (pady, padx), got {pad!r}")
        return check_int(pad[0], "pad[0] (pady)", minimum=0), check_int(pad[1], "pad[1] (padx)", minimum=0)
    p = check_int(pad, "pad", minimum=0)
    return p, p


def feature_pyramid(backbone, rgb: torch.Tensor, depth: torch.Tensor | None = None, *, interval: int,
                    pad: int | tuple[int, int]) -> FeaturePyramid:
    """Padded feature pyramid of a batch of images with any backbone (the reference's ``featpyramid``).

    Args:
        backbone: a :class:`dpm4d_torch.features.backbone.Backbone` (its ``sbin``,
            ``truncation_channels``, ``uses_depth`` are used).
        rgb: ``(B, 3, H, W)`` floating, 0..255.
        depth: ``(B, 1, H, W)`` floating mm registered to ``rgb`` (0 = hole); required when
            ``backbone.uses_depth``, ignored otherwise.
        interval: levels per octave (5 in the v1.4 models).
        pad: the reference's pad in cells, ``max(maxsize − 2, 0)``; an int or ``(pady, padx)``.

    Returns:
        :class:`FeaturePyramid` with ``L = 1 + floor(log(min(H,W)/(5·sbin))/log(2^(1/interval)))``
        levels ``(B, C, h_l, w_l)`` in the image's dtype; float64 reproduces the reference.

    Raises:
        ValueError: bad images (see the backbone), bad ``interval``/``pad``, or an image with
            fewer than ``5·sbin`` pixels on its short side (no level).

    Example:
        >>> from dpm4d_torch.features.backbone import HogBackbone
        >>> pyr = feature_pyramid(HogBackbone(sbin=4), torch.rand(1, 3, 60, 80) * 255, interval=5, pad=3)
        >>> len(pyr.levels), tuple(pyr.levels[0].shape)     # (B, 32, h_0 + 2·pad, w_0 + 2·pad)
        (8, (1, 32, 21, 26))
    """
    interval, pady, padx, depth = _checked_inputs(backbone, rgb, depth, interval, pad)
    return _pyramid(backbone, rgb, depth, interval, pady, padx)


def _checked_inputs(backbone, rgb, depth, interval, pad):
    """The checks of :func:`feature_pyramid` and :func:`example_levels`: ``(interval, pady,
    padx, depth)``, depth None for a backbone that ignores it."""
    interval = check_int(interval, "interval", minimum=1)
    pady, padx = _parse_pad(pad)
    sbin = int(backbone.sbin)
    backbone.check_inputs(rgb, depth)
    H, W = int(rgb.shape[-2]), int(rgb.shape[-1])
    if min(H, W) < 5 * sbin:
        raise ValueError(
            f"rgb: image of size {H} x {W} is too small for a pyramid: the short side needs >= 5·sbin = {5 * sbin} pixels"
        )
    return interval, pady, padx, (depth if backbone.uses_depth else None)


_CANVAS_FAST_PATH = True
"""Whether backbones with ``canvas_features`` (the HOG ones) take the canvas fast path (tests
compare it with the generic path)."""


def _level_input(backbone, rgb, depth):
    """``(img0, with_depth)``: the image the levels are resampled from, in the levels' dtype;
    with depth, the channels ``(d·v, v)`` (prepared depth times its valid mask, the mask)
    appended after the colour ones."""
    H, W = int(rgb.shape[-2]), int(rgb.shape[-1])
    # HOG backbones make discrete choices (orientation bins) that need the levels in the
    # reference's float64 arithmetic whatever the output dtype; learned ones resample in
    # their own dtype so that gradients flow.
    dt = torch.float64 if getattr(backbone, "exact_levels", False) else rgb.dtype
    graph = torch.is_grad_enabled() and (rgb.requires_grad or (depth is not None and depth.requires_grad))
    C = int(rgb.shape[1])
    img0, dep0 = rgb, None
    if depth is not None:
        dep0 = backbone.prepare_depth(depth.to(dt)).to(dt)  # e.g. hole filling, once at full resolution
        # Hole-aware resampling: the channels (depth·valid, valid) are resampled with the
        # image (one call for all channels) and divided at each level.
        if graph:
            v0 = (dep0 > 0).to(dt)
            img0 = torch.cat([rgb.to(dt), dep0 * v0, v0], dim=1)
        else:  # the same channels written in place (no conversion or concatenation copies)
            img0 = torch.empty(rgb.shape[0], C + 2, H, W, dtype=dt, device=rgb.device)
            img0[:, :C] = rgb
            v0 = torch.gt(dep0, 0.0, out=img0[:, C + 1 : C + 2])
            torch.mul(dep0, v0, out=img0[:, C : C + 1])
    return img0.to(dt), dep0 is not None


def _split_depth(x: torch.Tensor, C: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A resampled level of ``_level_input``'s image: its colour channels and its depth
    ``num / den`` (0 where nothing valid contributes)."""
    num, den = x[:, C : C + 1], x[:, C + 1 : C + 2]
    return x[:, :C], num / (den + (den <= 0).to(den.dtype))


def _pyramid(backbone, rgb, depth, interval, pady, padx) -> FeaturePyramid:
    H, W = int(rgb.shape[-2]), int(rgb.shape[-1])
    sbin = int(backbone.sbin)
    n = num_levels(H, W, sbin, interval)
    imscale = level_image_scales(n, interval)
    C = int(rgb.shape[1])
    img0, with_depth = _level_input(backbone, rgb, depth)
    trunc = list(backbone.truncation_channels)
    scales = torch.tensor([sbin / s for s in imscale], dtype=torch.float64)
    if (_CANVAS_FAST_PATH and getattr(backbone, "canvas_features", None) is not None
            and not (img0.requires_grad and torch.is_grad_enabled())):
        levels = _canvas_pyramid(backbone, img0, C, with_depth, n, interval, imscale, rgb.dtype, (pady, padx))
        return FeaturePyramid(levels=levels, scales=scales, padx=padx, pady=pady, image_size=(H, W),
                              interval=interval, sbin=sbin)
    images: list = [None] * n
    for i in range(min(interval, n)):
        img = _rs._resize(img0, imscale[i])
        images[i] = img
        for j in range(i + interval, n, interval):
            img = _rs._reduce(img)
            images[j] = img
    depths = None
    if with_depth:
        depths = []
        for k, x in enumerate(images):
            images[k], d = _split_depth(x, C)
            depths.append(d)
    feats = backbone.level_features(images, depths, rgb.dtype)
    levels = [pad_features(f, pady, padx, trunc) for f in feats]
    return FeaturePyramid(levels=levels, scales=scales, padx=padx, pady=pady, image_size=(H, W),
                          interval=interval, sbin=sbin)


def example_levels(backbone, rgb: torch.Tensor, depth: torch.Tensor | None, image_index: torch.Tensor,
                   level_index: torch.Tensor, *, interval: int, pad: int | tuple[int, int]):
    """The padded pyramid levels that configurations read, each computed only for the
    images that read it: end-to-end training scores every example at one level, so this
    runs the backbone on one level per image instead of the whole pyramid.

    Args:
        backbone, rgb, depth, interval, pad: as :func:`feature_pyramid` (the generic path).
        image_index: ``(N,)`` int64 image of the batch of each configuration.
        level_index: ``(N,)`` int64 its pyramid level.

    Returns:
        ``(levels, image_index')``: ``levels[l]`` ``(n_l, C, h_l, w_l)`` holds the rows of
        :func:`feature_pyramid`'s level ``l`` of the ``n_l`` images that configurations read
        there, in image order (``(0, C, 0, 0)`` at the other levels), and ``image_index'`` the
        configurations' rows in them; :meth:`~dpm4d_torch.model.dpm.MixtureOfParts.score_configuration`
        of ``(levels, image_index', level_index, ...)`` equals that of the whole pyramid.
    """
    interval, pady, padx, depth = _checked_inputs(backbone, rgb, depth, interval, pad)
    H, W = int(rgb.shape[-2]), int(rgb.shape[-1])
    n = num_levels(H, W, int(backbone.sbin), interval)
    if bool((level_index < 0).any()) or bool((level_index >= n).any()):
        raise ValueError(f"level_index: expected values in 0..{n - 1} (the pyramid of a {H} x {W} image)")
    imscale = level_image_scales(n, interval)
    C = int(rgb.shape[1])
    img0, with_depth = _level_input(backbone, rgb, depth)
    trunc = list(backbone.truncation_channels)
    levels: list = [None] * n
    rows = torch.empty_like(image_index)
    for l in level_index.unique().tolist():
        sel = level_index == l
        imgs = image_index[sel].unique()  # sorted
        rows[sel] = torch.searchsorted(imgs, image_index[sel])
        x = _rs._resize(img0[imgs], imscale[l % interval])
        for _ in range(l // interval):
            x = _rs._reduce(x)
        x, d = _split_depth(x, C) if with_depth else (x, None)
        f = backbone.level_features([x], None if d is None else [d], rgb.dtype)[0]
        levels[l] = pad_features(f, pady, padx, trunc)
    some = next(lv for lv in levels if lv is not None)
    empty = some.new_zeros((0, some.shape[1], 0, 0))  # a level no configuration reads
    return [empty if lv is None else lv for lv in levels], rows


def level_sizes(height: int, width: int, n: int, interval: int) -> list[tuple[int, int]]:
    """``(H_l, W_l)`` of the ``n`` pyramid levels: C-round(size·sc^−i), then halved (C-round) per octave."""
    imscale = level_image_scales(n, interval)
    sizes: list = [None] * n
    for i in range(min(interval, n)):
        sz = _rs.resize_size(height, width, imscale[i])
        sizes[i] = sz
        for j in range(i + interval, n, interval):
            sz = _rs.reduce_size(*sz)
            sizes[j] = sz
    return sizes


def _canvas_pyramid(backbone, img0, C, with_depth, n, interval, imscale, dtype, pad) -> list[torch.Tensor]:
    """Levels resampled straight into the backbone's canvas (``features/atlas.py``), then its padded features.

    ``img0``: ``(B, C [+ 2], H, W)`` (the depth pair ``(d·v, v)`` appended when ``with_depth``).
    Each level's final (column) pass writes into its slot of one zero canvas, and each
    reduce reads the previous level there: the same numbers as resampling level by level
    and pasting (no per-level images, no copies). The depth canvas is ``num / den`` over the
    whole canvas at once (0 in the gaps, as where no valid reading contributes).
    """
    H, W = int(img0.shape[-2]), int(img0.shape[-1])
    sizes = level_sizes(H, W, n, interval)
    layout = _atlas.make_layout(tuple(sizes), int(backbone.sbin))
    ch, cw = layout.canvas
    canvas = _atlas.zero_canvas(layout, (img0.shape[0], img0.shape[1], ch, cw), img0.dtype, img0.device)
    views = [canvas[:, :, oy : oy + h, ox : ox + w] for (h, w), (oy, ox) in zip(layout.sizes, layout.origins)]
    for i in range(min(interval, n)):
        prev = _rs._resize(img0, imscale[i], out=views[i])
        for j in range(i + interval, n, interval):
            prev = _rs._reduce(prev, out=views[j])
    dep_c = None
    if with_depth:
        num, den = canvas[:, C : C + 1], canvas[:, C + 1 : C + 2]
        # 0 where nothing valid contributes (den = 0 there, and num an exact +0): the same
        # numbers as num / (den + (den <= 0)), in fewer passes
        dep_c = torch.div(num, den).masked_fill_(den <= 0, 0.0)
    return backbone.canvas_features(canvas[:, :C], dep_c, layout, dtype, pad=pad)


class PyramidBuilder(torch.nn.Module):
    """``nn.Module`` twin of :func:`feature_pyramid` holding the backbone, ``interval`` and ``pad``."""

    def __init__(self, backbone, interval: int = 5, pad: int | tuple[int, int] = 3) -> None:
        super().__init__()
        self.backbone = backbone
        self.interval = check_int(interval, "interval", minimum=1)
        self.pad = _parse_pad(pad)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor | None = None) -> FeaturePyramid:
        return feature_pyramid(self.backbone, rgb, depth, interval=self.interval, pad=self.pad)
