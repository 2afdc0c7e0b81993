"""Swappable feature backbones: what the part filters of equation 2 are applied to.

A backbone declares what it produces (``channels``, cell size ``sbin``, named channel
``groups``, the ``truncation_channels`` that the pyramid sets to 1 in its padding, and
whether it ``uses_depth``), so the part filters and pyramid scales follow from it. It is
chosen in hydra config by ``_target_`` (``configs/features/{hog,hog_rgbd,hog_learned,conv}.yaml``); a new
backbone is one class and one config file. :data:`BACKBONES` is a tiny name → class lookup
for code that does not use hydra.

Cell grid (shared by every backbone, so that they are interchangeable): for an image of
``H × W`` pixels the output has ``C-round(H/sbin) − 2`` rows and ``C-round(W/sbin) − 2``
columns; output cell ``(i, j)`` covers pixels ``[(i+1)·sbin, (i+2)·sbin)`` ×
``[(j+1)·sbin, (j+2)·sbin)`` (0-based, y down, x right) — the HOG grid with its 1-cell
border dropped.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from dpm4d_torch._validation import check_depth, check_int, check_positive
from dpm4d_torch.features import atlas as _atlas
from dpm4d_torch.features import hog as _hog
from dpm4d_torch.features.depth import (DEFAULT_DEPTH_SCALE, _fill_holes, _masked_gradients, _masked_gradients_sq,
                                        _missing_fraction_canvas)
from dpm4d_torch.features.frontend import ImageFrontEnd

__all__ = ["Backbone", "HogBackbone", "HogRGBDBackbone", "HogLearnedBackbone", "ConvBackbone", "BACKBONES",
           "build_backbone"]


class Backbone(nn.Module):
    """Base class: ``forward(rgb (B, 3, H, W) 0..255, depth (B, 1, H, W) mm | None) -> (B, channels, h, w)``.

    Attributes:
        channels: number of output channels.
        sbin: cell size in pixels (the stride of the output grid).
        groups: channel ranges by name, ``{"rgb": (0, 32), "depth": (32, 64)}`` (end exclusive).
        truncation_channels: channels that the pyramid sets to 1 in its padding (0 elsewhere).
        uses_depth: whether ``depth`` is required.
    """

    channels: int
    sbin: int
    groups: dict[str, tuple[int, int]]
    truncation_channels: list[int]
    uses_depth: bool

    def check_inputs(self, rgb: object, depth: object) -> None:
        """Boundary checks shared by all backbones (shapes, dtype, finite, size, depth >= 0)."""
        _hog._check(rgb, "rgb", self.sbin, channels=(3,))
        if self.uses_depth:
            if depth is None:
                raise ValueError(f"depth: {type(self).__name__} uses depth; got depth=None")
            check_depth(depth, "depth")
            if depth.shape[0] != rgb.shape[0] or depth.shape[-2:] != rgb.shape[-2:]:
                raise ValueError(
                    f"depth: expected shape ({rgb.shape[0]}, 1, {rgb.shape[2]}, {rgb.shape[3]}) registered to rgb, "
                    f"got {tuple(depth.shape)}"
                )

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor | None = None) -> torch.Tensor:
        self.check_inputs(rgb, depth)
        return self.features(rgb, depth)

    exact_levels: bool = False
    """Whether the pyramid should resample levels in float64 in the reference's order (HOG:
    its orientation bins are discontinuous, see ``features/resample.py``)."""

    def features(self, rgb: torch.Tensor, depth: torch.Tensor | None) -> torch.Tensor:
        """The computation without checks (inputs already validated)."""
        raise NotImplementedError

    def prepare_depth(self, depth: torch.Tensor) -> torch.Tensor:
        """Per-frame depth preprocessing, applied once at full resolution before the pyramid
        resamples (``(B, 1, H, W)`` mm -> same). Default: none."""
        return depth

    def level_features(
        self, rgbs: list[torch.Tensor], depths: list[torch.Tensor] | None, dtype: torch.dtype
    ) -> list[torch.Tensor]:
        """Features of several (already validated) images of different sizes, e.g. pyramid levels.

        Args:
            rgbs: ``(B, 3, H_l, W_l)`` images; depths: matching ``(B, 1, H_l, W_l)`` mm, already
                passed through :meth:`prepare_depth` (at the frame's resolution), or None.
            dtype: dtype of the results.

        Returns:
            ``[features(rgbs[l], depths[l]) for l]`` as ``dtype`` (for a backbone whose
            ``prepare_depth`` is the identity); subclasses may batch them.
        """
        ds = depths if depths is not None else [None] * len(rgbs)
        return [self.features(r, d).to(dtype) for r, d in zip(rgbs, ds)]


class HogBackbone(Backbone):
    """The reference's 32-d RGB HOG (:func:`dpm4d_torch.features.hog.hog`); ignores depth.

    Output ``(B, 32, C-round(H/sbin) − 2, C-round(W/sbin) − 2)``, truncation channel 31.
    """

    def __init__(self, sbin: int = 4) -> None:
        super().__init__()
        self.sbin = check_int(sbin, "sbin", minimum=1)
        self.channels = _hog.NUM_FEATURES
        self.groups = {"rgb": (0, _hog.NUM_FEATURES)}
        self.truncation_channels = [_hog.TRUNCATION_CHANNEL]
        self.uses_depth = False

    exact_levels = True

    def features(self, rgb, depth):
        return self.level_features([rgb], None, rgb.dtype)[0]

    def level_features(self, rgbs, depths, dtype):
        return _hog.hog_levels(rgbs, self.sbin, dtype)

    def canvas_features(self, rgb_canvas, depth_canvas, layout, dtype, pad=None):
        """Features of all levels packed in one canvas (``features/atlas.py``; the pyramid's fast path).

        Args:
            rgb_canvas: ``(B, 3, CH, CW)`` float64, the levels at ``layout.origins``, 0 elsewhere.
            depth_canvas: ignored.
            layout: the :class:`dpm4d_torch.features.atlas.Layout` (``sbin`` = this backbone's).
            dtype: dtype of the results.
            pad: ``(pady, padx)``: return the levels already padded as
                ``pyramid.pad_features`` with this backbone's truncation channels.

        Returns:
            One ``(B, 32, h_l, w_l)`` tensor per level, as :meth:`level_features` (padded
            with ``pad``).
        """
        feats = _atlas.native_hog(rgb_canvas, None, 0.0, layout, dtype, pad)  # the C kernel, where it runs
        if feats is not None:
            return feats
        return _atlas.hog_bands([lambda r0, r1, ws: _hog._gradients_sq(rgb_canvas[:, :, r0 : r1 + 2], ws)], layout,
                                dtype, pad)


class HogRGBDBackbone(Backbone):
    """RGB HOG ⊕ depth HOG on the same cell grid, 64 channels (φ_rgb, φ_depth of equation 2).

    Channels 0..31: :func:`hog.hog` of ``rgb``; 32..63: :func:`depth.depth_hog` of ``depth``
    (mm, registered to rgb, 0 = hole; see ``features/depth.py`` for how holes are treated).
    Groups ``{"rgb": (0, 32), "depth": (32, 64)}``; truncation channels 31 and 63.

    ``missing_channel=True``: channel 63 carries, inside the image, the fraction of each
    cell's pixels with no depth after filling (:func:`depth.missing_fraction`; HOG leaves it
    0 there, the padding keeps 1), so templates can score "no body here" (outside the MSER
    foreground) apart from "smooth body here": depth HOG is near 0 for both. Off (False): the
    published features, and every checkpoint saved before the option existed (on, the
    default synthetic set's test subject got worse: docs/results/training.md).
    """

    def __init__(self, sbin: int = 4, depth_scale: float = DEFAULT_DEPTH_SCALE, fill_iterations: int = 4,
                 fill_radius: int = 2, missing_channel: bool = False) -> None:
        super().__init__()
        if not isinstance(missing_channel, bool):
            raise ValueError(f"missing_channel: expected true or false, got {missing_channel!r}")
        self.missing_channel = missing_channel
        self.sbin = check_int(sbin, "sbin", minimum=1)
        self.depth_scale = float(check_positive(depth_scale, "depth_scale"))
        self.fill_iterations = check_int(fill_iterations, "fill_iterations", minimum=0)
        self.fill_radius = check_int(fill_radius, "fill_radius", minimum=1)
        n = _hog.NUM_FEATURES
        self.channels = 2 * n
        self.groups = {"rgb": (0, n), "depth": (n, 2 * n)}
        self.truncation_channels = [_hog.TRUNCATION_CHANNEL, n + _hog.TRUNCATION_CHANNEL]
        self.uses_depth = True

    exact_levels = True

    def features(self, rgb, depth):
        return self.level_features([rgb], [self.prepare_depth(depth)], rgb.dtype)[0]

    def prepare_depth(self, depth):
        """Hole filling (``features/depth.py`` step 1) in float64; unfilled holes stay 0."""
        return _fill_holes(depth.to(torch.float64), self.fill_iterations, self.fill_radius)[0]

    def level_features(self, rgbs, depths, dtype):
        # All levels in one canvas (features/atlas.py); depths are already filled
        # (prepare_depth), so only the masking of step 2 runs per level.
        f64 = torch.float64
        layout = _atlas.make_layout(tuple((int(x.shape[-2]), int(x.shape[-1])) for x in rgbs), self.sbin)
        rgb_c = _atlas.paste([x.to(f64) for x in rgbs], layout)
        dep_c = _atlas.paste([d.to(f64) for d in depths], layout)
        return self.canvas_features(rgb_c, dep_c, layout, dtype)

    def canvas_features(self, rgb_canvas, depth_canvas, layout, dtype, pad=None):
        """Features of all levels packed in one canvas (``features/atlas.py``; the pyramid's fast path).

        Args:
            rgb_canvas: ``(B, 3, CH, CW)`` float64, the levels at ``layout.origins``, 0 elsewhere.
            depth_canvas: ``(B, 1, CH, CW)`` float64 mm, already filled (:meth:`prepare_depth`),
                0 in holes and gaps.
            layout: the :class:`dpm4d_torch.features.atlas.Layout` (``sbin`` = this backbone's).
            dtype: dtype of the results.
            pad: ``(pady, padx)``: return the levels already padded as
                ``pyramid.pad_features`` with this backbone's truncation channels (31, 63).

        Returns:
            One ``(B, 64, h_l, w_l)`` tensor per level, as :meth:`level_features` (padded
            with ``pad``).
        """
        rgb_c, dep_c = rgb_canvas, depth_canvas
        if _atlas.needs_graph(rgb_c, dep_c):
            # autograd: kornia's gradients of both canvases, stacked, through the differentiable
            # votes and normalisation (the same numbers as the kernels below)
            (gx, gy), (dx, dy) = _hog.gradients(rgb_c), _masked_gradients(dep_c, self.depth_scale)
            feats = _atlas.hog_graph(torch.cat([gx, dx]), torch.cat([gy, dy]), layout, dtype, pad, groups=2)
        else:
            # One HOG pass over both: RGB and depth are stacked on the batch axis (the C kernel's
            # bins and magnitudes where it runs).
            feats = _atlas.native_hog(rgb_c, dep_c, self.depth_scale, layout, dtype, pad, groups=2)
        if feats is None:
            feats = _atlas.hog_bands(
                [lambda r0, r1, ws: _hog._gradients_sq(rgb_c[:, :, r0 : r1 + 2], ws),
                 lambda r0, r1, ws: _masked_gradients_sq(dep_c[:, :, r0 : r1 + 2], self.depth_scale, ws)],
                layout, dtype, pad, groups=2)
        if pad is None:
            B = rgb_c.shape[0]
            feats = [torch.cat([f[:B], f[B:]], dim=1) for f in feats]
        if self.missing_channel:
            t = self.truncation_channels[1]
            py, px = (0, 0) if pad is None else (pad[0] + 1, pad[1] + 1)
            for f, m in zip(feats, _missing_fraction_canvas(dep_c, layout)):
                f[:, t : t + 1, py : py + m.shape[-2], px : px + m.shape[-1]] = m
        return feats


class HogLearnedBackbone(HogRGBDBackbone):
    """:class:`HogRGBDBackbone` behind a learnable RGB front-end (``features/frontend.py``).

    Each pyramid level's RGB image goes through :class:`ImageFrontEnd` (colour mixing, then a
    per-channel 3×3 filter), then the fixed, differentiable RGB HOG; depth HOG is as in
    :class:`HogRGBDBackbone` (a learned filter would mix holes into valid depth). The
    hinge-loss SGD trains the front-end end to end with the templates (``training/run.py``
    treats a backbone with trainable parameters as learned: minibatch solver, pyramids through
    the backbone at every step). At initialisation the front-end is the identity and the
    features equal ``hog_rgbd``'s bit for bit.

    Same channels, groups and truncation channels as :class:`HogRGBDBackbone`; arguments as
    there. The pyramid resamples level by level (no canvas fast path: the front-end runs on
    each level's image before the levels are packed).
    """

    canvas_features = None  # the pyramid's generic path: resample, then level_features

    def __init__(self, sbin: int = 4, depth_scale: float = DEFAULT_DEPTH_SCALE, fill_iterations: int = 4,
                 fill_radius: int = 2, missing_channel: bool = False) -> None:
        super().__init__(sbin, depth_scale, fill_iterations, fill_radius, missing_channel)
        self.frontend = ImageFrontEnd(3)

    def level_features(self, rgbs, depths, dtype):
        # The front-end in float64 (the levels' exact dtype; its parameters cast to it), then
        # HogRGBDBackbone's canvas HOG: the C kernel without autograd, hog_graph with it.
        f64 = torch.float64
        layout = _atlas.make_layout(tuple((int(x.shape[-2]), int(x.shape[-1])) for x in rgbs), self.sbin)
        rgb_c = _atlas.paste([self.frontend(x.to(f64)) for x in rgbs], layout)
        dep_c = _atlas.paste([d.to(f64) for d in depths], layout)
        return HogRGBDBackbone.canvas_features(self, rgb_c, dep_c, layout, dtype)


class ConvBackbone(Backbone):
    """A learned, differentiable RGB-D feature that can replace HOG end to end.

    Input: the 4 channels ``rgb/255 − 0.5`` and ``depth/1000`` (metres; holes stay 0, the
    network sees them as such) — or only the 3 RGB ones with ``use_depth=False``.
    Layers: ``pixel_layers`` 3×3 convolutions (+ReLU) of width ``hidden`` at full
    resolution, average pooling over ``sbin × sbin`` cells, ``cell_layers`` 3×3
    convolutions (+ReLU between them) at cell resolution ending in ``channels − 1``
    features, then one truncation channel (0 inside the image, set to 1 in the pyramid
    padding), so ``channels`` includes it. The output is cropped to the shared cell grid
    (module doc): cells ``1 .. C-round(H/sbin) − 2`` of the pooled map.

    Shapes: ``(B, 3, H, W)``, ``(B, 1, H, W)`` → ``(B, channels, C-round(H/sbin) − 2,
    C-round(W/sbin) − 2)``, dtype of the parameters (cast the module for float64).
    """

    def __init__(self, sbin: int = 4, channels: int = 32, hidden: int = 16, pixel_layers: int = 1,
                 cell_layers: int = 2, use_depth: bool = True, seed: int | None = 0) -> None:
        super().__init__()
        self.sbin = check_int(sbin, "sbin", minimum=1)
        self.channels = check_int(channels, "channels", minimum=2)
        hidden = check_int(hidden, "hidden", minimum=1)
        pixel_layers = check_int(pixel_layers, "pixel_layers", minimum=1)
        cell_layers = check_int(cell_layers, "cell_layers", minimum=1)
        # Constructor arguments kept as attributes (checkpoints rebuild the module from them).
        self.hidden, self.pixel_layers, self.cell_layers = hidden, pixel_layers, cell_layers
        self.use_depth = bool(use_depth)
        self.seed = None if seed is None else int(seed)
        self.uses_depth = bool(use_depth)
        self.groups = {"learned": (0, self.channels - 1), "truncation": (self.channels - 1, self.channels)}
        self.truncation_channels = [self.channels - 1]
        gen = torch.Generator().manual_seed(int(seed)) if seed is not None else None
        cin = 4 if self.uses_depth else 3
        pix = []
        for i in range(pixel_layers):
            pix.append(nn.Conv2d(cin if i == 0 else hidden, hidden, 3, padding=1))
        self.pixel = nn.ModuleList(pix)
        cell = []
        for i in range(cell_layers):
            cout = self.channels - 1 if i == cell_layers - 1 else hidden
            cell.append(nn.Conv2d(hidden, cout, 3, padding=1))
        self.cell = nn.ModuleList(cell)
        if gen is not None:
            with torch.no_grad():
                for m in list(self.pixel) + list(self.cell):
                    fan_in = m.weight[0].numel()
                    m.weight.copy_(torch.randn(m.weight.shape, generator=gen) * (2.0 / fan_in) ** 0.5)
                    m.bias.zero_()

    def features(self, rgb, depth):
        dtype = self.pixel[0].weight.dtype
        x = rgb.to(dtype) / 255.0 - 0.5
        if self.uses_depth:
            x = torch.cat([x, depth.to(dtype) / 1000.0], dim=1)
        for conv in self.pixel:
            x = F.relu(conv(x))
        x = F.avg_pool2d(x, self.sbin, stride=self.sbin)
        for i, conv in enumerate(self.cell):
            x = conv(x)
            if i < len(self.cell) - 1:
                x = F.relu(x)
        hc, wc = _hog.hog_cells(rgb.shape[-2], rgb.shape[-1], self.sbin)
        x = x[:, :, 1 : hc - 1, 1 : wc - 1]
        trunc = torch.zeros_like(x[:, :1])
        return torch.cat([x, trunc], dim=1)


BACKBONES = {"hog": HogBackbone, "hog_rgbd": HogRGBDBackbone, "hog_learned": HogLearnedBackbone, "conv": ConvBackbone}
"""Name → class, the same names as ``configs/features/<name>.yaml``, for non-hydra users."""


def build_backbone(name: str, **kwargs) -> Backbone:
    """``BACKBONES[name](**kwargs)`` with a clear error for an unknown name."""
    if name not in BACKBONES:
        raise ValueError(f"name: unknown backbone {name!r}; expected one of {sorted(BACKBONES)}")
    return BACKBONES[name](**kwargs)
