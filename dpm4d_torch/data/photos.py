"""Labelled people in real photos as evaluation items: one scale-normalised crop per person.

The real-photo protocol: one crop per person around its labelled keypoints, scaled so the
person's height (the vertical extent of its labelled keypoints) is ``height`` pixels (200),
with a margin of ``margin`` x that height on every side, clipped to the photo. The readers
of the file formats (:mod:`.coco`, :mod:`.mpii`) produce :class:`PersonLabel` records; the
dataset here reads the photo, cuts and scales the crop, and maps the keypoints to the
project's joints through a joint map (:mod:`.joint_maps`).

Resampling: shrinking by the reference's area average (``features.resample.resize``, float64,
terms in a fixed order); enlarging bilinearly. Both keep pixel centres aligned: a source
point ``x`` (0-based pixels, x right, y down) lands at
``x_crop = (x - x0 + 0.5) * sx - 0.5`` with ``x0`` the crop's first source column and
``sx = crop width / source columns`` (likewise y), the exact factor of the rounded size.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from dpm4d_torch._validation import check_positive
from dpm4d_torch.data.joint_maps import JointMap, load_joint_map
from dpm4d_torch.features.resample import _resize

__all__ = [
    "PersonLabel", "PersonCrops", "crop_box", "crop_person", "read_photo", "usable_people",
    "read_json", "find_annotation_file", "is_number",
    "DEFAULT_HEIGHT", "DEFAULT_MARGIN",
]

#: Person height in crop pixels (the protocol's 200 px).
DEFAULT_HEIGHT = 200.0
#: Margin on every side of the labelled keypoints, as a fraction of the person's height.
DEFAULT_MARGIN = 0.2


def read_json(path: str | os.PathLike, what: str = "annotation file") -> Any:
    """A JSON file's content; ``ValueError`` naming the file (and the line) when it is
    missing or malformed."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: {what} not found")
    try:
        with open(p, "r", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON: line {e.lineno} column {e.colno}: {e.msg}") from None
    except UnicodeDecodeError as e:
        raise ValueError(f"{p}: not UTF-8 text ({e.reason})") from None


def find_annotation_file(root: str | os.PathLike, annotations: str | os.PathLike | None) -> Path:
    """The annotation file of a data folder: ``annotations`` (relative to ``root`` unless
    absolute), else the one ``*.json`` in ``root``; ``ValueError`` naming the folder otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"root: no such folder: {root}")
    if annotations is not None:
        p = Path(annotations).expanduser()
        return p if p.is_absolute() else root / p
    found = sorted(root.glob("*.json"))
    if len(found) != 1:
        raise ValueError(f"root: {root} holds {len(found)} .json files {[f.name for f in found]}; "
                         "name the annotation file with annotations=FILE")
    return found[0]


def is_number(x: Any) -> bool:
    """A finite JSON number (``bool`` is not one)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class PersonLabel:
    """One labelled person of a photo, as the file gives it.

    Attributes:
        image: the photo's path.
        keypoints: ``(K, 2)`` float64 source pixels (0-based, x right, y down), the file's order.
        labelled: ``(K,)`` bool.
        where: ``"<annotation file>: <annotation>"`` for messages.
        info: plain data kept in the item (annotation id, image id, ...).
        size: ``(width, height)`` the file states for the photo, checked on reading; or None.
    """

    image: Path
    keypoints: np.ndarray
    labelled: np.ndarray
    where: str
    info: dict = field(default_factory=dict)
    size: tuple[int, int] | None = None


def read_photo(path: str | os.PathLike, where: str = "image") -> np.ndarray:
    """A photo as ``(H, W, 3)`` uint8 RGB (grey photos repeated, EXIF orientation ignored:
    labels are in the stored pixel frame). ``ValueError`` naming ``where`` and the file."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{where}: image {p} not found")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise ValueError(f"{where}: cannot decode image {p}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def crop_box(keypoints: np.ndarray, labelled: np.ndarray, image_size: tuple[int, int],
             margin: float = DEFAULT_MARGIN) -> tuple[int, int, int, int, float]:
    """The crop of one person: ``(x0, y0, x1, y1, person_height)``.

    Args:
        keypoints: ``(K, 2)`` source pixels; labelled: ``(K,)`` bool.
        image_size: ``(width, height)`` of the photo.
        margin: fraction of the person's height added on every side.

    Returns:
        integer source columns ``x0 .. x1 - 1`` and rows ``y0 .. y1 - 1`` (inside the photo)
        covering the labelled keypoints' box grown by ``margin * h``, and ``h`` the vertical
        extent of the labelled keypoints (pixels).

    Raises:
        ValueError: fewer than 2 labelled keypoints, or no vertical extent.
    """
    pts = np.asarray(keypoints, dtype=np.float64)[np.asarray(labelled, dtype=bool)]
    if pts.shape[0] < 2:
        raise ValueError(f"{pts.shape[0]} labelled keypoint(s); a crop needs at least 2")
    lo, hi = pts.min(0), pts.max(0)
    h = float(hi[1] - lo[1])
    if not h > 0:
        raise ValueError("the labelled keypoints have no vertical extent (person height 0)")
    m = float(margin) * h
    W, H = image_size
    x0 = max(0, int(math.floor(lo[0] - m)))
    y0 = max(0, int(math.floor(lo[1] - m)))
    x1 = min(int(W), int(math.floor(hi[0] + m)) + 1)
    y1 = min(int(H), int(math.floor(hi[1] + m)) + 1)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"the keypoints' box lies outside the {W}x{H} photo")
    return x0, y0, x1, y1, h


def crop_person(
    rgb: np.ndarray | torch.Tensor,
    keypoints: np.ndarray,
    labelled: np.ndarray,
    height: float = DEFAULT_HEIGHT,
    margin: float = DEFAULT_MARGIN,
) -> tuple[torch.Tensor, np.ndarray, np.ndarray, np.ndarray]:
    """Cut and scale one person's crop (the module docstring's protocol).

    Args:
        rgb: ``(H, W, 3)`` uint8 photo.
        keypoints: ``(K, 2)`` source pixels; labelled: ``(K,)`` bool.
        height: the person's height in the crop (pixels).
        margin: fraction of the person's height added on every side (before clipping).

    Returns:
        ``(crop (3, h, w) uint8, keypoints (K, 2) float64 crop pixels (NaN where unlabelled),
        box (4,) int64 x0 y0 x1 y1 source pixels (end exclusive), scale (2,) float64 sx, sy)``.

    Example:
        >>> img = np.zeros((100, 80, 3), np.uint8)
        >>> kp = np.array([[40.0, 10.0], [40.0, 60.0]])
        >>> crop, q, box, s = crop_person(img, kp, np.array([True, True]), height=100, margin=0.1)
        >>> tuple(crop.shape), q[:, 1].round(6).tolist()
        ((3, 122, 22), [10.5, 110.5])
    """
    if isinstance(rgb, torch.Tensor):
        rgb = rgb.numpy()
    if not (isinstance(rgb, np.ndarray) and rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3):
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 photo, got {getattr(rgb, 'shape', None)} "
                         f"{getattr(rgb, 'dtype', type(rgb).__name__)}")
    check_positive(float(height), "height")
    check_positive(float(margin), "margin", strict=False)
    kp = np.asarray(keypoints, dtype=np.float64)
    lab = np.asarray(labelled, dtype=bool)
    if kp.ndim != 2 or kp.shape[1] != 2 or lab.shape != (kp.shape[0],):
        raise ValueError(f"keypoints, labelled: expected (K, 2) and (K,), got {kp.shape} and {lab.shape}")
    x0, y0, x1, y1, h = crop_box(kp, lab, (rgb.shape[1], rgb.shape[0]), margin)
    s = float(height) / h
    patch = torch.from_numpy(np.ascontiguousarray(rgb[y0:y1, x0:x1].transpose(2, 0, 1)))[None].to(torch.float64)
    ph, pw = patch.shape[-2:]
    oh, ow = int(math.floor(ph * s + 0.5)), int(math.floor(pw * s + 0.5))  # C-round, as resize_size
    if oh < 1 or ow < 1:
        raise ValueError(f"the {pw}x{ph} crop scaled by {s:.4g} is empty")
    if s <= 1:
        # the reference's area average, terms added in its order (the same bits on every CPU)
        out = _resize(patch, s, exact=True) if (oh, ow) != (ph, pw) else patch
    else:
        out = F.interpolate(patch, size=(oh, ow), mode="bilinear", align_corners=False)
    crop = out[0].round().clamp(0, 255).to(torch.uint8).contiguous()
    scale = np.array([ow / pw, oh / ph], dtype=np.float64)
    q = (kp - np.array([x0, y0], dtype=np.float64) + 0.5) * scale - 0.5
    q[~lab] = np.nan
    return crop, q, np.array([x0, y0, x1, y1], dtype=np.int64), scale


class PersonCrops(Dataset):
    """A torch Dataset of labelled people, one scale-normalised crop per person.

    Args:
        people: the :class:`PersonLabel` records (a reader's output), in item order.
        joint_map: the keypoints -> project joints map (:mod:`.joint_maps`; a name, path or
            ``JointMap``); its ``source`` must have the records' keypoint count.
        height: person height in the crop, pixels (the protocol's 200).
        margin: fraction of the person's height added on every side of the keypoints' box.
        transform: optional callable applied to each item dict.
        name: the dataset's short name, kept in the items (``dataset``).

    Items (dicts), in the layout of ``CAD60Dataset`` items where the keys meet, so that the
    evaluation loop and the training's positives read them alike:
        ``rgb`` (3, h, w) uint8 crop; ``joints_2d`` (J, 2) float32 crop pixels in the joint
        map's target order (``cad60``: the 15 CAD-60 joints), NaN where not labelled;
        ``visible`` (J,) bool: labelled (COCO ``v > 0``, MPII ``joints_vis > 0``: occluded but
        labelled joints count, as in the benchmarks' PCK); ``bbox`` (4,) float32 x1 y1 x2 y2,
        the tight box of the labelled source keypoints in crop pixels (height = ``height``;
        the PCK scale ``max(h, w)``); ``keypoints`` (K, 2) float32 the source keypoints in
        crop pixels (NaN where unlabelled) and ``keypoints_labelled`` (K,) bool;
        ``crop_box`` (4,) int64 x0 y0 x1 y1 source pixels (end exclusive); ``scale`` (2,)
        float64 crop pixels per source pixel (sx, sy); ``image`` str; ``dataset`` str;
        ``person`` int (0-based item index); and the record's ``info`` (e.g. ``annotation``).
        No ``depth``: real photos are RGB only.
    """

    def __init__(
        self,
        people: Sequence[PersonLabel],
        joint_map: str | os.PathLike | JointMap,
        height: float = DEFAULT_HEIGHT,
        margin: float = DEFAULT_MARGIN,
        transform: Callable[[dict], Any] | None = None,
        name: str = "photos",
    ) -> None:
        check_positive(height, "height")
        check_positive(margin, "margin", strict=False)
        self.joint_map = load_joint_map(joint_map)
        self.height = float(height)
        self.margin = float(margin)
        self.transform = transform
        self.name = str(name)
        self.people = list(people)
        for p in self.people:
            if p.keypoints.shape != (self.joint_map.num_source, 2):
                raise ValueError(f"{p.where}: {p.keypoints.shape[0]} keypoints, joint map {self.joint_map.name!r} "
                                 f"({self.joint_map.path}) expects {self.joint_map.num_source}")

    #: Real photos are RGB only (the evaluation skips MSER and 3-D lifting).
    has_depth = False

    @property
    def joint_set(self) -> str:
        """The target joint set of the items' ``joints_2d`` (``cad60``)."""
        return self.joint_map.target.name

    def __len__(self) -> int:
        return len(self.people)

    def __getitem__(self, index: int) -> Any:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} people")
        index = index % len(self)
        p = self.people[index]
        rgb = read_photo(p.image, p.where)
        if p.size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(p.size):
            raise ValueError(f"{p.where}: image {p.image} is {rgb.shape[1]}x{rgb.shape[0]}, "
                             f"the annotations say {p.size[0]}x{p.size[1]}")
        try:
            crop, q, box, scale = crop_person(rgb, p.keypoints, p.labelled, self.height, self.margin)
        except ValueError as e:
            raise ValueError(f"{p.where}: {e}") from None
        kp = torch.from_numpy(q.astype(np.float32))
        lab = torch.from_numpy(p.labelled.copy())
        joints, visible = self.joint_map.apply(torch.from_numpy(q)[None], lab[None])
        pts = q[p.labelled]
        bbox = torch.tensor([*pts.min(0), *pts.max(0)], dtype=torch.float32)
        item: dict[str, Any] = {
            "rgb": crop,
            "joints_2d": joints[0].to(torch.float32),
            "visible": visible[0],
            "bbox": bbox,
            "keypoints": kp,
            "keypoints_labelled": lab,
            "crop_box": torch.from_numpy(box),
            "scale": torch.from_numpy(scale),
            "image": str(p.image),
            "dataset": self.name,
            "person": index,
        }
        for k, v in p.info.items():
            item.setdefault(k, v)
        return self.transform(item) if self.transform is not None else item


def usable_people(people: Sequence[PersonLabel], margin: float, skipped: list) -> list[PersonLabel]:
    """The records that can give a crop (at least 2 labelled keypoints with a vertical
    extent, inside the stated photo size), checked before any photo is read; the others are
    appended to ``skipped`` as ``(where, reason)`` (a COCO person without labelled keypoints
    is normal in the files, not an error)."""
    out = []
    for p in people:
        try:
            crop_box(p.keypoints, p.labelled, p.size or (2**31, 2**31), margin)
        except ValueError as e:
            skipped.append((p.where, str(e)))
            continue
        out.append(p)
    return out

