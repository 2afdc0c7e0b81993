"""Malformed input through the pose-release compat layer's public functions.

Every bad file or argument must end in a ``ValueError`` that names the file (and the field
or byte) or the argument: truncated and byte-corrupted ``.mat`` files, fields of the wrong
type, files of other formats, and bad images, thresholds, rows and model dicts. The
byte-flip fuzz runs in a child process, so that a reader crash (scipy's v5 reader can
segfault on some corrupt bytes; ``compat/pose_release/_mat5.py`` refuses them first) is a
test failure instead of the end of the whole test run.
"""

from __future__ import annotations

import io
import json
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from dpm4d_torch.compat.pose_release import detect_fast, featpyramid, features, load_model, nms, shiftdt

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def buffy(pose_release):
    f = pose_release / "v1.4" / "BUFFY_model.mat"
    if not f.is_file():
        pytest.skip(f"{f} is absent")
    return f


@pytest.fixture(scope="module")
def plain_bytes(buffy):
    """v1.4 BUFFY re-saved without compression: its element tags lie open to byte edits."""
    raw = sio.loadmat(str(buffy), mat_dtype=True)
    buf = io.BytesIO()
    sio.savemat(buf, {"model": raw["model"]}, do_compression=False)
    return buf.getvalue()


def _refused(path, *extra):
    """pytest.raises for a ValueError naming ``path`` (and the ``extra`` regexes, in order)."""
    pat = ".*".join([str(path).replace("\\", "\\\\").replace(".", r"\.")] + list(extra))
    return pytest.raises(ValueError, match=pat)


def test_plain_copy_loads(tmp_path, plain_bytes, buffy):
    f = tmp_path / "plain.mat"
    f.write_bytes(plain_bytes)
    a, b = load_model(f), load_model(buffy)
    assert all(np.array_equal(x.numpy(), y.numpy()) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


@pytest.mark.parametrize("compressed", [True, False])
def test_truncated(tmp_path, buffy, plain_bytes, compressed):
    data = buffy.read_bytes() if compressed else plain_bytes
    f = tmp_path / "cut.mat"
    for n in [0, 7, 100, 127, 129, 136, 300, 4000, len(data) // 3, len(data) - 9, len(data) - 1]:
        f.write_bytes(data[:n])
        with _refused(f):
            load_model(f)


def _flags_offset(buf: bytes) -> int:
    """Byte offset of the first real double array's flags word (after miMATRIX, miUINT32 tags)."""
    i = 128
    while True:
        i = buf.index(struct.pack("<IIII", 6, 8, 6, 0), i)  # tag (miUINT32, 8 bytes), flags: mxDOUBLE
        return i + 8


_EDITS = {  # name: the message expected
    "complex": "byte",  # the complex flag on a real array: scipy reads a part that is not there
    "mdtype": "unknown numeric element type code 8",
    "dims": "negative array dimensions",
    "class": "array class 17",
    "version": "version 0x0200.*v7.3",
    "endian": "endian",
}

_LOAD_EACH = r"""
import json, sys
from dpm4d_torch.compat.pose_release import load_model
out = {}
for f in sys.argv[1:]:
    try:
        load_model(f)
        out[f] = None
    except Exception as e:
        out[f] = [type(e).__name__, str(e)]
print(json.dumps(out))
"""


def _child(code: str, *args: str, timeout: int = 120) -> str:
    """Run ``code`` in a fresh interpreter on this checkout; its stdout (a crash fails the test)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=timeout)
    assert p.returncode == 0, f"the loader crashed (rc {p.returncode}): {p.stderr[-2000:]}"
    return p.stdout.strip().splitlines()[-1]


def _edited(plain: bytes, edit: str) -> bytes:
    b = bytearray(plain)
    fl = _flags_offset(plain)
    if edit == "complex":
        b[fl + 1] |= 0x08
    elif edit == "mdtype":  # the array's data element: after flags (8), dims (8 + 8), name (8)
        j = fl + 8
        _, nd = struct.unpack_from("<II", b, j)
        j += 8 + nd + (-nd) % 8
        first = struct.unpack_from("<I", b, j)[0]
        j += 8 if first >> 16 else 8 + (struct.unpack_from("<I", b, j + 4)[0] + 7) // 8 * 8
        struct.pack_into("<I", b, j, 8)
    elif edit == "dims":
        struct.pack_into("<i", b, fl + 16, -3)
    elif edit == "class":
        b[fl] = 17
    elif edit == "version":
        struct.pack_into("<H", b, 124, 0x0200)
    else:
        b[126:128] = b"XX"
    return bytes(b)


def test_corrupt_elements(tmp_path, plain_bytes):
    """Single-byte edits that crash scipy's reader (complex flag, type code) or make it read
    nonsense, each refused with the file and the byte (loaded in a child process)."""
    files = {}
    for edit in _EDITS:
        f = files[edit] = tmp_path / f"{edit}.mat"
        f.write_bytes(_edited(plain_bytes, edit))
    got = json.loads(_child(_LOAD_EACH, *map(str, files.values())))
    for edit, msg in _EDITS.items():
        err = got[str(files[edit])]
        assert err is not None and err[0] == "ValueError", (edit, err)
        assert re.search(re.escape(str(files[edit])) + ".*" + msg, err[1]), (edit, err)


_FUZZ = r"""
import json, sys, numpy as np
from pathlib import Path
from dpm4d_torch.compat.pose_release import load_model
src, out, seed, n = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
data = src.read_bytes()
rng = np.random.default_rng(seed)
res = {"ok": 0, "refused": 0, "bad": []}
for i in range(n):
    b = bytearray(data)
    pos = int(rng.integers(0, 6000)) if i % 3 else int(rng.integers(0, len(b)))  # mostly tags
    b[pos] = int(rng.integers(0, 256))
    out.write_bytes(bytes(b))
    try:
        load_model(out)
        res["ok"] += 1
    except ValueError as e:
        res["refused"] += 1
        if str(out) not in str(e):
            res["bad"].append([pos, str(e)])
    except Exception as e:
        res["bad"].append([pos, type(e).__name__ + ": " + str(e)])
print(json.dumps(res))
"""


@pytest.mark.parametrize("compressed", [False, True])
def test_byte_flip_fuzz(tmp_path, buffy, plain_bytes, compressed):
    """Random single-byte changes: the model loads (a changed weight) or is refused with a
    ValueError naming the file; never another exception, never a crash."""
    src = tmp_path / "src.mat"
    src.write_bytes(buffy.read_bytes() if compressed else plain_bytes)
    res = json.loads(_child(_FUZZ, str(src), str(tmp_path / "f.mat"), "1" if compressed else "0", "60"))
    assert res["bad"] == [] and res["ok"] + res["refused"] == 60
    assert res["refused"] > 0


@pytest.mark.parametrize("field", ["bias", "filters", "defs", "components", "maxsize", "interval", "sbin", "len",
                                   "parent", "thresh", "lb", "ub"])
@pytest.mark.parametrize("kind", ["text", "struct", "empty", "cell"])
def test_wrong_field_types(tmp_path, buffy, field, kind):
    """Every top-level field of v1.4 BUFFY replaced by text, a struct array, [] or a cell."""
    raw = sio.loadmat(str(buffy), mat_dtype=True)
    m = raw["model"][0, 0]
    if kind == "text":
        m[field] = np.array(["nonsense"])
    elif kind == "struct":
        m[field] = m["bias"] if field != "bias" else m["defs"]
    elif kind == "empty":
        m[field] = np.zeros((0, 0))
    else:
        c = np.empty((1, 2), dtype=object)
        c[0, 0], c[0, 1] = np.array([[1.0]]), np.array(["x"])
        m[field] = c
    f = tmp_path / "typed.mat"
    sio.savemat(str(f), {"model": raw["model"]})
    if kind == "struct" and field in ("bias", "defs"):  # a struct array in a struct array's place
        field = r"(bias|defs)"
    with _refused(f, rf"'{field}"):
        load_model(f)


def test_other_files(tmp_path):
    cases = {
        "empty.mat": b"",
        "text.mat": b"model = struct('sbin', 4)\n" * 20,
        "hdf5.mat": b"\x89HDF\r\n\x1a\n" + bytes(600),
        "zeros.mat": bytes(4096),
    }
    for name, data in cases.items():
        f = tmp_path / name
        f.write_bytes(data)
        with _refused(f, "not a MATLAB v5"):
            load_model(f)
    with pytest.raises(ValueError, match="path"):
        load_model(tmp_path)  # a folder
    other = tmp_path / "other.mat"
    sio.savemat(str(other), {"x": np.zeros(3)})
    with _refused(other, "no 'model' variable"):
        load_model(other)


@pytest.fixture(scope="module")
def model(buffy):
    return load_model(buffy)


@pytest.mark.parametrize("args,msg", [
    ((np.full((80, 60, 3), np.nan), -1.0), "im: contains"),
    ((np.array([["a", "b"]]), -1.0), "im: expected real numbers"),
    ((np.zeros((80, 60, 4)), -1.0), "im: expected an H x W x 3"),
    ((np.zeros((80, 60, 3)), float("nan")), "thresh"),
    ((np.zeros((80, 60, 3)), "low"), "thresh"),
    ((np.zeros((20, 20, 3)), -1.0), "too small"),
])
def test_detect_fast_bad_input(model, args, msg):
    with pytest.raises(ValueError, match=msg):
        detect_fast(args[0], model, args[1])


def test_detect_fast_bad_model():
    with pytest.raises(ValueError, match="model: expected a MixtureOfParts"):
        detect_fast(np.zeros((80, 60, 3)), "BUFFY_model.mat", -1.0)


@pytest.mark.parametrize("model_dict,msg", [
    ({"sbin": "x", "interval": 5, "maxsize": 5}, "field 'sbin': expected real numbers"),
    ({"sbin": 4, "interval": 0, "maxsize": 5}, "interval"),
    ({"sbin": 4.5, "interval": 5, "maxsize": 5}, "field 'sbin': expected one integer"),
    ({"sbin": 4, "interval": 5, "maxsize": []}, "field 'maxsize'"),
    ({"sbin": 4, "interval": 5}, "missing field 'maxsize'"),
])
def test_featpyramid_bad_model(model_dict, msg):
    with pytest.raises(ValueError, match=msg):
        featpyramid(np.zeros((80, 60, 3)), model_dict)


def test_featpyramid_bad_image(model):
    with pytest.raises(ValueError, match="im: contains NaN"):
        featpyramid(np.full((80, 60, 3), np.inf), model)
    with pytest.raises(ValueError, match="sbin"):
        features(np.zeros((20, 20, 3)), "4")


@pytest.mark.parametrize("rows,msg", [
    (np.full((2, 92), np.nan), "rows: contains NaN"),
    (np.array([["a"] * 92]), "rows: expected real numbers"),
    (np.zeros((2, 93)), "rows: expected 5P"),
    (np.zeros((2, 3, 92)), "rows: expected a 2-D array"),
])
def test_nms_bad_rows(rows, msg):
    with pytest.raises(ValueError, match=msg):
        nms(rows, 0.1)


def test_shiftdt_bad_input():
    with pytest.raises(ValueError, match="score: contains NaN"):
        shiftdt(np.full((3, 3), np.nan), 0.01, 0, 0.01, 0, 1, 1, 3, 3, 1)
    with pytest.raises(ValueError, match="w2"):
        shiftdt(np.zeros((3, 3)), 0.01, "a", 0.01, 0, 1, 1, 3, 3, 1)
    with pytest.raises(ValueError, match="startx"):
        shiftdt(np.zeros((3, 3)), 0.01, 0, 0.01, 0, float("inf"), 1, 3, 3, 1)
    m, ix, iy = shiftdt(np.full((3, 3), -np.inf), 0.01, 0, 0.01, 0, 1, 1, 3, 3, 1)  # forbidden cells are fine
    assert m.shape == ix.shape == iy.shape == (3, 3)
