"""Sharded evaluation (dpm4d_torch.evaluation.sharding): block boundaries, the merge, and
``torchrun --nproc_per_node 2 eval.py`` giving the single process's metrics.json."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dpm4d_torch.evaluation import sharding as S
from dpm4d_torch.evaluation.run.records import Predictions
from dpm4d_torch.paths import REPO_ROOT
from dpm4d_torch.training.distributed import Context


class TestShardBounds:
    def test_even_split_at_batch_boundaries(self):
        assert S.shard_bounds(8, 2, 2) == [0, 4, 8]
        assert S.shard_bounds(9, 2, 2) == [0, 4, 9]  # 4.5: 4 is nearer than 6
        assert S.shard_bounds(12, 4, 2) == [0, 8, 12]  # 6: 4 and 8 equally near, the higher
        assert S.shard_bounds(10, 4, 2) == [0, 4, 10]  # 5: 4 (distance 1) before 8
        assert S.shard_bounds(7, 1, 3) == [0, 2, 5, 7]  # 2.33 -> 2, 4.67 -> 5

    def test_blocks_start_where_a_video_starts(self):
        keys = ["a"] * 5 + ["b"] * 3
        assert S.shard_bounds(8, 1, 2, keys) == [0, 5, 8]
        assert S.shard_bounds(8, 2, 2, keys) == [0, 8, 8]  # 5 is not a batch boundary: no cut at all
        assert S.shard_bounds(8, 1, 3, keys) == [0, 5, 5, 8]  # a rank without frames

    def test_one_rank_one_block_and_empty_sets(self):
        assert S.shard_bounds(5, 3, 1) == [0, 5] and S.shard_bounds(0, 2, 3) == [0, 0, 0, 0]

    @pytest.mark.parametrize("seed", range(20))
    def test_invariants(self, seed):
        g = torch.Generator().manual_seed(seed)
        n = int(torch.randint(0, 40, (1,), generator=g))
        bs = int(torch.randint(1, 6, (1,), generator=g))
        world = int(torch.randint(1, 6, (1,), generator=g))
        keys = torch.randint(0, 4, (n,), generator=g).sort().values.tolist() if seed % 2 else None
        b = S.shard_bounds(n, bs, world, keys)
        assert len(b) == world + 1 and b[0] == 0 and b[-1] == n
        assert all(x <= y for x, y in zip(b[:-1], b[1:]))
        for x in b[1:-1]:
            assert x in (0, n) or (x % bs == 0 and (keys is None or keys[x] != keys[x - 1])), (b, keys)

    def test_bad_arguments_are_named(self):
        with pytest.raises(ValueError, match="batch_size"):
            S.shard_bounds(4, 0, 2)
        with pytest.raises(ValueError, match="keys: expected 4 video keys, got 3"):
            S.shard_bounds(4, 1, 2, ["a", "a", "b"])


def _predictions(n: int, seed: int, offset: int = 0) -> Predictions:
    g = torch.Generator().manual_seed(seed)
    J = 15
    cands = [torch.rand(int(k), J, 2, generator=g, dtype=torch.float64) for k in torch.randint(0, 3, (n,), generator=g)]
    return Predictions(
        pred_2d=torch.rand(n, J, 2, generator=g, dtype=torch.float64), gt_2d=torch.rand(n, J, 2, generator=g, dtype=torch.float64),
        pred_3d=torch.rand(n, J, 3, generator=g, dtype=torch.float64), gt_3d=torch.rand(n, J, 3, generator=g, dtype=torch.float64),
        bbox=torch.rand(n, 4, generator=g, dtype=torch.float64), visible=torch.rand(n, J, generator=g) > 0.2,
        scores=torch.rand(n, generator=g, dtype=torch.float64), candidates=cands,
        candidate_scores=[torch.rand(c.shape[0], generator=g, dtype=torch.float64) for c in cands],
        seconds=0.5 * n, keep=[{"frame": offset}], candidates_3d=[torch.rand(c.shape[0], J, 3, generator=g) for c in cands])


def _split(p: Predictions, lo: int, hi: int) -> Predictions:
    sl = slice(lo, hi)
    return Predictions(p.pred_2d[sl], p.gt_2d[sl], p.pred_3d[sl], p.gt_3d[sl], p.bbox[sl], p.visible[sl], p.scores[sl],
                       p.candidates[sl], p.candidate_scores[sl], p.seconds * (hi - lo) / p.frames,
                       [k for k in p.keep if lo <= k["frame"] < hi], p.candidates_3d[sl])


def test_merge_of_blocks_is_the_whole_and_its_metrics_equal():
    """Blocks merged in order (a rank without frames among them) are the whole set's
    predictions, so the metrics are bit-identical."""
    from dpm4d_torch.evaluation.run.outputs import metrics_dict

    whole = _predictions(7, 0)
    whole.keep = [{"frame": 1}, {"frame": 5}]
    merged = S._merge([_split(whole, 0, 3), None, _split(whole, 3, 7)])
    for name in ("pred_2d", "gt_2d", "pred_3d", "gt_3d", "bbox", "visible", "scores"):
        assert torch.equal(getattr(merged, name), getattr(whole, name)), name
    for name in ("candidates", "candidate_scores", "candidates_3d"):
        assert len(getattr(merged, name)) == 7 and all(torch.equal(a, b) for a, b in zip(getattr(merged, name), getattr(whole, name)))
    assert merged.seconds == pytest.approx(whole.seconds) and [k["frame"] for k in merged.keep] == [1, 5]
    a, b = metrics_dict(merged), metrics_dict(whole)
    a.pop("seconds_per_frame"), b.pop("seconds_per_frame")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    part = _split(whole, 3, 7)
    part.pred_3d = None  # one block without 3-D: none for the whole, as one process gathers it
    assert S._merge([_split(whole, 0, 3), part]).pred_3d is None


def test_one_process_is_the_identity():
    class Loader:
        dataset = list(range(5))
        batch_size = 2

    ctx = Context()
    shard = S.plan(Loader(), [0, 4], ctx=ctx)
    assert (shard.start, shard.stop, shard.keep, shard.main) == (0, 5, [0, 4], True) and shard.loader.__class__ is Loader
    seen = []
    out = shard.gather(lambda ld, kp, cb: seen.append((ld, kp, cb)) or "result", print, [])
    assert out == "result" and seen == [(shard.loader, [0, 4], print)]
    assert S.main_first(lambda: 3) == 3 and S.context().world == 1
    with pytest.raises(KeyError):
        S.main_first(lambda: {}["x"])


def test_frame_keys_through_subsets(tmp_path):
    class Frame:
        def __init__(self, s, v):
            self.subject, self.video = s, v

    class Data(torch.utils.data.Dataset):
        frames = [Frame(1, "a"), Frame(1, "a"), Frame(1, "b"), Frame(2, "a")]

        def __len__(self):
            return 4

    sub = torch.utils.data.Subset(torch.utils.data.Subset(Data(), [3, 2, 1]), [0, 2])
    assert S.frame_keys(sub) == [("2", "a"), ("1", "a")]
    assert S.frame_keys(list(range(3))) is None


# -- two processes ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def two_videos(tmp_path_factory):
    """Four synthetic 80 x 60 frames, two videos of two, in CAD-60 layout (subject 4)."""
    import cv2

    from dpm4d_torch.data import synthetic as SY
    from dpm4d_torch.data.cad60 import CAD60Writer
    from dpm4d_torch.geometry.camera import CameraRig

    cfg = SY.load_generator_config()
    rig = SY.make_rig(config=cfg)
    small = CameraRig(rig.rgb.resized(80, 60), rig.depth.resized(80, 60))
    root = tmp_path_factory.mktemp("videos")
    w = CAD60Writer(root, rig=small)
    acts = list(cfg["generator"]["activities"])
    for v, seed in ((1, 0), (2, 1)):
        vid = SY.generate_video(SY.make_subject(4, seed, cfg), acts[v % len(acts)], 2, torch.Generator().manual_seed(seed),
                                rig, cfg)
        for n in range(2):
            rgb = cv2.resize(vid.rgb[n].permute(1, 2, 0).numpy(), (80, 60), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(vid.depth[n, 0].numpy(), (80, 60), interpolation=cv2.INTER_NEAREST).astype("uint16")
            w.add_frame(4, f"000000000{v}", vid.activity, n + 1, rgb, depth, vid.joints_3d[n].numpy(),
                        vid.orientations[n].numpy(), torch.ones(15).numpy())
    w.close()
    return root


def _eval_cmd(prefix, data, ckpt, out, batch):
    return [*prefix, str(REPO_ROOT / "eval.py"), "data=cad60", f"data.root={data}", "data.test_subjects=[4]",
            f"checkpoint={ckpt}", f"hydra.run.dir={out}", "hydra.output_subdir=null", "eval.num_workers=0",
            "eval.progress=false", f"eval.batch_size={batch}", "eval.qualitative_frames=2"]


def _comparable(metrics: dict) -> dict:
    m = dict(metrics)
    for k in ("seconds_per_frame", "seconds_total"):
        m.pop(k)
    m["config"] = {k: v for k, v in m["config"].items() if k != "out_dir"}
    return m


@pytest.mark.slow
def test_torchrun_two_ranks_give_the_single_process_metrics(two_videos, random_dpm10, tmp_path):
    """torchrun --nproc_per_node 2 eval.py: frames 0-1 (video 1) on rank 0, 2-3 (video 2) on
    rank 1 (batch 1: a cut inside a video would break the lifter's temporal carry); the
    metrics, the predictions file's records and the pictures as one process makes them."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    one, two = tmp_path / "one", tmp_path / "two"
    p = subprocess.run(_eval_cmd([sys.executable], two_videos, random_dpm10, one, 1), cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    p = subprocess.run(_eval_cmd(torchrun, two_videos, random_dpm10, two, 1), cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, (p.stdout[-2000:], p.stderr[-3000:])
    assert "sharded over 2 ranks: frames 0-1, 2-3" in (two / "eval.log").read_text()
    m1, m2 = (json.loads((d / "metrics.json").read_text()) for d in (one, two))
    assert m1["frames"] == m2["frames"] == 4
    assert _comparable(m1) == _comparable(m2)
    r1, r2 = ((d / "predictions.jsonl").read_text().splitlines()[1:] for d in (one, two))
    assert r1 == r2 and len(r1) == 4
    assert (two / "qualitative.png").read_bytes() == (one / "qualitative.png").read_bytes()
    assert not list(two.glob(".eval.lock*"))


@pytest.mark.slow
def test_torchrun_refuses_an_experiment_on_every_rank(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(REPO_ROOT / "eval.py"), "+experiment=demo", f"hydra.run.dir={tmp_path / 'x'}", "hydra.output_subdir=null"]
    p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode != 0 and p.stderr.count("an experiment runs in one process") == 2, p.stderr[-3000:]
