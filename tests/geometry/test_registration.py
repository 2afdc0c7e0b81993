import pytest
import torch

from dpm4d_torch.geometry.camera import PinholeCamera, cad60_affine, cad60_perspective
from dpm4d_torch.geometry.registration import depth_to_points, register_depth, splat_depth
from dpm4d_torch.geometry.rigid import invert_transform, make_transform, rotation_about_axis

DTYPES = [torch.float32, torch.float64]

# Scene (in the depth camera's frame): a tilted wall z = 3000 + 0.2 x and a box in front of it.
BOX_LO = torch.tensor([-300.0, -400.0, 1800.0], dtype=torch.float64)
BOX_HI = torch.tensor([250.0, 450.0, 2200.0], dtype=torch.float64)


def render_scene(camera, cam_from_scene):
    """Analytic ray cast of the scene: (H, W) float64 z in ``camera``'s frame (0 = nothing)."""
    grid = camera.pixel_grid(torch.float64)
    d_cam = torch.stack([(grid[..., 0] - camera.cx) / camera.fx, (grid[..., 1] - camera.cy) / camera.fy,
                         torch.ones_like(grid[..., 0])], -1)  # z component 1: t is the camera-frame z
    scene_from_cam = invert_transform(cam_from_scene.double())
    r, o = scene_from_cam[:3, :3], scene_from_cam[:3, 3]
    d = d_cam @ r.T
    # wall: n . X = c with n = (-0.2, 0, 1), c = 3000
    n = torch.tensor([-0.2, 0.0, 1.0], dtype=torch.float64)
    t_wall = (3000.0 - n @ o) / (d @ n)
    t_wall = torch.where(t_wall > 0, t_wall, torch.full_like(t_wall, float("inf")))
    # box: slab method
    inv = 1.0 / d
    t0 = (BOX_LO - o) * inv
    t1 = (BOX_HI - o) * inv
    tmin = torch.minimum(t0, t1).max(-1).values
    tmax = torch.maximum(t0, t1).min(-1).values
    hit = (tmax >= tmin) & (tmin > 0)
    t_box = torch.where(hit, tmin, torch.full_like(tmin, float("inf")))
    t = torch.minimum(t_wall, t_box)
    return torch.where(torch.isinf(t), torch.zeros_like(t), t)


@pytest.fixture(scope="module")
def views():
    """The analytic scene seen from the depth camera and from the RGB camera (rendered once)."""
    depth_cam, rgb_cam, t = _rig()
    return render_scene(depth_cam, torch.eye(4, dtype=torch.float64)), render_scene(rgb_cam, t)


# half CAD-60 resolution keeps the tests fast on a shared machine; the geometry is the same
SMALL = cad60_perspective().resized(160, 120)


def _rig():
    depth_cam = SMALL
    rgb_cam = PinholeCamera(125.0, 126.0, 79.25, 60.5, 160, 120)
    t = make_transform(rotation_about_axis("y", 0.02) @ rotation_about_axis("x", -0.01),
                       torch.tensor([-25.0, 1.0, 2.0], dtype=torch.float64))
    return depth_cam, rgb_cam, t


def _edges(z, width=2):
    """Pixels within ``width`` of a depth discontinuity (> 30 mm jump) or of a hole."""
    zz = z[None, None]
    jump = torch.zeros_like(z, dtype=torch.bool)
    jump[:, 1:] |= (z[:, 1:] - z[:, :-1]).abs() > 30
    jump[1:, :] |= (z[1:, :] - z[:-1, :]).abs() > 30
    jump |= z == 0
    k = 2 * width + 1
    return torch.nn.functional.max_pool2d(jump[None, None].double(), k, 1, width)[0, 0] > 0


@pytest.mark.parametrize("dtype", DTYPES)
def test_recovers_depth_seen_from_rgb_camera(views, dtype):
    depth_cam, rgb_cam, t = _rig()
    z_depth, z_rgb = views
    assert (z_depth > 0).all() and (z_rgb > 0).all()
    reg = register_depth(z_depth.to(dtype)[None, None], depth_cam, rgb_cam, t.to(dtype))
    assert reg.shape == (1, 1, 120, 160) and reg.dtype == dtype
    reg = reg[0, 0].double()
    # RGB pixels whose surface point the depth camera sees well inside its image
    p_rgb = rgb_cam.backproject(rgb_cam.pixel_grid(torch.float64), z_rgb)
    uv_d = depth_cam.project(p_rgb @ invert_transform(t)[:3, :3].T + invert_transform(t)[:3, 3])
    seen = (uv_d[..., 0] > 1) & (uv_d[..., 0] < 158) & (uv_d[..., 1] > 1) & (uv_d[..., 1] < 118)
    interior = ~_edges(z_rgb) & seen
    assert float(interior.double().mean()) > 0.6
    # coverage: the denser depth camera leaves (almost) no holes away from edges
    assert float((reg[interior] > 0).double().mean()) > 0.99
    both = interior & (reg > 0)
    err = (reg - z_rgb).abs()[both]
    # a splatted point lies <= 0.71 px from the pixel centre; the wall slope is ~4.8 mm/px
    assert float(err.max()) < 8.0
    assert float(err.median()) < 2.5
    # the box is in front of the wall in both views: near surface wins at the box
    box_px = (z_rgb < 2500) & interior
    assert box_px.sum() > 250 and float((reg[box_px] - z_rgb[box_px]).abs().max()) < 5.0


def test_zbuffer_nearest_wins_and_holes():
    cam = PinholeCamera(100.0, 100.0, 1.5, 1.5, 4, 4)
    pts = torch.tensor([[[0.0, 0.0, 1000.0], [0.1, 0.0, 900.0], [0.0, 0.1, 1100.0], [0.0, 0.0, -5.0],
                         [1e6, 0.0, 1.0]]], dtype=torch.float64)
    out = splat_depth(pts, cam)
    # (0, 0, z) projects to (1.5, 1.5) -> rounds to (2, 2); the nearest (900) wins
    assert out[0, 0, 2, 2] == 900.0
    assert int((out > 0).sum()) == 1
    valid = torch.tensor([[True, False, True, True, True]])
    assert splat_depth(pts, cam, valid=valid)[0, 0, 2, 2] == 1000.0


def _loop_register(depth, depth_cam, rgb_cam, t, h, w):
    """Naive per-pixel oracle of register_depth (float64 Python loop)."""
    out = [[float("inf")] * w for _ in range(h)]
    t = t.double().tolist()
    for i in range(depth.shape[0]):
        for j in range(depth.shape[1]):
            z = float(depth[i, j])
            if z <= 0:
                continue
            x = (j - depth_cam.cx) * z / depth_cam.fx
            y = (i - depth_cam.cy) * z / depth_cam.fy
            p = [t[r][0] * x + t[r][1] * y + t[r][2] * z + t[r][3] for r in range(3)]
            if p[2] <= 0:
                continue
            u = rgb_cam.fx * p[0] / p[2] + rgb_cam.cx
            v = rgb_cam.fy * p[1] / p[2] + rgb_cam.cy
            ui, vi = int(torch.floor(torch.tensor(u + 0.5))), int(torch.floor(torch.tensor(v + 0.5)))
            if 0 <= ui < w and 0 <= vi < h:
                out[vi][ui] = min(out[vi][ui], p[2])
    o = torch.tensor(out, dtype=torch.float64)
    return torch.where(torch.isinf(o), torch.zeros_like(o), o)


@pytest.mark.parametrize("dtype", DTYPES)
def test_matches_naive_loop_batched(dtype):
    g = torch.Generator().manual_seed(0)
    depth_cam = PinholeCamera(20.0, 21.0, 5.5, 4.0, 12, 9)
    rgb_cam = PinholeCamera(15.0, 15.5, 4.0, 3.5, 9, 7)
    depth = 1500 + torch.rand(3, 1, 9, 12, generator=g, dtype=torch.float64) * 1500
    depth[torch.rand(3, 1, 9, 12, generator=g) < 0.2] = 0.0
    ts = torch.stack([make_transform(rotation_about_axis("y", 0.05 * k) @ rotation_about_axis("z", -0.03 * k),
                                     torch.tensor([-30.0 * k, 5.0, 10.0 * k], dtype=torch.float64)) for k in range(3)])
    out = register_depth(depth.to(dtype), depth_cam, rgb_cam, ts.to(dtype), (7, 9))
    for b in range(3):
        want = _loop_register(depth[b, 0], depth_cam, rgb_cam, ts[b], 7, 9)
        if dtype == torch.float64:
            torch.testing.assert_close(out[b, 0], want, rtol=0, atol=1e-9)
        else:
            # same hole pattern except (rarely) at half-pixel ties; values within float32 rounding
            same = (out[b, 0] > 0) == (want > 0)
            assert float(same.double().mean()) > 0.95
            m = (out[b, 0] > 0) & (want > 0)
            assert float((out[b, 0].double() - want).abs()[m].max()) < 60.0
        # a single (4, 4) transform equals the batched one for that sample
        single = register_depth(depth[b:b + 1].to(dtype), depth_cam, rgb_cam, ts[b].to(dtype), (7, 9))
        torch.testing.assert_close(single[0], out[b])


@pytest.mark.parametrize("dtype", DTYPES)
def test_identity_rig_is_identity(views, dtype):
    cam = SMALL
    z = views[0].to(dtype)[None, None].clone()
    z[..., 50:55, 25:35] = 0
    out = register_depth(z, cam, cam, torch.eye(4, dtype=dtype))
    tol = 0 if dtype == torch.float64 else 1e-3
    torch.testing.assert_close(out, z, rtol=0, atol=tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_depth_to_points_round_trip(views, dtype):
    cam = SMALL
    z = views[0].to(dtype)[None, None]
    pts = depth_to_points(z, cam)
    assert pts.shape == (1, 120, 160, 3)
    uv = cam.project(pts)
    tol = 1e-3 if dtype == torch.float32 else 1e-9
    torch.testing.assert_close(uv[0], cam.pixel_grid(dtype), rtol=0, atol=tol)
    # affine rgb camera also works (CAD-60 model A)
    out = register_depth(z, cam, cad60_affine(), torch.eye(4, dtype=dtype))
    assert out.shape == (1, 1, 240, 320) and (out > 0).float().mean() > 0.1


def test_bad_input():
    cam = cad60_perspective()
    d = torch.full((1, 1, 240, 320), 2000.0)
    with pytest.raises(ValueError, match="depth"):
        register_depth(d[0], cam, cam, torch.eye(4))
    with pytest.raises(ValueError, match="depth.*negative"):
        register_depth(-d, cam, cam, torch.eye(4))
    with pytest.raises(ValueError, match="depth: spatial size"):
        register_depth(d[..., :100], cam, cam, torch.eye(4))
    with pytest.raises(ValueError, match="rgb_from_depth"):
        register_depth(d, cam, cam, torch.eye(4).expand(2, 4, 4))
    with pytest.raises(ValueError, match="rgb_from_depth.*dtype"):
        register_depth(d, cam, cam, torch.eye(4, dtype=torch.float64))
    with pytest.raises(ValueError, match="rgb_camera"):
        register_depth(d, cam, "cam", torch.eye(4))
    with pytest.raises(ValueError, match="out_size"):
        register_depth(d, cam, cam, torch.eye(4), (240,))
