"""Foreground (person) segmentation of depth maps with MSER (paper §2.2, equations 5-6).

Pipeline, per frame (``foreground_mask``):

1. **Working resolution.** Frames larger than ``max_pixels`` are subsampled by an integer
   stride ``k`` (nearest, no averaging across depth edges); the camera is scaled with them.
2. **Floor removal** (``remove_floor``). A floor touches the person's feet at the same depth,
   so every extremal region containing the person would also contain the floor in front of
   it. A RANSAC over planes through local triplets of valid points (a random pixel of the
   lower image half and two within ``max(H, W) / 8`` of it), restricted to planes whose
   normal is within ``floor_max_tilt_deg`` of the camera's up axis (-y), keeps the plane with
   the most inliers (``|distance| < floor_tol`` mm) **that has (almost) nothing below it**
   (at most ``floor_max_below`` of the points lie more than ``3 floor_tol`` under it: a floor
   is the lowest surface; a horizontal cut through a person or a table top is not). If its
   inliers are at least ``floor_min_fraction`` of the valid pixels, it is refitted by least
   squares and the pixels within ``floor_tol`` of it (or under it) are dropped.
3. **8-bit image.** ``g = round(254 (clip(z, near, far) - near) / (far - near))``: near is
   dark, one grey level is ``(far - near) / 254`` mm (30.3 mm with the defaults); pixels
   without a reading (0) and floor pixels are 255 (the farthest level, so they never join a
   near region); a 3x3 median removes isolated survivors.
4. **Extremal regions.** OpenCV's MSER (Matas et al. 2004) with ``delta`` (Δ of eq. 5, grey
   levels), ``min_area``/``max_area`` (fractions of the image; ``max_area`` is T of eq. 6:
   regions with ``|R| > T`` are removed) and ``max_variation``. OpenCV scores a region by
   its growth since level ``L - Δ`` and only at levels where it grows, so a region that forms
   quickly (noisy depth inside a person) and then stays constant up to a big merge (the
   wall behind, or the hole level) — the most stable region of all by eq. 5 — is never
   reported. So the components of ``g <= L`` at a few extra thresholds are added: ``L = 254``
   and up to ``max_levels`` valleys of the grey-level histogram (depth layers separated by
   empty space). All candidates are then treated alike (steps 5-6).
5. **Person rule** for each region R (only dark regions: R is the connected component of
   ``g <= L`` at its own level ``L = max g(R)``; regions at the hole level are dropped), with
   ``z`` the median depth of R (from its grey levels) and the camera's ``fx, fy``: metric area
   ``|R| z² / (fx fy)`` in ``[min_person_area_m2, max_person_area_m2]``; bounding-box height
   ``h z / fy`` in ``[min_person_height, max_person_height]`` mm and width ``w z / fx``
   ``<= max_person_width`` mm; 5-95 % depth range ``<= max_depth_spread`` mm; area at most
   ``max_fill_ratio`` of the bounding box, also after a 5x5 opening (boxes, cabinets, wall
   strips fill 0.8-1, a thin visible edge aside; people, with limbs and gaps, 0.2-0.6); with ``reject_corner_regions``, not touching two adjacent
   image borders (within 2.5 % of the image size: wall pieces cut off by the floor removal
   and an image corner — a person standing in a corner of the frame is lost with them).
5b. **Split at depth jumps** (``max_depth_jump``; only regions containing a jump). A box in
   front of the legs joins the person's extremal region. Jump pixels are those with a
   reading nearer by more than ``max_depth_jump`` mm within 2 pixels along a row or column;
   the region minus its jump pixels and its pixels without a reading falls apart into
   4-connected parts, each judged by the person rule; pieces too small to be a person or an
   object (metric area below ``min_person_area_m2``) that touch a kept part join it
   (self-occlusion: an arm in front of the torso); an occluding box is larger and fails the
   rule on its own. Cut pixels of a kept region next to the mask are given back afterwards
   (holes, and far-side pixels within the part's depth range ± ``max_depth_jump``).
   With ``cut_regions`` the extra thresholds of step 4 are also taken with the far sides of
   the jumps (and the holes) removed, their eq. 5 growth measured in that cut image: a
   person behind a counter that fills half the frame joins the counter in every component
   of ``g <= L``, larger than T, so step 5b never sees it; cut at the jump, the person's
   visible part is a region of its own (``min_person_height`` 450 mm lets the torso and
   head above a counter pass). A part cut out so is dropped when most pixels 3-4 pixels
   around it (holes counted as far) are nearer by more than ``max_depth_jump``: the wall
   seen between the legs, not a person behind something.
6. **Most stable first.** Eq. 5's ``S = (|R_{L+Δ}| - |R|) / |R|`` is computed exactly for each
   dark region (flood fill of ``g <= L + Δ`` from R); regions are judged (steps 5, 5b) in
   increasing S, a region already wholly inside the mask is skipped, and a kept part
   overlapping the mask is dropped (extremal regions nest). The union of the kept parts is
   the mask (several people give several parts).
6b. **Near fragments** (``attach_near_fragments``). A hand or forearm reaching towards the
   camera lies nearer than the torso by more than ``max_depth_jump``: a region of its own,
   too small for the person rule, kept from the torso's part by the cut band and the edge's
   missing readings. With the step, every 4-connected piece of readings nearer than all kept
   parts, within 3 pixels of the mask, whose metric area is at least
   ``near_fragment_min_area_m2`` (the mixed pixels along an occluder's edge are smaller) and
   below ``min_person_area_m2`` (an occluder before the person is larger), joins the mask.
7. **Holes.** Background components enclosed by the mask made mostly (``>= 50 %``) of
   no-reading pixels are filled (Kinect holes on the person); enclosed components with real
   depth (e.g. wall seen between arm and body) stay background. At a reduced working
   resolution the mask is upsampled (nearest) and full-resolution pixels whose depth is
   outside the kept regions' depth range (± ``2 delta`` levels) are removed.
8. **Fallback** (``fallback``). Where no region passes the person rule, the same regions
   are judged again (steps 5-7) with regions touching two adjacent borders allowed and
   ``fallback_min_person_height`` for the height limit: the strict rules take a close
   person cut by the frame's top and side for a wall piece, and the head and shoulders
   above a counter for too small. A frame with a person found is segmented as without the
   fallback. On 240 frames of new videos of
   each synthetic domain the strict pass kept nothing in 11 % (A) and 17 % (B) of the
   frames (docs/results/crossdomain.md).

Everything runs on CPU NumPy/OpenCV per frame in float32 (MSER is not batched; float32 and
float64 inputs give identical masks); the tensors in and out are torch. Where the paper is
silent (the 8-bit mapping, the person rule, the floor, the extra thresholds) the choices
above are ours. Known failures (seen on the synthetic set): a person touching furniture or a
side wall at the same depth in the image merges with it (the region is then rejected or
over-segmented); a person sitting on a sofa likewise.

One frame's segmentation (the settings and steps 1-8) is :mod:`dpm4d_torch.segmentation.mser_frame`
(its names importable from here too); this module is the batched, torch-facing side.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any, Mapping

import numpy as np
import torch

from dpm4d_torch._validation import check_depth, check_image, check_tensor
from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera
from dpm4d_torch.geometry.registration import register_depth
from dpm4d_torch.segmentation.mser_frame import (  # noqa: F401  (the frame's names: re-exported)
    MSERSettings,
    _as_camera,
    _far_side_of_jumps,
    _fill_holes,
    _floor_pixels,
    _flood_area,
    _mask_one,
    _opened_fill,
    _segment_frame,
    _split_and_judge,
    _valley_levels,
    to_gray8,
)


__all__ = ["MSERSettings", "MSERSegmenter", "foreground_mask", "apply_mask", "mask_iou", "to_gray8"]


def foreground_mask(
    depth: torch.Tensor,
    camera: PinholeCamera | CameraRig | dict | None = None,
    settings: MSERSettings | None = None,
    **overrides: Any,
) -> torch.Tensor:
    """Person foreground of depth maps by MSER (paper §2.2, eqs. 5-6; steps in the module docstring).

    Args:
        depth: ``(B, 1, H, W)`` floating mm, 0 = no reading (finite, >= 0).
        camera: the depth camera (a ``PinholeCamera``, a rig — its depth camera is used —, or
            its dict); resized to ``(W, H)`` if its size differs; default CAD-60's
            ``cad60_perspective()`` (Kinect v1 field of view).
        settings: an :class:`MSERSettings`; keyword ``overrides`` replace single fields.

    Returns:
        ``(B, 1, H, W)`` bool mask on ``depth``'s device, True = person.

    Example:
        >>> from dpm4d_torch.segmentation.scenes import render_person_scene
        >>> sc = render_person_scene(0)
        >>> m = foreground_mask(torch.from_numpy(sc.depth)[None, None])
        >>> m.shape, m.dtype
        (torch.Size([1, 1, 240, 320]), torch.bool)
    """
    check_tensor(depth, "depth", ["B", 1, "H", "W"], floating=True)
    # finite / non-negative checks in NumPy: single-threaded, cheaper than torch's parallel
    # reductions on a loaded machine (same messages as _validation.check_depth)
    # float32 inside whatever the input dtype (mm readings are exact in float32): float32
    # and float64 inputs give identical masks
    d = depth.detach().to("cpu", torch.float32).numpy()
    bad = ~np.isfinite(d)
    if bad.any():
        raise ValueError(f"depth: contains {int(bad.sum())} NaN or infinite values")
    if (d < 0).any():
        raise ValueError("depth: depth must be >= 0 millimetres (0 = no reading); found negative values")
    s = settings if settings is not None else MSERSettings()
    if not isinstance(s, MSERSettings):
        raise ValueError(f"settings: expected MSERSettings, got {type(s).__name__}")
    if overrides:
        unknown = set(overrides) - set(asdict(s))
        if unknown:
            raise ValueError(f"unknown MSER setting(s): {sorted(unknown)}")
        s = MSERSettings(**{**asdict(s), **overrides})
    b, _, h, w = depth.shape
    cam = _as_camera(camera, h, w)
    out = np.zeros((b, 1, h, w), dtype=bool)
    for i in range(b):
        out[i, 0] = _segment_frame(d[i, 0], cam, s)
    return torch.from_numpy(out).to(depth.device)


class MSERSegmenter:
    """Holds the MSER settings and the Table 1 switches; ``segmenter(depth) -> mask``.

    A plain callable rather than an ``nn.Module``: it has no tensors, and ``train`` (a switch
    here) would shadow ``nn.Module.train()``. Built from ``configs/segmentation/mser.yaml``.

    Args:
        train: use the segmentation on training images (Table 1 "B. training").
        test: use it on test images (Table 1 "B. testing").
        camera: default depth camera (see :func:`foreground_mask`).
        train_overrides: fields of :class:`MSERSettings` replaced where training images are
            segmented (:meth:`training_segmenter`); ``None``: the same settings.
        **settings: fields of :class:`MSERSettings`.
    """

    def __init__(self, train: bool = True, test: bool = True, camera: Any = None,
                 train_overrides: Mapping[str, Any] | None = None, **settings: Any) -> None:
        if not isinstance(train, bool) or not isinstance(test, bool):
            raise ValueError(f"train/test: expected bools, got {train!r}, {test!r}")
        fields = set(asdict(MSERSettings()))
        unknown = set(settings) - fields
        if unknown:
            raise ValueError(f"unknown MSER setting(s): {sorted(unknown)}")
        if train_overrides is not None and not isinstance(train_overrides, Mapping):
            raise ValueError(f"train_overrides: expected a mapping of MSER settings, got {type(train_overrides).__name__}")
        overrides = dict(train_overrides or {})
        unknown = set(overrides) - fields
        if unknown:
            raise ValueError(f"train_overrides: unknown MSER setting(s): {sorted(unknown)}")
        self.train = train
        self.test = test
        self.camera = camera
        self.settings = MSERSettings(**settings)
        self.train_settings = replace(self.settings, **overrides)

    def training_segmenter(self) -> "MSERSegmenter":
        """The segmenter of training images: :attr:`train_settings` (the settings with
        ``train_overrides`` replaced)."""
        return MSERSegmenter(train=self.train, test=self.test, camera=self.camera, **asdict(self.train_settings))

    def __call__(self, depth: torch.Tensor, camera: Any = None) -> torch.Tensor:
        """``(B, 1, H, W)`` mm → ``(B, 1, H, W)`` bool (see :func:`foreground_mask`)."""
        return foreground_mask(depth, camera if camera is not None else self.camera, self.settings)

    def __repr__(self) -> str:
        extra = "" if self.train_settings == self.settings else f", train_settings={self.train_settings}"
        return f"MSERSegmenter(train={self.train}, test={self.test}, settings={self.settings}{extra})"


def apply_mask(
    rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, rig: CameraRig | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Apply a depth-frame foreground mask to depth and, through registration, to RGB (Figure 2).

    Args:
        rgb: ``(B, 3, H, W)`` floating 0..255 (or uint8).
        depth: ``(B, 1, H_d, W_d)`` floating mm.
        mask: ``(B, 1, H_d, W_d)`` bool, in the depth image (``foreground_mask``'s output).
        rig: ``None`` or a registered rig (same camera, identity extrinsic): the mask is used on
            the RGB pixels directly (CAD-60, sizes must match). Otherwise the masked depth is
            registered into the RGB image (``geometry.registration.register_depth``, Fig. 2 (c))
            and the RGB mask is where it has a reading, closed by a 3x3 morphological closing
            to bridge splatting gaps.

    Returns:
        ``(rgb_masked, depth_masked, rgb_mask)``: rgb with background 0 (same dtype), depth
        with background 0, and the ``(B, 1, H, W)`` bool mask used on the RGB image.
    """
    if isinstance(rgb, torch.Tensor) and rgb.dtype == torch.uint8:
        check_tensor(rgb, "rgb", ["B", 3, "H", "W"])
    else:
        check_image(rgb, "rgb", channels=3)
    depth = check_depth(depth, "depth")
    check_tensor(mask, "mask", ["B", 1, "H", "W"], dtypes=(torch.bool,))
    if tuple(mask.shape) != tuple(depth.shape):
        raise ValueError(f"mask: shape {tuple(mask.shape)} differs from depth's {tuple(depth.shape)}")
    if rgb.shape[0] != depth.shape[0]:
        raise ValueError(f"rgb: batch {rgb.shape[0]} differs from depth's {depth.shape[0]}")
    depth_m = torch.where(mask, depth, torch.zeros((), dtype=depth.dtype, device=depth.device))
    registered = rig is None or (rig.depth == rig.rgb and rig.rgb_from_depth == CameraRig(rig.rgb, rig.rgb).rgb_from_depth)
    if registered:
        if tuple(rgb.shape[-2:]) != tuple(depth.shape[-2:]):
            raise ValueError(
                f"rgb: size {tuple(rgb.shape[-2:])} differs from depth's {tuple(depth.shape[-2:])}; pass the rig"
            )
        rgb_mask = mask
    else:
        reg = register_depth(depth_m, rig.depth, rig.rgb, rig.transform(depth.dtype, depth.device),
                             tuple(rgb.shape[-2:]))
        m = (reg > 0).to(depth.dtype)
        m = torch.nn.functional.max_pool2d(m, 3, 1, 1)
        m = -torch.nn.functional.max_pool2d(-m, 3, 1, 1)
        rgb_mask = m > 0
    rgb_m = torch.where(rgb_mask, rgb, torch.zeros((), dtype=rgb.dtype, device=rgb.device))
    return rgb_m, depth_m, rgb_mask


def mask_iou(pred: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Intersection over union per image: ``(B, 1, H, W)`` bool pair → ``(B,)`` float64 (1 if both empty)."""
    check_tensor(pred, "pred", ["B", 1, "H", "W"], dtypes=(torch.bool,))
    check_tensor(truth, "truth", ["B", 1, "H", "W"], dtypes=(torch.bool,))
    if pred.shape != truth.shape:
        raise ValueError(f"truth: shape {tuple(truth.shape)} differs from pred's {tuple(pred.shape)}")
    inter = (pred & truth).flatten(1).sum(1).double()
    union = (pred | truth).flatten(1).sum(1).double()
    return torch.where(union > 0, inter / union.clamp(min=1), torch.ones_like(union))
