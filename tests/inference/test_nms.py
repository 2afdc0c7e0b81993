"""Tests of dpm4d_torch.inference.nms: hand-computed cases and a naive per-row oracle."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.inference.nms import VARIANT_CAPS, nms, part_overlaps

DTYPES = (torch.float32, torch.float64)
VARIANTS = ("v1.4", "v1.3")


def naive_nms(boxes, scores, overlap, variant):
    """Straight from fmp-reference.md "NMS", one row at a time, in Python floats.

    boxes: list of rows, each a list of P [x1, y1, x2, y2]; scores: list of floats.
    """
    n = len(scores)
    cap = 10_000 if variant == "v1.4" else 1_000
    idx = list(range(n))
    if n > cap:  # keep the best `cap` (stable: equal scores keep the lower index)
        idx = sorted(idx, key=lambda i: -scores[i])[:cap]

    def area(b):
        return (b[2] - b[0] + 1) * (b[3] - b[1] + 1)

    def inter(a, b):
        w = min(a[2], b[2]) - max(a[0], b[0]) + 1
        h = min(a[3], b[3]) - max(a[1], b[1]) + 1
        return max(w, 0) * max(h, 0)

    picks = []
    if variant == "v1.4":
        rem = sorted(idx, key=lambda i: -scores[i])  # descending, stable
        while rem:
            i = rem.pop(0)
            picks.append(i)
            keep = []
            for j in rem:
                o = max(inter(bi, bj) / area(bj) for bi, bj in zip(boxes[i], boxes[j]))
                if not o > overlap:
                    keep.append(j)
            rem = keep
    else:
        def with_enclosing(row):
            enc = [min(b[0] for b in row), min(b[1] for b in row), max(b[2] for b in row), max(b[3] for b in row)]
            return list(row) + [enc]

        ext = {i: with_enclosing(boxes[i]) for i in idx}
        rem = sorted(idx, key=lambda i: scores[i])  # ascending, stable
        while rem:
            i = rem.pop()  # the last
            picks.append(i)
            keep = []
            for j in rem:
                o = max(inter(bi, bj) / area(bi) for bi, bj in zip(ext[i], ext[j]))
                if not o > overlap:
                    keep.append(j)
            rem = keep
    return picks


def _t(rows, dtype):
    return torch.tensor(rows, dtype=dtype)


def _random_case(n, p, seed, dtype, ties=True):
    """Boxes on a quarter-pixel grid (exact in float32), scores with deliberate ties."""
    g = torch.Generator().manual_seed(seed)
    xy = (torch.rand(n, p, 2, generator=g) * 80 * 4).round() / 4
    wh = (torch.rand(n, p, 2, generator=g) * 30 * 4).round() / 4 + 1
    boxes = torch.cat((xy, xy + wh), dim=-1).to(dtype)
    scores = (torch.rand(n, generator=g) * (8 if ties else 1e6)).floor().to(dtype) / 4
    return boxes, scores


@pytest.mark.parametrize("dtype", DTYPES)
class TestHandComputed:
    def test_doc_example(self, dtype):
        b = _t([[[0, 0, 9, 9]], [[1, 1, 10, 10]], [[50, 50, 59, 59]]], dtype)
        # pick 1 (0.9); 0 overlaps it by 9*9/100 = 0.81 > 0.1; 2 is apart
        assert nms(b, _t([0.5, 0.9, 0.1], dtype), 0.1).tolist() == [1, 2]

    def test_which_area_divides(self, dtype):
        # A = 10x10 (area 100) inside B = 20x20 (area 400); intersection 100.
        b = _t([[[0, 0, 9, 9]], [[0, 0, 19, 19]]], dtype)
        # A picked first. v1.4: 100 / area(B) = 0.25 <= 0.3 keeps B; v1.3: 100 / area(A) = 1.
        s = _t([0.9, 0.5], dtype)
        assert nms(b, s, 0.3, "v1.4").tolist() == [0, 1]
        assert nms(b, s, 0.3, "v1.3").tolist() == [0]
        # B picked first: v1.4: 100 / area(A) = 1 suppresses A; v1.3: 100 / area(B) = 0.25.
        s = _t([0.5, 0.9], dtype)
        assert nms(b, s, 0.3, "v1.4").tolist() == [1]
        assert nms(b, s, 0.3, "v1.3").tolist() == [1, 0]

    def test_ties(self, dtype):
        # identical boxes, equal scores: v1.4 (descending, first) picks index 0,
        # v1.3 (ascending, last) picks index 2
        b = _t([[[0, 0, 9, 9]]] * 3, dtype)
        s = _t([1.0, 1.0, 1.0], dtype)
        assert nms(b, s, 0.5, "v1.4").tolist() == [0]
        assert nms(b, s, 0.5, "v1.3").tolist() == [2]

    def test_threshold_is_strict(self, dtype):
        # B shifted by 5 px: intersection 5 x 10 = 50, area 100 -> overlap exactly 0.5
        b = _t([[[0, 0, 9, 9]], [[5, 0, 14, 9]]], dtype)
        s = _t([2.0, 1.0], dtype)
        for v in VARIANTS:
            assert nms(b, s, 0.5, v).tolist() == [0, 1]
            assert nms(b, s, 0.49, v).tolist() == [0]

    def test_plus_one_areas(self, dtype):
        # single-pixel boxes: area 1 (inclusive pixels), intersection 1 -> overlap 1;
        # touching boxes [0, 9] and [10, 19] share no pixel -> 0, [0, 9] and [9, 18] share a column
        b = _t([[[3, 3, 3, 3]], [[3, 3, 3, 3]]], dtype)
        assert nms(b, _t([1.0, 0.0], dtype), 0.9).tolist() == [0]
        b = _t([[[0, 0, 9, 9]], [[10, 0, 19, 9]], [[9, 0, 18, 9]]], dtype)
        o = part_overlaps(b[0], b[1:], "v1.4")
        assert o.dtype == torch.float64 and o.tolist() == [0.0, 10 / 100]

    def test_max_over_parts(self, dtype):
        # two parts: the first parts overlap by 0.2, the second by 0.6 -> overlap 0.6
        a = [[0, 0, 9, 9], [100, 100, 109, 109]]
        b = [[8, 0, 17, 9], [104, 100, 113, 109]]
        o = part_overlaps(_t(a, dtype), _t([b], dtype), "v1.4")
        assert o.tolist() == [pytest.approx(0.6, abs=0)] or o.tolist() == [6 / 10]
        s = _t([1.0, 0.5], dtype)
        assert nms(_t([a, b], dtype), s, 0.5).tolist() == [0]
        assert nms(_t([a, b], dtype), s, 0.6).tolist() == [0, 1]

    def test_enclosing_box_v13(self, dtype):
        # parts pairwise disjoint, but both enclosing boxes are [0, 0, 109, 109]
        a = [[0, 0, 9, 9], [100, 100, 109, 109]]
        b = [[100, 0, 109, 9], [0, 100, 9, 109]]
        s = _t([1.0, 0.5], dtype)
        assert nms(_t([a, b], dtype), s, 0.1, "v1.4").tolist() == [0, 1]
        assert nms(_t([a, b], dtype), s, 0.1, "v1.3").tolist() == [0]

    def test_empty(self, dtype):
        k = nms(torch.zeros(0, 3, 4, dtype=dtype), torch.zeros(0, dtype=dtype), 0.1)
        assert k.dtype == torch.long and k.shape == (0,)


class TestCaps:
    """cap + 3 detections: cap of them are one identical box, 3 are far apart and disjoint.

    Without the cap the picks would be the best of the identical boxes plus the 3 apart;
    the cap keeps the best `cap` rows only, so which of the 3 survive tells the rule.
    """

    @staticmethod
    def _case(cap):
        n = cap + 3
        boxes = torch.zeros(n, 2, 4, dtype=torch.float64)
        boxes[:, :, 2:] = 9.0
        for r, i in enumerate((5, 6, 7)):  # the 3 apart, disjoint from all and each other
            boxes[i] += 1000.0 * (r + 1)
        return n, boxes

    @pytest.mark.parametrize("variant", VARIANTS)
    def test_cap(self, variant):
        cap = VARIANT_CAPS[variant]
        assert cap == {"v1.4": 10_000, "v1.3": 1_000}[variant]
        n, boxes = self._case(cap)
        scores = torch.arange(n, dtype=torch.float64) + 10
        # below the cap (drop 2 of the identical rows): all 3 apart survive
        keep = nms(boxes[2:], scores[2:], 0.1, variant)
        assert sorted(keep.tolist()) == [3, 4, 5, n - 3]
        # rows 5, 6, 7 get the 3 lowest scores: the cap drops exactly them
        scores[5:8] = torch.tensor([3.0, 2.0, 1.0])
        assert nms(boxes, scores, 0.1, variant).tolist() == [n - 1]
        # row 6 is the best: it and the best identical row are picked, 5 and 7 capped away
        scores[6] = 1e6
        assert nms(boxes, scores, 0.1, variant).tolist() == [6, n - 1]

    @pytest.mark.parametrize("variant", VARIANTS)
    def test_cap_ties(self, variant):
        # all scores equal: the cap keeps the LOWEST indices (stable), so rows 5, 6, 7
        # (disjoint) survive; the 3 highest indices are dropped.
        cap = VARIANT_CAPS[variant]
        n, boxes = self._case(cap)
        keep = nms(boxes, torch.zeros(n, dtype=torch.float64), 0.1, variant)
        if variant == "v1.4":  # descending stable: first the lowest index of the big group
            assert keep.tolist() == [0, 5, 6, 7]
        else:  # ascending stable, pick the last kept: the highest kept index, cap - 1
            assert keep.tolist() == [cap - 1, 7, 6, 5]

    def test_no_cap_below(self):
        boxes = torch.tensor([[[0.0, 0, 9, 9]], [[100.0, 0, 109, 9]]])
        assert nms(boxes, torch.tensor([0.0, 1.0]), 0.1, "v1.3").tolist() == [1, 0]

    @pytest.mark.parametrize("variant", VARIANTS)
    def test_many_picks_equal_naive(self, variant):
        # 400 disjoint-ish small boxes: many picks, several blocks of the vectorised core
        boxes, scores = _random_case(400, 2, 11, torch.float64)
        shift = boxes[..., :2] * 9  # spread the boxes out, keep their sizes
        boxes = boxes + torch.cat((shift, shift), dim=-1)
        want = naive_nms(boxes.tolist(), scores.tolist(), 0.3, variant)
        assert len(want) > 60
        assert nms(boxes, scores, 0.3, variant).tolist() == want


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("variant", VARIANTS)
class TestAgainstNaive:
    @pytest.mark.parametrize("seed,n,p", [(0, 40, 1), (1, 60, 3), (2, 80, 5), (3, 50, 26)])
    @pytest.mark.parametrize("overlap", [0.1, 0.5])
    def test_random(self, dtype, variant, seed, n, p, overlap):
        boxes, scores = _random_case(n, p, seed, dtype)
        want = naive_nms(boxes.double().tolist(), scores.double().tolist(), overlap, variant)
        got = nms(boxes, scores, overlap, variant)
        assert got.tolist() == want
        # the float32 and float64 paths agree on the same values
        assert nms(boxes.double(), scores.double(), overlap, variant).tolist() == want

    def test_non_contiguous(self, dtype, variant):
        boxes, scores = _random_case(30, 4, 7, dtype)
        bt = boxes.transpose(0, 1).contiguous().transpose(0, 1)
        assert not bt.is_contiguous()
        assert nms(bt, scores, 0.2, variant).tolist() == nms(boxes, scores, 0.2, variant).tolist()


@pytest.mark.parametrize("dtype", DTYPES)
class TestErrors:
    def test_shapes(self, dtype):
        with pytest.raises(ValueError, match="boxes"):
            nms(torch.zeros(3, 4, dtype=dtype), torch.zeros(3, dtype=dtype), 0.1)
        with pytest.raises(ValueError, match="scores"):
            nms(torch.zeros(3, 2, 4, dtype=dtype), torch.zeros(4, dtype=dtype), 0.1)
        with pytest.raises(ValueError, match="boxes"):
            nms(torch.zeros(3, 2, 5, dtype=dtype), torch.zeros(3, dtype=dtype), 0.1)

    def test_values(self, dtype):
        b, s = torch.zeros(2, 1, 4, dtype=dtype), torch.zeros(2, dtype=dtype)
        with pytest.raises(ValueError, match="variant"):
            nms(b, s, 0.1, "v2")
        with pytest.raises(ValueError, match="overlap"):
            nms(b, s, -0.1)
        s[0] = float("nan")
        with pytest.raises(ValueError, match="scores"):
            nms(b, s, 0.1)
        with pytest.raises(ValueError, match="boxes"):
            nms(b.long(), s, 0.1)


def _split(rows):
    """Reference rows (N, 5P + 2) -> part boxes (N, P, 4), scores (N,) as numpy."""
    p = (rows.shape[1] - 2) // 5
    return rows[:, : 5 * p].reshape(-1, p, 5)[:, :, :4].copy(), rows[:, -1].copy()


@pytest.mark.parametrize("dtype,overlap", [(torch.float64, 0.1)])
def test_oracle_rows_equal_naive(oracle, dtype, overlap):
    """Every root location of every level (11,377 rows, over the 10,000 cap) vs. the naive loop.

    One case only (the naive loop is slow); float32 against the naive loop: TestAgainstNaive."""
    rows = oracle["all_boxes_thresh_minus_inf"]
    assert rows.shape[0] > 10_000
    boxes, scores = _split(rows)
    # the float32 path on float32-rounded values equals the exact answer for those values
    b = torch.from_numpy(boxes).to(dtype)
    s = torch.from_numpy(scores).to(dtype)
    want = naive_nms(b.double().tolist(), s.double().tolist(), overlap, "v1.4")
    assert nms(b, s, overlap, "v1.4").tolist() == want


@pytest.mark.parametrize("variant", VARIANTS)
def test_block_size_does_not_change_picks(monkeypatch, variant):
    """The blockwise core equals the naive loop whatever its block limits."""
    import dpm4d_torch.inference.nms as N

    boxes, scores = _random_case(150, 3, 5, torch.float64)
    shift = boxes[..., :2] * 8
    boxes = boxes + torch.cat((shift, shift), dim=-1)
    want = naive_nms(boxes.tolist(), scores.tolist(), 0.2, variant)
    assert 5 < len(want) < 150
    for max_block, elements in ((1, 1 << 16), (3, 1 << 16), (64, 1 << 30), (64, 500)):
        monkeypatch.setattr(N, "_MAX_BLOCK", max_block)
        monkeypatch.setattr(N, "_BLOCK_ELEMENTS", elements)
        assert nms(boxes, scores, 0.2, variant).tolist() == want, (max_block, elements)
