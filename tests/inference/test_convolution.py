"""Filter responses: the reference's fconv on level 1, and a naive loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dpm4d_torch.inference.convolution import filter_responses, pyramid_responses

DTYPES = [torch.float32, torch.float64]


class TestFilterResponses:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_oracle_level1(self, oracle, pose_release, dtype):
        from dpm4d_torch.compat.pose_release import load_model

        model = load_model(pose_release / "v1.4" / "PARSE_model.mat")
        feat = torch.from_numpy(np.ascontiguousarray(oracle["pyra_feat"][0])).permute(2, 0, 1)[None].to(dtype)
        out = filter_responses(feat, model.filters.detach().to(dtype))
        ref = torch.from_numpy(np.stack(oracle["fconv_level1"]))
        assert out.shape == (1, 156, *ref.shape[1:])
        tol = 1e-9 if dtype == torch.float64 else 1e-4
        assert torch.allclose(out[0].double(), ref, atol=tol, rtol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_naive_loop(self, dtype):
        g = torch.Generator().manual_seed(0)
        x = torch.randn(2, 3, 7, 6, generator=g, dtype=torch.float64).to(dtype)
        f = torch.randn(4, 3, 3, 2, generator=g, dtype=torch.float64).to(dtype)
        out = filter_responses(x, f)
        assert out.shape == (2, 4, 5, 5) and out.dtype == dtype
        for b in range(2):
            for k in range(4):
                for y in range(5):
                    for xx in range(5):
                        ref = (x[b, :, y : y + 3, xx : xx + 2].double() * f[k].double()).sum()
                        assert abs(float(out[b, k, y, xx]) - float(ref)) < (1e-12 if dtype == torch.float64 else 1e-4)

    def test_non_contiguous_and_pyramid(self):
        x = torch.randn(1, 6, 8, 3).permute(0, 3, 1, 2)  # non-contiguous (1, 3, 6, 8)
        f = torch.randn(2, 3, 5, 5)
        assert torch.allclose(filter_responses(x, f), filter_responses(x.contiguous(), f))
        outs = pyramid_responses([x, x[..., :5, :5]], f)
        assert [o.shape[-2:] for o in outs] == [(2, 4), (1, 1)]

    def test_errors(self):
        with pytest.raises(ValueError, match="smaller than"):
            filter_responses(torch.zeros(1, 3, 4, 9), torch.zeros(2, 3, 5, 5))
        with pytest.raises(ValueError, match="filters"):
            filter_responses(torch.zeros(1, 3, 9, 9), torch.zeros(2, 4, 5, 5))
        with pytest.raises(ValueError, match="levels"):
            pyramid_responses([], torch.zeros(2, 3, 5, 5))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shuffled", [False, True])
def test_part_responses_pack_every_level(dtype, shuffled):
    """part_responses: each level's conv of (part, type)'s filter in its slot of the canvas,
    -inf in every other cell (gaps, right of narrow levels, below the last level); also with
    a filter_index that is not in (part, type) order."""
    from dpm4d_torch.inference.detect import part_responses

    from ._tiny import tiny_model

    model = tiny_model([-1, 0, 1], t=2, c=3, fs=2, seed=4, dtype=dtype)
    if shuffled:
        with torch.no_grad():
            model.filter_index.copy_(model.filter_index.flip(1))
    g = torch.Generator().manual_seed(1)
    levels = [torch.randn(2, 3, h, w, generator=g, dtype=torch.float64).to(dtype) for h, w in ((6, 9), (4, 3), (2, 5))]
    resp, cv = part_responses(model, levels)
    assert resp.shape == (2, 3, 2, cv.rows, cv.cols)
    inside = torch.zeros(cv.rows, cv.cols, dtype=torch.bool)
    for lv, r0, h, w in zip(levels, cv.row0, cv.heights, cv.widths):
        want = filter_responses(lv, model.filters.detach())[:, model.filter_index]
        assert torch.equal(resp[..., r0 : r0 + h, :w], want)
        inside[r0 : r0 + h, :w] = True
    assert torch.isneginf(resp[..., ~inside]).all() and (~inside).any()
