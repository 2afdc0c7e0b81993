"""Tests of compat/pose_release/features.py against the reference's own arrays."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio

from dpm4d_torch.compat.pose_release import featpyramid, features, reduce, resize


@pytest.fixture(scope="module")
def parse_model(pose_release):
    f = pose_release / "v1.4" / "PARSE_model.mat"
    if not f.is_file():
        pytest.skip(f"{f} is absent")
    return sio.loadmat(str(f), mat_dtype=True, squeeze_me=True, struct_as_record=False)["model"]


def test_features_oracle(oracle):
    f = features(oracle["image"], 4)  # uint8 in, as double(im)
    assert f.shape == (54, 41, 32) and f.dtype == np.float64
    np.testing.assert_allclose(f, oracle["hog_scale1"], atol=1e-6, rtol=0)


def test_features_image_file(pose_release, oracle):
    import cv2

    f = pose_release / "v1.4" / "images" / "im0110.jpg"
    if not f.is_file():
        pytest.skip(f"{f} is absent")
    im = cv2.imread(str(f), cv2.IMREAD_COLOR)[:, :, ::-1]  # BGR -> RGB
    if not np.array_equal(im, oracle["image"]):
        pytest.skip("this JPEG decoder does not reproduce the oracle's pixels")
    np.testing.assert_allclose(features(im, 4), oracle["hog_scale1"], atol=1e-6, rtol=0)


def test_resize_reduce_oracle(oracle):
    im = oracle["image"].astype(np.float64)
    np.testing.assert_array_equal(resize(im, 2 ** (-1 / 5)), oracle["resize_0p87"])
    np.testing.assert_array_equal(reduce(im), oracle["reduce_once"])


def test_featpyramid_mat_struct(oracle, parse_model):
    feat, scale = featpyramid(oracle["image"], parse_model)
    assert len(feat) == 16
    np.testing.assert_allclose(scale, oracle["pyra_scale"], atol=1e-12, rtol=0)
    for lvl, (a, b) in enumerate(zip(feat, oracle["pyra_feat"])):
        assert a.shape == b.shape, lvl
        np.testing.assert_allclose(a, b, atol=1e-6, rtol=0, err_msg=f"level {lvl}")


def test_featpyramid_loaded_model(oracle, parse_model, pose_release):
    """featpyramid takes what load_model returns: the same pyramid as the raw .mat struct."""
    from dpm4d_torch.compat.pose_release import load_model

    model = load_model(pose_release / "v1.4" / "PARSE_model.mat")
    feat, scale = featpyramid(oracle["image"], model)
    raw, raw_scale = featpyramid(oracle["image"], parse_model)
    assert len(feat) == len(raw) == len(oracle["pyra_feat"]) == 16
    np.testing.assert_array_equal(scale, raw_scale)
    for lvl, (a, b, ref) in enumerate(zip(feat, raw, oracle["pyra_feat"])):
        np.testing.assert_array_equal(a, b, err_msg=f"level {lvl}")
        np.testing.assert_allclose(a, ref, atol=1e-6, rtol=0, err_msg=f"level {lvl}")


def test_featpyramid_dict_and_object(oracle):
    class M:
        sbin, interval, maxsize = 4, 5, 5

    im = oracle["image"][:120, :100]
    a, sa = featpyramid(im, {"sbin": 4, "interval": 5, "maxsize": np.array([5.0, 5.0])})
    b, sb = featpyramid(im, M())
    assert len(a) == len(b) > 0
    np.testing.assert_array_equal(sa, sb)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
        assert (x[:4, :, 31] == 1).all() and (x[4:-4, 4:-4, 31] == 0).all()


def test_grey_is_replicated():
    g = np.random.default_rng(0).integers(0, 256, (30, 26)).astype(np.float64)
    np.testing.assert_array_equal(features(g, 4), features(np.repeat(g[:, :, None], 3, axis=2), 4))


def test_errors():
    with pytest.raises(ValueError, match="im.*3 dims"):
        features(np.zeros((2, 20, 20, 3)), 4)
    with pytest.raises(ValueError, match="channels"):
        features(np.zeros((20, 20, 2)), 4)
    with pytest.raises(ValueError, match="numeric"):
        features(np.array([["a"]]), 4)
    with pytest.raises(ValueError, match="model: missing field 'maxsize'"):
        featpyramid(np.zeros((40, 40, 3)), {"sbin": 4, "interval": 5})
    with pytest.raises(ValueError, match="too small"):
        featpyramid(np.zeros((12, 40, 3)), {"sbin": 4, "interval": 5, "maxsize": 5})
