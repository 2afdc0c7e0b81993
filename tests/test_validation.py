import pytest
import torch

from dpm4d_torch._validation import check_depth, check_image, check_positive, check_tensor


def test_check_tensor_rank_names_argument():
    with pytest.raises(ValueError, match="image.*4 dims"):
        check_tensor(torch.zeros(3, 4), "image", ["B", "C", "H", "W"])


def test_check_image_channels_and_dtype():
    with pytest.raises(ValueError, match="C in"):
        check_image(torch.zeros(1, 2, 4, 4), "im", channels=(1, 3))
    with pytest.raises(ValueError, match="floating"):
        check_image(torch.zeros(1, 3, 4, 4, dtype=torch.uint8), "im")
    with pytest.raises(ValueError, match="empty"):
        check_image(torch.zeros(1, 3, 0, 4), "im")
    assert check_image(torch.zeros(2, 3, 4, 4), "im").shape == (2, 3, 4, 4)


def test_check_depth_rejects_negative_and_nan():
    with pytest.raises(ValueError, match="negative"):
        check_depth(-torch.ones(1, 1, 3, 3))
    d = torch.zeros(1, 1, 3, 3)
    d[0, 0, 1, 1] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        check_depth(d)


def test_check_positive():
    with pytest.raises(ValueError, match="sbin"):
        check_positive(0, "sbin")
    with pytest.raises(TypeError):
        check_positive("4", "sbin")


def test_broadcast_shape():
    from dpm4d_torch._validation import broadcast_shape

    for a, b in (((3, 1, 5), (4, 1)), ((), (2, 3)), ((2, 3), (2, 3)), ((1,), (0,))):
        assert broadcast_shape(a, b, "a", "b") == tuple(torch.broadcast_shapes(a, b))
    with pytest.raises(ValueError, match=r"depth: shape \(2, 3\) does not broadcast with pixels, shape \(1, 4\)"):
        broadcast_shape((2, 3), (4,), "depth", "pixels")


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_check_finite(bad):
    from dpm4d_torch._validation import check_finite

    x = torch.zeros(3, 5)
    check_finite(x, "x")
    big = torch.full((4,), 3e38)  # finite entries whose float32 sum overflows: the full test
    assert check_finite(big, "big") is big
    x[1, 2] = bad
    with pytest.raises(ValueError, match="x: contains 1 NaN or infinite values"):
        check_finite(x, "x")
