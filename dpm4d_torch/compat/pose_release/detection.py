"""The reference's ``shiftdt`` and ``detect_fast`` in its own conventions (numpy, 1-based).

- ``shiftdt(score, w1, w2, w3, w4, startx, starty, Nx, Ny, step) -> (M, Ix, Iy)``: the
  generalised distance transform of ``score`` (``Ny_in × Nx_in``), ``M`` of ``Ny × Nx``,
  ``Ix``/``Iy`` the 1-based arg-max column/row (fmp-reference.md "Generalised distance
  transform"); a thin layer over :func:`dpm4d_torch.inference.distance_transform.distance_transform`.
- ``detect_fast(im, model, thresh) -> rows``: every root location scoring ``>= thresh``
  backtracked, one row per detection in the reference's layout
  ``[x1 y1 x2 y2 type] × P, component, score`` (1-based inclusive pixels, 1-based types,
  component 1), in the reference's row order (level, then column, then row), with its
  single-detection-level quirk. ``im`` is ``H × W × 3`` (0..255).
"""

from __future__ import annotations

import numpy as np
import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.inference.detect import detect_pyramid
from dpm4d_torch.inference.distance_transform import distance_transform

__all__ = ["shiftdt", "detect_fast", "rows_from_detections"]


def shiftdt(score, w1, w2, w3, w4, startx, starty, Nx, Ny, step):
    """Reference ``shiftdt``: see the module docstring. Returns float64 ``M`` and float64
    ``Ix, Iy`` holding 1-based integers (as the oracle stores them)."""
    s = np.asarray(score, dtype=np.float64)
    if s.ndim != 2 or s.size == 0:
        raise ValueError(f"score: expected a non-empty 2-D map, got shape {s.shape}")
    for name, v in (("startx", startx), ("starty", starty), ("Nx", Nx), ("Ny", Ny), ("step", step)):
        if float(v) != round(float(v)):
            raise ValueError(f"{name}: expected an integer, got {v}")
    st = torch.from_numpy(np.ascontiguousarray(s))[None]
    w = torch.tensor([[w1, w2, w3, w4]], dtype=torch.float64)
    off = torch.tensor([[int(startx) - 1, int(starty) - 1]])
    m, ix, iy = distance_transform(st, w, off, (int(Ny), int(Nx)), int(step))
    return m[0].numpy(), ix[0].numpy().astype(np.float64) + 1, iy[0].numpy().astype(np.float64) + 1


def rows_from_detections(det) -> np.ndarray:
    """Reference rows ``(D, 5P + 2)`` from a :class:`dpm4d_torch.inference.detect.RawDetections`."""
    d = len(det)
    boxes = det.boxes.detach().double().cpu().numpy() + 1.0
    types = det.types.cpu().numpy().astype(np.float64)[..., None] + 1.0
    parts = np.concatenate([boxes, types], axis=-1).reshape(d, -1)
    return np.concatenate(
        [parts, np.ones((d, 1)), det.scores.detach().double().cpu().numpy()[:, None]], axis=1
    )


def detect_fast(im, model, thresh: float, *, dtype=torch.float64, radius: int | None = 6) -> np.ndarray:
    """Reference ``detect_fast(im, model, thresh)``: rows of every detection (see module).

    Args:
        im: ``H × W × 3`` image (uint8 or float, 0..255), or ``H × W`` grey (replicated).
        model: a :class:`dpm4d_torch.model.dpm.MixtureOfParts` (e.g. from ``load_model``).
        thresh: root score threshold (``-inf`` keeps every root location).
        dtype: computation dtype (float64 reproduces the reference).
        radius: distance-transform window before its exactness certificate.

    Returns:
        ``(D, 5P + 2)`` float64 rows.
    """
    from dpm4d_torch.features.backbone import HogBackbone
    from dpm4d_torch.features.pyramid import feature_pyramid

    a = np.asarray(im)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"im: expected an H x W x 3 image, got shape {a.shape}")
    rgb = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)).permute(2, 0, 1)[None].to(dtype).contiguous()
    check_tensor(rgb, "im", [1, 3, "H", "W"], floating=True)
    with torch.no_grad():
        pyr = feature_pyramid(HogBackbone(model.sbin), rgb, interval=model.interval, pad=model.pad)
        mdl = model if model.filters.dtype == dtype else _cast(model, dtype)
        det = detect_pyramid(
            mdl, pyr.levels, pyr.scales, pyr.padx, pyr.pady, float(thresh), radius=radius, drop_single_level=True
        )[0]
    return rows_from_detections(det)


def _cast(model, dtype):
    import copy

    m = copy.deepcopy(model)
    return m.to(dtype)
