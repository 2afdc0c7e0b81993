"""Tests of training.clustering: k-means restarts, tiny clusters, offsets, anchors."""

import itertools

import pytest
import torch

from dpm4d_torch.training import clustering as cl

DTYPES = [torch.float32, torch.float64]


def _naive_total_distance(x, labels, centers):
    return sum(float(((x[i] - centers[labels[i]]) ** 2).sum()) for i in range(x.shape[0]))


@pytest.mark.parametrize("dtype", DTYPES)
class TestKMeans:
    def test_recovers_separated_blobs(self, dtype):
        g = torch.Generator().manual_seed(1)
        truth = torch.tensor([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], dtype=torch.float64)
        x = torch.cat([c + 0.3 * torch.randn(20, 2, generator=g, dtype=torch.float64) for c in truth]).to(dtype)
        r = cl.kmeans(x, 3, restarts=10, min_size=3, generator=torch.Generator().manual_seed(0))
        assert r.labels.shape == (60,) and r.labels.dtype == torch.int64
        # each blob is one cluster
        for b in range(3):
            assert len(set(r.labels[20 * b: 20 * (b + 1)].tolist())) == 1
        assert len(set(r.labels.tolist())) == 3
        assert r.valid.all()
        # centres are the member means; distance matches a naive sum
        for k in range(3):
            torch.testing.assert_close(r.centers[k], x.double()[r.labels == k].mean(0))
        assert r.distance == pytest.approx(_naive_total_distance(x.double(), r.labels, r.centers), rel=1e-9)

    def test_keeps_the_best_restart(self, dtype):
        g = torch.Generator().manual_seed(3)
        x = torch.randn(40, 2, generator=g, dtype=torch.float64).to(dtype)
        one = [cl.kmeans(x, 4, restarts=1, min_size=0, generator=torch.Generator().manual_seed(s)).distance
               for s in range(8)]
        many = cl.kmeans(x, 4, restarts=30, min_size=0, generator=torch.Generator().manual_seed(0)).distance
        assert many <= min(one) + 1e-9

    def test_drops_tiny_clusters(self, dtype):
        x = torch.tensor([[0.0, 0], [0.1, 0], [0.0, 0.1], [0.1, 0.1],
                          [5.0, 5], [5.1, 5], [5.0, 5.1], [20.0, 20]], dtype=dtype)
        r = cl.kmeans(x, 3, restarts=20, min_size=3, generator=torch.Generator().manual_seed(0))
        assert int(r.valid.sum()) == 2
        assert r.valid[r.labels].all()
        assert torch.isnan(r.centers[~r.valid]).all()
        # the outlier joins the nearest kept cluster (the one around (5, 5))
        assert r.labels[7] == r.labels[4]

    def test_seeded_is_reproducible(self, dtype):
        x = torch.randn(30, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64).to(dtype)
        a = cl.kmeans(x, 5, restarts=5, generator=torch.Generator().manual_seed(9))
        b = cl.kmeans(x, 5, restarts=5, generator=torch.Generator().manual_seed(9))
        assert torch.equal(a.labels, b.labels)

    def test_errors(self, dtype):
        with pytest.raises(ValueError, match="x"):
            cl.kmeans(torch.zeros(3, dtype=dtype), 2)
        with pytest.raises(ValueError, match="k"):
            cl.kmeans(torch.zeros(3, 2, dtype=dtype), 0)


def test_round_half_away():
    x = torch.tensor([-1.5, -0.5, 0.5, 1.5, 2.4, -2.6], dtype=torch.float64)
    assert cl.round_half_away(x).tolist() == [-2.0, -1.0, 1.0, 2.0, 2.0, -3.0]


PARENTS = [-1, 0, 1, 0]


def _chain_points(dtype, n=12):
    g = torch.Generator().manual_seed(2)
    root = 50 + 10 * torch.randn(n, 2, generator=g, dtype=torch.float64)
    pts = torch.zeros(n, 4, 2, dtype=torch.float64)
    pts[:, 0] = root
    pts[:, 1] = root + torch.tensor([0.0, 20.0])
    pts[:, 2] = pts[:, 1] + torch.where(torch.arange(n)[:, None] % 2 == 0,
                                        torch.tensor([12.0, 8.0]), torch.tensor([-12.0, 8.0]))
    pts[:, 3] = root + torch.tensor([-16.0, 4.0])
    return pts.to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_part_offsets_match_naive_loop(dtype):
    pts = _chain_points(dtype)
    cell = torch.full((pts.shape[0],), 4.0, dtype=dtype)
    feats = cl.part_offsets(pts, PARENTS, cell)
    assert [f.shape for f in feats] == [(12, 4), (12, 2), (12, 2), (12, 2)]
    for n in range(12):
        for p in range(1, 4):
            want = (pts[n, p].double() - pts[n, PARENTS[p]].double()) / 4.0
            torch.testing.assert_close(feats[p][n], want)
        kids = [1, 3]
        want = torch.cat([(pts[n, c].double() - pts[n, 0].double()) / 4.0 for c in kids])
        torch.testing.assert_close(feats[0][n], want)


@pytest.mark.parametrize("dtype", DTYPES)
def test_cluster_part_types_splits_alternating_child(dtype):
    pts = _chain_points(dtype)
    pt = cl.cluster_part_types(pts, PARENTS, 4.0, num_types=2, restarts=5, min_size=0, seed=0)
    assert pt.types.shape == (12, 4)
    even, odd = pt.types[0::2, 2], pt.types[1::2, 2]
    assert len(set(even.tolist())) == 1 and len(set(odd.tolist())) == 1 and even[0] != odd[0]
    # same partition of the non-degenerate part in both dtypes
    other = cl.cluster_part_types(pts.double() if dtype == torch.float32 else pts.float(), PARENTS, 4.0,
                                  num_types=2, restarts=5, min_size=0, seed=0)
    a, b = pt.types[:, 2], other.types[:, 2]
    assert torch.equal(a, b) or torch.equal(a, 1 - b)


@pytest.mark.parametrize("dtype", DTYPES)
def test_init_anchors_naive_and_reference_rounding(dtype):
    pts = _chain_points(dtype)
    cell = 4.0
    types = cl.cluster_part_types(pts, PARENTS, cell, num_types=2, restarts=5, min_size=0).types
    pair, child = cl.init_anchors(pts, PARENTS, cell, types, 2)
    assert pair.shape == (4, 2, 2, 2) and child.shape == (4, 2, 2)
    p64 = pts.double() / cell
    for p, l, k in itertools.product(range(1, 4), range(2), range(2)):
        m = (types[:, p] == k) & (types[:, PARENTS[p]] == l)
        if m.any():
            mean = (p64[m, p] - p64[m, PARENTS[p]]).mean(0)
            # reference: 1-based anchor round(mean + 1); 0-based = that - 1
            want = torch.tensor([float(int(abs(v) + 0.5)) * (1 if v >= 0 else -1) for v in (mean + 1).tolist()],
                                dtype=torch.float64) - 1
            torch.testing.assert_close(pair[p, l, k], want)
    # part 1 is always 20 px = 5 cells below the root: anchor (0, 5)
    assert pair[1].reshape(-1, 2).tolist() == [[0.0, 5.0]] * 4
    # part 3 at -16, +4 px = (-4, 1) cells
    assert child[3, types[0, 3]].tolist() == [-4.0, 1.0]


def test_anchor_negative_half_uses_reference_rounding():
    # a mean offset of exactly -0.5 cells: reference 1-based round(0.5) = 1 -> 0-based 0,
    # whereas round(-0.5) away from zero would give -1
    pts = torch.tensor([[[0.0, 0.0], [-2.0, 0.0]], [[0.0, 0.0], [-2.0, 0.0]]], dtype=torch.float64)
    types = torch.zeros(2, 2, dtype=torch.int64)
    pair, _ = cl.init_anchors(pts, [-1, 0], 4.0, types, 1)
    assert pair[1, 0, 0].tolist() == [0.0, 0.0]


def test_cooccurrence():
    types = torch.tensor([[0, 1, 0], [1, 1, 2], [0, 0, 0]])
    co = cl.cooccurrence(types, [-1, 0, 1], 3)
    assert co.shape == (3, 3, 3)
    assert not co[0].any()
    assert co[1].nonzero().tolist() == [[0, 0], [0, 1], [1, 1]]
    assert co[2].nonzero().tolist() == [[0, 0], [1, 0], [1, 2]]


def test_parents_errors():
    with pytest.raises(ValueError, match="parents"):
        cl.part_offsets(torch.zeros(2, 3, 2), [-1, 2, 0], 1.0)
    with pytest.raises(ValueError, match="parents"):
        cl.part_offsets(torch.zeros(2, 3, 2), [-1, 0], 1.0)
    with pytest.raises(ValueError, match="cell"):
        cl.part_offsets(torch.zeros(2, 3, 2), [-1, 0, 1], 0.0)


def _naive_lloyd(x, centers, iters):
    labels = torch.cdist(x, centers).argmin(1)
    for _ in range(iters):
        new = centers.clone()
        for k in range(centers.shape[0]):
            m = labels == k
            if m.any():
                new[k] = x[m].mean(0)
        nl = torch.cdist(x, new).argmin(1)
        centers = new
        if torch.equal(nl, labels):
            break
        labels = nl
    return labels, centers


def test_batched_lloyd_matches_naive_loop():
    g = torch.Generator().manual_seed(7)
    x = torch.randn(50, 2, generator=g, dtype=torch.float64)
    seeds = torch.stack([torch.randperm(50, generator=g)[:4] for _ in range(6)])
    labels, centers, dist = cl._lloyd_batched(x, x[seeds].clone(), 100)
    for r in range(6):
        nl, nc = _naive_lloyd(x, x[seeds[r]].clone(), 100)
        assert torch.equal(labels[r], nl)
        torch.testing.assert_close(centers[r], nc)
        assert float(dist[r]) == pytest.approx(_naive_total_distance(x, nl, nc), rel=1e-9)
