"""The reference's feature functions with its conventions: numpy, H × W × C float64 images.

Thin adapters over :mod:`dpm4d_torch.features` (the torch core): ``features(im, sbin)``,
``resize(im, scale)``, ``reduce(im)``, ``featpyramid(im, model)``. Images are ``H × W × C``
arrays (any real dtype; converted to float64, as the reference's ``double(im)``); results
are float64 numpy arrays in the same layout, matching the reference's arrays exactly
(see ``tests/compat/test_features.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from dpm4d_torch.features import resample as _rs
from dpm4d_torch.features.backbone import HogBackbone
from dpm4d_torch.features.hog import hog
from dpm4d_torch.features.pyramid import feature_pyramid
from dpm4d_torch.model.dpm import MixtureOfParts

__all__ = ["features", "resize", "reduce", "featpyramid"]


def _to_tensor(im: Any, name: str = "im", channels: tuple[int, ...] | None = None) -> torch.Tensor:
    """``H × W`` or ``H × W × C`` real array -> ``(1, C, H, W)`` float64 tensor."""
    a = np.asarray(im)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
        raise ValueError(f"{name}: expected a numeric H x W x C array, got dtype {a.dtype}")
    if np.iscomplexobj(a):
        raise ValueError(f"{name}: expected a real array, got dtype {a.dtype}")
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3:
        raise ValueError(f"{name}: expected an H x W x C array (3 dims), got shape {a.shape}")
    if channels is not None and a.shape[2] not in channels:
        raise ValueError(f"{name}: expected C in {channels} channels, got shape {a.shape}")
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64)).permute(2, 0, 1)[None]


def _to_numpy(x: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(x[0].permute(1, 2, 0).detach().cpu().numpy())


def features(im: Any, sbin: int) -> np.ndarray:
    """``features(double(im), sbin)``: the 32-d HOG, ``(C-round(H/sbin) − 2, C-round(W/sbin) − 2, 32)``.

    ``im``: ``H × W × 3`` colour (0..255) or ``H × W`` / ``H × W × 1`` grey (the reference
    replicates grey to 3 channels, which gives the same features).
    """
    return _to_numpy(hog(_to_tensor(im, channels=(1, 3)), sbin))


def resize(im: Any, scale: float) -> np.ndarray:
    """``resize(im, scale)``: area-averaging downscale, ``C-round(H·s) × C-round(W·s) × C``."""
    return _to_numpy(_rs.resize(_to_tensor(im), scale))


def reduce(im: Any) -> np.ndarray:
    """``reduce(im)``: 5-tap ``[1 4 6 4 1]/16`` halving, ``C-round(H/2) × C-round(W/2) × C``."""
    return _to_numpy(_rs.reduce(_to_tensor(im)))


def _field(model: Any, name: str) -> Any:
    if isinstance(model, dict):
        if name not in model:
            raise ValueError(f"model: missing field {name!r} (needs sbin, interval, maxsize)")
        return model[name]
    if not hasattr(model, name):
        raise ValueError(f"model: missing field {name!r} (needs sbin, interval, maxsize)")
    return getattr(model, name)


def _num_field(model: Any, name: str) -> np.ndarray:
    v = np.asarray(_field(model, name))
    if v.dtype == object or np.iscomplexobj(v) or not (np.issubdtype(v.dtype, np.number) or v.dtype == bool):
        raise ValueError(f"model: field {name!r}: expected real numbers, got {v.dtype} {v.tolist()!r:.60}")
    return v.astype(np.float64).ravel()


def _int_field(model: Any, name: str) -> int:
    v = _num_field(model, name)
    if v.size != 1 or not float(v[0]).is_integer():
        raise ValueError(f"model: field {name!r}: expected one integer, got {v.tolist()}")
    return int(v[0])


def featpyramid(im: Any, model: Any) -> tuple[list[np.ndarray], np.ndarray]:
    """``featpyramid(im, model)``: padded HOG levels and their scales.

    Args:
        im: ``H × W × 3`` (or grey) image, 0..255.
        model: a :class:`dpm4d_torch.model.dpm.MixtureOfParts` (what :func:`load_model`
            returns; ``maxsize`` from its ``meta``, else its template size), or anything with
            ``sbin``, ``interval``, ``maxsize`` as attributes or dict keys (a scipy
            ``mat_struct`` of a published model works); ``maxsize`` a scalar or
            ``[maxsize_y maxsize_x]``; pad = ``max(maxsize − 2, 0)`` cells per axis.

    Returns:
        ``(feat, scale)``: a list of ``(h_l, w_l, 32)`` float64 levels, each padded by
        ``pad + 1`` cells with the truncation feature (32nd) set to 1 there, and ``scale``
        ``(L,)`` float64 image pixels per cell (``pyra.scale``). ``pyra.padx = pyra.pady = pad``.
    """
    if isinstance(model, MixtureOfParts):
        # load_model's model: the .mat's maxsize is the template size (checked at load)
        sbin, interval = model.sbin, model.interval
        ms = np.asarray(model.meta.get("maxsize", [model.filter_size] * 2), dtype=np.float64).ravel()
    else:
        sbin = _int_field(model, "sbin")
        interval = _int_field(model, "interval")
        ms = _num_field(model, "maxsize")
    if ms.size not in (1, 2) or not all(float(m).is_integer() for m in ms):
        raise ValueError(f"model: field 'maxsize': expected 1 or 2 integers, got {ms.tolist()}")
    my, mx = (int(ms[0]), int(ms[0])) if ms.size == 1 else (int(ms[0]), int(ms[1]))
    pad = (max(my - 2, 0), max(mx - 2, 0))
    rgb = _to_tensor(im, channels=(1, 3))
    if not bool(torch.isfinite(rgb).all()):
        raise ValueError("im: contains NaN or infinite values")
    if rgb.shape[1] == 1:
        rgb = rgb.expand(-1, 3, -1, -1).contiguous()
    pyr = feature_pyramid(HogBackbone(sbin), rgb, interval=interval, pad=pad)
    return [_to_numpy(f) for f in pyr.levels], pyr.scales.numpy().copy()
