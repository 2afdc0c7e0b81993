"""``python -m dpm4d_torch.detect`` with bad input: depth in another unit, a depth / model
mismatch, overlays of inputs sharing a name, non-finite thresholds, output paths that are
folders, unwritable or inputs, images too large (from the header) or truncated. Each is
refused before the work with one message naming the argument or file, exit status 2, and
nothing written."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from .test_entry_points import _unwritable


@pytest.fixture(scope="module")
def buffy(pose_release):
    return pose_release / "v1.4" / "BUFFY_model.mat"


@pytest.fixture(scope="module")
def image(pose_release):
    return pose_release / "v1.4" / "images" / "im0111.jpg"  # 145 x 167


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory):
    from dpm4d_torch.model.checkpoint import save_checkpoint
    from dpm4d_torch.model.dpm import build_estimator

    ck = tmp_path_factory.mktemp("rgbd") / "rgbd.pt"
    save_checkpoint(ck, build_estimator("dpm10", features="hog_rgbd"))
    return ck


def _detect(args, capsys) -> tuple[int, str]:
    from dpm4d_torch.detect import main

    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def test_depth_in_another_unit_is_refused(rgbd, image, tmp_path, capsys):
    h, w = 167, 145
    out = tmp_path / "o.json"
    cornell = tmp_path / "cornell.png"  # 2.5 m as Cornell's 8-bit tool writes it
    cv2.imwrite(str(cornell), np.full((h, w), round(2500 * 255 / 20000), np.uint8))
    metres = tmp_path / "metres.tiff"
    cv2.imwrite(str(metres), np.full((h, w), 2.5, np.float32))
    zero = tmp_path / "zero.png"
    cv2.imwrite(str(zero), np.zeros((h, w), np.uint16))
    for depth, want in ((cornell, "it looks like 8-bit depth as Cornell's CAD-60 tool writes it (mm = value x 20000/255: "
                                  "--depth-scale 78.4314)"),
                        (metres, "it looks like metres (--depth-scale 1000)"),
                        (zero, "no depth reading (every pixel is 0")):
        code, err = _detect([rgbd, image, "--out", out, "--depth", depth], capsys)
        assert code == 2 and str(depth) in err and want in err, err
        assert not out.exists()
    for depth, scale in ((cornell, "cad60"), (metres, "1000")):
        assert _detect([rgbd, image, "--out", out, "--depth", depth, "--depth-scale", scale], capsys)[0] == 0
        assert out.is_file()
        out.unlink()


def test_depth_and_model_must_agree(buffy, rgbd, image, tmp_path, capsys):
    depth = tmp_path / "d.png"
    cv2.imwrite(str(depth), np.full((167, 145), 2000, np.uint16))
    out = tmp_path / "o.json"
    code, err = _detect([buffy, image, "--out", out, "--depth", depth], capsys)
    assert code == 2 and f"--depth: {buffy} is an RGB model (it does not use depth); leave --depth out" in err
    code, err = _detect([rgbd, image, "--out", out], capsys)
    assert code == 2 and "--depth: this model uses depth (RGB-D)" in err
    code, err = _detect([buffy, image, "--out", out, "--depth-scale", "1000"], capsys)
    assert code == 2 and "--depth-scale: given without --depth" in err
    assert not out.exists()


def test_overlays_of_inputs_sharing_a_name(buffy, image, tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    img = cv2.imread(str(image))
    cv2.imwrite(str(a / "frame.png"), img)
    cv2.imwrite(str(b / "frame.png"), img[:, ::-1])  # another picture, the same file name
    out, ov = tmp_path / "o.json", tmp_path / "ov"
    code, _ = _detect([buffy, a / "frame.png", b / "frame.png", "--out", out, "--overlay", ov, "--thresh", "-1.5"], capsys)
    assert code == 0
    doc = json.loads(out.read_text())
    names = [r["overlay"] for r in doc["images"]]
    assert names == ["frame-1.png", "frame-2.png"] and sorted(p.name for p in ov.iterdir()) == names
    assert (ov / names[0]).read_bytes() != (ov / names[1]).read_bytes()
    from dpm4d_torch.detect import overlay_names

    assert overlay_names(["x/a.jpg", "y/a.png", "a-2.jpg", "b.jpg"]) == ["a-1.png", "a-2.png", "a-2-3.png", "b.png"]


@pytest.mark.parametrize("thresh", ["nan", "inf", "-inf"])
def test_non_finite_threshold(buffy, image, tmp_path, capsys, thresh):
    out = tmp_path / "o.json"
    code, err = _detect([buffy, image, "--out", out, f"--thresh={thresh}"], capsys)
    assert code == 2 and f"--thresh: expected a finite number or null, got {float(thresh)}" in err
    assert not out.exists()


def test_output_paths_checked_before_the_model(image, tmp_path, capsys):
    """A folder as --out, an unwritable folder, an input as output: refused before the model
    is even read (the model named here does not exist)."""
    model = tmp_path / "never-read.mat"
    code, err = _detect([model, image, "--out", tmp_path], capsys)
    assert code == 2 and f"--out: {tmp_path} is a folder; give a file name" in err
    bad = _unwritable(tmp_path) / "o.json"
    code, err = _detect([model, image, "--out", bad], capsys)
    assert code == 2 and f"--out: cannot write to {bad.parent}" in err
    code, err = _detect([model, image, "--out", tmp_path / "o.json", "--overlay", bad], capsys)
    assert code == 2 and f"--overlay: cannot write to {bad}" in err
    mine = tmp_path / "mine.png"
    cv2.imwrite(str(mine), cv2.imread(str(image)))
    keep = mine.read_bytes()
    code, err = _detect([model, mine, "--out", tmp_path / "o.json", "--overlay", tmp_path], capsys)
    assert code == 2 and f"--overlay: {mine} is an input" in err
    code, err = _detect([model, mine, "--out", mine], capsys)
    assert code == 2 and "--out" in err and "is an input" in err
    assert mine.read_bytes() == keep and sorted(p.name for p in tmp_path.iterdir()) == ["mine.png", "ro"][: 1 + (os.geteuid() != 0)]


def test_image_size_is_bounded_from_the_header(buffy, image, tmp_path, capsys):
    from dpm4d_torch.detect import image_size

    data = bytearray(image.read_bytes())
    assert image_size(image) == (145, 167)
    png = tmp_path / "p.png"
    cv2.imwrite(str(png), np.zeros((31, 47, 3), np.uint8))
    assert image_size(png) == (47, 31)
    bmp = tmp_path / "p.bmp"  # other formats: PIL's lazy header read
    cv2.imwrite(str(bmp), np.zeros((13, 17, 3), np.uint8))
    assert image_size(bmp) == (17, 13)
    # a JPEG whose frame header claims 8000 x 8000: refused from the header, never decoded
    i = next(k for k in range(2, len(data) - 1) if data[k] == 0xFF and data[k + 1] in (0xC0, 0xC2))
    data[i + 5:i + 9] = (8000).to_bytes(2, "big") * 2
    big = tmp_path / "big.jpg"
    big.write_bytes(bytes(data))
    out = tmp_path / "o.json"
    code, err = _detect([buffy, big, "--out", out], capsys)
    assert code == 2 and f"IMAGE: {big} is 8000 x 8000 = 64000000 pixels, more than --max-pixels 2100000" in err
    assert not out.exists()
    code, err = _detect([buffy, image, "--out", out, "--max-pixels", "20000"], capsys)
    assert code == 2 and f"IMAGE: {image} is 145 x 167 = 24215 pixels, more than --max-pixels 20000" in err
    assert "--downscale" in err


def test_downscale_maps_back_to_the_image(buffy, image, tmp_path, capsys):
    """An image doubled in size and --downscale'd to the original's pixel count is detected on
    the original's exact pixels (INTER_AREA of 2 x 2 equal pixels): the same detections, at
    x = 2 (x' + 0.5) - 0.5 in the doubled image."""
    img = cv2.imread(str(image))
    big = tmp_path / "big.png"
    cv2.imwrite(str(big), cv2.resize(img, (290, 334), interpolation=cv2.INTER_NEAREST))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert _detect([buffy, image, "--out", a, "--thresh", "-1.5"], capsys)[0] == 0
    assert _detect([buffy, big, "--out", b, "--thresh", "-1.5", "--max-pixels", str(145 * 167), "--downscale"],
                   capsys)[0] == 0
    da, db = json.loads(a.read_text())["images"][0], json.loads(b.read_text())["images"][0]
    assert (db["height"], db["width"]) == (334, 290) and db["detected_at"] == {"height": 167, "width": 145}
    assert len(da["detections"]) == len(db["detections"]) >= 1
    for x, y in zip(da["detections"], db["detections"]):
        assert x["score"] == y["score"] and x["types"] == y["types"]
        assert np.allclose(2 * (np.array(x["joints"]) + 0.5) - 0.5, y["joints"])
        bx = np.array(x["boxes"])
        want = np.concatenate([2 * (bx[:, :2] - 0.5) + 0.5, 2 * (bx[:, 2:] + 0.5) - 0.5], 1)
        assert np.allclose(want, y["boxes"])


def test_truncated_images_are_refused(buffy, image, tmp_path, capsys):
    data = image.read_bytes()
    cut = tmp_path / "cut.jpg"
    cut.write_bytes(data[: len(data) // 2])
    assert cv2.imread(str(cut)) is not None  # libjpeg decodes what is there, with a warning only
    out = tmp_path / "o.json"
    code, err = _detect([buffy, cut, "--out", out], capsys)
    assert code == 2 and f"IMAGE: {cut} is a truncated JPEG (no end-of-image marker after its last scan)" in err
    ok, png = cv2.imencode(".png", cv2.imread(str(image)))
    cutp = tmp_path / "cut.png"
    cutp.write_bytes(png.tobytes()[:-20])
    code, err = _detect([buffy, cutp, "--out", out], capsys)
    assert code == 2 and f"IMAGE: {cutp} is a truncated PNG" in err
    assert not out.exists()
    # a complete file with bytes after its end marker is fine
    tail = tmp_path / "tail.jpg"
    tail.write_bytes(data + b"\x00" * 10)
    assert _detect([buffy, tail, "--out", out], capsys)[0] == 0
