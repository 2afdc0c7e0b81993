"""kornia.geometry as an oracle of the camera, registration and rigid code.

The pixel grid equals kornia's bit for bit (kept as an arange meshgrid: kornia's was measured
slower); projection, back-projection and rigid transforms keep their own arithmetic (kornia
rounds in another order: one ulp apart in 12-23 % of the coordinates) and are held here to
kornia's within 4 ulp of the result.
"""

from __future__ import annotations

import pytest
import torch
from kornia.geometry import create_meshgrid
from kornia.geometry.camera import project_points, unproject_points
from kornia.geometry.depth import depth_to_3d_v2
from kornia.geometry.linalg import transform_points as kornia_transform_points

from dpm4d_torch.geometry import (
    PinholeCamera,
    cad60_perspective,
    depth_to_points,
    make_transform,
    register_depth,
    rotation_about_axis,
    transform_points,
)

DTYPES = [torch.float32, torch.float64]


def assert_ulps(got: torch.Tensor, want: torch.Tensor, n: int = 4, scale: torch.Tensor | None = None) -> None:
    """``|got - want| <= n eps s`` elementwise (NaN nowhere), ``s = max(|got|, |want|)`` or the
    magnitude of the terms summed (``scale``) where the sum cancels."""
    assert got.shape == want.shape and got.dtype == want.dtype and got.device == want.device
    s = torch.maximum(got.abs(), want.abs()) if scale is None else scale
    tol = n * torch.finfo(got.dtype).eps * s
    bad = ~((got - want).abs() <= tol)
    assert not bad.any(), f"{int(bad.sum())} of {bad.numel()} values differ by more than {n} ulp"


def _points(n: int, dtype, device, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(2, n, 3, generator=g, dtype=torch.float64) * torch.tensor([3000.0, 2000.0, 4000.0]) \
        - torch.tensor([1500.0, 1000.0, -400.0])  # z in 400..4400 mm
    return p.to(device=device, dtype=dtype)


@pytest.mark.parametrize("dtype", DTYPES)
class TestKorniaOracle:
    @pytest.mark.parametrize("size", [(240, 320), (1080, 1920), (1, 1), (3, 7)])
    def test_pixel_grid_equals_kornias_bit_for_bit(self, dtype, device, size):
        cam = PinholeCamera(500.0, 500.0, 0.0, 0.0, size[1], size[0])
        got = cam.pixel_grid(dtype, device)
        want = create_meshgrid(*size, normalized_coordinates=False, device=device, dtype=dtype)[0]
        assert torch.equal(got, want)
        assert got[size[0] - 1, size[1] - 1].tolist() == [size[1] - 1, size[0] - 1]  # (u, v) = (column, row)

    def test_project(self, dtype, device):
        cam = cad60_perspective()
        p = _points(4000, dtype, device)
        got = cam.project(p)
        assert got.device == p.device
        c = torch.tensor([cam.cx, cam.cy], dtype=dtype, device=device)
        # u = fx x / z + cx: within 4 ulp of |fx x / z| + |cx| (the sum cancels near u = 0)
        assert_ulps(got, project_points(p, cam.matrix(dtype, device)[None]), scale=(got - c).abs() + c.abs())

    def test_project_behind_the_camera_is_nan(self, dtype, device):
        cam = cad60_perspective()
        p = torch.tensor([[[10.0, 20.0, 0.0], [10.0, 20.0, -5.0]]], dtype=dtype, device=device)
        assert torch.isnan(cam.project(p)).all()  # kornia gives finite placeholders here

    def test_backproject(self, dtype, device):
        cam = cad60_perspective()
        p = _points(4000, dtype, device)
        uv, z = cam.project(p), p[..., 2]
        assert_ulps(cam.backproject(uv, z), unproject_points(uv, z[..., None], cam.matrix(dtype, device)[None]))

    def test_depth_to_points(self, dtype, device):
        cam = cad60_perspective()
        g = torch.Generator().manual_seed(1)
        d = (torch.rand(2, 1, 240, 320, generator=g, dtype=torch.float64) * 4000 + 400).to(device=device, dtype=dtype)
        d[:, :, :20] = 0  # no reading: (x, y, 0) points, kornia's too
        got = depth_to_points(d, cam)
        assert_ulps(got, depth_to_3d_v2(d[:, 0], cam.matrix(dtype, device)[None]))

    def test_transform_points(self, dtype, device):
        r = rotation_about_axis("y", 0.1, dtype) @ rotation_about_axis("x", -0.05, dtype)
        T = make_transform(r, torch.tensor([25.0, -3.0, 7.0], dtype=dtype)).to(device)
        p = _points(4000, dtype, device)
        got = transform_points(T, p)
        want = kornia_transform_points(T[None], p)
        # sums of three products: within 4 ulp of the largest term rather than of the result
        scale = p.abs().amax(-1, keepdim=True).expand_as(got)
        assert ((got - want).abs() <= 4 * torch.finfo(dtype).eps * scale).all()

    def test_register_depth_on_the_device(self, dtype, device):
        """The z-buffer registration on ``device`` equals the CPU one (pixels and z)."""
        cam = cad60_perspective()
        t = make_transform(rotation_about_axis("y", 0.02, torch.float64), torch.tensor([25.0, 0.0, 0.0],
                                                                                      dtype=torch.float64)).to(dtype)
        g = torch.Generator().manual_seed(2)
        d = (torch.rand(1, 1, 240, 320, generator=g, dtype=torch.float64) * 2000 + 1500).round().to(dtype)
        d[..., 100:140, 150:200] = 0
        want = register_depth(d, cam, cam, t)
        got = register_depth(d.to(device), cam, cam, t.to(device))
        assert got.device == d.to(device).device
        assert torch.equal(got.cpu() > 0, want > 0)
        assert_ulps(got.cpu(), want, n=8)
