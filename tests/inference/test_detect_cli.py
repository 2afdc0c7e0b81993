"""The detect command line (dpm4d_torch/detect.py): JSON, overlays, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dpm4d_torch.detect import main


@pytest.fixture(scope="module")
def buffy(pose_release):
    return pose_release / "v1.4" / "BUFFY_model.mat"


def test_json_and_overlay(tmp_path, buffy, pose_release):
    img = pose_release / "v1.4" / "images" / "im0111.jpg"
    out = tmp_path / "out.json"
    rc = main([str(buffy), str(img), "--out", str(out), "--overlay", str(tmp_path / "ov"), "--thresh", "-1.5",
               "--dtype", "float64"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["parts"][0] == "head" and len(doc["parents"]) == 18
    rec = doc["images"][0]
    assert rec["height"] == 167 and rec["width"] == 145
    dets = rec["detections"]
    assert len(dets) >= 1 and all(dets[i]["score"] >= dets[i + 1]["score"] for i in range(len(dets) - 1))
    d = dets[0]
    b, j = np.array(d["boxes"]), np.array(d["joints"])
    assert b.shape == (18, 4) and j.shape == (18, 2) and len(d["types"]) == 18
    assert np.allclose(j, (b[:, :2] + b[:, 2:]) / 2)
    ov = cv2.imread(str(tmp_path / "ov" / "im0111.png"))
    assert ov.shape == (167, 145, 3)
    assert not list(tmp_path.glob("*.tmp"))


def test_errors(tmp_path, buffy, pose_release, capsys):
    out = str(tmp_path / "o.json")
    assert main([str(buffy), str(tmp_path / "missing.jpg"), "--out", out]) == 2
    assert "missing.jpg" in capsys.readouterr().err
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    assert main([str(buffy), str(bad), "--out", out]) == 2
    assert "bad.jpg is not a readable image" in capsys.readouterr().err
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((20, 30, 3), np.uint8))
    assert main([str(buffy), str(small), "--out", out]) == 2
    assert "small.png" in capsys.readouterr().err
    notmodel = tmp_path / "m.mat"
    notmodel.write_bytes(b"xx")
    assert main([str(notmodel), str(small), "--out", out]) == 2
    assert "m.mat" in capsys.readouterr().err


def test_rgbd_needs_depth(tmp_path, pose_release):
    from dpm4d_torch.model.checkpoint import save_checkpoint
    from dpm4d_torch.model.dpm import build_estimator

    ck = tmp_path / "rgbd.pt"
    save_checkpoint(ck, build_estimator("dpm10", features="hog_rgbd"))
    img = pose_release / "v1.4" / "images" / "im0111.jpg"
    assert main([str(ck), str(img), "--out", str(tmp_path / "o.json")]) == 2
    depth = tmp_path / "d.png"
    cv2.imwrite(str(depth), np.full((167, 145), 2000, np.uint16))
    assert main([str(ck), str(img), "--out", str(tmp_path / "o.json"), "--depth", str(depth), "--thresh=-1e9"]) == 0
    doc = json.loads((tmp_path / "o.json").read_text())
    assert len(doc["images"][0]["detections"]) >= 1
    assert main([str(ck), str(img), str(img), "--out", str(tmp_path / "o.json"), "--depth", str(depth)]) == 2


def test_focal_turns_the_models_size_band_on(tmp_path, pose_release, capsys):
    """--focal (the camera's fy) gates an RGB-D model's poses by its part_size_range: on a flat
    depth map every pose kept has the band's size; --focal needs --depth and a positive number."""
    from dpm4d_torch.model.checkpoint import save_checkpoint
    from dpm4d_torch.model.dpm import build_estimator

    img = pose_release / "v1.4" / "images" / "im0111.jpg"
    depth = tmp_path / "d.png"
    cv2.imwrite(str(depth), np.full((167, 145), 2000, np.uint16))
    est = build_estimator("dpm10", num_types=2, features="hog_rgbd")
    ck = tmp_path / "plain.pt"
    save_checkpoint(ck, est)
    args = [str(img), "--depth", str(depth), "--thresh=-1e9", "--focal", "500"]
    assert main([str(ck), *args, "--out", str(tmp_path / "a.json")]) == 0
    dets = json.loads((tmp_path / "a.json").read_text())["images"][0]["detections"]

    def size(d):  # mm: mean part box side x 2000 mm / 500 px (every centre on the flat map)
        b = np.array(d["boxes"], dtype=float)
        return float((b[:, 2] - b[:, 0] + 1).mean()) * 2000.0 / 500.0

    sizes = sorted({round(size(d), 6) for d in dets})
    assert len(sizes) >= 2, "the test needs poses at two pyramid levels"
    want = sizes[0] if round(size(dets[0]), 6) != sizes[0] else sizes[-1]  # not the top pose's size
    est.part_size_range = (want / 1.01, want * 1.01)
    banded = tmp_path / "banded.pt"
    save_checkpoint(banded, est)
    assert main([str(banded), *args, "--out", str(tmp_path / "b.json")]) == 0
    kept = json.loads((tmp_path / "b.json").read_text())["images"][0]["detections"]
    assert kept and all(abs(size(d) - want) < 1e-3 * want for d in kept)
    assert main([str(banded), *args[:-2], "--out", str(tmp_path / "c.json")]) == 0  # no --focal: no gate
    assert json.loads((tmp_path / "c.json").read_text())["images"][0]["detections"] == dets
    assert main([str(banded), str(img), "--focal", "500", "--out", str(tmp_path / "d.json")]) == 2
    assert "--focal: given without --depth" in capsys.readouterr().err
    assert main([str(banded), *args[:-1], "0", "--out", str(tmp_path / "d.json")]) == 2
    assert "--focal" in capsys.readouterr().err


def test_compile_flag_switches_the_kernels_on(tmp_path, buffy, pose_release, monkeypatch):
    import dpm4d_torch.inference.kernels as kernels

    calls = []
    monkeypatch.setattr(kernels, "use_compiled", lambda on: calls.append(on))  # record, do not compile here
    img = pose_release / "v1.4" / "images" / "im0111.jpg"
    assert main([str(buffy), str(img), "--out", str(tmp_path / "a.json"), "--compile"]) == 0
    assert calls == [True]
    assert main([str(buffy), str(img), "--out", str(tmp_path / "b.json")]) == 0
    assert calls == [True]
    assert (tmp_path / "a.json").read_text() == (tmp_path / "b.json").read_text()


class TestDevice:
    """--device: passed through to the model and the images; a bad name or CUDA without CUDA
    refused naming the option before the model is loaded."""

    def test_cpu_is_the_default(self, tmp_path, buffy, pose_release):
        img = pose_release / "v1.4" / "images" / "im0111.jpg"
        a, b = tmp_path / "a.json", tmp_path / "b.json"
        assert main([str(buffy), str(img), "--out", str(a), "--thresh", "-1.5"]) == 0
        assert main([str(buffy), str(img), "--out", str(b), "--thresh", "-1.5", "--device", "cpu"]) == 0
        assert a.read_bytes() == b.read_bytes()

    @pytest.mark.parametrize("value, message", [
        ("gpu0", "--device: expected cpu, auto, cuda or cuda:N, got 'gpu0'"),
        ("cuda:99", "--device: cuda:99 was asked for, but"),
    ])
    def test_bad_device_before_loading(self, tmp_path, buffy, pose_release, capsys, monkeypatch, value, message):
        import dpm4d_torch.detect as detect

        monkeypatch.setattr(detect, "load_estimator", lambda *a, **k: pytest.fail("the model was loaded"))
        img = pose_release / "v1.4" / "images" / "im0111.jpg"
        assert main([str(buffy), str(img), "--out", str(tmp_path / "o.json"), "--device", value]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "o.json").exists()

    def test_cuda_without_cuda(self, tmp_path, buffy, pose_release, capsys):
        import torch

        if torch.cuda.is_available():
            pytest.skip("this machine has CUDA")
        img = pose_release / "v1.4" / "images" / "im0111.jpg"
        assert main([str(buffy), str(img), "--out", str(tmp_path / "o.json"), "--device", "cuda"]) == 2
        assert "--device: cuda was asked for, but CUDA is not available here" in capsys.readouterr().err

    def test_same_detections_on_every_device(self, tmp_path, buffy, pose_release, device):
        img = pose_release / "v1.4" / "images" / "im0111.jpg"
        a, b = tmp_path / "cpu.json", tmp_path / "dev.json"
        args = [str(buffy), str(img), "--thresh", "-1.5", "--dtype", "float64"]
        assert main(args + ["--out", str(a)]) == 0
        assert main(args + ["--out", str(b), "--device", str(device)]) == 0
        da, db = (json.loads(p.read_text())["images"][0]["detections"] for p in (a, b))
        assert len(da) == len(db) >= 1
        for x, y in zip(da, db):
            assert x["types"] == y["types"] and x["level"] == y["level"]
            assert np.allclose(x["boxes"], y["boxes"], rtol=0, atol=1e-9)
            assert abs(x["score"] - y["score"]) < 1e-9


def test_parts_on_depth_keeps_the_hands_on_the_depth(tmp_path, pose_release, capsys):
    """An RGB-D model's hands (the default --parts-on-depth-joints) lie on the depth map's
    readings or beyond the image; --parts-on-depth 0 gives the unconstrained poses back."""
    from dpm4d_torch.model.checkpoint import save_checkpoint
    from dpm4d_torch.model.dpm import build_estimator

    img = pose_release / "v1.4" / "images" / "im0111.jpg"
    d = np.zeros((167, 145), np.uint16)
    d[30:140, 50:100] = 2000  # a person-sized blob, the rest no reading
    depth = tmp_path / "d.png"
    cv2.imwrite(str(depth), d)
    est = build_estimator("dpm10", num_types=2, features="hog_rgbd")
    ck = tmp_path / "m.pt"
    save_checkpoint(ck, est)
    args = [str(ck), str(img), "--depth", str(depth), "--thresh=-1e9", "--depth-support", "0"]

    def hands_off(out):  # hand parts whose box centre is in the image but has no reading within 0.1 x side
        n = 0
        for det in json.loads(out.read_text())["images"][0]["detections"]:
            for k in (4, 5):  # dpm10's left_hand, right_hand
                x1, y1, x2, y2 = det["boxes"][k]
                cx, cy, r = (x1 + x2) / 2, (y1 + y2) / 2, 0.1 * (x2 - x1 + 1)
                if 0 <= cx <= 144 and 0 <= cy <= 166:
                    u0, u1 = max(0, int(np.ceil(cx - r))), min(144, int(np.floor(cx + r)))
                    v0, v1 = max(0, int(np.ceil(cy - r))), min(166, int(np.floor(cy + r)))
                    n += not (d[v0:v1 + 1, u0:u1 + 1] > 0).any()
        return n

    assert main([*args, "--out", str(tmp_path / "on.json")]) == 0
    assert main([*args, "--parts-on-depth", "0", "--out", str(tmp_path / "off.json")]) == 0
    assert hands_off(tmp_path / "on.json") == 0
    assert hands_off(tmp_path / "off.json") > 0
    assert main([*args, "--parts-on-depth-joints", "LEFT_WRIST", "--out", str(tmp_path / "x.json")]) == 2
    assert "--parts-on-depth-joints" in capsys.readouterr().err
    assert main([*args, "--parts-on-depth", "-1", "--out", str(tmp_path / "x.json")]) == 2
    assert "--parts-on-depth" in capsys.readouterr().err
