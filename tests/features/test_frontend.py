"""Tests of features/frontend.py: identity at init (bit for bit), a hand-computed value,
gradcheck, module equals function, errors."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch.features.frontend import ImageFrontEnd, front_end

DTYPES = [torch.float32, torch.float64]


def _identity():
    k = torch.zeros(3, 1, 3, 3, dtype=torch.float64)
    k[:, 0, 1, 1] = 1.0
    return torch.eye(3, dtype=torch.float64), k


class TestFrontEnd:
    @pytest.mark.parametrize("dtype", DTYPES)
    def test_init_is_identity_bit_for_bit(self, dtype):
        g = torch.Generator().manual_seed(61)
        im = (torch.rand(2, 3, 17, 23, generator=g, dtype=torch.float64) * 255).to(dtype)
        im[:, :, 3:6] = im[:, :, 3:6].round()
        nc = im.transpose(2, 3).contiguous().transpose(2, 3)  # non-contiguous, same values
        fe = ImageFrontEnd()
        for x in (im, nc):
            assert torch.equal(fe(x), im) and fe(x).dtype == dtype
            assert torch.equal(front_end(x, *_identity()), im)

    def test_hand_computed(self):
        im = torch.zeros(1, 3, 3, 3, dtype=torch.float64)
        im[0, 0] = torch.arange(9, dtype=torch.float64).view(3, 3)
        im[0, 1] = 10.0
        mix, k = _identity()
        mix[2] = torch.tensor([0.5, 0.25, 0.0])  # B' = R/2 + G/4
        mix[1, 1] = 1.5  # G' = 1.5 G
        k[0, 0] = 0.0
        k[0, 0, 1, 2] = 1.0  # R' = R one pixel to the right (replicated border)
        out = front_end(im, mix, k)
        assert out[0, 0].tolist() == [[1, 2, 2], [4, 5, 5], [7, 8, 8]]
        assert out[0, 1].tolist() == [[15.0] * 3] * 3
        assert out[0, 2].tolist() == (im[0, 0] * 0.5 + 2.5).tolist()

    def test_gradcheck(self):
        g = torch.Generator().manual_seed(62)
        im = torch.rand(1, 3, 6, 5, generator=g, dtype=torch.float64).requires_grad_(True)
        params = [(t + 0.1 * torch.rand(t.shape, generator=g, dtype=torch.float64)).requires_grad_(True)
                  for t in _identity()]
        assert torch.autograd.gradcheck(front_end, (im, *params))

    def test_module_equals_function_and_float32_parameters(self):
        fe = ImageFrontEnd()
        with torch.no_grad():
            fe.mix.add_(0.01 * torch.randn(3, 3))
            fe.kernel.add_(0.01 * torch.randn(3, 1, 3, 3))
        im = torch.rand(1, 3, 9, 8, dtype=torch.float64) * 255
        out = fe(im)
        assert out.dtype == torch.float64  # the image's dtype; float32 parameters cast to it
        assert torch.equal(out, front_end(im, fe.mix, fe.kernel))

    def test_errors(self):
        mix, k = _identity()
        with pytest.raises(ValueError, match="image.*channels"):
            front_end(torch.zeros(1, 1, 5, 5), mix, k)
        with pytest.raises(ValueError, match=r"mix: expected shape \(3, 3\)"):
            front_end(torch.zeros(1, 3, 5, 5), mix[:2], k)
        with pytest.raises(ValueError, match="kernel: expected shape"):
            front_end(torch.zeros(1, 3, 5, 5), mix, k[:, :, :2])
        with pytest.raises(ValueError, match="kernel: expected shape"):
            front_end(torch.zeros(1, 3, 5, 5), mix, None)
