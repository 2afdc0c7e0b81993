"""python -m dpm4d_torch.predict: eval's per-frame records for any frames, CAD-60 skeleton files."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import torch

from dpm4d_torch import predict as PR
from dpm4d_torch.data.cad60 import CAD60Dataset, parse_skeleton_file


@pytest.fixture(scope="module")
def tiny_synthetic(tmp_path_factory):
    from dpm4d_torch.data.synthetic import ensure_dataset

    root = tmp_path_factory.mktemp("syn")
    ensure_dataset(root, subjects=4, videos=1, frames=3, seed=0, empty_frames=0)
    return root


@pytest.fixture(scope="module")
def random_model(tmp_path_factory):
    from dpm4d_torch.model import build_estimator, save_checkpoint

    est = build_estimator("dpm10", features="hog_rgbd")
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        est.mixture.filters.copy_(torch.randn(est.mixture.filters.shape, generator=g, dtype=est.mixture.filters.dtype) * 0.05)
    path = tmp_path_factory.mktemp("model") / "model.pt"
    save_checkpoint(path, est)
    return path


def _records(path):
    lines = path.read_text().splitlines()
    return json.loads(lines[0]), [json.loads(x) for x in lines[1:]]


def _read_back(skel_dir, images_root, subjects):
    """The written skeletons read by CAD60Dataset, beside links to the frames' image folders."""
    root = skel_dir.parent / (skel_dir.name + "_read")
    shutil.copytree(skel_dir, root)
    for s in subjects:
        for vid in (images_root / f"data{s}").iterdir():
            if vid.is_dir():
                os.symlink(vid, root / f"data{s}" / vid.name)
    return CAD60Dataset(root, subjects=subjects)


def test_same_records_as_eval_and_skeleton_round_trip(tiny_synthetic, tmp_path):
    """predict_frames gives eval's predictions.jsonl records; the skeleton files read back by
    the CAD-60 reader give the predicted 3-D joints (float32 bit for bit), confidence 0 where
    a joint has none."""
    from omegaconf import OmegaConf

    from dpm4d_torch.evaluation import run as R
    from dpm4d_torch.model.skeleton import load_skeleton
    from tests.evaluation.test_run import OracleEstimator, _eval_cfg

    ds = CAD60Dataset(tiny_synthetic, subjects=[4])
    gt = torch.stack([ds.skeleton(i)["joints_2d"] for i in range(len(ds))])
    sk = load_skeleton("dpm10")
    offset = torch.tensor([3.0, 4.0], dtype=torch.float64)
    cfg = _eval_cfg(tiny_synthetic, batch_size=2, lift_candidates=1, qualitative_frames=1)
    R.evaluate_config(cfg, tmp_path / "eval", estimator=OracleEstimator(sk, gt, offset))
    _, eval_recs = _records(tmp_path / "eval" / "predictions.jsonl")

    plain = OmegaConf.to_container(cfg)
    records, seconds = PR.predict_frames(OracleEstimator(sk, gt, offset), sk, ds, rig=ds.camera,
                                         lifter=R.build_lifter(plain, sk), batch_size=2, sequences=True)
    for r in records:
        r["id"].update(ds.frame_files(r["index"]))
    assert json.loads(json.dumps(records)) == eval_recs and seconds > 0
    lifted = [r for r in records if r["joints_3d"] is not None]
    assert len(lifted) == 3 and any(p is None for p in lifted[0]["joints_3d"])  # the 10-part model has no torso

    PR.write_skeleton_dir(tmp_path / "skel", PR.skeleton_files(records, ds.camera), ds.camera)
    assert sorted(p.name for p in (tmp_path / "skel" / "data4").iterdir()) == ["0400000001.txt", "activityLabel.txt"]
    assert len(parse_skeleton_file(tmp_path / "skel" / "data4" / "0400000001.txt")) == 3
    back = _read_back(tmp_path / "skel", tiny_synthetic, [4])
    assert [(f.video, f.frame, f.activity) for f in back.frames] == [(f.video, f.frame, f.activity) for f in ds.frames]
    for i, r in enumerate(records):
        got = back.skeleton(i)
        given = torch.tensor([p is not None for p in r["joints_3d"]])
        assert torch.equal(got["confidence"] > 0, given)
        want = torch.tensor([p if p is not None else [0.0] * 3 for p in r["joints_3d"]], dtype=torch.float32)
        assert torch.equal(got["joints_3d"], want)  # the rig's extrinsic is the identity


def test_cli_cad60_and_pairs(small_cad60, random_model, tmp_path, capsys):
    """The command line on a CAD-60 folder and on the same frames as a pairs list."""
    out = tmp_path / "poses.jsonl"
    rc = PR.main([str(random_model), "--cad60", str(small_cad60), "--out", str(out), "--skeletons",
                  str(tmp_path / "skel"), "--thresh=-1e9", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    assert "2 frames" in capsys.readouterr().out
    header, recs = _records(out)
    assert header["frames"] == 2 and header["model"]["skeleton"] == "dpm10" and header["model"]["kind"] == "model.pt"
    assert [r["id"]["frame"] for r in recs] == [1, 2] and all(r["score"] is not None for r in recs)
    assert all(r["joints_3d"] is not None and len(r["visible"]) == 15 for r in recs)
    umask = os.umask(0)
    os.umask(umask)
    assert ((tmp_path / "skel").stat().st_mode & 0o777) == 0o777 & ~umask  # not mkdtemp's 0700
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    back = _read_back(tmp_path / "skel", small_cad60, [4])
    for i, r in enumerate(recs):
        want = torch.tensor([p if p is not None else [0.0] * 3 for p in r["joints_3d"]], dtype=torch.float32)
        assert torch.equal(back.skeleton(i)["joints_3d"], want)

    # the same frames as a pairs list (relative paths, a comment, a comma), the set's camera
    lst = tmp_path / "pairs.txt"
    rel = os.path.relpath(small_cad60, tmp_path)
    lst.write_text("# rgb depth\n"
                   f"{rel}/data4/0000000004/RGB_1.png {rel}/data4/0000000004/Depth_1.png\n\n"
                   f"{small_cad60}/data4/0000000004/RGB_2.png, {small_cad60}/data4/0000000004/Depth_2.png\n")
    out2 = tmp_path / "pairs.jsonl"
    assert PR.main([str(random_model), "--pairs", str(lst), "--camera", str(small_cad60 / "camera.json"),
                    "--out", str(out2), "--thresh=-1e9", "--quiet"]) == 0
    _, recs2 = _records(out2)
    for a, b in zip(recs, recs2):
        assert b["id"]["rgb_file"].endswith(a["id"]["rgb_file"])
        # the detector sees the same pixels: the same detections
        assert [(d["score"], d["box"], d["joints_2d"]) for d in a["detections"]] == \
               [(d["score"], d["box"], d["joints_2d"]) for d in b["detections"]]
    assert (out.stat().st_mode & 0o777) == (out2.stat().st_mode & 0o777)


def test_cli_refuses_bad_input_before_work(small_cad60, random_model, tmp_path, capsys):
    out = tmp_path / "o.jsonl"

    def refused(argv, *needles):
        assert PR.main([str(x) for x in argv]) == 2
        err = capsys.readouterr().err
        for n in needles:
            assert n in err, (n, err)
        assert not out.exists()

    mine = tmp_path / "mine.jsonl"
    mine.write_text("keep me")
    refused([random_model, "--cad60", small_cad60, "--out", mine], "exists")
    assert mine.read_text() == "keep me"
    full = tmp_path / "full"
    full.mkdir()
    (full / "x.txt").write_text("x")
    refused([random_model, "--cad60", small_cad60, "--out", out, "--skeletons", full], "--skeletons", "not an empty")
    assert (full / "x.txt").read_text() == "x"
    refused([tmp_path / "nope.pt", "--cad60", small_cad60, "--out", out], "MODEL: no such file")
    refused([random_model, "--cad60", tmp_path / "nowhere", "--out", out], "--cad60: no such folder")
    refused([random_model, "--cad60", small_cad60, "--subjects", "7", "--out", out], "data7")
    lst = tmp_path / "pairs.txt"
    lst.write_text(f"{small_cad60}/data4/0000000004/RGB_1.png {small_cad60}/data4/0000000004/Depth_1.png\n"
                   f"{small_cad60}/data4/0000000004/RGB_1.png {tmp_path}/missing.png\n")
    refused([random_model, "--pairs", lst, "--out", out], "line 2", "missing.png")
    lst.write_text("only_one_path.png\n")
    refused([random_model, "--pairs", lst, "--out", out], "line 1", "two paths")
    img = small_cad60 / "data4" / "0000000004" / "RGB_1.png"
    refused([random_model, "--images", img, "--out", out], "uses depth")
    refused([random_model, "--images", img, "--out", out, "--skeletons", tmp_path / "s"], "no depth")
    # the default camera (CAD-60's 320 x 240) does not fit 80 x 60 frames: named, with the way out
    lst.write_text(f"{small_cad60}/data4/0000000004/RGB_1.png {small_cad60}/data4/0000000004/Depth_1.png\n")
    refused([random_model, "--pairs", lst, "--out", out], "80x60", "--camera")
    refused([random_model, "--cad60", small_cad60, "--out", out, "--depth-scale", "-1"], "--depth-scale")
    refused([random_model, "--cad60", small_cad60, "--out", out, "--parts-on-depth", "-1"], "--parts-on-depth")
    refused([random_model, "--cad60", small_cad60, "--out", out, "--occluded-floor", "2"], "--occluded-floor")


@pytest.mark.parametrize("flag,want", [([], 0.1), (["--parts-on-depth", "0"], 0.0), (["--parts-on-depth", "0.3"], 0.3)])
def test_hands_on_the_depth_as_eval(small_cad60, random_model, tmp_path, monkeypatch, flag, want):
    """An RGB-D model predicts with eval.yaml's hands on the depth unless --parts-on-depth says otherwise."""
    seen = {}
    real = PR.predict_frames

    def spy(est, *a, **k):
        seen["pod"], seen["parts"] = est.parts_on_depth, est.parts_on_depth_parts
        return real(est, *a, **k)

    monkeypatch.setattr(PR, "predict_frames", spy)
    out = tmp_path / "p.jsonl"
    assert PR.main([str(random_model), "--cad60", str(small_cad60), "--out", str(out), "--thresh=-1e9", "--quiet", *flag]) == 0
    assert seen == {"pod": want, "parts": ("left_hand", "right_hand")}


@pytest.mark.parametrize("flag,want", [([], 0.9), (["--occluded-floor", "0"], 0.0), (["--occluded-floor", "0.5"], 0.5)])
def test_occluded_feet_as_eval(small_cad60, random_model, tmp_path, monkeypatch, flag, want):
    """An RGB-D model predicts with eval.yaml's occluded floor (0.9) on the feet unless --occluded-floor says otherwise."""
    seen = {}
    real = PR.predict_frames

    def spy(est, *a, **k):
        seen["floor"], seen["parts"], seen["margin"] = est.occluded_floor, est.occluded_parts, est.occluded_margin
        return real(est, *a, **k)

    monkeypatch.setattr(PR, "predict_frames", spy)
    out = tmp_path / "p.jsonl"
    assert PR.main([str(random_model), "--cad60", str(small_cad60), "--out", str(out), "--thresh=-1e9", "--quiet", *flag]) == 0
    assert seen == {"floor": want, "parts": ("left_foot", "right_foot"), "margin": 150.0}


def test_rgb_model_on_images(pose_release, tmp_path):
    """A published RGB model on photos: 2-D joints, no 3-D; the torso is not a PARSE part."""
    img = pose_release / "v1.4" / "images" / "im0111.jpg"
    out = tmp_path / "o.jsonl"
    assert PR.main([str(pose_release / "v1.4" / "PARSE_model.mat"), "--images", str(img), "--out", str(out),
                    "--quiet"]) == 0
    header, (rec,) = _records(out)
    assert header["model"]["kind"] == "pose-release .mat" and header["model"]["lifting"] == "none"
    assert rec["joints_3d"] is None and rec["id"]["rgb_file"] == str(img)
    assert rec["score"] is not None and rec["detections"][0]["score"] == rec["score"]
    assert rec["reasons"][2] == "the model has no part for it"
    assert all((p is None) == (w is not None) for p, w in zip(rec["joints_2d"], rec["reasons"]))
    assert np.isfinite(np.array(rec["box"])).all()


class TestDevice:
    """--device: the model and the frames on the device, the records as on the CPU; a bad
    device refused naming the option before any frame is read."""

    @pytest.mark.parametrize("value, message", [
        ("tpu", "--device: expected cpu, auto, cuda or cuda:N, got 'tpu'"),
        ("cuda:7", "--device: cuda:7 was asked for, but"),
    ])
    def test_refused_before_work(self, small_cad60, random_model, tmp_path, capsys, monkeypatch, value, message):
        monkeypatch.setattr(PR, "_frames", lambda args: pytest.fail("the frames were read"))
        out = tmp_path / "o.jsonl"
        assert PR.main([str(random_model), "--cad60", str(small_cad60), "--out", str(out), "--device", value]) == 2
        assert message in capsys.readouterr().err
        assert not out.exists()

    def test_records_as_on_the_cpu(self, small_cad60, random_model, tmp_path, device):
        outs = []
        for dev in ("cpu", str(device)):
            out = tmp_path / f"{dev.replace(':', '_')}-{len(outs)}.jsonl"
            assert PR.main([str(random_model), "--cad60", str(small_cad60), "--out", str(out), "--thresh=-1e9",
                            "--quiet", "--dtype", "float64", "--device", dev]) == 0
            outs.append(_records(out))
        (h0, r0), (h1, r1) = outs
        assert h1["config"]["predict"]["device"] == str(device)
        assert len(r0) == len(r1) == 2
        for a, b in zip(r0, r1):
            assert a["id"] == b["id"] and len(a["detections"]) == len(b["detections"])
            for k in ("joints_2d", "joints_3d"):
                assert [p is None for p in a[k]] == [p is None for p in b[k]]
                ok = [i for i, p in enumerate(a[k]) if p is not None]
                assert np.allclose([a[k][i] for i in ok], [b[k][i] for i in ok], rtol=0, atol=1e-6)
            assert abs(a["score"] - b["score"]) < 1e-8
