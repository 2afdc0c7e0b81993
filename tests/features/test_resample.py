"""Tests of features/resample.py: the oracle, naive loops in the documented order, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dpm4d_torch.features.resample import Reduce, Resize, reduce, reduce_size, resize, resize_size

DTYPES = [torch.float32, torch.float64]


def naive_resize_1d(src: np.ndarray, dst_len: int) -> np.ndarray:
    """Per-sample loop of the documented area-averaging pass along axis 0."""
    S = src.shape[0]
    sc, inv = dst_len / S, S / dst_len
    out = np.zeros((dst_len,) + src.shape[1:])
    for d in range(dst_len):
        f1 = d * inv
        f2 = f1 + inv
        s1, s2 = math.ceil(f1), math.floor(f2)
        if s1 - f1 > 1e-3:
            out[d] += (s1 - f1) * sc * src[s1 - 1]
        for s in range(s1, s2):
            out[d] += sc * src[s]
        if f2 - s2 > 1e-3:
            out[d] += (f2 - s2) * sc * src[s2]
    return out


def naive_reduce_1d(s: np.ndarray) -> np.ndarray:
    S = s.shape[0]
    D = int(math.floor(S / 2 + 0.5))
    out = np.zeros((D,) + s.shape[1:])
    out[0] = s[0] * 0.6875 + s[1] * 0.25 + s[2] * 0.0625
    for d in range(1, D - 2):
        c = 2 * d
        out[d] = s[c - 2] * 0.0625 + s[c - 1] * 0.25 + s[c] * 0.375 + s[c + 1] * 0.25 + s[c + 2] * 0.0625
    c = 2 * (D - 2)
    if 2 * D <= S:
        out[D - 2] = s[c - 2] * 0.0625 + s[c - 1] * 0.25 + s[c] * 0.375 + s[c + 1] * 0.25 + s[c + 2] * 0.0625
    else:
        out[D - 2] = s[c + 1] * 0.3125 + s[c] * 0.375 + s[c - 1] * 0.25 + s[c - 2] * 0.0625
    c = 2 * (D - 1)
    out[D - 1] = s[c] * 0.6875 + s[c - 1] * 0.25 + s[c - 2] * 0.0625
    return out


def naive_resize(im: np.ndarray, scale: float) -> np.ndarray:
    H, W = im.shape[:2]
    h, w = int(math.floor(H * scale + 0.5)), int(math.floor(W * scale + 0.5))
    rows = naive_resize_1d(im, h)
    return naive_resize_1d(rows.swapaxes(0, 1), w).swapaxes(0, 1)


def naive_reduce(im: np.ndarray) -> np.ndarray:
    return naive_reduce_1d(naive_reduce_1d(im).swapaxes(0, 1)).swapaxes(0, 1)


class TestResize:
    def test_oracle(self, oracle, im0110, to_hwc):
        out = resize(im0110, 2 ** (-1 / 5))
        assert out.shape == (1, 3, 195, 150)
        np.testing.assert_array_equal(to_hwc(out), oracle["resize_0p87"])  # bit-exact

    def test_oracle_float32(self, oracle, im0110, to_hwc):
        np.testing.assert_allclose(to_hwc(resize(im0110.float(), 2 ** (-1 / 5))), oracle["resize_0p87"], atol=1e-3)

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("size,scale", [((17, 13), 0.87), ((30, 31), 0.5), ((11, 40), 0.33), ((9, 9), 1.0)])
    def test_naive_loop(self, dtype, size, scale):
        g = torch.Generator().manual_seed(size[0] * 100 + size[1])
        im = torch.rand(1, 2, *size, generator=g, dtype=torch.float64) * 255
        want = naive_resize(im[0].permute(1, 2, 0).numpy(), scale)
        got = resize(im.to(dtype), scale)
        assert got.shape[-2:] == want.shape[:2] == resize_size(*size, scale)
        g64 = got[0].permute(1, 2, 0).double().numpy()
        if dtype == torch.float64:
            np.testing.assert_array_equal(g64, want)
        else:
            np.testing.assert_allclose(g64, want, atol=1e-3)

    def test_constant_preserved_and_exact_flag(self):
        im = torch.full((1, 1, 23, 19), 42.0, dtype=torch.float64)
        torch.testing.assert_close(resize(im, 0.7), torch.full((1, 1, 16, 13), 42.0, dtype=torch.float64))
        x = torch.rand(1, 3, 20, 20, dtype=torch.float64)
        torch.testing.assert_close(resize(x, 0.6, exact=False), resize(x, 0.6), rtol=1e-13, atol=1e-13)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_batched_equals_looped_and_module(self, dtype):
        x = torch.rand(3, 2, 21, 17, dtype=dtype)
        torch.testing.assert_close(resize(x, 0.8), torch.cat([resize(x[i : i + 1], 0.8) for i in range(3)]))
        torch.testing.assert_close(Resize(0.8)(x), resize(x, 0.8), rtol=0, atol=0)

    def test_gradient_flows(self):
        x = torch.rand(1, 1, 7, 6, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: resize(t, 0.7), (x,))
        assert torch.autograd.gradcheck(lambda t: resize(t, 0.7, exact=False), (x,))

    def test_errors(self):
        with pytest.raises(ValueError, match="scale"):
            resize(torch.zeros(1, 3, 10, 10), 1.5)
        with pytest.raises(ValueError, match="scale"):
            resize(torch.zeros(1, 3, 10, 10), 0)
        with pytest.raises(ValueError, match="empty"):
            resize(torch.zeros(1, 3, 10, 10), 0.01)
        with pytest.raises(ValueError, match="image.*4 dims"):
            resize(torch.zeros(10, 10), 0.5)
        with pytest.raises(ValueError, match="image.*floating"):
            resize(torch.zeros(1, 3, 10, 10, dtype=torch.int32), 0.5)


class TestReduce:
    def test_oracle(self, oracle, im0110, to_hwc):
        out = reduce(im0110)
        assert out.shape == (1, 3, 112, 86)
        np.testing.assert_array_equal(to_hwc(out), oracle["reduce_once"])

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("size", [(5, 6), (7, 8), (12, 13), (31, 20)])
    def test_naive_loop(self, dtype, size):
        g = torch.Generator().manual_seed(size[0] * 100 + size[1])
        im = torch.rand(2, 1, *size, generator=g, dtype=torch.float64) * 255
        got = reduce(im.to(dtype))
        assert got.shape[-2:] == reduce_size(*size)
        for b in range(2):
            want = naive_reduce(im[b].permute(1, 2, 0).numpy())
            gb = got[b].permute(1, 2, 0).double().numpy()
            if dtype == torch.float64:
                np.testing.assert_array_equal(gb, want)
            else:
                np.testing.assert_allclose(gb, want, atol=1e-3)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_module_and_constant(self, dtype):
        x = torch.full((1, 3, 13, 10), 3.0, dtype=dtype)
        torch.testing.assert_close(Reduce()(x), reduce(x), rtol=0, atol=0)
        torch.testing.assert_close(reduce(x), torch.full((1, 3, 7, 5), 3.0, dtype=dtype))

    def test_errors(self):
        with pytest.raises(ValueError, match="image.*too small"):
            reduce(torch.zeros(1, 3, 4, 10))
        with pytest.raises(ValueError, match="image.*NaN"):
            reduce(torch.full((1, 3, 10, 10), float("inf")))


@pytest.mark.parametrize("size,scale", [((37, 53), 0.87), ((240, 320), 0.5743), ((31, 29), 0.33), ((16, 50), 0.999)])
def test_exact_column_paths_agree(size, scale):
    """The exact passes as row gathers of flat 2-D views (no autograd, ``_separable_rows``), the
    per-axis passes of ``_apply`` (column pass through the transposed image), the windowed
    gathers (autograd) and writing into a strided destination give the same numbers."""
    from dpm4d_torch.features import resample as rs

    g = torch.Generator().manual_seed(9)
    x = torch.rand(2, 3, *size, generator=g, dtype=torch.float64) * 255
    plain = rs._resize(x, scale)
    rt, ct = rs.resize_table(size[0], plain.shape[-2]), rs.resize_table(size[1], plain.shape[-1])
    assert torch.equal(plain, rs._apply(rs._apply(x, rt, -2, True), ct, -1, True))
    with torch.enable_grad():
        graph = rs._resize(x.clone().requires_grad_(True), scale)
    assert torch.equal(plain, graph.detach())
    h, w = rs.resize_size(*size, scale)
    canvas = torch.zeros(2, 3, h + 5, w + 7, dtype=torch.float64)
    rs._resize(x, scale, out=canvas[:, :, 2 : 2 + h, 3 : 3 + w])
    assert torch.equal(canvas[:, :, 2 : 2 + h, 3 : 3 + w], plain)
    outside = torch.ones_like(canvas, dtype=torch.bool)
    outside[:, :, 2 : 2 + h, 3 : 3 + w] = False
    assert float(canvas[outside].abs().max()) == 0.0  # nothing written outside the slot


def test_exact_passes_without_kept_scratch(monkeypatch):
    """Temporaries too large to keep (fresh each call) give the same resize and reduce."""
    from dpm4d_torch.features import resample as rs

    g = torch.Generator().manual_seed(10)
    x = torch.rand(2, 3, 45, 61, generator=g, dtype=torch.float64) * 255
    kept = rs._resize(x, 0.7), rs._reduce(x)
    monkeypatch.setattr(rs, "_SCRATCH_MAX_BYTES", 0)
    fresh = rs._resize(x, 0.7), rs._reduce(x)
    assert all(torch.equal(a, b) for a, b in zip(kept, fresh))
