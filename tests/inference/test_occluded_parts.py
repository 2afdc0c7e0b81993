"""Occluded parts: the occluder masks, the raised responses and the detection with them."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.inference.occluded_parts import occluder_masks, raise_occluded
from dpm4d_torch.model.dpm import build_estimator

DTYPES = [torch.float32, torch.float64]


def _brute(raw, seg, scales, shapes, padx, pady, fs, margin):
    """The rule by loops: a cell hides a part where its box centre, rounded, lies in the image on
    a pixel without a segmented reading whose raw reading is nearer than the person's median by
    more than ``margin``."""
    _, _, H, W = seg.shape
    out = []
    for (h, w), s in zip(shapes, scales.tolist()):
        m = torch.zeros(seg.shape[0], h - fs + 1, w - fs + 1, dtype=torch.bool)
        for b in range(seg.shape[0]):
            person = seg[b, 0][seg[b, 0] > 0]
            if person.numel() == 0:
                continue
            med = float(person.double().median())
            for y in range(h - fs + 1):
                for x in range(w - fs + 1):
                    cx = (x - padx) * s + (fs * s - 1) / 2
                    cy = (y - pady) * s + (fs * s - 1) / 2
                    u, v = math.floor(cx + 0.5), math.floor(cy + 0.5)
                    if not (0 <= u < W and 0 <= v < H):
                        continue
                    r = float(raw[b, 0, v, u])
                    m[b, y, x] = float(seg[b, 0, v, u]) == 0 and 0 < r < med - margin
        out.append(m)
    return out


def _scene(dtype, B=2, H=37, W=45):
    """A person at 3 m segmented; the raw depth adds a box at 2 m before its legs, a wall at 4 m
    and (frame 1) a box at 2.9 m, within the margin of the person."""
    seg = torch.zeros(B, 1, H, W, dtype=dtype)
    seg[:, 0, 5:30, 15:27] = 3000.0
    raw = torch.full((B, 1, H, W), 4000.0, dtype=dtype)
    raw[:, 0, 5:30, 15:27] = 3000.0
    raw[0, 0, 20:37, 8:35] = 2000.0  # in front of the legs: hides them
    raw[1, 0, 20:37, 8:35] = 2900.0  # nearer by 100 mm only
    raw[:, 0, 0:3, 0:3] = 0.0  # no reading
    seg[0, 0, 20:37, 8:35] = 0.0  # MSER removed the box (and the legs behind it)
    seg[1, 0, 20:37, 8:35] = 0.0
    return raw, seg


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("margin", [0.0, 150.0, 1500.0])
def test_masks_match_the_rule(dtype, margin):
    raw, seg = _scene(dtype)
    scales = torch.tensor([4.0, 4.0 * 2 ** 0.2, 6.3, 9.1], dtype=torch.float64)
    shapes = [(16, 18), (14, 16), (12, 13), (10, 11)]
    got = occluder_masks(raw, seg, scales, shapes, 3, 2, 5, margin)
    want = _brute(raw, seg, scales, shapes, 3, 2, 5, margin)
    for lvl, (a, b) in enumerate(zip(got, want)):
        assert a.shape == b.shape and a.dtype == torch.bool
        assert torch.equal(a, b), f"level {lvl}"
    hidden0 = sum(int(m[0].sum()) for m in got)
    hidden1 = sum(int(m[1].sum()) for m in got)
    if margin == 150.0:
        assert hidden0 > 0 and hidden1 == 0  # the 2 m box hides, the 2.9 m one is within the margin
    if margin == 1500.0:
        assert hidden0 == 0  # 1000 mm nearer is not enough


def test_no_person_hides_nothing_and_bad_input_is_refused():
    raw, seg = _scene(torch.float32)
    scales = torch.tensor([4.0], dtype=torch.float64)
    assert bool(occluder_masks(raw, seg, scales, [(12, 14)], 3, 3, 5, 150.0)[0][0].any())
    empty = occluder_masks(raw, torch.zeros_like(seg), scales, [(12, 14)], 3, 3, 5, 150.0)
    assert not bool(empty[0].any())
    with pytest.raises(ValueError, match="occluder_depth"):
        occluder_masks(raw[..., :30], seg, scales, [(12, 14)], 3, 3, 5, 150.0)
    with pytest.raises(ValueError, match="margin"):
        occluder_masks(raw, seg, scales, [(12, 14)], 3, 3, 5, -1.0)
    with pytest.raises(ValueError, match="occluder_depth"):
        occluder_masks(-raw, seg, scales, [(12, 14)], 3, 3, 5, 150.0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("quantile", [0.5, 0.9, 1.0])
def test_raise_occluded_is_max_with_the_ranked_floor(dtype, quantile):
    g = torch.Generator().manual_seed(7)
    B, P, T, R, C = 2, 3, 2, 9, 11
    resp = torch.randn(B, P, T, R, C, generator=g, dtype=torch.float64).to(dtype)
    resp[..., 7:, 6:] = float("-inf")  # outside the levels
    hidden = torch.rand(B, R, C, generator=g) > 0.6
    hidden[1] = False  # a frame without an occluder
    parts = torch.tensor([True, False, True])
    before = resp.clone()
    out = raise_occluded(resp, hidden, quantile, parts)
    assert out is resp  # in place
    for b in range(B):
        for p in range(P):
            for t in range(T):
                x = before[b, p, t]
                fin = x[torch.isfinite(x)].sort().values
                floor = fin[min(max(math.ceil(quantile * fin.numel()), 1), fin.numel()) - 1]
                want = x.clone()
                if parts[p] and b == 0:
                    want[hidden[b]] = torch.maximum(x[hidden[b]], floor)
                assert torch.equal(resp[b, p, t], want), (b, p, t)
    assert not torch.equal(resp, before)
    with pytest.raises(ValueError, match="quantile"):
        raise_occluded(resp, hidden, 0.0)
    with pytest.raises(ValueError, match="hidden"):
        raise_occluded(resp, hidden[:, :5], 0.9)


def _frame(dtype):
    g = torch.Generator().manual_seed(1)
    rgb = (torch.rand(1, 3, 96, 80, generator=g, dtype=torch.float64) * 255).to(dtype)
    seg = torch.zeros(1, 1, 96, 80, dtype=dtype)
    seg[..., 10:60, 25:50] = 2500.0  # the person above a counter
    raw = torch.full((1, 1, 96, 80), 4000.0, dtype=dtype)
    raw[..., 10:60, 25:50] = 2500.0
    raw[..., 60:, :] = 1500.0  # the counter's front, removed by MSER
    return rgb, seg, raw


def _feet_hidden(det, raw, seg, margin=150.0):
    """How many of a detection's feet (parts 8, 9 of dpm10) lie on the occluder."""
    n = 0
    for bx in det.boxes[8:].tolist():
        u, v = math.floor((bx[0] + bx[2]) / 2 + 0.5), math.floor((bx[1] + bx[3]) / 2 + 0.5)
        if 0 <= u < 80 and 0 <= v < 96:
            n += float(seg[0, 0, v, u]) == 0 and 0 < float(raw[0, 0, v, u]) < 2500.0 - margin
    return n


@pytest.mark.parametrize("dtype", DTYPES)
def test_detection_places_hidden_feet_on_the_occluder(dtype):
    est = build_estimator("dpm10", features="hog_rgbd").to(dtype)
    with torch.no_grad():  # random templates (a new model's are zeros: every pose would tie)
        g = torch.Generator().manual_seed(2)
        est.mixture.filters.copy_(torch.randn(est.mixture.filters.shape, generator=g, dtype=torch.float64) * 0.1)
    rgb, seg, raw = _frame(dtype)
    base = est.detect(rgb, seg, -1e9, nms=False, occluder_depth=raw)[0]  # off by default
    assert est.occluded_floor == 0.0
    assert est.set_occluded(1.0, ["LEFT_FOOT", "RIGHT_FOOT"]) == ("left_foot", "right_foot")
    raised = est.detect(rgb, seg, -1e9, nms=False, occluder_depth=raw)[0]
    # raising part scores can only raise the max-sum: the best pose scores at least as well
    assert raised[0].score >= base[0].score - 1e-4 * abs(base[0].score)
    # with the floor at each foot's own best response the feet go behind the counter (none did)
    assert sum(_feet_hidden(d, raw, seg) for d in raised[:20]) > sum(_feet_hidden(d, raw, seg) for d in base[:20])
    # without an occluder in the raw depth nothing changes, bit for bit
    same = est.detect(rgb, seg, -1e9, nms=False, occluder_depth=seg)[0]
    assert [d.score for d in same] == [d.score for d in base]
    assert all(torch.equal(a.boxes, b.boxes) for a, b in zip(same, base))
    est.occluded_floor = 0.0
    again = est.detect(rgb, seg, -1e9, nms=False, occluder_depth=raw)[0]
    assert [d.score for d in again] == [d.score for d in base]


def test_occluded_settings_are_checked():
    est = build_estimator("dpm10", features="hog_rgbd")
    with pytest.raises(ValueError, match="occluded_floor"):
        est.occluded_floor = 1.5
    with pytest.raises(ValueError, match="occluded_margin"):
        est.occluded_margin = -1.0
    with pytest.raises(ValueError, match="occluded_parts.*left_knee"):
        est.occluded_parts = ["left_knee"]
    assert est.set_occluded(0.9, ["LEFT_KNEE"]) == ()  # from kinematics: no part, so off
    assert est.occluded_floor == 0.0
    assert est.set_occluded(0.8, None, 200.0) is None
    assert est.occluded_floor == 0.8 and est.occluded_parts is None and est.occluded_margin == 200.0


def test_eval_config_holds_the_measured_setting():
    """configs/eval.yaml names the module's measured floor, margin and joints (the floor on by default)."""
    import yaml

    from dpm4d_torch.inference.occluded_parts import OCCLUDED_FLOOR, OCCLUDED_JOINTS, OCCLUDED_MARGIN
    from dpm4d_torch.paths import config_dir

    ev = yaml.safe_load((config_dir() / "eval.yaml").read_text())["eval"]
    assert ev["occluded_floor"] == OCCLUDED_FLOOR
    assert ev["occluded_margin"] == OCCLUDED_MARGIN and tuple(ev["occluded_joints"]) == OCCLUDED_JOINTS
