"""Tests of dpm4d_torch.data.negatives: NegativeFrames and NegativePhotos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.data.negatives import NegativeFrames, NegativePhotos
from dpm4d_torch.data import synthetic as sy


def _write(folder, n, rgb, depth):
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"RGB_{n}.png"), rgb[:, :, ::-1])
    cv2.imwrite(str(folder / f"Depth_{n}.png"), depth)


@pytest.fixture
def folder(tmp_path):
    g = np.random.default_rng(0)
    frames = {}
    for n in (2, 1, 10):
        rgb = g.integers(0, 256, (6, 8, 3), dtype=np.uint8)
        depth = g.integers(0, 5000, (6, 8), dtype=np.uint16)
        _write(tmp_path / "negatives", n, rgb, depth)
        frames[n] = (rgb, depth)
    return tmp_path, frames


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_round_trip(folder, dtype):
    root, frames = folder
    neg = NegativeFrames(root)
    assert len(neg) == 3
    assert [neg[i]["index"] for i in range(3)] == [1, 2, 10]  # numeric order, not text order
    for i in range(3):
        it = neg[i]
        rgb, depth = frames[it["index"]]
        assert it["rgb"].dtype == torch.uint8 and it["rgb"].shape == (3, 6, 8)
        assert torch.equal(it["rgb"], torch.from_numpy(rgb).permute(2, 0, 1))
        assert it["depth"].dtype == torch.float32 and it["depth"].shape == (1, 6, 8)
        torch.testing.assert_close(it["depth"].to(dtype), torch.from_numpy(depth.astype(np.float64)).to(dtype)[None])
    # the folder itself works too, and transform applies
    neg2 = NegativeFrames(root / "negatives", transform=lambda d: d["index"])
    assert [neg2[i] for i in range(3)] == [1, 2, 10]
    assert neg[-1]["index"] == 10
    with pytest.raises(IndexError):
        neg[3]


def test_errors(tmp_path, folder):
    root, _ = folder
    with pytest.raises(ValueError, match="negatives"):
        NegativeFrames(tmp_path / "nowhere")
    cv2.imwrite(str(root / "negatives" / "RGB_7.png"), np.zeros((6, 8, 3), np.uint8))
    with pytest.raises(ValueError, match="RGB_7.png"):
        NegativeFrames(root)
    cv2.imwrite(str(root / "negatives" / "Depth_7.png"), np.zeros((6, 8), np.uint8))  # 8-bit: wrong
    neg = NegativeFrames(root)
    assert neg.indices == [1, 2, 7, 10]
    with pytest.raises(ValueError, match="Depth_7.png"):
        neg[2]


def test_generated_negatives_are_empty_rooms(tmp_path):
    cfg = sy.load_generator_config()
    out = sy.generate_dataset(tmp_path / "s", subjects=1, videos=1, frames=1, seed=3, empty_frames=3, config=cfg)
    neg = NegativeFrames(out)
    assert len(neg) == 3
    for i in range(3):
        it = neg[i]
        assert it["rgb"].shape == (3, 240, 320) and it["depth"].shape == (1, 240, 320)
        d = it["depth"]
        valid = d > 0
        assert float(valid.double().mean()) > 0.5  # mostly readings (room within range)
        assert float(d[valid].min()) >= 500 and float(d[valid].max()) <= 4500


def test_negative_photos_read_sorted_shrunk_and_grey_repeated(tmp_path):
    g = np.random.default_rng(1)
    big = g.integers(0, 256, (300, 600, 3), dtype=np.uint8)
    small = g.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    grey = g.integers(0, 256, (30, 20), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "b.png"), big[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "a.PNG"), small[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "c.png"), grey)
    (tmp_path / "notes.txt").write_text("not a photo")
    (tmp_path / "sub").mkdir()
    cv2.imwrite(str(tmp_path / "sub" / "d.png"), small)
    ph = NegativePhotos(tmp_path, max_side=200)
    assert [p.name for p in ph.files] == ["a.PNG", "b.png", "c.png"]  # sorted, any case, no sub-folders
    a, b, c = ph[0], ph[1], ph[2]
    assert torch.equal(a["rgb"], torch.from_numpy(small.transpose(2, 0, 1).copy()))  # small: kept as is
    assert b["rgb"].shape == (3, 100, 200) and b["rgb"].dtype == torch.uint8
    want = cv2.resize(big, (200, 100), interpolation=cv2.INTER_AREA)
    assert torch.equal(b["rgb"], torch.from_numpy(want.transpose(2, 0, 1).copy()))
    assert torch.equal(c["rgb"][0], c["rgb"][2]) and torch.equal(c["rgb"][1], torch.from_numpy(grey))
    assert torch.equal(b["depth"], torch.zeros(1, 100, 200)) and b["name"] == "b.png"
    with pytest.raises(IndexError):
        ph[3]


def test_negative_photos_refuse_bad_input_naming_it(tmp_path):
    with pytest.raises(ValueError, match="no folder"):
        NegativePhotos(tmp_path / "absent")
    with pytest.raises(ValueError, match="no .jpg"):
        NegativePhotos(tmp_path)
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    with pytest.raises(ValueError, match="max_side"):
        NegativePhotos(tmp_path, max_side=8)
    with pytest.raises(ValueError, match="broken.jpg"):
        NegativePhotos(tmp_path)[0]
