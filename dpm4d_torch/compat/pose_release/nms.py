"""``nms`` in the pose-release conventions: detection rows in, kept rows out (1-based).

A thin adapter over :func:`dpm4d_torch.inference.nms.nms`.
"""

from __future__ import annotations

import numpy as np
import torch

from dpm4d_torch._validation import check_in, check_positive
from dpm4d_torch.inference.nms import VARIANT_CAPS
from dpm4d_torch.inference.nms import nms as _torch_nms

__all__ = ["nms", "split_rows"]

_COLS_PER_PART = {"v1.4": 5, "v1.3": 4}


def split_rows(rows: np.ndarray, variant: str = "v1.4") -> tuple[np.ndarray, np.ndarray]:
    """Split reference detection rows into part boxes and scores.

    Args:
        rows: ``(N, k·P + 2)`` float; per part ``x1 y1 x2 y2 type`` (``k = 5``, v1.4) or
            ``x1 y1 x2 y2`` (``k = 4``, v1.3), then component, then score; 1-based
            inclusive pixel boxes as ``detect_fast`` returns them.
        variant: ``"v1.4"`` or ``"v1.3"``.

    Returns:
        ``boxes (N, P, 4)`` and ``scores (N,)``, float64, coordinates unchanged (1-based).
    """
    check_in(variant, "variant", tuple(_COLS_PER_PART))
    a = np.asarray(rows, dtype=np.float64)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 0)
    if a.ndim != 2:
        raise ValueError(f"rows: expected a 2-D array (N, {_COLS_PER_PART[variant]}*P + 2), got shape {a.shape}")
    k = _COLS_PER_PART[variant]
    if a.shape[0] == 0:
        return np.zeros((0, 0, 4)), np.zeros((0,))
    if a.shape[1] < k + 2 or (a.shape[1] - 2) % k != 0:
        raise ValueError(
            f"rows: {variant} rows have {k} numbers per part then component and score "
            f"({k}*P + 2 columns); got {a.shape[1]} columns"
        )
    if not np.isfinite(a).all():
        raise ValueError("rows: contains NaN or infinite values")
    p = (a.shape[1] - 2) // k
    boxes = a[:, : k * p].reshape(a.shape[0], p, k)[:, :, :4]
    return np.ascontiguousarray(boxes), a[:, -1].copy()


def nms(rows: np.ndarray, overlap: float, variant: str = "v1.4") -> np.ndarray:
    """Non-maximum suppression of reference detection rows (pose-release ``nms``).

    Args:
        rows: ``(N, k·P + 2)`` rows as ``detect_fast`` returns them (see :func:`split_rows`).
        overlap: suppression threshold (the demo passes 0.1).
        variant: ``"v1.4"`` (max part overlap over the other row's part areas) or ``"v1.3"``
            (parts plus enclosing box, over the picked row's areas).

    Returns:
        ``(K, k·P + 2)`` the kept rows, in pick order (best first), values unchanged.
    """
    check_in(variant, "variant", tuple(VARIANT_CAPS))
    check_positive(overlap, "overlap", strict=False)
    a = np.asarray(rows, dtype=np.float64)
    boxes, scores = split_rows(a, variant)
    if boxes.shape[0] == 0:
        return a.reshape(0, a.shape[1] if a.ndim == 2 else 0)
    # the reference's 1-based numbers go in unchanged (the overlaps use differences only)
    keep = _torch_nms(torch.from_numpy(boxes), torch.from_numpy(scores), float(overlap), variant)
    return a[keep.numpy()]
