"""``nms`` in the pose-release conventions: detection rows in, kept rows out (1-based).

A thin adapter over :func:`dpm4d_torch.inference.nms.nms`.
"""

from __future__ import annotations

import numpy as np
import torch

from dpm4d_torch._validation import check_in, check_int, check_positive
from dpm4d_torch.inference.nms import VARIANT_CAPS
from dpm4d_torch.inference.nms import nms as _torch_nms

__all__ = ["nms", "split_rows", "row_layout"]

_COLS_PER_PART = {"v1.4": 5, "v1.3": 4}


def _rows_array(rows) -> np.ndarray:
    a = np.asarray(rows)
    if a.dtype == object or np.iscomplexobj(a) or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"rows: expected real numbers, got an array of dtype {a.dtype}")
    return a.astype(np.float64, copy=False)


def row_layout(columns: int, variant: str = "v1.4", parts: int | None = None) -> tuple[int, int]:
    """``(k, P)``: numbers per part and parts of reference rows with ``columns`` columns.

    Rows are ``k·P + 2`` wide: ``k = 5`` (v1.4's ``x1 y1 x2 y2 type``) or ``k = 4`` (v1.3's
    ``x1 y1 x2 y2``). Where both fit the count (``columns − 2`` a multiple of 20), ``variant``'s
    own layout is taken unless ``parts`` gives P.
    """
    n = int(columns) - 2
    if parts is not None:
        p = check_int(parts, "parts", minimum=1)
        if n not in (4 * p, 5 * p):
            raise ValueError(f"rows: {p} parts need {4 * p + 2} (v1.3) or {5 * p + 2} (v1.4) columns, got {columns}")
        return n // p, p
    fits = [k for k in (5, 4) if n >= k and n % k == 0]
    if not fits:
        raise ValueError(
            f"rows: expected 5P + 2 columns (v1.4: x1 y1 x2 y2 type per part, then component and score) "
            f"or 4P + 2 (v1.3: x1 y1 x2 y2 per part), got {columns} columns"
        )
    k = _COLS_PER_PART[variant] if len(fits) == 2 else fits[0]
    return k, n // k


def split_rows(rows: np.ndarray, variant: str = "v1.4", *, parts: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Split reference detection rows into part boxes and scores.

    Args:
        rows: ``(N, k·P + 2)`` float; per part ``x1 y1 x2 y2 type`` (``k = 5``, v1.4's
            ``detect_fast``) or ``x1 y1 x2 y2`` (``k = 4``, v1.3's), then component, then
            score; 1-based inclusive pixel boxes as ``detect_fast`` returns them. Either
            layout with either ``variant`` (see :func:`row_layout`).
        variant: ``"v1.4"`` or ``"v1.3"``: whose layout an ambiguous column count means.
        parts: optional P (settles an ambiguous column count).

    Returns:
        ``boxes (N, P, 4)`` and ``scores (N,)``, float64, coordinates unchanged (1-based).
    """
    check_in(variant, "variant", tuple(_COLS_PER_PART))
    a = _rows_array(rows)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 0)
    if a.ndim != 2:
        raise ValueError(f"rows: expected a 2-D array (N, 5P + 2) or (N, 4P + 2), got shape {a.shape}")
    if a.shape[0] == 0:
        if a.shape[1]:
            row_layout(a.shape[1], variant, parts)  # an empty result still has the layout's width
        return np.zeros((0, 0, 4)), np.zeros((0,))
    k, p = row_layout(a.shape[1], variant, parts)
    if not np.isfinite(a).all():
        raise ValueError("rows: contains NaN or infinite values")
    boxes = a[:, : k * p].reshape(a.shape[0], p, k)[:, :, :4]
    return np.ascontiguousarray(boxes), a[:, -1].copy()


def nms(rows: np.ndarray, overlap: float, variant: str = "v1.4", *, parts: int | None = None) -> np.ndarray:
    """Non-maximum suppression of reference detection rows (pose-release ``nms``).

    Args:
        rows: ``(N, k·P + 2)`` rows as ``detect_fast`` returns them, v1.4's ``5P + 2`` or
            v1.3's ``4P + 2`` layout whatever the variant (see :func:`split_rows`).
        overlap: suppression threshold (the demo passes 0.1).
        variant: ``"v1.4"`` (max part overlap over the other row's part areas) or ``"v1.3"``
            (parts plus enclosing box, over the picked row's areas).
        parts: optional P, for a column count that fits both layouts.

    Returns:
        ``(K, k·P + 2)`` the kept rows, in pick order (best first), values unchanged.
    """
    check_in(variant, "variant", tuple(VARIANT_CAPS))
    check_positive(overlap, "overlap", strict=False)
    a = _rows_array(rows)
    boxes, scores = split_rows(a, variant, parts=parts)
    if boxes.shape[0] == 0:
        return a.reshape(0, a.shape[1] if a.ndim == 2 else 0)
    # the reference's 1-based numbers go in unchanged (the overlaps use differences only)
    keep = _torch_nms(torch.from_numpy(boxes), torch.from_numpy(scores), float(overlap), variant)
    return a[keep.numpy()]
