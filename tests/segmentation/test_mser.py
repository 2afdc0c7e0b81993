from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera, cad60_perspective
from dpm4d_torch.geometry.registration import register_depth
from dpm4d_torch.geometry.rigid import make_transform, rotation_about_axis
from dpm4d_torch.segmentation import mser as M
from dpm4d_torch.segmentation.mser import (
    MSERSegmenter,
    MSERSettings,
    apply_mask,
    foreground_mask,
    mask_iou,
    to_gray8,
)
from dpm4d_torch.segmentation.scenes import render_person_scene

DTYPES = [torch.float32, torch.float64]
CONFIG = Path(__file__).resolve().parents[2] / "configs" / "segmentation" / "mser.yaml"
KINECT2 = "refdata/kinect2-lmb-rgbd-pose3d"


@pytest.fixture(scope="module")
def scenes():
    return [render_person_scene(s) for s in range(5)]


@pytest.fixture(scope="module")
def empty_rooms():
    return [render_person_scene(s, person=False) for s in range(2)]


def _t(a, dtype=torch.float64):
    return torch.from_numpy(np.asarray(a)).to(dtype)[None, None]


@pytest.mark.parametrize("dtype", DTYPES)
class TestForegroundMask:
    def test_iou_on_person_scenes(self, scenes, dtype):
        depth = torch.cat([_t(sc.depth, dtype) for sc in scenes])
        truth = torch.cat([_t(sc.mask, torch.bool) for sc in scenes])
        m = foreground_mask(depth)
        assert m.shape == depth.shape and m.dtype == torch.bool
        iou = mask_iou(m, truth)
        assert float(iou.median()) >= 0.85, iou
        assert float(iou.min()) >= 0.75, iou

    def test_batched_equals_per_frame(self, scenes, dtype):
        depth = torch.cat([_t(sc.depth, dtype) for sc in scenes[:3]])
        m = foreground_mask(depth)
        for i in range(3):
            assert torch.equal(m[i:i + 1], foreground_mask(depth[i:i + 1]))

    def test_empty_room_gives_empty_mask(self, empty_rooms, dtype):
        for sc in empty_rooms:
            assert not sc.mask.any()
            m = foreground_mask(_t(sc.depth, dtype))
            assert float(m.double().mean()) < 0.01

    def test_floor_removal_matters(self, scenes, dtype):
        # without the floor step the person's region runs into the floor in front of it
        depth = torch.cat([_t(sc.depth, dtype) for sc in scenes])
        truth = torch.cat([_t(sc.mask, torch.bool) for sc in scenes])
        with_floor = mask_iou(foreground_mask(depth), truth)
        without = mask_iou(foreground_mask(depth, remove_floor=False), truth)
        assert float(without.median()) < float(with_floor.median()) - 0.1


def test_float32_equals_float64(scenes):
    d64 = torch.cat([_t(sc.depth) for sc in scenes[:3]])
    assert torch.equal(foreground_mask(d64), foreground_mask(d64.float()))


def test_to_gray8_mapping():
    d = np.array([[0.0, 300.0, 8000.0, 9000.0, 4150.0, 100.0]])
    g = to_gray8(d, 300.0, 8000.0)
    assert g.dtype == np.uint8
    assert g.tolist() == [[255, 0, 254, 254, 127, 0]]
    inv = np.array([[False, True, False, False, False, False]])
    assert to_gray8(d, 300.0, 8000.0, inv)[0, 1] == 255


def _naive_component_area(g, seed, level):
    """BFS oracle: 4-connected component of g <= level containing seed (x, y)."""
    h, w = g.shape
    x0, y0 = seed
    if g[y0, x0] > level:
        return 0
    seen = {(y0, x0)}
    stack = [(y0, x0)]
    while stack:
        y, x = stack.pop()
        for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            yy, xx = y + dy, x + dx
            if 0 <= yy < h and 0 <= xx < w and (yy, xx) not in seen and g[yy, xx] <= level:
                seen.add((yy, xx))
                stack.append((yy, xx))
    return len(seen)


def test_flood_area_matches_bfs_oracle():
    rng = np.random.default_rng(0)
    g = cv2.GaussianBlur(rng.integers(0, 256, (30, 40)).astype(np.uint8), (5, 5), 1.5)
    ff = np.zeros((32, 42), np.uint8)
    for _ in range(20):
        x, y = int(rng.integers(40)), int(rng.integers(30))
        sv = int(g[y, x])
        for level in (sv, sv + 3, sv + 10, 254):
            level = min(level, 254)
            assert M._flood_area(g, ff, (x, y), sv, level) == _naive_component_area(g, (x, y), level)


def _stick_person(d, z, noise=None):
    """Draw a rectangle-built person (head, torso, spread arms, two legs) at depth z into d;
    returns its bool mask. Bounding box rows 40..219, columns 110..219; fills ~0.4 of it."""
    m = np.zeros(d.shape, dtype=bool)
    m[40:62, 152:176] = True  # head
    m[62:130, 140:190] = True  # torso
    m[70:82, 110:140] = True  # arms
    m[70:82, 190:220] = True
    m[130:220, 142:160] = True  # legs
    m[130:220, 170:188] = True
    d[m] = z if noise is None else z + noise[m]
    return m


def test_stability_of_an_isolated_layer():
    # a person-shaped layer at 2.5 m in front of a wall at 4 m: an extremal region with
    # S = 0 (eq. 5); it is found even with noise inside it (OpenCV alone misses it).
    rng = np.random.default_rng(1)
    d = np.full((240, 320), 4000.0)
    truth = _stick_person(d, 2500.0, rng.normal(0, 15, d.shape))
    m = foreground_mask(_t(d), remove_floor=False, median=False)[0, 0].numpy()
    assert np.array_equal(m, truth)
    # the 3x3 median only rounds convex corners
    m = foreground_mask(_t(d), remove_floor=False)[0, 0].numpy()
    assert (m & ~truth).sum() == 0 and (truth & ~m).sum() <= 40
    # too small for a person at that depth (metric area) -> rejected
    d2 = np.full((240, 320), 4000.0)
    d2[100:130, 150:160] = 2500.0
    d2[100:130, 162:165] = 2500.0
    assert not foreground_mask(_t(d2), remove_floor=False).any()
    # box-like (fills its bounding box) -> rejected, even when person-sized
    d3 = np.full((240, 320), 4000.0)
    d3[40:220, 140:190] = 2500.0
    assert not foreground_mask(_t(d3), remove_floor=False).any()
    assert foreground_mask(_t(d3), remove_floor=False, median=False, max_fill_ratio=1.0).sum() == 180 * 50


def test_split_at_depth_jumps():
    # a box 600 mm in front of the person's legs joins its region; the split keeps the person
    d = np.full((240, 320), 4000.0)
    truth = _stick_person(d, 2500.0)
    d[170:240, 120:210] = 1900.0  # occluding box from the floor up (no floor here)
    truth &= d == 2500.0
    m = foreground_mask(_t(d), remove_floor=False, median=False)[0, 0].numpy()
    assert (m & (d == 1900.0)).sum() == 0
    assert (m & truth).sum() >= 0.95 * truth.sum()
    no_split = foreground_mask(_t(d), remove_floor=False, median=False, max_depth_jump=0.0)[0, 0].numpy()
    assert (no_split & (d == 1900.0)).sum() > 0 or not no_split.any()


def test_hole_filling():
    d = np.full((240, 320), 4000.0)
    _stick_person(d, 2500.0)
    d[90:96, 160:166] = 0.0  # enclosed no-reading hole on the person
    d[110:120, 150:152] = 4000.0  # enclosed real background (wall seen through a gap)
    d[110:120, 152:154] = 0.0
    d[100:104, 145:147] = 4000.0  # enclosed wall only: stays background
    m = foreground_mask(_t(d), remove_floor=False, median=False)[0, 0].numpy()
    assert m[90:96, 160:166].all()
    assert not m[100:104, 145:147].any()
    m2 = foreground_mask(_t(d), remove_floor=False, median=False, fill_holes=False)[0, 0].numpy()
    assert not m2[90:96, 160:166].any()
    # the mixed gap: half real depth -> a 50 % no-reading component is filled (>= 50 %)
    assert m[110:120, 150:154].all()


def test_floor_plane_found_and_slice_through_person_not():
    sc = render_person_scene(2, box=False)
    cam = cad60_perspective()
    floor = M._floor_pixels(sc.depth, cam, MSERSettings())
    assert floor is not None
    # floor pixels lie in the lower image and never on the person
    assert not (floor & sc.mask).any() or (floor & sc.mask).sum() < 0.03 * sc.mask.sum()
    assert floor[:100].sum() == 0 and floor[200:].mean() > 0.5
    # only a person (no floor, no wall): no plane qualifies (something is always below)
    d = np.where(sc.mask, sc.depth, 0.0)
    assert M._floor_pixels(d, cam, MSERSettings()) is None


def test_kinect_v2_real_frame(shared):
    d = cv2.imread(str(shared / KINECT2 / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert d is not None and d.dtype == np.uint16 and d.shape == (1080, 1920)
    cam = PinholeCamera(1392.45, 944.87, 944.45, 546.71, 1920, 1080)  # FORMAT.md
    m = foreground_mask(_t(d, torch.float32), cam)[0, 0].numpy()
    nz = d > 0
    n, lab, st, _ = cv2.connectedComponentsWithStats(nz.astype(np.uint8), connectivity=8)
    big_labels = 1 + np.nonzero(st[1:, 4] >= 0.02 * nz.sum())[0]
    assert len(big_labels) >= 3  # the people
    big = np.isin(lab, big_labels)
    assert (m & big).sum() >= 0.8 * big.sum()
    assert (m & ~big).sum() <= 0.1 * m.sum()
    for lb in big_labels:  # every person is found
        assert (m & (lab == lb)).sum() >= 0.5 * (lab == lb).sum()


def test_bad_input():
    d = torch.full((1, 1, 24, 32), 2000.0)
    with pytest.raises(ValueError, match="depth"):
        foreground_mask(d[0])
    with pytest.raises(ValueError, match="depth"):
        foreground_mask(torch.zeros(1, 2, 24, 32))
    bad = d.clone()
    bad[0, 0, 3, 3] = float("nan")
    with pytest.raises(ValueError, match="depth.*NaN"):
        foreground_mask(bad)
    with pytest.raises(ValueError, match="depth.*negative"):
        foreground_mask(-d)
    with pytest.raises(ValueError, match="depth.*floating"):
        foreground_mask(d.long())
    with pytest.raises(ValueError, match="unknown MSER setting"):
        foreground_mask(d, bogus=1)
    with pytest.raises(ValueError, match="far"):
        MSERSettings(near=500.0, far=400.0)
    with pytest.raises(ValueError, match="delta"):
        MSERSettings(delta=0)
    with pytest.raises(ValueError, match="camera"):
        foreground_mask(d, camera="kinect")


def test_segmenter_and_config(scenes):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(CONFIG)
    assert cfg.train is True and cfg.test is True
    seg = instantiate(cfg)
    assert isinstance(seg, MSERSegmenter) and seg.train and seg.test
    # the config spells out the defaults
    assert seg.settings == MSERSettings()
    # consumers may strip the switches (evaluation.run.build_segmenter does)
    node = {k: v for k, v in OmegaConf.to_container(cfg).items() if k not in ("train", "test")}
    seg2 = instantiate(node)
    d = _t(scenes[0].depth)
    assert torch.equal(seg(d), foreground_mask(d)) and torch.equal(seg2(d), seg(d))
    seg3 = instantiate(cfg, train=False, delta=6)
    assert seg3.train is False and seg3.test is True and seg3.settings.delta == 6
    with pytest.raises(ValueError, match="unknown"):
        MSERSegmenter(wrong=3)


def test_train_overrides_segment_training_images_with_their_own_settings():
    """train_overrides: the config attaches near fragments where test images are segmented and
    not where training images are (the training's segmenter, training.run.frames._segmenter)."""
    from omegaconf import OmegaConf

    from dpm4d_torch.evaluation.run.builders import build_segmenter
    from dpm4d_torch.training.run.frames import _segmenter

    cfg = OmegaConf.create({"segmentation": OmegaConf.load(CONFIG)})
    cfg.segmentation.median = cfg.segmentation.remove_floor = False  # the scene's 1-px dropout ring stays
    test_seg = build_segmenter(cfg)
    train_seg = _segmenter(OmegaConf.to_container(cfg))
    assert test_seg.settings.attach_near_fragments is True
    assert train_seg.settings.attach_near_fragments is False
    assert replace(train_seg.settings, attach_near_fragments=True) == test_seg.settings  # nothing else differs
    depth, _, hand, _, _ = _person_with_a_hand_towards_the_camera()
    assert (test_seg(depth)[0, 0].numpy() & hand).any() and not (train_seg(depth)[0, 0].numpy() & hand).any()
    plain = MSERSegmenter()
    assert plain.training_segmenter().settings == plain.settings
    with pytest.raises(ValueError, match="train_overrides: unknown"):
        MSERSegmenter(train_overrides={"wrong": 1})
    with pytest.raises(ValueError, match="train_overrides"):
        MSERSegmenter(train_overrides=[("delta", 3)])
    with pytest.raises(ValueError, match="delta"):
        MSERSegmenter(train_overrides={"delta": 0})


@pytest.fixture(scope="module")
def small_scene():
    """A half-resolution scene (160x120): the torch registration in apply_mask stays fast."""
    return render_person_scene(1, camera=cad60_perspective().resized(160, 120))


@pytest.mark.parametrize("dtype", DTYPES)
def test_apply_mask_registered_and_through_registration(small_scene, dtype):
    sc = small_scene
    depth = _t(sc.depth, dtype)
    mask = _t(sc.mask, torch.bool)
    rgb = torch.rand(1, 3, 120, 160, dtype=dtype, generator=torch.Generator().manual_seed(0)) * 255
    rgb_m, depth_m, rgb_mask = apply_mask(rgb, depth, mask)
    assert torch.equal(rgb_mask, mask)
    assert torch.equal(depth_m, torch.where(mask, depth, torch.zeros((), dtype=dtype)))
    assert torch.equal(rgb_m, torch.where(mask, rgb, torch.zeros((), dtype=dtype)))
    # uint8 RGB too
    assert apply_mask(rgb.to(torch.uint8), depth, mask)[0].dtype == torch.uint8
    # an offset RGB camera: the mask reaches the RGB image through registration (Fig. 2 c)
    rgb_cam = PinholeCamera(125.0, 125.0, 79.5, 59.5, 160, 120)
    t = make_transform(rotation_about_axis("y", 0.01), torch.tensor([-25.0, 0.0, 0.0], dtype=torch.float64))
    rig = CameraRig(rgb_cam, sc.camera, t)
    rgb_m, depth_m, rgb_mask = apply_mask(rgb, depth, mask, rig)
    reg = register_depth(depth_m, rig.depth, rig.rgb, rig.transform(dtype))
    assert rgb_mask.shape == (1, 1, 120, 160)
    assert (rgb_mask | ~(reg > 0)).all()  # every registered person pixel is in the RGB mask
    # the RGB mask is about as large as the person seen from the (wider) RGB camera
    ratio = float(rgb_mask.sum()) / float(mask.sum())
    assert 0.6 < ratio < (125.0 / sc.camera.fx) ** 2 * 1.15
    assert torch.equal(rgb_m[rgb_mask.expand_as(rgb_m) == 0], torch.zeros(int((~rgb_mask).sum()) * 3, dtype=dtype))


def test_apply_mask_bad_input():
    d = torch.full((1, 1, 24, 32), 2000.0)
    m = torch.ones(1, 1, 24, 32, dtype=torch.bool)
    with pytest.raises(ValueError, match="mask"):
        apply_mask(torch.zeros(1, 3, 24, 32), d, m.float())
    with pytest.raises(ValueError, match="rgb"):
        apply_mask(torch.zeros(1, 3, 20, 32), d, m)
    with pytest.raises(ValueError, match="mask"):
        apply_mask(torch.zeros(1, 3, 24, 32), d, m[..., :10])


def test_mask_iou_values():
    a = torch.zeros(2, 1, 4, 4, dtype=torch.bool)
    b = torch.zeros(2, 1, 4, 4, dtype=torch.bool)
    a[0, 0, :2] = True
    b[0, 0, 1:3] = True
    iou = mask_iou(a, b)
    assert iou[0] == pytest.approx(4 / 12) and iou[1] == 1.0


def test_iou_on_the_synthetic_generator(tmp_path, whole_person_config):
    """The segmentation target on whole standing people of the synthetic set (data/synthetic.py,
    true Mask_<n>.png). Not met by every scene of the generator's defaults: a person seated on a
    chair is one depth region with it (IoU 0.32-0.34 in this test's frames)."""
    synthetic = pytest.importorskip("dpm4d_torch.data.synthetic", reason="synthetic generator not in this tree")
    from dpm4d_torch.data.cad60 import CAD60Dataset

    synthetic.generate_dataset(tmp_path, subjects=2, videos=1, frames=3, seed=1, config=whole_person_config)
    ds = CAD60Dataset(tmp_path, subjects=[1, 2])
    items = [ds[i] for i in range(len(ds))]
    assert len(items) == 6 and all("mask" in it for it in items)
    depth = torch.stack([it["depth"] for it in items])
    truth = torch.stack([it["mask"] for it in items])
    iou = mask_iou(foreground_mask(depth, ds.camera.depth), truth)
    assert float(iou.median()) >= 0.85, iou


def _person_behind_a_counter():
    """Depth (mm) of a person at 3 m whose hips and legs are hidden by a counter at 1.5 m
    that fills more than half the frame (T of eq. 6), a wall at 4.2 m; and the visible person."""
    d = np.full((240, 320), 4200.0, np.float32)
    person = np.zeros((240, 320), np.uint8)
    cv2.circle(person, (160, 32), 11, 1, -1)
    cv2.rectangle(person, (143, 44), (177, 130), 1, -1)
    cv2.line(person, (145, 50), (112, 95), 1, 9)
    cv2.line(person, (175, 50), (205, 92), 1, 9)
    d[person > 0] = 3000.0
    d[115:, :] = 1500.0
    d += np.random.default_rng(0).normal(0, 8, d.shape).astype(np.float32)
    visible = person > 0
    visible[115:] = False
    return _t(d), _t(visible, torch.bool)


def test_a_person_behind_a_counter_larger_than_T_is_found():
    """cut_regions: the components at the extra thresholds, cut at the counter's jump, hold the
    person's visible part; without them every region holding the person also holds the
    counter and exceeds T, and the mask is empty."""
    depth, truth = _person_behind_a_counter()
    assert float(mask_iou(foreground_mask(depth), truth)[0]) >= 0.9
    assert not foreground_mask(depth, cut_regions=False).any()
    with pytest.raises(ValueError, match="cut_regions"):
        foreground_mask(depth, cut_regions=1)


def _close_person_in_a_corner():
    """Depth (mm) of a person 1.6 m away, cut by the frame's top and left edges (head and
    left arm out of view), before a wall at 3.5 m; and the visible person."""
    d = np.full((240, 320), 3500.0, np.float32)
    person = np.zeros((240, 320), np.uint8)
    cv2.rectangle(person, (0, 0), (95, 170), 1, -1)     # torso, cut by both edges
    cv2.line(person, (90, 10), (150, 120), 1, 24)       # the right arm, away from the body
    cv2.rectangle(person, (10, 170), (40, 239), 1, -1)  # a leg
    cv2.rectangle(person, (60, 170), (90, 239), 1, -1)
    d[person > 0] = 1600.0
    d += np.random.default_rng(1).normal(0, 6, d.shape).astype(np.float32)
    return _t(d), _t(person > 0, torch.bool)


def test_fallback_finds_a_person_cut_by_two_borders():
    """Step 8: a region touching two adjacent borders is taken for a wall piece, so the strict
    pass keeps nothing; the fallback judges the frame again with such regions allowed."""
    depth, truth = _close_person_in_a_corner()
    assert not foreground_mask(depth, fallback=False).any()
    assert float(mask_iou(foreground_mask(depth), truth)[0]) >= 0.9
    # the fallback runs only where the strict pass keeps nothing: a frame with a person
    # found is segmented as without it
    scene = render_person_scene(0)
    assert torch.equal(foreground_mask(_t(scene.depth)), foreground_mask(_t(scene.depth), fallback=False))
    with pytest.raises(ValueError, match="fallback"):
        foreground_mask(depth, fallback="yes")
    with pytest.raises(ValueError, match="fallback_min_person_height"):
        foreground_mask(depth, fallback_min_person_height=-1.0)


def test_fallback_finds_head_and_shoulders_above_a_counter():
    """Step 8: above a counter only the head and shoulders show, under min_person_height; the
    fallback's lower height limit takes them."""
    d = np.full((240, 320), 4000.0, np.float32)
    person = np.zeros((240, 320), np.uint8)
    cv2.circle(person, (160, 110), 11, 1, -1)
    cv2.ellipse(person, (160, 128), (40, 16), 0, 180, 360, 1, -1)
    cv2.rectangle(person, (120, 128), (200, 140), 1, -1)
    d[person > 0] = 2800.0
    d[140:, 40:280] = 1400.0  # the counter (a fill ratio of 1: never a person)
    d += np.random.default_rng(2).normal(0, 6, d.shape).astype(np.float32)
    visible = person > 0
    visible[140:] = False
    depth, truth = _t(d), _t(visible, torch.bool)
    assert not foreground_mask(depth, fallback=False).any()
    assert float(mask_iou(foreground_mask(depth), truth)[0]) >= 0.8


def _person_with_a_hand_towards_the_camera():
    """Depth (mm) of a stick person at 2.8 m before a wall at 4 m whose right hand and forearm
    reach 400 mm towards the camera beside the torso's edge, ringed by missing readings (the
    edge's dropouts); a near piece 20 px from the person (a cup on a shelf), and a box before
    the legs. Returns depth, the person with the hand, the hand, the cup, the box."""
    d = np.full((240, 320), 4000.0, np.float32)
    person = _stick_person(d, 2800.0)
    hand = np.zeros(d.shape, np.uint8)
    cv2.circle(hand, (133, 96), 8, 1, -1)  # beside the torso's left edge (column 140)
    ring = (cv2.dilate(hand, np.ones((3, 3), np.uint8)) > 0) & (hand == 0)
    hand = hand > 0
    d[ring] = 0.0
    d[hand] = 2400.0
    cup = np.zeros(d.shape, bool)
    cup[100:108, 84:92] = True  # 20 px left of the hand
    d[cup] = 2400.0
    box = np.zeros(d.shape, bool)
    box[175:240, 120:215] = True  # before the legs, far larger than a hand
    d[box] = 1900.0
    fringe = np.zeros(d.shape, bool)
    fringe[172:174, 156:174] = True  # mixed pixels between the box's edge and the legs,
    d[cv2.dilate(fringe.view(np.uint8), np.ones((3, 3), np.uint8)) > 0] = 0.0  # ringed by dropouts
    d[fringe] = 2300.0
    d += np.random.default_rng(3).normal(0, 6, d.shape).astype(np.float32) * (d > 0)
    visible = (person | hand) & ~box & ~ring & ~fringe & (d > 0)
    return _t(d), visible, hand, cup, box | fringe


def test_hand_towards_the_camera_joins_the_mask():
    """Step 6b: a hand nearer than the torso by more than max_depth_jump is a region of its
    own, too small for the person rule, and is lost without the step; with it the hand joins
    the mask, and neither a near piece farther than 3 px from the person, nor a box before the
    legs, nor the few mixed pixels between the box's edge and the legs does."""
    depth, visible, hand, cup, box = _person_with_a_hand_towards_the_camera()
    kw = dict(remove_floor=False, median=False)
    off = foreground_mask(depth, attach_near_fragments=False, **kw)[0, 0].numpy()
    on = foreground_mask(depth, **kw)[0, 0].numpy()  # the default
    assert (off & visible).sum() >= 0.9 * (visible & ~hand).sum()  # the person is found either way
    assert (off & hand).sum() == 0                                  # ... without its hand
    assert (on & hand).sum() == hand.sum()
    assert (on & cup).sum() == 0 and (on & box).sum() == 0
    assert not (off & ~on).any()  # the step only adds
    # below near_fragment_min_area_m2 the mixed pixels join (36 px at 2.3 m: 0.0023 m^2)
    fringe_on = foreground_mask(depth, near_fragment_min_area_m2=0.001, **kw)[0, 0].numpy()
    assert (fringe_on & box).sum() > 0
    with pytest.raises(ValueError, match="attach_near_fragments"):
        foreground_mask(depth, attach_near_fragments="yes")
    with pytest.raises(ValueError, match="near_fragment_min_area_m2"):
        foreground_mask(depth, near_fragment_min_area_m2=0.0)


def test_attach_near_fragments_at_a_reduced_working_resolution():
    """At a stride (frames over max_pixels) the upsampled mask keeps the joined hand: its depth
    range is among the kept ranges that filter the full-resolution pixels."""
    depth, visible, hand, cup, box = _person_with_a_hand_towards_the_camera()
    big = torch.nn.functional.interpolate(depth, scale_factor=2, mode="nearest")
    hand2 = np.kron(hand, np.ones((2, 2), bool))
    on = foreground_mask(big, remove_floor=False, median=False)[0, 0].numpy()
    off = foreground_mask(big, attach_near_fragments=False, remove_floor=False, median=False)[0, 0].numpy()
    assert (off & hand2).sum() == 0
    assert (on & hand2).sum() >= 0.9 * hand2.sum()
