"""The training's settings: ``configs/train/default.yaml`` is the one source of their defaults.

A ``train`` node that lacks a setting gets the default file's value (:func:`with_defaults`);
:meth:`TrainSettings.from_config` converts every setting once into frozen dataclasses by
group, refusing a bad, unknown or missing one with an error naming its key. The trainer
parses its node once, at construction (after ``train.by_skeleton`` is merged), and reads
the settings as attributes. The parsers live in :mod:`dpm4d_torch._train_settings` (beside
the config checks that use them too); this module is their public name.
"""

from __future__ import annotations

from dpm4d_torch._train_settings import (
    ClusterSettings,
    DistributedSettings,
    ModelSettings,
    NegativesSettings,
    OccluderSettings,
    PositivesSettings,
    SolverSettings,
    Stage1Settings,
    StructuredSettings,
    TrainSettings,
    setting,
    train_defaults,
    with_defaults,
)

__all__ = [
    "with_defaults", "train_defaults", "setting",
    "TrainSettings", "PositivesSettings", "OccluderSettings", "ClusterSettings", "NegativesSettings",
    "StructuredSettings", "Stage1Settings", "SolverSettings", "DistributedSettings", "ModelSettings",
]
