"""Train a pose model: ``dpm4d-train [group=option ...] hydra.run.dir=OUT`` (= ``python train.py``).

Composes ``configs/train.yaml`` and calls :func:`dpm4d_torch.training.run.run`, which
writes ``OUT/model.pt`` and friends; hydra's log of the run is ``OUT/train.log``. Without an
explicit ``features=...`` the model's own backbone is used
(:func:`dpm4d_torch.training.run.features_for_model`). ``python -m dpm4d_torch.apps.train``
is the same app. A bad setting or folder (:class:`dpm4d_torch._validation.ConfigError`, found
before any work) is one line on stderr and exit status 2.
"""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from dpm4d_torch._validation import ConfigError
from dpm4d_torch.paths import config_dir
from dpm4d_torch.training.run import features_for_model, run

__all__ = ["main"]


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="train")
def main(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    OmegaConf.set_struct(cfg, False)
    try:
        cfg.features = features_for_model(cfg, hc.overrides.task)
        if not cfg.get("out_dir"):
            cfg.out_dir = hc.runtime.output_dir
        run(cfg)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
