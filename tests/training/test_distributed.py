"""Two CPU processes (gloo) train one tiny model with DDP: both ranks end with identical parameters."""

from __future__ import annotations

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp
from omegaconf import OmegaConf

from dpm4d_torch.training import distributed as D

try:
    from .scenes import write_scenes
    from .test_run import tiny_cfg
except ImportError:  # run as a script
    from scenes import write_scenes
    from test_run import tiny_cfg


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, cfg_yaml: str, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), WORLD_SIZE=str(world), RANK=str(rank),
                      LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    from dpm4d_torch.training.run import _Trainer, _plain

    torch.use_deterministic_algorithms(True, warn_only=True)
    ctx = D.init()
    try:
        tr = _Trainer(_plain(OmegaConf.create(cfg_yaml)), ctx)
        tr.setup()
        tr.train()
        state = {k: v.detach().clone() for k, v in tr.mixture.state_dict().items()}
        torch.save({"state": state, "num_pos": int(tr.pos_points.shape[0]), "num_pos_all": tr.num_pos_all,
                    "num_neg": len(tr.negs)},
                   os.path.join(out, f"rank{rank}.pt"))
    finally:
        D.shutdown(ctx)


def test_shard_round_robin():
    a = D.shard(7, D.Context(0, 2))
    b = D.shard(7, D.Context(1, 2))
    assert a == [0, 2, 4, 6] and b == [1, 3, 5] and D.shard(3, D.Context()) == [0, 1, 2]


@pytest.mark.slow
def test_two_ranks_end_identical(tmp_path):
    root = tmp_path / "stick"
    write_scenes(root, frames_per_subject=4, subjects=1, seed=1)
    out = tmp_path / "out"
    out.mkdir()
    cfg = tiny_cfg(root, out, rounds=1)
    cfg.train.sgd.steps = 8
    cfg.train.stage1.steps = 20
    cfg.train.negatives.from_positive_frames = 4
    mp.start_processes(_worker, args=(2, _free_port(), OmegaConf.to_yaml(cfg), str(out)), nprocs=2, join=True,
                       start_method="spawn")
    r0 = torch.load(out / "rank0.pt", weights_only=True)
    r1 = torch.load(out / "rank1.pt", weights_only=True)
    # positives and negatives were sharded
    # (4 frames, flipped: 8, plus the occluded copies of the default)
    assert r0["num_pos_all"] == r1["num_pos_all"] >= 8
    assert r0["num_pos"] + r1["num_pos"] == r0["num_pos_all"] and abs(r0["num_pos"] - r1["num_pos"]) <= 1
    assert r0["num_neg"] > 0 and r1["num_neg"] > 0
    a, b = r0["state"], r1["state"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # and training moved the springs/biases away from their initial values
    assert float(a["biases"].abs().max()) > 0
