"""The training's settings, typed: ``configs/train/default.yaml`` is the one source of their defaults.

A ``train`` node that lacks a setting gets the default file's value (:func:`with_defaults`);
:meth:`TrainSettings.from_config` then converts every setting once, into frozen dataclasses
by group (``train.positives`` -> :class:`PositivesSettings` ...), and refuses a bad value,
an unknown key or a missing one with a :class:`~dpm4d_torch._validation.ConfigError` (a
``ValueError``) naming it (``train.negatives.cache_size: expected an integer >= 1, got 0``).
No default is written in the code, so none can drift from the file's. The trainer reads
the settings as attributes; the config checks run before any work
(:func:`dpm4d_torch._config_checks.check_train_config`) are these same parsers.

What stays a mapping: the ``_target_`` nodes ``train.optimizer`` and
``train.full_batch_optimizer`` (built by ``instantiate``) and ``train.by_skeleton`` (merged
into the settings before they are parsed: :func:`dpm4d_torch._config_checks._merge_settings`).

This module sits outside :mod:`dpm4d_torch.training` (whose package imports the trainer,
which imports the config checks): the checks and the trainer both import it, and it imports
nothing of the training. Its public names are re-exported by
:mod:`dpm4d_torch.training.run.settings`; :class:`StructuredSettings` also by
:mod:`dpm4d_torch.training.structured`.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from dpm4d_torch._validation import (
    ConfigError,
    setting_bool,
    setting_choice,
    setting_device,
    setting_int,
    setting_number,
)
from dpm4d_torch.io import load_yaml
from dpm4d_torch.paths import config_dir

__all__ = [
    "with_defaults", "train_defaults", "setting",
    "TrainSettings", "PositivesSettings", "OccluderSettings", "ClusterSettings", "NegativesSettings",
    "StructuredSettings", "Stage1Settings", "SolverSettings", "DistributedSettings", "ModelSettings",
    "strip_frame_count", "positive_frame_mode", "generated_room_count", "positive_sizing", "PHOTOS_DEPTH",
]


# ------------------------------------------------------------------------- the defaults file
@lru_cache(maxsize=1)
def _defaults() -> dict:
    path = config_dir() / "train" / "default.yaml"
    data = load_yaml(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of the training's settings")
    return data


def train_defaults(path: str = "") -> dict:
    """A copy of the default settings of ``path`` (``""``: all of ``train``; ``"negatives"``,
    ``"positives.occluders"`` ...), from ``configs/train/default.yaml``."""
    node: Any = _defaults()
    for k in [p for p in path.split(".") if p]:
        node = node[k]
    return copy.deepcopy(node)


def setting(node: Mapping, key: str, path: str = "") -> Any:
    """``node[key]``, or where ``node`` (the group at ``path`` of the ``train`` settings) lacks
    it, ``configs/train/default.yaml``'s value.

    Example:
        >>> setting({"rounds": 2}, "rounds"), setting({}, "rounds"), setting({}, "cache_size", "negatives")
        (2, 6, 12000)
    """
    return node[key] if key in node else train_defaults(path)[key]


def with_defaults(node: Mapping | None, path: str = "") -> dict:
    """``node`` (the ``train`` settings, or the group at ``path``) with every setting it
    lacks taken from ``configs/train/default.yaml``; groups are completed recursively, a
    group given as ``null`` stays ``null``, settings the file lacks are kept. Returns a new
    dict, ``node``'s keys first in their order (a complete node comes back equal).

    Example:
        >>> with_defaults({"rounds": 2})["rounds"], with_defaults({"rounds": 2})["sgd"]["solver"]
        (2, 'full_batch')
        >>> with_defaults({"copies": 0.0}, "positives.occluders")
        {'copies': 0.0, 'top': [0.5, 0.8], 'margin': [0.05, 0.4]}
    """
    return _merge(dict(node or {}), train_defaults(path))


def _merge(node: dict, default: Any) -> dict:
    out = {}
    for k, v in node.items():
        d = default.get(k) if isinstance(default, dict) else None
        out[k] = _merge(dict(v), d) if isinstance(v, Mapping) and isinstance(d, dict) else v
    if isinstance(default, dict):
        for k, d in default.items():
            if k not in out:
                out[k] = d
    return out


def _merge_settings(base: dict, over: dict, path: str) -> None:
    """Deep-merge ``over`` into ``base`` in place; a key ``base`` lacks is an error naming it
    (``train.by_skeleton``'s overrides of the settings)."""
    for k, v in over.items():
        if k not in base:
            raise ConfigError(f"{path}.{k}: unknown setting (train.by_skeleton overrides existing settings only)")
        if isinstance(v, dict) and isinstance(base[k], dict):
            _merge_settings(base[k], v, f"{path}.{k}")
        else:
            base[k] = v


# ------------------------------------------------------------------------- value parsers
def _group(node: Any, key: str, names: Sequence[str]) -> dict:
    """The mapping ``node`` (the group at ``key``) with exactly the settings ``names``."""
    if not isinstance(node, Mapping):
        raise ConfigError(f"{key}: expected a mapping of settings, got {node!r}")
    node = dict(node)
    for k in node:
        if k not in names:
            raise ConfigError(f"{key}.{k}: unknown setting (configs/train/default.yaml lists them: {', '.join(names)})")
    for k in names:
        if k not in node:
            raise ConfigError(f"{key}.{k}: missing (configs/train/default.yaml sets it)")
    return node


def _plain_copy(value: Any) -> Any:
    """A copy of ``value`` with every mapping a dict and every list a list (an omegaconf node's too)."""
    if isinstance(value, Mapping):
        return {k: _plain_copy(v) for k, v in value.items()}
    if _is_list(value):
        return [_plain_copy(v) for v in value]
    return value


def _is_list(value: Any) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, (str, bytes))


def _numbers(value: Any, key: str, length: int | None = None, **kw) -> tuple[float, ...]:
    """A list of numbers (``length`` of them when given), each checked as :func:`setting_number`."""
    if not _is_list(value) or (length is not None and len(value) != length):
        what = f"a list of {length} numbers" if length is not None else "a list of numbers"
        raise ConfigError(f"{key}: expected {what}, got {value!r}")
    return tuple(setting_number(v, f"{key}[{i}]", **kw) for i, v in enumerate(value))


def _text(value: Any, key: str, *, optional: bool = False) -> str | None:
    """A string (a path, a name); ``None`` if ``optional``."""
    if value is None and optional:
        return None
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{key}: expected a non-empty string{' or null' if optional else ''}, got {value!r}")
    return value


def _radius(value: Any, key: str) -> int | tuple[int, int] | None:
    """The distance-transform window: an int >= 0, a pair ``[rx, ry]`` of them, or null (exhaustive)."""
    if value is None:
        return None
    if _is_list(value):
        if len(value) != 2:
            raise ConfigError(f"{key}: expected an integer >= 0, a pair [rx, ry] of them, or null, got {value!r}")
        return tuple(setting_int(v, f"{key}[{i}]", minimum=0) for i, v in enumerate(value))
    return setting_int(value, key, minimum=0)


def _target(value: Any, key: str) -> dict:
    """A ``_target_`` node (an optimiser with ``_partial_: true``), kept as a mapping for ``instantiate``."""
    if not isinstance(value, Mapping) or not isinstance(value.get("_target_"), str):
        raise ConfigError(f"{key}: expected a mapping with a _target_ (e.g. {{_target_: torch.optim.Adam, "
                          f"_partial_: true, lr: 0.002}}), got {value!r}")
    return dict(value)


def strip_frame_count(value: Any, n: int) -> int:
    """How many of ``n`` positive frames give negatives (``train.negatives.from_positive_frames``:
    an int >= 0, ``all``, or null for none).

    Example:
        >>> strip_frame_count("all", 7), strip_frame_count(3, 7), strip_frame_count(None, 7)
        (7, 3, 0)
    """
    if value is None:
        return 0
    if isinstance(value, str) and value.strip().lower() == "all":
        return n
    return min(int(setting_int(value, "train.negatives.from_positive_frames (or 'all')", minimum=0)), n)


def positive_frame_mode(value: Any) -> str:
    """``train.negatives.positive_frames``: ``strips`` (the background strips of the positive
    frames) or ``frames`` (the whole frames, mined outside the people's boxes)."""
    return setting_choice(str(value), "train.negatives.positive_frames", ("strips", "frames"))


def generated_room_count(value: Any, have_frames: bool) -> int:
    """``train.negatives.generated_rooms``: an int >= 0, or ``auto`` (40 where the data have no
    person-free frames, else 0)."""
    if isinstance(value, str) and value.strip().lower() == "auto":
        return 0 if have_frames else 40
    return int(setting_int(value, "train.negatives.generated_rooms (or 'auto')", minimum=0))


def positive_sizing(value: str, have_frames: bool) -> str:
    """``train.positives.size_from``: ``visible`` or ``placed`` as given, or ``auto``: ``placed``
    where every training set has person-free frames of its own (``have_frames``), else ``visible``."""
    if value == "auto":
        return "placed" if have_frames else "visible"
    return value


# ------------------------------------------------------------------------- the groups
#: ``train.negatives.photos_depth``: what a person-free photo is given as depth
PHOTOS_DEPTH = ("none", "rooms")


def _names(cls) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclass(frozen=True)
class OccluderSettings:
    """``train.positives.occluders``: copies of positives with a box in front of the lower body
    (:func:`dpm4d_torch.training.positives.occlude_lower_body`).

    Attributes:
        copies: fraction in [0, 1] of the positives copied so (0: off).
        top: ``(lo, hi)`` range of the box's top, a fraction of the parts' vertical extent.
        margin: ``(lo, hi)`` range of its sides beyond the parts below its top, x that extent.
    """

    copies: float
    top: tuple[float, float]
    margin: tuple[float, float]

    @classmethod
    def from_config(cls, node: Any, key: str = "train.positives.occluders") -> "OccluderSettings | None":
        """The settings of ``node``; ``None`` for a null node (no occluded copies)."""
        if node is None:
            return None
        n = _group(node, key, _names(cls))
        return cls(copies=setting_number(n["copies"] or 0.0, f"{key}.copies", low=0, high=1),
                   top=_numbers(n["top"], f"{key}.top", 2), margin=_numbers(n["margin"], f"{key}.margin", 2))


@dataclass(frozen=True)
class PositivesSettings:
    """``train.positives``: the warped, augmented positives (``configs/train/default.yaml``
    says what each one does)."""

    box_fraction: float
    crop_boxes: float
    label_scale: float
    flip: bool
    keep_truncated: bool
    size_from: str
    beyond_frame: str
    angles: tuple[float, ...]
    occluders: OccluderSettings | None
    iou: float
    batch: int
    cache_pyramids: bool

    @classmethod
    def from_config(cls, node: Any, key: str = "train.positives") -> "PositivesSettings":
        n = _group(node, key, _names(cls))
        return cls(
            box_fraction=setting_number(n["box_fraction"], f"{key}.box_fraction", low=0, low_open=True),
            crop_boxes=setting_number(n["crop_boxes"], f"{key}.crop_boxes", low=0, low_open=True),
            label_scale=setting_number(n["label_scale"], f"{key}.label_scale", low=0, low_open=True),
            flip=setting_bool(n["flip"], f"{key}.flip"),
            keep_truncated=setting_bool(n["keep_truncated"], f"{key}.keep_truncated"),
            size_from=setting_choice(n["size_from"], f"{key}.size_from", ("visible", "placed", "auto")),
            beyond_frame=setting_choice(n["beyond_frame"], f"{key}.beyond_frame", ("zeros", "padding", "blank")),
            angles=_numbers(n["angles"], f"{key}.angles"),
            occluders=OccluderSettings.from_config(n["occluders"], f"{key}.occluders"),
            iou=setting_number(n["iou"], f"{key}.iou", low=0, high=1, high_open=True),
            batch=setting_int(n["batch"], f"{key}.batch", minimum=1),
            cache_pyramids=setting_bool(n["cache_pyramids"], f"{key}.cache_pyramids"),
        )


@dataclass(frozen=True)
class ClusterSettings:
    """``train.clusters``: k-means of the part offsets into types."""

    restarts: int
    iters: int
    min_size: int

    @classmethod
    def from_config(cls, node: Any, key: str = "train.clusters") -> "ClusterSettings":
        n = _group(node, key, _names(cls))
        return cls(restarts=setting_int(n["restarts"], f"{key}.restarts", minimum=1),
                   iters=setting_int(n["iters"], f"{key}.iters", minimum=1),
                   min_size=setting_int(n["min_size"], f"{key}.min_size", minimum=0))


@dataclass(frozen=True)
class NegativesSettings:
    """``train.negatives``: the negative images and the hard-negative cache.

    ``from_positive_frames`` is an int >= 0 or ``"all"`` (null: 0); ``generated_rooms`` an
    int >= 0 or ``"auto"``: :meth:`strip_frames` and :meth:`rooms` resolve them.
    """

    max_frames: int | None
    segmented: bool
    from_positive_frames: int | str
    positive_frames: str
    generated_rooms: int | str
    photos: str | None
    photos_max_side: int
    photos_depth: str
    clutter: int
    min_size: int
    margin_fraction: float
    random_windows: int
    thresh: float
    max_per_image: int | None
    select: str
    seed_per_image: int | None
    pose_per_image: int
    pose_iou: float
    per_round: int | None
    cache_size: int
    per_configuration: bool
    evict_easy: bool
    cache_pyramids: bool

    @classmethod
    def from_config(cls, node: Any, key: str = "train.negatives") -> "NegativesSettings":
        n = _group(node, key, _names(cls))
        fpf = n["from_positive_frames"]
        fpf = "all" if isinstance(fpf, str) and fpf.strip().lower() == "all" else strip_frame_count(fpf, 1 << 62)
        rooms = n["generated_rooms"]
        rooms = "auto" if isinstance(rooms, str) and rooms.strip().lower() == "auto" else generated_room_count(rooms, True)
        return cls(
            max_frames=setting_int(n["max_frames"], f"{key}.max_frames", minimum=1, optional=True),
            segmented=setting_bool(n["segmented"], f"{key}.segmented"),
            from_positive_frames=fpf,
            positive_frames=positive_frame_mode(n["positive_frames"]),
            generated_rooms=rooms,
            photos=_text(n["photos"] or None, f"{key}.photos", optional=True),
            photos_max_side=setting_int(n["photos_max_side"], f"{key}.photos_max_side", minimum=16),
            photos_depth=setting_choice(n["photos_depth"], f"{key}.photos_depth", PHOTOS_DEPTH),
            clutter=setting_int(n["clutter"] or 0, f"{key}.clutter", minimum=0),
            min_size=setting_int(n["min_size"], f"{key}.min_size", minimum=1),
            margin_fraction=setting_number(n["margin_fraction"], f"{key}.margin_fraction", low=0),
            random_windows=setting_int(n["random_windows"], f"{key}.random_windows", minimum=1),
            thresh=setting_number(n["thresh"], f"{key}.thresh"),
            max_per_image=setting_int(n["max_per_image"], f"{key}.max_per_image", minimum=1, optional=True),
            select=setting_choice(n["select"], f"{key}.select", ("hardest", "spread", "mixed")),
            seed_per_image=setting_int(n["seed_per_image"], f"{key}.seed_per_image", minimum=0, optional=True),
            pose_per_image=setting_int(n["pose_per_image"] or 0, f"{key}.pose_per_image", minimum=0),
            pose_iou=setting_number(n["pose_iou"], f"{key}.pose_iou", low=0, high=1),
            per_round=setting_int(n["per_round"], f"{key}.per_round", minimum=1, optional=True),
            cache_size=setting_int(n["cache_size"], f"{key}.cache_size", minimum=1),
            per_configuration=setting_bool(n["per_configuration"], f"{key}.per_configuration"),
            evict_easy=setting_bool(n["evict_easy"], f"{key}.evict_easy"),
            cache_pyramids=setting_bool(n["cache_pyramids"], f"{key}.cache_pyramids"),
        )

    def strip_frames(self, n: int) -> int:
        """How many of ``n`` positive frames give negatives (``from_positive_frames``)."""
        return strip_frame_count(self.from_positive_frames, n)

    def rooms(self, have_frames: bool) -> int:
        """How many generated person-free rooms join the negatives (``generated_rooms``)."""
        return generated_room_count(self.generated_rooms, have_frames)


def _structured_default(name: str):
    """The defaults file's value of ``train.structured.<name>`` (a constructor's default)."""
    return dataclasses.field(default_factory=lambda: getattr(StructuredSettings.from_config({}), name))


@dataclass(frozen=True)
class StructuredSettings:
    """``train.structured``: the wrong-pose constraints of :mod:`dpm4d_torch.training.structured`;
    ``weight`` 0 switches them off (the reference), and so does a null node.

    :meth:`from_config` completes a partial node from ``configs/train/default.yaml``; a field
    not given to the constructor takes the file's value too.
    """

    weight: float = _structured_default("weight")
    loss: str = _structured_default("loss")
    parts: tuple | None = _structured_default("parts")
    root: bool = _structured_default("root")
    loss_per_part: float = _structured_default("loss_per_part")
    max_loss: float | None = _structured_default("max_loss")
    wrong_iou: float = _structured_default("wrong_iou")
    cache_size: int = _structured_default("cache_size")

    @classmethod
    def from_config(cls, node: Any, key: str = "train.structured") -> "StructuredSettings":
        """The settings of ``node`` (missing ones from the defaults file; null: off)."""
        off = node is None
        n = with_defaults(node, "structured")
        if off:
            n["weight"] = 0.0
        n = _group(n, key, tuple(f.name for f in dataclasses.fields(cls)))
        if n["parts"] is not None and not _is_list(n["parts"]):
            raise ConfigError(f"{key}.parts: expected a list of part names or null, got {n['parts']!r}")
        return cls(
            weight=setting_number(n["weight"], f"{key}.weight", low=0),
            loss=setting_choice(n["loss"], f"{key}.loss", ("per_part", "hamming")),
            parts=None if n["parts"] is None else tuple(str(x) for x in n["parts"]),
            root=setting_bool(n["root"], f"{key}.root"),
            loss_per_part=setting_number(n["loss_per_part"], f"{key}.loss_per_part", low=0, low_open=True),
            max_loss=setting_number(n["max_loss"], f"{key}.max_loss", low=0, low_open=True, optional=True),
            wrong_iou=setting_number(n["wrong_iou"], f"{key}.wrong_iou", low=0, high=1, high_open=True),
            cache_size=setting_int(n["cache_size"], f"{key}.cache_size", minimum=1),
        )

    @property
    def active(self) -> bool:
        return self.weight > 0


@dataclass(frozen=True)
class Stage1Settings:
    """``train.stage1``: the rigid templates' full-batch Adam steps."""

    steps: int
    lr: float

    @classmethod
    def from_config(cls, node: Any, key: str = "train.stage1") -> "Stage1Settings":
        n = _group(node, key, _names(cls))
        return cls(steps=setting_int(n["steps"], f"{key}.steps", minimum=1),
                   lr=setting_number(n["lr"], f"{key}.lr", low=0, low_open=True))


@dataclass(frozen=True)
class SolverSettings:
    """``train.sgd``: the latent-SVM objective (``C``, ``pos_weight``, the regulariser's centre
    and its constant) and the settings of its three solvers; the trainer builds the solvers'
    own :class:`~dpm4d_torch.training.latent_svm.SGDSettings`,
    :class:`~dpm4d_torch.training.latent_svm.FullBatchSettings` and
    :class:`~dpm4d_torch.training.latent_svm.DualSettings` from it."""

    C: float
    pos_weight: float
    prior_C: float | None
    prior: str
    spring_floor: float
    solver: str
    gap: float
    max_epochs: int
    max_steps: int
    tol: float
    window: int
    decay: float
    min_lr_factor: float
    steps: int
    pos_batch: int
    neg_batch: int

    @classmethod
    def from_config(cls, node: Any, key: str = "train.sgd") -> "SolverSettings":
        n = _group(node, key, _names(cls))
        s = cls(
            C=setting_number(n["C"], f"{key}.C", low=0, low_open=True),
            pos_weight=setting_number(n["pos_weight"], f"{key}.pos_weight", low=0, low_open=True),
            prior_C=setting_number(n["prior_C"], f"{key}.prior_C", low=0, low_open=True, optional=True),
            prior=setting_choice(n["prior"], f"{key}.prior", ("auto", "zero", "init")),
            spring_floor=setting_number(n["spring_floor"], f"{key}.spring_floor", low=0),
            solver=setting_choice(n["solver"], f"{key}.solver", ("dual", "full_batch", "minibatch")),
            gap=setting_number(n["gap"], f"{key}.gap", low=0, low_open=True),
            max_epochs=setting_int(n["max_epochs"], f"{key}.max_epochs", minimum=1),
            max_steps=setting_int(n["max_steps"], f"{key}.max_steps", minimum=1),
            tol=setting_number(n["tol"], f"{key}.tol", low=0),
            window=setting_int(n["window"], f"{key}.window", minimum=1),
            decay=setting_number(n["decay"], f"{key}.decay", low=0, high=1, low_open=True, high_open=True),
            min_lr_factor=setting_number(n["min_lr_factor"], f"{key}.min_lr_factor", low=0, high=1, low_open=True),
            steps=setting_int(n["steps"], f"{key}.steps", minimum=1),
            pos_batch=setting_int(n["pos_batch"], f"{key}.pos_batch", minimum=1),
            neg_batch=setting_int(n["neg_batch"], f"{key}.neg_batch", minimum=1),
        )
        if s.prior == "init" and s.solver == "dual":
            raise ConfigError(f"{key}.prior=init: the dual solver solves ½‖w‖² only; use {key}.solver=full_batch")
        return s


@dataclass(frozen=True)
class DistributedSettings:
    """``train.distributed``: ``backend`` null (gloo on CPU, nccl on CUDA) or a
    ``torch.distributed`` backend name (only under torchrun)."""

    backend: str | None

    @classmethod
    def from_config(cls, node: Any, key: str = "train.distributed") -> "DistributedSettings":
        n = _group({"backend": None} if node is None else node, key, _names(cls))
        return cls(backend=_text(n["backend"], f"{key}.backend", optional=True))


@dataclass(frozen=True)
class TrainSettings:
    """The ``train`` settings, parsed once (see the module doc; ``configs/train/default.yaml``
    says what each one does).

    Example:
        >>> s = TrainSettings.from_config({"rounds": 2, "negatives": {"cache_size": 500}})
        >>> s.rounds, s.negatives.cache_size, s.sgd.solver, s.structured.active
        (2, 500, 'full_batch', True)
        >>> TrainSettings.from_config({"negatives": {"cache_size": 0}})
        Traceback (most recent call last):
        ...
        dpm4d_torch._validation.ConfigError: train.negatives.cache_size: expected an integer >= 1, got 0
    """

    seed: int
    device: str
    dtype: str
    resume: bool
    init_from: str | None
    init_rgb_from: str | None
    num_frames: int | None
    segmented_background: float
    rounds: int
    radius: int | tuple[int, int] | None
    compile: bool | None
    thresh_percentile: float
    thresh_at_most_published: bool
    centre_offsets: bool
    part_size: bool
    progress: bool
    verbose: bool
    pictures: bool
    distributed: DistributedSettings
    positives: PositivesSettings
    clusters: ClusterSettings
    negatives: NegativesSettings
    structured: StructuredSettings
    stage1: Stage1Settings
    sgd: SolverSettings
    full_batch_optimizer: dict
    optimizer: dict
    by_skeleton: dict

    @classmethod
    def from_config(cls, node: Any, key: str = "train") -> "TrainSettings":
        """The settings of the ``train`` node ``node`` (a mapping; the ones it lacks from
        ``configs/train/default.yaml``; ``train.by_skeleton`` already merged where it applies).

        Raises:
            ConfigError: naming the first bad, unknown or missing setting.
        """
        if not isinstance(node, Mapping):
            raise ConfigError(f"{key}: expected a mapping of settings, got {node!r}")
        n = _group(with_defaults(node), key, _names(cls))
        by_skeleton = n["by_skeleton"] or {}
        if not isinstance(by_skeleton, Mapping):
            raise ConfigError(f"{key}.by_skeleton: expected a mapping skeleton -> settings, got {by_skeleton!r}")
        s = cls(
            seed=setting_int(n["seed"], f"{key}.seed"),
            device=setting_device(n["device"], f"{key}.device"),
            dtype=setting_choice(n["dtype"], f"{key}.dtype", ("float32", "float64")),
            resume=setting_bool(n["resume"], f"{key}.resume"),
            init_from=_text(n["init_from"] or None, f"{key}.init_from", optional=True),
            init_rgb_from=_text(n["init_rgb_from"] or None, f"{key}.init_rgb_from", optional=True),
            num_frames=setting_int(n["num_frames"], f"{key}.num_frames", minimum=1, optional=True),
            segmented_background=setting_number(n["segmented_background"] or 0.0, f"{key}.segmented_background", low=0),
            rounds=setting_int(n["rounds"], f"{key}.rounds", minimum=0),
            radius=_radius(n["radius"], f"{key}.radius"),
            compile=setting_bool(n["compile"], f"{key}.compile", optional=True),
            thresh_percentile=setting_number(n["thresh_percentile"], f"{key}.thresh_percentile", low=0, high=100),
            thresh_at_most_published=setting_bool(n["thresh_at_most_published"], f"{key}.thresh_at_most_published"),
            centre_offsets=setting_bool(n["centre_offsets"], f"{key}.centre_offsets"),
            part_size=setting_bool(n["part_size"], f"{key}.part_size"),
            progress=setting_bool(n["progress"], f"{key}.progress"),
            verbose=setting_bool(n["verbose"], f"{key}.verbose"),
            pictures=setting_bool(n["pictures"], f"{key}.pictures"),
            distributed=DistributedSettings.from_config(n["distributed"], f"{key}.distributed"),
            positives=PositivesSettings.from_config(n["positives"], f"{key}.positives"),
            clusters=ClusterSettings.from_config(n["clusters"], f"{key}.clusters"),
            negatives=NegativesSettings.from_config(n["negatives"], f"{key}.negatives"),
            structured=StructuredSettings.from_config(n["structured"], f"{key}.structured"),
            stage1=Stage1Settings.from_config(n["stage1"], f"{key}.stage1"),
            sgd=SolverSettings.from_config(n["sgd"], f"{key}.sgd"),
            full_batch_optimizer=_target(n["full_batch_optimizer"], f"{key}.full_batch_optimizer"),
            optimizer=_target(n["optimizer"], f"{key}.optimizer"),
            by_skeleton=dict(by_skeleton),
        )
        if s.init_from and s.init_rgb_from:
            raise ConfigError(f"{key}.init_from and {key}.init_rgb_from: give one (a whole published model, or the RGB "
                              "templates of its parts)")
        for name, over in by_skeleton.items():  # every skeleton's overrides name real settings, of valid values
            if over is None:
                continue
            if not isinstance(over, Mapping):
                raise ConfigError(f"{key}.by_skeleton.{name}: expected a mapping of settings, got {over!r}")
            merged = {**copy.deepcopy(n), "by_skeleton": None}  # (null: not completed from the file)
            _merge_settings(merged, _plain_copy(over), f"{key}.by_skeleton.{name}")
            cls.from_config(merged, f"{key}.by_skeleton.{name}")
        return s

    @property
    def published(self) -> bool:
        """The model starts from a published one (``init_from`` or ``init_rgb_from``)."""
        return bool(self.init_from or self.init_rgb_from)


@dataclass(frozen=True)
class ModelSettings:
    """What the training reads of the ``model`` group (``configs/model/*.yaml`` sets them all;
    the group's other keys, ``_target_``, ``features`` ..., are the estimator builder's)."""

    skeleton: str
    num_types: int
    filter_size: int
    interval: int

    @classmethod
    def from_config(cls, node: Any, key: str = "model") -> "ModelSettings":
        if not isinstance(node, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {node!r}")
        if node.get("skeleton") is None:
            raise ConfigError(f"{key}.skeleton: missing (a skeleton name, e.g. dpm10)")
        for k in ("num_types", "filter_size", "interval"):
            if k not in node:
                raise ConfigError(f"{key}.{k}: missing (configs/model/*.yaml sets it)")
        return cls(skeleton=str(node["skeleton"]),
                   num_types=setting_int(node["num_types"], f"{key}.num_types", minimum=1),
                   filter_size=setting_int(node["filter_size"], f"{key}.filter_size", minimum=1),
                   interval=setting_int(node["interval"], f"{key}.interval", minimum=1))
