import json
import os

import numpy as np
import pytest

from dpm4d_torch.io import atomic_path, atomic_replace_dir, atomic_write_json, atomic_write_png, load_yaml


def test_atomic_path_replaces_only_on_success(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("killed mid-write")
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["out.bin"]  # no temp file left behind
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"new")
    assert target.read_bytes() == b"new"


def test_json_png_round_trip(tmp_path):
    atomic_write_json(tmp_path / "a" / "x.json", {"b": [1, 2.5]})
    assert json.loads((tmp_path / "a" / "x.json").read_text()) == {"b": [1, 2.5]}
    import cv2

    img = (np.arange(12 * 7, dtype=np.uint16).reshape(12, 7) * 700).astype(np.uint16)
    atomic_write_png(tmp_path / "d.png", img)
    back = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint16 and np.array_equal(back, img)


def test_replace_dir_and_yaml_errors(tmp_path):
    target, staged = tmp_path / "t", tmp_path / "s"
    target.mkdir(); (target / "old").write_text("1")
    staged.mkdir(); (staged / "new").write_text("2")
    atomic_replace_dir(staged, target)
    assert sorted(os.listdir(target)) == ["new"] and not staged.exists()
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ValueError, match="bad.yaml.*not valid YAML"):
        load_yaml(bad)
