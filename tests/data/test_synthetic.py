"""Tests of dpm4d_torch.data.synthetic: determinism, labels vs. images, the Kinect model,
empty scenes, the unregistered rig, ensure_dataset."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dpm4d_torch.data import synthetic as sy
from dpm4d_torch.data.cad60 import CAD60Dataset, JOINT_NAMES
from dpm4d_torch.geometry.camera import PinholeCamera, cad60_perspective, load_rig
from dpm4d_torch.geometry.registration import register_depth
from dpm4d_torch.kinematics import polisphere as ps

DTYPES = [torch.float32, torch.float64]


pytestmark = pytest.mark.usefixtures("one_thread")
TINY = dict(subjects=2, videos=1, frames=3, seed=5, empty_frames=2)


@pytest.fixture(scope="module")
def config():
    return sy.load_generator_config()


@pytest.fixture(scope="module")
def no_occluder(config):
    """Whole people, nothing in front of them: no occluding box, counter or close person."""
    cfg = copy.deepcopy(config)
    cfg["generator"]["scene"].update(occluder=0.0, counter=0.0, close=0.0)
    return cfg


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, config) -> Path:
    root = tmp_path_factory.mktemp("syn") / "a"
    return sy.ensure_dataset(root, config=config, **TINY)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


class TestDataset:
    def test_layout_and_reader(self, tiny):
        for k in (1, 2):
            assert (tiny / f"data{k}" / "activityLabel.txt").is_file()
        assert (tiny / "camera.json").is_file() and (tiny / sy.MANIFEST).is_file()
        rig = load_rig(tiny / "camera.json")  # registered: CAD-60's perspective preset for both
        assert rig == sy.make_rig(False) and rig.rgb == cad60_perspective() and rig.depth == rig.rgb
        torch.testing.assert_close(rig.transform(), torch.eye(4, dtype=torch.float64))
        assert sorted(p.name for p in (tiny / "negatives").iterdir()) == [
            "Depth_1.png", "Depth_2.png", "RGB_1.png", "RGB_2.png"]
        ds = CAD60Dataset(tiny, subjects=[1, 2])
        assert len(ds) == 2 * 1 * 3
        it = ds[0]
        assert it["rgb"].shape == (3, 240, 320) and it["rgb"].dtype == torch.uint8
        assert it["depth"].shape == (1, 240, 320) and it["mask"].shape == (1, 240, 320)
        assert it["activity"] in sy.load_generator_config()["generator"]["activities"]
        torch.testing.assert_close(it["confidence"], torch.ones(15))
        # orientations come from the body model: proper rotations, not the identity
        R = it["orientations"]
        torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3).expand(11, 3, 3), atol=1e-5, rtol=0)
        assert float((R - torch.eye(3)).abs().max()) > 0.05
        # CAD-60-like zero bands at the top and right of the depth image
        top, right = sy.load_generator_config()["generator"]["kinect"]["border_px"]
        assert float(it["depth"][0, :top].abs().max()) == 0 and float(it["depth"][0, :, -right:].abs().max()) == 0
        assert float((it["depth"][0, top:, :-right] > 0).double().mean()) > 0.5
        # the person stands 1.5-4.5 m away (scene.close_distance / distance)
        assert 1400 < float(it["joints_3d"][JOINT_NAMES.index("TORSO"), 2]) < 4500

    def test_deterministic_same_bytes(self, tmp_path, tiny, config):
        again = sy.generate_dataset(tmp_path / "b", config=config, **TINY)
        a, b = _files(tiny), _files(again)
        a.pop(sy.MANIFEST)
        assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)
        other = sy.generate_dataset(tmp_path / "c", config=config, **dict(TINY, seed=6, empty_frames=0))
        assert (other / "data1").is_dir()
        c = _files(other)
        shared = [k for k in c if k.endswith("RGB_1.png")]
        assert shared and all(c[k] != a.get(k) for k in shared)

    def test_cli(self, tmp_path, tiny):
        rc = sy.main([str(tmp_path / "cli"), "--subjects", "2", "--videos", "1", "--frames", "3", "--seed", "5",
                      "--empty", "2", "--quiet"])
        assert rc == 0
        assert _files(tmp_path / "cli") == _files(tiny)

    def test_joints_land_on_the_person(self, tiny):
        ds = CAD60Dataset(tiny, subjects=[1, 2])
        names = ("HEAD", "TORSO", "LEFT_HAND", "RIGHT_HAND", "LEFT_FOOT", "RIGHT_FOOT")
        n_checked = 0
        for i in range(len(ds)):
            it = ds[i]
            m = it["mask"][0]
            assert int(m.sum()) > 1500  # a person, in view
            for name in names:
                j = JOINT_NAMES.index(name)
                u, v = (int(math.floor(float(c) + 0.5)) for c in it["joints_2d"][j])
                inside = 0 <= u < 320 and 0 <= v < 240
                assert inside or name != "TORSO"  # a close person may leave the frame, not its torso
                assert bool(it["visible"][j]) == inside
                if not inside:
                    continue
                if not bool(m[v, u]):
                    # only furniture in front of the person may hide a joint: the depth there is nearer
                    d = float(it["depth"][0, v, u])
                    assert d == 0 or d < float(it["joints_3d"][j, 2]) - 50
                    continue
                assert bool(m[v, u]), f"frame {i}: {name} at ({u}, {v}) is not a person pixel"
                n_checked += 1
            # the mask agrees with the depth image: person pixels lie in front of the rest
            d = it["depth"][0]
            pz = d[m & (d > 0)]
            bz = d[~m & (d > 0)]
            assert float(pz.median()) < float(bz.median())
        assert n_checked >= len(ds) * 4

    @pytest.mark.parametrize("activity", list(sy.load_generator_config()["generator"]["activities"]))
    def test_every_activity_in_view_without_occluders(self, activity, no_occluder):
        subj = sy.make_subject(3, 1, no_occluder)
        rig = sy.make_rig(False, no_occluder)
        vid = sy.generate_video(subj, activity, 4, sy._gen(1, activity), rig, no_occluder)
        cam = rig.rgb
        uv = cam.project(vid.joints_3d.float())
        idx = uv.round().long()
        assert bool(((idx[..., 0] >= 0) & (idx[..., 0] < 320) & (idx[..., 1] >= 0) & (idx[..., 1] < 240)).all())
        for t in range(4):
            hit = vid.mask[t, 0][idx[t, :, 1], idx[t, :, 0]]
            assert bool(hit.all()), f"{activity}: joints off the mask {[JOINT_NAMES[j] for j in (~hit).nonzero().flatten()]}"
        assert 2000 < vid.person_distance < 4500

    def test_close_people_leave_the_frame_torso_in_view(self, no_occluder):
        cfg = copy.deepcopy(no_occluder)
        cfg["generator"]["scene"]["close"] = 1.0
        rig = sy.make_rig(False, cfg)
        out = 0
        for k in range(6):
            subj = sy.make_subject(k + 1, 3, cfg)
            vid = sy.generate_video(subj, "waving", 3, sy._gen(3, k), rig, cfg)
            uv = rig.rgb.project(vid.joints_3d.float())
            inside = rig.rgb.contains(uv)
            assert bool(inside[:, JOINT_NAMES.index("TORSO")].all())
            assert float(vid.person_distance) < 2600  # close_distance, pushed back at most a little
            out += int((~inside).sum())
        assert out > 0  # some joints beyond the frame: truncated people

    def test_seated_activities_get_a_chair_under_the_thighs(self, no_occluder):
        seated = [a for a, sp in no_occluder["generator"]["activities"].items() if isinstance(sp, dict) and sp.get("seat")]
        assert seated
        rig = sy.make_rig(False, no_occluder)
        subj = sy.make_subject(1, 2, no_occluder)
        for act in seated:
            vid = sy.generate_video(subj, act, 2, sy._gen(2, act), rig, no_occluder)
            boxes = vid.room.boxes
            assert boxes.shape[0] >= 2
            seat = boxes[-2]
            j = vid.joints_3d  # depth camera frame; the hips lie above the seat's footprint
            hips = j[:, [JOINT_NAMES.index("LEFT_HIP"), JOINT_NAMES.index("RIGHT_HIP")]]
            knee = j[:, JOINT_NAMES.index("LEFT_KNEE")]
            assert float(seat[0, 1]) < -300  # its top is 30 cm or more above the floor
            # seated: the knees are nearer the camera than the hips (thighs towards it)
            assert bool((knee[:, 2] < hips[:, :, 2].mean(1) - 150).all())

    def test_counter_stands_between_camera_and_person(self, config):
        cfg = copy.deepcopy(config)
        cfg["generator"]["scene"].update(counter=1.0, furniture=0.0, occluder=0.0)
        room = sy.make_room(sy._gen(4), cfg, 0.0, 3000.0)
        (lo, hi), = room.boxes.tolist()
        lo_h, hi_h = cfg["generator"]["scene"]["counter_height"]
        assert hi[2] < 3000.0 - 300 and lo_h <= -lo[1] <= hi_h  # in front of the person, waist high

    def test_stands_on_the_floor(self, config):
        subj = sy.make_subject(2, 0, config)
        m = sy.activity_motion("stepping", subj.body, 10, 15.0, sy._gen(2), config)
        _, _, c, r, _ = sy._pose_in_room(subj, m, 100.0, 3000.0)
        # room frame, y down, floor y = 0: the lowest sphere of every frame touches it
        torch.testing.assert_close((c[..., 1] + r).amax(1), torch.zeros(10, dtype=torch.float64), atol=1e-6, rtol=0)


class TestMotion:
    def test_smooth_within_limits_and_deterministic(self, config):
        subj = sy.make_subject(1, 0, config)
        for act in config["generator"]["activities"]:
            m1 = sy.activity_motion(act, subj.body, 30, 15.0, sy._gen(0, act), config)
            m2 = sy.activity_motion(act, subj.body, 30, 15.0, sy._gen(0, act), config)
            for k in m1:
                assert torch.equal(m1[k], m2[k])
            q = m1["q"]
            lim = subj.body.limits
            assert bool(((q >= lim[..., 0] - 1e-9) & (q <= lim[..., 1] + 1e-9)).all())
            # smooth: no joint moves more than 25 degrees between frames at 15 fps
            assert float((q[1:] - q[:-1]).abs().max()) < math.radians(25)
            assert float((m1["yaw"][1:] - m1["yaw"][:-1]).abs().max()) < math.radians(10)
        moving = sy.activity_motion("waving", subj.body, 30, 15.0, sy._gen(0), config)["q"]
        assert float(moving[:, 1, 2].std()) > math.radians(3)  # the right elbow waves
        with pytest.raises(ValueError, match="activity"):
            sy.activity_motion("juggling", subj.body, 3, 15.0, sy._gen(0), config)

    def test_subjects_differ_and_repeat(self, config):
        a, b, a2 = sy.make_subject(1, 0, config), sy.make_subject(2, 0, config), sy.make_subject(1, 0, config)
        assert a.height == a2.height and a.shirt == a2.shirt and torch.equal(a.body.limb_lengths, a2.body.limb_lengths)
        lo, hi = config["generator"]["subject"]["height"]
        assert lo <= a.height <= hi and lo <= b.height <= hi
        assert a.height != b.height
        with pytest.raises(ValueError, match="index"):
            sy.make_subject(0, 0, config)


@pytest.mark.parametrize("dtype", DTYPES)
class TestKinect:
    def _plane(self, z, dtype, n=120):
        return torch.full((1, 1, n, n), float(z), dtype=dtype)

    def test_noise_grows_with_z_squared(self, dtype):
        g = torch.Generator().manual_seed(0)
        stds = {}
        for z in (1000.0, 2000.0, 3000.0, 4000.0):
            out = sy.kinect_depth(self._plane(z, dtype), 285.0, g, shadow=False, edge_drop=0.0, random_drop=0.0)
            assert out.dtype == dtype
            err = out.double() - z
            assert float(err.mean().abs()) < 0.05 * 1.42e-6 * z * z + 1.0  # unbiased
            stds[z] = float(err.std())
        # sigma_z = z^2 sqrt(sigma_d^2 + step^2 / 12) / (f b): 1.42e-6 z^2 with the defaults
        expect = lambda z: z * z * math.sqrt(0.05 ** 2 + 0.125 ** 2 / 12) / (580.0 * 75.0)  # noqa: E731
        for z in (2000.0, 3000.0, 4000.0):
            assert stds[z] == pytest.approx(expect(z), rel=0.12)
        assert stds[4000.0] / stds[2000.0] == pytest.approx(4.0, rel=0.15)
        assert stds[1000.0] < stds[2000.0] < stds[3000.0] < stds[4000.0]

    def test_quantised_whole_mm_and_range(self, dtype):
        g = torch.Generator().manual_seed(1)
        out = sy.kinect_depth(self._plane(3000.0, dtype), 285.0, g, shadow=False, edge_drop=0.0, random_drop=0.0)
        assert torch.equal(out, out.round())
        levels = torch.unique(out)
        assert len(levels) < 12  # disparity steps, ~26 mm apart at 3 m
        assert float((levels[1:] - levels[:-1]).min()) > 20.0
        far = sy.kinect_depth(self._plane(5000.0, dtype), 285.0, g)
        assert float(far.abs().max()) == 0.0
        near = sy.kinect_depth(self._plane(300.0, dtype), 285.0, g)
        assert float(near.abs().max()) == 0.0
        none = sy.kinect_depth(torch.zeros(1, 1, 8, 8, dtype=dtype), 285.0, g)
        assert float(none.abs().max()) == 0.0

    def test_projector_shadow_on_the_left_of_an_object(self, dtype):
        g = torch.Generator().manual_seed(2)
        d = self._plane(3000.0, dtype)
        d[..., 40:80, 50:80] = 1500.0
        out = sy.kinect_depth(d, 285.0, g, disparity_noise_px=0.0, edge_drop=0.0, random_drop=0.0)
        # wall pixel u is hidden from the projector when an object pixel u' >= 50 has
        # u' - f b / 1500 <= u - f b / 3000, i.e. u >= 50 - f b (1/1500 - 1/3000) = 42.875
        row = out[0, 0, 60]
        lost = (row == 0).nonzero().flatten()
        assert lost.tolist() == list(range(43, 50))
        assert bool((row[80:] > 0).all()) and bool((row[50:80] > 0).all())
        # rows that do not see the object have no shadow
        assert bool((out[0, 0, 0] > 0).all())

    def test_edge_and_random_dropout(self, dtype):
        g = torch.Generator().manual_seed(3)
        d = self._plane(2000.0, dtype, 200)
        d[..., :, 100:] = 3000.0
        out = sy.kinect_depth(d, 285.0, g, shadow=False, edge_drop=1.0, random_drop=0.01)
        assert bool((out[0, 0, :, 99:101] == 0).all())  # both sides of the jump
        frac = float((out[0, 0, :, :90] == 0).double().mean())
        assert 0.005 < frac < 0.02

    def test_errors(self, dtype):
        with pytest.raises(ValueError, match="depth"):
            sy.kinect_depth(-self._plane(1000.0, dtype), 285.0)
        with pytest.raises(ValueError, match="depth"):
            sy.kinect_depth(torch.ones(2, 2, dtype=dtype), 285.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_render_room_analytic(dtype, config):
    g = torch.Generator().manual_seed(4)
    room = sy.make_room(g, config, 0.0, 3000.0, occluder=False)
    from dataclasses import replace

    room = replace(room, pitch=0.0, boxes=torch.zeros(0, 2, 3, dtype=torch.float64), side_wall=None)
    cam = PinholeCamera(285.0, 285.0, 160.0, 120.0, 320, 240)
    depth, rgb = sy.render_room(room, cam, room.cam_from_room(), dtype)
    assert depth.shape == (1, 240, 320) and rgb.shape == (3, 240, 320) and depth.dtype == dtype
    # the back wall, seen on the optical axis, at its distance
    assert float(depth[0, 120, 160]) == pytest.approx(room.back_wall, rel=1e-6)
    # the floor (y = camera height below the camera, level camera): z = h fy / (v - cy)
    for v in (200, 239):
        z = room.camera_height * 285.0 / (v - 120.0)
        if z < room.back_wall:
            assert float(depth[0, v, 30]) == pytest.approx(z, rel=1e-6)
    assert float(rgb.min()) >= 0 and float(rgb.max()) <= 1
    d2, none = sy.render_room(room, cam, room.cam_from_room(), dtype, colour=False)
    assert none is None and torch.equal(d2, depth)


def test_empty_scenes_have_no_person(config):
    config = copy.deepcopy(config)
    config["generator"]["rgb_blur"] = 0.0  # compare pixel by pixel with the room
    config["generator"]["kinect"]["border_px"] = [0, 0]
    subj = sy.make_subject(1, 0, config)
    rig = sy.make_rig(False, config)
    vid = sy.generate_video(subj, "waving", 3, sy._gen(9), rig, config, person=False)
    assert not bool(vid.mask.any()) and not bool(vid.mask_rgb.any())
    d, rgb = sy.render_room(vid.room, rig.rgb, vid.room.cam_from_room())
    assert torch.equal(vid.true_depth, d.expand_as(vid.true_depth))
    # colour = the room plus sensor noise only (sigma 2 levels; nothing person-shaped)
    diff = (vid.rgb.float() - (rgb * 255).round()).abs()
    assert float(diff.max()) <= 6 * float(config["generator"]["rgb_noise"]) + 1
    # and with the person, the frames differ from the room exactly on the person
    vp = sy.generate_video(subj, "waving", 3, sy._gen(9), rig, config)
    dp, rgbp = sy.render_room(vp.room, rig.rgb, vp.room.cam_from_room())
    diffp = (vp.rgb.float() - (rgbp * 255).round()).abs().amax(1, keepdim=True)
    assert bool((diffp[~vp.mask_rgb] <= 6 * 2.0 + 1).all())
    assert float((diffp[vp.mask_rgb] > 13).double().mean()) > 0.5


def test_unregistered_rig_and_registration(tmp_path, config):
    rig = sy.make_rig(True, config)
    assert rig.depth != rig.rgb
    T = rig.transform(torch.float64)
    torch.testing.assert_close(T[:3, 3], torch.tensor(config["generator"]["unregistered"]["offset_mm"], dtype=torch.float64))
    subj = sy.make_subject(2, 0, config)
    vid = sy.generate_video(subj, "stretching", 2, sy._gen(3), rig, config)
    person = torch.where(vid.mask, vid.true_depth, torch.zeros_like(vid.true_depth))
    reg = register_depth(person, rig.depth, rig.rgb, rig.transform(torch.float32))
    reg_mask = reg > 0

    def iou(a, b):
        return float((a & b).sum()) / float((a | b).sum())

    good = iou(reg_mask, vid.mask_rgb)
    raw = iou(vid.mask, vid.mask_rgb)
    assert good > 0.9 and good > raw + 0.05, (good, raw)
    # written and read back: the rig round-trips and joints_2d land on the registered person
    out = sy.generate_dataset(tmp_path / "u", subjects=1, videos=1, frames=2, seed=1, unregistered=True, config=config)
    assert load_rig(out / "camera.json") == rig
    ds = CAD60Dataset(out, subjects=[1])
    it = ds[0]
    dep = torch.where(it["mask"], it["depth"], torch.zeros_like(it["depth"]))[None]
    reg = register_depth(dep, rig.depth, rig.rgb, rig.transform(torch.float32))[0, 0]
    # fill the splatting holes and sensor dropouts with a 3x3 max before the look-up
    reg = torch.nn.functional.max_pool2d(reg[None, None], 5, 1, 2)[0, 0]
    for name in ("HEAD", "TORSO"):
        u, v = (int(math.floor(float(c) + 0.5)) for c in it["joints_2d"][JOINT_NAMES.index(name)])
        assert float(reg[v, u]) > 0


class TestEnsure:
    def test_skip_regenerate_and_refuse(self, tmp_path, config):
        root = tmp_path / "d"
        params = dict(subjects=1, videos=1, frames=2, seed=0, empty_frames=1)
        sy.ensure_dataset(root, config=config, **params)
        man = json.loads((root / sy.MANIFEST).read_text())
        assert man["params"]["frames"] == 2
        f = root / "data1"
        stamp = {p: p.stat().st_mtime_ns for p in root.rglob("*.png")}
        sy.ensure_dataset(root, config=config, **params)  # complete and equal: untouched
        assert {p: p.stat().st_mtime_ns for p in root.rglob("*.png")} == stamp
        sy.ensure_dataset(root, config=config, **dict(params, frames=3))  # changed: regenerated
        assert len(list(f.glob("*/RGB_*.png"))) == 3
        assert json.loads((root / sy.MANIFEST).read_text())["params"]["frames"] == 3
        # a different config (e.g. the body) also regenerates
        cfg2 = copy.deepcopy(config)
        cfg2["generator"]["rgb_noise"] = 3.0
        sy.ensure_dataset(root, config=cfg2, **dict(params, frames=3))
        assert json.loads((root / sy.MANIFEST).read_text())["params"]["config_sha256"] != man["params"]["config_sha256"]
        # nothing left behind beside the root
        assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]
        # an incomplete dataset (no manifest) of someone else's is never replaced
        other = tmp_path / "other"
        other.mkdir()
        (other / "notes.txt").write_text("mine")
        with pytest.raises(ValueError, match="refusing"):
            sy.ensure_dataset(other, config=config, **params)
        assert (other / "notes.txt").read_text() == "mine"

    def test_bad_arguments(self, tmp_path, config):
        with pytest.raises(ValueError, match="frames"):
            sy.generate_dataset(tmp_path / "x", frames=0, config=config)
        with pytest.raises(ValueError, match="seed"):
            sy.generate_dataset(tmp_path / "x", seed=-1, config=config)
        with pytest.raises(ValueError, match="no such file"):
            sy.load_generator_config(tmp_path / "missing.yaml")
