"""Generalised distance transform with arg-max (the messages of equation 4, ``shiftdt``).

For a child score map ``s`` and a spring ``w = (w1, w2, w3, w4)`` the transform is

    M(j, i) = max_{y, x}  s(y, x) - w1·dx² - w2·dx - w3·dy² - w4·dy
    dx = i·step + ox - x,    dy = j·step + oy - y                      (all 0-based)

with ``(ox, oy) = (ax - 1, ay - 1)`` for a spring anchor ``(ax, ay)`` of the reference
(``startx - 1`` in its C code). The search is unbounded: every location of the map.
It is separable (a pass along x per row, then a pass along y per column), which is how
it is computed here; values are the exact maximum (summation order aside), arg-max ties
go to the lowest index (the reference's float32 lower envelope can break exact ties
differently).

Two implementations:

- :func:`distance_transform`: exhaustive search over the whole map (brute force per 1-D
  pass, batched over maps, chunked for memory). Any output grid and step. It is the exact
  reference of this package.
- :func:`packed_distance_transform`: same grid as the input (step 1, the case of every
  shipped model, ``ds = 0``), over a *packed canvas* holding several maps (pyramid levels)
  stacked along the rows, one level at a time (only the level's own cells). Each 1-D pass
  first searches a window of radius ``r`` around the spring's rest position and then
  **certifies** every output: with a convex spring (``w1 > 0`` for the x pass, ``w3 > 0`` for
  the y pass) any candidate outside the window has a penalty of at least
  ``q_out = min(q(dc - r - 1), q(dc + r + 1))`` (``q`` the 1-D spring, ``dc`` the rounded rest
  offset), so it scores at most ``max(line) - q_out``. An output whose window maximum
  exceeds that bound (with a relative float margin) is exact; every other output is
  recomputed by exhaustive search of its line (the exact fallback). The result therefore
  equals the unbounded search. It is built from two halves that inference uses apart:
  :func:`packed_distance_transform_values` (values only: the window is a running maximum
  over its shifted lines, two elementwise operations per candidate and no index
  bookkeeping, which is what message passing runs for every output), and
  :func:`packed_argmax_at` (the same window, candidates, certificate and fallback at single
  outputs, with the arg-max: backtracking asks it only for the cells it visits). Both
  compute every candidate with the same float operations, so their values agree bit for bit.
  The window radius can differ per pass, ``(rx, ry)``.

The packed transform lives in :mod:`dpm4d_torch.inference.packed_dt` (its names importable
from here too).
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.inference.packed_dt import (  # noqa: F401  (the packed transform: re-exported)
    _CHUNK_ELEMS,
    DTStats,
    PackedCanvas,
    packed_argmax_at,
    packed_distance_transform,
    packed_distance_transform_values,
    window_radii,
)


__all__ = [
    "distance_transform",
    "packed_distance_transform",
    "packed_distance_transform_values",
    "packed_argmax_at",
    "window_radii",
    "PackedCanvas",
    "DTStats",
]


# --------------------------------------------------------------------------- exhaustive


def _dt1d_full(s: torch.Tensor, a: torch.Tensor, b: torch.Tensor, off: torch.Tensor, n_out: int, step: int):
    """Exhaustive 1-D pass along the last dim.

    s (N, R, Cin); a, b, off (N,) -> values (N, R, n_out), argmax (N, R, n_out) long.
    out(c) = max_x s(x) - a d² - b d,  d = c·step + off - x.
    """
    n, r, cin = s.shape
    dev, dt = s.device, s.dtype
    x = torch.arange(cin, device=dev, dtype=dt)
    c = torch.arange(n_out, device=dev, dtype=dt) * step
    vals = s.new_empty(n, r, n_out)
    args = torch.empty(n, r, n_out, dtype=torch.long, device=dev)
    per_map = max(1, r * n_out * cin)
    chunk = max(1, _CHUNK_ELEMS // per_map)
    for i0 in range(0, n, chunk):
        sl = slice(i0, min(n, i0 + chunk))
        d = c[None, :, None] + off[sl, None, None].to(dt) - x[None, None, :]  # (n, Cout, Cin)
        pen = a[sl, None, None] * d * d + b[sl, None, None] * d
        v = s[sl, :, None, :] - pen[:, None, :, :]  # (n, R, Cout, Cin)
        vals[sl], args[sl] = v.max(dim=-1)
    return vals, args


def distance_transform(
    score: torch.Tensor,
    springs: torch.Tensor,
    offsets: torch.Tensor,
    out_size: tuple[int, int] | None = None,
    step: int = 1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exact generalised distance transform with arg-max, exhaustive search (eq. 4).

    Args:
        score: child score maps ``(N, H, W)``, float32 or float64.
        springs: ``(N, 4)`` spring weights ``(w1, w2, w3, w4)`` on ``(dx², dx, dy², dy)``,
            same dtype as ``score``.
        offsets: ``(N, 2)`` integer offsets ``(ox, oy)`` in cells = anchor − 1 (0-based
            form of the reference's ``startx, starty``).
        out_size: output grid ``(Ny, Nx)``; default ``(H, W)``.
        step: output stride in input cells (``2^ds``; 1 for every shipped model).

    Returns:
        ``(values, ix, iy)``: ``values (N, Ny, Nx)`` of ``score``'s dtype; ``ix, iy
        (N, Ny, Nx)`` int64 0-based arg-max column and row in ``score``.

    Example:
        >>> score = torch.zeros(1, 5, 5, dtype=torch.float64)
        >>> score[0, 2, 3] = 10.0                                  # a child's best cell (x 3, y 2)
        >>> springs = torch.tensor([[1.0, 0.0, 1.0, 0.0]], dtype=torch.float64)
        >>> values, ix, iy = distance_transform(score, springs, torch.tensor([[0, 0]]))
        >>> values[0, 2, 2].item(), ix[0, 2, 2].item(), iy[0, 2, 2].item()   # one cell away: 10 - 1
        (9.0, 3, 2)
    """
    score = check_tensor(score, "score", ["N", "H", "W"], floating=True)
    n, h, w = score.shape
    springs = check_tensor(springs, "springs", [n, 4], floating=True)
    offsets = check_tensor(offsets, "offsets", [n, 2])
    if out_size is None:
        out_size = (h, w)
    if len(out_size) != 2 or min(out_size) < 1:
        raise ValueError(f"out_size: expected (Ny, Nx) with positive sizes, got {out_size}")
    if int(step) != step or step < 1:
        raise ValueError(f"step: expected a positive integer, got {step}")
    ny, nx = int(out_size[0]), int(out_size[1])
    springs = springs.to(score.dtype)
    offsets = offsets.round().long()
    # pass along x for every row: (N, H, Nx)
    tx, ax = _dt1d_full(score, springs[:, 0], springs[:, 1], offsets[:, 0], nx, int(step))
    # pass along y for every output column: (N, Nx, H) -> (N, Nx, Ny)
    ty, ay = _dt1d_full(tx.transpose(1, 2), springs[:, 2], springs[:, 3], offsets[:, 1], ny, int(step))
    values = ty.transpose(1, 2).contiguous()
    iy = ay.transpose(1, 2).contiguous()  # (N, Ny, Nx) row of the winner
    ix = torch.gather(ax, 1, iy)  # column of the winner in its row
    return values, ix, iy
