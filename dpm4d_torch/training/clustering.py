"""Part types by k-means of part offsets, and the spring initialisation that follows.

The flexible-mixtures-of-parts model gives every part ``T`` *types* (mixture
components, the ``t_i`` of the paper's equations 1-2). Training assigns them by
clustering, for each part, its offset to its tree neighbour(s) in cell units
(fmp-reference "Training": K = 6, 100 restarts, keep the lowest total distance, v1.4
drops clusters of fewer than 3 members):

- a non-root part clusters its offset to its parent, ``(p_child - p_parent) / cell``;
- the root, which has no parent, clusters the concatenated offsets of its children,
  ``[(p_c - p_root) / cell for c in children(root)]`` (the reference clusters each part
  on its offsets to its neighbours; for the root these are its children).

Dropped (tiny) clusters leave their type index unused: members are reassigned to the
nearest kept centre, ``valid[p, k]`` is False, and no positive ever carries that type, so
the v1.4 layout marks every (parent type, child type) pair that never co-occurs as
forbidden (:func:`cooccurrence`).

Spring initialisation (fmp-reference): the reference's 1-based anchor of a child of
type k under a parent of type l is ``round(mean(child - parent offset) + 1)`` (MATLAB
``round``: halves away from zero) with ``dx = (x_par - 1) + ax - x_k``. In the project's
0-based cells the spring is ``dx = x_par + ax0 - x_k``, hence
``ax0 = round_half_away(mean + 1) - 1`` (not ``round(mean)``: they differ at negative
halves) and ``w = [0.01, 0, 0.01, 0]`` on ``(dx², dx, dy², dy)``.

Everything here is computed in float64 on the input's device, whatever the input
dtype, so that float32 and float64 inputs give the same types.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dpm4d_torch._validation import check_positive, check_tensor

__all__ = [
    "KMeansResult",
    "PartTypes",
    "kmeans",
    "part_offsets",
    "cluster_part_types",
    "cooccurrence",
    "init_anchors",
    "round_half_away",
    "SPRING_INIT",
]

#: Initial spring weights on ``(dx², dx, dy², dy)`` (fmp-reference, "Spring init").
SPRING_INIT = (0.01, 0.0, 0.01, 0.0)


@dataclass
class KMeansResult:
    """k-means output.

    Attributes:
        labels: ``(N,)`` int64 cluster index of each point.
        centers: ``(K, D)`` float64 cluster centres (rows of dropped clusters are NaN).
        valid: ``(K,)`` bool, False for a dropped cluster.
        distance: total squared distance of the points to their centres (the restart
            criterion), before tiny clusters are dropped.
    """

    labels: torch.Tensor
    centers: torch.Tensor
    valid: torch.Tensor
    distance: float


@dataclass
class PartTypes:
    """Types of all parts of all positives.

    Attributes:
        types: ``(N, P)`` int64, the type of each part of each positive, in ``[0, K)``.
        centers: list of P tensors ``(K, D_p)`` float64 (cells; NaN for dropped).
        valid: ``(P, K)`` bool.
    """

    types: torch.Tensor
    centers: list[torch.Tensor]
    valid: torch.Tensor


def round_half_away(x: torch.Tensor) -> torch.Tensor:
    """MATLAB/C ``round``: to the nearest integer, halves away from zero (same dtype)."""
    return torch.sign(x) * torch.floor(torch.abs(x) + 0.5)


def _lloyd_batched(x: torch.Tensor, centers: torch.Tensor, iters: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lloyd iterations of R restarts at once: ``x (N, D)``, ``centers (R, K, D)``.

    Each restart stops changing once its assignment is stable (its iterations are the
    sequential algorithm's); an empty cluster keeps its centre. Returns labels ``(R, N)``,
    centres ``(R, K, D)`` and total squared distances ``(R,)``.
    """
    r, k, _ = centers.shape
    xb = x[None].expand(r, -1, -1)
    labels = torch.cdist(xb, centers).argmin(2)
    active = torch.ones(r, dtype=torch.bool, device=x.device)
    for _ in range(iters):
        onehot = torch.nn.functional.one_hot(labels, k).to(x.dtype)  # (R, N, K)
        counts = onehot.sum(1)  # (R, K)
        sums = onehot.transpose(1, 2) @ x  # (R, K, D)
        new = torch.where(counts[..., None] > 0, sums / counts.clamp(min=1)[..., None], centers)
        centers = torch.where(active[:, None, None], new, centers)
        new_labels = torch.cdist(xb, centers).argmin(2)
        changed = (new_labels != labels).any(1)
        labels = torch.where(active[:, None], new_labels, labels)
        active = active & changed
        if not bool(active.any()):
            break
    dist = ((x[None] - torch.gather(centers, 1, labels[..., None].expand(-1, -1, x.shape[1]))) ** 2).sum((1, 2))
    return labels, centers, dist


def kmeans(
    x: torch.Tensor,
    k: int,
    *,
    restarts: int = 100,
    iters: int = 100,
    min_size: int = 3,
    generator: torch.Generator | None = None,
) -> KMeansResult:
    """k-means with random restarts; keep the restart with the lowest total distance.

    Each restart starts from ``k`` distinct data points chosen with ``generator`` and runs
    Lloyd iterations until the assignment stops changing (at most ``iters``); all restarts
    run batched. Ties in the assignment go to the lowest centre index, ties between
    restarts to the earliest. Clusters with fewer than ``min_size``
    members are then dropped and their members moved to the nearest kept centre
    (v1.4 behaviour; ``min_size=0`` keeps all).

    Args:
        x: ``(N, D)`` float points (any float dtype; computed in float64).
        k: number of clusters; if ``N < k`` only ``N`` centres can be seeded and the
            remaining clusters are dropped.
        restarts, iters, min_size: as above.
        generator: a seeded ``torch.Generator`` (CPU) for reproducibility.

    Returns:
        :class:`KMeansResult`.
    """
    x = check_tensor(x, "x", ["N", "D"], floating=True)
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k: expected a positive int, got {k!r}")
    check_positive(restarts, "restarts")
    check_positive(iters, "iters")
    check_positive(min_size, "min_size", strict=False)
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    xd = x.detach().to(torch.float64)
    n = xd.shape[0]
    kk = min(k, n)
    seeds = torch.stack([torch.randperm(n, generator=generator)[:kk] for _ in range(int(restarts))]).to(xd.device)
    all_labels, all_centers, all_dist = _lloyd_batched(xd, xd[seeds].clone(), int(iters))
    j = int(torch.argmin(all_dist))  # the first restart of the lowest total distance
    labels, centers, dist = all_labels[j], all_centers[j], float(all_dist[j])
    full = torch.full((k, xd.shape[1]), float("nan"), dtype=torch.float64, device=xd.device)
    full[:kk] = centers
    counts = torch.bincount(labels, minlength=k)
    valid = counts >= max(int(min_size), 1)
    if not bool(valid.any()):  # everything tiny: keep the largest cluster
        valid[int(counts.argmax())] = True
    if not bool(valid[labels].all()):
        d = torch.cdist(xd, torch.nan_to_num(full, nan=0.0))
        d[:, ~valid] = float("inf")
        moved = d.argmin(1)
        labels = torch.where(valid[labels], labels, moved)
        # centres of kept clusters are the means of their (new) members
        for j in range(k):
            if bool(valid[j]):
                full[j] = xd[labels == j].mean(0)
    full[~valid] = float("nan")
    return KMeansResult(labels=labels, centers=full, valid=valid, distance=dist)


def part_offsets(points: torch.Tensor, parents: torch.Tensor | list[int], cell: torch.Tensor | float) -> list[torch.Tensor]:
    """The clustering feature of every part, in cell units.

    Args:
        points: ``(N, P, 2)`` part points, pixels (x, y), 0-based.
        parents: ``(P,)`` parent index of each part, ``-1`` for the root.
        cell: ``(N,)`` or scalar, pixels per cell of each positive (its part box side
            divided by the filter size).

    Returns:
        list of P float64 tensors: ``(N, 2)`` offset to the parent for a non-root part,
        ``(N, 2·n_children)`` concatenated child offsets for the root.
    """
    points = check_tensor(points, "points", ["N", "P", 2], floating=True)
    parents = _parents(parents, points.shape[1])
    pts = points.detach().to(torch.float64)
    cell_t = torch.as_tensor(cell, dtype=torch.float64, device=pts.device)
    if cell_t.dim() == 0:
        cell_t = cell_t.expand(pts.shape[0])
    check_tensor(cell_t, "cell", [pts.shape[0]])
    if bool((cell_t <= 0).any()):
        raise ValueError("cell: pixels per cell must be positive")
    pts = pts / cell_t[:, None, None]
    out = []
    for p in range(pts.shape[1]):
        par = int(parents[p])
        if par >= 0:
            out.append(pts[:, p] - pts[:, par])
        else:
            kids = [c for c in range(pts.shape[1]) if int(parents[c]) == p]
            if not kids:
                out.append(torch.zeros(pts.shape[0], 2, dtype=torch.float64, device=pts.device))
            else:
                out.append(torch.cat([pts[:, c] - pts[:, p] for c in kids], dim=1))
    return out


def _parents(parents: torch.Tensor | list[int], num_parts: int) -> torch.Tensor:
    par = torch.as_tensor(parents, dtype=torch.int64).flatten().cpu()
    if par.numel() != num_parts:
        raise ValueError(f"parents: expected {num_parts} entries (one per part), got {par.numel()}")
    for p in range(num_parts):
        q = int(par[p])
        if q >= p and q != -1 or q < -1:
            raise ValueError(f"parents: part {p} has parent {q}; parents must precede their children (-1 = root)")
    if int((par == -1).sum()) != 1 or int(par[0]) != -1:
        raise ValueError("parents: part 0 must be the single root (parent -1)")
    return par


def cluster_part_types(
    points: torch.Tensor,
    parents: torch.Tensor | list[int],
    cell: torch.Tensor | float,
    *,
    num_types: int = 6,
    restarts: int = 100,
    iters: int = 100,
    min_size: int = 3,
    seed: int = 0,
) -> PartTypes:
    """Assign every part of every positive a type by k-means of its offsets (see module doc).

    Args:
        points: ``(N, P, 2)`` part points, pixels (x, y).
        parents: ``(P,)`` parents, -1 for the root (part 0).
        cell: ``(N,)`` or scalar pixels per cell.
        num_types: K.
        restarts, iters, min_size: k-means settings.
        seed: seed of the restarts (one generator for all parts, in part order).

    Returns:
        :class:`PartTypes` with ``types (N, P)`` int64.
    """
    feats = part_offsets(points, parents, cell)
    gen = torch.Generator().manual_seed(int(seed))
    types, centers, valid = [], [], []
    for f in feats:
        r = kmeans(f, num_types, restarts=restarts, iters=iters, min_size=min_size, generator=gen)
        types.append(r.labels)
        centers.append(r.centers)
        valid.append(r.valid)
    return PartTypes(types=torch.stack(types, 1), centers=centers, valid=torch.stack(valid, 0))


def cooccurrence(types: torch.Tensor, parents: torch.Tensor | list[int], num_types: int) -> torch.Tensor:
    """Which (parent type, child type) pairs occur among the positives.

    Args:
        types: ``(N, P)`` int64 types.
        parents: ``(P,)``.
        num_types: T.

    Returns:
        ``(P, T, T)`` bool, ``[p, l, k]`` True when some positive has its parent of type
        ``l`` and part ``p`` of type ``k`` (row 0, the root, is all False). The v1.4 model
        scores the other pairs as forbidden.
    """
    types = check_tensor(types, "types", ["N", "P"], floating=False)
    par = _parents(parents, types.shape[1])
    out = torch.zeros(types.shape[1], num_types, num_types, dtype=torch.bool, device=types.device)
    for p in range(1, types.shape[1]):
        out[p, types[:, int(par[p])], types[:, p]] = True
    return out


def init_anchors(
    points: torch.Tensor,
    parents: torch.Tensor | list[int],
    cell: torch.Tensor | float,
    types: torch.Tensor,
    num_types: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Initial spring anchors, 0-based cells, per (part, parent type, child type) and per child type.

    For child p of type k under a parent of type l the mean offset ``m`` (cells) of the
    positives with that pair gives the 0-based anchor ``round_half_away(m + 1) - 1``
    (the reference's 1-based ``round(mean + 1)``, see the module doc); pairs that never
    occur fall back to the mean over all positives with child type k, and types that
    never occur to the part's overall mean.

    Args:
        points: ``(N, P, 2)`` part points, pixels (x, y).
        parents: ``(P,)``.
        cell: ``(N,)`` or scalar pixels per cell.
        types: ``(N, P)`` int64.
        num_types: T.

    Returns:
        ``(anchors_pair (P, T, T, 2), anchors_child (P, T, 2))`` float64 integral values
        ``(ax, ay)`` with ``dx = x_par + ax - x_child`` (0-based cells); rows of the root
        are 0.
    """
    points = check_tensor(points, "points", ["N", "P", 2], floating=True)
    types = check_tensor(types, "types", [points.shape[0], points.shape[1]], floating=False)
    par = _parents(parents, points.shape[1])
    feats = part_offsets(points, par, cell)
    n, p_num = types.shape
    dev = points.device
    pair = torch.zeros(p_num, num_types, num_types, 2, dtype=torch.float64, device=dev)
    child = torch.zeros(p_num, num_types, 2, dtype=torch.float64, device=dev)
    for p in range(1, p_num):
        off = feats[p]
        overall = off.mean(0)
        tk = types[:, p]
        tl = types[:, int(par[p])]
        for k in range(num_types):
            mk = tk == k
            mean_k = off[mk].mean(0) if bool(mk.any()) else overall
            child[p, k] = mean_k
            for l in range(num_types):
                m = mk & (tl == l)
                pair[p, l, k] = off[m].mean(0) if bool(m.any()) else mean_k
    pair = round_half_away(pair + 1) - 1
    child = round_half_away(child + 1) - 1
    pair[0] = 0
    child[0] = 0
    return pair, child
