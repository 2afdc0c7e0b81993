"""The training frames: the dataset, its segmented depth, the negative images and the person-free rooms."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from dpm4d_torch.data.clutter import clutter_images
from dpm4d_torch.data.negatives import NegativeFrames, NegativePhotos
from dpm4d_torch.segmentation import segment_depth  # Algorithm 1's own line 8
from dpm4d_torch.training.run.config import _instantiate
from dpm4d_torch.config import resolve_path
from dpm4d_torch.data.synthetic import empty_rooms, ensure_dataset
from dpm4d_torch._train_settings import PHOTOS_DEPTH
from dpm4d_torch._validation import setting_choice
from dpm4d_torch._config_checks import check_mixed_data



def _dataset(cfg: dict, subjects_key: str = "train_subjects"):
    data = cfg["data"]
    root = Path(os.path.expanduser(str(data["root"])))
    if data.get("generate"):
        ensure_dataset(root, **data["generate"])
    if not root.is_dir():
        raise ValueError(f"data.root: no such folder: {root}")
    if data.get(subjects_key) is None:  # photo sets (data=coco_keypoints, data=mpii) have no subjects
        return root, _instantiate(data["dataset"], root=str(root))
    return root, _instantiate(data["dataset"], root=str(root), subjects=list(data[subjects_key]))


def _training_sets(cfg: dict, num_frames: int | None) -> list[tuple[str, Path, object, list[int]]]:
    """Where the training frames come from, as ``(key, root, dataset, indices)``: ``data``
    (``num_frames`` of it, evenly spaced; null: all) and each ``data.mix_with`` set
    (``data.mix_frames`` of it; their folders generated on first use, as ``data``'s)."""
    root, ds = _dataset(cfg)
    sets = [("data", root, ds, _even_subset(len(ds), num_frames))]
    for i, m in enumerate(check_mixed_data(cfg["data"])):
        mroot, mds = _dataset({"data": m})
        sets.append((f"data.mix_with[{i}]", mroot, mds, _even_subset(len(mds), cfg["data"].get("mix_frames"))))
    return sets


def _segmenter(cfg: dict):
    seg = cfg.get("segmentation")
    if not seg or not bool(seg.get("train", False)):
        return None
    seg = _instantiate({k: v for k, v in seg.items() if k not in ("train", "test")})
    # the settings of training images (MSERSegmenter's train_overrides); another segmenter as it is
    return seg.training_segmenter() if hasattr(seg, "training_segmenter") else seg


def _segmented(depth: torch.Tensor, segmenter, background: float = 0.0) -> torch.Tensor:
    """``depth (1, H, W)`` with the readings outside the segmenter's foreground set to ``background``
    mm (0: no reading, as the evaluation pipeline does; holes stay holes)."""
    out, keep = segment_depth(depth[None], segmenter)
    out, keep = out[0], keep[0]
    if background:
        out = torch.where(~keep & (depth > 0), torch.full((), float(background), dtype=depth.dtype), out)
    return out


def _even_subset(n: int, k: int | None) -> list[int]:
    if k is None or k >= n:
        return list(range(n))
    return sorted({int(round(i * (n - 1) / max(k - 1, 1))) for i in range(k)})


def _load_frames(ds, indices: list[int], segmenter, dtype, background: float = 0.0) -> list[dict]:
    frames = []
    for i in indices:
        it = ds[i]
        if it.get("depth") is None:  # an RGB photo (data.photos): no reading anywhere, for RGB models
            it["depth"] = torch.zeros((1, *it["rgb"].shape[-2:]), dtype=dtype)
        depth = it["depth"].to(dtype)
        if segmenter is not None:
            depth = _segmented(depth, segmenter, background)
        j2d = it["joints_2d"].to(torch.float64)
        # labelled joints, in the image or not: a truncated person's joints beyond the frame
        # still place its parts (in the crop's padding, as the reference's labels do)
        labelled = torch.isfinite(j2d).all(-1)
        if "confidence" in it and "joints_3d" in it:  # CAD-60 layout (photo sets: their visible = labelled)
            labelled &= (it["confidence"] > 0) & (it["joints_3d"][:, 2] > 0)
        else:
            labelled &= it["visible"].bool()
        frames.append({"rgb": it["rgb"], "depth": depth, "joints": j2d, "visible": it["visible"].bool(),
                       "labelled": labelled | it["visible"].bool(), "index": i, "dataset": ds})
    return frames


def _has_person_free_frames(root: Path) -> bool:
    """Whether a data root holds person-free frames of its own (``negatives/``, see ``NegativeFrames``)."""
    return (root / "negatives").is_dir() and len(NegativeFrames(root)) > 0


def _negative_frames(root: Path, segmenter, dtype, limit: int | None, background: float = 0.0) -> list[dict]:
    folder = root / "negatives"
    if not folder.is_dir():
        return []
    nf = NegativeFrames(root)
    out = []
    for i in _even_subset(len(nf), limit):
        it = nf[i]
        depth = it["depth"].to(dtype)
        if segmenter is not None:
            depth = _segmented(depth, segmenter, background)
        out.append({"rgb": it["rgb"], "depth": depth})
    return out


def _overlaps(boxes: torch.Tensor, box: torch.Tensor) -> torch.Tensor:
    """``(N,)`` whether the union of each row's boxes ``(N, P, 4)`` (or ``(N, 4)``) meets ``box`` ``(4,)``."""
    if boxes.dim() == 3:
        boxes = torch.cat([boxes[..., :2].amin(1), boxes[..., 2:].amax(1)], -1)
    b = box.to(boxes)
    return ~((boxes[:, 2] < b[0]) | (boxes[:, 0] > b[2]) | (boxes[:, 3] < b[1]) | (boxes[:, 1] > b[3]))


def _off_the_person(d: dict, boxes: torch.Tensor, exclude: torch.Tensor, keep: int | None) -> dict:
    """``hard_negatives``' result of one image without the configurations that meet
    ``exclude`` (the person, with a margin), at most ``keep`` of the rest (best first as given)."""
    n = int(d["scores"].shape[0])
    sel = (~_overlaps(boxes, exclude)).nonzero().flatten() if n else torch.zeros(0, dtype=torch.int64)
    if keep is not None:
        sel = sel[: int(keep)]
    return {k: (v[sel] if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == n else v) for k, v in d.items()}


def _generated_rooms(count: int, segmenter, dtype, background: float = 0.0) -> list[dict]:
    """Person-free rooms of the synthetic generator (its default settings) as negative frames."""
    out = []
    for it in empty_rooms(count, seed=0):
        depth = it["depth"].to(dtype)
        if segmenter is not None:
            depth = _segmented(depth, segmenter, background)
        out.append({"rgb": it["rgb"], "depth": depth})
    return out


def _negative_photos(folder: str | None, max_side: int, uses_depth: bool, dtype, depth: str = "none",
                     segmenter=None, background: float = 0.0) -> list[dict]:
    """``train.negatives.photos``: a folder of real person-free photos as negative images
    (:class:`~dpm4d_torch.data.negatives.NegativePhotos`). Photos have no depth: RGB models
    take them as they are; an RGB-D model only with ``photos_depth: rooms``, where photo
    ``i`` gets the depth of the generator's person-free room ``i`` (rooms seed 1, resized to
    the photo by nearest neighbour, segmented as the other negatives): real textures over a
    room's geometry. Without a depth of its own an RGB-D negative would only teach that a
    person has depth."""
    if not folder:
        return []
    setting_choice(depth, "train.negatives.photos_depth", PHOTOS_DEPTH)  # the settings' own check
    if uses_depth and depth == "none":
        raise ValueError(f"train.negatives.photos: {folder}: photos have no depth; the features use it "
                         "(an RGB model takes them, e.g. model=dpm26_rgb features=hog; or "
                         "train.negatives.photos_depth=rooms)")

    photos = NegativePhotos(resolve_path(str(folder)), max_side=int(max_side))
    items = [photos[i] for i in range(len(photos))]
    return _with_room_depth([it["rgb"] for it in items], uses_depth, dtype, 1, segmenter, background)


def _with_room_depth(rgbs: list[torch.Tensor], uses_depth: bool, dtype, rooms_seed: int,
                     segmenter=None, background: float = 0.0) -> list[dict]:
    """Negative images ``(3, H, W)`` uint8 without depth of their own: zero depth (no reading)
    for an RGB model; for an RGB-D one image ``i`` gets the depth of the generator's
    person-free room ``i`` of ``rooms_seed``, resized by nearest neighbour and segmented as the
    other negatives."""
    out = []
    rooms = empty_rooms(len(rgbs), seed=rooms_seed) if uses_depth else [None] * len(rgbs)
    for rgb, room in zip(rgbs, rooms):
        if room is None:
            d = torch.zeros((1,) + tuple(rgb.shape[-2:]), dtype=dtype)
        else:
            d = torch.nn.functional.interpolate(room["depth"][None], size=tuple(rgb.shape[-2:]), mode="nearest")[0].to(dtype)
            if segmenter is not None:
                d = _segmented(d, segmenter, background)
        out.append({"rgb": rgb, "depth": d})
    return out


def _clutter_negatives(count: int, uses_depth: bool, dtype, segmenter=None, background: float = 0.0) -> list[dict]:
    """``train.negatives.clutter``: ``count`` generated dead-leaves clutter images
    (:func:`~dpm4d_torch.data.clutter.clutter_images`, 240 x 320, seed 0) as negatives, over
    the depth of the generator's person-free rooms of seed 2 for an RGB-D model (photos use
    seed 1's)."""
    if not count:
        return []
    return _with_room_depth(clutter_images(int(count)), uses_depth, dtype, 2, segmenter, background)
