"""The reference's demo flow on every published model and demo image.

``demo.m`` of pose-release: ``model = load_model``, ``boxes = detect_fast(im, model,
min(model.thresh, -1))``, ``boxes = nms(boxes, .1)``, show ``boxes(1, :)``. Here for the four
published models (v1.4 / v1.3, PARSE / BUFFY) on the five demo images: against the oracle
where it exists (im0110 with v1.4 PARSE), elsewhere against invariants that any correct
run satisfies: the row layout of the model's release, scores over the threshold, each part
box one template window of one pyramid level inside its padding, the reference's row order
and single-detection-level quirk, allowed type pairs, the best row re-scored by eq. 2, and
NMS picking the best row first with no kept pair overlapping more than 0.1.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.compat.pose_release import detect_fast, featpyramid, load_model, nms
from dpm4d_torch.compat.pose_release.detection import model_release
from dpm4d_torch.inference.nms import VARIANT_CAPS

MODELS = [("v1.4", "PARSE"), ("v1.4", "BUFFY"), ("v1.3", "PARSE"), ("v1.3", "BUFFY")]
IMAGES = ["im0110.jpg", "im0111.jpg", "im0117.jpg", "im0124.jpg", "im0125.jpg"]
OVERLAP = 0.1

_MODELS: dict = {}


def _model(pose_release, version, name):
    key = (version, name)
    if key not in _MODELS:
        f = pose_release / version / f"{name}_model.mat"
        if not f.is_file():
            pytest.skip(f"{f} is absent")
        _MODELS[key] = load_model(f)
    return _MODELS[key]


def _image(pose_release, version, name):
    f = pose_release / version / "images" / name
    if not f.is_file():
        pytest.skip(f"{f} is absent")
    return np.ascontiguousarray(cv2.imread(str(f), cv2.IMREAD_COLOR)[:, :, ::-1])


def _cells(rows, k, p, feat, scale, pad):
    """Per row: its pyramid level and the 1-based (x, y) window cell of every part, from the
    boxes alone; asserts every box is one fs x fs window of that level inside the padding."""
    boxes = rows[:, : k * p].reshape(len(rows), p, k)[:, :, :4]
    size = boxes[:, :, 2] - boxes[:, :, 0] + 1  # x2 = x1 + 5·scale − 1, to rounding
    assert np.allclose(size, boxes[:, :, 3] - boxes[:, :, 1] + 1, rtol=1e-12, atol=0)  # square windows
    assert np.allclose(size, size[:, :1], rtol=1e-12, atol=0)  # every part on its root's level (ds = 0)
    s = size[:, :1] / 5.0  # image pixels per cell
    level = np.abs(s - scale[None, :]).argmin(1)
    assert np.allclose(scale[level], s[:, 0], rtol=1e-12, atol=0)
    sc = scale[level][:, None]
    x = (boxes[:, :, 0] - 1) / sc + pad + 1  # x1 = (x - 1 - pad)·scale + 1
    y = (boxes[:, :, 1] - 1) / sc + pad + 1
    xi, yi = np.round(x), np.round(y)
    assert np.abs(x - xi).max() <= 1e-9 and np.abs(y - yi).max() <= 1e-9
    hl = np.array([f.shape[0] for f in feat])[level][:, None]
    wl = np.array([f.shape[1] for f in feat])[level][:, None]
    assert (xi >= 1).all() and (yi >= 1).all() and (xi <= wl - 4).all() and (yi <= hl - 4).all()
    return level, xi.astype(np.int64), yi.astype(np.int64)


@pytest.mark.parametrize("image", IMAGES)
@pytest.mark.parametrize("version,name", MODELS)
def test_demo_flow(pose_release, oracle, version, name, image):
    model = _model(pose_release, version, name)
    im = _image(pose_release, version, image)
    assert model_release(model) == version
    thresh = min(model.thresh, -1.0)
    rows = detect_fast(im, model, thresh)
    p = model.num_parts
    k = 5 if version == "v1.4" else 4
    assert rows.ndim == 2 and rows.shape[1] == k * p + 2 and rows.dtype == np.float64
    top = nms(rows, OVERLAP, version)
    assert top.shape[1] == rows.shape[1]
    if version == "v1.4" and name == "PARSE" and image == "im0110.jpg":
        # the reference's own numbers (fmp-reference.md "Detection")
        assert np.array_equal(im, oracle["image"])
        ref = oracle["boxes_thresh_minus1"]
        assert rows.shape == ref.shape
        assert np.abs(rows - ref).max() <= 1e-6
        assert top.shape == (1, rows.shape[1]) and np.abs(top[0] - oracle["nms_top"]).max() <= 1e-6
        info = json.loads((pose_release / "oracle" / "im0110_v14_PARSE_detections.json").read_text())["images"][0]
        assert len(rows) == info["num_raw_detections"] and len(top) == info["num_after_nms"]
    if len(rows) == 0:
        assert top.shape == (0, rows.shape[1])
        return
    assert np.isfinite(rows).all() and (rows[:, -2] == 1).all() and (rows[:, -1] >= thresh).all()

    feat, scale = featpyramid(im, model)
    level, xi, yi = _cells(rows, k, p, feat, scale, model.pad)
    # the reference's row order: level, then root column, then root row; no level with one row
    key = np.stack([level, xi[:, 0], yi[:, 0]], 1)
    assert all(tuple(a) < tuple(b) for a, b in zip(key[:-1], key[1:]))
    assert 1 not in np.bincount(level).tolist()
    parents = model.parents.tolist()
    if version == "v1.4":
        types = rows[:, : 5 * p].reshape(len(rows), p, 5)[:, :, 4]
        assert np.array_equal(types, np.round(types)) and types.min() >= 1 and types.max() <= model.num_types
        t = torch.from_numpy(types.astype(np.int64) - 1)
        for c in range(1, p):  # every (parent type, child type) pair is an allowed one
            assert bool((model.bias_index[c][t[:, parents[c]], t[:, c]] >= 0).all()), c
        # the best row's score is eq. 2 of its configuration
        b = int(np.argmax(rows[:, -1]))
        est = model.to_estimator()
        rgb = torch.from_numpy(im).permute(2, 0, 1)[None].double()
        pyr = est.pyramid(rgb)
        cells = torch.from_numpy(np.stack([xi[b], yi[b]], -1) - 1)[None]
        with torch.no_grad():
            s = est.score_configuration(pyr, torch.zeros(1, dtype=torch.long), torch.tensor([int(level[b])]), cells, t[b][None])
        assert abs(float(s) - rows[b, -1]) <= 1e-9

    # NMS: best row first, scores descending, kept rows are input rows, no kept pair over the overlap
    assert top[0, -1] == rows[:, -1].max()
    assert np.all(np.diff(top[:, -1]) <= 0)
    assert all(any(np.array_equal(r, q) for q in rows) for r in top)
    tb = _boxes(top, k, p, version)
    for i in range(len(top) - 1):
        assert _overlap(tb[i], tb[i + 1 :], version).max() <= OVERLAP
    # every row among the cap's best that NMS dropped overlaps a kept row at least as good
    order = np.argsort(-rows[:, -1], kind="stable")[: VARIANT_CAPS[version]]
    kept = {r.tobytes() for r in top}
    dropped = np.array([j for j in order if rows[j].tobytes() not in kept], dtype=np.int64)
    if len(dropped):
        ov = np.stack([_overlap(tb[i], _boxes(rows[dropped], k, p, version), version) for i in range(len(top))])
        assert ((ov > OVERLAP) & (top[:, -1:] >= rows[dropped, -1][None])).any(0).all()


def _boxes(rows, k, p, version):
    """(N, P, 4) part boxes of reference rows, plus v1.3's box enclosing all parts."""
    b = rows[:, : k * p].reshape(len(rows), p, k)[:, :, :4]
    if version == "v1.3":
        enc = np.stack([b[..., 0].min(1), b[..., 1].min(1), b[..., 2].max(1), b[..., 3].max(1)], -1)
        b = np.concatenate([b, enc[:, None]], 1)
    return b


def _overlap(picked, others, version):
    """fmp-reference.md "NMS": max over boxes of the intersection over the other row's box
    area (v1.4) or the picked row's (v1.3), inclusive pixel boxes (+1 areas)."""
    w = np.minimum(picked[:, 2], others[..., 2]) - np.maximum(picked[:, 0], others[..., 0]) + 1
    h = np.minimum(picked[:, 3], others[..., 3]) - np.maximum(picked[:, 1], others[..., 1]) + 1
    inter = np.clip(w, 0, None) * np.clip(h, 0, None)
    ref = others if version == "v1.4" else picked[None]
    area = (ref[..., 2] - ref[..., 0] + 1) * (ref[..., 3] - ref[..., 1] + 1)
    return (inter / area).max(-1)
