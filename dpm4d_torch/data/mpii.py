"""MPII Human Pose annotations in the list format (mmpose's ``mpii_*.json``) as labelled
people, one scale-normalised crop per person (:mod:`.photos`).

The format: a JSON list with one object per person::

    {"image": "005808361.jpg", "joints": [[x, y] x 16], "joints_vis": [0/1 x 16],
     "center": [x, y], "scale": s}

pixels (0-based here, as the list format's conversion wrote them), joints in MPII's order
``r_ankle, r_knee, r_hip, l_hip, l_knee, l_ankle, pelvis, thorax, upper_neck, head_top,
r_wrist, r_elbow, r_shoulder, l_shoulder, l_elbow, l_wrist`` (the ``source`` of
``configs/data/joint_maps/mpii16.yaml``), ``joints_vis > 0`` = labelled. ``center`` and
``scale`` (the person box, ``200 * scale`` pixels tall) are not needed: the crop is cut
around the labelled joints, as for COCO.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dpm4d_torch.data.joint_maps import JointMap, load_joint_map
from dpm4d_torch.data.photos import (
    DEFAULT_HEIGHT, DEFAULT_MARGIN, PersonCrops, PersonLabel, find_annotation_file, is_number, read_json, usable_people,
)

__all__ = ["NUM_JOINTS", "parse_mpii", "MPIIDataset"]

#: Joints per MPII person.
NUM_JOINTS = 16


def parse_mpii(
    path: str | os.PathLike, image_root: str | os.PathLike | None = None, *, num_joints: int = NUM_JOINTS,
    check_images: bool = True,
) -> list[PersonLabel]:
    """Read an MPII list-format file into person records.

    Args:
        path: the JSON file.
        image_root: folder the ``image`` names are relative to (default: the file's folder).
        num_joints: joints per person (16).
        check_images: require every person's image file to exist.

    Returns:
        One :class:`~.photos.PersonLabel` per entry, in file order (``info``: ``annotation``
        = the 0-based entry index).

    Raises:
        ValueError: missing or malformed file; an entry without a string ``image``, whose
            ``joints`` is not ``num_joints`` pairs of finite numbers or ``joints_vis`` not
            ``num_joints`` numbers, or whose image file does not exist; the message names the
            file and the entry.
    """
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of people (MPII list format), got a {type(data).__name__}"
                         + (" (a COCO-style file? use data.coco)" if isinstance(data, dict) else ""))
    root = Path(image_root) if image_root is not None else path.parent
    people = []
    for i, e in enumerate(data):
        where = f"{path}: entry {i}"
        if not isinstance(e, dict) or not isinstance(e.get("image"), str):
            raise ValueError(f"{where}: expected an object with a string 'image'")
        where = f"{where} ({e['image']})"
        j = e.get("joints")
        if not (isinstance(j, list) and len(j) == num_joints
                and all(isinstance(p, list) and len(p) == 2 and all(is_number(v) for v in p) for p in j)):
            got = f"{len(j)} entries" if isinstance(j, list) else type(j).__name__
            raise ValueError(f"{where}: 'joints' must be {num_joints} [x, y] pairs of finite numbers, got {got}")
        v = e.get("joints_vis")
        if not (isinstance(v, list) and len(v) == num_joints and all(is_number(x) for x in v)):
            got = f"{len(v)} entries" if isinstance(v, list) else type(v).__name__
            raise ValueError(f"{where}: 'joints_vis' must be {num_joints} numbers, got {got}")
        file = root / e["image"]
        if check_images and not file.is_file():
            raise ValueError(f"{where}: image {file} not found")
        people.append(PersonLabel(image=file, keypoints=np.asarray(j, dtype=np.float64),
                                  labelled=np.asarray(v, dtype=np.float64) > 0, where=where, info={"annotation": i}))
    return people


class MPIIDataset(PersonCrops):
    """People of an MPII list-format file, one crop per person (items: :class:`~.photos.PersonCrops`).

    Args:
        root: the image folder (``image`` names are relative to it).
        annotations: the JSON file, relative to ``root`` unless absolute; default: the one
            ``*.json`` in ``root``.
        joint_map: keypoints -> project joints (default ``mpii16``, ``configs/data/joint_maps/``).
        height, margin: the crop protocol (:mod:`.photos`).
        transform: optional callable applied to each item.

    Attributes:
        skipped: ``(where, reason)`` of the entries that give no crop (fewer than 2 labelled joints).
        annotation_file: the JSON file read.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        annotations: str | os.PathLike | None = None,
        joint_map: str | os.PathLike | JointMap = "mpii16",
        height: float = DEFAULT_HEIGHT,
        margin: float = DEFAULT_MARGIN,
        transform: Callable[[dict], Any] | None = None,
    ) -> None:
        self.annotation_file = find_annotation_file(root, annotations)
        jm = load_joint_map(joint_map)
        people = parse_mpii(self.annotation_file, root, num_joints=jm.num_source)
        self.skipped: list[tuple[str, str]] = []
        people = usable_people(people, float(margin), self.skipped)
        super().__init__(people, jm, height=height, margin=margin, transform=transform, name=jm.name)
