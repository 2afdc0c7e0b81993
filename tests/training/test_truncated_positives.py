"""Positives of a person truncated by the frame: their labelled joints beyond the image still
place the parts (in the crop's padding), as the reference's labels do."""

from __future__ import annotations

import pytest
import torch

from dpm4d_torch import _config_checks as cc
from dpm4d_torch.data.cad60 import JOINT_NAMES
from dpm4d_torch.model.skeleton import load_skeleton
from dpm4d_torch.training import run as tr


def _frame(head_y: float) -> dict:
    g = torch.Generator().manual_seed(0)
    joints = torch.tensor([[100.0 + 4 * (j % 5), 40.0 + 12 * j] for j in range(15)], dtype=torch.float64)
    joints[JOINT_NAMES.index("HEAD")] = torch.tensor([104.0, head_y], dtype=torch.float64)
    inside = (joints[:, 1] >= 0) & (joints[:, 1] < 240)
    return {"rgb": torch.randint(0, 255, (3, 240, 320), generator=g, dtype=torch.uint8),
            "depth": torch.full((1, 240, 320), 2500.0), "joints": joints, "visible": inside,
            "labelled": torch.ones(15, dtype=torch.bool), "index": 0}


def _crops(frame, keep: bool, size_from: str = "visible"):
    import yaml

    from dpm4d_torch.paths import CONFIG_DIR

    tc = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    tc["positives"].update(angles=[], flip=False, keep_truncated=keep, size_from=size_from)
    tc["positives"]["occluders"]["copies"] = 0.0
    return tr._positive_crops([frame], load_skeleton("dpm10"), tc, 5, 4, torch.float32)


@pytest.mark.parametrize("keep", [True, False])
def test_a_part_beyond_the_frame_keeps_its_place(keep):
    """The head 30 px above the image: with keep_truncated its part lies where the label
    says (a similarity warp keeps the ratios of distances), not at the image corner."""
    frame = _frame(-30.0)
    assert not bool(frame["visible"][JOINT_NAMES.index("HEAD")])
    sk = load_skeleton("dpm10")
    pts = _crops(frame, keep)["points"][0].double()  # (P, 2) in the crop
    truth = sk.part_points(frame["joints"][None], "cad60")[0]
    head = sk.part_names.index("head") if "head" in sk.part_names else 0
    others = [p for p in range(len(truth)) if p != head]
    a, b = others[0], others[-1]
    scale = (pts[a] - pts[b]).norm() / (truth[a] - truth[b]).norm()
    moved = (pts[head] - pts[a]).norm() / ((truth[head] - truth[a]).norm() * scale)
    if keep:
        assert abs(float(moved) - 1.0) < 1e-4
    else:  # the old behaviour: the missing joint sits at (0, 0) of the image
        assert abs(float(moved) - 1.0) > 0.1


def test_size_from_placed_gives_a_truncated_person_a_whole_persons_parts():
    """size_from=placed: the part boxes are sized by every placed joint's extent, the head
    beyond the frame included, so the crop shows the person at the scale of an untruncated one
    (the crop's part distances shrink by the extents' ratio); visible: by the joints in view."""
    sk = load_skeleton("dpm10")
    whole, cut = _frame(10.0), _frame(-60.0)  # the head in view / 60 px above the image
    assert bool(whole["visible"].all()) and not bool(cut["visible"].all())

    def spread(frame, size_from):  # the crop's distance between two parts in view
        pts = _crops(frame, True, size_from)["points"][0].double()
        return float((pts[1] - pts[-1]).norm())

    j = cut["joints"]
    full = float(max(j[:, 0].max() - j[:, 0].min(), j[:, 1].max() - j[:, 1].min()))
    v = cut["visible"]
    seen = float(max(j[v, 0].max() - j[v, 0].min(), j[v, 1].max() - j[v, 1].min()))
    assert abs(spread(cut, "placed") / spread(cut, "visible") - seen / full) < 1e-4
    assert spread(whole, "placed") == pytest.approx(spread(whole, "visible"), rel=1e-9)  # nothing cut: the same


def test_placed_joints_fall_back_to_visible():
    f = _frame(-30.0)
    assert bool(tr._placed_joints(f).all())
    del f["labelled"]
    assert torch.equal(tr._placed_joints(f), f["visible"])


@pytest.mark.parametrize("value,n,want", [(None, 7, 0), (0, 7, 0), (3, 7, 3), (30, 7, 7), ("all", 7, 7), ("ALL", 2, 2)])
def test_strip_frames(value, n, want):
    assert cc.strip_frame_count(value, n) == want


@pytest.mark.parametrize("value", [-1, 1.5, True, "some"])
def test_strip_frames_refuses(value):
    with pytest.raises(ValueError, match="from_positive_frames"):
        cc.strip_frame_count(value, 5)


@pytest.mark.parametrize("value,have,want", [("auto", False, 40), ("auto", True, 0), (0, False, 0), (7, True, 7)])
def test_generated_rooms_count(value, have, want):
    assert cc.generated_room_count(value, have) == want


@pytest.mark.parametrize("value", [-1, 2.5, True, "many"])
def test_generated_rooms_refuses(value):
    with pytest.raises(ValueError, match="generated_rooms"):
        cc.generated_room_count(value, False)


@pytest.mark.parametrize("value,have,want", [("auto", True, "placed"), ("auto", False, "visible"),
                                             ("visible", True, "visible"), ("placed", False, "placed")])
def test_positive_sizing(value, have, want):
    from dpm4d_torch._train_settings import positive_sizing

    assert positive_sizing(value, have) == want


@pytest.mark.parametrize("empty,want", [(2, "placed"), (0, "visible")])
def test_size_from_auto_follows_the_datas_person_free_frames(tmp_path, empty, want):
    """size_from auto: placed for a set with person-free frames of its own, visible for one without
    (a user's set such as CAD-60); the checkpoint's config records the one used, and a bad value is named."""
    from omegaconf import OmegaConf

    try:
        from .scenes import write_scenes
        from .test_run import tiny_cfg
    except ImportError:  # run as a script
        from scenes import write_scenes
        from test_run import tiny_cfg
    from dpm4d_torch.training import distributed as D
    from dpm4d_torch.training.run import _plain, _Trainer

    root = tmp_path / "stick"
    write_scenes(root, frames_per_subject=2, subjects=1, seed=1, empty=empty)
    cfg = tiny_cfg(root, tmp_path / "out")
    cfg.train.positives.size_from = "auto"
    t = _Trainer(_plain(cfg), D.Context())
    t.setup()
    assert t.settings.positives.size_from == want
    assert t.cfg["train"]["positives"]["size_from"] == want
    cfg.train.positives.size_from = "some"
    with pytest.raises(ValueError, match="train.positives.size_from"):
        _Trainer(_plain(cfg), D.Context())
    # the 26-part baseline keeps the sizing its figures were measured with (train.by_skeleton.parse26)
    base = tiny_cfg(root, tmp_path / "out26")
    base.model = {"skeleton": "parse26", "num_types": 2, "filter_size": 5, "interval": 5}
    assert _Trainer(_plain(base), D.Context()).settings.positives.size_from == "visible"


def test_generated_rooms_are_the_generators_person_free_frames(tmp_path):
    """The in-memory rooms are the frames generate_dataset writes to negatives/, bit for bit."""
    import cv2
    import numpy as np

    from dpm4d_torch.data import synthetic as sy

    sy.generate_dataset(tmp_path / "d", subjects=1, videos=1, frames=1, seed=0, empty_frames=2)
    rooms = tr._generated_rooms(2, None, torch.float32)
    for n, room in enumerate(rooms, 1):
        rgb = cv2.cvtColor(cv2.imread(str(tmp_path / "d" / "negatives" / f"RGB_{n}.png")), cv2.COLOR_BGR2RGB)
        dep = cv2.imread(str(tmp_path / "d" / "negatives" / f"Depth_{n}.png"), cv2.IMREAD_UNCHANGED)
        assert torch.equal(room["rgb"], torch.from_numpy(rgb).permute(2, 0, 1))
        assert torch.equal(room["depth"], torch.from_numpy(dep.astype(np.float32))[None])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_beyond_frame_padding_gives_a_crop_the_test_pyramids_cells(dtype):
    """positives.beyond_frame=padding: a crop reaching 16 px beyond the frame's left edge
    (factor 1, no rotation, cells aligned) has the test pyramid's padding vector in the cell
    columns beyond the frame and, away from the edges, the frame's own level-0 cells."""
    from dpm4d_torch.features.backbone import HogRGBDBackbone
    from dpm4d_torch.features.pyramid import feature_pyramid
    from dpm4d_torch.training.positives import crop_inside, pad_beyond_frame, warp_crop

    g = torch.Generator().manual_seed(3)
    H, W, S = 64, 80, 64
    rgb = (torch.rand(3, H, W, generator=g, dtype=torch.float64) * 255).to(dtype)
    depth = (2000 + 1000 * torch.rand(1, H, W, generator=g, dtype=torch.float64)).to(dtype)
    centre = torch.tensor([31.5 - 16, 31.5], dtype=torch.float64)  # crop pixel q shows frame pixel q - (16, 0)
    inside = crop_inside(H, W, centre, 1.0, S)
    assert float(inside[..., :16].abs().max()) < 1e-9 and float(inside[..., 16:].min()) > 1 - 1e-9
    bb = HogRGBDBackbone()
    r, d, _ = warp_crop(rgb, depth, torch.zeros(1, 2, dtype=dtype), centre, 1.0, S, outside="border")
    crop = feature_pyramid(bb, r[None], d[None], interval=5, pad=3)
    test = feature_pyramid(bb, rgb[None], depth[None], interval=5, pad=3)
    lv = pad_beyond_frame(crop.levels[:1], crop.scales[:1], crop.padx, crop.pady, inside[None], bb.truncation_channels)[0][0]
    pad_vec = torch.zeros(lv.shape[0], dtype=dtype)
    pad_vec[bb.truncation_channels] = 1
    # padded cell x starts at crop pixel (x - 3) * 4: columns 4..6 show crop pixels 4..15 (the
    # HOG's dropped border cell shows 0..3), column 7 the frame's first pixels
    for x in range(4, 7):
        assert torch.equal(lv[:, 4:-4, x], pad_vec[:, None].expand(-1, lv.shape[1] - 8))
    assert not torch.equal(lv[:, 10, 7], pad_vec)
    assert torch.equal(lv[:, :, 7:], crop.levels[0][0][:, :, 7:])  # inside the frame: untouched
    # crop cell x is frame cell x - 4; 3 cells from every edge the neighbourhoods are the same pixels
    a, b = lv[:, 7:-7, 11:-7], test.levels[0][0][:, 7:lv.shape[1] - 7, 7:lv.shape[2] - 11]
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    # the default (zeros) leaves the frame's edge as an edge in the crop: not the test's cells
    r0, d0, _ = warp_crop(rgb, depth, torch.zeros(1, 2, dtype=dtype), centre, 1.0, S)
    zero = feature_pyramid(bb, r0[None], d0[None], interval=5, pad=3).levels[0][0]
    assert not torch.equal(zero[:, 4:-4, 6], pad_vec[:, None].expand(-1, lv.shape[1] - 8))
    # blank: the computed cells beyond the frame 0 (no truncation either), the rest as computed
    bl = pad_beyond_frame(crop.levels[:1], crop.scales[:1], crop.padx, crop.pady, inside[None],
                          bb.truncation_channels, fill="blank")[0][0]
    assert torch.equal(bl[:, 4:-4, 4:7], torch.zeros_like(bl[:, 4:-4, 4:7]))
    keep = torch.ones(bl.shape[1:], dtype=torch.bool)
    keep[4:-4, 4:7] = False
    assert torch.equal(bl[:, keep], crop.levels[0][0][:, keep])  # the pyramid's padding and the frame untouched


@pytest.mark.parametrize("mode", ["padding", "blank"])
def test_beyond_frame_padding_marks_the_positives(mode):
    frame = _frame(-30.0)
    import yaml

    from dpm4d_torch.paths import CONFIG_DIR

    tc = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    tc["positives"].update(angles=[], flip=False, beyond_frame=mode)
    tc["positives"]["occluders"]["copies"] = 0.0
    out = tr._positive_crops([frame], load_skeleton("dpm10"), tc, 5, 4, torch.float32)
    assert out["inside"].shape == out["depth"].shape
    assert float(out["inside"].min()) == 0.0 and float(out["inside"].max()) == 1.0  # the head's crop leaves the frame
    assert _crops(frame, True)["inside"] is None  # zeros, the default: nothing to mark
