"""The typed training settings: configs/train/default.yaml is their one source of defaults, every
group is parsed once, and a bad, unknown or missing key is refused with its name."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import yaml

from dpm4d_torch._validation import ConfigError
from dpm4d_torch.paths import CONFIG_DIR
from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.run.settings import ModelSettings, StructuredSettings, TrainSettings

DEFAULT = yaml.safe_load((CONFIG_DIR / "train" / "default.yaml").read_text())
MAPPINGS = {"full_batch_optimizer", "optimizer", "by_skeleton"}  # kept as mappings (instantiate, the merge)


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _same(value, default, key):
    """``value`` (parsed) is ``default`` (the file's) converted: groups field by field."""
    if dataclasses.is_dataclass(value):
        assert set(_fields(value)) == set(default), key  # the fields are the file's keys, no more, no less
        for k, v in _fields(value).items():
            _same(v, default[k], f"{key}.{k}")
    elif isinstance(value, tuple):
        assert list(value) == list(default) and all(type(v) is float for v in value), key
    else:
        assert value == default and (default is None or isinstance(value, type(default)) or
                                     (type(default) is int and type(value) is float)), (key, value, default)


def test_the_defaults_are_the_files():
    """An empty node parses to the file's values, every group's fields exactly its keys."""
    s = TrainSettings.from_config({})
    assert set(_fields(s)) == set(DEFAULT)
    for k, v in _fields(s).items():
        if k in MAPPINGS:
            assert v == DEFAULT[k], k
        else:
            _same(v, DEFAULT[k], f"train.{k}")


def test_a_given_setting_wins_and_types_are_converted_once():
    s = TrainSettings.from_config({"rounds": 2, "sgd": {"C": 1}, "positives": {"angles": [-7, 7]},
                                   "negatives": {"from_positive_frames": "ALL", "generated_rooms": "auto"}})
    assert s.rounds == 2 and s.sgd.C == 1.0 and type(s.sgd.C) is float
    assert s.positives.angles == (-7.0, 7.0) and s.sgd.solver == DEFAULT["sgd"]["solver"]
    assert s.negatives.strip_frames(5) == 5 and s.negatives.rooms(False) == 40 and s.negatives.rooms(True) == 0
    n = TrainSettings.from_config({"negatives": {"from_positive_frames": 3, "generated_rooms": 7}}).negatives
    assert n.strip_frames(2) == 2 and n.strip_frames(10) == 3 and n.rooms(False) == 7
    assert TrainSettings.from_config({"positives": {"occluders": None}}).positives.occluders is None
    assert not TrainSettings.from_config({"structured": None}).structured.active  # null: off
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.rounds = 3


@pytest.mark.parametrize("path,value,message", [
    ("negatives.cache_size", 0, "train.negatives.cache_size: expected an integer >= 1, got 0"),
    ("negatives.select", "hard", "train.negatives.select: expected one of 'hardest', 'spread', 'mixed', got 'hard'"),
    ("negatives.per_round", 0, "train.negatives.per_round: expected an integer >= 1 or null, got 0"),
    ("negatives.segmented", "yes", "train.negatives.segmented: expected true or false, got 'yes'"),
    ("positives.flip", 1, "train.positives.flip: expected true or false, got 1"),
    ("positives.angles", 7.5, "train.positives.angles: expected a list of numbers, got 7.5"),
    ("positives.occluders.top", [0.5], "train.positives.occluders.top: expected a list of 2 numbers"),
    ("positives.iou", 1.0, "train.positives.iou: expected a finite number >= 0 and < 1, got 1.0"),
    ("clusters.restarts", 0, "train.clusters.restarts: expected an integer >= 1, got 0"),
    ("stage1.lr", 0, "train.stage1.lr: expected a finite number > 0, got 0"),
    ("sgd.solver", "adam", "train.sgd.solver: expected one of 'dual', 'full_batch', 'minibatch', got 'adam'"),
    ("sgd.decay", 1.0, "train.sgd.decay: expected a finite number > 0 and < 1, got 1.0"),
    ("structured.loss", "l2", "train.structured.loss: expected one of 'per_part', 'hamming', got 'l2'"),
    ("structured.root", "yes", "train.structured.root: expected true or false, got 'yes'"),
    ("radius", -1, "train.radius: expected an integer >= 0, got -1"),
    ("radius", [7, 8, 9], "train.radius: expected an integer >= 0, a pair [rx, ry] of them, or null"),
    ("optimizer", {"_target_": 3}, "train.optimizer: expected a mapping with a _target_"),
    ("distributed", {"backend": 3}, "train.distributed.backend: expected a non-empty string or null, got 3"),
    ("negatives.cache_sz", 5, "train.negatives.cache_sz: unknown setting"),
    ("structured.wieght", 1, "train.structured.wieght: unknown setting"),
    ("distributed.port", 1, "train.distributed.port: unknown setting"),
    ("rouns", 1, "train.rouns: unknown setting"),
    ("negatives", None, "train.negatives: expected a mapping of settings, got None"),
])
def test_a_bad_setting_is_named(path, value, message):
    node = copy.deepcopy(DEFAULT)
    *head, leaf = path.split(".")
    cur = node
    for k in head:
        cur = cur[k]
    cur[leaf] = value
    with pytest.raises(ConfigError) as e:
        TrainSettings.from_config(node)
    assert str(e.value).startswith(message), str(e.value)


def test_cross_checks():
    with pytest.raises(ConfigError, match=r"train.sgd.prior=init: the dual solver"):
        TrainSettings.from_config({"sgd": {"prior": "init", "solver": "dual"}})
    with pytest.raises(ConfigError, match=r"train.init_from and train.init_rgb_from: give one"):
        TrainSettings.from_config({"init_from": "a.mat", "init_rgb_from": "b.mat"})
    assert TrainSettings.from_config({"init_rgb_from": "b.mat"}).published
    assert not TrainSettings.from_config({}).published


def test_every_skeletons_overrides_are_checked():
    """by_skeleton entries of any skeleton name real settings of valid values (found for a
    10-part run too, not first on a 26-part one)."""
    ok = TrainSettings.from_config({"by_skeleton": {"dpm10": {"negatives": {"cache_size": 7}}}})
    assert ok.negatives.cache_size == DEFAULT["negatives"]["cache_size"]  # not merged here: the trainer merges
    assert ok.by_skeleton["dpm10"] == {"negatives": {"cache_size": 7}} and "parse26" in ok.by_skeleton
    with pytest.raises(ConfigError, match=r"^train.by_skeleton.dpm10.negatives.cache_sz: unknown setting"):
        TrainSettings.from_config({"by_skeleton": {"dpm10": {"negatives": {"cache_sz": 7}}}})
    with pytest.raises(ConfigError, match=r"^train.by_skeleton.parse26.sgd.C: expected a finite number > 0, got -1"):
        TrainSettings.from_config({"by_skeleton": {"parse26": {"sgd": {"C": -1}}}})
    with pytest.raises(ConfigError, match=r"^train.by_skeleton: expected a mapping"):
        TrainSettings.from_config({"by_skeleton": [1]})


def test_structured_settings_defaults_are_the_files():
    assert StructuredSettings() == TrainSettings.from_config({}).structured
    assert StructuredSettings(weight=0.5).cache_size == DEFAULT["structured"]["cache_size"]


def test_model_settings_are_required():
    m = ModelSettings.from_config({"_target_": "x", "skeleton": "dpm10", "num_types": 2, "filter_size": 5,
                                   "interval": 5, "features": "hog_rgbd"})
    assert (m.skeleton, m.num_types, m.filter_size, m.interval) == ("dpm10", 2, 5, 5)
    with pytest.raises(ConfigError, match=r"^model.num_types: missing \(configs/model/\*.yaml sets it\)"):
        ModelSettings.from_config({"skeleton": "dpm10", "filter_size": 5, "interval": 5})
    with pytest.raises(ConfigError, match=r"^model.skeleton: missing"):
        ModelSettings.from_config({"num_types": 2})
    with pytest.raises(ConfigError, match=r"^model.interval: expected an integer >= 1, got 0"):
        ModelSettings.from_config({"skeleton": "dpm10", "num_types": 2, "filter_size": 5, "interval": 0})


def test_the_config_checks_are_the_same_parsers():
    """check_train_config refuses what TrainSettings refuses, with the same message, after the
    by_skeleton merge of the model's skeleton, and returns the parsed settings."""
    from dpm4d_torch._config_checks import check_train_config

    def cfg(skeleton, **train):
        tc = copy.deepcopy(DEFAULT)
        for k, v in train.items():
            tc[k].update(v) if isinstance(v, dict) else tc.__setitem__(k, v)
        return {"model": {"skeleton": skeleton, "num_types": 6, "filter_size": 5, "interval": 5}, "train": tc,
                "features": {"_target_": "x"}, "data": {}}

    got = check_train_config(cfg("parse26"), data=False)
    assert isinstance(got, TrainSettings) and got.rounds == 4 and got.negatives.select == "spread"
    assert check_train_config(cfg("dpm10"), data=False) == TrainSettings.from_config(DEFAULT)
    for skeleton in ("dpm10", "parse26"):
        bad = cfg(skeleton, stage1={"steps": 0})
        with pytest.raises(ConfigError) as a:
            check_train_config(bad, data=False)
        with pytest.raises(ConfigError) as b:
            TrainSettings.from_config(bad["train"])
        assert str(a.value) == str(b.value) == "train.stage1.steps: expected an integer >= 1, got 0"


def test_the_trainer_parses_after_the_skeletons_merge(tmp_path):
    """The 26-part model trains with by_skeleton.parse26's settings; the checkpoint's config holds
    them merged, the config a resume compares them as given."""
    from dpm4d_torch.training.run import _Trainer

    c = {"model": {"skeleton": "parse26", "num_types": 6, "filter_size": 5, "interval": 5},
         "train": {"rounds": 5, "sgd": {"C": 0.01}}, "features": {}, "data": {}, "out_dir": str(tmp_path)}
    tr = _Trainer(c, D.Context())
    over = DEFAULT["by_skeleton"]["parse26"]
    assert tr.settings.rounds == over["rounds"] and tr.settings.sgd.C == over["sgd"]["C"]
    assert tr.settings.negatives.cache_size == over["negatives"]["cache_size"]
    assert tr.settings.structured == dataclasses.replace(StructuredSettings(), weight=0.0)
    assert tr.cfg["train"]["rounds"] == over["rounds"] and tr.given["train"]["rounds"] == 5
    assert tr.given["train"]["sgd"]["C"] == 0.01 and tr.given["train"]["negatives"] == DEFAULT["negatives"]
    assert c["train"] == {"rounds": 5, "sgd": {"C": 0.01}}  # the caller's config untouched
    assert tr.model_settings == ModelSettings("parse26", 6, 5, 5)
    with pytest.raises(ConfigError, match=r"^model.filter_size: missing"):
        _Trainer({**c, "model": {"skeleton": "dpm10", "num_types": 6, "interval": 5}}, D.Context())
