"""End-to-end training on a few stick-figure frames: it finds the person, is reproducible, resumes."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
import yaml
from omegaconf import OmegaConf

from dpm4d_torch.paths import CONFIG_DIR
from dpm4d_torch.training.run import STATE_FILE, run

try:
    from .scenes import write_scenes
except ImportError:  # run as a script
    from scenes import write_scenes


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("stick")
    joints = write_scenes(root, frames_per_subject=6, subjects=2, seed=0)
    return root, joints


VERBOSE = False


def tiny_cfg(root, out, dtype="float32", rounds=2, **train):
    tc = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    tc.update(dtype=dtype, rounds=rounds, num_frames=None, progress=False, verbose=VERBOSE, pictures=True)
    tc["positives"].update(angles=[], crop_boxes=6, batch=12)
    tc["clusters"].update(restarts=5)
    # clutter=0 whatever the default: these small trainings mine their own negatives only
    tc["negatives"].update(min_size=28, random_windows=300, per_round=3, max_per_image=100, cache_size=500,
                           from_positive_frames=6, clutter=0)
    tc["stage1"].update(steps=60, lr=0.02)
    tc["sgd"].update(steps=30, pos_batch=8, neg_batch=16)
    tc.update(train)
    return OmegaConf.create({
        "model": {"skeleton": "dpm10", "num_types": 2, "filter_size": 5, "interval": 5},
        "features": {"_target_": "dpm4d_torch.features.backbone.HogRGBDBackbone", "sbin": 4},
        "data": {"root": str(root), "train_subjects": [1], "test_subjects": [2],
                 "dataset": {"_target_": "dpm4d_torch.data.cad60.CAD60Dataset"}},
        "segmentation": None, "train": tc, "out_dir": str(out),
    })


def held_out_errors(checkpoint, root, frames=3) -> list[float]:
    """Per held-out frame (subject 2): the top detection's mean part error / the person's height."""
    from dpm4d_torch.data.cad60 import CAD60Dataset
    from dpm4d_torch.model.checkpoint import load_checkpoint
    from dpm4d_torch.model.skeleton import load_skeleton

    est, _ = load_checkpoint(checkpoint)
    sk = load_skeleton("dpm10")
    ds = CAD60Dataset(root, subjects=[2])
    errs = []
    for i in range(frames):
        it = ds[i]
        dets = est.detect(it["rgb"][None].float(), it["depth"][None], thresh=-5.0)[0]
        assert dets, f"frame {i}: no detection"
        top = max(dets, key=lambda d: d.score)
        truth = sk.part_points(it["joints_2d"][None].double(), "cad60")[0]
        height = float((it["joints_2d"][:, 1].max() - it["joints_2d"][:, 1].min()))
        errs.append(float((top.joints.double() - truth).norm(dim=-1).mean()) / height)
    return errs


@pytest.fixture(scope="module")
def trained(scenes, tmp_path_factory):
    root, _ = scenes
    out = tmp_path_factory.mktemp("run_a")
    run(tiny_cfg(root, out))
    return out


def test_outputs_and_log(trained):
    for name in ("model.pt", "config.yaml", "log.jsonl", "templates.png", "tree_type0.png", STATE_FILE):
        assert (trained / name).is_file(), name
    log = [json.loads(l) for l in (trained / "log.jsonl").read_text().splitlines()]
    assert [r["round"] for r in log] == [0, 1]
    assert all(r["positives"] > 0 and "hard_negatives" in r and r["pos_score_mean"] is not None for r in log)


def test_finds_the_person_on_held_out_frames(trained, scenes):
    from dpm4d_torch.model.checkpoint import load_checkpoint

    _, extra = load_checkpoint(trained / "model.pt")
    assert extra["skeleton"] == "dpm10"
    errs = held_out_errors(trained / "model.pt", scenes[0])
    # the person is ~80 px tall; parts land within a fifth of that on average
    assert sum(errs) / len(errs) < 0.2, errs


def test_same_seed_same_model_and_resume(trained, scenes, tmp_path):
    """A run killed after round 0 (rounds=1) and resumed to 2 rounds, in a fresh out dir,
    gives bit-identical tensors to the uninterrupted run: same seed, same model; resume exact."""
    root, _ = scenes
    a = torch.load(trained / "model.pt", weights_only=True)["mixture"]["state"]
    out_c = tmp_path / "c"
    run(tiny_cfg(root, out_c, rounds=1))
    first = torch.load(out_c / "model.pt", weights_only=True)["mixture"]["state"]
    assert not torch.equal(first["filters"], a["filters"])  # round 1 still changes the model
    run(tiny_cfg(root, out_c, rounds=2))
    c = torch.load(out_c / "model.pt", weights_only=True)["mixture"]["state"]
    assert a.keys() == c.keys() and all(torch.equal(a[k], c[k]) for k in a)
    log = [json.loads(l) for l in (out_c / "log.jsonl").read_text().splitlines()]
    assert [r["round"] for r in log] == [0, 1]
    # the state keeps its config: a resume with another one is refused, the state untouched
    from dpm4d_torch._validation import ConfigError

    other = tiny_cfg(root, out_c, rounds=3)
    other.model.num_types = 3
    state = (out_c / STATE_FILE).read_bytes()
    with pytest.raises(ConfigError, match=r"model.num_types: 2 -> 3\); resuming would mix the two"):
        run(other)
    assert (out_c / STATE_FILE).read_bytes() == state


def test_bad_config_names_the_key(tmp_path):
    with pytest.raises(ValueError, match="cfg.out_dir"):
        run({"model": {}, "features": {}, "data": {}, "train": {}})


def test_conv_backbone_is_trained_end_to_end(tmp_path):
    from dpm4d_torch.features.backbone import ConvBackbone
    from dpm4d_torch.model.checkpoint import load_checkpoint

    root = tmp_path / "stick"
    write_scenes(root, frames_per_subject=3, subjects=1, seed=2, empty=2)
    cfg = tiny_cfg(root, tmp_path / "conv", rounds=1)
    cfg.features = {"_target_": "dpm4d_torch.features.backbone.ConvBackbone", "sbin": 4, "channels": 8, "hidden": 4,
                    "seed": 0}
    cfg.train.sgd.steps = 6
    cfg.train.stage1.steps = 10
    run(cfg)
    est, _ = load_checkpoint(tmp_path / "conv" / "model.pt")
    start = ConvBackbone(sbin=4, channels=8, hidden=4, seed=0).state_dict()
    got = est.backbone.state_dict()
    # the backbone's weights moved: gradients of the latent-SVM loss reached them
    assert any(not torch.equal(start[k], got[k].to(start[k].dtype)) for k in start)
    log = [json.loads(l) for l in (tmp_path / "conv" / "log.jsonl").read_text().splitlines()]
    assert log[0]["positives"] > 0


def test_hog_learned_front_end_is_trained_end_to_end(tmp_path):
    """features=hog_learned: the hinge-loss SGD moves the front-end below the fixed HOG."""
    from dpm4d_torch.features.backbone import HogLearnedBackbone
    from dpm4d_torch.model.checkpoint import load_checkpoint

    root = tmp_path / "stick"
    write_scenes(root, frames_per_subject=3, subjects=1, seed=2, empty=2)
    cfg = tiny_cfg(root, tmp_path / "hl", rounds=1)
    cfg.features = OmegaConf.load(CONFIG_DIR / "features" / "hog_learned.yaml")
    cfg.train.sgd.steps = 4
    cfg.train.stage1.steps = 10
    run(cfg)
    est, _ = load_checkpoint(tmp_path / "hl" / "model.pt")
    assert type(est.backbone) is HogLearnedBackbone
    start = HogLearnedBackbone().state_dict()
    got = est.backbone.state_dict()
    assert all(not torch.equal(start[k], got[k].to(start[k].dtype)) for k in start)
    log = [json.loads(l) for l in (tmp_path / "hl" / "log.jsonl").read_text().splitlines()]
    assert log[0]["positives"] > 0


@pytest.mark.slow
def test_fine_tune_published_parse_model(tmp_path, pose_release):
    from dpm4d_torch.compat.pose_release import load_model
    from dpm4d_torch.model.checkpoint import load_checkpoint

    mat = pose_release / "v1.4" / "PARSE_model.mat"
    if not mat.is_file():
        pytest.skip(f"{mat} is absent")
    root = tmp_path / "stick"
    write_scenes(root, frames_per_subject=2, subjects=1, seed=3)
    cfg = tiny_cfg(root, tmp_path / "ft", rounds=1, init_from=str(mat))
    cfg.model = {"skeleton": "parse26", "num_types": 6, "filter_size": 5, "interval": 5}
    cfg.features = {"_target_": "dpm4d_torch.features.backbone.HogBackbone", "sbin": 4}
    cfg.train.sgd.steps = 5
    cfg.train.negatives.per_round = 1
    run(cfg)
    est, extra = load_checkpoint(tmp_path / "ft" / "model.pt")
    start = load_model(mat)
    assert est.mixture.num_parts == 26 and est.mixture.filters.shape == start.filters.shape
    assert torch.equal(est.mixture.def_index, start.def_index)  # the published layout is kept
    assert not torch.equal(est.mixture.filters.double(), start.filters.double())  # and fine-tuned
    assert (est.mixture.springs[:, [0, 2]] >= 0.01 - 1e-7).all()
    assert (tmp_path / "ft" / "model.mat").is_file()
    again = load_model(tmp_path / "ft" / "model.mat")
    torch.testing.assert_close(again.filters.double(), est.mixture.filters.double())
    # the threshold is at most the published one (thresh_at_most_published), and the 26-part
    # fine-tuning's C is sgd.prior_C (by_skeleton) while the prior is about PARSE's weights
    assert est.mixture.thresh <= start.thresh
    assert extra["config"]["train"]["by_skeleton"]["parse26"]["sgd"]["prior_C"] == 0.00005


def test_fine_tuning_constant_and_threshold_rules():
    """svm_constant: sgd.prior_C only while the regulariser is centred on published weights;
    final_threshold: the positives' percentile, capped by the published threshold only after
    init_from with thresh_at_most_published."""
    from dpm4d_torch.training.run.settings import TrainSettings
    from dpm4d_torch.training.run.stage1 import _Stage1

    class T(_Stage1):
        def __init__(self, tc, published=None):
            self.settings, self.said = TrainSettings.from_config(tc), []  # the rest from default.yaml
            if published is not None:
                self.published_thresh = published

        def info(self, msg):
            self.said.append(msg)

    sg = {"C": 0.002, "prior_C": 0.0001}
    assert T({"sgd": sg}).svm_constant(True) == 0.0001
    assert T({"sgd": sg}).svm_constant(False) == 0.002
    assert T({"sgd": {"C": 0.002, "prior_C": None}}).svm_constant(True) == 0.002
    scores = torch.arange(1, 101, dtype=torch.float64) / 100  # 5th percentile: 0.0595
    t = T({"init_from": "m.mat", "thresh_percentile": 5.0}, published=-0.76)
    assert t.final_threshold(scores) == -0.76 and "lowered" in t.said[0]
    assert T({"init_from": "m.mat", "thresh_at_most_published": False}, published=-0.76).final_threshold(scores) == pytest.approx(0.0595)
    assert T({"init_from": "m.mat"}, published=0.5).final_threshold(scores) == pytest.approx(0.0595)  # lower already
    assert T({"init_rgb_from": "m.mat"}, published=-0.76).final_threshold(scores) == pytest.approx(0.0595)
    assert T({}).final_threshold(scores[:0]) == -1.0


def test_negative_photos_join_the_negatives_of_an_rgb_model_only(tmp_path):
    import dpm4d_torch.training.run as tr

    g = np.random.default_rng(0)
    for n in ("wall.png", "floor.jpg"):
        cv2.imwrite(str(tmp_path / n), g.integers(0, 256, (90, 400, 3), dtype=np.uint8))
    got = tr._negative_photos(str(tmp_path), 200, False, torch.float32)
    assert [tuple(n["rgb"].shape) for n in got] == [(3, 45, 200)] * 2 and got[0]["depth"].dtype == torch.float32
    assert tr._negative_photos(None, 200, False, torch.float32) == []
    with pytest.raises(ValueError, match="train.negatives.photos: .*no depth"):
        tr._negative_photos(str(tmp_path), 200, True, torch.float32)
    with pytest.raises(ValueError, match="photos_depth"):
        tr._negative_photos(str(tmp_path), 200, True, torch.float32, "flat")
    # photos_depth=rooms: each photo over a generated room's depth, at the photo's size
    from dpm4d_torch.data.synthetic import empty_rooms

    deep = tr._negative_photos(str(tmp_path), 200, True, torch.float32, "rooms")
    rooms = empty_rooms(2, seed=1)
    for item, plain, room in zip(deep, got, rooms):
        assert item["depth"].shape == (1, 45, 200) and torch.equal(item["rgb"], plain["rgb"])
        want = torch.nn.functional.interpolate(room["depth"][None], size=(45, 200), mode="nearest")[0]
        assert torch.equal(item["depth"], want) and float(item["depth"].max()) > 500  # a room's mm


@pytest.mark.filterwarnings("ignore:`torch.jit.script_method` is deprecated:DeprecationWarning")
def test_compiled_inference_trains_the_same_model(trained, scenes, tmp_path):
    """train.compile=true (inference's fused loops, the C kernel off) gives the default run's
    model (the C kernel) bit for bit, and leaves the process's compile switch as it found it."""
    import warnings

    import dpm4d_torch.inference.kernels as kernels

    kernels.use_compiled(True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kernels.window_max(torch.zeros(1, 3, 2), torch.zeros(1, 2), 2, 1)  # a failed compile switches it off
    ok = kernels.compiled_enabled()
    kernels.use_compiled(None)
    if not ok:
        pytest.skip("torch.compile is unavailable on this machine (no C++ toolchain?)")
    from dpm4d_torch.inference import native

    root, _ = scenes
    before = kernels._state["enabled"]
    native.use_native(False)  # the C kernel would take precedence over the compiled loops
    try:
        with warnings.catch_warnings(record=True) as seen:
            warnings.simplefilter("always")
            run(tiny_cfg(root, tmp_path / "compiled", compile=True))
    finally:
        native.use_native(None)
    fell_back = [str(w.message) for w in seen if "torch.compile" in str(w.message)]
    assert not fell_back, fell_back  # the compiled kernels really ran, all the way
    assert kernels._state["enabled"] == before
    a = torch.load(trained / "model.pt", weights_only=True)["mixture"]["state"]
    b = torch.load(tmp_path / "compiled" / "model.pt", weights_only=True)["mixture"]["state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_spring_floor_setting(trained, scenes, tmp_path):
    """sgd.spring_floor bounds the dx² and dy² spring weights from below (default 0.01, the
    reference's); a lower floor lets them go below 0.01, never below the floor."""
    root, _ = scenes
    a = torch.load(trained / "model.pt", weights_only=True)["mixture"]["state"]["springs"]
    assert float(a[:, [0, 2]].min()) >= 0.01 - 1e-7
    out = tmp_path / "floor"
    cfg = tiny_cfg(root, out)
    cfg.train.sgd.spring_floor = 0.002
    run(cfg)
    b = torch.load(out / "model.pt", weights_only=True)["mixture"]["state"]["springs"]
    assert float(b[:, [0, 2]].min()) >= 0.002 - 1e-7
    assert float(b[:, [0, 2]].min()) < 0.01 - 1e-4


def test_segmented_background_value():
    """train.segmented_background: the readings segmentation removes become that depth (0 by
    default: holes, as the evaluation pipeline makes them); sensor holes stay holes."""
    from dpm4d_torch.training.run import _segmented

    depth = torch.tensor([[[1000.0, 0.0, 3000.0], [1200.0, 2500.0, 0.0]]])
    keep = torch.tensor([[[True, True, False], [True, False, False]]])
    seg = lambda d: keep[None]  # noqa: E731
    assert _segmented(depth, seg).tolist() == [[[1000.0, 0.0, 0.0], [1200.0, 0.0, 0.0]]]
    assert _segmented(depth, seg, 9000.0).tolist() == [[[1000.0, 0.0, 9000.0], [1200.0, 9000.0, 0.0]]]


def test_pose_negatives_are_mined_and_the_person_still_found(scenes, tmp_path):
    """negatives.pose_per_image > 0: the warped positives' wrong poses (some part off its
    label) enter the cache from the first round on, and the model still finds the person."""
    root, _ = scenes
    out = tmp_path / "pose"
    cfg = tiny_cfg(root, out)
    cfg.train.negatives.pose_per_image = 3
    run(cfg)
    log = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]
    assert all(r["pose_negatives_new"] > 0 for r in log[1:]), [r["pose_negatives_new"] for r in log]
    assert all(r["pose_negatives_new"] <= 3 * r["positives_total"] for r in log)
    errs = held_out_errors(out / "model.pt", root)
    assert sum(errs) / len(errs) < 0.2, errs


def test_occluded_copies_of_the_positives(scenes):
    """positives.occluders.copies: that fraction of the positives gets a copy with a box over the
    legs (same points, depth holes there), drawn from the training seed; 0 adds none."""
    from dpm4d_torch.model.skeleton import load_skeleton
    from dpm4d_torch.training.run import _dataset, _load_frames, _positive_crops

    root, _ = scenes
    cfg = tiny_cfg(root, root / "unused")
    _, ds = _dataset(cfg)
    frames = _load_frames(ds, [0, 1, 2], None, torch.float32)
    sk = load_skeleton("dpm10")
    tc = OmegaConf.to_container(cfg.train)
    tc["positives"]["occluders"]["copies"] = 0.0
    plain = _positive_crops(frames, sk, tc, 5, 4, torch.float32)
    tc["positives"]["occluders"]["copies"] = 1.0
    both = _positive_crops(frames, sk, tc, 5, 4, torch.float32)
    n = plain["rgb"].shape[0]
    assert both["rgb"].shape[0] == 2 * n and torch.equal(both["rgb"][0::2], plain["rgb"])
    assert torch.equal(both["points"][1::2], plain["points"]) and torch.equal(both["source"][1::2], plain["source"])
    assert all(int((c == 0).sum()) > int((p == 0).sum()) for c, p in zip(both["depth"][1::2], plain["depth"]))
    again = _positive_crops(frames, sk, tc, 5, 4, torch.float32)
    assert torch.equal(again["rgb"], both["rgb"])
    tc["positives"]["occluders"]["copies"] = 1.5
    with pytest.raises(ValueError, match="occluders.copies"):
        _positive_crops(frames, sk, tc, 5, 4, torch.float32)


def test_by_skeleton_settings_are_merged_and_checked():
    from dpm4d_torch.training.run import _merge_settings

    tc = {"structured": {"weight": 1.0, "loss": "per_part"}, "rounds": 4}
    _merge_settings(tc, {"structured": {"weight": 0.0}, "rounds": 2}, "train")
    assert tc == {"structured": {"weight": 0.0, "loss": "per_part"}, "rounds": 2}
    with pytest.raises(ValueError, match="train.structured.wieght"):
        _merge_settings(tc, {"structured": {"wieght": 0.0}}, "train")
    shipped = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    base = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
    _merge_settings(base, shipped["by_skeleton"]["parse26"], "train")  # the shipped overrides name real keys
    assert base["structured"]["weight"] == 0.0 and base["positives"]["occluders"]["copies"] == 0.0
    assert base["negatives"]["select"] == "spread" and base["negatives"]["cache_size"] == 20000
    assert base["rounds"] == 4 and shipped["rounds"] == 6  # the baseline keeps its 4 rounds
    assert base["sgd"]["C"] == 0.002 and shipped["sgd"]["C"] == 0.001  # and the reference's C
    # and the strips of 10 frames (the strips of every frame, the 10-part default, collapse it)
    assert base["negatives"]["from_positive_frames"] == 10 and shipped["negatives"]["from_positive_frames"] == "all"


def _rgb_distance_to(est, published, pairs):
    """Mean over (part, type) of the relative distance of the RGB template to the nearest
    published template of its part."""
    g0, g1 = est.mixture.groups["rgb"]
    out = []
    for p, q in pairs:
        cand = published.filters[published.filter_index[q]].double()
        for t in range(est.mixture.num_types):
            own = est.mixture.filters[est.mixture.filter_index[p, t], g0:g1].double()
            d = (cand - own).flatten(1).norm(dim=1).min() / cand.flatten(1).norm(dim=1).mean()
            out.append(float(d.detach()))
    return sum(out) / len(out)


def test_rgb_templates_from_the_published_model(scenes, tmp_path, pose_release):
    """init_rgb_from: every part at a PARSE joint starts its RGB templates from PARSE's (one of
    its part's types, exactly); with the prior about them (sgd.prior auto) stage 2 keeps them
    nearer PARSE's than the plain ½‖w‖² does."""
    from dpm4d_torch.compat.pose_release import load_model
    from dpm4d_torch.model.checkpoint import load_checkpoint
    from dpm4d_torch.model.skeleton import load_skeleton
    from dpm4d_torch.training.run import published_parts

    mat = pose_release / "v1.4" / "PARSE_model.mat"
    if not mat.is_file():
        pytest.skip(f"{mat} is absent")
    root, _ = scenes
    pub = load_model(mat)
    pairs = published_parts(load_skeleton("dpm10"), load_skeleton("parse26"))
    assert len(pairs) == 10  # head, neck, shoulders, wrists (hands), hips, ankles (feet)
    run(tiny_cfg(root, tmp_path / "r0", rounds=0, init_rgb_from=str(mat)))
    est0, _ = load_checkpoint(tmp_path / "r0" / "model.pt")
    assert _rgb_distance_to(est0, pub, pairs) < 1e-6  # PARSE's float64 templates, in float32
    g0, g1 = est0.mixture.groups["rgb"]
    assert float(est0.mixture.filters[:, g1:].detach().abs().sum()) > 0  # depth templates from stage 1
    dist = {}
    for prior in ("auto", "zero"):
        out = tmp_path / prior
        run(tiny_cfg(root, out, rounds=1, init_rgb_from=str(mat), sgd={**tiny_cfg(root, out).train.sgd, "prior": prior}))
        est, _ = load_checkpoint(out / "model.pt")
        dist[prior] = _rgb_distance_to(est, pub, pairs)
    assert 0 < dist["auto"] < dist["zero"]


def test_prior_settings_are_checked(scenes, tmp_path, pose_release):
    root, _ = scenes
    mat = pose_release / "v1.4" / "PARSE_model.mat"
    with pytest.raises(ValueError, match="train.sgd.prior"):
        run(tiny_cfg(root, tmp_path / "p", rounds=1, sgd={**tiny_cfg(root, tmp_path).train.sgd, "prior": "centre"}))
    with pytest.raises(ValueError, match="init_from and train.init_rgb_from"):
        run(tiny_cfg(root, tmp_path / "q", rounds=1, init_from=str(mat), init_rgb_from=str(mat)))


def test_whole_positive_frames_as_negatives_keep_off_the_person(scenes, tmp_path, monkeypatch):
    """negatives.positive_frames=frames: the training frames themselves are mined, and no
    configuration that meets the person's box (grown by the margin) enters the cache; the
    model still finds the person."""
    import dpm4d_torch.training.run as tr

    root, _ = scenes
    seen = []
    real = tr._off_the_person

    def spy(d, boxes, exclude, keep):
        out = real(d, boxes, exclude, keep)
        kept = torch.isin(d["scores"], out["scores"])
        seen.append((int(d["scores"].shape[0]), int(out["scores"].shape[0]), bool(tr._overlaps(boxes[kept], exclude).any())))
        return out

    monkeypatch.setattr(tr.stage2, "_off_the_person", spy)  # where the mining looks it up
    cfg = tiny_cfg(root, tmp_path / "whole")
    cfg.train.negatives.positive_frames = "frames"
    cfg.train.negatives.per_round = None  # every image every round
    run(cfg)
    assert seen, "no whole positive frame was mined"
    # the person fills most of these 160x120 frames: candidates were found and those on it dropped
    assert sum(n_in for n_in, _, _ in seen) > sum(n_out for _, n_out, _ in seen)
    assert not any(hit for _, _, hit in seen)
    errs = held_out_errors(tmp_path / "whole" / "model.pt", root)
    assert sum(errs) / len(errs) < 0.2, errs


def test_off_the_person_by_hand():
    import dpm4d_torch.training.run as tr

    ex = torch.tensor([10.0, 10.0, 20.0, 20.0], dtype=torch.float64)
    boxes = torch.tensor([[[0, 0, 5, 5], [6, 6, 9, 9]],      # off
                          [[0, 0, 5, 5], [18, 0, 25, 12]],   # one part meets it
                          [[0, 0, 9, 9], [21, 21, 30, 30]],  # parts off, their union's box over it: kept out
                          [[30, 30, 40, 40], [41, 41, 50, 50]]], dtype=torch.float64)  # off
    assert tr._overlaps(boxes, ex).tolist() == [False, True, True, False]
    d = {"scores": torch.tensor([4.0, 3.0, 2.0, 1.0]), "level": torch.arange(4), "cells": torch.zeros(4, 2, 2),
         "types": torch.zeros(4, 2), "violating": 7, "cells_total": 9}
    out = tr._off_the_person(d, boxes, ex, None)
    assert out["scores"].tolist() == [4.0, 1.0] and out["level"].tolist() == [0, 3] and out["violating"] == 7
    assert tr._off_the_person(d, boxes, ex, 1)["scores"].tolist() == [4.0]
    from dpm4d_torch._config_checks import positive_frame_mode

    with pytest.raises(ValueError, match="positive_frames"):
        positive_frame_mode("halves")


def test_clutter_negatives_get_room_depth_for_an_rgbd_model_only():
    import dpm4d_torch.training.run as tr
    from dpm4d_torch._train_settings import TrainSettings
    from dpm4d_torch.data.clutter import clutter_images
    from dpm4d_torch.data.synthetic import empty_rooms

    assert tr._clutter_negatives(0, True, torch.float32) == []
    flat = tr._clutter_negatives(2, False, torch.float64)
    want = clutter_images(2)
    assert all(torch.equal(n["rgb"], w) for n, w in zip(flat, want))
    assert all(n["depth"].shape == (1, 240, 320) and n["depth"].dtype == torch.float64 and not n["depth"].any() for n in flat)
    deep = tr._clutter_negatives(2, True, torch.float32)
    for n, room in zip(deep, empty_rooms(2, seed=2)):  # seed 2: not the photos' rooms (seed 1)
        assert torch.equal(n["depth"], room["depth"]) and float(n["depth"].max()) > 500
    assert TrainSettings.from_config({}).negatives.clutter == 0  # off unless asked for
    assert TrainSettings.from_config({"negatives": {"clutter": 40}}).negatives.clutter == 40
    with pytest.raises(ValueError, match="train.negatives.clutter"):
        TrainSettings.from_config({"negatives": {"clutter": -3}})


def _mixed(cfg, *roots, **entry):
    cfg.data.mix_with = [{"root": str(r), "train_subjects": [1], **entry,
                          "dataset": {"_target_": "dpm4d_torch.data.cad60.CAD60Dataset"}} for r in roots]
    return cfg


def test_mixed_data_sets_join_the_training_frames(scenes, tmp_path, caplog):
    """data.mix_with: a second folder's training frames and its person-free frames join the
    training set: the same folder mixed in once more doubles the positives; a model trained on
    two stick-figure worlds finds the person in the held-out frames of both."""
    import re

    root, _ = scenes

    def positives(cfg, out):
        cfg.train.positives.occluders.copies = 0.0  # random per positive: counts would differ by chance
        run(cfg)
        return json.loads((out / "log.jsonl").read_text().splitlines()[0])["positives_total"]

    alone = positives(tiny_cfg(root, tmp_path / "alone", rounds=1), tmp_path / "alone")
    twice = positives(_mixed(tiny_cfg(root, tmp_path / "mix", rounds=1), root), tmp_path / "mix")
    assert twice == 2 * alone
    other = tmp_path / "other"
    write_scenes(other, frames_per_subject=6, subjects=2, seed=7, empty=3)
    cfg = _mixed(tiny_cfg(root, tmp_path / "negs", rounds=0), other)
    cfg.train.negatives.from_positive_frames = 0  # no strips: the negatives are the other folder's 3 empty frames
    with caplog.at_level("DEBUG", logger="dpm4d_torch.training.run"):
        run(cfg)
    assert [int(n) for n in re.findall(r"(\d+) negative images", caplog.text)] == [3]
    out2 = tmp_path / "mix2"
    run(_mixed(tiny_cfg(root, out2, rounds=2), other))
    errs_a = held_out_errors(out2 / "model.pt", root)
    errs_b = held_out_errors(out2 / "model.pt", other)
    assert sum(errs_a) / len(errs_a) < 0.2 and sum(errs_b) / len(errs_b) < 0.2, (errs_a, errs_b)
    # data.mix_frames caps each mixed set: 2 of its 6 training frames
    cfg = _mixed(tiny_cfg(root, tmp_path / "mix3", rounds=1), root)
    cfg.data.mix_frames = 2
    assert positives(cfg, tmp_path / "mix3") == alone + 2 * alone // 6


@pytest.mark.parametrize("mix, frames, match", [
    ("no_such_data_set", None, r"data.mix_with\[0\]: no data config 'no_such_data_set' \(known: \["),
    ("synthetic", None, None),
    ({"root": "/no/such/folder", "train_subjects": [1], "dataset": {"_target_": "x.Y"}}, None,
     r"data.mix_with\[0\].root: no such folder: /no/such/folder"),
    ({"root": ".", "train_subjects": [], "dataset": {"_target_": "x.Y"}}, None, r"data.mix_with\[0\].train_subjects: expected a non-empty list"),
    ({"root": ".", "train_subjects": [1]}, None, r"data.mix_with\[0\]: the data config has no dataset with a _target_"),
    ({"root": ".", "train_subjects": [1], "dataset": {"_target_": "x.Y"}, "mix_with": ["synthetic"]}, None,
     r"data.mix_with\[0\].mix_with: a mixed data set cannot mix others in"),
    ("synthetic", 0, r"data.mix_frames: expected an integer >= 1, got 0"),
])
def test_bad_mixed_data_names_the_key(mix, frames, match):
    from dpm4d_torch._config_checks import check_mixed_data
    from dpm4d_torch._validation import ConfigError

    data = {"mix_with": [mix], "mix_frames": frames}
    if match is None:  # a shipped data config by name: loaded, interpolations resolved
        (m,) = check_mixed_data(data)
        assert m["train_subjects"] == [1, 2, 3, 4, 5] and "${" not in str(m["root"])
        return
    with pytest.raises(ConfigError, match=match):
        check_mixed_data(data)
    with pytest.raises(ConfigError, match=r"data.mix_with: expected a list of data configs"):
        check_mixed_data({"mix_with": "synthetic"})


def test_mixed_data_of_another_joint_layout_is_refused(scenes, tmp_path):
    """A mixed set whose frames have another number of joints is refused, naming it, before training."""
    root, _ = scenes
    cfg = _mixed(tiny_cfg(root, tmp_path / "bad", rounds=1), root)
    cfg.data.mix_with[0].dataset = {"_target_": "tests.training.test_run._FewerJoints"}
    with pytest.raises(ValueError, match=r"data.mix_with\[0\]: its frames have 14 joints, data's 15"):
        run(cfg)


class _FewerJoints:
    """A CAD-60 folder read with its last joint dropped (another joint layout)."""

    def __init__(self, root, subjects):
        from dpm4d_torch.data.cad60 import CAD60Dataset

        self.ds = CAD60Dataset(root, subjects=subjects)

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        it = dict(self.ds[i])
        for k in ("joints_2d", "joints_3d", "visible", "confidence"):
            if k in it:
                it[k] = it[k][:-1]
        return it
