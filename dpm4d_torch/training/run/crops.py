"""Positives: the warped, augmented crops, a published model's parts, the feature pyramids."""

from __future__ import annotations

import torch

from dpm4d_torch.training.run.settings import TrainSettings
from dpm4d_torch.training.positives import (box_size_from_joints, crop_inside, flip_example, occlude_lower_body,
                                            warp_crop)
from dpm4d_torch.config import resolve_path
from dpm4d_torch.features.pyramid import feature_pyramid


def _published_mixture(path: str):
    """The :class:`MixtureOfParts` of a pose-release ``.mat`` (``shared:`` paths allowed)."""
    from dpm4d_torch.compat.pose_release import load_model  # deferred: scipy (compat.pose_release), for .mat models only

    m = load_model(str(resolve_path(path)))
    return getattr(m, "mixture", m)


def published_parts(skeleton, published) -> list[tuple[int, int]]:
    """``(part, published part)`` index pairs of the parts of ``skeleton`` that sit at the
    joint of a part of ``published`` (equal ``from_joints["parse"]`` rows: one joint each)."""
    a, b = skeleton.from_joints.get("parse"), published.from_joints.get("parse")
    if a is None or b is None:
        return []
    pairs = []
    for p in range(a.shape[0]):
        same = [q for q in range(b.shape[0]) if torch.equal(a[p], b[q])]
        if same and int((a[p] != 0).sum()) == 1:
            pairs.append((p, same[0]))
    return pairs


def _placed_joints(f: dict) -> torch.Tensor:
    """``(J,)`` bool: the joints that place a positive's parts: the labelled ones, in the frame
    or beyond it (``labelled``; frames without it: the visible ones)."""
    return f.get("labelled", f["visible"]) & torch.isfinite(f["joints"]).all(-1)


def _positive_crops(frames: list[dict], skeleton, settings: TrainSettings | dict, fs: int, sbin: int, dtype) -> dict:
    """Warped, augmented positives: rgb (N, 3, S, S) uint8, depth (N, 1, S, S), points (N, P, 2),
    inside (N, 1, S, S) (the part of each crop showing its frame, ``positives.beyond_frame``
    padding or blank; else None).

    ``settings``: the training's (a ``train`` node is parsed: :meth:`TrainSettings.from_config`)."""
    ts = settings if isinstance(settings, TrainSettings) else TrainSettings.from_config(settings)
    pc = ts.positives
    k0 = pc.label_scale
    box_px = fs * sbin * k0
    side = int(round(pc.crop_boxes * box_px))
    flip_perm = skeleton.flip_tensor() if pc.flip else None
    angles = [0.0] + list(pc.angles)
    oc = pc.occluders  # None: no occluded copies
    occ_p = oc.copies if oc is not None else 0.0
    occ_gen = torch.Generator().manual_seed(ts.seed + 17)
    truncated = pc.keep_truncated
    masked = pc.beyond_frame != "zeros"  # padding / blank: the frame's edge colour repeated, the inside map kept
    outside = "border" if masked else "zeros"
    rgbs, deps, pts, src, ins = [], [], [], [], []
    for f in frames:
        vis = f["visible"] & torch.isfinite(f["joints"]).all(-1)
        if int(vis.sum()) < 2:
            continue
        placed = _placed_joints(f) if truncated else vis
        joints = torch.where(placed[:, None], f["joints"], torch.zeros_like(f["joints"]))
        points = skeleton.part_points(joints[None], "cad60")[0].to(torch.float64)
        sizing = placed if pc.size_from == "placed" else vis
        s = float(box_size_from_joints(f["joints"][None], pc.box_fraction, sizing[None])[0])
        variants = [(f["rgb"], f["depth"], points)]
        if flip_perm is not None:
            variants.append(flip_example(f["rgb"], f["depth"], points, flip_perm))
        for rgb, dep, p in variants:
            centre = (p.amin(0) + p.amax(0)) / 2
            for a in angles:
                r, d, q = warp_crop(rgb, dep, p, centre, box_px / s, side, a, outside=outside)
                m = crop_inside(rgb.shape[-2], rgb.shape[-1], centre, box_px / s, side, a) if masked else None
                rgbs.append(r)
                deps.append(d)
                pts.append(q)
                src.append(f["index"])
                ins.append(m)
                # a copy with a box in front of the legs (positives.occluders)
                if occ_p > 0 and float(torch.rand((), generator=occ_gen)) < occ_p:
                    ro, do = occlude_lower_body(r, d, q, occ_gen, oc.top, oc.margin)
                    rgbs.append(ro)
                    deps.append(do)
                    pts.append(q)
                    src.append(f["index"])
                    ins.append(m)
    if not rgbs:
        raise ValueError("data: no training frame has at least 2 visible joints")
    return {"rgb": torch.stack(rgbs), "depth": torch.stack(deps).to(dtype), "points": torch.stack(pts),
            "box": box_px, "cell": sbin * k0, "source": torch.tensor(src, dtype=torch.int64),
            "inside": torch.stack(ins).to(torch.float32) if masked else None}


def _pyramid(backbone, rgb_u8: torch.Tensor, depth: torch.Tensor | None, interval: int, pad: int, dtype, device):
    rgb = rgb_u8.to(device=device, dtype=dtype)
    dep = depth.to(device=device, dtype=dtype) if (depth is not None and backbone.uses_depth) else None
    with torch.no_grad():
        return feature_pyramid(backbone, rgb, dep, interval=interval, pad=pad)
