"""The reference's ``shiftdt`` and ``detect_fast`` in its own conventions (numpy, 1-based).

- ``shiftdt(score, w1, w2, w3, w4, startx, starty, Nx, Ny, step) -> (M, Ix, Iy)``: the
  generalised distance transform of ``score`` (``Ny_in × Nx_in``), ``M`` of ``Ny × Nx``,
  ``Ix``/``Iy`` the 1-based arg-max column/row (fmp-reference.md "Generalised distance
  transform"); a thin layer over :func:`dpm4d_torch.inference.distance_transform.distance_transform`.
- ``detect_fast(im, model, thresh) -> rows``: every root location scoring ``>= thresh``
  backtracked, one row per detection in the layout of the model's release: v1.4
  ``[x1 y1 x2 y2 type] × P, component, score`` (``5P + 2`` columns), v1.3
  ``[x1 y1 x2 y2] × P, component, score`` (``4P + 2``, no type column); 1-based inclusive
  pixels, 1-based types, component 1; in the reference's row order (level, then column,
  then row), with its single-detection-level quirk; ``(0, kP + 2)`` where nothing scores
  ``>= thresh``. ``im`` is ``H × W × 3`` (0..255).
"""

from __future__ import annotations

import numpy as np
import torch

from dpm4d_torch._validation import check_in, check_tensor
from dpm4d_torch.inference.detect import detect_pyramid
from dpm4d_torch.inference.distance_transform import distance_transform
from dpm4d_torch.model.dpm import MixtureOfParts
from dpm4d_torch.features.backbone import HogBackbone
from dpm4d_torch.features.pyramid import feature_pyramid

__all__ = ["shiftdt", "detect_fast", "rows_from_detections", "model_release"]

_RELEASES = ("v1.4", "v1.3")


def _real_array(x, name: str) -> np.ndarray:
    """``x`` as a float64 array, or ``ValueError`` naming ``name`` (text, objects, complex)."""
    a = np.asarray(x)
    if a.dtype == object or np.iscomplexobj(a) or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name}: expected real numbers, got an array of dtype {a.dtype}")
    return a.astype(np.float64, copy=False)


def _real_number(x, name: str) -> float:
    a = _real_array(x, name)
    if a.size != 1:
        raise ValueError(f"{name}: expected one number, got shape {a.shape}")
    return float(a.ravel()[0])


def shiftdt(score, w1, w2, w3, w4, startx, starty, Nx, Ny, step):
    """Reference ``shiftdt``: see the module docstring. Returns float64 ``M`` and float64
    ``Ix, Iy`` holding 1-based integers (as the oracle stores them)."""
    s = _real_array(score, "score")
    if s.ndim != 2 or s.size == 0:
        raise ValueError(f"score: expected a non-empty 2-D map, got shape {s.shape}")
    if np.isnan(s).any():
        raise ValueError("score: contains NaN (-inf, a forbidden cell, is allowed)")
    for name, v in (("w1", w1), ("w2", w2), ("w3", w3), ("w4", w4)):
        if not np.isfinite(_real_number(v, name)):
            raise ValueError(f"{name}: expected a finite spring weight, got {v}")
    for name, v in (("startx", startx), ("starty", starty), ("Nx", Nx), ("Ny", Ny), ("step", step)):
        f = _real_number(v, name)
        if not np.isfinite(f) or f != round(f):
            raise ValueError(f"{name}: expected an integer, got {v}")
    st = torch.from_numpy(np.ascontiguousarray(s))[None]
    w = torch.tensor([[w1, w2, w3, w4]], dtype=torch.float64)
    off = torch.tensor([[int(startx) - 1, int(starty) - 1]])
    m, ix, iy = distance_transform(st, w, off, (int(Ny), int(Nx)), int(step))
    return m[0].numpy(), ix[0].numpy().astype(np.float64) + 1, iy[0].numpy().astype(np.float64) + 1


def model_release(model) -> str:
    """``"v1.3"`` for a model read from a v1.3 ``.mat`` (``meta["format"]``), else ``"v1.4"``
    (the rule of :class:`dpm4d_torch.model.dpm.DPMPoseEstimator`'s ``nms_variant``)."""
    return "v1.3" if str(getattr(model, "meta", {}).get("format", "")).endswith("v1.3") else "v1.4"


def rows_from_detections(det, release: str = "v1.4", num_parts: int | None = None) -> np.ndarray:
    """Reference rows from a :class:`dpm4d_torch.inference.detect.RawDetections`.

    Args:
        det: the detections of one image.
        release: ``"v1.4"``: ``(D, 5P + 2)`` rows ``[x1 y1 x2 y2 type] × P, 1, score``;
            ``"v1.3"``: ``(D, 4P + 2)`` rows ``[x1 y1 x2 y2] × P, 1, score``.
        num_parts: P, needed only where ``det`` is empty and its tensors do not say it.

    Returns:
        float64 rows, 1-based inclusive pixel boxes and 1-based types.
    """
    check_in(release, "release", _RELEASES)
    d = len(det)
    boxes = det.boxes.detach().double().cpu().numpy()
    if num_parts is None:
        if boxes.ndim != 3:
            raise ValueError(f"det.boxes: expected (D, P, 4), got shape {boxes.shape}; pass num_parts")
        num_parts = boxes.shape[1]
    boxes = boxes.reshape(d, num_parts, 4) + 1.0
    if release == "v1.4":
        types = det.types.cpu().numpy().astype(np.float64).reshape(d, num_parts, 1) + 1.0
        boxes = np.concatenate([boxes, types], axis=-1)
    parts = boxes.reshape(d, boxes.shape[1] * boxes.shape[2])
    scores = det.scores.detach().double().cpu().numpy().reshape(d, 1)
    return np.concatenate([parts, np.ones((d, 1)), scores], axis=1)


def detect_fast(im, model, thresh: float, *, dtype=torch.float64, radius: int | None = 6) -> np.ndarray:
    """Reference ``detect_fast(im, model, thresh)``: rows of every detection (see module).

    Args:
        im: ``H × W × 3`` image (uint8 or float, 0..255), or ``H × W`` grey (replicated).
        model: a :class:`dpm4d_torch.model.dpm.MixtureOfParts` (e.g. from ``load_model``).
        thresh: root score threshold (``-inf`` keeps every root location).
        dtype: computation dtype (float64 reproduces the reference).
        radius: distance-transform window before its exactness certificate.

    Returns:
        float64 rows, ``(D, 5P + 2)`` for a v1.4 model, ``(D, 4P + 2)`` for a v1.3 one
        (:func:`model_release`), ``D = 0`` where no root location scores ``>= thresh``.
    """
    if not isinstance(model, MixtureOfParts):
        raise ValueError(f"model: expected a MixtureOfParts (e.g. from load_model), got {type(model).__name__}")
    t = _real_number(thresh, "thresh")
    if np.isnan(t):
        raise ValueError("thresh: expected a number (-inf keeps every root location), got nan")
    a = _real_array(im, "im")
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"im: expected an H x W x 3 image, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"im: contains {int((~np.isfinite(a)).sum())} NaN or infinite values")
    rgb = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)).permute(2, 0, 1)[None].to(dtype).contiguous()
    check_tensor(rgb, "im", [1, 3, "H", "W"], floating=True)
    with torch.no_grad():
        pyr = feature_pyramid(HogBackbone(model.sbin), rgb, interval=model.interval, pad=model.pad)
        mdl = model if model.filters.dtype == dtype else _cast(model, dtype)
        det = detect_pyramid(
            mdl, pyr.levels, pyr.scales, pyr.padx, pyr.pady, t, radius=radius, drop_single_level=True
        )[0]
    return rows_from_detections(det, model_release(model), model.num_parts)


def _cast(model, dtype):
    import copy

    m = copy.deepcopy(model)
    return m.to(dtype)
