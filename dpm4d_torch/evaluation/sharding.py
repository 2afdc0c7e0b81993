"""Sharded evaluation: ``torchrun --nproc_per_node N eval.py ...`` splits the test frames over the ranks.

Under torchrun (``WORLD_SIZE > 1`` in the environment, as training detects it:
:func:`dpm4d_torch.training.distributed.init`) an evaluation joins a ``gloo`` process group
(:func:`process_group`; on several machines, torchrun's ``--nnodes`` / ``--rdzv-endpoint``
as for training), each rank runs Algorithm 1 on one contiguous block of the test frames
(:func:`shard_bounds`), and the ranks' predictions are gathered in frame order on every
rank (:meth:`Shard.gather`). Rank 0 alone computes and writes metrics.json, report.md, the
pictures and predictions.jsonl, from exactly the predictions one process would have made:

- a block boundary is a multiple of ``eval.batch_size``, so every rank runs the loader
  batches of the single process (a batch's detections do not depend on the batch, but the
  lifter smooths a video's frames jointly within one call);
- a block starts where a video starts (``(subject, video)`` keys of ``dataset.frames``, as
  :class:`~dpm4d_torch.data.cad60.CAD60Dataset` has them), so the lifter's temporal carry
  from a video's previous batch never crosses ranks; a data set without videos (photos) may
  be cut at any batch. The block of rank ``r`` ends at the allowed boundary nearest to
  ``(r + 1) N / world``; a rank may get no frames (a single long video).

Only the timings (``seconds_per_frame``: the ranks' Algorithm 1 seconds summed, per frame;
``seconds_total``: rank 0's wall clock) differ from a one-process run. An error on one rank
is raised on every rank (no rank waits forever in a collective). Experiments
(``+experiment=...``) train and compare several rows and run in one process; under torchrun
they are refused. In one process every function here is the identity.
"""

from __future__ import annotations

import contextlib
import logging
import os
import traceback
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterator, Sequence

import torch

from dpm4d_torch.training import distributed as D

__all__ = ["context", "process_group", "main_first", "main_only", "frame_keys", "shard_bounds", "Shard", "plan", "ShardError"]

logger = logging.getLogger(__name__)


class ShardError(RuntimeError):
    """Raised on every rank when a step failed on some rank (its message names the rank)."""


def context() -> D.Context:
    """This process's rank and world size: the running process group's, else rank 0 of 1."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return D.Context(dist.get_rank(), dist.get_world_size(), False)
    return D.Context()


@contextlib.contextmanager
def process_group() -> Iterator[D.Context]:
    """The evaluation's process group: joined (``gloo``: the gathered predictions are CPU
    objects) where torchrun started this process and none runs yet, left on exit; a group that
    already runs is used as it is. One process: rank 0 of 1, nothing started."""
    ctx = context()
    started = None
    if not ctx.active and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        started = D.init(backend="gloo")
        ctx = D.Context(started.rank, started.world, False)
    try:
        yield ctx
    finally:
        if started is not None:
            D.shutdown(started)


def _agree(ctx: D.Context, error: BaseException | None, what: str) -> None:
    """Every rank learns whether ``what`` failed anywhere: the failing rank re-raises its own
    error, the others raise :class:`ShardError` naming it."""
    if not ctx.active:
        if error is not None:
            raise error
        return
    msg = None if error is None else f"{type(error).__name__}: {error}"
    msgs = D.all_gather_objects(msg, ctx)
    if error is not None:
        raise error
    bad = [(r, m) for r, m in enumerate(msgs) if m is not None]
    if bad:
        r, m = bad[0]
        raise ShardError(f"{what} failed on rank {r} of {ctx.world}: {m}")


def main_first(fn: Callable[[], Any], what: str = "a step", ctx: D.Context | None = None) -> Any:
    """``fn()`` on rank 0 first, then on the other ranks (e.g. the synthetic test set is
    generated once, then read by every rank); in one process just ``fn()``."""
    ctx = context() if ctx is None else ctx
    if not ctx.active:
        return fn()
    out, error = None, None
    if ctx.main:
        try:
            out = fn()
        except Exception as e:  # noqa: BLE001  (told to every rank, then re-raised)
            error = e
    _agree(ctx, error if ctx.main else None, what)
    if not ctx.main:
        try:
            out = fn()
        except Exception as e:  # noqa: BLE001
            error = e
    _agree(ctx, None if ctx.main else error, what)
    return out


@contextlib.contextmanager
def main_only(make: Callable[[], contextlib.AbstractContextManager], what: str,
              ctx: D.Context | None = None) -> Iterator[None]:
    """The context ``make()`` entered on rank 0 only (the output folder's lock), every rank
    told whether that worked; in one process just ``make()``."""
    ctx = context() if ctx is None else ctx
    if not ctx.active:
        with make():
            yield
        return
    with contextlib.ExitStack() as stack:
        error = None
        if ctx.main:
            try:
                stack.enter_context(make())
            except Exception as e:  # noqa: BLE001  (told to every rank, then re-raised)
                error = e
        _agree(ctx, error, what)
        yield


def _base(dataset: Any) -> tuple[Any, list[int]]:
    """The dataset under any ``Subset`` wrappers and the indices into it."""
    idx = list(range(len(dataset)))
    while isinstance(dataset, torch.utils.data.Subset):
        idx = [int(dataset.indices[i]) for i in idx]
        dataset = dataset.dataset
    return dataset, idx


def frame_keys(dataset: Any) -> list[tuple[str, str]] | None:
    """``(subject, video)`` of every frame, from ``dataset.frames[i].subject / .video`` (no
    image read; through ``Subset`` wrappers), or None where the data set has no such list
    (then it has no videos: photos)."""
    base, idx = _base(dataset)
    frames = getattr(base, "frames", None)
    if frames is None or not all(hasattr(f, "video") and hasattr(f, "subject") for f in frames[:1]):
        return None
    return [(str(frames[i].subject), str(frames[i].video)) for i in idx]


def shard_bounds(n: int, batch_size: int, world: int, keys: Sequence | None = None) -> list[int]:
    """Block boundaries ``[0, b_1, ..., b_{world-1}, n]`` (non-decreasing): rank ``r`` evaluates
    frames ``b_r .. b_{r+1} - 1``.

    Args:
        n: frames.
        batch_size: the loader's batch size; every boundary is a multiple of it (or ``n``).
        world: ranks.
        keys: ``n`` video keys in frame order, or None; with keys a boundary ``b`` also has
            ``keys[b] != keys[b - 1]`` (a video starts there).

    Returns:
        ``world + 1`` boundaries; ``b_r`` (``0 < r < world``) is the allowed boundary nearest to
        ``r n / world`` (the higher of two equally near: the earlier ranks' blocks are
        not the smaller ones), never below ``b_{r-1}``.
    """
    if n < 0 or batch_size < 1 or world < 1:
        raise ValueError(f"shard_bounds: expected n >= 0, batch_size >= 1, world >= 1, got {n}, {batch_size}, {world}")
    if keys is not None and len(keys) != n:
        raise ValueError(f"keys: expected {n} video keys, got {len(keys)}")
    allowed = [b for b in range(batch_size, n, batch_size) if keys is None or keys[b] != keys[b - 1]]
    allowed = [0] + allowed + [n]
    bounds = [0]
    for r in range(1, world):
        target = r * n / world
        cands = [b for b in allowed if b >= bounds[-1]]
        bounds.append(min(cands, key=lambda b: (abs(b - target), -b)))
    bounds.append(n)
    return bounds


def _merge(parts: list[Any]) -> Any:
    """One :class:`~dpm4d_torch.evaluation.run.records.Predictions` of the ranks' parts (frame
    order; ``None`` parts are ranks without frames), as one process gathers them."""
    parts = [p for p in parts if p is not None]
    first = parts[0]

    def cat(name: str):
        vals = [getattr(p, name) for p in parts]
        return None if any(v is None for v in vals) else torch.cat(vals)

    def join(name: str):
        vals = [getattr(p, name) for p in parts]
        return None if any(v is None for v in vals) else [x for v in vals for x in v]

    return replace(first, pred_2d=cat("pred_2d"), gt_2d=cat("gt_2d"), pred_3d=cat("pred_3d"), gt_3d=cat("gt_3d"),
                   bbox=cat("bbox"), visible=cat("visible"), scores=cat("scores"), candidates=join("candidates"),
                   candidate_scores=join("candidate_scores"), candidates_3d=join("candidates_3d"),
                   seconds=sum(p.seconds for p in parts), keep=[k for p in parts for k in p.keep])


@dataclass
class Shard:
    """This rank's part of one evaluation (see :func:`plan`).

    Attributes:
        ctx: the rank and world.
        start, stop: its frames ``start .. stop - 1`` of the loader's data set.
        loader: the loader of those frames (the given loader itself in one process).
        keep: its frames kept for the pictures, numbered within the block.
        bounds: every rank's boundaries.
    """

    ctx: D.Context
    start: int
    stop: int
    loader: Any
    keep: list[int] = field(default_factory=list)
    bounds: list[int] = field(default_factory=list)

    @property
    def main(self) -> bool:
        """Whether this rank writes the outputs (rank 0)."""
        return self.ctx.main

    @property
    def frames(self) -> int:
        return self.stop - self.start

    def on_batch(self, fn: Callable | None) -> Callable | None:
        """``fn(batch, poses, offset)`` with ``offset`` counted in the whole data set."""
        if fn is None or self.start == 0:
            return fn
        return lambda batch, poses, offset: fn(batch, poses, offset + self.start)

    def gather(self, run: Callable[[Any, list[int], Callable | None], Any], on_batch: Callable | None,
               records: list) -> Any:
        """``run(loader, keep, on_batch)`` (the evaluation loop) on this rank's frames, then
        every rank's predictions merged in frame order (the kept frames renumbered in the
        whole set) and ``records`` (filled by ``on_batch``) replaced by every rank's, in order.
        In one process: ``run(self.loader, self.keep, on_batch)``."""
        if not self.ctx.active:
            return run(self.loader, self.keep, on_batch)
        pred, error = None, None
        if self.frames > 0:
            try:
                pred = run(self.loader, self.keep, self.on_batch(on_batch))
                for k in pred.keep:
                    k["frame"] += self.start
            except Exception as e:  # noqa: BLE001  (told to every rank, then re-raised)
                error = e
                logger.error("rank %d: %s", self.ctx.rank, traceback.format_exc())
        _agree(self.ctx, error, "the evaluation loop")
        parts = D.all_gather_objects((pred, list(records)), self.ctx)
        records[:] = [r for _, rec in parts for r in rec]
        return _merge([p for p, _ in parts])


def plan(loader: Any, keep: Sequence[int], pipeline: Any = None, ctx: D.Context | None = None) -> Shard:
    """This rank's :class:`Shard` of an evaluation over ``loader`` (``eval.batch_size``
    batches of its data set, in order), ``keep`` the frames kept for the pictures.

    Video keys bound the blocks where the pipeline's lifter smooths over time (it declares
    ``accepts_sequence``); else any batch boundary will do.
    """
    ctx = context() if ctx is None else ctx
    dataset = loader.dataset
    n = len(dataset)
    if not ctx.active:
        return Shard(ctx, 0, n, loader, list(keep), [0, n])
    lifter = getattr(pipeline, "lifter", None)
    temporal = lifter is not None and getattr(lifter, "accepts_sequence", False)
    bounds = shard_bounds(n, int(loader.batch_size or 1), ctx.world, frame_keys(dataset) if temporal else None)
    lo, hi = bounds[ctx.rank], bounds[ctx.rank + 1]
    sub = torch.utils.data.DataLoader(
        torch.utils.data.Subset(dataset, list(range(lo, hi))), batch_size=loader.batch_size, shuffle=False,
        num_workers=loader.num_workers, collate_fn=loader.collate_fn, persistent_workers=False)
    if ctx.main:
        logger.info("sharded over %d ranks: frames %s", ctx.world,
                    ", ".join(f"{a}-{b - 1}" if b > a else "none" for a, b in zip(bounds[:-1], bounds[1:])))
    return Shard(ctx, lo, hi, sub, [k - lo for k in keep if lo <= k < hi], bounds)
