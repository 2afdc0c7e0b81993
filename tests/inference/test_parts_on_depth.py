"""Parts on the depth: the allowed-cell masks and the constrained detection."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.inference.parts_on_depth import parts_on_depth_masks
from dpm4d_torch.model.dpm import build_estimator

DTYPES = [torch.float32, torch.float64]


def _brute(depth, scales, shapes, padx, pady, fs, radius):
    """The rule by loops: a cell is allowed where its box centre is outside the image or a
    reading lies in the square of half-side ``radius · fs · s`` around it."""
    _, _, H, W = depth.shape
    out = []
    for (h, w), s in zip(shapes, scales.tolist()):
        m = torch.zeros(depth.shape[0], h - fs + 1, w - fs + 1, dtype=torch.bool)
        for b in range(depth.shape[0]):
            anyd = bool((depth[b, 0] > 0).any())
            for y in range(h - fs + 1):
                for x in range(w - fs + 1):
                    cx = (x - padx) * s + (fs * s - 1) / 2
                    cy = (y - pady) * s + (fs * s - 1) / 2
                    if not anyd or cx < 0 or cy < 0 or cx > W - 1 or cy > H - 1:
                        m[b, y, x] = True
                        continue
                    r = radius * fs * s
                    u0, u1 = max(0, math.ceil(cx - r)), min(W - 1, math.floor(cx + r))
                    v0, v1 = max(0, math.ceil(cy - r)), min(H - 1, math.floor(cy + r))
                    m[b, y, x] = bool((depth[b, 0, v0:v1 + 1, u0:u1 + 1] > 0).any())
        out.append(m)
    return out


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("radius", [0.05, 0.25, 0.6])
def test_masks_match_the_rule(dtype, radius):
    g = torch.Generator().manual_seed(3)
    depth = torch.zeros(2, 1, 37, 45, dtype=dtype)
    depth[0, 0, 8:20, 10:22] = 2000.0
    depth[0, 0, 30, 40] = 1500.0  # one isolated reading
    depth[1] = (torch.rand(1, 37, 45, generator=g) > 0.97).to(dtype) * 3000.0
    scales = torch.tensor([4.0, 4.0 * 2 ** 0.2, 6.3, 9.1], dtype=torch.float64)
    shapes = [(16, 18), (14, 16), (12, 13), (10, 11)]
    got = parts_on_depth_masks(depth, scales, shapes, 3, 2, 5, 4, radius)
    want = _brute(depth, scales, shapes, 3, 2, 5, radius)
    for lvl, (a, b) in enumerate(zip(got, want)):
        assert a.shape == (2, 4) + b.shape[1:]
        assert torch.equal(a[:, 0], b), f"level {lvl}"
        assert torch.equal(a, a[:, :1].expand_as(a))  # the same for every part
    assert not bool(got[0].all())  # the rule constrains something here


def test_a_frame_without_depth_is_unconstrained():
    depth = torch.zeros(1, 1, 30, 30)
    m = parts_on_depth_masks(depth, torch.tensor([4.0], dtype=torch.float64), [(12, 12)], 3, 3, 5, 2, 0.25)
    assert bool(m[0].all())


def test_bad_radius_is_refused():
    depth = torch.ones(1, 1, 8, 8)
    with pytest.raises(ValueError, match="radius"):
        parts_on_depth_masks(depth, torch.tensor([4.0], dtype=torch.float64), [(8, 8)], 3, 3, 5, 1, 0.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_detections_keep_their_parts_on_depth(dtype):
    torch.manual_seed(0)
    est = build_estimator("dpm10", features="hog_rgbd").to(dtype)
    g = torch.Generator().manual_seed(1)
    rgb = (torch.rand(1, 3, 96, 80, generator=g, dtype=torch.float64) * 255).to(dtype)
    depth = torch.zeros(1, 1, 96, 80, dtype=dtype)
    depth[..., 20:80, 25:50] = 2000.0  # a person-sized blob; the rest segmented away
    base = est.detect(rgb, depth, -1e9, nms=False)[0]
    est.parts_on_depth = 0.25
    kept = est.detect(rgb, depth, -1e9, nms=False)[0]
    assert kept

    def off(d):  # parts whose box centre is inside the image but has no reading within the radius
        n = 0
        for bx in d.boxes.tolist():
            cx, cy, side = (bx[0] + bx[2]) / 2, (bx[1] + bx[3]) / 2, bx[2] - bx[0] + 1
            if 0 <= cx <= 79 and 0 <= cy <= 95:
                r = 0.25 * side
                u0, u1 = max(0, math.ceil(cx - r)), min(79, math.floor(cx + r))
                v0, v1 = max(0, math.ceil(cy - r)), min(95, math.floor(cy + r))
                n += not bool((depth[0, 0, v0:v1 + 1, u0:u1 + 1] > 0).any())
        return n

    assert sum(off(d) for d in base) > 0  # unconstrained, random templates stray off the blob
    assert all(off(d) == 0 for d in kept)
    # off again: the reference answer back, bit for bit
    est.parts_on_depth = 0.0
    again = est.detect(rgb, depth, -1e9, nms=False)[0]
    assert [d.score for d in again] == [d.score for d in base]
    with pytest.raises(ValueError, match="parts_on_depth"):
        est.parts_on_depth = -1.0


def test_only_the_named_parts_are_constrained():
    depth = torch.zeros(1, 1, 37, 45)
    depth[0, 0, 8:20, 10:22] = 2000.0
    scales = torch.tensor([4.0, 6.3], dtype=torch.float64)
    shapes = [(16, 18), (12, 13)]
    every = parts_on_depth_masks(depth, scales, shapes, 3, 2, 5, 3, 0.25)
    some = parts_on_depth_masks(depth, scales, shapes, 3, 2, 5, 3, 0.25, torch.tensor([False, True, False]))
    for a, b in zip(every, some):
        assert torch.equal(b[:, 1], a[:, 1])
        assert bool(b[:, 0].all()) and bool(b[:, 2].all())
    with pytest.raises(ValueError, match="parts"):
        parts_on_depth_masks(depth, scales, shapes, 3, 2, 5, 3, 0.25, torch.tensor([True, False]))


def test_part_names_are_checked():
    est = build_estimator("dpm10", features="hog_rgbd")
    est.parts_on_depth_parts = ["left_hand", "right_hand"]
    assert est.parts_on_depth_parts == ("left_hand", "right_hand")
    with pytest.raises(ValueError, match="parts_on_depth_parts.*left_elbow"):
        est.parts_on_depth_parts = ["left_elbow"]
    with pytest.raises(ValueError, match="parts_on_depth_parts"):
        est.parts_on_depth_parts = "left_hand"
    est.parts_on_depth_parts = None
    assert est.parts_on_depth_parts is None


def test_parts_named_by_their_joints():
    from dpm4d_torch.model.skeleton import load_skeleton

    hands = ["LEFT_HAND", "RIGHT_HAND"]
    assert load_skeleton("dpm10").parts_for_joints(hands) == ("left_hand", "right_hand")
    assert set(load_skeleton("dpm14").parts_for_joints(hands)) == {"left_wrist", "right_wrist"}
    assert load_skeleton("dpm10").parts_for_joints(["LEFT_ELBOW"]) == ()  # from kinematics, no part
    with pytest.raises(ValueError, match="LEFT_WRIST"):
        load_skeleton("dpm10").parts_for_joints(["LEFT_WRIST"])


def test_set_parts_on_depth_by_joints():
    est = build_estimator("dpm10", features="hog_rgbd")
    assert est.set_parts_on_depth(0.2, ["LEFT_HAND", "RIGHT_HAND"]) == ("left_hand", "right_hand")
    assert est.parts_on_depth == 0.2 and est.parts_on_depth_parts == ("left_hand", "right_hand")
    assert est.set_parts_on_depth(0.3, ["LEFT_ELBOW"]) == ()  # from kinematics: no part, so off
    assert est.parts_on_depth == 0.0
    assert est.set_parts_on_depth(0.1, None) is None
    assert est.parts_on_depth == 0.1 and est.parts_on_depth_parts is None
    with pytest.raises(ValueError, match="LEFT_WRIST"):
        est.set_parts_on_depth(0.1, ["LEFT_WRIST"])
