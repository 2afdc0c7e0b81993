"""Scale-out of training: ranks, sharding, collectives and the DDP scorer.

Training runs unchanged in one process or under ``torchrun --nproc_per_node N`` (see
``docs/training.md``). With ``WORLD_SIZE > 1`` in the environment a process group is
started (``gloo`` on CPU, ``nccl`` on CUDA unless configured), positives and negative
frames are sharded round-robin across ranks (:func:`shard`), each rank relabels its
positives and mines its negatives, and the SGD steps run through
``DistributedDataParallel`` around :class:`Scorer`, which averages the gradients so
every rank keeps identical parameters. Only rank 0 writes files.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

from dpm4d_torch.features.pyramid import example_levels

__all__ = ["Context", "init", "shard", "all_gather_objects", "all_sum", "all_sum_tensor", "Scorer", "wrap", "shutdown"]


@dataclass
class Context:
    """Where this process stands: ``rank``, ``world`` size, whether it ``started`` the group."""

    rank: int = 0
    world: int = 1
    started: bool = False

    @property
    def main(self) -> bool:
        """True on rank 0 (the only writer)."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


def init(backend: str | None = None, device: torch.device | None = None) -> Context:
    """Join the process group named by the torchrun environment (``WORLD_SIZE``, ``RANK``...).

    Args:
        backend: ``"gloo"`` / ``"nccl"``; default gloo on CPU, nccl on CUDA.
        device: the training device (chooses the default backend).

    Returns:
        the :class:`Context` (rank 0 of 1 without torchrun).
    """
    if dist.is_available() and dist.is_initialized():
        return Context(dist.get_rank(), dist.get_world_size(), False)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Context()
    if backend is None:
        backend = "nccl" if device is not None and device.type == "cuda" else "gloo"
    dist.init_process_group(backend=backend)
    return Context(dist.get_rank(), dist.get_world_size(), True)


def shutdown(ctx: Context) -> None:
    """Leave the group this module started."""
    if ctx.started and dist.is_initialized():
        dist.destroy_process_group()


def shard(n: int, ctx: Context) -> list[int]:
    """This rank's share of ``range(n)``: every ``world``-th index starting at ``rank``."""
    return list(range(ctx.rank, int(n), ctx.world))


def all_gather_objects(obj, ctx: Context) -> list:
    """``[obj of rank 0, obj of rank 1, ...]`` (``[obj]`` in one process)."""
    if not ctx.active:
        return [obj]
    out = [None] * ctx.world
    dist.all_gather_object(out, obj)
    return out


def all_sum(value: float | int, ctx: Context) -> float:
    """Sum of a number over ranks."""
    if not ctx.active:
        return value
    t = torch.tensor([float(value)], dtype=torch.float64)
    dist.all_reduce(t)
    return float(t.item())


def all_sum_tensor(t: torch.Tensor, ctx: Context) -> torch.Tensor:
    """Sum of a tensor over ranks (a new tensor; ``t`` itself in one process)."""
    if not ctx.active:
        return t
    out = t.detach().clone()
    dist.all_reduce(out)
    return out


class Scorer(nn.Module):
    """The module DDP wraps: the score of equation 2 of a batch of configurations.

    ``forward(levels, image_index, level_index, positions, types)`` calls
    ``mixture.score_configuration``; ``backbone`` (a learned one, or None) is held so that
    DDP also averages its gradients, and ``forward_images`` runs it for end-to-end training.
    """

    def __init__(self, mixture: nn.Module, backbone: nn.Module | None = None):
        super().__init__()
        self.mixture = mixture
        self.backbone = backbone

    def forward(self, levels, image_index, level_index, positions, types, rgb=None, depth=None, interval=5, pad=3):
        """Scores ``(N,)``; with ``rgb (B, 3, H, W)`` (and ``depth``) the levels are first
        computed by the backbone (end-to-end training, gradients to the backbone), each only
        for the images that configurations read it in (:func:`example_levels`)."""
        if rgb is not None:
            levels, image_index = example_levels(self.backbone, rgb, depth, image_index, level_index,
                                                 interval=interval, pad=pad)
        return self.mixture.score_configuration(levels, image_index, level_index, positions, types)


def wrap(scorer: Scorer, ctx: Context, device: torch.device) -> nn.Module:
    """``DistributedDataParallel(scorer)`` when distributed, else the scorer itself."""
    if not ctx.active:
        return scorer
    from torch.nn.parallel import DistributedDataParallel

    kw = {"device_ids": [device.index or 0]} if device.type == "cuda" else {}
    return DistributedDataParallel(scorer, **kw)
