"""Malformed CAD-60 files through the public reader (``CAD60Dataset``, ``parse_*``).

A small valid root (written by ``CAD60Writer``) is damaged one way at a time: bad bytes,
truncation, bad confidences and rotations, absurd or non-finite numbers, binary junk. In
strict mode each must raise a ``ValueError`` naming the file and line while the dataset is
built; with ``strict=False`` the bad line (or label file) is skipped with one warning and
every item that is left reads with finite values. Seeded random byte edits of the skeleton
file may do anything to a line, but never anything else than that.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
import torch

from dpm4d_torch.data.cad60 import CAD60Dataset, CAD60Writer, parse_activity_labels, parse_skeleton_file
from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera

W, H, FRAMES = 16, 12, 4


def _write_root(root):
    rng = np.random.default_rng(0)
    cam = PinholeCamera(14.0, 14.0, W / 2, H / 2, W, H)
    with CAD60Writer(root, rig=CameraRig(cam, cam)) as w:
        for f in range(1, FRAMES + 1):
            q, _ = np.linalg.qr(rng.normal(size=(11, 3, 3)))
            joints = np.stack([rng.uniform(-300, 300, 15), rng.uniform(-300, 300, 15), rng.uniform(2000, 3000, 15)], -1)
            w.add_frame(1, "0000000001", "still", f, rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                        rng.integers(0, 4000, (H, W), dtype=np.uint16), joints, q, np.ones(15),
                        orientation_confidence=np.ones(11))
    return root / "data1" / "0000000001.txt", root / "data1" / "activityLabel.txt"


@pytest.fixture()
def root(tmp_path):
    _write_root(tmp_path)
    return tmp_path


def _files(root):
    return root / "data1" / "0000000001.txt", root / "data1" / "activityLabel.txt"


def _lenient(root):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = CAD60Dataset(root, subjects=[1], strict=False)
    return ds, [str(c.message) for c in caught]


def _items_finite(ds):
    for i in range(len(ds)):
        it = ds[i]
        for k in ("joints_3d", "confidence", "orientations", "orientation_confidence", "depth"):
            assert torch.isfinite(it[k]).all(), (i, k)


def _set_field(line: bytes, col: int, value: bytes) -> bytes:
    f = line.split(b",")
    f[col] = value
    return b",".join(f)


# (what, edit of the skeleton file's bytes, message of the strict error, line it names)
EDITS = [
    ("latin-1 byte", lambda L: L[:2] + [L[2][:40] + b"\xe9" + L[2][40:]] + L[3:], "not UTF-8 text", 3),
    ("NUL bytes", lambda L: L[:1] + [L[1][:20] + b"\x00\x00" + L[1][22:]] + L[2:], "is not a number", 2),
    ("confidence 0.5", lambda L: [_set_field(L[0], 14, b"0.5")] + L[1:], "HEAD position confidence", 1),
    ("confidence nan", lambda L: [_set_field(L[0], 158, b"nan")] + L[1:], "not finite", 1),
    ("orientation conf 2", lambda L: L[:3] + [_set_field(L[3], 24, b"2")] + L[4:], "NECK orientation confidence", 4),
    ("scaled rotation", lambda L: L[:1] + [_set_field(_set_field(L[1], 1, b"1.7"), 5, b"-1.7")] + L[2:],
     "HEAD orientation .* not orthonormal", 2),
    ("x = 1e300", lambda L: [_set_field(L[0], 11, b"1e300")] + L[1:], "beyond", 1),
    ("z = inf", lambda L: L[:2] + [_set_field(L[2], 13, b"inf")] + L[3:], "not finite", 3),
    ("frame 1e30", lambda L: L[:1] + [b"1e30" + L[1][L[1].index(b","):]] + L[2:], "frame number", 2),
    ("cut line", lambda L: L[:2] + [L[2][: len(L[2]) // 2]] + L[3:], "expected 171 numbers", 3),
    ("binary junk", lambda L: L[:1] + [bytes(b for b in range(1, 256) if b not in (10, 13))] + L[2:], "not UTF-8", 2),
]


@pytest.mark.parametrize("what,edit,msg,line", EDITS, ids=[e[0] for e in EDITS])
def test_bad_skeleton_line(root, what, edit, msg, line):
    skel, _ = _files(root)
    lines = skel.read_bytes().split(b"\n")
    skel.write_bytes(b"\n".join(edit(lines)))
    with pytest.raises(ValueError, match=rf"0000000001\.txt: line {line}\b.*{msg}"):
        CAD60Dataset(root, subjects=[1])
    ds, warned = _lenient(root)
    assert len(ds) == FRAMES - 1 and [s[1] for s in ds.skipped] == [line]
    assert len(warned) == 1 and "skipped 1 malformed entry" in warned[0] and f"line {line}" in warned[0]
    _items_finite(ds)


@pytest.mark.parametrize("data,msg", [
    (b"0000000001,still\xff,\nEND\n", r"line 1: not UTF-8 text \(byte 0xff"),
    (b"0000000001,still,\n\x80\x81\x82\n", r"line 2: not UTF-8"),
    (b"\x00\x01\x02\x03" * 50, r"line 1"),
    (b"0000000001;still\n", r"line 1: expected"),
])
def test_bad_label_file(root, data, msg):
    _, lab = _files(root)
    lab.write_bytes(data)
    with pytest.raises(ValueError, match=rf"activityLabel\.txt: {msg}"):
        parse_activity_labels(lab)
    with pytest.raises(ValueError, match=rf"activityLabel\.txt: {msg}"):
        CAD60Dataset(root, subjects=[1])
    ds, warned = _lenient(root)
    assert len(ds) == 0 and len(warned) == 1 and "activityLabel.txt" in warned[0]


def test_truncated_skeleton_file(root):
    """Cut anywhere: the lines before the cut are read, the cut line is refused by number."""
    skel, _ = _files(root)
    data = skel.read_bytes()
    for n in [0, 1, 5, 100, len(data) // 2, len(data) - 6]:
        skel.write_bytes(data[:n])
        try:
            rows = parse_skeleton_file(skel)
        except ValueError as e:
            assert re.match(rf"{re.escape(str(skel))}: line \d+: ", str(e)), str(e)
            rows = parse_skeleton_file(skel, strict=False, skipped=(sk := []))
            assert len(sk) == 1
        assert len(rows) <= FRAMES and all(np.isfinite(v).all() for _, v in rows)


def test_random_byte_edits(root):
    """Seeded random byte changes in the skeleton file: each either leaves a readable line or
    is refused with the file and a line number; strict=False reads the rest, all finite."""
    skel, _ = _files(root)
    data = skel.read_bytes()
    rng = np.random.default_rng(1)
    pattern = re.compile(rf"{re.escape(str(skel))}: line \d+")
    for _ in range(100):
        b = bytearray(data)
        for pos in rng.integers(0, len(b), int(rng.integers(1, 4))):
            b[int(pos)] = int(rng.integers(0, 256))
        skel.write_bytes(bytes(b))
        try:
            ds = CAD60Dataset(root, subjects=[1])
            _items_finite(ds)
        except ValueError as e:
            assert pattern.match(str(e)) or "RGB_" in str(e) or "Depth_" in str(e), str(e)
        ds, warned = _lenient(root)
        assert len(ds) + len(ds.skipped) >= 1 and len(warned) <= 1
        _items_finite(ds)


def test_unreadable_files(root):
    skel, lab = _files(root)
    skel.unlink()
    skel.mkdir()  # a folder where the skeleton file should be
    with pytest.raises(ValueError, match="0000000001.txt"):
        parse_skeleton_file(skel)
    lab.unlink()
    with pytest.raises(ValueError, match="activityLabel.txt: activity label file not found"):
        CAD60Dataset(root, subjects=[1])
