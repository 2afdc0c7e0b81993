"""Training examples as cached feature crops, scored through ``MixtureOfParts.score_configuration``.

A configuration of the part tree (one positive or one negative) is a pyramid level,
the 0-based top-left padded cells of every part's ``fs × fs`` window and every part's
type. With a fixed backbone (HOG) its score (equation 2) only needs the features under
its windows and the part offsets: the deformation term uses the differences
``x_par - x_child`` only, so the score is the same on a crop of the level that holds all
windows, with the positions shifted into the crop. Caching one crop per example keeps
the SGD steps cheap (no pyramids recomputed) and exact (same score as on the full
level, see the tests).

A batch of crops is zero-padded to a common size and passed to
``score_configuration(levels=[crops], image_index=arange, level_index=0, positions,
types)``.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from dpm4d_torch._validation import check_tensor

__all__ = ["crop_configurations", "recrop_configuration", "ExampleBank", "LinearExamples", "pad_crops", "score_batch"]


def crop_configurations(level: torch.Tensor, cells: torch.Tensor, filter_size: int) -> tuple[list[torch.Tensor], torch.Tensor]:
    """Crop the smallest region of one level that holds every window of each configuration.

    Args:
        level: ``(C, h, w)`` one padded pyramid level of one image.
        cells: ``(D, P, 2)`` int64 ``(x, y)`` top-left window cells on that level.
        filter_size: window side ``fs`` (cells).

    Returns:
        ``(crops, local)``: D tensors ``(C, h_d, w_d)`` (detached copies) and ``(D, P, 2)``
        positions inside them.
    """
    level = check_tensor(level, "level", ["C", "h", "w"], floating=True)
    cells = check_tensor(cells, "cells", ["D", "P", 2], floating=False, nonempty=False)
    if cells.shape[0] == 0:
        return [], cells.clone()
    lo = cells.amin(1)  # (D, 2)
    hi = cells.amax(1) + filter_size  # exclusive
    h, w = level.shape[-2:]
    if bool((lo < 0).any()) or bool((hi[:, 0] > w).any()) or bool((hi[:, 1] > h).any()):
        raise ValueError(f"cells: a window leaves the level ({h} x {w} cells)")
    crops = []
    for d in range(cells.shape[0]):
        x0, y0 = int(lo[d, 0]), int(lo[d, 1])
        x1, y1 = int(hi[d, 0]), int(hi[d, 1])
        crops.append(level[:, y0:y1, x0:x1].detach().clone())
    return crops, cells - lo[:, None, :]


def recrop_configuration(level: torch.Tensor, root_cell, local: torch.Tensor, filter_size: int) -> torch.Tensor:
    """The crop :func:`crop_configurations` cut for one configuration, cut again from its level.

    A cache that keeps a configuration's root cell and its local positions (not the crop)
    recovers the crop's top-left, the configuration's smallest cell, as ``root - local[0]``.

    Args:
        level: ``(C, h, w)`` the padded pyramid level.
        root_cell: ``(x, y)`` the root's cell on that level.
        local: ``(P, 2)`` int64 positions inside the crop.
        filter_size: window side ``fs`` (cells).

    Returns:
        ``(C, h_d, w_d)`` a detached CPU copy.
    """
    x0 = int(root_cell[0]) - int(local[0, 0])
    y0 = int(root_cell[1]) - int(local[0, 1])
    h = int(local[:, 1].max()) + filter_size
    w = int(local[:, 0].max()) + filter_size
    return level[:, y0:y0 + h, x0:x0 + w].detach().clone().cpu()


def pad_crops(crops: list[torch.Tensor]) -> torch.Tensor:
    """Stack crops ``(C, h_i, w_i)`` into ``(N, C, max h, max w)``, zero-padded at the bottom/right."""
    if not crops:
        raise ValueError("crops: empty list")
    c = crops[0].shape[0]
    hm = max(t.shape[1] for t in crops)
    wm = max(t.shape[2] for t in crops)
    out = crops[0].new_zeros(len(crops), c, hm, wm)
    for i, t in enumerate(crops):
        out[i, :, : t.shape[1], : t.shape[2]] = t
    return out


def score_batch(scorer, crops: list[torch.Tensor], positions: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
    """Scores ``(N,)`` of configurations given by their crops, local positions ``(N, P, 2)``
    and types ``(N, P)``, in one call of ``scorer(levels, image_index, level_index,
    positions, types)`` (a ``MixtureOfParts``, or the DDP-wrapped scorer of training).
    """
    levels = [pad_crops(crops)]
    dev = levels[0].device
    n = len(crops)
    z = torch.zeros(n, dtype=torch.int64, device=dev)
    return scorer(levels, torch.arange(n, device=dev), z, positions.to(dev), types.to(dev))


class ExampleBank:
    """A list of configurations with their feature crops.

    Attributes:
        crops: N tensors ``(C, h_i, w_i)``.
        positions: ``(N, P, 2)`` int64 local top-left cells.
        types: ``(N, P)`` int64.
        meta: ``(N, K)`` int64 free per-example data (e.g. ``[source, level, x, y]``).
    """

    def __init__(self, num_parts: int):
        self.num_parts = int(num_parts)
        self.crops: list[torch.Tensor] = []
        self.positions = torch.zeros(0, self.num_parts, 2, dtype=torch.int64)
        self.types = torch.zeros(0, self.num_parts, dtype=torch.int64)
        self.meta = torch.zeros(0, 4, dtype=torch.int64)

    def __len__(self) -> int:
        return len(self.crops)

    def add(self, crops: list[torch.Tensor], positions: torch.Tensor, types: torch.Tensor, meta: torch.Tensor | None = None) -> None:
        """Append examples (``positions (D, P, 2)``, ``types (D, P)``, ``meta (D, 4)``)."""
        d = len(crops)
        check_tensor(positions, "positions", [d, self.num_parts, 2], floating=False, nonempty=False)
        check_tensor(types, "types", [d, self.num_parts], floating=False, nonempty=False)
        if meta is None:
            meta = torch.zeros(d, 4, dtype=torch.int64)
        check_tensor(meta, "meta", [d, 4], floating=False, nonempty=False)
        self.crops.extend(crops)
        self.positions = torch.cat([self.positions, positions.cpu()])
        self.types = torch.cat([self.types, types.cpu()])
        self.meta = torch.cat([self.meta, meta.cpu()])

    def batch(self, idx: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Arguments of ``score_configuration`` for examples ``idx``: ``(levels, image_index, level_index, positions, types)``."""
        idx = torch.as_tensor(idx, dtype=torch.int64).flatten()
        levels = [pad_crops([self.crops[i] for i in idx.tolist()])]
        dev = levels[0].device
        n = idx.numel()
        ar = torch.arange(n, device=dev)
        return levels, ar, torch.zeros(n, dtype=torch.int64, device=dev), self.positions[idx].to(dev), self.types[idx].to(dev)

    def score(self, model, idx: torch.Tensor, chunk: int = 256) -> torch.Tensor:
        """``(len(idx),)`` scores of equation 2 (differentiable; chunked over ``chunk`` examples)."""
        idx = torch.as_tensor(idx, dtype=torch.int64).flatten()
        out = []
        for s in range(0, idx.numel(), chunk):
            out.append(model.score_configuration(*self.batch(idx[s: s + chunk])))
        return torch.cat(out) if out else torch.zeros(0)

    def select(self, idx: torch.Tensor) -> "ExampleBank":
        """A new bank with examples ``idx`` (crops shared)."""
        idx = torch.as_tensor(idx, dtype=torch.int64).flatten()
        b = ExampleBank(self.num_parts)
        b.crops = [self.crops[i] for i in idx.tolist()]
        b.positions = self.positions[idx]
        b.types = self.types[idx]
        b.meta = self.meta[idx]
        return b

    def state_dict(self) -> dict:
        return {"num_parts": self.num_parts, "crops": list(self.crops), "positions": self.positions,
                "types": self.types, "meta": self.meta}

    @classmethod
    def from_state_dict(cls, state: dict) -> "ExampleBank":
        b = cls(int(state["num_parts"]))
        b.crops = list(state["crops"])
        b.positions = state["positions"]
        b.types = state["types"]
        b.meta = state["meta"]
        return b


def _windows(model, crops: list[torch.Tensor], positions: torch.Tensor, a: int, b: int, dev, dt) -> torch.Tensor:
    """``(b - a, P, C·fs·fs)`` the template windows of examples ``a .. b-1`` at their part positions."""
    ar = torch.arange(model.filter_size, device=dev)
    lv = pad_crops([c.to(device=dev, dtype=dt) for c in crops[a:b]])
    pos = positions[a:b]
    ys = pos[..., 1, None] + ar
    xs = pos[..., 0, None] + ar
    img = torch.arange(b - a, device=dev)
    win = lv[img[:, None, None, None], :, ys[:, :, :, None], xs[:, :, None, :]]  # (n, P, fs, fs, C)
    return win.permute(0, 1, 4, 2, 3).reshape(b - a, positions.shape[1], -1)


def _fixed_configurations(model, crops: list[torch.Tensor], positions: torch.Tensor, types: torch.Tensor):
    """Checked ``(positions, types)`` on the model's device, with ``n, p``, the device and
    dtype of the templates, and ``fid (N, P)`` the filter of every (example, part)."""
    n = len(crops)
    p = model.num_parts
    check_tensor(positions, "positions", [n, p, 2], floating=False, nonempty=False)
    check_tensor(types, "types", [n, p], floating=False, nonempty=False)
    dev = model.filters.device
    positions, types = positions.to(dev), types.to(dev)
    fid = model.filter_index[torch.arange(p, device=dev)[None, :], types]  # (N, P)
    return n, p, dev, model.filters.dtype, positions, types, fid


def _pair_terms(model, positions: torch.Tensor, types: torch.Tensor, dt):
    """Per example and child part: the pair bias index, the spring index and the spring
    features ``(dx², dx, dy², dy)``: ``(N, P-1)``, ``(N, P-1)``, ``(N, P-1, 4)``."""
    dev = positions.device
    child = torch.arange(1, model.num_parts, device=dev)
    par = model.parents[1:]
    tl, tk = types[:, par], types[:, 1:]
    bias_idx = model.bias_index[child[None, :], tl, tk]
    def_idx = model.def_index[child[None, :], tl, tk]
    if types.shape[0] and bool((bias_idx < 0).any() or (def_idx < 0).any()):
        raise ValueError("types: an example uses a forbidden (parent type, child type) pair")
    anc = model.anchors[def_idx]
    dx = (positions[:, par, 0] + anc[..., 0] - 1 - positions[:, 1:, 0]).to(dt)
    dy = (positions[:, par, 1] + anc[..., 1] - 1 - positions[:, 1:, 1]).to(dt)
    return bias_idx, def_idx, torch.stack([dx * dx, dx, dy * dy, dy], -1)


_KEY_CHUNK = 4096  # rows hashed at a time (bounds the int64 temporaries)


def _row_words(x: torch.Tensor) -> torch.Tensor:
    """``(N, W)`` int32: the bytes of every row of ``x (N, D)`` as 32-bit words."""
    return x.contiguous().view(torch.int32).reshape(x.shape[0], -1)


def _row_keys(words: torch.Tensor) -> torch.Tensor:
    """``(N,)`` int64 hash of every row of ``words (N, W)`` int32: exact integer arithmetic,
    so equal rows get equal keys whatever the order of the sum (a float dot product, on a
    BLAS or a vectorised reduction, can give equal rows different values by where they lie).

    The key is ``Σ_d w_d · r_d`` with fixed random ``0 <= r_d < 2**b``, ``b`` chosen so that
    no partial sum can leave int64 (``|w_d| <= 2**31``): every term and sum is exact."""
    d = words.shape[1]
    bits = max(1, 62 - 31 - max(1, (d - 1).bit_length()))
    r = torch.randint(0, 1 << bits, (d,), generator=torch.Generator().manual_seed(0), dtype=torch.int64)
    r = r.to(words.device)
    keys = torch.empty(words.shape[0], dtype=torch.int64, device=words.device)
    for i0 in range(0, words.shape[0], _KEY_CHUNK):
        keys[i0 : i0 + _KEY_CHUNK] = (words[i0 : i0 + _KEY_CHUNK].to(torch.int64) * r).sum(1)
    return keys


def _first_of_each(inv: torch.Tensor, u: int) -> torch.Tensor:
    """``(u,)`` the first row index of each of ``u`` groups numbered by ``inv (N,)``."""
    n = inv.numel()
    first = torch.full((u,), n, dtype=torch.int64, device=inv.device)
    return first.scatter_reduce(0, inv, torch.arange(n, device=inv.device), "amin")


def _distinct_rows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(distinct rows (U, D), index (N,) of every row's among them)`` of ``x (N, D)``, or
    ``(x, None)`` when no two rows are equal. Rows are equal when their bytes are: they are
    grouped by an exact integer hash of their bytes (:func:`_row_keys`) and the grouping is
    then checked byte for byte; a hash collision (two different rows, one key) falls back to
    sorting the rows' bytes (``torch.unique(dim=0)``). Nothing depends on the CPU."""
    n = x.shape[0]
    if n < 2:
        return x, None
    words = _row_words(x)
    key, inv = torch.unique(_row_keys(words), return_inverse=True)
    if key.numel() == n:
        return x, None
    first = _first_of_each(inv, key.numel())
    if not torch.equal(words[first][inv], words):
        key, inv = torch.unique(words, dim=0, return_inverse=True)
        if key.shape[0] == n:
            return x, None
        first = _first_of_each(inv, key.shape[0])
    return x[first], inv


def _template_windows(model, crops, positions, fid, n: int, chunk: int, dev, dt):
    """The windows of examples ``0 .. n-1``, gathered ``chunk`` examples at a time and yielded
    per template: ``(k, example index (M,), windows (M, C·fs·fs))``, examples in order and
    within one the parts in order (so a template's rows come in the same order every pass)."""
    for a in range(0, n, chunk):
        b = min(a + chunk, n)
        win = _windows(model, crops, positions, a, b, dev, dt)
        f = fid[a:b]
        for k in f.unique().tolist():
            ii, pp = (f == k).nonzero(as_tuple=True)
            yield k, ii + a, win[ii, pp]


def _gather_distinct(windows, plan: dict, owner: list, d: int, dt, dev) -> list:
    """The second pass of :class:`LinearExamples` over ``windows()`` (:func:`_template_windows`):
    per template ``k`` of ``plan`` (``(rows, inv, first)``, ``inv`` None when no two rows are
    equal) the tuple ``(k, rows, inv, owner)`` that :func:`_distinct_rows` of all its rows
    gives. A repeat whose bytes differ from its group's first row (a hash collision) sends
    that template through :func:`_distinct_rows` of all its rows."""
    out = {k: torch.empty(((m if inv is None else first.numel()), d), dtype=dt, device=dev) for k, (m, inv, first) in plan.items()}
    seen = dict.fromkeys(plan, 0)
    clash = set()
    for k, _, rows in windows():
        j0 = seen[k]
        seen[k] = j0 + rows.shape[0]
        m, inv, first = plan[k]
        if inv is None:
            out[k][j0 : seen[k]] = rows
            continue
        slot = inv[j0 : seen[k]]
        lead = first[slot] == torch.arange(j0, seen[k], device=slot.device)
        out[k][slot[lead]] = rows[lead]  # the first of each group: earlier rows come first
        if not bool(lead.all()) and not torch.equal(_row_words(out[k][slot[~lead]]), _row_words(rows[~lead])):
            clash.add(k)
    groups = []
    for k in sorted(plan):
        m, inv, first = plan[k]
        if k in clash:
            x, inv = _distinct_rows(_rows_of(windows, k))
        else:
            x = out[k]
        groups.append((k, x, inv, torch.cat(owner[k])))
    return groups


def _rows_of(windows, k: int) -> torch.Tensor:
    """All windows of template ``k`` in ``windows()``, in example-then-part order."""
    return torch.cat([rows for kk, _, rows in windows() if kk == k])


class LinearExamples:
    """A fixed set of configurations, scored as the linear function of the parameters it is.

    With the configurations (positions, types) and the features fixed (a fixed backbone),
    the score of equation 2 is linear in the model's parameters:

        S_i = Σ_p <x_ip, F[f_ip]> + Σ_p b[β_ip] - Σ_{p>0} <w[δ_ip], (dx², dx, dy², dy)_ip>

    This keeps, once per round, every example's window features ``x_ip`` grouped by
    template, the bias and spring indices and the deformation features, so that the
    scores of the *whole* set cost one matrix-vector product per template instead of a
    gather of the windows from the crops per call; a window that several configurations
    share (equal features, same template) is kept and multiplied once. :meth:`scores` gives the same values
    as ``model.score_configuration`` on the crops (tested), differentiable in
    ``model.filters``, ``model.biases`` and ``model.springs``.

    Args:
        model: :class:`dpm4d_torch.model.dpm.MixtureOfParts` (its index tables are read once).
        crops: N feature crops ``(C, h_i, w_i)`` (as :class:`ExampleBank`).
        positions: ``(N, P, 2)`` int64 local top-left cells.
        types: ``(N, P)`` int64 (no forbidden pair).
        chunk: examples per gather.
    """

    def __init__(self, model, crops: list[torch.Tensor], positions: torch.Tensor, types: torch.Tensor, chunk: int = 256):
        n, p, dev, dt, positions, types, fid = _fixed_configurations(model, crops, positions, types)
        self.n, self.num_parts = n, p
        nf = model.filters.shape[0]
        # two passes over the windows, so that only the distinct ones are ever held (the
        # default round's 285 000 windows, 40 % distinct, were 1.8 GB whole): the first keeps
        # every window's exact key (:func:`_row_keys`) and owner, the second copies each
        # distinct window to its place and checks every repeat against it byte for byte; the
        # same rows in the same order as :func:`_distinct_rows` of all of a template's windows
        # (a hash collision falls back to exactly that)
        keys: list[list[torch.Tensor]] = [[] for _ in range(nf)]
        owner: list[list[torch.Tensor]] = [[] for _ in range(nf)]
        def windows():
            return _template_windows(model, crops, positions, fid, n, chunk, dev, dt)

        for k, own, rows in windows():
            keys[k].append(_row_keys(_row_words(rows)))
            owner[k].append(own)
        plan = {}
        for k in range(nf):
            if not keys[k]:
                continue
            key = torch.cat(keys[k])
            keys[k] = []
            m = key.numel()
            if m < 2:
                plan[k] = (m, None, None)
                continue
            uniq, inv = torch.unique(key, return_inverse=True)
            plan[k] = (m, None, None) if uniq.numel() == m else (m, inv, _first_of_each(inv, uniq.numel()))
        self.groups = _gather_distinct(windows, plan, owner, model.filters[0].numel(), dt, dev)
        self.root_bias = model.root_bias_index[types[:, 0]] if n else torch.zeros(0, dtype=torch.int64, device=dev)
        if p > 1:
            self.bias_idx, self.def_idx, self.def_feat = _pair_terms(model, positions, types, dt)
        else:
            self.bias_idx = self.def_idx = None
        self.device, self.dtype = dev, dt

    def __len__(self) -> int:
        return self.n

    def scores(self, model, active_rows: bool = True) -> torch.Tensor:
        """``(N,)`` scores under ``model``'s current parameters (differentiable).

        ``active_rows``: the backward reads only the examples with a non-zero gradient
        (:class:`_ActiveRowsScores`); False: autograd's backward of the plain products and
        gathers (every window, each step; for comparison). The same scores bit for bit."""
        if active_rows:
            return _ActiveRowsScores.apply(model.filters, model.biases, model.springs, self)
        return self._scores(model.filters, model.biases, model.springs)

    def _scores(self, filters: torch.Tensor, biases: torch.Tensor, springs: torch.Tensor) -> torch.Tensor:
        # (index_select: the gathers of indexing, several times faster at a round's size)
        s = biases.index_select(0, self.root_bias)
        if self.bias_idx is not None:
            n, c = self.bias_idx.shape
            b = biases.index_select(0, self.bias_idx.flatten()).view(n, c)
            w = springs.index_select(0, self.def_idx.flatten()).view(n, c, springs.shape[1])
            s = s + b.sum(1) - (w * self.def_feat).sum((1, 2))
        flat = filters.reshape(filters.shape[0], -1)
        for k, x, inv, e in self.groups:
            v = x @ flat[k]
            s = s.index_add(0, e, v if inv is None else v.index_select(0, inv))
        return s


class _ActiveRowsScores(torch.autograd.Function):
    """:meth:`LinearExamples.scores` whose backward reads only the examples with a non-zero
    gradient.

    At a hinge objective's solution most examples lie beyond their margin (a hard negative
    scored below -1, a wrong pose beaten by more than its loss: 2-3 % of the default round's
    examples have a gradient) and give none, yet autograd's backward of the plain score
    scatters every example's and window's gradient onto the biases, springs and distinct
    windows (accumulating ``index_put``) and streams every window through ``x_k.T @ g`` each
    step. Here the biases and springs sum the active examples' terms only, and a template
    with active windows fewer than a third of its distinct rows sums only those
    (``x_k[inv_k[nz]].T @ g[nz]``); the others add the gradients onto the distinct rows and
    take the full product. The same sums without their zero terms: the same gradient up to
    float rounding (tested). The forward is :meth:`LinearExamples._scores`, bit for bit."""

    @staticmethod
    def forward(ctx, filters, biases, springs, ex):
        ctx.ex = ex
        ctx.shapes = filters.shape, biases.shape, springs.shape
        return ex._scores(filters, biases, springs)

    @staticmethod
    @once_differentiable
    def backward(ctx, gs):
        ex = ctx.ex
        fshape, bshape, wshape = ctx.shapes
        nz = gs.nonzero().flatten()
        g = gs.index_select(0, nz)
        gb = torch.zeros(bshape, dtype=gs.dtype, device=gs.device).index_add_(0, ex.root_bias.index_select(0, nz), g)
        gw = torch.zeros(wshape, dtype=gs.dtype, device=gs.device)
        if ex.bias_idx is not None:
            c = ex.bias_idx.shape[1]
            gb.index_add_(0, ex.bias_idx.index_select(0, nz).flatten(), g.repeat_interleave(c))
            gw.index_add_(0, ex.def_idx.index_select(0, nz).flatten(),
                          (-g[:, None, None] * ex.def_feat.index_select(0, nz)).reshape(-1, wshape[1]))
        gf = torch.zeros(fshape[0], fshape[1:].numel(), dtype=gs.dtype, device=gs.device)
        for k, x, inv, e in ex.groups:
            ge = gs.index_select(0, e)  # every window's gradient: its example's
            wnz = ge.nonzero().flatten()
            if wnz.numel() == 0:
                continue
            if 3 * wnz.numel() < x.shape[0]:  # gathering a third of the rows costs about a full pass
                rows = wnz if inv is None else inv.index_select(0, wnz)
                gf[k] += x.index_select(0, rows).t().mv(ge.index_select(0, wnz))
            else:
                gd = ge if inv is None else torch.zeros(x.shape[0], dtype=gs.dtype, device=gs.device).index_add_(0, inv, ge)
                gf[k] += x.t().mv(gd)
        return gf.view(fshape), gb, gw, None


class DenseExamples:
    """A fixed set of configurations as per-example linear features, for the dual solver.

    The same linear form as :class:`LinearExamples` (``S_i = Σ_p <x_ip, F[f_ip]> + b[root]
    + Σ_p b[β_ip] - Σ_p <w[δ_ip], (dx², dx, dy², dy)_ip>``) kept per example instead of
    per template: ``windows (N, P, C·fs·fs)``, ``fid (N, P)``, ``root_bias (N,)``,
    ``bias_idx (N, P-1)``, ``def_idx (N, P-1)``, ``def_feat (N, P-1, 4)``, and the squared
    norm of every example's feature vector ``sqnorm (N,)``.

    Args:
        model, crops, positions, types, chunk: as :class:`LinearExamples`.
    """

    def __init__(self, model, crops: list[torch.Tensor], positions: torch.Tensor, types: torch.Tensor, chunk: int = 256):
        n, p, dev, dt, positions, types, self.fid = _fixed_configurations(model, crops, positions, types)
        self.n, self.num_parts = n, p
        d = model.filters[0].numel()
        self.windows = torch.empty(n, p, d, dtype=dt, device=dev)
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            self.windows[a:b] = _windows(model, crops, positions, a, b, dev, dt)
        self.root_bias = model.root_bias_index[types[:, 0]] if n else torch.zeros(0, dtype=torch.int64, device=dev)
        self.bias_idx, self.def_idx, self.def_feat = _pair_terms(model, positions, types, dt)
        # ||x_i||^2: windows (a template used twice by one example counts as one coordinate block)
        wn = self.windows.pow(2).sum((1, 2))
        srt = torch.sort(self.fid, 1).values
        dup = (srt[:, 1:] == srt[:, :-1]).any(1).nonzero().flatten() if p > 1 else srt[:0, 0]
        for i in dup.tolist():  # a template used by two parts of one example: one coordinate block
            acc = torch.zeros(model.filters.shape[0], d, dtype=dt, device=dev).index_add_(0, self.fid[i], self.windows[i])
            wn[i] = acc.pow(2).sum()
        bidx = torch.cat([self.root_bias[:, None], self.bias_idx], 1)
        bn = (bidx[:, :, None] == bidx[:, None, :]).sum((1, 2)).to(dt)
        same_d = (self.def_idx[:, :, None] == self.def_idx[:, None, :]).to(dt)
        dn = (torch.einsum("npk,nqk->npq", self.def_feat, self.def_feat) * same_d).sum((1, 2))
        self.sqnorm = wn + bn + dn
        self.device, self.dtype = dev, dt

    def __len__(self) -> int:
        return self.n

    def scores(self, filters_flat: torch.Tensor, biases: torch.Tensor, springs: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
        """``(N,)`` scores under the given parameters (no gradient needed)."""
        out = []
        for a in range(0, self.n, chunk):
            b = min(a + chunk, self.n)
            s = (filters_flat[self.fid[a:b]] * self.windows[a:b]).sum((1, 2))
            s = s + biases[self.root_bias[a:b]] + biases[self.bias_idx[a:b]].sum(1)
            s = s - (springs[self.def_idx[a:b]] * self.def_feat[a:b]).sum((1, 2))
            out.append(s)
        return torch.cat(out) if out else self.windows.new_zeros(0)
