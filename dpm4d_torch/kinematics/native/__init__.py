"""The lifting step's per-sphere evidence cost and torso collision test as small C kernels for CPU tensors.

:func:`dpm4d_torch.kinematics.lifting.sphere_evidence_cost` scores some 40,000 spheres per
frame (four limbs x 650 candidates x 13-17 spheres) with about forty tensor operations, each a
pass through memory; ``sphere_cost.c`` does the same float operations in one pass per sphere
(no fast-math, ``-ffp-contract=off``). Only ``exp`` is the C library's, which can differ from
torch's in the last bit of the on-surface reward: the tests compare the two to 1e-6.

Built and loaded like ``dpm4d_torch.inference.native`` (``dpm4d_torch._c_kernels``: compiled
once per machine into ``$DPM4D_CACHE``, ctypes); ``DPM4D_NATIVE=0`` or :func:`use_native`
``(False)`` turns it off, and where no compiler works the tensor code runs.
"""

from __future__ import annotations

import ctypes

import torch

from dpm4d_torch import _c_kernels

__all__ = ["native_enabled", "use_native", "sphere_cost", "penetration"]

_SOURCES = _c_kernels.sources("sphere_cost")
_state: dict = {"enabled": None, "lib": None, "failed": False}


def use_native(enabled: bool | None) -> None:
    """Switch the C kernel on or off for this process (``None``: back to ``DPM4D_NATIVE``)."""
    _state["enabled"] = None if enabled is None else bool(enabled)


def native_enabled() -> bool:
    """Whether the lifting tries the C kernel (and it has not failed to build)."""
    return _c_kernels.enabled(_state)


def _declare(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for suf in ("f32", "f64"):
        fn = getattr(lib, f"sphere_cost_{suf}")
        fn.argtypes = [ptr, ptr, i64, i64, ptr, ptr, i64, i64, ptr, ptr, ptr, ptr]
        fn.restype = ctypes.c_int
        fn = getattr(lib, f"penetration_{suf}")
        fn.argtypes = [ptr, ptr, i64, i64, i64, ptr, ptr, i64, ctypes.c_double, ptr]
        fn.restype = ctypes.c_int


def _lib() -> ctypes.CDLL | None:
    return _c_kernels.load(_state, "sphere_cost", _SOURCES, _declare, "sphere-cost kernel")


def _usable(*tensors: torch.Tensor) -> ctypes.CDLL | None:
    """The library where the kernel can take these tensors (enabled and built, all CPU and of
    one dtype, float32 or float64, none needing a gradient: the kernel has no backward, the
    tensor code does), else None."""
    dt = tensors[0].dtype
    if dt not in (torch.float32, torch.float64) or not native_enabled():
        return None
    if any(t.dtype != dt or t.device.type != "cpu" for t in tensors):
        return None
    if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
        return None
    return _lib()


def sphere_cost(centres: torch.Tensor, radii: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor | None,
                camera, constants: tuple, hidden: torch.Tensor | None) -> torch.Tensor | None:
    """Per-sphere costs ``(B, K, S)`` of ``centres (B, K, S, 3)`` mm, ``radii (B, K, S)`` mm over
    ``depth (B, 1, H, W)`` mm (``mask`` bool foreground of its shape or None; ``hidden (B, K, S)``
    bool or None) with the pinhole ``camera``'s ``fx, fy, cx, cy`` and ``constants`` = (free_cap,
    free_scale, occluded_weight, occluded_free, surface_bonus, tolerance, hole_cost,
    background_cost); None where the kernel does not apply (see :func:`_usable`)."""
    lib = _usable(centres, radii, depth)
    if lib is None:
        return None
    dt = centres.dtype
    B, K, S, _ = centres.shape
    H, W = depth.shape[-2:]
    c = centres.contiguous()
    r = radii.contiguous()
    d = depth.contiguous()
    m = None if mask is None else mask.contiguous().view(torch.uint8)
    h = None if hidden is None else hidden.contiguous().view(torch.uint8)
    cam = torch.tensor([float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)], dtype=torch.float64)
    st = torch.tensor([float(x) for x in constants], dtype=torch.float64)
    out = torch.empty((B, K, S), dtype=dt)
    fn = lib.sphere_cost_f32 if dt == torch.float32 else lib.sphere_cost_f64
    fn(c.data_ptr(), r.data_ptr(), B, K * S, d.data_ptr(), None if m is None else m.data_ptr(), H, W,
       cam.data_ptr(), st.data_ptr(), None if h is None else h.data_ptr(), out.data_ptr())
    return out


def penetration(centres: torch.Tensor, radii: torch.Tensor, torso_c: torch.Tensor, torso_r: torch.Tensor,
                margin: float) -> torch.Tensor | None:
    """``(B, K)`` the collision cost of ``lifting._penetration``: spheres ``centres (B, K, S, 3)``,
    ``radii (B, K, S)`` mm against the torso's ``torso_c (B, T, 3)``, ``torso_r (B, T)``; None
    where the kernel does not apply (see :func:`_usable`)."""
    lib = _usable(centres, radii, torso_c, torso_r)
    if lib is None:
        return None
    dt = centres.dtype
    B, K, S, _ = centres.shape
    c, r = centres.contiguous(), radii.contiguous()
    tc, tr = torso_c.contiguous(), torso_r.contiguous()
    out = torch.empty((B, K), dtype=dt)
    fn = lib.penetration_f32 if dt == torch.float32 else lib.penetration_f64
    fn(c.data_ptr(), r.data_ptr(), B, K, S, tc.data_ptr(), tr.data_ptr(), tc.shape[1], float(margin), out.data_ptr())
    return out
