"""Real photos as RGB positives: the person crops of data.coco through the training's frame
loading and positive warping (training.run._load_frames / _positive_crops)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import yaml
from omegaconf import OmegaConf

from dpm4d_torch.paths import CONFIG_DIR


def _photo_cfg(root, out, features):
    tc = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    tc.update(progress=False, verbose=False, pictures=False, num_frames=None)
    tc["positives"].update(angles=[7.5], occluders={"copies": 0.0})
    tc["negatives"].update(clutter=0)  # the photos' own negatives only
    data = yaml.safe_load((CONFIG_DIR / "data" / "coco_keypoints.yaml").read_text())
    data["root"] = str(root)
    return OmegaConf.create({
        "model": {"skeleton": "parse26", "num_types": 2, "filter_size": 5, "interval": 5},
        "features": {"_target_": f"dpm4d_torch.features.backbone.{features}", "sbin": 4},
        "data": data, "segmentation": None, "train": tc, "out_dir": str(out),
    })


@pytest.fixture(scope="module")
def coco_root(shared):
    root = shared / "realdata" / "coco"
    if not root.is_dir():
        pytest.skip(f"{root} (real labelled photos) is absent")
    return root


def test_coco_crops_give_warped_positives(coco_root, tmp_path):
    """Every loaded crop gives (1 + angles) x 2 (mirror) positives of one square size whose
    unrotated points are the crop's part points mapped by warp_crop's similarity, and whose
    pixels there are the crop's (sampled at the part point)."""
    from dpm4d_torch.model.skeleton import load_skeleton
    from dpm4d_torch.training.run import _dataset, _load_frames, _positive_crops

    cfg = _photo_cfg(coco_root, tmp_path, "HogBackbone")
    _, ds = _dataset(OmegaConf.to_container(cfg))
    assert len(ds) == 12
    sk = load_skeleton("parse26")
    need = (sk.from_joints["cad60"] > 0).any(0)  # the joints parse26's parts are made from
    complete = [i for i in range(len(ds)) if bool(ds[i]["visible"][need].all())][:3]
    assert len(complete) == 3
    frames = _load_frames(ds, complete, None, torch.float32)
    assert all(f["depth"].shape == (1, *f["rgb"].shape[-2:]) and not f["depth"].any() for f in frames)
    tc = OmegaConf.to_container(cfg.train)
    pos = _positive_crops(frames, sk, tc, 5, 4, torch.float32)
    per = 2 * (1 + len(tc["positives"]["angles"]))
    side = int(round(float(tc["positives"]["crop_boxes"]) * pos["box"]))
    assert pos["rgb"].shape == (len(frames) * per, 3, side, side) and pos["rgb"].dtype == torch.uint8
    assert pos["source"].tolist() == [i for i in complete for _ in range(per)]
    for n, f in enumerate(frames):
        p = sk.part_points(f["joints"][None], "cad60")[0]
        vis = f["visible"]
        s = float((f["joints"][vis].amax(0) - f["joints"][vis].amin(0)).max()) * tc["positives"]["box_fraction"]
        centre = (p.amin(0) + p.amax(0)) / 2
        q = (p - centre) * (pos["box"] / s) + (side - 1) / 2
        got = pos["points"][n * per]
        torch.testing.assert_close(got, q.to(got.dtype), atol=1e-4, rtol=0)
        # colour at the warped points = the crop's colour at the part points (bilinear, blurred
        # by the 2x2 averaging of a shrink): compare over the parts inside both images
        src = f["rgb"].to(torch.float64)
        dst = pos["rgb"][n * per].to(torch.float64)
        h, w = src.shape[-2:]

        def sample(img, pts):
            g = torch.stack([2 * pts[:, 0] / (img.shape[-1] - 1) - 1, 2 * pts[:, 1] / (img.shape[-2] - 1) - 1], -1)
            return torch.nn.functional.grid_sample(img[None], g[None, None].to(img.dtype), align_corners=True)[0, :, 0]

        inside = (p[:, 0] > 2) & (p[:, 0] < w - 3) & (p[:, 1] > 2) & (p[:, 1] < h - 3)
        a, b = sample(src, p[inside].to(torch.float64)), sample(dst, got[inside].to(torch.float64))
        assert float((a - b).abs().mean()) < 12.0, float((a - b).abs().mean())
        # and the positive is not just any image: another frame's crop differs far more there
        other = pos["rgb"][((n + 1) % len(frames)) * per].to(torch.float64)
        assert float((a - sample(other, got[inside].to(torch.float64))).abs().mean()) > float((a - b).abs().mean())


def test_rgbd_features_refuse_photos(tmp_path):
    """Training an RGB-D backbone on photos stops with a clear error before any long work."""
    from dpm4d_torch.training.run import run

    root = tmp_path / "photos"
    root.mkdir()
    assert cv2.imwrite(str(root / "a.png"), np.zeros((120, 100, 3), np.uint8))
    names = yaml.safe_load((CONFIG_DIR / "data" / "joint_maps" / "coco17.yaml").read_text())["source"]
    kp = [[50.0, 10.0 + 5 * i, 2] for i in range(17)]
    (root / "ann.json").write_text(json.dumps({
        "categories": [{"id": 1, "name": "person", "keypoints": names}],
        "images": [{"id": 1, "file_name": "a.png", "width": 100, "height": 120}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "keypoints": [v for p in kp for v in p]}],
    }))
    cfg = _photo_cfg(root, tmp_path / "out", "HogRGBDBackbone")
    with pytest.raises(ValueError, match="without depth.*need depth"):
        run(cfg)
