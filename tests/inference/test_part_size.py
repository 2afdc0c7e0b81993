"""A detection's part box side in mm through the depth, and the size gate."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.inference.part_size import (
    BODY_DEPTH_QUANTILE,
    check_size_range,
    depth_at_points,
    detection_part_size_mm,
    size_gate,
)

DTYPES = [torch.float32, torch.float64]
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _boxes(centres, side, dtype, device):
    c = torch.tensor(centres, dtype=dtype, device=device)
    h = (side - 1) / 2
    return torch.cat([c - h, c + h], -1)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_side_times_depth_over_focal(dtype, device):
    depth = torch.full((60, 80), 2000.0, dtype=dtype, device=device)
    boxes = torch.stack([_boxes([[10.0, 10.0], [30.0, 20.0], [50.0, 40.0]], 20, dtype, device),
                         _boxes([[10.0, 10.0], [30.0, 20.0], [50.0, 40.0]], 10, dtype, device)])
    size = detection_part_size_mm(boxes, depth, 500.0)
    assert size.dtype == torch.float64 and size.device.type == device
    torch.testing.assert_close(size.cpu(), torch.tensor([80.0, 40.0], dtype=torch.float64), rtol=0, atol=1e-9)


@pytest.mark.parametrize("dtype", DTYPES)
def test_body_depth_is_the_far_quantile_of_the_readings(dtype):
    """Readings nearer than the body (a thigh held towards the camera, a desk before the person)
    pull a median forward; the quantile above it stays on the body. Centres with no reading
    (0, or beyond the image) do not count; no reading at all gives NaN."""
    depth = torch.full((60, 80), 3000.0, dtype=dtype)
    depth[:, :20] = 1500.0  # two of the five part centres on something nearer
    depth[50:, 60:] = 0.0   # one on a hole
    pts = [[5.0, 5.0], [15.0, 30.0], [40.0, 10.0], [45.0, 30.0], [70.0, 55.0], [120.0, 30.0]]  # the last: outside
    boxes = _boxes(pts, 10, dtype, "cpu")[None]
    z = torch.tensor([1500.0, 1500.0, 3000.0, 3000.0], dtype=torch.float64)
    want = 10 * torch.quantile(z, BODY_DEPTH_QUANTILE) / 250.0
    torch.testing.assert_close(detection_part_size_mm(boxes, depth, 250.0), want[None], rtol=1e-12, atol=0)
    assert float(want) > 10 * float(z.median()) / 250.0
    assert torch.isnan(detection_part_size_mm(boxes, torch.zeros_like(depth), 250.0)).all()
    assert detection_part_size_mm(boxes[:0], depth, 250.0).shape == (0,)


@pytest.mark.parametrize("dtype", DTYPES)
def test_depth_at_points_rounds_half_up_and_reads_nothing_outside(dtype):
    depth = torch.arange(1.0, 13.0, dtype=dtype).reshape(3, 4)  # (H, W) = (3, 4)
    pts = torch.tensor([[0.0, 0.0], [1.5, 0.49], [3.4, 2.5], [-0.6, 1.0], [4.0, 1.0], [2.0, -0.51]], dtype=dtype)
    got = depth_at_points(pts, depth)
    assert got.dtype == dtype
    assert got.tolist() == [1.0, 3.0, 0.0, 0.0, 0.0, 0.0]  # (2, 0); y 2.5 rounds to row 3: outside
    assert depth_at_points(pts[None, :2], depth).tolist() == [[1.0, 3.0]]  # any leading shape


def test_gate_keeps_the_band_and_unknown_sizes_and_falls_back_to_all():
    sizes = torch.tensor([100.0, 200.0, float("nan"), 400.0, 250.0], dtype=torch.float64)
    assert size_gate(sizes, (180.0, 300.0)).tolist() == [False, True, True, False, True]
    assert size_gate(sizes, (200.0, 250.0)).tolist() == [False, True, True, False, True]  # inclusive ends
    # no detection of a person's size: all of them (the detector's best pose still comes)
    assert size_gate(sizes, (500.0, 600.0)).tolist() == [True] * 5


@pytest.mark.parametrize("bad", [[300.0, 200.0], [0.0, 10.0], [-5.0, 10.0], [1.0, float("inf")], [1.0], "wide", 3.0])
def test_a_bad_band_is_refused_naming_the_setting(bad):
    with pytest.raises(ValueError, match="eval.part_size"):
        check_size_range(bad, "eval.part_size")
    assert check_size_range(None, "x") is None
    assert check_size_range([150, 350.5], "x") == (150.0, 350.5)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="focal"):
        detection_part_size_mm(torch.zeros(1, 2, 4), torch.ones(5, 5), 0.0)
    with pytest.raises(ValueError, match="boxes"):
        detection_part_size_mm(torch.zeros(2, 4), torch.ones(5, 5), 100.0)
    with pytest.raises(ValueError, match="depth"):
        detection_part_size_mm(torch.zeros(1, 2, 4), torch.ones(1, 5, 5), 100.0)
