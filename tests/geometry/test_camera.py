import json
import math

import pytest
import torch

from dpm4d_torch.geometry.camera import (
    AffineProjection,
    CameraRig,
    PinholeCamera,
    cad60_affine,
    cad60_perspective,
    cad60_rig,
    camera_from_dict,
    load_rig,
    save_rig,
)
from dpm4d_torch.geometry.rigid import make_transform, rotation_about_axis

DTYPES = [torch.float32, torch.float64]


def _points(dtype, shape=(5, 7)):
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(*shape, generator=g, dtype=torch.float64) - 0.5) * 1200
    y = (torch.rand(*shape, generator=g, dtype=torch.float64) - 0.5) * 1600
    z = 1500 + torch.rand(*shape, generator=g, dtype=torch.float64) * 2500
    return torch.stack([x, y, z], -1).to(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
class TestPinholeCamera:
    def test_project_hand_value(self, dtype):
        cam = PinholeCamera(500.0, 400.0, 100.0, 50.0, 200, 100)
        p = torch.tensor([[200.0, -100.0, 1000.0]], dtype=dtype)
        uv = cam.project(p)
        assert uv.dtype == dtype
        torch.testing.assert_close(uv, torch.tensor([[200.0, 10.0]], dtype=dtype))

    def test_round_trip_any_batch(self, dtype):
        cam = cad60_perspective()
        p = _points(dtype)
        uv = cam.project(p)
        assert uv.shape == (5, 7, 2)
        back = cam.backproject(uv, p[..., 2])
        tol = 1e-3 if dtype == torch.float32 else 1e-9
        torch.testing.assert_close(back, p, rtol=0, atol=tol * 10)
        # and pixels -> points -> pixels
        torch.testing.assert_close(cam.project(back), uv, rtol=0, atol=tol)

    def test_behind_camera_is_nan(self, dtype):
        cam = cad60_perspective()
        uv = cam.project(torch.tensor([[1.0, 2.0, 0.0], [1.0, 2.0, -5.0], [0.0, 0.0, 10.0]], dtype=dtype))
        assert torch.isnan(uv[:2]).all() and torch.isfinite(uv[2]).all()

    def test_matches_matrix_form(self, dtype):
        cam = PinholeCamera(520.5, 515.25, 319.5, 239.5, 640, 480)
        p = _points(dtype, (11,))
        k = cam.matrix(dtype)
        h = p @ k.T
        torch.testing.assert_close(cam.project(p), h[:, :2] / h[:, 2:], rtol=1e-6, atol=1e-4)

    def test_non_contiguous(self, dtype):
        cam = cad60_perspective()
        p = _points(dtype, (6, 4)).transpose(0, 1)
        assert not p.is_contiguous()
        torch.testing.assert_close(cam.project(p), cam.project(p.contiguous()))

    def test_contains_and_grid(self, dtype):
        cam = PinholeCamera(1.0, 1.0, 0.0, 0.0, 4, 3)
        px = torch.tensor([[-0.5, 0.0], [3.49, 2.49], [3.5, 0.0], [0.0, -0.51]], dtype=dtype)
        assert cam.contains(px).tolist() == [True, True, False, False]
        g = cam.pixel_grid(dtype)
        assert g.shape == (3, 4, 2) and g[2, 1].tolist() == [1.0, 2.0]

    def test_resized(self, dtype):
        cam = cad60_perspective()
        big = cam.resized(640, 480)
        p = _points(dtype)
        # same ray: pixel-centre aligned scaling by 2
        torch.testing.assert_close(big.project(p), (cam.project(p) + 0.5) * 2 - 0.5, rtol=0, atol=2e-3)


def test_gradcheck_project_backproject():
    cam = PinholeCamera(300.0, 310.0, 160.0, 120.0, 320, 240)
    p = _points(torch.float64, (3,)).requires_grad_()
    assert torch.autograd.gradcheck(cam.project, (p,))
    uv = torch.tensor([[10.0, 20.0]], dtype=torch.float64, requires_grad=True)
    z = torch.tensor([2000.0], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(cam.backproject, (uv, z))


def test_bad_input():
    cam = cad60_perspective()
    with pytest.raises(ValueError, match="points"):
        cam.project(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="points.*NaN"):
        cam.project(torch.tensor([[float("nan"), 0.0, 1.0]]))
    with pytest.raises(ValueError, match="depth"):
        cam.backproject(torch.zeros(4, 2), torch.zeros(3))
    with pytest.raises(ValueError, match="depth.*dtype"):
        cam.backproject(torch.zeros(4, 2), torch.zeros(4, dtype=torch.float64))
    with pytest.raises(ValueError, match="fx"):
        PinholeCamera(0.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(ValueError, match="width"):
        PinholeCamera(1.0, 1.0, 0.0, 0.0, 0, 10)
    with pytest.raises(ValueError, match="matrix"):
        AffineProjection(((1.0, 0.0, 0.0),), 10, 10)


@pytest.mark.parametrize("dtype", DTYPES)
class TestCAD60Presets:
    def test_perspective_formula_in_file_frame(self, dtype):
        # FORMAT.md model B in CAD-60's y-up frame: u = 160 + 285.17 x/z, v = 120 - 285.12 y/z.
        p_file = _points(dtype)
        p_ours = p_file * torch.tensor([1.0, -1.0, 1.0], dtype=dtype)
        uv = cad60_perspective().project(p_ours)
        x, y, z = p_file.double().unbind(-1)
        want = torch.stack([160 + 285.17 * x / z, 120 - 285.12 * y / z], -1)
        # the preset uses 320/1.122133 and 240/0.84176 (= 285.172, 285.117): within 0.01 px here
        assert (uv.double() - want).abs().max() < 0.01

    def test_affine_formula_in_file_frame(self, dtype):
        p_file = _points(dtype)
        x, y, z = p_file.double().unbind(-1)
        want_u = 156.8584456124928 + 0.0976862095248 * x - 0.0006444357104 * y + 0.0015715946682 * z
        want_v = 125.5357201011431 + 0.0002153447766 * x - 0.1184874093530 * y - 0.0022134485957 * z
        aff = cad60_affine()
        uv = aff.project(p_file * torch.tensor([1.0, -1.0, 1.0], dtype=dtype))
        tol = 1e-4 if dtype == torch.float32 else 1e-10
        torch.testing.assert_close(uv.double(), torch.stack([want_u, want_v], -1), rtol=0, atol=tol)

    def test_affine_round_trip(self, dtype):
        aff = cad60_affine()
        p = _points(dtype)
        back = aff.backproject(aff.project(p), p[..., 2])
        tol = 0.05 if dtype == torch.float32 else 1e-8
        torch.testing.assert_close(back, p, rtol=0, atol=tol)

    def test_models_agree_near_design_depth(self, dtype):
        # FORMAT.md: |A - B| median ~7 px for z in [2.2, 3.0] m over a body volume.
        g = torch.Generator().manual_seed(1)
        n = 2000
        p = torch.stack([(torch.rand(n, generator=g) - 0.5) * 1200, (torch.rand(n, generator=g) * 1600 - 700),
                         2200 + torch.rand(n, generator=g) * 800], -1).to(dtype)
        d = (cad60_affine().project(p) - cad60_perspective().project(p)).norm(dim=-1)
        assert 3.0 < float(d.median()) < 12.0


def test_rig_json_round_trip(tmp_path):
    rot = rotation_about_axis("y", 0.05) @ rotation_about_axis("x", -0.02)
    t = make_transform(rot, torch.tensor([25.0, -3.0, 1.5], dtype=torch.float64))
    rig = CameraRig(PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480), cad60_perspective(), t)
    path = save_rig(tmp_path / "camera.json", rig)
    back = load_rig(path)
    assert back == rig
    torch.testing.assert_close(back.transform(), t, rtol=0, atol=0)
    rig2 = CameraRig(cad60_affine(), cad60_perspective())
    assert CameraRig.from_dict(json.loads(json.dumps(rig2.to_dict()))) == rig2
    assert cad60_rig().rgb == cad60_perspective()
    assert not list(tmp_path.glob("*.tmp"))


def test_rig_bad_json(tmp_path):
    p = tmp_path / "camera.json"
    p.write_text('{"rgb": {"model": "pinhole", "fx": 1}}')
    with pytest.raises(ValueError, match=r"camera.json.*missing key 'depth'"):
        load_rig(p)
    p.write_text('{"rgb": {"model": "pinhole", "fx": 1}, "depth": {"model": "pinhole"}}')
    with pytest.raises(ValueError, match=r"rgb.*missing keys"):
        load_rig(p)
    p.write_text("{not json")
    with pytest.raises(ValueError, match=r"camera.json: line 1"):
        load_rig(p)
    with pytest.raises(ValueError, match="model"):
        camera_from_dict({"model": "fisheye"})
    bad = torch.eye(4, dtype=torch.float64)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="rgb_from_depth.*rotation"):
        CameraRig(cad60_perspective(), cad60_perspective(), bad)
