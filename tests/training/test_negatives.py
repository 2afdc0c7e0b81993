"""Tests of training.negatives: the bounded hard-negative cache and random placements."""

import pytest
import torch

from dpm4d_torch.training.negatives import HardNegativeCache, random_placements

DTYPES = [torch.float32, torch.float64]


def _entries(keys, scores, dtype):
    k = torch.tensor(keys, dtype=torch.int64)
    return k, torch.tensor(scores, dtype=dtype), {"cells": k[:, :2] * 10, "feat": torch.tensor(scores, dtype=dtype)[:, None].repeat(1, 3)}


@pytest.mark.parametrize("dtype", DTYPES)
class TestHardNegativeCache:
    def test_add_dedupes_and_replaces(self, dtype):
        c = HardNegativeCache(capacity=10)
        assert c.add(*_entries([[0, 1], [0, 2], [0, 1]], [0.5, -0.5, 0.7], dtype)) == 2
        assert len(c) == 2
        # the last duplicate within a batch wins
        assert c.scores.tolist() == pytest.approx([0.7, -0.5]) or c.scores.tolist() == pytest.approx([-0.5, 0.7])
        n = c.add(*_entries([[0, 2], [1, 1]], [0.9, -0.2], dtype))
        assert n == 1 and len(c) == 3
        row = {tuple(k): i for i, k in enumerate(c.keys.tolist())}[(0, 2)]
        assert float(c.scores[row]) == pytest.approx(0.9)
        assert float(c.payload["feat"][row, 0]) == pytest.approx(0.9)

    def test_shrink_evicts_easy_then_keeps_hardest(self, dtype):
        c = HardNegativeCache(capacity=3)
        keys = [[i, 0] for i in range(6)]
        scores = [-2.0, 0.3, -0.99, 1.5, -1.2, 0.0]
        c.add(*_entries(keys, scores, dtype))
        assert c.shrink() == 3
        # easy ones (-2, -1.2) gone; of the rest (0.3, -0.99, 1.5, 0.0) the 3 hardest stay, in order
        assert c.keys[:, 0].tolist() == [1, 3, 5]
        assert c.payload["cells"][:, 0].tolist() == [10, 30, 50]

    def test_shrink_keeps_easy_while_there_is_room(self, dtype):
        c = HardNegativeCache(capacity=4)
        keys = [[i, 0] for i in range(6)]
        scores = [-2.0, 0.3, -0.99, 1.5, -1.2, -5.0]
        c.add(*_entries(keys, scores, dtype))
        # over capacity: the easiest two (-5, -2) go, the easy -1.2 stays
        assert c.shrink(evict_easy=False) == 4
        assert c.keys[:, 0].tolist() == [1, 2, 3, 4]
        assert c.shrink(evict_easy=False) == 4  # under the bound nothing more goes
        assert c.shrink() == 3  # the default still evicts the easy ones

    def test_shrink_is_naive_equivalent(self, dtype):
        g = torch.Generator().manual_seed(0)
        s = torch.randn(50, generator=g, dtype=torch.float64) * 2
        c = HardNegativeCache(capacity=7)
        c.add(torch.arange(50)[:, None], s.to(dtype), {"x": torch.arange(50)})
        c.shrink()
        sd = s.to(dtype).double()
        want = sorted([i for i in range(50) if sd[i] >= -1 - 1e-3], key=lambda i: -float(sd[i]))[:7]
        assert c.payload["x"].tolist() == sorted(want)

    def test_state_round_trip(self, dtype, tmp_path):
        c = HardNegativeCache(capacity=4)
        c.add(*_entries([[1, 2], [3, 4]], [0.1, 0.2], dtype))
        torch.save(c.state_dict(), tmp_path / "c.pt")
        d = HardNegativeCache(capacity=1)
        d.load_state_dict(torch.load(tmp_path / "c.pt", weights_only=True))
        assert d.capacity == 4 and torch.equal(d.keys, c.keys) and torch.equal(d.payload["feat"], c.payload["feat"])

    def test_errors(self, dtype):
        c = HardNegativeCache(capacity=4)
        k, s, p = _entries([[1, 2]], [0.1], dtype)
        with pytest.raises(ValueError, match="payload"):
            c.add(k, s, {"cells": torch.zeros(2, 2)})
        c.add(k, s, p)
        with pytest.raises(ValueError, match="payload"):
            c.add(k, s, {"other": torch.zeros(1)})
        with pytest.raises(ValueError, match="capacity"):
            HardNegativeCache(0)


def test_random_placements_are_valid_and_cover_levels():
    shapes = [(12, 14), (8, 9), (5, 5)]
    lv, cells = random_placements(shapes, 2000, 5, torch.Generator().manual_seed(0))
    assert lv.shape == (2000,) and cells.shape == (2000, 2)
    assert set(lv.tolist()) == {0, 1, 2}
    for l, (h, w) in enumerate(shapes):
        m = lv == l
        assert (cells[m, 0] <= w - 5).all() and (cells[m, 1] <= h - 5).all() and (cells[m] >= 0).all()
    # level 2 has one position out of 80 + 20 + 1
    assert 0 < int((lv == 2).sum()) < 80
    with pytest.raises(ValueError, match="level_shapes"):
        random_placements([(3, 3)], 1, 5, torch.Generator())


def test_cache_with_list_payload():
    c = HardNegativeCache(capacity=2)
    crops = [torch.full((1, i + 1, 2), float(i)) for i in range(4)]
    c.add(torch.arange(4)[:, None], torch.tensor([0.5, -3.0, 0.9, 0.1]), {"crop": crops})
    c.add(torch.tensor([[2]]), torch.tensor([1.2]), {"crop": [torch.zeros(1, 7, 2)]})
    assert c.shrink() == 2
    assert c.keys[:, 0].tolist() == [0, 2]
    assert [t.shape[1] for t in c.payload["crop"]] == [1, 7]
