"""Message passing (eqs. 3-4) against exhaustive enumeration of every configuration."""

from __future__ import annotations

import itertools

import pytest
import torch

from dpm4d_torch.inference.detect import backtrack, pack_masks, part_responses
from dpm4d_torch.inference.message_passing import pass_messages, repass_messages
from dpm4d_torch.model.dpm import FORBIDDEN

from ._tiny import tiny_model

DTYPES = [torch.float32, torch.float64]


# every test on both paths of the windowed passes: the C kernel and the tensor code (conftest)
pytestmark = pytest.mark.usefixtures("dt_backend")


def brute_force_root(model, levels, allowed=None):
    """Best score per (image, level, root cell): the joint score of every configuration
    (all types and cells of all parts) as one broadcast tensor, maximised over the
    non-root axes."""
    fs = model.filter_size
    p, t = model.num_parts, model.num_types
    out = []
    with torch.no_grad():
        for li, lv in enumerate(levels):
            b, _, h, w = lv.shape
            hh, ww = h - fs + 1, w - fs + 1
            n = hh * ww
            ys, xs = torch.arange(n) // ww, torch.arange(n) % ww
            per_img = []
            for bi in range(b):
                resp = torch.nn.functional.conv2d(lv[bi : bi + 1].double(), model.filters.double())[0]
                total = torch.zeros([t * n] * p, dtype=torch.float64)

                def axis(v, dims):  # place v (over the given axes) in the joint tensor
                    shape = [1] * p
                    for d in dims:
                        shape[d] = t * n
                    return v.reshape(shape)

                for i in range(p):
                    un = resp[model.filter_index[i]].reshape(t, n).clone()  # (t, cell)
                    if i == 0:
                        un = un + model.biases.double()[model.root_bias_index][:, None]
                    if allowed is not None:
                        un = un.masked_fill(~allowed[li][bi, i].reshape(1, n), -float("inf"))
                    total = total + axis(un.reshape(-1), [i])
                for i in range(1, p):
                    par = int(model.parents[i])
                    pair = torch.empty(t, n, t, n, dtype=torch.float64)
                    for l in range(t):
                        for k in range(t):
                            d = int(model.def_index[i, l, k])
                            if d < 0:
                                pair[l, :, k, :] = FORBIDDEN
                                continue
                            ax, ay = int(model.anchors[d, 0]), int(model.anchors[d, 1])
                            dx = (xs[:, None] + ax - 1 - xs[None, :]).double()
                            dy = (ys[:, None] + ay - 1 - ys[None, :]).double()
                            wv = model.springs[d].double()
                            pen = wv[0] * dx * dx + wv[1] * dx + wv[2] * dy * dy + wv[3] * dy
                            pair[l, :, k, :] = model.biases.double()[model.bias_index[i, l, k]] - pen
                    pair = pair.reshape(t * n, t * n)
                    if par < i:
                        shape = [1] * p
                        shape[par] = t * n
                        shape[i] = t * n
                        total = total + pair.reshape(shape)
                flat = total.reshape(t, n, -1).amax(dim=(0, 2))  # max over root type and the rest
                per_img.append(flat.reshape(hh, ww))
            out.append(torch.stack(per_img))
    return out


def _levels(seed, dtype, sizes=((5, 4), (4, 3)), b=2, c=3):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, c, h, w, generator=g, dtype=torch.float64).to(dtype) for h, w in sizes]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize(
    "parents,layout,forbid",
    [([-1, 0, 1], "pair", ()), ([-1, 0, 0], "pair", ((1, 0, 1), (2, 1, 1))), ([-1, 0, 1], "child_type", ())],
)
@pytest.mark.parametrize("radius", [None, 1])
def test_root_scores_equal_brute_force(dtype, parents, layout, forbid, radius):
    model = tiny_model(parents, layout=layout, forbid=forbid, seed=3, dtype=dtype)
    levels = _levels(5, dtype)
    with torch.no_grad():
        resp, cv = part_responses(model, levels)
        trace = pass_messages(model, resp, cv, radius=radius)
    best = trace.root_score.max(dim=1).values
    ref = brute_force_root(model, levels)
    tol = 1e-9 if dtype == torch.float64 else 1e-4
    for l, r in enumerate(ref):
        got = cv.unpack(best)[l]
        assert torch.allclose(got.double(), r, atol=tol, rtol=0)
    # every backtracked configuration scores (eq. 2) what the root reports
    dets = backtrack(model, trace, cv, -float("inf"))
    for bi, d in enumerate(dets):
        assert d["scores"].numel() == sum(h * w for h, w in zip(cv.heights, cv.widths))
        sc = model.score_configuration(
            levels, torch.full_like(d["level"], bi), d["level"], d["cells"], d["types"]
        )
        assert torch.allclose(sc.double(), d["scores"].double(), atol=tol * 10, rtol=0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_overwrite_accumulates_in_the_responses(dtype):
    """overwrite=True: the same trace, with the part scores accumulated in the caller's
    responses (no copy); without it the responses are left as they were."""
    model = tiny_model([-1, 0, 1, 1], layout="pair", seed=5, dtype=dtype)
    levels = _levels(3, dtype)
    with torch.no_grad():
        resp, cv = part_responses(model, levels)
        kept = resp.clone()
        ref = pass_messages(model, resp, cv, radius=1)
        assert torch.equal(resp, kept)
        got = pass_messages(model, resp, cv, radius=1, overwrite=True)
    assert got.score is resp and not torch.equal(resp, kept)
    assert torch.equal(got.root_score, ref.root_score) and torch.equal(got.score, ref.score)
    assert all(a is None and b is None or torch.equal(a, b) for a, b in zip(got.best_type, ref.best_type))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("parents,forbid", [([-1, 0, 1, 1, 2, 4], ()), ([-1, 0, 0, 1, 2, 2], ((3, 0, 1), (5, 1, 0)))])
def test_repass_equals_the_full_pass_with_the_changed_part(dtype, parents, forbid):
    """One part's responses changed (cells masked, as the wrong-pose search does): the path
    re-pass gives the full pass's trace bit for bit, for every part, on a deeper tree; the
    backtracked configurations are the same; the base trace is left as it was."""
    model = tiny_model(parents, layout="pair", forbid=forbid, seed=7, dtype=dtype)
    levels = _levels(4, dtype, sizes=((6, 5), (4, 4)))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        resp, cv = part_responses(model, levels)
        base = pass_messages(model, resp, cv, radius=1, keep_messages=True)
        kept = base.score.clone()
        for part in range(len(parents)):
            drop = torch.rand(resp[:, part].shape, generator=g) < 0.6
            own = torch.where(drop & torch.isfinite(resp[:, part]), torch.full_like(resp[:, part], -1e12), resp[:, part])
            changed = resp.clone()
            changed[:, part] = own
            ref = pass_messages(model, changed, cv, radius=1)
            got = repass_messages(model, base, resp, part, own, cv)
            assert torch.equal(got.root_score, ref.root_score) and torch.equal(got.score, ref.score)
            for a, b in zip(got.best_type, ref.best_type):
                assert (a is None and b is None) or torch.equal(a, b)
            for k in range(1, len(parents)):  # the certificates a backtrack reads (allowed pairs)
                pair = model.def_index[k] >= 0
                assert torch.equal(got.col_max[k][:, got.col_index[k][pair]], ref.col_max[k][:, ref.col_index[k][pair]])
            for da, db in zip(backtrack(model, got, cv, -float("inf")), backtrack(model, ref, cv, -float("inf"))):
                assert all(torch.equal(da[key], db[key]) for key in ("scores", "types", "level", "cells"))
        with pytest.raises(ValueError, match="keep_messages"):
            repass_messages(model, pass_messages(model, resp, cv, radius=1), resp, 1, resp[:, 1], cv)
        with pytest.raises(ValueError, match="part_response"):
            repass_messages(model, base, resp, 1, resp[:, 1, :1], cv)
        with pytest.raises(ValueError, match="part"):
            repass_messages(model, base, resp, len(parents), resp[:, 1], cv)
    assert torch.equal(base.score, kept)


@pytest.mark.parametrize("dtype", DTYPES)
def test_constrained_inference(dtype):
    model = tiny_model([-1, 0, 1], seed=11, dtype=dtype)
    levels = _levels(2, dtype, sizes=((5, 4),), b=1)
    g = torch.Generator().manual_seed(0)
    allowed = [torch.rand(1, 3, 4, 3, generator=g) > 0.5]
    allowed[0][0, :, 0, 0] = True  # at least one feasible configuration
    with torch.no_grad():
        resp, cv = part_responses(model, levels)
        trace = pass_messages(model, resp, cv, radius=1, allowed=pack_masks(allowed, cv))
    best = cv.unpack(trace.root_score.max(dim=1).values)[0]
    ref = brute_force_root(model, levels, allowed)[0]
    fin = torch.isfinite(ref)
    assert torch.equal(torch.isfinite(best), fin)
    tol = 1e-9 if dtype == torch.float64 else 1e-4
    assert torch.allclose(best[fin].double(), ref[fin], atol=tol, rtol=0)
    d = backtrack(model, trace, cv, -1e9)[0]
    for i in range(len(d["scores"])):
        for part in range(3):
            x, y = d["cells"][i, part].tolist()
            assert bool(allowed[0][0, part, y, x])


def test_single_level_quirk():
    model = tiny_model([-1, 0], seed=1)
    levels = _levels(4, torch.float64, sizes=((6, 6), (5, 5)), b=1)
    with torch.no_grad():
        resp, cv = part_responses(model, levels)
        trace = pass_messages(model, resp, cv)
    best = trace.root_score.max(dim=1).values[0]
    lv0 = cv.unpack(best)[0].flatten().sort(descending=True).values
    lv1 = cv.unpack(best)[1].flatten().sort(descending=True).values
    # a threshold with exactly one cell over it on the level holding the 2nd best score
    vals = torch.cat([lv0, lv1]).sort(descending=True).values
    thr = float(vals[1]) - 1e-12  # two cells over: on one level, or one on each
    keep = backtrack(model, trace, cv, thr, drop_single_level=False)[0]
    drop = backtrack(model, trace, cv, thr, drop_single_level=True)[0]
    assert len(keep["scores"]) == 2
    levels_over = keep["level"].tolist()
    expect = 2 if levels_over[0] == levels_over[1] else 0
    assert len(drop["scores"]) == expect
