"""Train a pose model: ``python train.py [group=option ...] hydra.run.dir=OUT``.

A thin hydra entry point: composes ``configs/train.yaml`` and calls
:func:`dpm4d_torch.training.run.run`, which writes ``OUT/model.pt`` and friends.
"""

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf


@hydra.main(version_base="1.3", config_path="configs", config_name="train")
def main(cfg: DictConfig) -> None:
    from dpm4d_torch.training.run import features_for_model, run

    hc = HydraConfig.get()
    OmegaConf.set_struct(cfg, False)
    cfg.features = features_for_model(cfg, hc.overrides.task)
    if not cfg.get("out_dir"):
        cfg.out_dir = hc.runtime.output_dir
    run(cfg)


if __name__ == "__main__":
    main()
