"""Published pose-release models: load all four, round trip to .mat exactly, reject bad files."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio
import torch

from dpm4d_torch.compat.pose_release import load_model, save_model

TABLE = {  # version, name: parts, sbin, interval, filters, defs, biases, thresh
    ("v1.4", "PARSE"): (26, 4, 5, 156, 487, 488, -0.7592),
    ("v1.3", "PARSE"): (26, 4, 10, 156, 150, 901, -0.7045),
    ("v1.4", "BUFFY"): (18, 8, 5, 108, 319, 320, -0.6492),
    ("v1.3", "BUFFY"): (18, 8, 10, 108, 102, 613, -0.6973),
}
PARSE_TREE = [0, 1, 2, 3, 4, 5, 6, 3, 8, 9, 10, 11, 12, 13, 2, 15, 16, 17, 18, 15, 20, 21, 22, 23, 24, 25]


def _read(path):
    return sio.loadmat(str(path), mat_dtype=True, squeeze_me=True, struct_as_record=False)


def _fields_equal(a, b, where="model"):
    """Recursively compare two loaded MATLAB values (structs, struct arrays, arrays)."""
    if hasattr(a, "_fieldnames"):
        assert hasattr(b, "_fieldnames"), where
        assert list(a._fieldnames) == list(b._fieldnames), where
        for f in a._fieldnames:
            _fields_equal(getattr(a, f), getattr(b, f), f"{where}.{f}")
        return
    if isinstance(a, np.ndarray) and a.dtype == object:
        assert isinstance(b, np.ndarray) and b.shape == a.shape, where
        for i, (x, y) in enumerate(zip(a.ravel(), b.ravel())):
            _fields_equal(x, y, f"{where}({i + 1})")
        return
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    assert x.shape == y.shape, f"{where}: {x.shape} vs {y.shape}"
    assert np.array_equal(x, y), where


@pytest.mark.parametrize("key", list(TABLE))
class TestPublishedModels:
    def test_load(self, pose_release, key):
        m = load_model(pose_release / key[0] / f"{key[1]}_model.mat")
        p, sbin, interval, nf, nd, nb, thresh = TABLE[key]
        assert m.num_parts == p and m.num_types == 6 and m.filter_size == 5
        assert m.sbin == sbin and m.interval == interval and abs(m.thresh - thresh) < 1e-4
        assert m.filters.shape == (nf, 32, 5, 5) and m.springs.shape == (nd, 4) and m.biases.shape == (nb,)
        assert m.spring_layout == ("pair" if key[0] == "v1.4" else "child_type")
        if key[1] == "PARSE":
            assert (m.parents + 1).tolist()[1:] == PARSE_TREE[1:] and int(m.parents[0]) == -1
        assert bool((m.springs[:, 0] >= 0.01 - 1e-12).all()) and bool((m.springs[:, 2] >= 0.01 - 1e-12).all())
        raw = _read(pose_release / key[0] / f"{key[1]}_model.mat")["model"]
        # filters(i).w is H x W x C; ours (C, H, W)
        assert np.array_equal(m.filters[7].detach().permute(1, 2, 0).numpy(), raw.filters[7].w)
        c = raw.components[1]
        if key[0] == "v1.4":
            ref = np.asarray(c.defid, dtype=np.int64) - 1
            assert np.array_equal(m.def_index[1].numpy(), ref)  # (parent type, child type)
            assert int((m.def_index[1:] < 0).sum()) == int(sum((np.asarray(q.defid) == 0).sum() for q in raw.components[1:]))
        else:
            assert np.array_equal(m.def_index[1, 3].numpy(), np.asarray(c.defid, dtype=np.int64) - 1)
            assert np.array_equal(m.bias_index[1].numpy(), np.asarray(c.biasid, dtype=np.int64) - 1)

    def test_round_trip_exact(self, pose_release, key, tmp_path):
        src = pose_release / key[0] / f"{key[1]}_model.mat"
        m = load_model(src)
        out = tmp_path / "m.mat"
        save_model(m, out)
        a, b = _read(src), _read(out)
        _fields_equal(a["model"], b["model"])
        assert np.array_equal(np.asarray(a["traintime"]), np.asarray(b["traintime"]))
        m2 = load_model(out)
        for (ka, va), (kb, vb) in zip(m.state_dict().items(), m2.state_dict().items()):
            assert ka == kb and torch.equal(va, vb)
        assert not list(tmp_path.glob("*.tmp"))  # atomic write left nothing behind


def _write_model(tmp_path, mutate):
    """Copy of v1.4 BUFFY with one field changed by ``mutate(model_struct_raw)``."""
    import dpm4d_torch.paths as paths

    src = paths.pose_release_dir() / "v1.4" / "BUFFY_model.mat"
    raw = sio.loadmat(str(src), mat_dtype=True)
    mutate(raw["model"][0, 0])
    out = tmp_path / "bad.mat"
    sio.savemat(str(out), {"model": raw["model"]})
    return out


class TestBadFiles:
    def test_missing_and_wrong_kind(self, tmp_path, pose_release):
        with pytest.raises(ValueError, match="no such file"):
            load_model(tmp_path / "nope.mat")
        junk = tmp_path / "junk.mat"
        junk.write_bytes(b"not a mat file at all" * 10)
        with pytest.raises(ValueError, match="junk.mat"):
            load_model(junk)
        other = tmp_path / "other.mat"
        sio.savemat(str(other), {"x": np.zeros(3)})
        with pytest.raises(ValueError, match="no 'model' variable"):
            load_model(other)

    def test_missing_field(self, tmp_path, pose_release):
        src = pose_release / "v1.4" / "BUFFY_model.mat"
        raw = sio.loadmat(str(src), mat_dtype=True)
        m = raw["model"][0, 0]
        names = [n for n in m.dtype.names if n != "sbin"]
        rec = np.zeros((1, 1), dtype=[(n, object) for n in names])
        for n in names:
            rec[0, 0][n] = m[n]
        out = tmp_path / "nosbin.mat"
        sio.savemat(str(out), {"model": rec})
        with pytest.raises(ValueError, match=r"nosbin\.mat: field 'sbin'"):
            load_model(out)

    def test_filterid_out_of_range(self, tmp_path, pose_release):
        def mut(m):
            m["components"][0, 0][0, 3]["filterid"][0, 2] = 999

        with pytest.raises(ValueError, match=r"bad\.mat: field 'components\{1\}\(4\)\.filterid'"):
            load_model(_write_model(tmp_path, mut))

    def test_parent_not_a_tree(self, tmp_path, pose_release):
        def mut(m):
            m["components"][0, 0][0, 2]["parent"][0, 0] = 5  # part 3's parent comes after it

        with pytest.raises(ValueError, match=r"bad\.mat: field 'components\{1\}\.parent'"):
            load_model(_write_model(tmp_path, mut))

    def test_defid_out_of_range(self, tmp_path, pose_release):
        def mut(m):
            m["components"][0, 0][0, 1]["defid"][1, 1] = 5000

        with pytest.raises(ValueError, match=r"defid"):
            load_model(_write_model(tmp_path, mut))


@pytest.mark.parametrize("field,value,msg", [
    ("sbin", 0.0, r"expected an integer in 1\.\.256, got 0"),
    ("sbin", 4.5, "expected an integer, got 4.5"),
    ("sbin", "x", "expected real numbers"),
    ("sbin", np.nan, "expected a finite number"),
    ("sbin", np.array([[4.0, 4.0]]), "expected a scalar, got 2 values"),
    ("interval", 0.0, r"expected an integer in 1\.\.100, got 0"),
    ("interval", -5.0, r"expected an integer in 1\.\.100, got -5"),
    ("len", -1.0, "expected an integer >= 0"),
    ("thresh", np.inf, "expected a finite number"),
    ("thresh", "low", "expected real numbers"),
    ("lb", np.nan, "expected a finite number"),
    ("ub", np.array([[1.0, 2.0]]), "expected a scalar, got 2 values"),
    ("maxsize", "55", "expected real numbers"),
])
def test_bad_scalar_field(tmp_path, pose_release, field, value, msg):
    """Every scalar field is checked at load, the error naming the file and the field."""

    def mut(m):
        m[field] = np.asarray(value) if isinstance(value, str) else np.atleast_2d(value)

    with pytest.raises(ValueError, match=rf"bad\.mat: field '{field}': {msg}"):
        load_model(_write_model(tmp_path, mut))


@pytest.mark.parametrize("where,mutate", [
    (r"filters\(3\)\.i", lambda m: m["filters"][0, 2].__setitem__("i", np.array([[0.0]]))),
    (r"bias\(2\)\.i", lambda m: m["bias"][0, 1].__setitem__("i", np.array([[1.5]]))),
    (r"defs\(1\)\.i", lambda m: m["defs"][0, 0].__setitem__("i", np.array(["a"]))),
    (r"filters\(2\)\.w", lambda m: m["filters"][0, 1].__setitem__("w", np.array(["abc"]))),
    (r"defs\(4\)\.anchor", lambda m: m["defs"][0, 3].__setitem__("anchor", np.array([[np.nan, 1.0, 0.0]]))),
    (r"components\{1\}\(5\)\.parent", lambda m: m["components"][0, 0][0, 4].__setitem__("parent", np.array([[3.5]]))),
    ("parent", lambda m: m.__setitem__("parent", np.array(["x"]))),
])
def test_bad_nested_field(tmp_path, pose_release, where, mutate):
    with pytest.raises(ValueError, match=rf"bad\.mat: field '{where}'"):
        load_model(_write_model(tmp_path, mutate))


def test_complex_numbers(tmp_path, pose_release):
    def mut(m):
        m["ub"] = np.array([[1 + 2j]])

    with pytest.raises(ValueError, match=r"bad\.mat: holds complex numbers"):
        load_model(_write_model(tmp_path, mut))


def test_loaded_scalars_unchanged(pose_release):
    """The checks leave the published values as they were (exact doubles)."""
    raw = _read(pose_release / "v1.3" / "PARSE_model.mat")["model"]
    m = load_model(pose_release / "v1.3" / "PARSE_model.mat")
    assert (m.sbin, m.interval, m.thresh) == (int(raw.sbin), int(raw.interval), float(raw.thresh))
    assert m.meta["len"] == float(raw.len) and m.meta["extra"] == {"obj": float(raw.obj)}
