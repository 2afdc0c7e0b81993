"""train.py's configuration: every group composes and instantiates; features follow the model."""

from __future__ import annotations

import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dpm4d_torch.paths import CONFIG_DIR, REPO_ROOT
from dpm4d_torch.training.run import _instantiate, features_for_model


def _compose(overrides):
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


@pytest.mark.parametrize("model,features", [("dpm10_rgbd", "HogRGBDBackbone"), ("dpm26_rgb", "HogBackbone"),
                                            ("dpm14_rgb", "HogBackbone")])
def test_features_follow_the_model_unless_given(model, features):
    cfg = _compose([f"model={model}"])
    f = features_for_model(cfg, explicit=False)
    assert f["_target_"].endswith(features)
    bb = _instantiate(f)
    assert type(bb).__name__ == features
    # an explicit choice wins
    cfg2 = _compose([f"model={model}", "features=conv"])
    assert features_for_model(cfg2, explicit=True)["_target_"].endswith("ConvBackbone")
    # the same choice found among the overrides, as train.py passes them
    assert features_for_model(cfg2, [f"model={model}", "features=conv"])["_target_"].endswith("ConvBackbone")


def test_feature_overrides_survive_the_models_features():
    """``features.<key>=<value>`` on the command line applies to the model's own features config."""
    over = ["model=dpm10_rgbd", "features.missing_channel=true", "features.depth_scale=0.5"]
    f = features_for_model(_compose(over), explicit=False, overrides=over)
    assert f["missing_channel"] is True and f["depth_scale"] == 0.5 and f["_target_"].endswith("HogRGBDBackbone")
    bb = _instantiate(f)
    assert bb.missing_channel is True and bb.depth_scale == 0.5
    # dpm26_rgb trains on RGB HOG: the default group's (hog_rgbd's) keys cannot carry over, its own can
    over = ["model=dpm26_rgb", "features.sbin=8"]
    f = features_for_model(_compose(over), explicit=False, overrides=over)
    assert f == {"_target_": "dpm4d_torch.features.backbone.HogBackbone", "sbin": 8}
    with pytest.raises(ValueError, match="has no key 'nonexistent'"):
        features_for_model(_compose(["model=dpm26_rgb"]), explicit=False, overrides=["~features.nonexistent"])
    # without overrides: the config file as it is
    assert features_for_model(_compose(["model=dpm10_rgbd"]), explicit=False)["missing_channel"] is False


def test_every_group_composes():
    from dpm4d_torch.model.skeleton import load_skeleton

    cfg = _compose(["data=cad60", "data.root=/nonexistent", "data.train_subjects=[1,2,3]"])
    for g in ("model", "features", "data", "segmentation", "train"):
        assert cfg.get(g) is not None, g
    assert load_skeleton(cfg.model.skeleton).num_parts == 10
    assert cfg.train.sgd.C == 0.001 and cfg.train.sgd.pos_weight == 2.0
    opt = _instantiate(cfg.train.optimizer)
    import torch

    assert isinstance(opt([torch.zeros(1, requires_grad=True)]), torch.optim.Optimizer)
    seg = {k: v for k, v in OmegaConf.to_container(cfg.segmentation).items() if k not in ("train", "test")}
    assert callable(_instantiate(seg))


def test_train_py_prints_its_config():
    out = subprocess.run([sys.executable, str(REPO_ROOT / "train.py"), "--cfg", "job", "model=dpm26_rgb",
                          "hydra.run.dir=/tmp/unused"], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "skeleton: parse26" in out.stdout and "rounds:" in out.stdout


def test_reference_training_preset():
    """train=reference: the default training without the wrong-pose constraints, occluded copies,
    centre offsets and size band, with the reference's 4 rounds, C and threshold rule."""
    from dpm4d_torch.training.structured import StructuredSettings

    base, ref = _compose([]), _compose(["train=reference"])
    assert StructuredSettings.from_config(base.train.structured).active
    assert not StructuredSettings.from_config(ref.train.structured).active
    assert base.train.positives.occluders.copies == 0.3 and ref.train.positives.occluders.copies == 0.0
    assert base.train.rounds == 6 and ref.train.rounds == 4
    assert base.train.sgd.C == 0.001 and ref.train.sgd.C == 0.002
    assert base.train.thresh_at_most_published and not ref.train.thresh_at_most_published
    assert base.train.centre_offsets and not ref.train.centre_offsets
    assert not base.train.by_skeleton.parse26.centre_offsets  # the 26-part baseline: box centres
    assert base.train.part_size and not ref.train.part_size and not base.train.by_skeleton.parse26.part_size
    a, b = OmegaConf.to_container(base.train), OmegaConf.to_container(ref.train)
    for d in (a, b):
        d.pop("structured")
        d.pop("rounds")
        d.pop("thresh_at_most_published")
        d.pop("centre_offsets")
        d.pop("part_size")
        d["positives"].pop("occluders")
        d["sgd"].pop("C")
    assert a == b  # nothing else differs


def test_a_users_cad60_set_mixes_in_the_generated_set():
    """data=cad60 trains on the user's frames and the default generated set's (data.mix_with);
    the generated sets mix nothing in."""
    from dpm4d_torch._config_checks import check_mixed_data

    cfg = _compose(["data=cad60", "data.root=/nonexistent"])
    (m,) = check_mixed_data(OmegaConf.to_container(cfg.data, resolve=True))
    assert m["root"].endswith("synthetic") and m["train_subjects"] == [1, 2, 3, 4, 5] and m["generate"]["videos"] == 6
    assert check_mixed_data(OmegaConf.to_container(_compose(["data=cad60", "data.root=/x", "data.mix_with=[]"]).data)) == []
    for name in ("synthetic", "synthetic_b"):
        assert check_mixed_data(OmegaConf.to_container(_compose([f"data={name}"]).data, resolve=True)) == []
