"""Tests of training.latent against brute-force enumeration on a tiny model."""

import itertools

import pytest
import torch

from dpm4d_torch.training.latent import hard_negatives, latent_positives
from dpm4d_torch.training.positives import box_iou, overlap_masks

DTYPES = [torch.float32, torch.float64]
FS, PAD = 3, 3


def _level(dtype, seed=0, h=12, w=13):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 4, h, w, generator=g, dtype=torch.float64).to(dtype)


def _score(model, level, cells, types):
    n = cells.shape[0]
    z = torch.zeros(n, dtype=torch.long)
    return model.score_configuration([level], z, z, cells, types)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("radius", [None, 8])
def test_latent_positive_is_the_best_allowed_configuration(dtype, radius, make_model):
    model = make_model(dtype)
    level = _level(dtype)
    scales = torch.tensor([4.0], dtype=torch.float64)
    # label boxes of 3 parts (12 px = the window size at scale 4)
    centres = torch.tensor([[14.0, 14.0], [22.0, 10.0], [10.0, 26.0]])
    lb = torch.cat([centres - 5.5, centres + 5.5], 1)
    types = torch.tensor([[1, 0, 1]])
    out = latent_positives(model, [level], scales, PAD, PAD, lb[None].to(dtype), types, iou=0.3, radius=radius)[0]
    assert out is not None and out["types"].tolist() == [1, 0, 1]
    # brute force over every allowed position of every part
    masks = overlap_masks(lb, [(12, 13)], scales, PAD, PAD, FS, 0.3)[0]
    allowed = [m.nonzero()[:, [1, 0]] for m in masks]  # (x, y)
    combos = torch.stack([torch.stack(c) for c in itertools.product(*allowed)])
    s = _score(model, level, combos, types.expand(combos.shape[0], 3))
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    assert out["score"] == pytest.approx(float(s.detach().max()), abs=tol)
    got = _score(model, level, out["cells"][None], types)
    assert float(got.detach()) == pytest.approx(out["score"], abs=tol)
    # every part of the answer overlaps its label
    for p in range(3):
        x, y = out["cells"][p].tolist()
        box = torch.tensor([(x - PAD) * 4.0, (y - PAD) * 4.0, (x - PAD) * 4.0 + 11, (y - PAD) * 4.0 + 11])
        assert float(box_iou(box, lb[p])) > 0.3


def test_latent_positive_none_when_nothing_allowed(make_model):
    model = make_model(torch.float64)
    lb = torch.tensor([[[500.0, 500, 511, 511]] * 3])
    out = latent_positives(model, [_level(torch.float64)], torch.tensor([4.0], dtype=torch.float64), PAD, PAD, lb, None)
    assert out == [None]


@pytest.mark.parametrize("dtype", DTYPES)
def test_hard_negatives_match_brute_force(dtype, make_model):
    model = make_model(dtype, parents=(-1, 0, 0))
    level = _level(dtype, seed=3, h=9, w=10)
    scales = torch.tensor([4.0], dtype=torch.float64)
    res = hard_negatives(model, [level], scales, PAD, PAD, thresh=float("-inf"), radius=None)[0]
    ny, nx = 9 - FS + 1, 10 - FS + 1
    assert len(res["scores"]) == nx * ny
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    again = _score(model, level, res["cells"], res["types"])
    torch.testing.assert_close(again, res["scores"].to(dtype), atol=tol, rtol=tol)
    # and no configuration beats the detection at its root cell: random search
    g = torch.Generator().manual_seed(0)
    for i in range(0, len(res["scores"]), 7):
        rand = torch.randint(0, min(nx, ny), (200, 3, 2), generator=g)
        rand[:, 0] = res["cells"][i, 0]
        ty = torch.randint(0, 2, (200, 3), generator=g)
        assert float(_score(model, level, rand, ty).max().detach()) <= float(res["scores"][i]) + tol
    top = hard_negatives(model, [level], scales, PAD, PAD, thresh=float(res["scores"].median()), max_per_image=5)[0]
    assert len(top["scores"]) == 5
    assert float(top["scores"].min()) >= float(torch.sort(res["scores"], descending=True).values[4]) - tol
    # only the best root cells are backtracked, but the selection is that of all of them: the
    # top max_per_image in reference row order, with their configurations
    for k in (1, 5, 17):
        top = hard_negatives(model, [level], scales, PAD, PAD, thresh=float("-inf"), max_per_image=k, radius=None)[0]
        want = torch.sort(torch.sort(-res["scores"], stable=True).indices[:k]).values
        torch.testing.assert_close(top["scores"], res["scores"][want])
        assert torch.equal(top["cells"], res["cells"][want]) and torch.equal(top["types"], res["types"][want])


@pytest.mark.parametrize("dtype", DTYPES)
def test_hard_negatives_spread_and_seed(dtype, make_model):
    model = make_model(dtype, parents=(-1, 0, 0))
    level = _level(dtype, seed=3, h=9, w=10)
    scales = torch.tensor([4.0], dtype=torch.float64)
    res = hard_negatives(model, [level], scales, PAD, PAD, thresh=float("-inf"), radius=None)[0]
    n = len(res["scores"])
    assert res["violating"] == n == res["cells_total"]
    rank = torch.sort(-res["scores"], stable=True).indices  # hardest first
    thr = float(torch.sort(res["scores"], descending=True).values[n // 2])
    qualify = int((res["scores"] >= thr).sum())
    for k in (1, 4, 9):
        sp = hard_negatives(model, [level], scales, PAD, PAD, thresh=thr, max_per_image=k, radius=None, spread=True)[0]
        # evenly spaced ranks of the qualifying cells: the hardest, the least hard, between
        pick = torch.unique(torch.linspace(0, qualify - 1, k).round().long())
        want = torch.sort(rank[pick]).values
        torch.testing.assert_close(sp["scores"], res["scores"][want])
        assert torch.equal(sp["cells"], res["cells"][want]) and torch.equal(sp["types"], res["types"][want])
        assert sp["violating"] == qualify
        # half the hardest, the rest evenly spaced over the remaining ranks
        mx = hard_negatives(model, [level], scales, PAD, PAD, thresh=thr, max_per_image=k, radius=None, spread=True,
                            hardest_share=0.5)[0]
        kh = int(round(k * 0.5))
        pick = torch.unique(torch.cat([torch.arange(kh), torch.linspace(kh, qualify - 1, k - kh).round().long()]))
        torch.testing.assert_close(mx["scores"], res["scores"][torch.sort(rank[pick]).values])
    # a seed: at least min_per_image whatever the threshold (the best, or spread over all cells)
    hi = float(res["scores"].max()) + 1.0
    none = hard_negatives(model, [level], scales, PAD, PAD, thresh=hi, max_per_image=6, radius=None)[0]
    assert len(none["scores"]) == 0 and none["violating"] == 0
    seed = hard_negatives(model, [level], scales, PAD, PAD, thresh=hi, max_per_image=6, radius=None, min_per_image=6)[0]
    torch.testing.assert_close(seed["scores"], res["scores"][torch.sort(rank[:6]).values])
    seed = hard_negatives(model, [level], scales, PAD, PAD, thresh=hi, max_per_image=6, radius=None, min_per_image=6,
                          spread=True)[0]
    want = torch.sort(rank[torch.unique(torch.linspace(0, n - 1, 6).round().long())]).values
    torch.testing.assert_close(seed["scores"], res["scores"][want])
    assert float(seed["scores"].min()) == float(res["scores"].min()) and seed["violating"] == 0


@pytest.mark.parametrize("dtype", DTYPES)
def test_latent_positive_over_levels_matches_brute_force(dtype, make_model):
    model = make_model(dtype, seed=4)
    levels = [_level(dtype, seed=5, h=12, w=13), _level(dtype, seed=6, h=9, w=10), _level(dtype, seed=7, h=7, w=7)]
    scales = torch.tensor([4.0, 6.0, 20.0], dtype=torch.float64)
    centres = torch.tensor([[14.0, 14.0], [22.0, 10.0], [10.0, 26.0]])
    lb = torch.cat([centres - 5.5, centres + 5.5], 1)
    types = torch.tensor([[0, 1, 1]])
    out = latent_positives(model, levels, scales, PAD, PAD, lb[None].to(dtype), types, iou=0.3)[0]
    best, arg = float("-inf"), None
    shapes = [tuple(l.shape[-2:]) for l in levels]
    for l, masks in enumerate(overlap_masks(lb, shapes, scales, PAD, PAD, FS, 0.3)):
        allowed = [m.nonzero()[:, [1, 0]] for m in masks]
        if any(a.shape[0] == 0 for a in allowed):
            continue
        combos = torch.stack([torch.stack(c) for c in itertools.product(*allowed)])
        s = _score(model, levels[l], combos, types.expand(combos.shape[0], 3)).detach()
        if float(s.max()) > best:
            best, arg = float(s.max()), (l, combos[int(s.argmax())])
    assert arg is not None and arg[0] in (0, 1)
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    assert out["score"] == pytest.approx(best, abs=tol)
    assert out["level"] == arg[0]
    again = _score(model, levels[out["level"]], out["cells"][None], types).detach()
    assert float(again) == pytest.approx(best, abs=tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_specialise_keeps_the_score_of_its_assignment(dtype, make_model):
    from dpm4d_torch.training.latent import specialise

    model = make_model(dtype, parents=(-1, 0, 1), t=3, seed=2)
    level = _level(dtype, seed=8)
    g = torch.Generator().manual_seed(0)
    cells = torch.randint(0, 9, (5, 3, 2), generator=g)
    for types in ([0, 2, 1], [1, 1, 0], [2, 0, 2]):
        ty = torch.tensor(types)
        small = specialise(model, ty)
        assert small.num_types == 1
        a = _score(model, level, cells, ty.expand(5, 3)).detach()
        b = _score(small, level, cells, torch.zeros(5, 3, dtype=torch.long)).detach()
        torch.testing.assert_close(a, b)
    with torch.no_grad():
        model.bias_index[2, 1, 0] = -1
        model.def_index[2, 1, 0] = -1
    assert specialise(model, torch.tensor([0, 1, 0])) is None


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("max_loss", [None, 1.0])
def test_most_violated_matches_brute_force(dtype, max_loss, make_model):
    """Loss-augmented inference: the configuration maximising S(y) + Δ(y) with the root on its
    label, Δ = 1.5 per part off its label (IoU <= 0); its score without the loss and its loss."""
    from dpm4d_torch.training.latent import most_violated

    model = make_model(dtype, seed=3)
    level = _level(dtype, seed=8, h=8, w=9)
    scales = torch.tensor([4.0], dtype=torch.float64)
    centres = torch.tensor([[10.0, 8.0], [18.0, 6.0], [6.0, 18.0]])
    lb = torch.cat([centres - 5.5, centres + 5.5], 1)
    out = most_violated(model, [level], scales, PAD, PAD, lb[None].to(dtype), loss_per_part=1.5, max_loss=max_loss)[0][0]
    right = overlap_masks(lb, [(8, 9)], scales, PAD, PAD, FS, 0.0)[0]
    every = torch.ones_like(right[0]).nonzero()[:, [1, 0]]
    roots = right[0].nonzero()[:, [1, 0]]
    combos = torch.stack([torch.stack(c) for c in itertools.product(roots, every, every)])
    wrong = torch.stack([~right[p][combos[:, p, 1], combos[:, p, 0]] for p in range(3)], 1)
    best = (float("-inf"), None)
    for types in itertools.product(range(2), repeat=3):
        ty = torch.tensor(types).expand(combos.shape[0], 3)
        s = _score(model, level, combos, ty).detach().double() + 1.5 * wrong.sum(1)
        if float(s.max()) > best[0]:
            best = (float(s.max()), types)
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    assert out is not None and out["score"] + 1.5 * int(out["wrong"].sum()) == pytest.approx(best[0], abs=tol)
    assert out["types"].tolist() == list(best[1])
    again = float(_score(model, level, out["cells"][None], out["types"][None]).detach())
    assert again == pytest.approx(out["score"], abs=tol)
    n = int(out["wrong"].sum())
    assert n > 0 and not bool(out["wrong"][0])  # the root stays on the person
    assert out["loss"] == pytest.approx(1.5 * n if max_loss is None else min(max_loss, 1.5 * n))
    for p in range(3):  # "wrong" is what the label boxes say
        x, y = out["cells"][p].tolist()
        box = torch.tensor([(x - PAD) * 4.0, (y - PAD) * 4.0, (x - PAD) * 4.0 + 11, (y - PAD) * 4.0 + 11])
        assert bool(out["wrong"][p]) == (float(box_iou(box, lb[p])) <= 0)


def _per_part_case(dtype, make_model):
    """A 3-part model on one 8 x 9 level, its label boxes, their right cells and every cell."""
    model = make_model(dtype, seed=5)
    level = _level(dtype, seed=9, h=8, w=9)
    scales = torch.tensor([4.0], dtype=torch.float64)
    centres = torch.tensor([[10.0, 8.0], [18.0, 6.0], [6.0, 18.0]])
    lb = torch.cat([centres - 5.5, centres + 5.5], 1)
    right = overlap_masks(lb, [(8, 9)], scales, PAD, PAD, FS, 0.0)[0]
    return model, level, scales, lb, right, torch.ones_like(right[0]).nonzero()[:, [1, 0]]


@pytest.mark.parametrize("dtype", DTYPES)
def test_most_violated_per_part_is_the_best_configuration_with_that_part_wrong(dtype, make_model):
    from dpm4d_torch.training.latent import most_violated

    model, level, scales, lb, right, every = _per_part_case(dtype, make_model)
    res = most_violated(model, [level], scales, PAD, PAD, lb[None].to(dtype), loss_per_part=0.7, parts=[1, 2])[0]
    combos = torch.stack([torch.stack(c) for c in itertools.product(right[0].nonzero()[:, [1, 0]], every, every)])
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    for part, out in zip([1, 2], res):
        sel = combos[~right[part][combos[:, part, 1], combos[:, part, 0]]]
        best = max(float(_score(model, level, sel, torch.tensor(t).expand(sel.shape[0], 3)).detach().max())
                   for t in itertools.product(range(2), repeat=3))
        assert out["score"] == pytest.approx(best, abs=tol) and out["loss"] == 0.7
        assert bool(out["wrong"][part]) and not bool(out["wrong"][0])
        again = float(_score(model, level, out["cells"][None], out["types"][None]).detach())
        assert again == pytest.approx(out["score"], abs=tol)
    with pytest.raises(ValueError, match="parts"):
        most_violated(model, [level], scales, PAD, PAD, lb[None].to(dtype), parts=[3])


@pytest.mark.parametrize("dtype", DTYPES)
def test_most_violated_root_search_frees_the_root_from_its_label(dtype, make_model):
    """Part 0 in ``parts``: the best configuration, by brute force over every cell of every
    part, among those whose root does not overlap its label (the whole skeleton moved or
    shrunk into the body); the other parts' searches keep the root on its label."""
    from dpm4d_torch.training.latent import most_violated

    model, level, scales, lb, right, every = _per_part_case(dtype, make_model)
    res = most_violated(model, [level], scales, PAD, PAD, lb[None].to(dtype), loss_per_part=0.7, parts=[1, 0])[0]
    off = (~right[0]).nonzero()[:, [1, 0]]
    combos = torch.stack([torch.stack(c) for c in itertools.product(off, every, every)])
    best = max(float(_score(model, level, combos, torch.tensor(t).expand(combos.shape[0], 3)).detach().max())
               for t in itertools.product(range(2), repeat=3))
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    out = res[1]
    assert out["score"] == pytest.approx(best, abs=tol) and out["loss"] == 0.7 and bool(out["wrong"][0])
    again = float(_score(model, level, out["cells"][None], out["types"][None]).detach())
    assert again == pytest.approx(out["score"], abs=tol)
    assert not bool(res[0]["wrong"][0])  # part 1's search, run beside it, still keeps the root on its label


@pytest.mark.parametrize("dtype", DTYPES)
def test_most_violated_per_part_equals_one_full_pass_per_part(dtype):
    """The per-part search (one full pass, then a path re-pass per part; all images
    backtracked in one call) against its definition run directly: for each part, a full pass
    with that part's right cells masked and the root's wrong ones, every image backtracked
    alone at its best score. A 6-part tree of depth 3, two images, two levels: the same
    scores, levels, cells and types."""
    from dpm4d_torch.inference.detect import backtrack, pack_masks, part_responses
    from dpm4d_torch.inference.message_passing import pass_messages
    from dpm4d_torch.training.latent import MASKED, best_configurations, most_violated
    from .conftest import tiny_model

    parents = (-1, 0, 1, 1, 2, 3)
    model = tiny_model(dtype, parents=parents, seed=4)
    g = torch.Generator().manual_seed(2)
    levels = [torch.randn(2, 4, h, w, generator=g, dtype=torch.float64).to(dtype) for h, w in ((12, 11), (9, 9))]
    scales = torch.tensor([4.0, 5.0], dtype=torch.float64)
    centres = torch.tensor([[[12.0, 10.0], [14.0, 16.0], [8.0, 22.0], [20.0, 22.0], [6.0, 30.0], [24.0, 30.0]],
                            [[16.0, 12.0], [16.0, 18.0], [10.0, 22.0], [22.0, 24.0], [8.0, 28.0], [26.0, 28.0]]])
    lb = torch.cat([centres - 5.5, centres + 5.5], -1).to(dtype)
    parts = list(range(1, len(parents)))
    got = most_violated(model, levels, scales, PAD, PAD, lb, loss_per_part=0.5, parts=parts, radius=8)
    shapes = [tuple(lv.shape[-2:]) for lv in levels]
    right = [overlap_masks(lb[i], shapes, scales, PAD, PAD, FS, 0.0) for i in range(2)]
    with torch.no_grad():
        resp, cv = part_responses(model, levels)
        ok = pack_masks([torch.stack([right[i][l] for i in range(2)]) for l in range(2)], cv)[:, :, None]
        inside = torch.isfinite(resp)
        n = 0
        for k, part in enumerate(parts):
            aug = resp.clone()
            aug[:, part] = torch.where(ok[:, part] & inside[:, part], torch.full_like(resp[:, part], MASKED), resp[:, part])
            aug[:, 0] = torch.where(ok[:, 0] | ~inside[:, 0], aug[:, 0], torch.full_like(resp[:, 0], MASKED))
            trace = pass_messages(model, aug, cv, radius=8)
            batched = best_configurations(model, trace, cv)
            for i in range(2):
                best = float(trace.root_score[i].max())
                d = backtrack(model, trace.image(i), cv, best)[0]
                j = int(torch.argmax(d["scores"]))
                out = got[i][k]
                assert out["score"] == float(d["scores"][j]) == batched[i]["score"]
                assert out["level"] == int(d["level"][j]) == batched[i]["level"]
                assert torch.equal(out["cells"], d["cells"][j]) and torch.equal(out["types"], d["types"][j])
                assert torch.equal(batched[i]["cells"], d["cells"][j])
                assert bool(out["wrong"][part]) and not bool(out["wrong"][0])
                n += 1
    assert n == 2 * len(parts)
