"""COCO keypoints annotation files (``person_keypoints_*.json``, and COCO-style files such as
JHMDB's) as labelled people, one scale-normalised crop per person (:mod:`.photos`).

The format (cocodataset.org, "Keypoint Detection"): a JSON object with

- ``categories``: the person category (``keypoints``: its K keypoint names in order);
- ``images``: ``{id, file_name, width, height}``, ``file_name`` relative to the image folder;
- ``annotations``: ``{id, image_id, category_id, keypoints, iscrowd, ...}`` with
  ``keypoints`` = K x ``(x, y, v)`` flattened, pixels, ``v`` 0 = not labelled, 1 = labelled
  but not visible, 2 = labelled and visible (``v > 0``: labelled).

COCO's pixel coordinates are continuous with the image's top-left corner at ``(0, 0)``;
they are used here as the project's 0-based pixel coordinates unchanged (the half-pixel
difference is below the labels' own accuracy). Crowd annotations (``iscrowd: 1``) and
people with fewer than 2 labelled keypoints give no crop and are listed in ``skipped``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dpm4d_torch.data.joint_maps import JointMap, find_joint_map, load_joint_map
from dpm4d_torch.data.photos import (
    DEFAULT_HEIGHT, DEFAULT_MARGIN, PersonCrops, PersonLabel, find_annotation_file, is_number, read_json, usable_people,
)

__all__ = ["parse_coco_keypoints", "COCOKeypointsDataset"]


def _person_category(data: dict, path: Path) -> tuple[int, list[str]]:
    cats = data.get("categories")
    if not isinstance(cats, list) or not cats:
        raise ValueError(f"{path}: 'categories' must be a non-empty list (the person category with its keypoint names)")
    with_kp = [c for c in cats if isinstance(c, dict) and isinstance(c.get("keypoints"), list)]
    people = [c for c in with_kp if c.get("name") == "person"] or with_kp
    if len(people) != 1:
        raise ValueError(f"{path}: expected one category with 'keypoints' (the person), found {len(people)}")
    cat = people[0]
    names = cat["keypoints"]
    if not names or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{path}: categories (id {cat.get('id')}): 'keypoints' must be a non-empty list of names")
    return cat.get("id"), list(names)


def parse_coco_keypoints(
    path: str | os.PathLike, image_root: str | os.PathLike | None = None, *, check_images: bool = True
) -> tuple[list[str], list[PersonLabel], list[tuple[str, str]]]:
    """Read a COCO keypoints file into person records.

    Args:
        path: the JSON file.
        image_root: folder the images' ``file_name`` is relative to (default: the file's folder).
        check_images: require every annotated person's image file to exist.

    Returns:
        ``(keypoint names (K,), people, skipped)``: one :class:`~.photos.PersonLabel` per
        non-crowd person annotation, in file order (``info``: ``annotation`` id and
        ``image_id``); ``skipped`` lists ``(where, reason)`` of the crowd annotations.

    Raises:
        ValueError: missing or malformed file; no person category; an annotation whose
            ``keypoints`` is not K x (x, y, v) numbers, whose ``image_id`` is not in
            ``images``, or whose image file does not exist; the message names the file
            and the annotation (index and id).
    """
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object with 'images', 'annotations', 'categories', "
                         f"got a {type(data).__name__} (an MPII-style list? use data.mpii)")
    for key in ("images", "annotations"):
        if not isinstance(data.get(key), list):
            raise ValueError(f"{path}: '{key}' must be a list")
    cat_id, names = _person_category(data, path)
    K = len(names)
    root = Path(image_root) if image_root is not None else path.parent
    images: dict[Any, dict] = {}
    for i, im in enumerate(data["images"]):
        if not isinstance(im, dict) or "id" not in im or not isinstance(im.get("file_name"), str):
            raise ValueError(f"{path}: images[{i}]: expected an object with 'id' and a string 'file_name'")
        images[im["id"]] = im
    people: list[PersonLabel] = []
    skipped: list[tuple[str, str]] = []
    for i, a in enumerate(data["annotations"]):
        where = f"{path}: annotations[{i}]"
        if not isinstance(a, dict):
            raise ValueError(f"{where}: expected an object, got {type(a).__name__}")
        where = f"{where} (id {a.get('id')})"
        if a.get("category_id", cat_id) != cat_id:
            continue
        if a.get("iscrowd", 0):
            skipped.append((where, "crowd annotation"))
            continue
        kp = a.get("keypoints")
        if not isinstance(kp, list) or len(kp) != 3 * K:
            got = f"{len(kp)} values" if isinstance(kp, list) else repr(type(kp).__name__)
            raise ValueError(f"{where}: 'keypoints' must be {3 * K} numbers ({K} x (x, y, v), the person "
                             f"category's {K} keypoints), got {got}")
        if not all(is_number(v) for v in kp):
            bad = next(j for j, v in enumerate(kp) if not is_number(v))
            raise ValueError(f"{where}: keypoints[{bad}] is not a finite number: {kp[bad]!r}")
        arr = np.asarray(kp, dtype=np.float64).reshape(K, 3)
        if ((arr[:, 2] < 0) | (arr[:, 2] > 2)).any():
            raise ValueError(f"{where}: keypoint visibility v must be 0, 1 or 2, got {sorted(set(arr[:, 2].tolist()))}")
        im = images.get(a.get("image_id"))
        if im is None:
            raise ValueError(f"{where}: image_id {a.get('image_id')!r} is not in 'images'")
        file = root / im["file_name"]
        if check_images and not file.is_file():
            raise ValueError(f"{where}: image {file} not found")
        size = (int(im["width"]), int(im["height"])) if is_number(im.get("width")) and is_number(im.get("height")) else None
        people.append(PersonLabel(image=file, keypoints=arr[:, :2].copy(), labelled=arr[:, 2] > 0, where=where,
                                  info={"annotation": a.get("id"), "image_id": a.get("image_id")}, size=size))
    return names, people, skipped


class COCOKeypointsDataset(PersonCrops):
    """People of a COCO keypoints file, one crop per person (items: :class:`~.photos.PersonCrops`).

    Args:
        root: the image folder (``file_name`` is relative to it).
        annotations: the JSON file, relative to ``root`` unless absolute; default: the one
            ``*.json`` in ``root``.
        joint_map: keypoints -> project joints (``configs/data/joint_maps/``: ``coco17``,
            ``jhmdb15``; a name, path or ``JointMap``); default: the map whose ``source``
            lists the file's keypoint names in order.
        height, margin: the crop protocol (:mod:`.photos`).
        transform: optional callable applied to each item.

    Attributes:
        skipped: ``(where, reason)`` of the annotations that give no crop (crowds, people
            with fewer than 2 labelled keypoints).
        annotation_file: the JSON file read.

    Example:
        >>> ds = COCOKeypointsDataset("shared/realdata/coco")  # doctest: +SKIP
        >>> item = ds[0]; item["rgb"].shape, item["joints_2d"].shape  # doctest: +SKIP
        (torch.Size([3, 281, 233]), torch.Size([15, 2]))
    """

    def __init__(
        self,
        root: str | os.PathLike,
        annotations: str | os.PathLike | None = None,
        joint_map: str | os.PathLike | JointMap | None = None,
        height: float = DEFAULT_HEIGHT,
        margin: float = DEFAULT_MARGIN,
        transform: Callable[[dict], Any] | None = None,
    ) -> None:
        self.annotation_file = find_annotation_file(root, annotations)
        names, people, self.skipped = parse_coco_keypoints(self.annotation_file, root)
        if joint_map is None:
            jm = find_joint_map(names, f"{self.annotation_file}: categories keypoints")
        else:
            jm = load_joint_map(joint_map)
            if list(jm.source) != names:
                raise ValueError(f"{self.annotation_file}: the person category's keypoints {names} differ from "
                                 f"joint map {jm.name!r}'s source {list(jm.source)} ({jm.path})")
        people = usable_people(people, float(margin), self.skipped)
        super().__init__(people, jm, height=height, margin=margin, transform=transform, name=jm.name)
