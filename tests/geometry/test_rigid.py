import pytest
import torch

from dpm4d_torch.geometry.rigid import invert_transform, make_transform, rotation_about_axis, transform_points

DTYPES = [torch.float32, torch.float64]


def _random_transforms(n, dtype):
    g = torch.Generator().manual_seed(3)
    a = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1
    r = torch.stack([rotation_about_axis("z", a[i, 0]) @ rotation_about_axis("y", a[i, 1])
                     @ rotation_about_axis("x", a[i, 2]) for i in range(n)])
    t = torch.rand(n, 3, generator=g, dtype=torch.float64) * 200 - 100
    return make_transform(r, t).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_inverse_and_loop_oracle(dtype):
    T = _random_transforms(4, dtype)
    eye = torch.eye(4, dtype=dtype).expand(4, 4, 4)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(T @ invert_transform(T), eye, rtol=0, atol=tol)
    p = torch.randn(4, 9, 3, dtype=dtype, generator=torch.Generator().manual_seed(0)) * 500
    out = transform_points(T, p)
    for b in range(4):
        for n in range(9):
            h = T[b] @ torch.cat([p[b, n], torch.ones(1, dtype=dtype)])
            torch.testing.assert_close(out[b, n], h[:3], rtol=0, atol=tol * 1000)
    # single transform, arbitrary leading dims
    out1 = transform_points(T[0], p.reshape(2, 2, 9, 3))
    torch.testing.assert_close(out1[0, 0], transform_points(T[0], p[0]))


def test_rotation_right_handed():
    r = rotation_about_axis("z", torch.pi / 2)
    torch.testing.assert_close(r @ torch.tensor([1.0, 0, 0], dtype=torch.float64),
                               torch.tensor([0.0, 1, 0], dtype=torch.float64), rtol=0, atol=1e-15)


def test_bad_input():
    with pytest.raises(ValueError, match="transform"):
        transform_points(torch.eye(3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="points"):
        transform_points(torch.eye(4), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="leading dims"):
        transform_points(torch.eye(4).expand(2, 4, 4), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="rotation"):
        make_transform(torch.eye(2), torch.zeros(3))
