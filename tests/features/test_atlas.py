"""Tests of features/atlas.py: the packing, and batched levels equal to one image at a time."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.features.atlas import make_layout
from dpm4d_torch.features.hog import hog, hog_levels

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("sbin,gap", [(4, 0), (4, 9), (8, 2), (5, 0)])
def test_layout_slots_disjoint_and_cell_aligned(sbin, gap):
    sizes = ((240, 320), (209, 279), (120, 160), (61, 33), (30, 40), (23, 31))
    sizes = tuple(s for s in sizes if min(s) >= 3 * sbin)
    lay = make_layout(sizes, sbin, gap)
    ch, cw = lay.canvas
    assert ch % sbin == 0 and cw % sbin == 0
    margin = max(gap, sbin)  # out-of-grid votes reach one cell; hole filling reads `gap` pixels
    own = []
    for (h, w), (hc, wc), (oy, ox) in zip(lay.sizes, lay.cells, lay.origins):
        assert oy % sbin == 0 and ox % sbin == 0
        own.append((oy, ox, oy + max(h, hc * sbin), ox + max(w, wc * sbin)))  # pixels and cells
    for i, a in enumerate(own):
        assert a[0] >= margin and a[1] >= margin and a[2] + margin <= ch and a[3] + margin <= cw
        for j, b in enumerate(own):
            if i != j:  # a grown by the margin never meets b
                apart = (a[2] + margin <= b[0] or b[2] <= a[0] - margin
                         or a[3] + margin <= b[1] or b[3] <= a[1] - margin)
                assert apart, (i, j)


@pytest.mark.parametrize("dtype", DTYPES)
def test_hog_levels_equal_looped(dtype):
    g = torch.Generator().manual_seed(2)
    sizes = [(40, 52), (35, 45), (30, 39), (20, 26), (17, 23), (10, 13)]
    ims = [(torch.rand(2, 3, h, w, generator=g) * 255).round().to(dtype) for h, w in sizes]
    for im in ims:
        im[:, :, :, 3:7] = im[:, :, :, 3:4]  # flat columns: orientation ties
    many = hog_levels(ims, 4, dtype)
    tol = dict(rtol=0, atol=1e-12) if dtype == torch.float64 else dict(rtol=0, atol=1e-6)
    for im, f in zip(ims, many):
        assert f.dtype == dtype and f.is_contiguous()
        torch.testing.assert_close(f, hog(im, 4), **tol)


@pytest.mark.parametrize("sbin", [4, 5])
def test_non_voting_pixels_reach_no_level(sbin):
    """Pixels that vote nothing (gaps, borders) add exact zeros into margin cells only: even
    non-finite magnitudes there leave every level's features unchanged."""
    from dpm4d_torch.features import atlas

    g = torch.Generator().manual_seed(3)
    sizes = ((40, 52), (35, 45), (22, 30), (17, 23), (15, 14))
    lay = make_layout(sizes, sbin)
    ch, cw = lay.canvas
    obin = torch.randint(0, 18, (2, ch - 2, cw - 2), generator=g).to(torch.uint8)
    mag = torch.rand(2, ch - 2, cw - 2, generator=g, dtype=torch.float64) * 100
    base, w, _, reps = atlas._canvas_tables(lay, "cpu", None, torch.float64)
    dead = (w == 0).all(0).view(ch - 2, cw - 2)
    for _, d0, d1, src, lo, hi in reps:  # replicated positions are overwritten, not read
        assert d1 > d0 >= src + 1
    want = atlas._votes_and_features(obin.clone(), mag.clone(), lay, torch.float64)
    poisoned = mag.clone()
    poisoned[:, dead] = float("inf")
    got = atlas._votes_and_features(obin.clone(), poisoned, lay, torch.float64)
    for a, b in zip(want, got):
        assert torch.equal(a, b)


@pytest.mark.parametrize("batches", [(2, 2), (1, 3), (3, 1)])
def test_hog_bands_stacked_equals_separate(batches):
    """Several gradient sources (e.g. RGB then depth) stacked on the batch axis, equal or not."""
    from dpm4d_torch.features import atlas
    from dpm4d_torch.features.hog import _gradients_sq

    g = torch.Generator().manual_seed(5)
    sizes = ((40, 52), (30, 39), (17, 23))
    lay = make_layout(sizes, 4)
    ch, cw = lay.canvas
    canv = [(torch.rand(b, 3, ch, cw, generator=g, dtype=torch.float64) * 255).round() for b in batches]
    fns = [lambda r0, r1, ws, c=c: _gradients_sq(c[:, :, r0 : r1 + 2], ws) for c in canv]
    both = atlas.hog_bands(fns, lay, torch.float32)
    alone = [atlas.hog_bands([f], lay, torch.float32) for f in fns]
    for lvl, f in enumerate(both):
        assert torch.equal(f, torch.cat([a[lvl] for a in alone]))
