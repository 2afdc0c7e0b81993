"""Tests of dpm4d_torch.evaluation.metrics: hand-computed cases and naive-loop oracles."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.evaluation import metrics as M

DTYPES = (torch.float32, torch.float64)
NAN = float("nan")


def T(x, dtype):
    return torch.tensor(x, dtype=dtype)


# ----------------------------------------------------------------------------------------
# naive oracles, written straight from the docstrings, one item at a time
# ----------------------------------------------------------------------------------------
def naive_pck(pred, gt, boxes, alpha, vis):
    N, J = len(gt), len(gt[0])
    out = []
    for j in range(J):
        hit = cnt = 0
        for n in range(N):
            if not vis[n][j]:
                continue
            x1, y1, x2, y2 = boxes[n]
            thr = alpha * max(x2 - x1, y2 - y1)
            cnt += 1
            px, py = pred[n][j]
            if math.isfinite(px) and math.isfinite(py) and math.dist(pred[n][j], gt[n][j]) <= thr:
                hit += 1
        out.append(100.0 * hit / cnt if cnt else NAN)
    return out


def naive_voc_ap(rec, prec):
    mrec = [0.0] + list(rec) + [1.0]
    mpre = [0.0] + list(prec) + [0.0]
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    return sum((mrec[i + 1] - mrec[i]) * mpre[i + 1] for i in range(len(mrec) - 1) if mrec[i + 1] != mrec[i])


def naive_apk(dets, scores, gt, boxes, alpha, vis):
    """Lists per image: dets[i][d][j] = (x, y), gt[i][g][j], boxes[i][g], vis[i][g][j]."""
    J = len(gt[0][0]) if gt[0] else len(dets[0][0])
    pool = []  # (score, image, det) in input order
    for i, ds in enumerate(dets):
        for d in range(len(ds)):
            pool.append((scores[i][d], i, d))
    pool.sort(key=lambda t: -t[0])  # stable

    def fin(p):
        return all(math.isfinite(c) for c in p)

    def nearest(i, d):
        best, bestm = -1, math.inf
        for g in range(len(gt[i])):
            ds = [math.dist(dets[i][d][j], gt[i][g][j]) for j in range(J) if fin(dets[i][d][j]) and vis[i][g][j]]
            if ds and sum(ds) / len(ds) < bestm:
                best, bestm = g, sum(ds) / len(ds)
        return best

    out = []
    for j in range(J):
        npos = sum(vis[i][g][j] for i in range(len(gt)) for g in range(len(gt[i])))
        claimed = set()
        tps = []
        for _, i, d in pool:
            p = dets[i][d][j]
            if not fin(p):
                continue
            g = nearest(i, d)
            if g >= 0 and not vis[i][g][j]:
                continue  # ignored
            if g < 0:
                tps.append(0)
                continue
            x1, y1, x2, y2 = boxes[i][g]
            ok = math.dist(p, gt[i][g][j]) <= alpha * max(x2 - x1, y2 - y1)
            if ok and (i, g) not in claimed:
                claimed.add((i, g))
                tps.append(1)
            else:
                tps.append(0)
        if npos == 0:
            out.append(NAN)
            continue
        ctp = cfp = 0
        rec, prec = [], []
        for t in tps:
            ctp += t
            cfp += 1 - t
            rec.append(ctp / npos)
            prec.append(ctp / (ctp + cfp))
        out.append(100.0 * naive_voc_ap(rec, prec) if tps else 0.0)
    return out


def _close(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (math.isnan(x) and math.isnan(y)) or abs(x - y) < 1e-9, (a, b)


# ----------------------------------------------------------------------------------------
# boxes, top detection
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", DTYPES)
class TestBoxes:
    def test_tight_boxes(self, dtype):
        p = T([[[3, 4], [10, -2], [5, 30]], [[1, 1], [NAN, 0], [2, 5]]], dtype)
        v = torch.tensor([[True, True, False], [True, True, True]])
        b = M.tight_boxes(p, v)
        assert b.dtype == torch.float64
        assert b.tolist() == [[3, -2, 10, 4], [1, 1, 2, 5]]
        assert M.box_scale(b).tolist() == [7, 4]  # max(x2 - x1, y2 - y1)
        assert torch.isnan(M.tight_boxes(p, torch.zeros(2, 3, dtype=torch.bool))).all()

    def test_select_top_detection(self, dtype):
        box = T([0, 0, 10, 10], dtype)
        dets = T(
            [
                [[20, 20], [30, 30]],  # best score, outside the box
                [[5, 5], [15, 15]],  # overlaps
                [[10, 0], [12, 5]],  # touches the edge only: no positive area
                [[1, 1], [2, 2]],  # overlaps, same score as det 1
            ],
            dtype,
        )
        s = T([3.0, 2.0, 2.5, 2.0], dtype)
        assert M.select_top_detection(dets, s, box) == 1  # tie with 3: lower index
        assert M.select_top_detection(dets[[0, 2]], s[[0, 2]], box) == -1
        assert M.select_top_detection(dets[:0], s[:0], box) == -1


# ----------------------------------------------------------------------------------------
# PCK
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", DTYPES)
class TestPCK:
    # image 0: truth (0,0) (10,0) (0,20): tight box 10 x 20, max(h, w) = 20
    #   pred (1,1): d = 1.41; (10,3): d = 3; (0,22): d = 2 (exactly on the alpha = 0.1 bound)
    # image 1: truth (0,0) [invisible] (40,0) (0,10): box (visible joints) 40 x 10 -> 40
    #   pred (5,0): not counted; (40,4): d = 4 (on the bound); NaN: a miss
    GT = [[[0, 0], [10, 0], [0, 20]], [[0, 0], [40, 0], [0, 10]]]
    PR = [[[1, 1], [10, 3], [0, 22]], [[5, 0], [40, 4], [NAN, 0]]]
    VIS = [[True, True, True], [False, True, True]]

    def test_hand_computed(self, dtype):
        gt, pr, vis = T(self.GT, dtype), T(self.PR, dtype), torch.tensor(self.VIS)
        # alpha 0.1 (bounds 2 and 4): joint 0: 1/1; joint 1: 0 + 1 of 2; joint 2: 1 + 0 of 2
        assert M.pck(pr, gt, None, 0.1, vis).tolist() == [100.0, 50.0, 50.0]
        # alpha 0.2 (bounds 4 and 8): joint 1 of image 0 (d = 3) now a hit
        assert M.pck(pr, gt, None, 0.2, vis).tolist() == [100.0, 100.0, 50.0]
        # explicit boxes: image 0 with a 5 x 5 box -> bound 0.5, every image-0 joint a miss
        boxes = T([[0, 0, 5, 5], [0, 0, 40, 10]], dtype)
        assert M.pck(pr, gt, boxes, 0.1, vis).tolist() == [0.0, 50.0, 0.0]
        # all visible: joint 0 of image 1 (d = 5 > 4) a miss
        assert M.pck(pr, gt, None, 0.1).tolist() == [50.0, 50.0, 50.0]

    def test_never_counted_is_nan(self, dtype):
        gt, pr = T(self.GT, dtype), T(self.PR, dtype)
        vis = torch.tensor([[False, True, True], [False, True, True]])
        assert math.isnan(M.pck(pr, gt, None, 0.1, vis)[0])

    def test_naive(self, dtype):
        g = torch.Generator().manual_seed(0)
        gt = (torch.rand(30, 15, 2, generator=g, dtype=torch.float64) * 200).round().to(dtype)
        pr = (gt.double() + torch.randn(30, 15, 2, generator=g, dtype=torch.float64) * 8).round().to(dtype)
        pr[3, 4] = NAN
        vis = torch.rand(30, 15, generator=g) > 0.2
        boxes = M.tight_boxes(gt, vis)
        for a in (0.1, 0.2):
            want = naive_pck(pr.double().tolist(), gt.double().tolist(), boxes.tolist(), a, vis.tolist())
            _close(M.pck(pr, gt, None, a, vis).tolist(), want)

    def test_errors(self, dtype):
        gt = torch.zeros(2, 3, 2, dtype=dtype)
        with pytest.raises(ValueError, match="pred"):
            M.pck(torch.zeros(2, 4, 2, dtype=dtype), gt)
        with pytest.raises(ValueError, match="boxes"):
            M.pck(gt, gt, torch.zeros(3, 4, dtype=dtype))
        with pytest.raises(ValueError, match="visible"):
            M.pck(gt, gt, None, 0.1, torch.ones(2, 3))
        with pytest.raises(ValueError, match="alpha"):
            M.pck(gt, gt, None, 0.0)


# ----------------------------------------------------------------------------------------
# APK
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", DTYPES)
class TestAPK:
    def one(self, dtype, dets, scores):
        """One image, one person with its single joint at (0, 0), box 10 x 10 (bound 1)."""
        return M.apk([T(dets, dtype)], [T(scores, dtype)], [T([[[0, 0]]], dtype)], [T([[0, 0, 10, 10]], dtype)], 0.1)

    def test_claims(self, dtype):
        # ranked: (0.5,0) TP claims the joint; (0,0) FP (claimed); (5,5) FP.
        # precision 1, 1/2, 1/3 at recall 1, 1, 1 -> AP = 1
        assert self.one(dtype, [[[0.5, 0]], [[0, 0]], [[5, 5]]], [0.9, 0.8, 0.7]).tolist() == [100.0]

    def test_order_and_envelope(self, dtype):
        # FP then TP: precision 0, 1/2 at recall 0, 1 -> envelope 1/2 over recall 0..1
        assert self.one(dtype, [[[5, 5]], [[0, 0]]], [0.9, 0.8]).tolist() == [50.0]

    def test_ties(self, dtype):
        # equal scores keep the input order (stable sort)
        assert self.one(dtype, [[[5, 5]], [[0, 0]]], [0.8, 0.8]).tolist() == [50.0]
        assert self.one(dtype, [[[0, 0]], [[5, 5]]], [0.8, 0.8]).tolist() == [100.0]

    def test_two_people_nearer_person(self, dtype):
        # people P0 (0,0) (0,10), P1 (100,0) (100,10); tight boxes 0 x 10 -> bound 1
        gt = T([[[0, 0], [0, 10]], [[100, 0], [100, 10]]], dtype)
        dets = T(
            [
                [[99.5, 0], [100, 10.5]],  # nearest P1: both joints TP
                [[0, 0], [50, 50]],  # nearest P0 (mean 32.0 vs 82.0): joint 0 TP, joint 1 FP
                [[0.5, 0], [100, 10]],  # nearest P1 (mean 49.75 vs 50.25): joint 0 FP, though
                # it is within the bound of P0's joint 0 (matched to the nearer person)
            ],
            dtype,
        )
        s = T([3.0, 2.0, 1.0], dtype)
        curves = M.precision_recall([dets], [s], [gt], None, 0.1)
        # joint 0: TP TP FP -> precision 1 1 2/3, recall 1/2 1 1 -> AP 1
        # joint 1: TP FP FP(claimed by det 0) -> precision 1 1/2 1/3, recall 1/2 -> AP 1/2
        assert [c.ap for c in curves] == [100.0, 50.0]
        assert curves[0].recall.tolist() == [0.5, 1.0, 1.0]
        torch.testing.assert_close(curves[1].precision, torch.tensor([1, 1 / 2, 1 / 3], dtype=torch.float64))
        assert curves[0].positives == 2

    def test_invisible_truth_is_ignored(self, dtype):
        # image 0: joint 1 invisible; its detection (best score) is ignored for joint 1,
        # not a false positive. image 1: joint 1 visible and found.
        gt = T([[[0, 0], [0, 10]], [[0, 0], [0, 10]]], dtype)
        vis = torch.tensor([[True, False], [True, True]])
        dets = [T([[[0, 0], [30, 30]]], dtype), T([[[0, 0], [0, 10]]], dtype)]
        s = [T([2.0], dtype), T([1.0], dtype)]
        # joint 0: TP, TP -> 100; joint 1: only image 1's TP, of 1 true joint -> 100
        # (it would be 50 if the ignored detection counted as a FP)
        assert M.apk(dets, s, gt, None, 0.1, vis).tolist() == [100.0, 100.0]
        # all visible: joint 1: FP, TP of 2 true joints: precision 0, 1/2 at recall 0, 1/2 -> 25
        assert M.apk(dets, s, gt, None, 0.1).tolist() == [100.0, 25.0]

    def test_missing_joint_and_empty_images(self, dtype):
        gt = [T([[[0, 0], [0, 10]]], dtype), torch.zeros(0, 2, 2, dtype=dtype)]
        dets = [T([[[0, 0], [NAN, NAN]]], dtype), T([[[0, 0], [0, 10]]], dtype)]
        s = [T([1.0], dtype), T([2.0], dtype)]
        # image 1 has nobody: its (better) detection is a FP for both joints.
        # joint 0: FP, TP -> AP 1/2; joint 1: FP only (image 0 proposes none) -> AP 0
        assert M.apk(dets, s, gt, None, 0.1).tolist() == [50.0, 0.0]

    def test_tensor_form(self, dtype):
        # (N, J, 2) truth = one person per image; boxes (N, 4)
        gt = T([[[0, 0]], [[50, 50]]], dtype)
        dets = [T([[[0.5, 0]]], dtype), T([[[60, 60]]], dtype)]
        s = [T([1.0], dtype), T([2.0], dtype)]
        boxes = T([[0, 0, 10, 10], [40, 40, 60, 60]], dtype)
        # ranked: image 1 (d = 14.1 > 2) FP, image 0 TP: precision 0, 1/2 at recall 0, 1/2
        # (2 true joints) -> AP = 1/2 * 1/2
        assert M.apk(dets, s, gt, boxes, 0.1).tolist() == [25.0]
        # alpha 0.8: bound 16 for image 1 -> TP, TP
        assert M.apk(dets, s, gt, boxes, 0.8).tolist() == [100.0]

    def test_naive(self, dtype):
        g = torch.Generator().manual_seed(3)
        dets, scores, gts, boxes, vis = [], [], [], [], []
        J = 4
        for i in range(12):
            G = int(torch.randint(0, 3, (1,), generator=g))
            D = int(torch.randint(0, 5, (1,), generator=g))
            gt = (torch.rand(G, J, 2, generator=g, dtype=torch.float64) * 100).round()
            idx = torch.randint(0, max(G, 1), (D,), generator=g)
            base = gt[idx] if G else torch.rand(D, J, 2, generator=g, dtype=torch.float64) * 100
            d = (base + torch.randn(D, J, 2, generator=g, dtype=torch.float64) * 6).round()
            if D:
                d[0, 1] = NAN
            v = torch.rand(G, J, generator=g) > 0.25
            dets.append(d.to(dtype))
            scores.append((torch.rand(D, generator=g) * 4).floor().to(dtype))  # many ties
            gts.append(gt.to(dtype))
            vis.append(v)
            boxes.append(M.tight_boxes(gt, v) if G else torch.zeros(0, 4, dtype=torch.float64))
        for a in (0.1, 0.2):
            want = naive_apk(
                [d.double().tolist() for d in dets],
                [s.double().tolist() for s in scores],
                [x.double().tolist() for x in gts],
                [b.tolist() for b in boxes],
                a,
                [v.tolist() for v in vis],
            )
            got = M.apk(dets, scores, gts, None, a, vis).tolist()
            _close(got, want)
            assert any(0 < x < 100 for x in got)

    def test_errors(self, dtype):
        gt = [T([[[0, 0]]], dtype)]
        with pytest.raises(ValueError, match="scores"):
            M.apk([T([[[0, 0]]], dtype)], [T([1.0, 2.0], dtype)], gt)
        with pytest.raises(ValueError, match="scores"):
            M.apk([T([[[0, 0]]], dtype)], [], gt)
        with pytest.raises(ValueError, match=r"dets\[0\]"):
            M.apk([T([[[0, 0, 0]]], dtype)], [T([1.0], dtype)], gt)
        with pytest.raises(ValueError, match="gt_boxes"):
            M.apk([T([[[0, 0]]], dtype)], [T([1.0], dtype)], gt, [T([[0, 0, 1, 1], [0, 0, 1, 1]], dtype)])


class TestVocAp:
    def test_hand(self):
        # recall 0.5, 0.5, 1 with precision 1, 0.5, 2/3: envelope 1 on [0, .5], 2/3 on [.5, 1]
        r = torch.tensor([0.5, 0.5, 1.0], dtype=torch.float64)
        p = torch.tensor([1.0, 0.5, 2 / 3], dtype=torch.float64)
        assert M.voc_ap(r, p) == pytest.approx(0.5 + 0.5 * 2 / 3, abs=1e-15)
        assert M.voc_ap(r, p) == pytest.approx(naive_voc_ap(r.tolist(), p.tolist()), abs=1e-15)
        assert M.voc_ap(r[:0], p[:0]) == 0.0


# ----------------------------------------------------------------------------------------
# errors and grouping
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", DTYPES)
class TestJointErrors:
    def test_hand_computed(self, dtype):
        # joint 0: distances 5 (3-4-5) and 13 (5-12-13) -> 9; joint 1: 0 and NaN pred -> 0;
        # joint 2: invisible in frame 0, distance 2 in frame 1 -> 2
        gt = T([[[0, 0, 0], [1, 1, 1], [9, 9, 9]], [[0, 0, 0], [1, 1, 1], [0, 0, 0]]], dtype)
        pr = T([[[3, 4, 0], [1, 1, 1], [0, 0, 0]], [[0, 5, 12], [NAN, 1, 1], [0, 0, 2]]], dtype)
        vis = torch.tensor([[True, True, False], [True, True, True]])
        e = M.joint_errors(pr, gt, vis)
        assert e.dtype == torch.float64 and e.tolist() == [9.0, 0.0, 2.0]
        e2 = M.joint_errors(pr[:1, :2, :2], gt[:1, :2, :2])  # 2-D pixels
        assert e2.tolist() == [5.0, 0.0]

    def test_nothing_counted(self, dtype):
        gt = torch.zeros(1, 2, 2, dtype=dtype)
        pr = T([[[NAN, 0], [1, 0]]], dtype)
        e = M.joint_errors(pr, gt)
        assert math.isnan(e[0]) and e[1] == 1.0


@pytest.mark.parametrize("dtype", DTYPES)
class TestJointCoverage:
    def test_hand_computed(self, dtype):
        # joint 0: both given -> 100; joint 1: one of two NaN (any coordinate) -> 50;
        # joint 2: NaN where it is not counted, given where it is -> 100; joint 3: truth NaN
        # in frame 0 (not counted), prediction NaN in frame 1 -> 0
        gt = T([[[0, 0], [1, 1], [2, 2], [NAN, 0]], [[0, 0], [1, 1], [2, 2], [3, 3]]], dtype)
        pr = T([[[5, 5], [NAN, 1], [NAN, NAN], [3, 3]], [[0, 0], [1, 1], [2, 2], [NAN, NAN]]], dtype)
        vis = torch.tensor([[True, True, False, True], [True, True, True, True]])
        c = M.joint_coverage(pr, gt, vis)
        assert c.dtype == torch.float64 and c.tolist() == [100.0, 50.0, 100.0, 0.0]
        # the errors average over the given joints only: the 50 % is what they do not show
        assert M.joint_errors(pr, gt, vis)[1] == 0.0

    def test_nothing_counted(self, dtype):
        gt = T([[[NAN, NAN], [0, 0]]], dtype)
        c = M.joint_coverage(torch.zeros(1, 2, 2, dtype=dtype), gt, torch.tensor([[True, False]]))
        assert math.isnan(c[0]) and math.isnan(c[1])

    def test_bad_shapes_named(self, dtype):
        with pytest.raises(ValueError, match="pred"):
            M.joint_coverage(torch.zeros(1, 3, 2, dtype=dtype), torch.zeros(1, 2, 2, dtype=dtype))


class TestGroupJoints:
    def test_paper_table2(self):
        # Table 2, "DPM": head 100, shoulder 100, wrist 78.04, hip 100, ankle 100 -> mean 95.60
        from dpm4d_torch.model.skeleton import load_joint_set

        cols = {"head": 100, "shoulder": 100, "wrist": 78.04, "hip": 100, "ankle": 100, "elbow": 60, "knee": 90}
        js = load_joint_set("cad60")
        v = torch.tensor([cols.get(g, NAN) if g else 12345.0 for g in js.groups], dtype=torch.float64)
        out = M.group_joints(v)
        assert out["mean"] == pytest.approx(95.608) and round(out["mean"] - 0.005, 2) == 95.60
        assert out["mean_all"] == pytest.approx((100 * 4 + 78.04 + 60 + 90) / 7)
        assert set(out) == set(M.GROUPS) | {"mean", "mean_all"}

    def test_left_right_and_nan(self):
        # PARSE order: r ankle, r knee, r hip, l hip, l knee, l ankle, r wrist, r elbow,
        # r shoulder, l shoulder, l elbow, l wrist, neck, head top
        v = torch.tensor([80, 1, 2, 4, 3, 90, 10, 20, NAN, 50, 40, 30, 999, 7], dtype=torch.float64)
        out = M.group_joints(v, "parse")
        assert out["ankle"] == 85 and out["hip"] == 3 and out["knee"] == 2
        assert out["wrist"] == 20 and out["elbow"] == 30 and out["shoulder"] == 50  # NaN left out
        assert out["head"] == 7
        assert out["mean"] == (7 + 50 + 20 + 3 + 85) / 5
        v[[8, 9]] = NAN  # no shoulder at all
        out = M.group_joints(v.tolist(), "parse")
        assert math.isnan(out["shoulder"]) and math.isnan(out["mean"]) and math.isnan(out["mean_all"])

    def test_errors(self):
        with pytest.raises(ValueError, match="joint_set"):
            M.group_joints(torch.zeros(13, dtype=torch.float64))
        with pytest.raises(ValueError, match="parse"):
            M.group_joints(torch.zeros(15, dtype=torch.float64), "parse")
