"""Tests of the labelled-photo readers: joint maps, person crops, COCO keypoints, MPII list format.

Small synthetic files written in tmp_path (round trips, mappings, every error) and the real
samples of ../shared/realdata (skipped where absent).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.data.coco import COCOKeypointsDataset, parse_coco_keypoints
from dpm4d_torch.data.joint_maps import JOINT_MAP_DIR, find_joint_map, load_joint_map
from dpm4d_torch.data.mpii import MPIIDataset, parse_mpii
from dpm4d_torch.data.photos import crop_box, crop_person, read_photo
from dpm4d_torch.model.skeleton import load_joint_set

COCO_NAMES = list(load_joint_map("coco17").source)
CAD60 = load_joint_set("cad60")


# ---------------------------------------------------------------------------- helpers
def _blobs(h, w, points, sigma=2.0):
    """(h, w, 3) uint8: one Gaussian blob per point, brightness 250 in every channel."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.zeros((h, w), np.float64)
    for x, y in points:
        img = np.maximum(img, np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2)))
    return np.repeat((250 * img).round().astype(np.uint8)[..., None], 3, axis=2)


def _write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _coco_file(root: Path, people, size=(160, 120), names=COCO_NAMES, image="a.png", write_image=True,
               extra_images=()):
    """A COCO keypoints file with one image; ``people`` = list of (K, 3) arrays."""
    w, h = size
    if write_image:
        _write_png(root / image, np.zeros((h, w, 3), np.uint8))
    data = {
        "categories": [{"id": 1, "name": "person", "keypoints": list(names)}],
        "images": [{"id": 7, "file_name": image, "width": w, "height": h}, *extra_images],
        "annotations": [{"id": 100 + i, "image_id": 7, "category_id": 1, "iscrowd": 0,
                         "keypoints": np.asarray(p, dtype=np.float64).ravel().tolist()} for i, p in enumerate(people)],
    }
    path = root / "ann.json"
    path.write_text(json.dumps(data))
    return path, data


def _standing(names=COCO_NAMES, x=60.0, top=20.0, height=80.0):
    """(K, 3) a rough upright person, all labelled (v = 2)."""
    rng = np.random.default_rng(len(names))
    kp = np.zeros((len(names), 3))
    kp[:, 0] = x + rng.uniform(-15, 15, len(names))
    kp[:, 1] = top + np.linspace(0, height, len(names))
    kp[:, 2] = 2
    return kp


# ---------------------------------------------------------------------------- joint maps
class TestJointMaps:
    @pytest.mark.parametrize("name, k", [("coco17", 17), ("mpii16", 16), ("jhmdb15", 15)])
    def test_every_map_loads_and_targets_cad60(self, name, k):
        jm = load_joint_map(name)
        assert jm.num_source == k and jm.target.name == "cad60" and jm.weights.shape == (15, k)
        rows = jm.weights.sum(1)
        assert torch.allclose(rows[jm.available], torch.ones(int(jm.available.sum()), dtype=torch.float64))
        # the six scored groups are single keypoints of the source in every map
        for j, g in enumerate(CAD60.groups):
            if g in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
                assert bool(jm.available[j]) and int((jm.weights[j] > 0).sum()) == 1

    def test_left_and_right_are_kept(self):
        # the person's own sides in every source map to the same side of CAD-60
        for name in ("coco17", "mpii16", "jhmdb15"):
            jm = load_joint_map(name)
            for j, joint in enumerate(CAD60.names):
                for k in torch.nonzero(jm.weights[j] > 0).flatten().tolist():
                    src = jm.source[k].lower()
                    if joint.startswith("LEFT_"):
                        assert src.startswith(("left_", "l_")), (name, joint, src)
                    if joint.startswith("RIGHT_"):
                        assert src.startswith(("right_", "r_")), (name, joint, src)

    def test_apply_weighted_means_and_visibility(self):
        jm = load_joint_map("coco17")
        g = torch.Generator().manual_seed(0)
        kp = torch.rand(3, 17, 2, generator=g, dtype=torch.float64) * 100
        lab = torch.ones(3, 17, dtype=torch.bool)
        lab[1, COCO_NAMES.index("left_ear")] = False
        lab[2, COCO_NAMES.index("right_hip")] = False
        joints, vis = jm.apply(kp, lab)
        ls, rs = COCO_NAMES.index("left_shoulder"), COCO_NAMES.index("right_shoulder")
        torch.testing.assert_close(joints[:, CAD60.index("NECK")], (kp[:, ls] + kp[:, rs]) / 2)
        torch.testing.assert_close(joints[:, CAD60.index("LEFT_HAND")], kp[:, COCO_NAMES.index("left_wrist")])
        assert vis[0].all()
        assert not vis[1, CAD60.index("HEAD")] and torch.isnan(joints[1, CAD60.index("HEAD")]).all()
        assert vis[1].sum() == 14
        # the torso uses both hips: a missing right hip hides RIGHT_HIP and TORSO only
        assert not vis[2, CAD60.index("RIGHT_HIP")] and not vis[2, CAD60.index("TORSO")] and vis[2].sum() == 13
        # unlabelled keypoints may hold anything
        kp2 = kp.clone()
        kp2[1, COCO_NAMES.index("left_ear")] = float("nan")
        j2, v2 = jm.apply(kp2, lab)
        assert torch.equal(v2, vis) and torch.allclose(j2[vis], joints[vis])
        with pytest.raises(ValueError, match="keypoints"):
            jm.apply(kp[:, :16], lab[:, :16])

    def test_find_by_keypoint_names(self):
        assert find_joint_map(COCO_NAMES).name == "coco17"
        assert find_joint_map(load_joint_map("jhmdb15").source).name == "jhmdb15"
        with pytest.raises(ValueError, match="no joint map lists these 17 keypoints"):
            find_joint_map(COCO_NAMES[::-1], "x.json")

    @pytest.mark.parametrize("edit, match", [
        (lambda d: d["joints"].update(NECK={"left_shoulder": "1/2", "right_shoulder": "1/3"}), "sum to"),
        (lambda d: d["joints"].update(NECK={"left_knuckle": 1}), "unknown keypoint 'left_knuckle'"),
        (lambda d: d["joints"].update(BELLY={"nose": 1}), "unknown joint 'BELLY'"),
        (lambda d: d["joints"].pop("TORSO"), "no entry for joint 'TORSO'"),
        (lambda d: d.update(target="kinect"), "target"),
        (lambda d: d.update(source=d["source"] + ["nose"]), "listed twice"),
    ])
    def test_bad_map_files_name_the_file(self, tmp_path, edit, match):
        import yaml

        d = yaml.safe_load((JOINT_MAP_DIR / "coco17.yaml").read_text())
        edit(d)
        p = tmp_path / "bad.yaml"
        p.write_text(yaml.safe_dump(d))
        with pytest.raises(ValueError, match=match) as e:
            load_joint_map(p)
        assert str(p) in str(e.value)


# ---------------------------------------------------------------------------- crops
class TestCrop:
    @pytest.mark.parametrize("height", [50.0, 200.0, 333.0])  # shrink, enlarge
    def test_blobs_land_on_their_keypoints(self, height):
        """The crop moves the image with its labels: each blob's centroid in the crop is where
        the keypoint maps, for the area-average (shrinking) and bilinear (enlarging) paths."""
        pts = np.array([[40.3, 30.7], [90.6, 60.2], [55.1, 140.9]])
        img = _blobs(180, 150, pts, sigma=3.0)
        crop, q, box, scale = crop_person(img, pts, np.ones(3, bool), height=height, margin=0.2)
        assert crop.dtype == torch.uint8 and crop.shape[0] == 3
        h_src = pts[:, 1].max() - pts[:, 1].min()
        assert abs(scale[1] * h_src - height) <= 1.0 and abs(scale[0] - scale[1]) < 0.01
        g = crop[0].to(torch.float64).numpy()
        yy, xx = np.mgrid[0:g.shape[0], 0:g.shape[1]]
        r = 4 * 3.0 * scale[0]
        for (x, y) in q:
            m = ((xx - x) ** 2 + (yy - y) ** 2) <= r * r
            w = g * m
            cx, cy = (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()
            assert abs(cx - x) < 0.25 + 0.02 * scale[0] and abs(cy - y) < 0.25 + 0.02 * scale[0], (cx, cy, x, y)

    def test_round_trip_to_source_pixels(self):
        pts = np.array([[12.25, 5.5], [70.0, 95.75], [30.0, 50.0]])
        lab = np.array([True, True, False])
        img = np.zeros((100, 80, 3), np.uint8)
        crop, q, box, scale = crop_person(img, pts, lab, height=200, margin=0.2)
        back = (q + 0.5) / scale - 0.5 + box[:2]
        np.testing.assert_allclose(back[lab], pts[lab], atol=1e-9)
        assert np.isnan(q[2]).all()
        # the margin is clipped by the photo: the crop starts at the photo's corner here
        assert box.tolist()[:2] == [0, 0] and box[3] == 100
        assert tuple(crop.shape[1:]) == (int(math.floor(box[3] * scale[1] + 0.5)), int(math.floor(box[2] * scale[0] + 0.5)))

    def test_crop_box_margin_and_errors(self):
        x0, y0, x1, y1, h = crop_box(np.array([[100.0, 100.0], [120.0, 200.0]]), np.array([True, True]), (1000, 1000), 0.25)
        assert (x0, y0, x1, y1, h) == (75, 75, 146, 226, 100.0)
        with pytest.raises(ValueError, match="at least 2"):
            crop_box(np.array([[1.0, 1.0], [5.0, 9.0]]), np.array([True, False]), (10, 10))
        with pytest.raises(ValueError, match="vertical extent"):
            crop_box(np.array([[1.0, 4.0], [5.0, 4.0]]), np.array([True, True]), (10, 10))
        with pytest.raises(ValueError, match="uint8"):
            crop_person(np.zeros((10, 10, 3), np.float32), np.array([[1.0, 1.0], [5.0, 9.0]]), np.array([True, True]))

    def test_read_photo_errors(self, tmp_path):
        with pytest.raises(ValueError, match="ann.json: annotations\\[0\\]: image .*nope.png not found"):
            read_photo(tmp_path / "nope.png", "ann.json: annotations[0]")
        (tmp_path / "bad.png").write_bytes(b"not a png")
        with pytest.raises(ValueError, match="cannot decode"):
            read_photo(tmp_path / "bad.png")


# ---------------------------------------------------------------------------- COCO
class TestCOCO:
    def test_round_trip_items(self, tmp_path):
        """Keypoints written into a file come back in crop pixels that map to the written
        source pixels, at the protocol's height; the blobs drawn there are in the crop."""
        a, b = _standing(), _standing(x=110.0, top=10.0, height=95.0)
        b[COCO_NAMES.index("left_ear"), 2] = 0      # not labelled
        b[COCO_NAMES.index("right_knee"), 2] = 1    # labelled, occluded: still counted
        path, _ = _coco_file(tmp_path, [a, b], size=(180, 130), write_image=False)
        _write_png(tmp_path / "a.png", _blobs(130, 180, np.concatenate([a[:, :2], b[:, :2]])))
        ds = COCOKeypointsDataset(tmp_path)
        assert len(ds) == 2 and ds.joint_map.name == "coco17" and ds.skipped == [] and ds.joint_set == "cad60"
        for it, src in zip((ds[0], ds[1]), (a, b)):
            lab = src[:, 2] > 0
            assert torch.equal(it["keypoints_labelled"], torch.from_numpy(lab))
            q = it["keypoints"].to(torch.float64).numpy()
            back = (q + 0.5) / it["scale"].numpy() - 0.5 + it["crop_box"][:2].numpy()
            np.testing.assert_allclose(back[lab], src[lab, :2], atol=1e-3)
            bb = it["bbox"].tolist()
            assert abs((bb[3] - bb[1]) - 200.0) < 1.0
            # expected joints: the map applied to the crop keypoints
            j, v = ds.joint_map.apply(torch.from_numpy(q)[None].to(torch.float64), torch.from_numpy(lab)[None])
            assert torch.equal(it["visible"], v[0])
            torch.testing.assert_close(it["joints_2d"][v[0]], j[0][v[0]].to(torch.float32))
            # a blob was drawn at every keypoint: the crop is bright there
            img = it["rgb"][0].to(torch.float64)
            for x, y in q[lab]:
                xi, yi = int(round(x)), int(round(y))
                if 0 <= xi < img.shape[1] and 0 <= yi < img.shape[0]:
                    assert float(img[yi, xi]) > 100
            assert it["annotation"] in (100, 101) and it["image_id"] == 7 and "depth" not in it
        it1 = ds[1]
        assert not bool(it1["visible"][CAD60.index("HEAD")]) and bool(it1["visible"][CAD60.index("RIGHT_KNEE")])

    def test_people_without_labels_and_crowds_are_skipped(self, tmp_path):
        none = _standing()
        none[:, 2] = 0
        one = _standing()
        one[1:, 2] = 0
        path, data = _coco_file(tmp_path, [_standing(), none, one])
        data["annotations"].append(dict(data["annotations"][0], id=999, iscrowd=1))
        path.write_text(json.dumps(data))
        ds = COCOKeypointsDataset(tmp_path, annotations="ann.json")
        assert len(ds) == 1
        reasons = {w.split("(id ")[1].rstrip(")"): r for w, r in ds.skipped}
        assert reasons == {"101": "0 labelled keypoint(s); a crop needs at least 2",
                           "102": "1 labelled keypoint(s); a crop needs at least 2", "999": "crowd annotation"}

    def test_errors_name_file_and_annotation(self, tmp_path):
        with pytest.raises(ValueError, match="ann.json: annotation file not found"):
            parse_coco_keypoints(tmp_path / "ann.json")
        (tmp_path / "ann.json").write_text('{"images": [], \n "annotations": [,]}')
        with pytest.raises(ValueError, match="ann.json: not valid JSON: line 2"):
            parse_coco_keypoints(tmp_path / "ann.json")
        bad = _standing()[:16]
        path, data = _coco_file(tmp_path, [_standing(), bad])
        with pytest.raises(ValueError, match=r"ann.json: annotations\[1\] \(id 101\): 'keypoints' must be 51 numbers.*got 48"):
            parse_coco_keypoints(path)
        data["annotations"][1]["keypoints"] = _standing().ravel().tolist()
        data["annotations"][1]["keypoints"][5] = "x"
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=r"annotations\[1\] \(id 101\): keypoints\[5\] is not a finite number"):
            parse_coco_keypoints(path)
        data["annotations"][1]["keypoints"][5] = 3
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match="visibility v must be 0, 1 or 2"):
            parse_coco_keypoints(path)
        data["annotations"][1]["keypoints"][5] = 2
        data["annotations"][1]["image_id"] = 8
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=r"annotations\[1\] \(id 101\): image_id 8 is not in 'images'"):
            parse_coco_keypoints(path)
        data["annotations"][1]["image_id"] = 9
        data["images"].append({"id": 9, "file_name": "missing.jpg", "width": 10, "height": 10})
        path.write_text(json.dumps(data))
        with pytest.raises(ValueError, match=r"annotations\[1\] \(id 101\): image .*missing.jpg not found"):
            COCOKeypointsDataset(tmp_path)
        path.write_text(json.dumps([{"image": "a.png"}]))
        with pytest.raises(ValueError, match="MPII-style list"):
            parse_coco_keypoints(path)

    def test_joint_map_must_match_the_file(self, tmp_path):
        _coco_file(tmp_path, [_standing()])
        with pytest.raises(ValueError, match="differ from joint map 'jhmdb15'"):
            COCOKeypointsDataset(tmp_path, joint_map="jhmdb15")
        names = [f"kp{i}" for i in range(17)]
        _coco_file(tmp_path, [_standing(names)], names=names)
        with pytest.raises(ValueError, match="categories keypoints: no joint map lists"):
            COCOKeypointsDataset(tmp_path)

    def test_photo_size_is_checked(self, tmp_path):
        path, data = _coco_file(tmp_path, [_standing()], size=(160, 120))
        data["images"][0]["width"] = 161
        path.write_text(json.dumps(data))
        ds = COCOKeypointsDataset(tmp_path)
        with pytest.raises(ValueError, match=r"annotations\[0\] \(id 100\): image .*a.png is 160x120, the annotations say 161x120"):
            ds[0]

    def test_root_needs_one_json(self, tmp_path):
        _coco_file(tmp_path, [_standing()])
        (tmp_path / "other.json").write_text("{}")
        with pytest.raises(ValueError, match="holds 2 .json files"):
            COCOKeypointsDataset(tmp_path)
        with pytest.raises(ValueError, match="no such folder"):
            COCOKeypointsDataset(tmp_path / "nothing")


# ---------------------------------------------------------------------------- MPII
def _mpii_entry(image="m.png", n=16, seed=0):
    rng = np.random.default_rng(seed)
    joints = np.stack([rng.uniform(20, 100, n), np.linspace(10, 150, n)], 1)
    return {"image": image, "joints": joints.tolist(), "joints_vis": [1] * n, "center": [60, 80], "scale": 0.8}


class TestMPII:
    def test_round_trip_and_mapping(self, tmp_path):
        e = _mpii_entry()
        e["joints_vis"][9] = 0  # head_top unlabelled: HEAD (head top + upper neck) is not visible
        _write_png(tmp_path / "m.png", np.zeros((170, 130, 3), np.uint8))
        (tmp_path / "mpii.json").write_text(json.dumps([e, _mpii_entry(seed=1)]))
        ds = MPIIDataset(tmp_path)
        assert len(ds) == 2 and ds.joint_map.name == "mpii16"
        it = ds[0]
        src = np.asarray(e["joints"])
        lab = np.asarray(e["joints_vis"]) > 0
        q = it["keypoints"].to(torch.float64).numpy()
        back = (q + 0.5) / it["scale"].numpy() - 0.5 + it["crop_box"][:2].numpy()
        np.testing.assert_allclose(back[lab], src[lab], atol=1e-3)
        names = ds.joint_map.source
        assert not bool(it["visible"][CAD60.index("HEAD")])
        torch.testing.assert_close(it["joints_2d"][CAD60.index("RIGHT_FOOT")], it["keypoints"][names.index("r_ankle")])
        torch.testing.assert_close(it["joints_2d"][CAD60.index("NECK")], it["keypoints"][names.index("thorax")])
        torch.testing.assert_close(it["joints_2d"][CAD60.index("HEAD")].isnan(), torch.tensor([True, True]))
        it1 = ds[1]
        th, pe = names.index("thorax"), names.index("pelvis")
        torch.testing.assert_close(it1["joints_2d"][CAD60.index("TORSO")],
                                   (it1["keypoints"][th] + it1["keypoints"][pe]) / 2)

    @pytest.mark.parametrize("edit, match", [
        (lambda e: e.update(joints=e["joints"][:15]), r"entry 0 \(m.png\): 'joints' must be 16 \[x, y\] pairs.*got 15"),
        (lambda e: e["joints"][3].append(1.0), "'joints' must be 16"),
        (lambda e: e.update(joints_vis=e["joints_vis"][:10]), r"'joints_vis' must be 16 numbers, got 10"),
        (lambda e: e.update(image=3), r"entry 0: expected an object with a string 'image'"),
        (lambda e: e.update(image="gone.jpg"), r"entry 0 \(gone.jpg\): image .*gone.jpg not found"),
    ])
    def test_errors_name_file_and_entry(self, tmp_path, edit, match):
        _write_png(tmp_path / "m.png", np.zeros((170, 130, 3), np.uint8))
        e = _mpii_entry()
        edit(e)
        (tmp_path / "mpii.json").write_text(json.dumps([e]))
        with pytest.raises(ValueError, match=match) as err:
            parse_mpii(tmp_path / "mpii.json")
        assert "mpii.json" in str(err.value)

    def test_a_coco_file_is_refused(self, tmp_path):
        path, _ = _coco_file(tmp_path, [_standing()])
        with pytest.raises(ValueError, match="COCO-style file"):
            MPIIDataset(tmp_path)


# ---------------------------------------------------------------------------- the real samples
@pytest.fixture(scope="module")
def realdata(shared):
    root = shared / "realdata"
    if not root.is_dir():
        pytest.skip(f"{root} (real labelled photos) is absent")
    return root


def test_realdata_people(realdata):
    """The shared samples: 5 MPII + 12 COCO (2 annotations without keypoints skipped) + 3
    JHMDB people; every crop at 200 px person height, keypoints back to the files' pixels."""
    sets = {"mpii": MPIIDataset(realdata / "mpii"), "coco": COCOKeypointsDataset(realdata / "coco"),
            "jhmdb": COCOKeypointsDataset(realdata / "jhmdb")}
    assert {k: len(v) for k, v in sets.items()} == {"mpii": 5, "coco": 12, "jhmdb": 3}
    assert sets["jhmdb"].joint_map.name == "jhmdb15" and sets["coco"].joint_map.name == "coco17"
    assert len(sets["coco"].skipped) == 2 and all("0 labelled" in r for _, r in sets["coco"].skipped)
    coco = json.loads((realdata / "coco" / "test_coco.json").read_text())
    by_id = {a["id"]: np.asarray(a["keypoints"], dtype=np.float64).reshape(-1, 3) for a in coco["annotations"]}
    for name, ds in sets.items():
        for i in (0, len(ds) - 1):
            it = ds[i]
            bb = it["bbox"].tolist()
            assert abs(bb[3] - bb[1] - 200.0) < 1.0, (name, i, bb)
            h, w = it["rgb"].shape[-2:]
            v = it["visible"]
            assert v.sum() >= 8
            j = it["joints_2d"][v]
            assert bool(((j >= -0.5) & (j <= torch.tensor([w - 0.5, h - 0.5]))).all())
            if name == "coco":
                src = by_id[it["annotation"]]
                lab = src[:, 2] > 0
                q = it["keypoints"].to(torch.float64).numpy()
                back = (q + 0.5) / it["scale"].numpy() - 0.5 + it["crop_box"][:2].numpy()
                np.testing.assert_allclose(back[lab], src[lab, :2], atol=1e-3)
