"""compat shiftdt / detect_fast in the reference's conventions, on the demo images."""

from __future__ import annotations

import copy

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.compat.pose_release import detect_fast, load_model, nms, shiftdt


def _image(pose_release, version, name):
    im = cv2.imread(str(pose_release / version / "images" / name), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(im[:, :, ::-1])


@pytest.fixture(scope="module")
def parse14(pose_release):
    return load_model(pose_release / "v1.4" / "PARSE_model.mat")


@pytest.fixture(scope="module")
def rows64(parse14, oracle):
    return detect_fast(oracle["image"], parse14, -1.0)


@pytest.mark.parametrize("case", [1, 2])
def test_shiftdt_oracle(oracle, case):
    m, ix, iy = shiftdt(oracle["shiftdt_src"], *oracle[f"shiftdt_case{case}_args"])
    assert np.abs(m - oracle[f"shiftdt_case{case}_M"]).max() <= 1e-9
    assert np.array_equal(ix, oracle[f"shiftdt_case{case}_Ix"])
    assert np.array_equal(iy, oracle[f"shiftdt_case{case}_Iy"])


def test_detect_fast_oracle_float64(rows64, oracle, pose_release):
    assert np.array_equal(oracle["image"], _image(pose_release, "v1.4", "im0110.jpg"))
    ref = oracle["boxes_thresh_minus1"]
    assert rows64.shape == ref.shape == (872, 132)  # the reference's row order
    assert np.abs(rows64[:, :-1] - ref[:, :-1]).max() <= 1e-6
    assert np.abs(rows64[:, -1] - ref[:, -1]).max() <= 1e-6
    top = nms(rows64, 0.1)
    assert top.shape == (1, 132)
    assert np.abs(top[0] - oracle["nms_top"]).max() <= 1e-6


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_detect_fast_dtype_same_top(pose_release, oracle, dtype):
    """float32 gives the float64 answer (v1.4 BUFFY: the PARSE case is in
    tests/inference/test_detect.py, all 872 rows)."""
    model = load_model(pose_release / "v1.4" / "BUFFY_model.mat")
    ref = nms(detect_fast(oracle["image"], model, -1.0), 0.1)
    rows = detect_fast(oracle["image"], copy.deepcopy(model).to(dtype), -1.0, dtype=dtype)
    top = nms(rows, 0.1)
    assert top.shape == ref.shape and top.shape[0] >= 1
    assert np.abs(top[:, :-1] - ref[:, :-1]).max() <= 1e-6  # same boxes and types
    assert np.abs(top[:, -1] - ref[:, -1]).max() <= (1e-9 if dtype == torch.float64 else 1e-4)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("name", ["PARSE", "BUFFY"])
def test_v13_models_run(pose_release, name, dtype):
    """No oracle for v1.3: detect's top score is the eq. 2 score of its configuration."""
    model = load_model(pose_release / "v1.3" / f"{name}_model.mat").to(dtype)
    est = model.to_estimator()
    assert est.nms_variant == "v1.3"
    im = _image(pose_release, "v1.3", "im0111.jpg")
    if name == "PARSE":  # interval 10, sbin 4: a smaller image keeps the test fast
        im = cv2.resize(im, (87, 100), interpolation=cv2.INTER_AREA)
    rgb = torch.from_numpy(im).permute(2, 0, 1)[None].to(dtype)
    dets = est.detect(rgb, None, -1.0)
    assert len(dets) == 1 and len(dets[0]) >= 1
    best = dets[0][0]
    assert all(best.score >= d.score for d in dets[0])
    pyr = est.pyramid(rgb)
    with torch.no_grad():
        s = est.score_configuration(
            pyr, torch.zeros(1, dtype=torch.long), torch.tensor([best.level]), best.cells[None], best.types[None]
        )
    assert abs(float(s) - best.score) <= (1e-9 if dtype == torch.float64 else 1e-4)
    assert best.boxes.shape == (model.num_parts, 4) and best.joints.shape == (model.num_parts, 2)


@pytest.mark.parametrize("version", ["v1.4", "v1.3"])
def test_no_detection_is_empty(pose_release, version):
    """BUFFY finds nothing over -1 in im0111: an empty (0, kP + 2) array, which nms takes."""
    model = load_model(pose_release / version / "BUFFY_model.mat")
    k = 5 if version == "v1.4" else 4
    rows = detect_fast(_image(pose_release, version, "im0111.jpg"), model, -1.0)
    assert rows.shape == (0, k * 18 + 2) and rows.dtype == np.float64
    assert nms(rows, 0.1, version).shape == (0, k * 18 + 2)


def test_nothing_over_threshold(parse14, oracle):
    rows = detect_fast(oracle["image"][:100, :80], parse14, float("inf"))
    assert rows.shape == (0, 132)


def test_v13_rows_layout(pose_release):
    """A v1.3 model gives v1.3's rows ([x1 y1 x2 y2] x P, component, score): the v1.4-layout
    rows of the same detections without the type columns; the demo's nms(rows, .1) runs."""
    from dpm4d_torch.compat.pose_release.detection import rows_from_detections

    model = load_model(pose_release / "v1.3" / "BUFFY_model.mat")
    im = _image(pose_release, "v1.3", "im0110.jpg")
    rows = detect_fast(im, model, -1.0)
    assert rows.shape[1] == 4 * 18 + 2 and len(rows) >= 2
    from dpm4d_torch.inference.detect import detect_pyramid

    pyr = model.to_estimator().pyramid(torch.from_numpy(im).permute(2, 0, 1)[None].double())
    with torch.no_grad():
        raw = detect_pyramid(model, pyr.levels, pyr.scales, pyr.padx, pyr.pady, -1.0, drop_single_level=True)[0]
    r14 = rows_from_detections(raw, "v1.4")
    assert r14.shape == (len(rows), 5 * 18 + 2)
    np.testing.assert_array_equal(rows[:, :72], r14[:, :90].reshape(-1, 18, 5)[:, :, :4].reshape(-1, 72))
    np.testing.assert_array_equal(rows[:, -2:], r14[:, -2:])
    top = nms(rows, 0.1, "v1.3")
    assert top.shape[1] == 74 and top[0, -1] == rows[:, -1].max()
    with pytest.raises(ValueError, match="release"):
        rows_from_detections(raw, "v2")


def test_errors(parse14):
    with pytest.raises(ValueError, match="im"):
        detect_fast(np.zeros((10, 10, 4)), parse14, -1.0)
    with pytest.raises(ValueError, match="score"):
        shiftdt(np.zeros((0, 3)), 0.01, 0, 0.01, 0, 0, 0, 3, 3, 1)
    with pytest.raises(ValueError, match="too small"):
        detect_fast(np.zeros((12, 12, 3)), parse14, -1.0)
