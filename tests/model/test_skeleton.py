"""Tests of dpm4d_torch.model.skeleton and configs/skeleton/*.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dpm4d_torch.model.skeleton import (
    flip_points,
    joints_from_parts,
    load_joint_set,
    load_skeleton,
    part_points,
)

NAMES = ("parse26", "buffy18", "dpm14", "dpm10")
DTYPES = (torch.float32, torch.float64)

# ../shared/refdata/cad60/FORMAT.md, "Joints (1-based)".
CAD60 = (
    "HEAD NECK TORSO LEFT_SHOULDER LEFT_ELBOW RIGHT_SHOULDER RIGHT_ELBOW LEFT_HIP LEFT_KNEE "
    "RIGHT_HIP RIGHT_KNEE LEFT_HAND RIGHT_HAND LEFT_FOOT RIGHT_FOOT"
).split()
# The standard LSP / PARSE order.
PARSE = (
    "RIGHT_ANKLE RIGHT_KNEE RIGHT_HIP LEFT_HIP LEFT_KNEE LEFT_ANKLE RIGHT_WRIST RIGHT_ELBOW "
    "RIGHT_SHOULDER LEFT_SHOULDER LEFT_ELBOW LEFT_WRIST NECK HEAD_TOP"
).split()
# ../shared/docs/fmp-reference.md, 1-based parents, 0 = root.
PUBLISHED = {
    "parse26": [0, 1, 2, 3, 4, 5, 6, 3, 8, 9, 10, 11, 12, 13, 2, 15, 16, 17, 18, 15, 20, 21, 22, 23, 24, 25],
    "buffy18": [0, 1, 2, 3, 4, 5, 6, 3, 8, 9, 2, 11, 12, 13, 14, 11, 16, 17],
}


class TestJointSets:
    def test_cad60_order(self):
        js = load_joint_set("cad60")
        assert js.names == tuple(CAD60)
        assert js.groups[js.index("LEFT_HAND")] == "wrist"
        assert js.groups[js.index("TORSO")] is None

    def test_parse_order(self):
        js = load_joint_set("parse")
        assert js.names == tuple(PARSE)
        assert js.groups[js.index("HEAD_TOP")] == "head"

    def test_matches_cad60_reader(self):
        cad60 = pytest.importorskip("dpm4d_torch.data.cad60")
        assert tuple(n.upper() for n in cad60.JOINT_NAMES) == tuple(CAD60)

    def test_unknown(self):
        with pytest.raises(ValueError, match="joint set"):
            load_joint_set("nope")


class TestTree:
    @pytest.mark.parametrize("name", NAMES)
    def test_invariants(self, name):
        sk = load_skeleton(name)
        P = sk.num_parts
        assert int(name[-2:]) == P
        assert sk.parents[0] == -1 and all(0 <= sk.parents[k] < k for k in range(1, P))
        for k in range(P):
            assert sk.children[k] == tuple(c for c in range(P) if sk.parents[c] == k)
            if k:
                assert sk.depth[k] == sk.depth[sk.parents[k]] + 1
        assert sorted(k for lv in sk.levels for k in lv) == list(range(P))
        for d, lv in enumerate(sk.levels):
            assert all(sk.depth[k] == d for k in lv)
        # flip: an involution that swaps sides and preserves the tree
        f = sk.flip
        assert all(f[f[k]] == k for k in range(P))
        for k in range(P):
            s, t = sk.sides[k], sk.sides[f[k]]
            assert (s, t) in {("center", "center"), ("left", "right"), ("right", "left")}
            assert sk.part_names[f[k]] == sk.part_names[k].replace("left", "@").replace("right", "left").replace("@", "right")
            if k:
                assert f[sk.parents[k]] == sk.parents[f[k]]
        assert torch.equal(sk.parents_tensor(), torch.tensor(sk.parents))
        assert torch.equal(sk.flip_tensor(), torch.tensor(f))

    @pytest.mark.parametrize("name", sorted(PUBLISHED))
    def test_published_parents(self, name):
        sk = load_skeleton(name)
        assert list(sk.parents) == [p - 1 for p in PUBLISHED[name]]

    @pytest.mark.parametrize("version", ["v1.3", "v1.4"])
    @pytest.mark.parametrize("name,model", [("parse26", "PARSE"), ("buffy18", "BUFFY")])
    def test_parents_match_mat(self, pose_release, version, name, model):
        comps = _load_mat(pose_release / version / f"{model}_model.mat").components
        assert [int(c.parent) - 1 for c in comps] == list(load_skeleton(name).parents)

    def test_dpm10_parts(self):
        sk = load_skeleton("dpm10")
        assert set(sk.part_names) == {
            "head", "neck", "left_shoulder", "right_shoulder", "left_hand", "right_hand",
            "left_hip", "right_hip", "left_foot", "right_foot",
        }
        avail = dict(zip(CAD60, sk.joint_available["cad60"].tolist()))
        assert [j for j, a in avail.items() if not a] == [
            "TORSO", "LEFT_ELBOW", "RIGHT_ELBOW", "LEFT_KNEE", "RIGHT_KNEE"
        ]

    def test_cached_and_passthrough(self):
        sk = load_skeleton("parse26")
        assert load_skeleton("parse26") is sk and load_skeleton(sk) is sk
        assert load_skeleton(sk.source) is sk


def _load_mat(path: Path):
    import scipy.io as sio

    return sio.loadmat(str(path), mat_dtype=True, squeeze_me=True, struct_as_record=False)["model"]


def _mean_shape(path: Path) -> np.ndarray:
    """(P, 2) mean part positions in cells: anchors averaged over the valid defids, chained."""
    m = _load_mat(path)
    comps, defs = list(m.components), list(m.defs)
    pos = np.zeros((len(comps), 2))
    for k, c in enumerate(comps):
        if int(c.parent) == 0:
            continue
        ids = np.atleast_1d(c.defid).ravel()
        ids = ids[ids > 0].astype(int)
        anchor = np.mean([np.atleast_1d(defs[j - 1].anchor)[:2] for j in ids], axis=0)
        pos[k] = pos[int(c.parent) - 1] + anchor
    return pos


class TestGeometry:
    """The names and joint weights agree with the published models' mean shapes."""

    @pytest.mark.parametrize("version", ["v1.3", "v1.4"])
    @pytest.mark.parametrize("name,model", [("parse26", "PARSE"), ("buffy18", "BUFFY")])
    def test_mean_shape(self, pose_release, tmp_path, version, name, model):
        pos = _mean_shape(pose_release / version / f"{model}_model.mat")
        sk = load_skeleton(name)
        W = sk.from_joints["parse"].numpy()
        T = sk.to_joints["parse"].numpy()
        avail = sk.joint_available["parse"].numpy()
        joints = T @ pos  # the parts that stand for joints, as joints
        usable = (W[:, ~avail] == 0).all(axis=1)
        residual = np.linalg.norm(W @ joints - pos, axis=1)[usable]
        assert usable.all()
        # every in-between part (midpoints, torso thirds) sits where its weights put it
        assert residual.max() < 0.5, residual
        # negative control: swap the two torso thirds -> far off
        k1, k2 = sk.index("right_torso_upper"), sk.index("right_torso_lower")
        W2 = W.copy()
        W2[[k1, k2]] = W2[[k2, k1]]
        assert np.linalg.norm(W2 @ joints - pos, axis=1).max() > 1.5
        # head on top; the "right" chain is image-left of its "left" twin
        assert pos[:, 1].argmin() == sk.index("head")
        for k in range(sk.num_parts):
            if sk.sides[k] == "right" and sk.part_names[k] in ("right_shoulder", "right_hip"):
                assert pos[k, 0] < pos[sk.flip[k], 0]
        # the figure used to check the assignment by eye
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(3, 5))
        for k, p in enumerate(sk.parents):
            if p >= 0:
                ax.plot(pos[[p, k], 0], pos[[p, k], 1], "b-")
            ax.text(pos[k, 0], pos[k, 1], sk.part_names[k], fontsize=5)
        ax.invert_yaxis()
        out = tmp_path / f"{name}_{version}.png"
        fig.savefig(out, dpi=60)
        plt.close(fig)
        assert out.stat().st_size > 0


@pytest.mark.parametrize("dtype", DTYPES)
class TestPartPoints:
    def test_hand_computed(self, dtype):
        sk = load_skeleton("parse26")
        js = load_joint_set("cad60")
        j = torch.zeros(1, 15, 2, dtype=dtype)
        j[0, js.index("RIGHT_SHOULDER")] = torch.tensor([10.0, 30.0])
        j[0, js.index("RIGHT_HIP")] = torch.tensor([16.0, 60.0])
        j[0, js.index("RIGHT_ELBOW")] = torch.tensor([4.0, 50.0])
        p = part_points(sk, j, "cad60")
        assert p.shape == (1, 26, 2) and p.dtype == dtype
        # upper arm mid = (10 + 4)/2, (30 + 50)/2; torso thirds: 2/3 s + 1/3 h, 1/3 s + 2/3 h
        torch.testing.assert_close(p[0, sk.index("right_upper_arm")], torch.tensor([7.0, 40.0], dtype=dtype))
        torch.testing.assert_close(p[0, sk.index("right_torso_upper")], torch.tensor([12.0, 40.0], dtype=dtype))
        torch.testing.assert_close(p[0, sk.index("right_torso_lower")], torch.tensor([14.0, 50.0], dtype=dtype))
        assert torch.equal(p, sk.part_points(j, "cad60"))

    @pytest.mark.parametrize("name", NAMES)
    @pytest.mark.parametrize("dataset", ["cad60", "parse"])
    def test_round_trip(self, dtype, name, dataset):
        sk = load_skeleton(name)
        J = load_joint_set(dataset).num_joints
        g = torch.Generator().manual_seed(0)
        j = torch.rand(4, J, 3, generator=g, dtype=torch.float64).to(dtype) * 100
        back = joints_from_parts(sk, part_points(sk, j, dataset), dataset)
        avail = sk.joint_available[dataset]
        assert back.shape == (4, J, 3) and back.dtype == dtype
        torch.testing.assert_close(back[:, avail], j[:, avail], rtol=0, atol=0)
        assert torch.isnan(back[:, ~avail]).all()

    @pytest.mark.parametrize("name", NAMES)
    @pytest.mark.parametrize("dataset", ["cad60", "parse"])
    def test_mappings_commute_with_flip(self, dtype, name, dataset):
        """Swapping the dataset's LEFT_/RIGHT_ joints swaps the left/right parts (and back):
        catches a part mapped to the wrong side's joint."""
        sk = load_skeleton(name)
        names = load_joint_set(dataset).names

        def twin(n):
            return n.replace("LEFT_", "@").replace("RIGHT_", "LEFT_").replace("@", "RIGHT_")

        jflip = [names.index(twin(n)) for n in names]
        g = torch.Generator().manual_seed(2)
        j = torch.rand(3, len(names), 2, generator=g, dtype=torch.float64).to(dtype)
        p = part_points(sk, j, dataset)
        torch.testing.assert_close(part_points(sk, j[:, jflip], dataset), p[:, list(sk.flip)], rtol=0, atol=0)
        back = joints_from_parts(sk, p[:, list(sk.flip)], dataset)
        torch.testing.assert_close(back, joints_from_parts(sk, p, dataset)[:, jflip], rtol=0, atol=0, equal_nan=True)

    @pytest.mark.parametrize("name", NAMES)
    @pytest.mark.parametrize("dataset", ["cad60", "parse"])
    def test_named_parts_map_to_their_joint(self, dtype, name, dataset):
        sk = load_skeleton(name)
        js = load_joint_set(dataset)
        synonyms = {
            "cad60": {"wrist": "HAND", "ankle": "FOOT", "hand": "HAND", "foot": "FOOT"},
            "parse": {"wrist": "WRIST", "ankle": "ANKLE", "hand": "WRIST", "foot": "ANKLE", "head": "HEAD_TOP"},
        }[dataset]
        checked = 0
        for k, part in enumerate(sk.part_names):
            side, _, what = part.rpartition("_") if part.startswith(("left_", "right_")) else ("", "", part)
            joint = synonyms.get(what, what.upper())
            full = f"{side.upper()}_{joint}" if side else joint
            if full not in js.names:
                continue  # in-between parts (upper_arm, torso_upper, ...)
            w = sk.from_joints[dataset][k]
            assert w[js.index(full)] == 1.0 and w.sum() == 1.0, (part, full)
            assert sk.to_joints[dataset][js.index(full), k] == 1.0, (part, full)
            checked += 1
        assert checked >= 10

    def test_missing_joint_only_spoils_its_parts(self, dtype):
        sk = load_skeleton("parse26")
        js = load_joint_set("cad60")
        j = torch.ones(2, 15, 2, dtype=dtype)
        j[0, js.index("LEFT_ELBOW"), 1] = float("nan")
        p = part_points(sk, j, "cad60")
        bad = torch.isnan(p[0]).any(-1).nonzero().ravel().tolist()
        assert [sk.part_names[k] for k in bad] == ["left_upper_arm", "left_elbow", "left_forearm"]
        assert not torch.isnan(p[1]).any()
        assert torch.equal(p[0, 0], torch.ones(2, dtype=dtype))

    def test_flip(self, dtype):
        sk = load_skeleton("dpm10")
        g = torch.Generator().manual_seed(1)
        pts = (torch.rand(3, 10, 2, generator=g, dtype=torch.float64) * 300).round().to(dtype)  # exact in both dtypes
        f = flip_points(sk, pts, 320)
        assert torch.equal(flip_points(sk, f, 320), pts)
        a, b = sk.index("left_hand"), sk.index("right_hand")
        assert torch.equal(f[:, a, 0], 319 - pts[:, b, 0]) and torch.equal(f[:, a, 1], pts[:, b, 1])
        assert torch.equal(sk.flip_points(pts, 320), f)

    def test_bad_input(self, dtype):
        sk = load_skeleton("parse26")
        with pytest.raises(ValueError, match="joints"):
            part_points(sk, torch.zeros(1, 14, 2, dtype=dtype), "cad60")
        with pytest.raises(ValueError, match="source"):
            part_points(sk, torch.zeros(1, 15, 2, dtype=dtype), "lsp")
        with pytest.raises(ValueError, match="parts"):
            joints_from_parts(sk, torch.zeros(1, 25, 2, dtype=dtype), "cad60")


_GOOD = """
name: tiny
parts:
  - {name: head, parent: null, side: center}
  - {name: left_hand, parent: head, side: left}
  - {name: right_hand, parent: head, side: right}
flip_pairs:
  - [left_hand, right_hand]
from_joints:
  cad60:
    head: {HEAD: 1}
    left_hand: {LEFT_HAND: 1/2, LEFT_ELBOW: 0.5}
    right_hand: {RIGHT_HAND: 1}
to_joints:
  cad60:
    HEAD: {head: 1}
    NECK: null
    TORSO: null
    LEFT_SHOULDER: null
    LEFT_ELBOW: null
    RIGHT_SHOULDER: null
    RIGHT_ELBOW: null
    LEFT_HIP: null
    LEFT_KNEE: null
    RIGHT_HIP: null
    RIGHT_KNEE: null
    LEFT_HAND: {left_hand: 1}
    RIGHT_HAND: {right_hand: 1}
    LEFT_FOOT: null
    RIGHT_FOOT: null
"""

_BAD = [
    # (replace this, with this, the error must mention)
    ("{name: left_hand, parent: head,", "{name: left_hand, parent: right_hand,", "parts[1].parent"),
    ("{name: right_hand, parent: head,", "{name: right_hand, parent: null,", "parts[2].parent"),
    ("{name: right_hand, parent: head,", "{name: right_hand, parent: foot,", "unknown part 'foot'"),
    ("{name: head, parent: null,", "{name: head, parent: head,", "parts[0].parent"),
    ("LEFT_HAND: 1/2, LEFT_ELBOW: 0.5", "LEFT_HAND: 1/2, LEFT_ELBOW: 0.4", "from_joints.cad60.left_hand: weights sum"),
    ("right_hand: {RIGHT_HAND: 1}", "right_hand: {RIGHT_PAW: 1}", "unknown joint 'RIGHT_PAW'"),
    ("    right_hand: {RIGHT_HAND: 1}\n", "", "no entry for part 'right_hand'"),
    ("LEFT_HAND: {left_hand: 1}", "LEFT_HAND: {left_hand: 0.9}", "to_joints.cad60.LEFT_HAND: weights sum"),
    ("LEFT_HAND: {left_hand: 1}", "LEFT_HAND: {left_hnd: 1}", "unknown part 'left_hnd'"),
    ("  - [left_hand, right_hand]\n", "", "has no twin"),
    ("side: left}", "side: middle}", "parts[1].side"),
    ("LEFT_HAND: 1/2,", "LEFT_HAND: half,", "from_joints.cad60.left_hand.LEFT_HAND"),
]


class TestYamlValidation:
    def test_good(self, tmp_path):
        f = tmp_path / "tiny.yaml"
        f.write_text(_GOOD)
        sk = load_skeleton(f)
        assert sk.parents == (-1, 0, 0) and sk.flip == (0, 2, 1) and sk.levels == ((0,), (1, 2))
        assert sk.from_joints["cad60"][1].sum().item() == 1.0

    @pytest.mark.parametrize("old,new,msg", _BAD)
    def test_bad(self, tmp_path, old, new, msg):
        assert old in _GOOD
        f = tmp_path / "bad.yaml"
        f.write_text(_GOOD.replace(old, new))
        with pytest.raises(ValueError) as e:
            load_skeleton(f)
        assert str(f) in str(e.value) and msg in str(e.value), str(e.value)

    def test_not_yaml(self, tmp_path):
        f = tmp_path / "broken.yaml"
        f.write_text("parts: [\n")
        with pytest.raises(ValueError, match="broken.yaml"):
            load_skeleton(f)

    def test_unknown_name(self):
        with pytest.raises(ValueError, match="known"):
            load_skeleton("parse27")


def test_part_points_gradcheck():
    """part_points / joints_from_parts are linear maps: gradients flow (float64)."""
    sk = load_skeleton("parse26")
    j = torch.rand(1, 15, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: part_points(sk, x, "cad60"), (j,))
    p = torch.rand(1, 26, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: joints_from_parts(sk, x, "parse"), (p,))
