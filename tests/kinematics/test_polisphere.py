"""Tests of dpm4d_torch.kinematics.polisphere: sphere placement, exact ray casting, collisions."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.geometry.camera import PinholeCamera, cad60_perspective
from dpm4d_torch.kinematics import polisphere as ps
from dpm4d_torch.paths import CONFIG_DIR

DTYPES = [torch.float32, torch.float64]


pytestmark = pytest.mark.usefixtures("one_thread")

# CAD-60 order (FORMAT.md), given explicitly so the test states what it checks.
NAMES = (
    "HEAD NECK TORSO LEFT_SHOULDER LEFT_ELBOW RIGHT_SHOULDER RIGHT_ELBOW LEFT_HIP LEFT_KNEE "
    "RIGHT_HIP RIGHT_KNEE LEFT_HAND RIGHT_HAND LEFT_FOOT RIGHT_FOOT"
).split()
RADII = {"head": 0.06, "neck": 0.03, "torso": 0.08, "shoulder": 0.03, "elbow": 0.024, "hand": 0.025,
         "hip": 0.045, "knee": 0.032, "foot": 0.028}


def _layout():
    import yaml

    return yaml.safe_load((CONFIG_DIR / "body" / "polisphere.yaml").read_text())


def _spec(height=1750.0):
    return ps.polisphere_spec(_layout(), RADII, height, NAMES)


def _standing(dtype, z=2500.0, arms="down"):
    """A person facing the camera (their left at +x), TORSO at (0, 0, z)."""
    j = {
        "HEAD": (0, -455, 0), "NECK": (0, -280, 0), "TORSO": (0, 0, 0),
        "LEFT_SHOULDER": (175, -245, 0), "RIGHT_SHOULDER": (-175, -245, 0),
        "LEFT_HIP": (96, 228, 0), "RIGHT_HIP": (-96, 228, 0),
        "LEFT_KNEE": (100, 650, 0), "RIGHT_KNEE": (-100, 650, 0),
        "LEFT_FOOT": (100, 1080, 0), "RIGHT_FOOT": (-100, 1080, 0),
    }
    if arms == "down":  # hanging, a little away from the body
        j.update({"LEFT_ELBOW": (260, 40, 0), "LEFT_HAND": (300, 310, -30),
                  "RIGHT_ELBOW": (-260, 40, 0), "RIGHT_HAND": (-300, 310, -30)})
    elif arms == "crossed":  # forearms crossing each other in front of the chest
        j.update({"LEFT_ELBOW": (230, -20, -200), "LEFT_HAND": (-150, -130, -260),
                  "RIGHT_ELBOW": (-230, -20, -200), "RIGHT_HAND": (150, -130, -260)})
    out = torch.tensor([j[n] for n in NAMES], dtype=dtype)
    out[:, 1] -= 200.0
    out[:, 2] += z
    return out


def _ray_oracle(centres, radii, fx, fy, cx, cy, H, W):
    """Naive per-pixel, per-sphere quadratic |t d - c|^2 = r^2 (float64 loops)."""
    B, S, _ = centres.shape
    depth = torch.zeros(B, 1, H, W, dtype=torch.float64)
    index = torch.full((B, 1, H, W), -1, dtype=torch.int64)
    c64, r64 = centres.double(), radii.double()
    for b in range(B):
        for v in range(H):
            for u in range(W):
                d = torch.tensor([(u - cx) / fx, (v - cy) / fy, 1.0], dtype=torch.float64)
                best, arg = math.inf, -1
                for s in range(S):
                    c, r = c64[b, s], float(r64[b, s])
                    if float(c[2]) <= r:
                        continue
                    A = float(d @ d)
                    Bq = -2.0 * float(d @ c)
                    C = float(c @ c) - r * r
                    disc = Bq * Bq - 4 * A * C
                    if disc < 0:
                        continue
                    t = (-Bq - math.sqrt(disc)) / (2 * A)
                    if t < best:
                        best, arg = t, s
                if arg >= 0:
                    depth[b, 0, v, u] = best
                    index[b, 0, v, u] = arg
    return depth, index


@pytest.mark.parametrize("dtype", DTYPES)
class TestBodySpheres:
    def test_shapes_and_counts(self, dtype):
        spec = _spec()
        c, r, pid = ps.body_spheres(_standing(dtype)[None].repeat(2, 1, 1), spec)
        S = spec.num_spheres
        layout = _layout()
        expected = layout["torso"]["rows"] * layout["torso"]["cols"] + sum(
            v["spheres"] for k, v in layout.items() if k != "torso")
        assert S == expected
        assert c.shape == (2, S, 3) and r.shape == (2, S) and pid.shape == (S,)
        assert c.dtype == dtype and r.dtype == dtype and pid.dtype == torch.int64
        assert set(pid.tolist()) == set(range(len(ps.PART_NAMES)))

    def test_chains_end_on_the_articulations(self, dtype):
        spec = _spec()
        j = _standing(dtype)
        c, r, pid = ps.body_spheres(j[None], spec)
        layout = _layout()
        for part in ("left_upper_arm", "right_forearm", "left_thigh", "right_shin"):
            idx = (pid == ps.PART_NAMES.index(part)).nonzero().flatten()
            a, b = NAMES.index(layout[part]["from"]), NAMES.index(layout[part]["to"])
            torch.testing.assert_close(c[0, idx[0]], j[a])
            torch.testing.assert_close(c[0, idx[-1]], j[b])
            # radii interpolate linearly from the first to the last
            ra, rb = float(r[0, idx[0]]), float(r[0, idx[-1]])
            lin = torch.linspace(ra, rb, len(idx), dtype=dtype)
            torch.testing.assert_close(r[0, idx], lin)
            # centres evenly spaced on the segment
            gaps = (c[0, idx[1:]] - c[0, idx[:-1]]).norm(dim=-1)
            torch.testing.assert_close(gaps, gaps.mean().expand_as(gaps))
        # named radii: upper arm from shoulder to elbow radius, in mm
        idx = (pid == ps.PART_NAMES.index("left_upper_arm")).nonzero().flatten()
        assert float(r[0, idx[0]]) == pytest.approx(0.03 * 1750)
        assert float(r[0, idx[-1]]) == pytest.approx(0.024 * 1750)
        head = (pid == 0).nonzero().flatten()
        torch.testing.assert_close(c[0, head[0]], j[0])

    def test_torso_grid_inside_the_quadrilateral(self, dtype):
        spec = _spec()
        j = _standing(dtype)
        c, _, pid = ps.body_spheres(j[None], spec)
        t = c[0, pid == ps.PART_NAMES.index("torso")]
        ls, rs, lh, rh = (j[NAMES.index(n)] for n in ("LEFT_SHOULDER", "RIGHT_SHOULDER", "LEFT_HIP", "RIGHT_HIP"))
        assert float(t[:, 1].min()) > float(ls[1]) - 1e-3 and float(t[:, 1].max()) <= float(lh[1]) + 1e-2
        assert float(t[:, 0].max()) < float(ls[0]) and float(t[:, 0].min()) > float(rs[0])
        torch.testing.assert_close(t[:, 2], torch.full_like(t[:, 2], 2500.0))

    def test_feet_point_towards_the_camera_and_hands_beyond_the_forearm(self, dtype):
        spec = _spec()
        j = _standing(dtype)
        c, _, pid = ps.body_spheres(j[None], spec)
        foot = c[0, pid == ps.PART_NAMES.index("left_foot")]
        assert float(foot[-1, 2]) == pytest.approx(2500.0 - 0.07 * 1750, abs=1e-2)
        hand = c[0, pid == ps.PART_NAMES.index("right_hand")]
        fore = j[NAMES.index("RIGHT_HAND")] - j[NAMES.index("RIGHT_ELBOW")]
        step = hand[-1] - hand[0]
        torch.testing.assert_close(step, fore / fore.norm() * 0.03 * 1750, rtol=1e-5, atol=1e-3)

    def test_per_subject_radii_and_scale(self, dtype):
        spec = _spec()
        j = _standing(dtype)[None].repeat(2, 1, 1)
        pr = torch.stack([spec.part_radii, 2 * spec.part_radii]).to(dtype)
        _, r, _ = ps.body_spheres(j, spec, part_radii=pr)
        torch.testing.assert_close(r[1], 2 * r[0])
        _, r2, _ = ps.body_spheres(j, spec, radius_scale=torch.tensor([1.0, 0.5], dtype=dtype))
        torch.testing.assert_close(r2[1], 0.5 * r2[0])
        # a taller subject's spec scales radii with height
        tall = _spec(2000.0)
        _, r3, _ = ps.body_spheres(j[:1], tall)
        torch.testing.assert_close(r3[0], r[0] * 2000.0 / 1750.0)

    def test_errors(self, dtype):
        spec = _spec()
        with pytest.raises(ValueError, match="joints_3d"):
            ps.body_spheres(torch.zeros(1, 14, 3, dtype=dtype), spec)
        with pytest.raises(ValueError, match="part_radii"):
            ps.body_spheres(_standing(dtype)[None], spec, part_radii=torch.ones(3, 2, dtype=dtype))
        bad = dict(_layout())
        bad["left_thigh"] = dict(bad["left_thigh"], to="LEFT_TOE")
        with pytest.raises(ValueError, match="left_thigh.to"):
            ps.polisphere_spec(bad, RADII, 1750.0, NAMES)
        bad = dict(_layout())
        bad["head"] = dict(bad["head"], radii="skull")
        with pytest.raises(ValueError, match="head.radii"):
            ps.polisphere_spec(bad, RADII, 1750.0, NAMES)
        bad = dict(_layout())
        del bad["neck"]
        with pytest.raises(ValueError, match="missing parts"):
            ps.polisphere_spec(bad, RADII, 1750.0, NAMES)


@pytest.mark.parametrize("dtype", DTYPES)
class TestRender:
    def test_single_sphere_centre_depth_and_silhouette(self, dtype):
        cam = PinholeCamera(300.0, 300.0, 40.0, 30.0, 81, 61)
        z, r = 2000.0, 200.0
        # centre on the ray of pixel (52, 21)
        u0, v0 = 52, 21
        c = torch.tensor([[[(u0 - 40.0) * z / 300.0, (v0 - 30.0) * z / 300.0, z]]], dtype=dtype)
        rad = torch.tensor([[r]], dtype=dtype)
        d = ps.render_depth(c, rad, cam, 61, 81)
        assert d.shape == (1, 1, 61, 81) and d.dtype == dtype
        dist = float(c.double().norm())
        expect = z * (1 - r / dist)  # the ray through the centre, z component of its entry point
        assert float(d[0, 0, v0, u0]) == pytest.approx(expect, rel=1e-6)
        # on-axis sphere: silhouette is a circle of radius f r / sqrt(z^2 - r^2)
        c0 = torch.tensor([[[0.0, 0.0, z]]], dtype=dtype)
        d0 = ps.render_depth(c0, rad, cam, 61, 81)
        R = 300.0 * r / math.sqrt(z * z - r * r)
        row = (d0[0, 0, 30] > 0).nonzero().flatten()
        assert int(row.min()) == 40 - math.floor(R) and int(row.max()) == 40 + math.floor(R)
        col = (d0[0, 0, :, 40] > 0).nonzero().flatten()
        assert int(col.min()) == 30 - math.floor(R) and int(col.max()) == 30 + math.floor(R)
        # every hit pixel lies within the analytic circle and none outside is missed
        vv, uu = torch.meshgrid(torch.arange(61.0), torch.arange(81.0), indexing="ij")
        inside = ((uu - 40) ** 2 + (vv - 30) ** 2) <= R * R
        assert torch.equal(d0[0, 0] > 0, inside)
        # the nearest point (z - r) lies on the optical axis, seen by the principal-point pixel
        assert float(d0[0, 0, 30, 40]) == pytest.approx(z - r, rel=1e-6)
        assert float(d0[d0 > 0].min()) == pytest.approx(z - r, rel=1e-6)

    def test_z_buffer_two_spheres(self, dtype):
        cam = PinholeCamera(200.0, 200.0, 32.0, 24.0, 64, 48)
        near = torch.tensor([-100.0, 0.0, 1800.0], dtype=dtype)
        far = torch.tensor([100.0, 0.0, 2200.0], dtype=dtype)
        rad = torch.tensor([[250.0, 400.0]], dtype=dtype)
        for order in ((0, 1), (1, 0)):
            c = torch.stack([near, far])[list(order)][None]
            rr = rad[:, list(order)]
            R = ps.render(c, rr, torch.tensor([7, 9])[list(order)], cam, 48, 64)
            near_idx = order.index(0)
            # the pixel looking at the near sphere's centre sees the near sphere
            u = int(round(32 + 200 * -100.0 / 1800.0))
            assert int(R.index[0, 0, 24, u]) == near_idx and int(R.part[0, 0, 24, u]) == 7
            assert float(R.depth[0, 0, 24, u]) < 1800.0
            # the far sphere's right side is visible
            assert int(R.index[0, 0, 24, 50]) == 1 - near_idx and int(R.part[0, 0, 24, 50]) == 9
            if order == (0, 1):
                ref = R.depth
            else:
                torch.testing.assert_close(R.depth, ref)
        # where both cover a pixel, the depth is the smaller of the two single renders
        d_near = ps.render_depth(near[None, None], rad[:, :1], cam, 48, 64)
        d_far = ps.render_depth(far[None, None], rad[:, 1:], cam, 48, 64)
        both = (d_near > 0) & (d_far > 0)
        assert bool(both.any())
        torch.testing.assert_close(ref[both], torch.minimum(d_near, d_far)[both])

    def test_matches_naive_oracle_and_batch_equals_loop(self, dtype):
        g = torch.Generator().manual_seed(3)
        B, S, H, W = 3, 7, 24, 32
        cam = PinholeCamera(40.0, 44.0, 15.5, 11.0, W, H)
        c = torch.stack([
            (torch.rand(B, S, generator=g) - 0.5) * 1600,
            (torch.rand(B, S, generator=g) - 0.5) * 1200,
            1500 + torch.rand(B, S, generator=g) * 1500,
        ], -1).to(dtype)
        r = (100 + torch.rand(B, S, generator=g) * 300).to(dtype)
        c[0, 0] = torch.tensor([0.0, 0.0, 200.0])  # partly behind the camera: never drawn
        pid = torch.arange(S) % 3
        R = ps.render(c, r, pid, cam, H, W)
        depth, index = _ray_oracle(c, r, cam.fx, cam.fy, cam.cx, cam.cy, H, W)
        tol = 1e-3 if dtype == torch.float32 else 1e-9
        torch.testing.assert_close(R.depth.double(), depth, rtol=tol, atol=tol * 1000)
        # index equal except where two spheres are within rounding of each other
        assert float((R.index != index).double().mean()) < 0.002
        torch.testing.assert_close(R.part, torch.where(index >= 0, pid[index.clamp_min(0)], -1))
        for b in range(B):
            Rb = ps.render(c[b:b + 1], r[b:b + 1], pid, cam, H, W)
            for name in ("depth", "index", "part", "normal", "points"):
                torch.testing.assert_close(getattr(Rb, name), getattr(R, name)[b:b + 1])
        torch.testing.assert_close(ps.render_depth(c, r, cam, H, W), R.depth)

    def test_sparse_hits_equal_dense_render(self, dtype):
        spec = _spec()
        j = torch.stack([_standing(dtype), _standing(dtype, z=3200.0, arms="crossed")])
        c, r, pid = ps.body_spheres(j, spec)
        cam = cad60_perspective()
        R = ps.render(c, r, pid, cam, 240, 320)
        h = ps.render_hits(c, r, pid, cam, 240, 320)
        covered = (R.index >= 0).view(2, -1)
        b, p = covered.nonzero(as_tuple=True)
        assert torch.equal(h.batch, b) and torch.equal(h.pixel, p)  # raster order
        torch.testing.assert_close(h.depth, R.depth.view(2, -1)[b, p])
        assert torch.equal(h.index, R.index.view(2, -1)[b, p]) and torch.equal(h.part, R.part.view(2, -1)[b, p])
        torch.testing.assert_close(h.normal, R.normal.view(2, 3, -1)[b, :, p])
        torch.testing.assert_close(h.points, R.points.view(2, 3, -1)[b, :, p])

    def test_normals_and_points_on_the_surface(self, dtype):
        spec = _spec()
        c, r, pid = ps.body_spheres(_standing(dtype)[None], spec)
        cam = cad60_perspective()
        R = ps.render(c, r, pid, cam, 240, 320)
        m = R.index[0, 0] >= 0
        assert int(m.sum()) > 3000
        n = R.normal[0].permute(1, 2, 0)[m]
        torch.testing.assert_close(n.norm(dim=-1), torch.ones(n.shape[0], dtype=dtype))
        p = R.points[0].permute(1, 2, 0)[m]
        idx = R.index[0, 0][m]
        dist = (p - c[0, idx]).norm(dim=-1)
        torch.testing.assert_close(dist, r[0, idx], rtol=1e-3 if dtype == torch.float32 else 1e-9, atol=0.5 if dtype == torch.float32 else 1e-6)
        torch.testing.assert_close(p[:, 2], R.depth[0, 0][m])
        # normals face the camera: n . (viewing ray) <= 0
        assert bool(((n * p).sum(-1) <= 1e-6 * p.norm(dim=-1)).all())
        # the projected joints land on body pixels (the labels/pixels agreement)
        uv = cam.project(_standing(dtype)).round().long()
        for k in range(15):
            assert bool(m[uv[k, 1], uv[k, 0]])

    def test_boxes_contain_the_silhouette(self, dtype):
        spec = _spec()
        c, r, pid = ps.body_spheres(_standing(dtype)[None], spec)
        cam = cad60_perspective()
        lo, hi = ps.sphere_boxes(c, r, cam)
        R = ps.render(c[:, :30], r[:, :30], None, cam, 240, 320)
        for s in range(30):
            single = ps.render_depth(c[:, s:s + 1], r[:, s:s + 1], cam, 240, 320)[0, 0] > 0
            vs, us = single.nonzero(as_tuple=True)
            assert float(us.min()) >= float(lo[0, s, 0]) and float(us.max()) <= float(hi[0, s, 0])
            assert float(vs.min()) >= float(lo[0, s, 1]) and float(vs.max()) <= float(hi[0, s, 1])
            # tight: the sampled silhouette reaches within 2 pixels of the exact extremes
            # (the extreme point of the ellipse falls between pixel rows/columns)
            assert float(us.min()) - float(lo[0, s, 0]) < 2.0 and float(hi[0, s, 0]) - float(us.max()) < 2.0
            assert float(vs.min()) - float(lo[0, s, 1]) < 2.0 and float(hi[0, s, 1]) - float(vs.max()) < 2.0
        assert R.part.max() < 30

    def test_shade_and_overlay(self, dtype):
        cam = PinholeCamera(100.0, 100.0, 20.0, 20.0, 41, 41)
        c = torch.tensor([[[0.0, 0.0, 2000.0]]], dtype=dtype)
        r = torch.tensor([[300.0]], dtype=dtype)
        R = ps.render(c, r, torch.tensor([0]), cam, 41, 41)
        alb = torch.tensor([[[0.8, 0.4, 0.2]]], dtype=dtype)
        img = ps.shade(R, alb, light=(0.0, 0.0, -1.0), ambient=0.25)
        # at the centre the normal points at the light: full albedo
        torch.testing.assert_close(img[0, :, 20, 20], alb[0, 0], rtol=1e-5, atol=1e-5)
        # toward the rim: darker, never below ambient
        assert float(img[0, 0, 20, 33]) < float(img[0, 0, 20, 20])
        m = R.index[0, 0] >= 0
        assert float(img[0, 0][m].min()) >= 0.25 * 0.8 - 1e-6
        assert float(img[0][:, ~m].abs().max()) == 0.0
        base = torch.full((1, 3, 41, 41), 100.0, dtype=dtype)
        ov = ps.overlay(base, R, alb[0], alpha=0.5)
        torch.testing.assert_close(ov[0][:, ~m], base[0][:, ~m])
        assert not torch.equal(ov[0][:, m], base[0][:, m])

    def test_figure4_colours(self, dtype):
        spec = _spec()
        col = ps.articulation_colours(spec, dtype)
        assert col.shape == (spec.num_spheres, 3) and col.dtype == dtype
        green = col[:, 1] > col[:, 0]
        pid = spec.part_id
        arm = (pid == ps.PART_NAMES.index("left_upper_arm")).nonzero().flatten()
        assert bool(green[arm[0]]) and bool(green[arm[-1]]) and not bool(green[arm[1:-1]].any())
        assert bool(green[(pid == 0).nonzero().flatten()].all())  # head on its joint
        torso = pid == ps.PART_NAMES.index("torso")
        assert not bool(green[torso].any())  # the inset torso grid sits on no joint

    def test_errors(self, dtype):
        cam = cad60_perspective()
        c = torch.zeros(1, 2, 3, dtype=dtype)
        c[..., 2] = 1000
        with pytest.raises(ValueError, match="radii"):
            ps.render_depth(c, torch.ones(1, 3, dtype=dtype), cam, 10, 10)
        with pytest.raises(ValueError, match="radii"):
            ps.render_depth(c, -torch.ones(1, 2, dtype=dtype), cam, 10, 10)
        with pytest.raises(ValueError, match="H"):
            ps.render_depth(c, torch.ones(1, 2, dtype=dtype), cam, 0, 10)
        with pytest.raises(ValueError, match="camera"):
            ps.render_depth(c, torch.ones(1, 2, dtype=dtype), object(), 10, 10)


@pytest.mark.parametrize("dtype", DTYPES)
class TestCollisions:
    def test_crossed_arms_collide_apart_do_not(self, dtype):
        spec = _spec()
        j = torch.stack([_standing(dtype, arms="down"), _standing(dtype, arms="crossed")])
        c, r, pid = ps.body_spheres(j, spec)
        hit = ps.collisions(c, r, pid, spec.adjacent, margin=5.0)
        assert hit.tolist() == [False, True]
        pairs = ps.collision_pairs(c, r, pid, spec.adjacent, margin=5.0)
        lf, rf = ps.PART_NAMES.index("left_forearm"), ps.PART_NAMES.index("right_forearm")
        assert bool(pairs[1, lf, rf]) and bool(pairs[1, rf, lf])
        assert torch.equal(pairs, pairs.transpose(1, 2))

    def test_matches_sphere_pair_loop(self, dtype):
        spec = _spec()
        j = torch.stack([_standing(dtype, arms="down"), _standing(dtype, arms="crossed")])
        g = torch.Generator().manual_seed(0)
        j = j + (torch.randn(j.shape, generator=g) * 60).to(dtype)
        c, r, pid = ps.body_spheres(j, spec)
        pairs = ps.collision_pairs(c, r, pid, spec.adjacent, margin=10.0)
        P = len(ps.PART_NAMES)
        for b in range(2):
            ref = torch.zeros(P, P, dtype=torch.bool)
            for s in range(c.shape[1]):
                for t in range(c.shape[1]):
                    p, q = int(pid[s]), int(pid[t])
                    if spec.adjacent[p, q]:
                        continue
                    if float((c[b, s] - c[b, t]).norm()) < float(r[b, s] + r[b, t]) - 10.0:
                        ref[p, q] = True
            assert torch.equal(pairs[b], ref)

    def test_adjacent_parts_are_exempt(self, dtype):
        spec = _spec()
        c, r, pid = ps.body_spheres(_standing(dtype)[None], spec)
        # with the exemption removed, touching articulations count as collisions
        none = torch.zeros_like(spec.adjacent)
        assert bool(ps.collisions(c, r, pid, none)[0])
        assert bool(spec.adjacent.diagonal().all())


def test_gradcheck_float64():
    """Depth is differentiable in the centres and radii (away from silhouette changes), the
    sphere placement in the joints."""
    dtype = torch.float64
    cam = PinholeCamera(20.0, 20.0, 5.5, 4.5, 12, 10)
    c = torch.tensor([[[0.0, 0.0, 1000.0], [60.0, 30.0, 1200.0]]], dtype=dtype, requires_grad=True)
    r = torch.tensor([[200.0, 250.0]], dtype=dtype, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c, r: ps.render_depth(c, r, cam, 10, 12), (c, r))
    spec = _spec()
    j = _standing(dtype).unsqueeze(0).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda j: ps.body_spheres(j, spec)[0][:, ::9], (j,))


@pytest.mark.parametrize("dtype", DTYPES)
def test_module_equals_functions(dtype):
    spec = _spec()
    body = ps.PolisphereBody(spec)
    j = torch.stack([_standing(dtype), _standing(dtype, arms="crossed")])
    c, r, pid = body(j)
    c2, r2, pid2 = ps.body_spheres(j, spec)
    assert torch.equal(c, c2) and torch.equal(r, r2) and torch.equal(pid, pid2)
    cam = cad60_perspective()
    torch.testing.assert_close(body.render(j, cam, 240, 320).depth, ps.render_depth(c2, r2, cam, 240, 320))
    assert body.collisions(j, 5.0).tolist() == ps.collisions(c2, r2, pid2, spec.adjacent, 5.0).tolist()
    assert set(dict(body.named_buffers())) >= {"weights", "part_radii", "adjacent"}
    with pytest.raises(ValueError, match="spec"):
        ps.PolisphereBody({"head": 1})
