"""compat.pose_release.nms against the reference's own arrays (oracle for im0110, v1.4 PARSE)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dpm4d_torch.compat.pose_release import nms as nms_export
from dpm4d_torch.compat.pose_release.nms import nms, row_layout, split_rows
from dpm4d_torch.inference.nms import nms as torch_nms


def test_reexported():
    assert nms_export is nms


def test_oracle_v14(oracle):
    rows = oracle["boxes_thresh_minus1"]
    assert rows.shape == (872, 132)
    top = nms(rows, 0.1, "v1.4")
    # the reference kept exactly one detection, this row
    assert top.shape == (1, 132)
    np.testing.assert_array_equal(top[0], oracle["nms_top"])


def test_oracle_json(oracle, pose_release):
    info = json.loads((pose_release / "oracle" / "im0110_v14_PARSE_detections.json").read_text())
    im = info["images"][0]
    assert im["name"] == "im0110.jpg"
    rows = oracle["boxes_thresh_minus1"]
    assert rows.shape[0] == im["num_raw_detections"]
    top = nms(rows, info["nms_overlap"], "v1.4")
    assert top.shape[0] == im["num_after_nms"]
    det = im["top_detections_after_nms"][0]
    assert top[0, -1] == det["score"]
    np.testing.assert_array_equal(top[0, :130].reshape(26, 5)[:, :4], np.array(det["part_boxes_x1y1x2y2"]))
    np.testing.assert_array_equal(top[0, :130].reshape(26, 5)[:, 4], np.array(det["part_mixtures"]))


def test_oracle_rows_all(oracle):
    """Every root location of every level (11,377 rows, over the 10,000 cap): rows equal the
    torch core's picks (which tests/inference/test_nms.py checks against the naive loop)."""
    rows = oracle["all_boxes_thresh_minus_inf"]
    boxes, scores = split_rows(rows, "v1.4")
    keep = torch_nms(torch.from_numpy(boxes), torch.from_numpy(scores), 0.1, "v1.4")
    np.testing.assert_array_equal(nms(rows, 0.1, "v1.4"), rows[keep.numpy()])


@pytest.mark.parametrize("overlap", [0.1, 0.5])
def test_v13_rows(oracle, overlap):
    """v1.3 rows: 4 numbers per part; the same detections, parts plus enclosing box."""
    r14 = oracle["boxes_thresh_minus1"]
    p = (r14.shape[1] - 2) // 5
    r13 = np.concatenate((r14[:, : 5 * p].reshape(-1, p, 5)[:, :, :4].reshape(-1, 4 * p), r14[:, -2:]), axis=1)
    boxes, scores = split_rows(r13, "v1.3")
    assert boxes.shape == (872, 26, 4)
    keep = torch_nms(torch.from_numpy(boxes), torch.from_numpy(scores), overlap, "v1.3")
    np.testing.assert_array_equal(nms(r13, overlap, "v1.3"), r13[keep.numpy()])
    # v1.3 counts the enclosing box and divides by the pick's areas: never fewer suppressions
    # here than v1.4 on the same detections
    assert len(keep) <= len(nms(r14, overlap, "v1.4"))


@pytest.mark.parametrize("variant", ["v1.4", "v1.3"])
def test_both_layouts(oracle, variant):
    """Either variant takes v1.4's 5P + 2 rows and v1.3's 4P + 2 (detect_fast's layout for a
    v1.3 model): the same picks, each returned in its own layout."""
    r14 = oracle["boxes_thresh_minus1"]
    p = (r14.shape[1] - 2) // 5
    r13 = np.concatenate((r14[:, : 5 * p].reshape(-1, p, 5)[:, :, :4].reshape(-1, 4 * p), r14[:, -2:]), axis=1)
    a, b = nms(r14, 0.1, variant), nms(r13, 0.1, variant)
    assert a.shape[1] == 5 * p + 2 and b.shape[1] == 4 * p + 2 and len(a) == len(b) >= 1
    np.testing.assert_array_equal(a[:, : 5 * p].reshape(-1, p, 5)[:, :, :4], b[:, : 4 * p].reshape(-1, p, 4))
    np.testing.assert_array_equal(a[:, -2:], b[:, -2:])


def test_ambiguous_width():
    """22 columns fit 5 parts of 4 (v1.3) and 4 parts of 5 (v1.4): the variant's own layout,
    unless parts= says which."""
    assert row_layout(22, "v1.3") == (4, 5) and row_layout(22, "v1.4") == (5, 4)
    assert row_layout(22, "v1.4", parts=5) == (4, 5) and row_layout(22, "v1.3", parts=4) == (5, 4)
    assert row_layout(92) == (5, 18) and row_layout(74, "v1.4") == (4, 18)
    with pytest.raises(ValueError, match="rows: 3 parts need 14 .* or 17"):
        row_layout(22, parts=3)


def test_bad_rows():
    with pytest.raises(ValueError, match="rows"):
        nms(np.zeros((3, 131)), 0.1, "v1.4")
    with pytest.raises(ValueError, match="rows"):
        nms(np.zeros((3, 133)), 0.1, "v1.3")  # 131 = neither 4P nor 5P
    with pytest.raises(ValueError, match="rows"):
        nms(np.zeros(7), 0.1)
    with pytest.raises(ValueError, match="rows"):
        nms(np.zeros((0, 133)), 0.1)  # an empty result still has a layout's width
    assert nms(np.zeros((0, 132)), 0.1).shape == (0, 132)
    assert nms(np.zeros((0, 106)), 0.1, "v1.3").shape == (0, 106)
