"""The hard-negative cache of latent-SVM training, and random negative placements.

Stage 2 of the reference training (fmp-reference "Training") mines, in every round, the
hard negatives of the current model: every root location of a person-free image that
scores ≥ -1, with its backtracked configuration. The voc-dpm architecture keeps them in
a bounded cache across rounds: new hard examples are added (duplicates by key are
replaced), and after optimisation the *easy* ones (score < -1 - tol: outside the margin,
zero hinge loss, no gradient) are evicted and, if still over the bound, only the
hardest (highest scoring) are kept.

An entry is one configuration of the part tree: a ``key`` that identifies it (int64,
e.g. ``[frame, level, root x, root y]``) and a payload with one row per entry: tensors
``(N, ...)`` (e.g. ``cells (N, P, 2)``, ``types (N, P)``) or lists of N tensors (e.g.
variable-size feature crops); the cache does not interpret the payload.
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = ["HardNegativeCache", "random_placements"]


class HardNegativeCache:
    """A bounded set of negative configurations, the hardest kept.

    Args:
        capacity: the most entries kept after :meth:`shrink`.
        margin: scores ``< margin`` are easy (the negative hinge is ``max(0, 1 + s)``,
            so ``margin = -1``).

    Attributes:
        keys: ``(N, K)`` int64.
        scores: ``(N,)`` float64, the score of each entry when last scored.
        payload: ``dict[str, Tensor | list[Tensor]]``, N rows each.

    Example:
        >>> cache = HardNegativeCache(2)
        >>> cache.add(torch.tensor([[0, 1], [0, 2], [0, 3]]), torch.tensor([-0.5, 0.25, -2.0]),
        ...           {"level": torch.tensor([0, 1, 2])})
        3
        >>> cache.shrink()                     # the easy one (score -2 < margin -1) goes
        2
        >>> cache.scores.tolist(), cache.payload["level"].tolist()
        ([-0.5, 0.25], [0, 1])
    """

    def __init__(self, capacity: int, margin: float = -1.0):
        check_positive(capacity, "capacity")
        self.capacity = int(capacity)
        self.margin = float(margin)
        self.keys: torch.Tensor | None = None
        self.scores = torch.zeros(0, dtype=torch.float64)
        self.payload: dict[str, torch.Tensor] = {}

    def __len__(self) -> int:
        return 0 if self.keys is None else int(self.keys.shape[0])

    def add(self, keys: torch.Tensor, scores: torch.Tensor, payload: dict[str, torch.Tensor]) -> int:
        """Add entries; an entry whose key is already cached replaces the old one.

        Args:
            keys: ``(M, K)`` int64.
            scores: ``(M,)`` float.
            payload: tensors ``(M, ...)`` or lists of M tensors, the same names as the
                cached ones (if any).

        Returns:
            the number of new keys (not replacements).
        """
        keys = check_tensor(keys, "keys", ["M", "K"], floating=False, nonempty=False)
        m = keys.shape[0]
        scores = check_tensor(scores, "scores", [m], floating=True, nonempty=False)
        for name, t in payload.items():
            if not isinstance(t, list):
                check_tensor(t, f"payload[{name!r}]", None, nonempty=False)
            if len(t) != m:
                raise ValueError(f"payload[{name!r}]: expected {m} rows (one per key), got {len(t)}")
        if self.keys is not None and set(payload) != set(self.payload):
            raise ValueError(f"payload: expected the cached names {sorted(self.payload)}, got {sorted(payload)}")
        if m == 0:
            return 0
        # de-duplicate within the new batch: the last occurrence wins
        uniq, inverse = torch.unique(keys, dim=0, return_inverse=True)
        last = torch.full((uniq.shape[0],), -1, dtype=torch.int64)
        last.scatter_reduce_(0, inverse.cpu(), torch.arange(m), reduce="amax")
        keep_new = torch.sort(last).values
        keys, scores = keys[keep_new], scores[keep_new]
        payload = {k: _take(v, keep_new) for k, v in payload.items()}
        if self.keys is None:
            self.keys = keys.clone()
            self.scores = scores.detach().to(torch.float64).cpu().clone()
            self.payload = {k: (list(v) if isinstance(v, list) else v.detach().clone()) for k, v in payload.items()}
            return int(keys.shape[0])
        old = {tuple(r): i for i, r in enumerate(self.keys.tolist())}
        is_new = torch.tensor([tuple(r) not in old for r in keys.tolist()], dtype=torch.bool)
        replace = (~is_new).nonzero().flatten()
        if replace.numel():
            idx = torch.tensor([old[tuple(keys[i].tolist())] for i in replace.tolist()], dtype=torch.int64)
            self.scores[idx] = scores[replace].detach().to(torch.float64).cpu()
            for k in self.payload:
                if isinstance(self.payload[k], list):
                    for i, j in zip(idx.tolist(), replace.tolist()):
                        self.payload[k][i] = payload[k][j]
                else:
                    self.payload[k][idx] = payload[k][replace].detach().to(self.payload[k].dtype)
        new = is_new.nonzero().flatten()
        self.keys = torch.cat([self.keys, keys[new]])
        self.scores = torch.cat([self.scores, scores[new].detach().to(torch.float64).cpu()])
        for k in self.payload:
            if isinstance(self.payload[k], list):
                self.payload[k] = self.payload[k] + _take(payload[k], new)
            else:
                self.payload[k] = torch.cat([self.payload[k], payload[k][new].detach().to(self.payload[k].dtype)])
        return int(new.numel())

    def update_scores(self, scores: torch.Tensor) -> None:
        """Set the current scores of all entries (``(N,)``, in cache order)."""
        scores = check_tensor(scores, "scores", [len(self)], floating=True, nonempty=False)
        self.scores = scores.detach().to(torch.float64).cpu().clone()

    def shrink(self, tol: float = 1e-3, evict_easy: bool = True) -> int:
        """Evict the easy entries (score < margin - tol), then keep the ``capacity`` hardest.

        With ``evict_easy=False`` the easy entries stay while there is room (only the
        ``capacity`` bound applies, the easiest go first): after a round solved to
        convergence the support vectors sit *at* the margin, and an entry just outside it
        is a constraint the next round's model may violate again.

        Ties in score keep the earlier entry. Returns the number of entries left.
        """
        if len(self) == 0:
            return 0
        if evict_easy:
            keep = (self.scores >= self.margin - tol).nonzero().flatten()
        else:
            keep = torch.arange(len(self))
        if keep.numel() > self.capacity:
            order = torch.sort(-self.scores[keep], stable=True).indices[: self.capacity]
            keep = torch.sort(keep[order]).values
        self._select(keep)
        return len(self)

    def _select(self, idx: torch.Tensor) -> None:
        self.keys = self.keys[idx]
        self.scores = self.scores[idx]
        self.payload = {k: _take(v, idx) for k, v in self.payload.items()}

    def state_dict(self) -> dict:
        """Tensors and plain data only (for ``torch.save`` / ``weights_only=True``)."""
        return {
            "capacity": self.capacity,
            "margin": self.margin,
            "keys": self.keys,
            "scores": self.scores,
            "payload": dict(self.payload),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` gave."""
        self.capacity = int(state["capacity"])
        self.margin = float(state["margin"])
        self.keys = state["keys"]
        self.scores = state["scores"]
        self.payload = dict(state["payload"])


def _take(v, idx: torch.Tensor):
    if isinstance(v, list):
        return [v[i] for i in idx.tolist()]
    return v[idx.to(v.device)]


def random_placements(
    level_shapes: list[tuple[int, int]], num: int, filter_size: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random window positions in a pyramid: the random negatives of stage 1.

    Args:
        level_shapes: ``(h_l, w_l)`` padded cells per level.
        num: how many.
        filter_size: window side (cells).
        generator: seeded.

    Returns:
        ``(levels (num,) int64, cells (num, 2) int64 (x, y))``, uniform over all valid
        top-left positions of all levels.
    """
    counts = torch.tensor([max(h - filter_size + 1, 0) * max(w - filter_size + 1, 0) for h, w in level_shapes], dtype=torch.int64)
    if int(counts.sum()) == 0:
        raise ValueError("level_shapes: no level is as large as one window")
    flat = torch.randint(0, int(counts.sum()), (num,), generator=generator)
    starts = torch.cumsum(counts, 0) - counts
    levels = torch.searchsorted(torch.cumsum(counts, 0), flat, right=True)
    rem = flat - starts[levels]
    widths = torch.tensor([max(w - filter_size + 1, 0) for _, w in level_shapes], dtype=torch.int64)[levels]
    cells = torch.stack([rem % widths, rem // widths], dim=1)
    return levels, cells
