"""Tests of dpm4d_torch.evaluation.plots: files are written, valid PNGs of the expected size."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.evaluation import metrics as M
from dpm4d_torch.evaluation import plots as P

DTYPES = (torch.float32, torch.float64)


def png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the IHDR chunk; asserts the PNG signature."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def decode(path) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)
    assert img is not None
    return img


def _curves(dtype):
    g = torch.Generator().manual_seed(0)
    gt = (torch.rand(6, 15, 2, generator=g, dtype=torch.float64) * 100 + 50).to(dtype)
    dets = [(gt[i].double() + torch.randn(3, 15, 2, generator=g, dtype=torch.float64) * 4).to(dtype) for i in range(6)]
    scores = [torch.rand(3, generator=g, dtype=torch.float64).to(dtype) for _ in range(6)]
    return M.precision_recall(dets, scores, gt, None, 0.1)


@pytest.mark.parametrize("dtype", DTYPES)
def test_pr_curves(tmp_path, dtype):
    curves = _curves(dtype)
    fig = P.plot_pr_curves(curves, "cad60", title="PR", size=(900, 500))
    out = P.save_png(fig, tmp_path / "sub" / "pr.png")
    assert out.is_file() and png_size(out.read_bytes()) == (900, 500)
    img = decode(out)
    assert img.shape[:2] == (500, 900) and img.std() > 0  # something was drawn
    assert list(tmp_path.joinpath("sub").iterdir()) == [out]  # no temp file left behind


def test_pr_curves_names_mismatch():
    with pytest.raises(ValueError, match="joint_names"):
        P.plot_pr_curves(_curves(torch.float64)[:3], "cad60")


def test_bars(tmp_path):
    vals = {
        "DPM": M.group_joints(torch.linspace(50, 90, 15, dtype=torch.float64)),
        "Ours": M.group_joints(torch.linspace(60, 100, 15, dtype=torch.float64)),
    }
    vals["Ours"]["knee"] = float("nan")
    fig = P.plot_bars(vals, ["head", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "mean"], size=(640, 320))
    data = P.figure_png(fig)
    assert png_size(data) == (640, 320)
    out = P.save_png(fig, tmp_path / "bars.png")
    assert out.read_bytes()[:8] == data[:8] and decode(out).shape[:2] == (320, 640)
    with pytest.raises(ValueError, match="values"):
        P.plot_bars({})


@pytest.mark.parametrize("dtype", DTYPES)
def test_qualitative(tmp_path, dtype):
    H, W = 60, 80
    rgb = torch.full((3, H, W), 90.0, dtype=dtype)
    depth = torch.zeros(1, H, W, dtype=dtype)
    depth[:, 10:50, 20:60] = 2500.0
    depth[:, 20:30, 30:40] = 2000.0
    joints = torch.rand(15, 2, dtype=dtype) * torch.tensor([W, H], dtype=dtype)
    joints[4] = float("nan")  # e.g. an elbow a 10-part model has not got
    fr = P.QualitativeFrame(rgb=rgb, joints=joints, depth=depth, truth=joints + 2, caption="frame 7")
    fr_rgb_only = P.QualitativeFrame(rgb=rgb.to(torch.uint8), joints=joints)
    rows = [("DPM", [fr, fr_rgb_only]), ("Ours", [fr, fr_rgb_only])]
    fig = P.plot_qualitative(rows, "cad60", panel_size=(160, 120))
    out = P.save_png(fig, tmp_path / "q.png")
    # frame 1 has depth (2 panels), frame 2 not: 3 columns x 2 rows of 160 x 120
    assert png_size(out.read_bytes()) == (480, 240)
    img = decode(out)
    assert img.shape[:2] == (240, 480)
    with pytest.raises(ValueError, match="same"):
        P.plot_qualitative([("a", [fr]), ("b", [fr, fr])])
    with pytest.raises(ValueError, match="rgb"):
        P.plot_qualitative([("a", [P.QualitativeFrame(rgb=rgb[:2], joints=joints)])])
