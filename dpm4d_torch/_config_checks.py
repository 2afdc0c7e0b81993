"""Checks of a whole train / eval config before any work (``train.py``, ``eval.py``).

A bad value found late (after minutes of data generation or training) costs the run, and
some were silently taken for another (``eval.batch_size=0`` as 1, ``train.rounds=-1`` as 0).
:func:`check_train_config` and :func:`check_eval_config` look at every setting the runs
read, the data folder and every output folder first, and raise
:class:`~dpm4d_torch._validation.ConfigError` naming the key, the allowed values and the
value given; the entry points print that one line and exit with status 2.
:func:`check_resume` refuses to continue a training state written with another config.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Mapping

from dpm4d_torch._validation import (
    ConfigError,
    check_output_dir,
    setting_bool,
    setting_choice,
    setting_device,
    setting_int,
    setting_number,
)
from dpm4d_torch._train_settings import (  # noqa: F401  (the frame counts and the merge: re-exported, callers import them from here)
    ModelSettings,
    TrainSettings,
    _merge_settings,
    generated_room_count,
    setting,
    positive_frame_mode,
    strip_frame_count,
    with_defaults,
)
from dpm4d_torch.config import load_data_config, resolve_path
from dpm4d_torch.data import synthetic as S
from dpm4d_torch.inference.part_size import check_size_range
from dpm4d_torch.joints import CAD60_JOINT_NAMES
from dpm4d_torch.model.skeleton import load_skeleton

__all__ = ["check_train_config", "check_eval_config", "check_mixed_data", "check_resume", "check_model_file", "RESUME_IGNORED"]

#: Settings that may change between a training run and its resumption: they do not change
#: the model (bars, messages, pictures, the compiled kernels give the same numbers, where
#: outputs go). ``train.rounds`` may grow (the rounds already done are the same rounds).
RESUME_IGNORED = (
    "out_dir", "train.progress", "train.verbose", "train.pictures", "train.resume", "train.compile",
    "train.rounds", "train.distributed",
)

_DTYPES = ("float32", "float64")


def _plain(node: Any) -> Any:
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _get(d: Mapping, dotted: str, default: Any = None) -> Any:
    cur: Any = d
    for k in dotted.split("."):
        if not isinstance(cur, Mapping) or k not in cur:
            return default
        cur = cur[k]
    return cur


def _mapping(value: Any, key: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key}: expected a mapping, got {value!r}")
    return dict(value)


def _opt(d: Mapping, key: str, where: str, check, **kw) -> None:
    """``check(d[key], "where.key", **kw)`` when ``d`` has the key (the run's own default
    applies otherwise)."""
    if key in d:
        check(d[key], f"{where}.{key}", **kw)


def _subjects(value: Any, key: str) -> list[int]:
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(f"{key}: expected a non-empty list of subject numbers (e.g. [1, 2, 3]), got {value!r}")
    return [setting_int(v, f"{key}[{i}]", minimum=1) for i, v in enumerate(value)]


def check_model_file(value: Any, key: str) -> Path:
    """A model file named in a config (``shared:REL`` allowed) that exists."""
    return _existing_file(value, key)


def _existing_file(value: Any, key: str) -> Path:
    return _existing(value, key, "file")


def _existing_dir(value: Any, key: str) -> Path:
    return _existing(value, key, "folder")


def _existing(value: Any, key: str, kind: str) -> Path:
    """The path of a config value (``shared:REL`` allowed) that names an existing ``kind``
    (``file`` or ``folder``)."""
    try:
        p = resolve_path(value)
    except ValueError as e:
        raise ConfigError(f"{key}: {e}") from None
    if p is None or not (p.is_file() if kind == "file" else p.is_dir()):
        raise ConfigError(f"{key}: no such {kind}: {p}")
    return p


def check_data(data: Any, subjects_key: str, key: str = "data") -> None:
    """``data`` (named ``key`` in messages): the subjects, and the folder (a generated one:
    :func:`check_dataset_root`, which refuses to replace a folder holding anything the generator
    did not write)."""
    data = _mapping(data, key)
    if data.get("root") is None:
        raise ConfigError(f"{key}.root: not set (the dataset folder)")
    subjects = []
    if subjects_key in data:  # photo sets (data=coco_keypoints, mpii) have no subjects
        subjects = _subjects(data.get(subjects_key), f"{key}.{subjects_key}")
    root = resolve_path(data["root"])
    gen = data.get("generate")
    if gen is None:
        if not root.is_dir():
            raise ConfigError(f"{key}.root: no such folder: {root}")
        return
    gen = _mapping(gen, f"{key}.generate")
    for k in ("subjects", "videos", "frames"):
        if k in gen:
            setting_int(gen[k], f"{key}.generate.{k}", minimum=1)
    for i, s in enumerate(subjects):  # before generating: a subject beyond the set would be found missing later
        if "subjects" in gen and s > gen["subjects"]:
            raise ConfigError(f"{key}.{subjects_key}[{i}]: subject {s} is not in the generated set "
                              f"({key}.generate.subjects: {gen['subjects']})")
    if "seed" in gen:
        setting_int(gen["seed"], f"{key}.generate.seed", minimum=0)
    if "empty_frames" in gen:
        setting_int(gen["empty_frames"], f"{key}.generate.empty_frames", minimum=0)

    cfg = S._config(gen.get("config"))  # a name or path (configs/data/synthetic_b.yaml) as ensure_dataset reads it
    import inspect

    full = {k: v.default for k, v in inspect.signature(S.ensure_dataset).parameters.items()}
    full.update({k: gen[k] for k in ("subjects", "videos", "frames", "seed", "empty_frames", "unregistered") if k in gen})
    params = S._params(full["subjects"], full["videos"], full["frames"], full["seed"], full["empty_frames"],
                       full["unregistered"], cfg)
    if not S.check_dataset_root(root, params):
        check_output_dir(root, f"{key}.root")


def check_mixed_data(data: Mapping) -> list[dict]:
    """``data.mix_with`` (other data sets whose training subjects join the training frames; each a
    data config name, a YAML file, or a data config mapping) and ``data.mix_frames`` (null, or an
    int >= 1: at most this many frames of each). Returns the mixed sets' data configs, checked as
    ``data`` is (:func:`check_data`)."""
    mix = data.get("mix_with")
    if mix is None:
        mix = []
    if not isinstance(mix, (list, tuple)):
        raise ConfigError(f"data.mix_with: expected a list of data configs (e.g. [synthetic]), got {mix!r}")
    if data.get("mix_frames") is not None:
        setting_int(data["mix_frames"], "data.mix_frames", minimum=1)
    out = []
    for i, m in enumerate(mix):
        key = f"data.mix_with[{i}]"
        if isinstance(m, str):
            try:
                m = load_data_config(m, key)
            except ValueError as e:
                raise ConfigError(str(e)) from None
        m = dict(_mapping(m, key))
        if m.get("mix_with"):
            raise ConfigError(f"{key}.mix_with: a mixed data set cannot mix others in, got {m['mix_with']!r}")
        if not isinstance(m.get("dataset"), Mapping) or "_target_" not in m["dataset"]:
            raise ConfigError(f"{key}: the data config has no dataset with a _target_")
        if "train_subjects" not in m and "test_subjects" in m:
            raise ConfigError(f"{key}.train_subjects: missing")
        check_data(m, "train_subjects", key)
        out.append(m)
    return out


def _train_settings(c: Mapping) -> dict:
    """``train`` as the run will use it: the settings it lacks from ``configs/train/default.yaml``,
    ``train.by_skeleton`` merged for the model's skeleton."""
    tc = with_defaults(copy.deepcopy(_mapping(c.get("train"), "train")))
    top = tc.get("by_skeleton") or {}
    if not isinstance(top, Mapping):
        raise ConfigError(f"train.by_skeleton: expected a mapping skeleton -> settings, got {top!r}")
    sk = _get(c, "model.skeleton")
    if isinstance(sk, str) and isinstance(top.get(sk), Mapping):
        _merge_settings(tc, copy.deepcopy(dict(top[sk])), "train")
    return tc


def check_train_config(cfg: Any, *, data: bool = True) -> TrainSettings:
    """Every setting ``training.run.run`` reads, the data folder and the output folder.

    Args:
        cfg: the composed ``configs/train.yaml`` (``out_dir`` may be unset: not checked then).
        data: check ``cfg.data`` too.

    Returns:
        the parsed ``train`` settings (``train.by_skeleton`` merged for ``model.skeleton``).

    Raises:
        ConfigError: the first bad setting (key, allowed values, value given).
    """
    c = _plain(cfg)
    if not isinstance(c, Mapping):
        raise ConfigError(f"cfg: expected a mapping, got {type(c).__name__}")
    for key in ("model", "features", "data", "train"):
        if c.get(key) is None:
            raise ConfigError(f"{key}: missing (configs/train.yaml composes model, features, data, segmentation, train)")
    if c.get("out_dir"):
        check_output_dir(c["out_dir"], "out_dir (hydra.run.dir)")
    ModelSettings.from_config(_mapping(c["model"], "model"))
    ts = TrainSettings.from_config(_train_settings(c))  # every setting's type and range (the trainer's parser)
    for k in ("init_from", "init_rgb_from"):
        if getattr(ts, k):
            _existing_file(getattr(ts, k), f"train.{k}")
    if ts.negatives.photos:
        _existing_dir(ts.negatives.photos, "train.negatives.photos")
    if data:
        check_data(c["data"], "train_subjects")
        check_mixed_data(_mapping(c["data"], "data"))
    return ts


def check_eval_config(cfg: Any, *, data: bool = True, checkpoint: bool = True) -> None:
    """Every setting ``evaluation.run.run`` reads, the model file, the data and the output folder.

    With ``cfg.experiment`` the rows' own configs are checked by ``run_experiment``; here the
    run's ``eval`` settings, the output folder and ``experiment.model_cache``.

    Args:
        cfg: the composed ``configs/eval.yaml`` with ``out_dir`` set.
        data: check ``cfg.data`` too.
        checkpoint: require ``cfg.checkpoint`` to name an existing file.

    Raises:
        ConfigError: the first bad setting (key, allowed values, value given).
    """
    c = _plain(cfg)
    if not isinstance(c, Mapping):
        raise ConfigError(f"cfg: expected a mapping, got {type(c).__name__}")
    if not c.get("out_dir"):
        raise ConfigError("out_dir: where to write metrics.json / report.md is not set")
    check_output_dir(c["out_dir"], "out_dir (hydra.run.dir)")
    ev = _mapping(c.get("eval"), "eval")
    setting_number(ev.get("thresh"), "eval.thresh", optional=True)
    setting_number(ev.get("depth_support"), "eval.depth_support", low=0, high=1, optional=True)
    setting_number(ev.get("parts_on_depth"), "eval.parts_on_depth", low=0, high=4, optional=True)
    setting_number(ev.get("occluded_floor"), "eval.occluded_floor", low=0, high=1, optional=True)
    setting_number(ev.get("occluded_margin"), "eval.occluded_margin", low=0, optional=True)
    for key in ("parts_on_depth_joints", "occluded_joints"):
        pj = ev.get(key)
        if pj is not None and (isinstance(pj, str) or not isinstance(pj, (list, tuple)) or not pj
                               or any(j not in CAD60_JOINT_NAMES for j in pj)):
            raise ConfigError(f"eval.{key}: expected null or a non-empty list of CAD-60 joints {list(CAD60_JOINT_NAMES)}, got {pj!r}")
    if ev.get("part_size", "auto") != "auto":
        try:
            check_size_range(ev.get("part_size"), "eval.part_size")
        except ValueError as e:
            raise ConfigError(f"{e} (or auto: the model's own band)") from None
    alphas = ev.get("alphas", [0.1, 0.2])
    if not isinstance(alphas, (list, tuple)) or not alphas:
        raise ConfigError(f"eval.alphas: expected a non-empty list of fractions in (0, 1] (e.g. [0.1, 0.2]), got {alphas!r}")
    alphas = [setting_number(a, f"eval.alphas[{i}]", low=0, low_open=True, high=1) for i, a in enumerate(alphas)]
    ra = setting_number(ev.get("report_alpha", 0.1), "eval.report_alpha", low=0, low_open=True, high=1)
    if not any(math.isclose(ra, a, rel_tol=0, abs_tol=1e-12) for a in alphas):
        raise ConfigError(f"eval.report_alpha: expected one of eval.alphas {alphas}, got {ra:g}")
    setting_int(ev.get("batch_size", 1), "eval.batch_size", minimum=1)
    setting_int(ev.get("num_workers", 0), "eval.num_workers", minimum=0)
    setting_int(ev.get("max_frames"), "eval.max_frames", minimum=1, optional=True)
    setting_int(ev.get("lift_candidates", 1), "eval.lift_candidates", minimum=1)
    setting_int(ev.get("qualitative_frames", 6), "eval.qualitative_frames", minimum=0)
    setting_int(ev.get("seed", 0), "eval.seed")
    setting_choice(str(ev.get("dtype", "float32")), "eval.dtype", _DTYPES)
    setting_device(ev.get("device", "cpu"), "eval.device")
    for k in ("progress", "pictures"):
        if k in ev:
            setting_bool(ev[k], f"eval.{k}")
    setting_bool(ev.get("compile"), "eval.compile", optional=True)
    exp = c.get("experiment")
    if exp is not None:
        exp = _mapping(exp, "experiment")
        if exp.get("model_cache") is not None:
            check_output_dir(resolve_path(exp["model_cache"]), "experiment.model_cache")
        return  # the rows (those experiment.only selects): run_experiment checks each one's configs
    if checkpoint:  # (an experiment row's model is trained first: no file yet)
        if c.get("checkpoint") is None:
            raise ConfigError("checkpoint: no model to evaluate (give checkpoint=OUT/model.pt or a pose-release .mat)")
        _existing_file(c["checkpoint"], "checkpoint")
    if data:
        check_data(c.get("data"), "test_subjects")


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, Mapping) and d:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def _ignored(key: str) -> bool:
    return any(key == k or key.startswith(k + ".") for k in RESUME_IGNORED)


def check_resume(cfg: Any, state_file: str | Path) -> None:
    """Refuse to resume ``state_file`` (``OUT/train_state.pt``) with a config other than the one
    it was trained with (keys in :data:`RESUME_IGNORED` may differ), or with fewer
    ``train.rounds`` than it has done. No-op without the file or with ``train.resume`` false.

    A state written before the config was kept in it is compared by what it holds: the
    number of parts and of types of its mixture.

    Raises:
        ConfigError: naming the state file and the keys that differ, old -> new.
    """
    import torch

    c = _plain(cfg)
    state_file = Path(state_file)
    if not bool(setting(_mapping(_get(c, "train"), "train"), "resume")) or not state_file.is_file():
        return
    hint = f"give train.resume=false to train afresh there (the state is replaced), or another output folder"
    try:
        try:
            saved = torch.load(state_file, weights_only=True, mmap=True, map_location="cpu")
        except RuntimeError:  # not the zip format: no mmap
            saved = torch.load(state_file, weights_only=True, map_location="cpu")
    except Exception as e:  # noqa: BLE001  (a torn or foreign file: say so, do not resume it)
        raise ConfigError(f"{state_file}: not a readable training state ({type(e).__name__}: {e}); {hint}") from None
    if not isinstance(saved, Mapping):
        raise ConfigError(f"{state_file}: not a training state; {hint}")
    old = saved.get("config")
    diffs: list[str] = []
    if isinstance(old, Mapping):
        a, b = _flat(old), _flat(c)
        for k in sorted(set(a) | set(b)):
            if _ignored(k) or a.get(k, "<unset>") == b.get(k, "<unset>"):
                continue
            diffs.append(f"{k}: {a.get(k, '<unset>')!r} -> {b.get(k, '<unset>')!r}")
    else:
        mix = saved.get("mixture") or {}
        fi = mix.get("filter_index") if isinstance(mix, Mapping) else None
        if isinstance(fi, torch.Tensor) and fi.dim() == 2:
            want = _get(c, "model.num_types")  # configs/model/*.yaml sets it (check_train_config)
            if isinstance(want, int) and int(fi.shape[1]) != want:
                diffs.append(f"model.num_types: {int(fi.shape[1])} -> {want}")

            try:
                parts = load_skeleton(_get(c, "model.skeleton")).num_parts
            except Exception:  # noqa: BLE001  (check_train_config names a bad skeleton)
                parts = None
            if parts is not None and int(fi.shape[0]) != parts:
                diffs.append(f"model.skeleton: {int(fi.shape[0])} parts -> {_get(c, 'model.skeleton')!r} ({parts} parts)")
    if diffs:
        shown = "; ".join(diffs[:8]) + (f"; and {len(diffs) - 8} more" if len(diffs) > 8 else "")
        raise ConfigError(f"{state_file}: the training state was written with another config ({shown}); "
                          f"resuming would mix the two: {hint}")
    done = saved.get("round")
    rounds = _get(c, "train.rounds")
    if isinstance(done, int) and isinstance(rounds, int) and done + 1 > rounds:
        raise ConfigError(f"train.rounds: {rounds}, but {state_file} is after round {done + 1} of training; "
                          f"ask for at least {done + 1} rounds, or {hint}")
