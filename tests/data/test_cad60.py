import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dpm4d_torch.data.cad60 import (
    DEPTH_8BIT_MM_PER_UNIT,
    JOINT_NAMES,
    CAD60Dataset,
    CAD60Writer,
    estimate_depth_scale,
    format_skeleton_line,
    parse_activity_labels,
    parse_skeleton_line,
)
from dpm4d_torch.geometry.camera import CameraRig, PinholeCamera, cad60_perspective, save_rig
from dpm4d_torch.geometry.rigid import make_transform, rotation_about_axis

DTYPES = [torch.float32, torch.float64]
LABELS = "refdata/cad60/labels_leochli_Motion-Classification-Task"


def _random_skeleton(rng, n):
    """float32 joints in the project frame around z = 2.5 m, random rotations, 0/1 confidences."""
    j = np.stack([rng.uniform(-500, 500, (n, 15)), rng.uniform(-800, 700, (n, 15)),
                  rng.uniform(2000, 3200, (n, 15))], -1).astype(np.float32)
    q, _ = np.linalg.qr(rng.normal(size=(n, 11, 3, 3)))
    ori = q.astype(np.float32)
    conf = (rng.uniform(size=(n, 15)) > 0.2).astype(np.float32)
    oconf = (rng.uniform(size=(n, 11)) > 0.5).astype(np.float32)
    return j, ori, conf, oconf


def _write_small(root, rng, subjects=(1, 2), videos=2, frames=3, size=(32, 24), rig=None):
    w, h = size
    truth = {}
    with CAD60Writer(root, rig=rig) as wr:
        for s in subjects:
            for v in range(videos):
                vid = f"05{s}0{v}123456"
                act = ["brushing teeth", "cooking (chopping)", "random"][v % 3]
                j, ori, conf, oconf = _random_skeleton(rng, frames)
                for f in range(frames, 0, -1):  # out of order on purpose
                    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
                    depth = rng.integers(0, 65536, (h, w), dtype=np.uint16)
                    mask = rng.uniform(size=(h, w)) > 0.5
                    wr.add_frame(s, vid, act, f, rgb, depth, j[f - 1], ori[f - 1], conf[f - 1],
                                 orientation_confidence=oconf[f - 1], mask=mask)
                    truth[(s, vid, f)] = dict(rgb=rgb, depth=depth, joints=j[f - 1], ori=ori[f - 1],
                                              conf=conf[f - 1], oconf=oconf[f - 1], mask=mask, act=act)
    return truth


def _small_rig(w=32, h=24):
    cam = PinholeCamera(28.5, 28.5, w / 2, h / 2, w, h)
    return CameraRig(cam, cam)


class TestLabels:
    @pytest.mark.parametrize("name", ["activityLabel.txt", "activityLabel2.txt", "activityLabel3.txt",
                                      "activityLabel4.txt"])
    def test_real_label_files(self, shared, name):
        labels = parse_activity_labels(shared / LABELS / name)
        assert len(labels) == 17
        assert labels[-1][1] == "random" and labels[0][1] == "still"
        assert all(len(v) == 10 and v.isdigit() for v, _, _ in labels)
        acts = [a for _, a, _ in labels]
        assert acts.count("opening pill container") == 3 and acts.count("wearing contact lenses") == 2
        assert "cooking (chopping)" in acts

    def test_real_file_1_content(self, shared):
        labels = parse_activity_labels(shared / LABELS / "activityLabel.txt")
        assert labels[5] == ("0512164529", "brushing teeth", 6)

    def test_both_styles(self, tmp_path):
        p = tmp_path / "a.txt"
        p.write_text("0512172825,still,\n0512171649,talking on the phone,\nEND\n")
        a = parse_activity_labels(p)
        p.write_text("0512172825,still\n0512171649,talking on the phone")
        assert parse_activity_labels(p) == a == [("0512172825", "still", 1), ("0512171649", "talking on the phone", 2)]

    @pytest.mark.parametrize("text,line", [("0512172825,still,\n0512171649\n", 2),
                                           ("0512172825,still,\n0512/1649,x,\n", 2),
                                           ("0512172825,still,extra,\n", 1),
                                           ("0512172825,still,\n0512172825,random,\n", 2)])
    def test_bad_lines(self, tmp_path, text, line):
        p = tmp_path / "activityLabel.txt"
        p.write_text(text)
        with pytest.raises(ValueError, match=rf"activityLabel.txt: line {line}"):
            parse_activity_labels(p)


class TestSkeletonLine:
    @staticmethod
    def _read_one(root, vals):
        line = ",".join(str(int(v)) for v in vals) + ","
        assert len(line.split(",")) == 172
        (root / "data1" / "0000000001").mkdir(parents=True, exist_ok=True)
        (root / "data1" / "activityLabel.txt").write_text("0000000001,still,\nEND\n")
        (root / "data1" / "0000000001.txt").write_text(line + "\nEND\n")
        cv2.imwrite(str(root / "data1/0000000001/RGB_7.png"), np.zeros((240, 320, 3), np.uint8))
        cv2.imwrite(str(root / "data1/0000000001/Depth_7.png"), np.zeros((240, 320), np.uint16))
        return CAD60Dataset(root, subjects=[1])

    def test_columns_follow_format_md(self, tmp_path):
        # each field holds its own 0-based column index, frame = 7, except the confidence
        # flags (0 or 1 only): there, run k writes bit k of the 1-based joint number
        f = np.diag([1.0, -1.0, 1.0])
        for k in range(4):
            vals = np.arange(171, dtype=np.float64)
            vals[0] = 7
            bit = lambda j: float(((j + 1) >> k) & 1)  # noqa: E731
            for j in range(11):
                vals[14 + 14 * j] = bit(j)
                vals[10 + 14 * j] = 0.0  # unconfident: the column-index "rotations" are read as they are
            for j in range(4):
                vals[158 + 4 * j] = bit(11 + j)
            ds = self._read_one(tmp_path, vals)
            sk = ds.skeleton(0)
            for j in range(11):  # joints 1..11 (1-based in FORMAT.md)
                b = 14 * j
                assert sk["joints_3d"][j].tolist() == [11 + b, -(12 + b), 13 + b]
                assert sk["confidence"][j] == bit(j) and sk["orientation_confidence"][j] == 0
                raw = np.arange(1 + b, 10 + b, dtype=np.float64).reshape(3, 3)
                assert np.array_equal(sk["orientations"][j].numpy(), (f @ raw @ f).astype(np.float32))
            for j in range(4):
                b = 4 * j
                assert sk["joints_3d"][11 + j].tolist() == [155 + b, -(156 + b), 157 + b]
                assert sk["confidence"][11 + j] == bit(11 + j)
        # orientation confidences: confident joints carry rotations (here permutations)
        for k in range(4):
            vals = np.arange(171, dtype=np.float64)
            vals[0] = 7
            vals[[14 + 14 * j for j in range(11)] + [158 + 4 * j for j in range(4)]] = 1.0
            for j in range(11):
                vals[10 + 14 * j] = float(((j + 1) >> k) & 1)
                vals[1 + 14 * j : 10 + 14 * j] = np.eye(3)[np.roll(np.arange(3), j)].ravel()
            sk = self._read_one(tmp_path, vals).skeleton(0)
            for j in range(11):
                assert sk["orientation_confidence"][j] == ((j + 1) >> k) & 1
                want = f @ np.eye(3)[np.roll(np.arange(3), j)] @ f
                assert np.array_equal(sk["orientations"][j].numpy(), want.astype(np.float32))
        item = ds[0]
        assert item["frame"] == 7 and item["activity"] == "still" and item["video"] == "0000000001"

    def test_format_round_trip_bit_exact(self):
        rng = np.random.default_rng(0)
        j, ori, conf, oconf = _random_skeleton(rng, 1)
        line = format_skeleton_line(3, j[0], conf[0], ori[0], oconf[0])
        assert line.endswith(",") and len(line.split(",")) == 172
        vals = parse_skeleton_line(line)
        assert vals[0] == 3
        assert np.array_equal(vals[11:14].astype(np.float32), j[0, 0])

    @pytest.mark.parametrize("mutate,msg", [
        (lambda f: f[:-5], "expected 171 numbers, got 166"),
        (lambda f: f[:20] + ["abc"] + f[21:], "field 21 is not a number: 'abc'"),
        (lambda f: f[:20] + ["nan"] + f[21:], "field 21 is not finite"),
        (lambda f: ["2.5"] + f[1:], "frame number must be a positive integer"),
        (lambda f: ["1e12"] + f[1:], "frame number must be a positive integer"),
        (lambda f: f[:11] + ["1e300"] + f[12:], r"field 12 = '1e300' is beyond ±100000"),
        (lambda f: f[:160] + ["-2e5"] + f[161:], "field 161 = '-2e5' is beyond"),
        (lambda f: f[:14] + ["0.5"] + f[15:], r"HEAD position confidence \(field 15\) is '0.5', expected 0 or 1"),
        (lambda f: f[:158] + ["2"] + f[159:], "LEFT_HAND position confidence .* is '2'"),
        (lambda f: f[:24] + ["-1"] + f[25:], "NECK orientation confidence .* is '-1'"),
        (lambda f: f[:1] + ["2", "0", "0", "0", "1", "0", "0", "0", "1"] + f[10:],
         r"HEAD orientation \(fields 2-10\) has confidence 1 but is not orthonormal"),
    ])
    def test_bad_line(self, mutate, msg):
        # a valid line: identity rotations, all confidences 1, positions 0.5 mm
        f = ["1"] + (["1", "0", "0", "0", "1", "0", "0", "0", "1", "1"] + ["0.5"] * 3 + ["1"]) * 11 + (["0.5"] * 3 + ["1"]) * 4
        assert parse_skeleton_line(",".join(f) + ",")[14] == 1
        with pytest.raises(ValueError, match=rf"x.txt: line 4: {msg}"):
            parse_skeleton_line(",".join(mutate(f)) + ",", "x.txt: line 4")


class TestRoundTrip:
    def test_write_read_bit_identical(self, tmp_path):
        rng = np.random.default_rng(1)
        rig = _small_rig()
        truth = _write_small(tmp_path, rng, rig=rig)
        assert not list(tmp_path.rglob("*.tmp"))
        ds = CAD60Dataset(tmp_path, subjects=[1, 2])
        assert len(ds) == len(truth) == 12 and ds.skipped == []
        assert ds.camera == rig
        for i in range(len(ds)):
            it = ds[i]
            t = truth[(it["subject"], it["video"], it["frame"])]
            assert it["activity"] == t["act"]
            assert it["rgb"].dtype == torch.uint8 and it["rgb"].shape == (3, 24, 32)
            assert np.array_equal(it["rgb"].permute(1, 2, 0).numpy(), t["rgb"])
            assert it["depth"].dtype == torch.float32 and it["depth"].shape == (1, 24, 32)
            assert np.array_equal(it["depth"][0].numpy(), t["depth"].astype(np.float32))
            assert np.array_equal(it["mask"][0].numpy(), t["mask"])
            # bit-identical float32
            assert np.array_equal(it["joints_3d"].numpy().view(np.int32), t["joints"].view(np.int32))
            assert np.array_equal(it["orientations"].numpy().view(np.int32), t["ori"].view(np.int32))
            assert np.array_equal(it["confidence"].numpy(), t["conf"])
            assert np.array_equal(it["orientation_confidence"].numpy(), t["oconf"])
        # frames of a video come in file order, sorted by the writer
        frames = [fr.frame for fr in ds.frames if fr.subject == 1 and fr.video == ds.frames[0].video]
        assert frames == [1, 2, 3]
        text = (tmp_path / "data1" / f"{ds.frames[0].video}.txt").read_text().splitlines()
        assert text[-1] == "END" and all(len(l.split(",")) == 172 and l.endswith(",") for l in text[:-1])
        assert (tmp_path / "data1" / "activityLabel.txt").read_text().splitlines()[-1] == "END"

    def test_subject_selection_and_transform(self, tmp_path):
        _write_small(tmp_path, np.random.default_rng(2), rig=_small_rig())
        ds = CAD60Dataset(tmp_path, subjects=[2], transform=lambda it: it["frame"])
        assert len(ds) == 6 and {f.subject for f in ds.frames} == {2}
        assert ds[0] == 1 and ds[-1] == 3
        with pytest.raises(IndexError):
            ds[6]

    def test_writer_bad_input(self, tmp_path):
        wr = CAD60Writer(tmp_path)
        rgb, dep, j = np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint16), np.zeros((15, 3))
        with pytest.raises(ValueError, match="rgb"):
            wr.add_frame(1, "v", "a", 1, rgb[..., 0], dep, j)
        with pytest.raises(ValueError, match="depth"):
            wr.add_frame(1, "v", "a", 1, rgb, dep.astype(np.float32), j)
        with pytest.raises(ValueError, match="joints_3d"):
            wr.add_frame(1, "v", "a", 1, rgb, dep, j[:14])
        with pytest.raises(ValueError, match="video_id"):
            wr.add_frame(1, "../x", "a", 1, rgb, dep, j)
        with pytest.raises(ValueError, match="activity"):
            wr.add_frame(1, "v", "a,b", 1, rgb, dep, j)
        wr.add_frame(1, "v", "a", 1, rgb, dep, j)
        with pytest.raises(ValueError, match="added twice"):
            wr.add_frame(1, "v", "a", 1, rgb, dep, j)
        wr.close()
        ds = CAD60Dataset(tmp_path, subjects=[1], camera=_small_rig(4, 4))
        it = ds[0]
        assert torch.equal(it["orientations"], torch.eye(3).expand(11, 3, 3))
        assert it["orientation_confidence"].sum() == 0 and it["confidence"].sum() == 15
        assert "mask" not in it


@pytest.mark.parametrize("dtype", DTYPES)
def test_projection_visibility_bbox(tmp_path, dtype):
    rng = np.random.default_rng(3)
    _write_small(tmp_path, rng, subjects=(1,), videos=1, frames=2, size=(320, 240))
    ds = CAD60Dataset(tmp_path, subjects=[1])  # no camera.json: CAD-60 model B
    sk = ds.skeleton(0)
    j = sk["joints_3d"].to(dtype)
    # FORMAT.md model B in the file's y-up frame
    x, y, z = j[:, 0], -j[:, 1], j[:, 2]
    want = torch.stack([160 + (320 / 1.122133) * x / z, 120 - (240 / 0.84176) * y / z], -1)
    torch.testing.assert_close(sk["joints_2d"].to(dtype), want, rtol=0, atol=1e-3)
    inside = (want[:, 0] >= -0.5) & (want[:, 0] < 319.5) & (want[:, 1] >= -0.5) & (want[:, 1] < 239.5)
    assert torch.equal(sk["visible"], inside & (sk["confidence"] > 0))
    v = sk["joints_2d"][sk["visible"]]
    assert torch.equal(sk["bbox"], torch.cat([v.min(0).values, v.max(0).values]))
    assert len(JOINT_NAMES) == 15 and JOINT_NAMES[2] == "TORSO"


def test_rig_with_extrinsic(tmp_path):
    depth_cam = cad60_perspective()
    rgb_cam = PinholeCamera(520.0, 520.0, 319.5, 239.5, 640, 480)
    t = make_transform(rotation_about_axis("y", 0.03), torch.tensor([25.0, 0.0, 0.0], dtype=torch.float64))
    rig = CameraRig(rgb_cam, depth_cam, t)
    rng = np.random.default_rng(4)
    j, ori, conf, oconf = _random_skeleton(rng, 1)
    with CAD60Writer(tmp_path, rig=rig) as wr:
        wr.add_frame(3, "0000000009", "still", 1, np.zeros((480, 640, 3), np.uint8),
                     np.zeros((240, 320), np.uint16), j[0], ori[0], conf[0])
    ds = CAD60Dataset(tmp_path, subjects=[3])
    sk = ds.skeleton(0)
    p = torch.from_numpy(j[0]).double()
    want = rgb_cam.project(p @ t[:3, :3].T + t[:3, 3])
    torch.testing.assert_close(sk["joints_2d"].double(), want, rtol=0, atol=1e-3)
    torch.testing.assert_close(sk["joints_2d_depth"].double(), depth_cam.project(p), rtol=0, atol=1e-3)
    assert ds[0]["rgb"].shape == (3, 480, 640) and ds[0]["depth"].shape == (1, 240, 320)


def _plane_dataset(root, n=4, bits=8):
    """Frames whose depth PNG is a fronto-parallel wall at the torso's z, 8-bit Cornell-scaled."""
    rng = np.random.default_rng(5)
    cam = cad60_perspective()
    with CAD60Writer(root) as wr:
        for f in range(1, n + 1):
            j, ori, conf, _ = _random_skeleton(rng, 1)
            j[0, :, 0] *= 0.3
            j[0, :, 1] *= 0.2
            conf[0, 2] = 1
            wr.add_frame(1, "0512164529", "brushing teeth", f, np.zeros((240, 320, 3), np.uint8),
                         np.zeros((240, 320), np.uint16), j[0], ori[0], conf[0])
            z = float(j[0, 2, 2])
            png = np.full((240, 320), round(z * 255 / 20000), np.uint8) if bits == 8 else \
                np.full((240, 320), round(z), np.uint16)
            cv2.imwrite(str(root / "data1" / "0512164529" / f"Depth_{f}.png"), png)
    return cam


class TestDepthScale:
    def test_8bit_default_and_estimate(self, tmp_path):
        _plane_dataset(tmp_path)
        ds = CAD60Dataset(tmp_path, subjects=[1])
        assert ds.frames[0].depth_bits == 8
        raw = ds.read_depth_raw(0)
        assert raw.dtype == np.uint8
        torch.testing.assert_close(ds[0]["depth"][0], torch.from_numpy(raw.astype(np.float32)) * DEPTH_8BIT_MM_PER_UNIT)
        s = estimate_depth_scale(ds)
        assert abs(s / DEPTH_8BIT_MM_PER_UNIT - 1) < 0.01
        ds2 = CAD60Dataset(tmp_path, subjects=[1], depth_scale=s)
        assert ds2.mm_per_unit(0) == s
        torch.testing.assert_close(ds2[0]["depth"], ds[0]["depth"] * (s / DEPTH_8BIT_MM_PER_UNIT), rtol=1e-5, atol=0)

    def test_16bit_estimate_is_one(self, tmp_path):
        _plane_dataset(tmp_path, bits=16)
        ds = CAD60Dataset(tmp_path, subjects=[1])
        assert ds.mm_per_unit(0) == 1.0
        assert abs(estimate_depth_scale(ds) - 1.0) < 1e-3

    def test_bad_scale(self, tmp_path):
        _plane_dataset(tmp_path, n=1)
        with pytest.raises(ValueError, match="depth_scale"):
            CAD60Dataset(tmp_path, subjects=[1], depth_scale=-1.0)
        (tmp_path / "data1/0512164529/Depth_1.png").unlink()
        cv2.imwrite(str(tmp_path / "data1/0512164529/Depth_1.png"), np.zeros((240, 320), np.uint8))
        with pytest.raises(ValueError, match="cannot estimate depth_scale"):
            estimate_depth_scale(CAD60Dataset(tmp_path, subjects=[1]))


class TestMalformed:
    @pytest.fixture()
    def root(self, tmp_path):
        _write_small(tmp_path, np.random.default_rng(6), subjects=(1,), videos=1, frames=3, rig=_small_rig())
        return tmp_path

    @staticmethod
    def _vid(root):
        return next(p for p in (root / "data1").iterdir() if p.is_dir())

    def _edit_line(self, root, lineno, fn):
        vid = self._vid(root)
        f = root / "data1" / f"{vid.name}.txt"
        lines = f.read_text().splitlines()
        lines[lineno - 1] = fn(lines[lineno - 1])
        f.write_text("\n".join(lines) + "\n")
        return f

    def _expect(self, root, pattern, n_ok=2):
        with pytest.raises(ValueError, match=pattern):
            CAD60Dataset(root, subjects=[1])
        with pytest.warns(UserWarning, match="skipped 1 malformed entry"):
            ds = CAD60Dataset(root, subjects=[1], strict=False)
        assert len(ds) == n_ok and len(ds.skipped) == 1
        return ds

    def test_short_line(self, root):
        self._edit_line(root, 2, lambda l: ",".join(l.split(",")[:100]) + ",")
        ds = self._expect(root, r"\.txt: line 2: expected 171 numbers, got 100")
        assert ds.skipped[0][1] == 2 and ds.skipped[0][0].endswith(".txt")
        assert [f.frame for f in ds.frames] == [1, 3]

    def test_non_numeric(self, root):
        self._edit_line(root, 3, lambda l: l.replace(",", ",x1,", 1).rsplit(",", 2)[0] + ",")
        self._expect(root, r"\.txt: line 3: field 2 is not a number: 'x1'")

    def test_missing_png(self, root):
        (self._vid(root) / "Depth_2.png").unlink()
        self._expect(root, r"line 2 \(frame 2\): .*Depth_2.png: missing depth image")

    def test_frame_without_image(self, root):
        self._edit_line(root, 1, lambda l: "9" + l[l.index(","):])
        self._expect(root, r"line 1 \(frame 9\): .*RGB_9.png: missing rgb image")

    def test_wrong_size(self, root):
        cv2.imwrite(str(self._vid(root) / "RGB_1.png"), np.zeros((24, 31, 3), np.uint8))
        self._expect(root, r"RGB_1.png: rgb image is 31x24, expected 32x24")

    def test_wrong_channels_and_bits(self, root):
        cv2.imwrite(str(self._vid(root) / "RGB_3.png"), np.zeros((24, 32), np.uint8))
        self._expect(root, r"RGB_3.png: rgb image must be 3-channel 8-bit, got 1 channel")
        cv2.imwrite(str(self._vid(root) / "RGB_3.png"), np.zeros((24, 32, 3), np.uint16))
        self._expect(root, r"RGB_3.png: rgb image must be 3-channel 8-bit, got 3 channel\(s\) at 16 bits")
        cv2.imwrite(str(self._vid(root) / "RGB_3.png"), np.zeros((24, 32, 3), np.uint8))
        cv2.imwrite(str(self._vid(root) / "Depth_3.png"), np.zeros((24, 32, 3), np.uint8))
        self._expect(root, r"Depth_3.png: depth image must be 1-channel")

    def test_not_a_png(self, root):
        (self._vid(root) / "Depth_1.png").write_bytes(b"hello")
        self._expect(root, r"Depth_1.png: not a PNG")

    def test_bad_label_line(self, root):
        lab = root / "data1" / "activityLabel.txt"
        lab.write_text(lab.read_text().replace(",", ";", 1))
        with pytest.raises(ValueError, match=r"activityLabel.txt: line 1"):
            CAD60Dataset(root, subjects=[1])
        with pytest.warns(UserWarning, match="skipped 1"):
            ds = CAD60Dataset(root, subjects=[1], strict=False)
        assert len(ds) == 0 and ds.skipped[0][1] == 1

    def test_missing_subject_and_skeleton(self, root):
        with pytest.raises(ValueError, match="data4 not found"):
            CAD60Dataset(root, subjects=[4])
        (root / "data1" / f"{self._vid(root).name}.txt").unlink()
        with pytest.raises(ValueError, match=r"activityLabel.txt: line 1: skeleton file .* not found"):
            CAD60Dataset(root, subjects=[1])

    def test_duplicate_frame(self, root):
        self._edit_line(root, 2, lambda l: "1" + l[l.index(","):])
        self._expect(root, r"line 2: frame 1 already given on line 1")

    def _skeleton_file(self, root):
        return root / "data1" / f"{self._vid(root).name}.txt"

    @pytest.mark.parametrize("bad", [b"\xff", b"\xc3(", b"\x80\x80"])
    def test_non_utf8_byte_in_skeleton(self, root, bad):
        f = self._skeleton_file(root)
        lines = f.read_bytes().split(b"\n")
        lines[1] = lines[1][:30] + bad + lines[1][30:]
        f.write_bytes(b"\n".join(lines))
        ds = self._expect(root, r"\.txt: line 2: not UTF-8 text \(byte 0x[0-9a-f]{2} at column 31\)")
        assert [fr.frame for fr in ds.frames] == [1, 3] and ds.skipped[0][1] == 2

    def test_non_utf8_byte_in_labels(self, root):
        lab = root / "data1" / "activityLabel.txt"
        lab.write_bytes(lab.read_bytes().replace(b"brushing", b"brush\xe9ing"))
        with pytest.raises(ValueError, match=r"activityLabel.txt: line 1: not UTF-8 text \(byte 0xe9 at column"):
            CAD60Dataset(root, subjects=[1])
        with pytest.warns(UserWarning, match="skipped 1 malformed entry.*activityLabel.txt: line 1: not UTF-8"):
            ds = CAD60Dataset(root, subjects=[1], strict=False)
        assert len(ds) == 0 and ds.skipped[0][1] == 1

    def test_utf8_bom_and_crlf(self, root):
        f = self._skeleton_file(root)
        f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes().replace(b"\n", b"\r\n"))
        lab = root / "data1" / "activityLabel.txt"
        lab.write_bytes(b"\xef\xbb\xbf" + lab.read_bytes())
        assert len(CAD60Dataset(root, subjects=[1])) == 3

    @pytest.mark.parametrize("col,value,msg", [
        (14, "0.5", "HEAD position confidence"),
        (10, "0.7", "HEAD orientation confidence"),
        (11, "1e300", "field 12 = '1e300' is beyond"),
        (1, "3", "HEAD orientation .* not orthonormal"),
    ])
    def test_bad_values_at_index_time(self, root, col, value, msg):
        """Confidences, rotations and absurd values fail when the dataset is built (naming the
        file and line), not when an item is read; strict=False skips the line with a warning."""
        def edit(line):
            f = line.split(",")
            f[col] = value
            if col == 1:
                f[10] = "1"  # a confident orientation
            return ",".join(f)

        self._edit_line(root, 3, edit)
        ds = self._expect(root, rf"\.txt: line 3: {msg}")
        assert [fr.frame for fr in ds.frames] == [1, 2]
        assert all(torch.isfinite(ds.skeleton(i)["joints_3d"]).all() for i in range(len(ds)))

    def test_writer_refuses_what_the_reader_refuses(self, tmp_path):
        rng = np.random.default_rng(9)
        j, ori, conf, oconf = _random_skeleton(rng, 1)
        rgb, depth = np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32), np.uint16)
        with CAD60Writer(tmp_path) as w:
            with pytest.raises(ValueError, match="confidence: expected 0 or 1"):
                w.add_frame(1, "v1", "still", 1, rgb, depth, j[0], ori[0], np.full(15, 0.5))
            with pytest.raises(ValueError, match="orientation_confidence: expected 0 or 1"):
                w.add_frame(1, "v1", "still", 1, rgb, depth, j[0], ori[0], conf[0], orientation_confidence=np.full(11, 0.3))
            with pytest.raises(ValueError, match="orientations: HEAD has confidence 1 but is not orthonormal"):
                w.add_frame(1, "v1", "still", 1, rgb, depth, j[0], ori[0] * 2, conf[0], orientation_confidence=np.ones(11))
            with pytest.raises(ValueError, match="joints_3d: values beyond"):
                w.add_frame(1, "v1", "still", 1, rgb, depth, j[0] * 1e6, ori[0], conf[0])
            w.add_frame(1, "v1", "still", 1, rgb, depth, j[0], ori[0], conf[0], orientation_confidence=oconf[0])
        assert not (tmp_path / "data1" / "v1" / "RGB_2.png").exists()

    def test_bad_arguments(self, root):
        with pytest.raises(ValueError, match="root"):
            CAD60Dataset(root / "nope")
        with pytest.raises(ValueError, match="subjects"):
            CAD60Dataset(root, subjects=[0])
        with pytest.raises(ValueError, match="camera"):
            CAD60Dataset(root, subjects=[1], camera="cad60")


def test_real_labels_in_a_root(shared, tmp_path):
    """The real (edited: no END, last line without comma) label file drives the reader."""
    (tmp_path / "data1").mkdir()
    shutil.copy(shared / LABELS / "activityLabel.txt", tmp_path / "data1" / "activityLabel.txt")
    vid = "0512164529"
    vals = np.zeros(171)
    vals[0] = 1
    (tmp_path / "data1" / f"{vid}.txt").write_text(",".join(["1"] + ["0"] * 170) + ",\nEND\n")
    (tmp_path / "data1" / vid).mkdir()
    cv2.imwrite(str(tmp_path / "data1" / vid / "RGB_1.png"), np.zeros((240, 320, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "data1" / vid / "Depth_1.png"), np.zeros((240, 320), np.uint16))
    with pytest.warns(UserWarning, match="skipped 16"):
        ds = CAD60Dataset(tmp_path, subjects=[1], strict=False)
    assert len(ds) == 1 and ds[0]["activity"] == "brushing teeth"
    assert not ds[0]["visible"].any() and torch.equal(ds[0]["bbox"], torch.zeros(4))


def test_config_instantiates(tmp_path):
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    _write_small(tmp_path, np.random.default_rng(7), subjects=(1, 2), videos=1, frames=1, rig=_small_rig())
    cfg = OmegaConf.load(Path(__file__).resolve().parents[2] / "configs" / "data" / "cad60.yaml")
    assert list(cfg.train_subjects) == [1, 2, 3] and list(cfg.test_subjects) == [4]
    ds = instantiate(cfg.dataset, root=str(tmp_path), subjects=[2])
    assert isinstance(ds, CAD60Dataset) and len(ds) == 1


def test_dataloader_collates(tmp_path):
    from torch.utils.data import DataLoader

    _write_small(tmp_path, np.random.default_rng(8), subjects=(1,), videos=1, frames=3, rig=_small_rig())
    ds = CAD60Dataset(tmp_path, subjects=[1])
    batch = next(iter(DataLoader(ds, batch_size=3, shuffle=False)))
    assert batch["rgb"].shape == (3, 3, 24, 32) and batch["depth"].shape == (3, 1, 24, 32)
    assert batch["joints_2d"].shape == (3, 15, 2) and batch["visible"].dtype == torch.bool
    assert batch["frame"].tolist() == [1, 2, 3] and len(batch["activity"]) == 3
