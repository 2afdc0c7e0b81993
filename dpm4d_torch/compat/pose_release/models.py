"""Read and write the published pose-release models (``*_model.mat``, v1.3 and v1.4).

``load_model(path) -> MixtureOfParts`` and ``save_model(model, path)``. Field meanings are
in ``../shared/docs/fmp-reference.md`` ("Model file"). Conversions at this boundary:

- ``filters(i).w`` is ``fs × fs × C`` (H × W × features) → ``filters[i]`` ``(C, fs, fs)``;
- 1-based ids → 0-based indices, id 0 (a forbidden v1.4 pair) → -1;
- v1.4 ``biasid``/``defid`` of a child are 6 × 6 indexed (parent type, child type);
  v1.3 ``defid`` is 1 × 6 (per child type, ``spring_layout = "child_type"``);
- ``parent`` (v1.4) / ``pa`` (v1.3) → 0-based parents (-1 root).

Everything the reference uses survives a load/save round trip exactly: ``filters`` (w, i),
``defs`` (w, i, anchor), ``bias`` (w, i), ``components{1}`` (parent, filterid, biasid,
defid), ``maxsize``, ``interval``, ``sbin``, ``len``, ``thresh`` and ``lb``/``ub``/``parent``
or ``pa``/``obj``, plus ``traintime``; numbers are written as MATLAB doubles.
"""

from __future__ import annotations

import io
import os
import warnings
from pathlib import Path

import numpy as np
import scipy.io as sio
import torch

from dpm4d_torch._validation import check_file
from dpm4d_torch.compat.pose_release._mat5 import check_mat5
from dpm4d_torch.io import atomic_path
from dpm4d_torch.model.dpm import MixtureOfParts, tree_depths

__all__ = ["load_model", "save_model", "model_from_struct"]

_ComplexWarning = getattr(np, "exceptions", np).ComplexWarning  # numpy < 1.25: np.ComplexWarning

_MAX_FILE_BYTES = 1 << 30  # the published models are under 1 MB

_REQUIRED = ("bias", "filters", "defs", "components", "maxsize", "interval", "sbin", "len", "thresh")


#: Scalar fields of ``model``: (kind, bounds). The shipped models have sbin 4/8 and interval
#: 5/10; the bounds only refuse values no pyramid can use (a cell wider than 256 pixels,
#: more than 100 levels per octave).
_SCALARS = {
    "sbin": ("int", 1, 256),
    "interval": ("int", 1, 100),
    "len": ("int", 0, None),
    "thresh": ("real", None, None),
    "lb": ("real", None, None),
    "ub": ("real", None, None),
    "obj": ("real", None, None),
}


class _ModelError(ValueError):
    """A malformed model, already naming its file and field."""


def _err(path, field, msg) -> ValueError:
    return _ModelError(f"{path}: field {field!r}: {msg}")


def _kind(x) -> str:
    a = np.asarray(x) if not hasattr(x, "_fieldnames") else None
    if a is None:
        return "a struct"
    return f"{a.dtype.kind == 'U' and 'text' or a.dtype} of shape {a.shape}"


def _num(x, path, field) -> np.ndarray:
    """``x`` as a real float64 array, or an error naming ``path`` and ``field``."""
    if hasattr(x, "_fieldnames") or isinstance(x, (str, bytes)):
        raise _err(path, field, f"expected real numbers, got {_kind(x)}")
    a = np.asarray(x)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool) or np.iscomplexobj(a):
        raise _err(path, field, f"expected real numbers, got {_kind(x)}")
    return a.astype(np.float64)


def _get(s, name, path, where):
    """Field ``name`` of struct ``s`` (``where`` names it in errors)."""
    if name not in getattr(s, "_fieldnames", ()):
        raise _err(path, where, "missing" if hasattr(s, "_fieldnames") else f"expected a struct, got {_kind(s)}")
    return getattr(s, name)


def _as_list(x):
    if isinstance(x, np.ndarray):
        return list(x.ravel(order="F")) if x.dtype == object else [x]
    return [x]


def _struct_array(x, path, field):
    if isinstance(x, np.ndarray) and x.dtype == object:
        items = list(x.ravel())
        for j, it in enumerate(items):
            if not hasattr(it, "_fieldnames"):
                raise _err(path, f"{field}({j + 1})", f"expected a struct, got {_kind(it)}")
        return items
    if hasattr(x, "_fieldnames"):
        return [x]
    raise _err(path, field, f"expected a struct array, got {_kind(x)}")


def _scalar(m, name, path):
    """Scalar field ``name`` of ``model``, checked against :data:`_SCALARS`."""
    v = _num(_get(m, name, path, name), path, name).ravel()
    if v.size != 1:
        raise _err(path, name, f"expected a scalar, got {v.size} values")
    x = float(v[0])
    kind, lo, hi = _SCALARS[name]
    if not np.isfinite(x):
        raise _err(path, name, f"expected a finite number, got {x}")
    if kind == "int" and x != round(x):
        raise _err(path, name, f"expected an integer, got {x}")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise _err(path, name, f"expected an integer {rng}, got {x:g}")
    return x


def _offset(s, path, where):
    """A ``.i`` field: the 1-based offset in the flat parameter vector (None where empty)."""
    v = _num(_get(s, "i", path, where), path, where).ravel()
    if v.size == 0:
        return None
    if v.size != 1 or not np.isfinite(v[0]) or v[0] != round(v[0]) or v[0] < 1:
        raise _err(path, where, f"expected one positive integer offset, got {v[:3].tolist()}")
    return float(v[0])


def _ids(x, path, field, shape_ok) -> np.ndarray:
    a = _num(x, path, field)
    if a.size and (not np.all(np.isfinite(a)) or np.any(a != np.round(a)) or np.any(a < 0)):
        raise _err(path, field, "expected non-negative integer ids")
    if not shape_ok(a):
        raise _err(path, field, f"unexpected shape {a.shape}")
    return a.astype(np.int64)


def model_from_struct(m, path: str | Path = "<model>", traintime=None) -> MixtureOfParts:
    """Build a :class:`MixtureOfParts` from a loaded ``model`` struct (``squeeze_me=True``,
    ``struct_as_record=False``, ``mat_dtype=True``).

    Raises:
        ValueError: naming ``path`` and the field for a missing field, a value of the wrong
            type or shape, a non-finite or out-of-range scalar (``sbin``, ``interval``,
            ``len``, ``thresh``, ``lb``/``ub``/``obj``; checked first, see ``_SCALARS``) or
            inconsistent ids; anything else that goes wrong reading the struct is reported
            as a malformed model of ``path``.
    """
    try:
        return _model_from_struct(m, path, traintime)
    except _ModelError:
        raise
    except (ValueError, TypeError, AttributeError, IndexError, KeyError) as e:
        raise ValueError(f"{path}: malformed pose-release model ({type(e).__name__}: {e})") from None


def _model_from_struct(m, path, traintime) -> MixtureOfParts:
    if not hasattr(m, "_fieldnames"):
        raise _err(path, "model", f"expected a struct, got {_kind(m)}")
    fields = tuple(getattr(m, "_fieldnames", ()))
    for f in _REQUIRED:
        if f not in fields:
            raise _err(path, f, "missing (not a pose-release model?)")
    if "parent" in fields:
        version, parent_field, extra_fields = "v1.4", "parent", ("lb", "ub")
    elif "pa" in fields:
        version, parent_field, extra_fields = "v1.3", "pa", ("obj",)
    else:
        raise _err(path, "parent", "missing (neither 'parent' (v1.4) nor 'pa' (v1.3))")
    # every scalar first: a bad sbin or interval would otherwise surface only at detection
    scalars = {f: _scalar(m, f, path) for f in ("sbin", "interval", "len", "thresh") + extra_fields if f in fields}
    filt = _struct_array(m.filters, path, "filters")
    if not filt:
        raise _err(path, "filters", "no filters")
    fw, fi = [], []
    for j, f in enumerate(filt):
        w = _num(_get(f, "w", path, f"filters({j + 1}).w"), path, f"filters({j + 1}).w")
        if w.ndim != 3 or w.shape[0] != w.shape[1] or not np.all(np.isfinite(w)):
            raise _err(path, f"filters({j + 1}).w", f"expected a finite fs x fs x C array, got shape {w.shape}")
        if fw and w.shape != fw[0].shape:
            raise _err(path, f"filters({j + 1}).w", f"shape {w.shape} differs from filters(1).w {fw[0].shape}")
        fw.append(w)
        fi.append(_offset(f, path, f"filters({j + 1}).i"))
    bias = _struct_array(m.bias, path, "bias")
    bw, bi = [], []
    for j, b in enumerate(bias):
        v = _num(_get(b, "w", path, f"bias({j + 1}).w"), path, f"bias({j + 1}).w").ravel()
        if v.size != 1 or not np.isfinite(v[0]):
            raise _err(path, f"bias({j + 1}).w", "expected one finite number")
        bw.append(float(v[0]))
        bi.append(_offset(b, path, f"bias({j + 1}).i"))
    defs = _struct_array(m.defs, path, "defs")
    dw, da, di = [], [], []
    for j, d in enumerate(defs):
        w = _num(_get(d, "w", path, f"defs({j + 1}).w"), path, f"defs({j + 1}).w").ravel()
        a = _num(_get(d, "anchor", path, f"defs({j + 1}).anchor"), path, f"defs({j + 1}).anchor").ravel()
        if w.size != 4 or not np.all(np.isfinite(w)):
            raise _err(path, f"defs({j + 1}).w", f"expected 4 spring weights, got {w.size}")
        if a.size != 3 or not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise _err(path, f"defs({j + 1}).anchor", f"expected integer [ax ay ds], got {a}")
        if a[2] != 0:
            raise _err(path, f"defs({j + 1}).anchor", "ds != 0 is not supported (parent and child on one level)")
        dw.append(w)
        da.append(a)
        di.append(_offset(d, path, f"defs({j + 1}).i"))
    comps = m.components
    if isinstance(comps, np.ndarray) and comps.dtype == object and comps.size == 1 and not hasattr(comps.ravel()[0], "_fieldnames"):
        comps = comps.ravel()[0]
    parts = _struct_array(comps, path, "components")
    p = len(parts)
    if p == 0:
        raise _err(path, "components", "no parts")
    nf, nb, nd = len(fw), len(bw), len(dw)
    parents = []
    for j, c in enumerate(parts):
        for f in ("parent", "filterid", "biasid", "defid"):
            if f not in getattr(c, "_fieldnames", ()):
                raise _err(path, f"components{{1}}({j + 1}).{f}", "missing")
        par = _num(c.parent, path, f"components{{1}}({j + 1}).parent").ravel()
        if par.size != 1 or not np.isfinite(par[0]) or par[0] != round(par[0]):
            raise _err(path, f"components{{1}}({j + 1}).parent", f"expected one integer, got {par[:3].tolist()}")
        parents.append(int(par[0]) - 1)
    try:
        tree_depths(parents)
    except ValueError as e:
        raise _err(path, "components{1}.parent", str(e)) from None
    top = _num(getattr(m, parent_field), path, parent_field).ravel()
    if top.size != len(parents) or not np.all(np.isfinite(top)) or (top.astype(np.int64) - 1).tolist() != parents:
        raise _err(path, parent_field, "disagrees with components{1}.parent")
    t = None
    filter_index, bias_index, def_index = [], [], []
    root_bias = None
    raw = []
    layout = "pair"
    for j, c in enumerate(parts):
        where = f"components{{1}}({j + 1})"
        fid = _ids(c.filterid, path, where + ".filterid", lambda a: a.ndim == 1 and a.size > 0)
        if t is None:
            t = fid.size
        if fid.size != t:
            raise _err(path, where + ".filterid", f"{fid.size} types, part 1 has {t}")
        if fid.min() < 1 or fid.max() > nf:
            raise _err(path, where + ".filterid", f"ids must lie in 1..{nf} (number of filters)")
        filter_index.append(fid - 1)
        bid = _num(c.biasid, path, where + ".biasid")
        did = _num(c.defid, path, where + ".defid")
        raw.append({"biasid_shape": list(bid.shape), "defid_shape": list(did.shape)})
        if j == 0:
            b0 = _ids(bid, path, where + ".biasid", lambda a: a.size in (1, t))
            if b0.min() < 1 or b0.max() > nb:
                raise _err(path, where + ".biasid", f"ids must lie in 1..{nb} (number of biases)")
            root_bias = np.broadcast_to(b0.ravel(), (t,)) - 1
            if did.size:
                raise _err(path, where + ".defid", "the root has no spring; expected []")
            bias_index.append(np.full((t, t), -1))
            def_index.append(np.full((t, t), -1))
            continue
        b = _ids(bid, path, where + ".biasid", lambda a: a.shape == (t, t))
        d = _ids(did, path, where + ".defid", lambda a: a.shape in ((t, t), (t,)))
        if d.ndim == 1:
            layout = "child_type"
            d = np.broadcast_to(d[None, :], (t, t))
        if b.max() > nb:
            raise _err(path, where + ".biasid", f"ids must lie in 0..{nb} (number of biases)")
        if d.max() > nd:
            raise _err(path, where + ".defid", f"ids must lie in 0..{nd} (number of defs)")
        if np.any((b == 0) != (d == 0)):
            raise _err(path, where + ".biasid", "forbidden pairs (id 0) disagree with defid")
        bias_index.append(b - 1)
        def_index.append(d - 1)
    maxsize = _num(m.maxsize, path, "maxsize").ravel()
    if maxsize.size != 2 or not np.all(maxsize == fw[0].shape[0]):
        raise _err(path, "maxsize", f"expected [{fw[0].shape[0]} {fw[0].shape[0]}] (the filter size), got {maxsize}")
    meta = {
        "format": f"pose-release-{version}",
        "source": str(path),
        "fields": list(fields),
        "filter_i": fi,
        "bias_i": bi,
        "def_i": di,
        "len": scalars["len"],
        "maxsize": maxsize.tolist(),
        "extra": {f: scalars[f] for f in extra_fields if f in fields},
        "parts": raw,
        "traintime": None if traintime is None else [float(v) for v in _num(traintime, path, "traintime").ravel()],
    }
    filters = torch.from_numpy(np.stack(fw)).permute(0, 3, 1, 2).contiguous()
    nchan = filters.shape[1]
    return MixtureOfParts(
        parents,
        filters,
        torch.tensor(bw, dtype=torch.float64),
        torch.from_numpy(np.stack(dw)) if dw else torch.zeros(0, 4, dtype=torch.float64),
        torch.from_numpy(np.stack(da)).long() if da else torch.zeros(0, 3, dtype=torch.long),
        torch.from_numpy(np.stack(filter_index)),
        torch.from_numpy(np.ascontiguousarray(root_bias)),
        torch.from_numpy(np.stack(bias_index)),
        torch.from_numpy(np.stack(def_index)),
        sbin=int(scalars["sbin"]),
        interval=int(scalars["interval"]),
        thresh=scalars["thresh"],
        spring_layout=layout,
        groups={"rgb": (0, int(nchan))},
        meta=meta,
    )


def load_model(path: str | Path) -> MixtureOfParts:
    """Load a pose-release ``*_model.mat`` (v1.3 or v1.4) into a :class:`MixtureOfParts`.

    Args:
        path: the .mat file.

    Returns:
        the model, float64 parameters, ``meta`` keeping what :func:`save_model` needs.

    Raises:
        ValueError: missing file, not a MATLAB v5 file, a truncated or corrupt one (checked
            element by element before scipy reads it: ``_mat5.check_mat5``), complex
            numbers, no ``model`` variable, missing, mistyped or inconsistent fields (see
            :func:`model_from_struct`); every message names the file.
    """
    p = check_file(path, "path")
    size = p.stat().st_size
    if size > _MAX_FILE_BYTES:
        raise ValueError(f"{p}: {size} bytes, too large for a pose-release model (at most {_MAX_FILE_BYTES})")
    buf = p.read_bytes()
    check_mat5(buf, p)  # scipy's reader can crash on some corrupt bytes: refuse them first
    try:
        with warnings.catch_warnings():
            # mat_dtype casts complex arrays to real, dropping the imaginary part: refuse them
            warnings.simplefilter("error", _ComplexWarning)
            mat = sio.loadmat(io.BytesIO(buf), mat_dtype=True, squeeze_me=True, struct_as_record=False)
    except _ComplexWarning:
        raise ValueError(f"{p}: holds complex numbers; a pose-release model is real doubles") from None
    except Exception as e:  # scipy raises several types for non-MAT input
        raise ValueError(f"{p}: not a readable MATLAB .mat file ({type(e).__name__}: {e})") from None
    if "model" not in mat:
        raise ValueError(f"{p}: no 'model' variable (found {sorted(k for k in mat if not k.startswith('__'))})")
    return model_from_struct(mat["model"], p, mat.get("traintime"))


def _obj_row(items) -> np.ndarray:
    a = np.empty((1, len(items)), dtype=object)
    for i, v in enumerate(items):
        a[0, i] = v
    return a


def _structs(names, rows) -> np.ndarray:
    arr = np.zeros((1, len(rows)), dtype=[(n, object) for n in names])
    for i, r in enumerate(rows):
        for n in names:
            arr[0, i][n] = r[n]
    return arr


def _d(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    return a.reshape(1, -1) if a.ndim <= 1 and a.size != 0 else (a if a.size else np.zeros((0, 0)))


def save_model(model: MixtureOfParts, path: str | Path) -> None:
    """Write ``model`` as a pose-release ``.mat`` (v1.4 layout for ``"pair"`` springs with a
    ``parent`` field, v1.3 for ``"child_type"`` with ``pa``), atomically.

    ``.i`` offsets, ``len``, ``maxsize`` and the extra fields come from ``model.meta`` when
    present (a model loaded with :func:`load_model`); otherwise they are generated in the
    reference's order (biases, filters, then springs). ``save_model(path, model)`` is
    accepted too.
    """
    if isinstance(model, (str, os.PathLike)) and isinstance(path, MixtureOfParts):
        model, path = path, model  # also accept save_model(path, model)
    if not isinstance(model, MixtureOfParts):
        raise ValueError(f"model: expected a MixtureOfParts, got {type(model).__name__}")
    meta = model.meta or {}
    v13 = model.spring_layout == "child_type"
    t = model.num_types
    filters = model.filters.detach().double().permute(0, 2, 3, 1).cpu().numpy()  # (F, fs, fs, C)
    biases = model.biases.detach().double().cpu().numpy()
    springs = model.springs.detach().double().cpu().numpy()
    anchors = model.anchors.cpu().numpy().astype(np.float64)
    fi, bi, di = meta.get("filter_i"), meta.get("bias_i"), meta.get("def_i")
    if not (fi and bi and di is not None and len(fi) == len(filters) and len(bi) == len(biases) and len(di) == len(springs)):
        off = 1
        bi, fi, di = [], [], []
        for _ in biases:
            bi.append(off)
            off += 1
        for f in filters:
            fi.append(off)
            off += f.size
        for _ in springs:
            di.append(off)
            off += 4
        length = off - 1
    else:
        length = meta.get("len")
    fs = model.filter_size
    rows_f = [{"w": filters[j], "i": np.float64(fi[j])} for j in range(len(filters))]
    rows_b = [{"w": np.float64(biases[j]), "i": np.float64(bi[j])} for j in range(len(biases))]
    rows_d = [{"w": _d(springs[j]), "i": np.float64(di[j]), "anchor": _d(anchors[j])} for j in range(len(springs))]
    parts = []
    parents = model.parents.tolist()
    for j in range(model.num_parts):
        fid = _d(model.filter_index[j].numpy() + 1)
        if j == 0:
            rb = model.root_bias_index.numpy() + 1
            bid = np.float64(rb[0]) if np.all(rb == rb[0]) else _d(rb)
            did = np.zeros((0, 0))
        else:
            bid = (model.bias_index[j].numpy() + 1).astype(np.float64)
            dd = model.def_index[j].numpy() + 1
            did = _d(dd[0]) if v13 else dd.astype(np.float64)
        parts.append({"biasid": bid, "filterid": fid, "defid": did, "parent": np.float64(parents[j] + 1)})
    comp = _obj_row([_structs(("biasid", "filterid", "defid", "parent"), parts)])
    pa = _d(np.asarray(parents) + 1)
    extra = meta.get("extra", {})
    fields: list[tuple[str, object]] = [
        ("bias", _structs(("w", "i"), rows_b)),
        ("filters", _structs(("w", "i"), rows_f)),
        ("defs", _structs(("w", "i", "anchor"), rows_d)),
        ("components", comp),
    ]
    if v13:
        fields += [("pa", pa)]
    fields += [
        ("maxsize", _d(meta.get("maxsize", [fs, fs]))),
        ("interval", np.float64(model.interval)),
        ("sbin", np.float64(model.sbin)),
        ("len", np.float64(length)),
    ]
    if v13:
        fields += [("thresh", np.float64(model.thresh)), ("obj", np.float64(extra.get("obj", 0.0)))]
    else:
        fields += [
            ("parent", pa),
            ("thresh", np.float64(model.thresh)),
            ("lb", np.float64(extra.get("lb", 0.0))),
            ("ub", np.float64(extra.get("ub", 0.0))),
        ]
    rec = np.zeros((1, 1), dtype=[(n, object) for n, _ in fields])
    for n, v in fields:
        rec[0, 0][n] = v
    out = {"model": rec}
    if meta.get("traintime") is not None:
        tt = np.asarray(meta["traintime"], dtype=np.float64).ravel()
        out["traintime"] = tt.reshape(1, -1) if tt.size != 1 else np.float64(tt[0])
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        sio.savemat(fh, out, do_compression=True, oned_as="row")
