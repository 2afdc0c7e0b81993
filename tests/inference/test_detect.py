"""detect_pyramid on the reference's own pyramid of im0110 (v1.4 PARSE): the oracle rows."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from dpm4d_torch.compat.pose_release.detection import rows_from_detections
from dpm4d_torch.inference.detect import RawDetections, backtrack, detect_pyramid, part_boxes, part_responses
from dpm4d_torch.inference.message_passing import pass_messages

DTYPES = [torch.float32, torch.float64]


@pytest.fixture(scope="module")
def parse14(pose_release):
    from dpm4d_torch.compat.pose_release import load_model

    return load_model(pose_release / "v1.4" / "PARSE_model.mat")


@pytest.fixture(scope="module")
def oracle_levels(oracle):
    return [torch.from_numpy(np.ascontiguousarray(f)).permute(2, 0, 1)[None].contiguous() for f in oracle["pyra_feat"]]


@pytest.fixture(scope="module")
def trace64(parse14, oracle_levels):
    """One float64 run of responses + messages, backtracked at several thresholds."""
    with torch.no_grad():
        resp, cv = part_responses(parse14, oracle_levels)
        return pass_messages(parse14, resp, cv), cv


def _rows(parse14, trace64, oracle, thresh):
    trace, cv = trace64
    d = backtrack(parse14, trace, cv, thresh, drop_single_level=True)[0]
    boxes = part_boxes(d["cells"], d["level"], torch.tensor(oracle["pyra_scale"]), 3, 3, 5)
    return rows_from_detections(RawDetections(d["scores"], d["types"], d["level"], d["cells"], boxes))


@pytest.mark.parametrize(
    "thresh,key,n", [(-1.0, "boxes_thresh_minus1", 872), (-float("inf"), "all_boxes_thresh_minus_inf", 11377)]
)
def test_oracle_rows_float64(parse14, trace64, oracle, thresh, key, n):
    rows = _rows(parse14, trace64, oracle, thresh)
    ref = oracle[key]
    assert rows.shape == ref.shape == (n, 132)
    # the same rows in the reference's order: boxes, types, component to 1e-9; scores 1e-6
    assert np.abs(rows[:, :-1] - ref[:, :-1]).max() <= 1e-9
    assert np.abs(rows[:, -1] - ref[:, -1]).max() <= 1e-6


def test_oracle_rows_float32(parse14, oracle_levels, oracle):
    model = copy.deepcopy(parse14).float()
    with torch.no_grad():
        det = detect_pyramid(
            model, [l.float() for l in oracle_levels], torch.tensor(oracle["pyra_scale"]),
            int(oracle["pyra_padx"]), int(oracle["pyra_pady"]), -1.0, drop_single_level=True,
        )
    rows = rows_from_detections(det[0])
    ref = oracle["boxes_thresh_minus1"]
    assert rows.shape == ref.shape
    assert np.abs(rows[:, :-1] - ref[:, :-1]).max() <= 1e-9  # same boxes and types
    assert np.abs(rows[:, -1] - ref[:, -1]).max() <= 1e-4


def test_quirk_single_level(parse14, trace64):
    trace, cv = trace64
    best = trace.root_score.max(dim=1).values[0]
    top = float(best[cv.valid()].max())
    keep = backtrack(parse14, trace, cv, top, drop_single_level=False)[0]
    drop = backtrack(parse14, trace, cv, top, drop_single_level=True)[0]
    assert len(keep["scores"]) == 1 and len(drop["scores"]) == 0


def test_part_boxes_formula():
    cells = torch.tensor([[[3, 3], [5, 4]]])
    boxes = part_boxes(cells, torch.tensor([1]), torch.tensor([4.0, 8.0]), 3, 3, 5)
    assert boxes.tolist() == [[[0.0, 0.0, 39.0, 39.0], [16.0, 8.0, 55.0, 47.0]]]


def test_errors(parse14):
    with pytest.raises(ValueError, match="levels"):
        part_responses(parse14, [])
    with pytest.raises(ValueError, match=r"levels\[0\]"):
        part_responses(parse14, [torch.zeros(1, 31, 10, 10, dtype=torch.float64)])
    with pytest.raises(ValueError, match="smaller than"):
        part_responses(parse14, [torch.zeros(1, 32, 4, 10, dtype=torch.float64)])
