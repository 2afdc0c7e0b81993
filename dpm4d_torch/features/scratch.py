"""Per-thread scratch memory of the feature pyramids, reused from call to call.

The large temporaries of a pyramid (canvases, orientation bins, vote indices, histograms,
the exact resampling passes) would otherwise be fresh allocations each time, whose page
mapping costs as much as the work on them. Nothing returned to a caller lives here. Each
user keeps its own objects under its own key (HOG's atlas and the resampling never share a
buffer); :func:`clear_scratch` releases them all.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable

import torch

__all__ = ["Workspace", "thread_local", "clear_scratch"]

_TLS = threading.local()


class Workspace:
    """Reusable scratch buffers by name (band-by-band kernels reuse them instead of allocating).

    ``get(name, shape, dtype)`` returns a contiguous tensor of that shape, a view of the first
    elements of one flat buffer per name that grows as needed. Values are not preserved.
    The views are kept too (the band loops ask for the same few shapes over and over; making
    a view costs more than the lookup), so callers must not resize what they get.

    Example:
        >>> ws = Workspace()
        >>> a = ws.get("bins", (2, 3), torch.float64, torch.device("cpu"))
        >>> b = ws.get("bins", (6,), torch.float64, torch.device("cpu"))
        >>> a.shape, b.data_ptr() == a.data_ptr()
        (torch.Size([2, 3]), True)
    """

    _MAX_VIEWS = 512

    def __init__(self) -> None:
        self._bufs: dict = {}
        self._views: dict = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        vkey = (name, tuple(shape), dtype, device)
        v = self._views.get(vkey)
        if v is not None:
            return v
        n = math.prod(shape)
        key = (name, dtype, device)
        buf = self._bufs.get(key)
        if buf is None or buf.numel() < n:
            buf = torch.empty(max(n, 1), dtype=dtype, device=device)
            self._bufs[key] = buf
            # views of the replaced buffer would keep it alive
            self._views = {k: t for k, t in self._views.items() if k[0] != name or k[2] != dtype or k[3] != device}
        if len(self._views) >= self._MAX_VIEWS:
            self._views.clear()
        v = self._views[vkey] = buf[:n].view(shape)
        return v


def thread_local(key: str, factory: Callable[[], Any]) -> Any:
    """This thread's scratch object ``key``, made by ``factory()`` on first use.

    Example:
        >>> ws = thread_local("example", Workspace)
        >>> ws is thread_local("example", Workspace)
        True
    """
    d = _TLS.__dict__
    obj = d.get(key)
    if obj is None:
        obj = d[key] = factory()
    return obj


def clear_scratch() -> None:
    """Release this thread's reusable scratch memory of the feature pyramids (HOG and resampling).

    Example:
        >>> _ = thread_local("example", Workspace)
        >>> clear_scratch()
        >>> "example" in _TLS.__dict__
        False
    """
    _TLS.__dict__.clear()
