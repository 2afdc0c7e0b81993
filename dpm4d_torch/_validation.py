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
    "check_new_file",
    "ConfigError",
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


class ConfigError(ValueError):
    """A bad setting or path given by the user (a config key, a command-line argument, an
    output folder), found before any work: the entry points print its one-line message and
    exit with status 2, without a traceback."""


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


def check_new_file(path: str | Path, name: str = "--out") -> Path:
    """A file a command is to create: nothing there yet (a user's file is never overwritten)
    and its folder exists. Raises ``ValueError`` naming ``name`` and the path."""
    p = Path(path)
    if p.exists():
        raise ValueError(f"{name}: {p} exists (never overwritten)")
    if not p.parent.is_dir():
        raise ValueError(f"{name}: no such folder: {p.parent}")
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


# --------------------------------------------------------------------------------------
# settings and paths given by the user (config keys, command-line arguments): ConfigError


def setting_int(value: object, key: str, *, minimum: int | None = None, optional: bool = False) -> int | None:
    """An integer setting (not a bool, not a fraction) ``>= minimum``; ``None`` if ``optional``.

    Raises:
        ConfigError: naming ``key``, the allowed values and the value given.
    """
    import numbers

    if value is None and optional:
        return None
    allowed = "an integer" + (f" >= {minimum}" if minimum is not None else "") + (" or null" if optional else "")
    if isinstance(value, bool) or not (isinstance(value, numbers.Integral) or (isinstance(value, float) and value.is_integer())):
        raise ConfigError(f"{key}: expected {allowed}, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ConfigError(f"{key}: expected {allowed}, got {value}")
    return value


def setting_number(
    value: object, key: str, *, low: float | None = None, high: float | None = None,
    low_open: bool = False, high_open: bool = False, optional: bool = False,
) -> float | None:
    """A finite real setting in ``[low, high]`` (``low_open`` / ``high_open`` exclude the ends);
    ``None`` if ``optional``. NaN and infinity are refused.

    Raises:
        ConfigError: naming ``key``, the allowed range and the value given.
    """
    import math
    import numbers

    if value is None and optional:
        return None
    lo = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
    hi = "" if high is None else f"{'<' if high_open else '<='} {high:g}"
    rng = " and ".join(x for x in (lo, hi) if x)
    allowed = "a finite number" + (f" {rng}" if rng else "") + (" or null" if optional else "")
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise ConfigError(f"{key}: expected {allowed}, got {value!r}")
    v = float(value)
    if (low is not None and (v < low or (low_open and v == low))) or (high is not None and (v > high or (high_open and v == high))):
        raise ConfigError(f"{key}: expected {allowed}, got {value!r}")
    return v


def setting_choice(value: object, key: str, allowed: Iterable[object]) -> object:
    """A setting that must be one of ``allowed``."""
    allowed = tuple(allowed)
    if isinstance(value, bool) and not any(isinstance(a, bool) for a in allowed) or value not in allowed:
        raise ConfigError(f"{key}: expected one of {', '.join(repr(a) for a in allowed)}, got {value!r}")
    return value


def setting_bool(value: object, key: str, *, optional: bool = False) -> bool | None:
    """A true / false setting (``None`` if ``optional``)."""
    if value is None and optional:
        return None
    if not isinstance(value, bool):
        raise ConfigError(f"{key}: expected true or false{' or null' if optional else ''}, got {value!r}")
    return value


def setting_device(value: object, key: str) -> str:
    """A torch device name that this machine has: ``cpu``, ``auto``, ``cuda``, ``cuda:N``, ``mps``."""
    s = str(value)
    if s in ("cpu", "auto"):
        return s
    try:
        dev = torch.device(s)
    except (RuntimeError, TypeError):
        raise ConfigError(f"{key}: expected cpu, auto, cuda or cuda:N, got {value!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"{key}: {s} was asked for, but CUDA is not available here (torch.cuda.is_available() is "
                              "False); use cpu, or auto (cuda when there is one)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"{key}: {s} was asked for, but this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise ConfigError(f"{key}: mps was asked for, but it is not available here; use cpu or auto")
    elif dev.type != "cpu":
        raise ConfigError(f"{key}: expected cpu, auto, cuda or cuda:N, got {value!r}")
    return s


def resolve_device(value: object, key: str) -> torch.device:
    """The ``torch.device`` of a device setting (:func:`setting_device`'s checks first, so that a
    bad name, or ``cuda`` on a machine without CUDA, is a ``ConfigError`` naming ``key`` before
    any work); ``auto`` is ``cuda`` where CUDA is available, else ``cpu``.

    Example:
        >>> resolve_device("cpu", "--device")
        device(type='cpu')
    """
    s = setting_device(value, key)
    if s == "auto":
        s = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(s)


def _nearest_existing(p: Path) -> Path:
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def _writable_dir(d: Path) -> bool:
    """Whether files can be made in ``d``: ``os.access`` and, as it says yes to root on a
    read-only place (sysfs, a read-only mount), an anonymous temp file made and dropped."""
    import os
    import tempfile

    if not (d.is_dir() and os.access(d, os.W_OK | os.X_OK)):
        return False
    try:
        with tempfile.TemporaryFile(dir=d):
            pass
    except OSError:
        return False
    return True


def check_output_dir(path: str | Path, key: str) -> Path:
    """A folder outputs will be written into: an existing writable folder, or one that can be
    made (its nearest existing parent is a writable folder). Nothing is created.

    Raises:
        ConfigError: ``path`` is a file, or the folder (its parent) is not writable.
    """
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{key}: {p} is a file, not a folder")
    q = _nearest_existing(p)
    if not q.is_dir():
        raise ConfigError(f"{key}: {p} cannot be made: {q} is a file")
    if not _writable_dir(q):
        what = "the folder" if q == p else f"its parent {q}"
        raise ConfigError(f"{key}: cannot write to {p}: {what} is not writable")
    return p


def check_output_file(path: str | Path, key: str) -> Path:
    """A file that will be written: not a folder; its folder exists (or can be made) and is
    writable; an existing file is writable.

    Raises:
        ConfigError: naming ``key`` and the path.
    """
    import os

    p = Path(path).expanduser()
    if p.is_dir():
        raise ConfigError(f"{key}: {p} is a folder; give a file name (e.g. {p / 'out.json'})")
    if str(path).endswith(("/", os.sep)):
        raise ConfigError(f"{key}: {path} names a folder; give a file name")
    check_output_dir(p.parent, key)
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{key}: cannot write to {p}: the file is read-only")
    return p


#: The depth readings of people in a room: a depth map whose median valid reading (mm) is
#: outside this range is in another unit (Kinect-type sensors read about 0.4-8 m).
DEPTH_MEDIAN_MM = (300.0, 10000.0)


def check_depth_units(depth_mm, name: str, *, scale: float = 1.0, raw_max: float | None = None,
                      flag: str = "--depth-scale") -> float:
    """Refuse a depth map that is not in millimetres, naming the likely unit.

    Args:
        depth_mm: ``(..., H, W)`` depth after scaling (numpy array or tensor), 0 = no reading.
        name: what to name in the error (the file).
        scale: the mm per stored unit that was applied (said in the error).
        raw_max: the largest value as stored (before scaling), for the 8-bit hint.
        flag: the option that sets the scale.

    Returns:
        the median valid reading in mm.

    Raises:
        ValueError: no valid reading, or a median outside :data:`DEPTH_MEDIAN_MM`.
    """
    import numpy as np

    d = depth_mm.detach().cpu().numpy() if isinstance(depth_mm, torch.Tensor) else np.asarray(depth_mm)
    valid = d[np.isfinite(d) & (d > 0)]
    if valid.size == 0:
        raise ValueError(f"{name}: no depth reading (every pixel is 0 or not a number)")
    med = float(np.median(valid))
    lo, hi = DEPTH_MEDIAN_MM
    if lo <= med <= hi:
        return med
    scaled = f" after {flag} {scale:g}" if scale != 1.0 else ""
    head = (f"{name}: the median depth reading is {med:g}{scaled}, expected millimetres ({lo:g}-{hi:g} for a "
            f"person in a room)")
    if med < lo:
        hints = []
        if raw_max is not None and raw_max <= 255:
            hints.append(f"8-bit depth as Cornell's CAD-60 tool writes it (mm = value x 20000/255: {flag} {20000 / 255:.4f})")
        if med * 1000 / scale >= lo * 0.5 and med < 20 * scale:
            hints.append(f"metres ({flag} {1000 * scale:g})")
        if 10 * med >= lo * 0.5 and 10 * med <= hi:
            hints.append(f"centimetres ({flag} {10 * scale:g})")
        why = "; it looks like " + " or ".join(hints) if hints else f"; give {flag} (mm per stored unit)"
    else:
        hints = [f"tenths of a millimetre ({flag} {0.1 * scale:g})"] if med / 10 <= hi else []
        if med / 1000 >= lo * 0.5:
            hints.append(f"micrometres ({flag} {0.001 * scale:g})")
        why = "; it looks like " + " or ".join(hints) if hints else f"; give {flag} (mm per stored unit)"
    raise ValueError(head + why)
