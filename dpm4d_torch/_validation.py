"""Input validation for the public boundary of the package.

Every public function checks its arguments here, in its first lines, and the private
implementation below it does no checking (the kornia pattern). Errors are ``ValueError``
(or ``TypeError`` for a wrong Python type) and always name the argument, what was expected
and what was given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Sequence

import torch

__all__ = [
    "broadcast_shape",
    "check_tensor",
    "check_image",
    "check_depth",
    "check_finite",
    "check_positive",
    "check_in",
    "check_file",
    "check_last_dim",
    "check_transform",
    "check_dh_table",
    "check_tensor_list",
]


def _shape_str(shape: Sequence[int]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def check_tensor(
    x: object,
    name: str,
    dims: Sequence[str | int] | None = None,
    *,
    floating: bool | None = None,
    dtypes: Iterable[torch.dtype] | None = None,
    nonempty: bool = True,
) -> torch.Tensor:
    """Check that ``x`` is a tensor of the named shape and return it.

    Args:
        x: the value to check.
        name: the argument's name, used in the error message.
        dims: the expected shape, one entry per dimension: a string names a free
            dimension (e.g. ``["B", "C", "H", "W"]``), an int fixes its size.
        floating: ``True`` requires a floating dtype, ``False`` an integer/bool one.
        dtypes: if given, the allowed dtypes.
        nonempty: require every dimension to be at least 1.

    Returns:
        ``x`` unchanged.

    Raises:
        TypeError: ``x`` is not a tensor.
        ValueError: wrong rank, size, dtype, or an empty tensor.
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if dims is not None:
        if x.dim() != len(dims):
            raise ValueError(
                f"{name}: expected a tensor of shape ({', '.join(str(d) for d in dims)}) "
                f"({len(dims)} dims), got shape {_shape_str(x.shape)} ({x.dim()} dims)"
            )
        for axis, (want, got) in enumerate(zip(dims, x.shape)):
            if isinstance(want, int) and want != got:
                raise ValueError(
                    f"{name}: dimension {axis} ({want!r} expected) has size {got}; "
                    f"shape {_shape_str(x.shape)}"
                )
    if nonempty and x.numel() == 0:
        raise ValueError(f"{name}: empty tensor of shape {_shape_str(x.shape)}")
    if floating is True and not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    if floating is False and x.is_floating_point():
        raise ValueError(f"{name}: expected an integer tensor, got dtype {x.dtype}")
    if dtypes is not None:
        allowed = tuple(dtypes)
        if x.dtype not in allowed:
            raise ValueError(f"{name}: expected dtype in {allowed}, got {x.dtype}")
    return x


def check_image(
    x: object, name: str = "image", channels: int | Sequence[int] | None = None
) -> torch.Tensor:
    """Check a batch of images: a floating tensor ``(B, C, H, W)``, finite, nonempty.

    Args:
        x: the images.
        name: argument name for errors.
        channels: allowed channel count(s), e.g. ``(1, 3)``.
    """
    x = check_tensor(x, name, ["B", "C", "H", "W"], floating=True)
    if channels is not None:
        allowed = (channels,) if isinstance(channels, int) else tuple(channels)
        if x.shape[1] not in allowed:
            raise ValueError(
                f"{name}: expected C in {allowed} channels, got C = {x.shape[1]} "
                f"(shape {_shape_str(x.shape)})"
            )
    check_finite(x, name)
    return x


def check_depth(x: object, name: str = "depth") -> torch.Tensor:
    """Check a batch of depth maps: floating ``(B, 1, H, W)`` millimetres, finite, >= 0.

    0 means "no reading"; negative or non-finite values are rejected.
    """
    x = check_tensor(x, name, ["B", 1, "H", "W"], floating=True)
    check_finite(x, name)
    if bool((x < 0).any()):
        raise ValueError(f"{name}: depth must be >= 0 millimetres (0 = no reading); found negative values")
    return x


def check_finite(x: torch.Tensor, name: str) -> torch.Tensor:
    """Reject NaN or infinite entries."""
    # a finite sum has no NaN or inf among its terms (one reduction instead of an elementwise
    # test and a reduction, ~1 ms on a frame); an overflowing sum gets the full test
    if x.is_floating_point() and not bool(torch.isfinite(x.sum())) and not bool(torch.isfinite(x).all()):
        n = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name}: contains {n} NaN or infinite values")
    return x


def check_positive(value: float | int, name: str, *, strict: bool = True) -> float | int:
    """Check a positive (or non-negative with ``strict=False``) scalar."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name}: expected a number, got {type(value).__name__}")
    if value != value or (value <= 0 if strict else value < 0):
        raise ValueError(f"{name}: expected a {'positive' if strict else 'non-negative'} number, got {value}")
    return value


def check_in(value: object, name: str, allowed: Iterable[object]) -> object:
    """Check that ``value`` is one of ``allowed``."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ValueError(f"{name}: expected one of {allowed}, got {value!r}")
    return value


def check_file(path: str | Path, name: str = "path") -> Path:
    """Check that ``path`` names an existing regular file and return it as a ``Path``."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{name}: no such file: {p}")
    return p


def check_last_dim(x: object, name: str, size: int, *, floating: bool | None = True) -> torch.Tensor:
    """Check a tensor of shape ``(..., size)`` (any leading dims), finite if floating.

    Used for batches of points ``(..., 3)`` and pixels ``(..., 2)``.
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 1 or x.shape[-1] != size:
        raise ValueError(f"{name}: expected shape (..., {size}), got shape {_shape_str(x.shape)}")
    check_tensor(x, name, floating=floating, nonempty=False)
    check_finite(x, name)
    return x


def check_transform(x: object, name: str) -> torch.Tensor:
    """Check a floating tensor of 4x4 homogeneous transforms ``(..., 4, 4)``, finite."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 2 or tuple(x.shape[-2:]) != (4, 4):
        raise ValueError(f"{name}: expected shape (..., 4, 4), got shape {_shape_str(x.shape)}")
    check_tensor(x, name, floating=True, nonempty=False)
    check_finite(x, name)
    return x


def check_dh_table(x: object, name: str = "dh") -> torch.Tensor:
    """Check a DH table ``(6, 4)`` or ``(B, 6, 4)`` (rows ``[theta_offset, d, a, alpha]``), floating, finite."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() not in (2, 3) or tuple(x.shape[-2:]) != (6, 4):
        raise ValueError(
            f"{name}: expected a DH table of shape (6, 4) or (B, 6, 4) [theta_offset, d, a, alpha], "
            f"got shape {_shape_str(x.shape)}"
        )
    check_tensor(x, name, floating=True)
    check_finite(x, name)
    return x


def check_int(value: object, name: str, *, minimum: int | None = None) -> int:
    """Check a Python/numpy integer (not bool) at least ``minimum`` and return it as ``int``."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ValueError(f"{name}: expected an integer, got {value!r} ({type(value).__name__})")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    return value


def check_image_size(x: torch.Tensor, name: str, min_height: int, min_width: int, why: str = "") -> torch.Tensor:
    """Check that a ``(..., H, W)`` tensor has ``H >= min_height`` and ``W >= min_width``."""
    H, W = x.shape[-2], x.shape[-1]
    if H < min_height or W < min_width:
        extra = f" ({why})" if why else ""
        raise ValueError(
            f"{name}: image of size H x W = {H} x {W} is too small; needs at least "
            f"{min_height} x {min_width}{extra}"
        )
    return x


def check_tensor_list(
    x: object,
    name: str,
    dims: Sequence[str | int],
    *,
    length: int | None = None,
    floating: bool | None = None,
) -> list[torch.Tensor]:
    """Check a per-item list (or tuple) of tensors, each of shape ``dims`` (may be empty).

    Errors name the item, e.g. ``dets[3]: ...``. Returns the items as a list.
    """
    if isinstance(x, torch.Tensor) or not isinstance(x, (list, tuple)):
        raise TypeError(f"{name}: expected a list of tensors, got {type(x).__name__}")
    if length is not None and len(x) != length:
        raise ValueError(f"{name}: expected {length} items (one per image), got {len(x)}")
    return [check_tensor(t, f"{name}[{i}]", dims, floating=floating, nonempty=False) for i, t in enumerate(x)]


def broadcast_shape(a: Sequence[int], b: Sequence[int], name: str, other: str) -> tuple[int, ...]:
    """The broadcast of shapes ``a`` (argument ``name``) and ``b`` (``other``), or a
    ``ValueError`` naming both. (``torch.broadcast_shapes`` costs ~1 ms a call in torch 2.13:
    it goes through the symbolic-shape reference implementation.)"""
    a, b = tuple(int(x) for x in a), tuple(int(x) for x in b)
    n = max(len(a), len(b))
    a, b = (1,) * (n - len(a)) + a, (1,) * (n - len(b)) + b
    out = []
    for x, y in zip(a, b):
        if x != y and x != 1 and y != 1:
            raise ValueError(f"{name}: shape {a} does not broadcast with {other}, shape {b}")
        out.append(y if x == 1 else x)
    return tuple(out)
