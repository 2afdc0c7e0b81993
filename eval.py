"""``python eval.py [overrides]``: evaluate a pose model (Algorithm 1, then PCK/APK/errors).

A thin hydra entry point: it fills ``out_dir`` from ``hydra.run.dir`` and calls
:func:`dpm4d_torch.evaluation.run.run`, giving it a ``composer`` (hydra's compose API) with
which experiments (``+experiment=table1`` ...) compose the train/eval configs of their rows.
Examples::

    python eval.py data=cad60 data.root=DIR data.test_subjects=[4] checkpoint=OUT/model.pt hydra.run.dir=OUT2
    python eval.py +experiment=table2 hydra.run.dir=outputs/table2
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict


@hydra.main(version_base="1.3", config_path="configs", config_name="eval")
def main(cfg: DictConfig) -> None:
    from dpm4d_torch.evaluation.run import run

    hc = HydraConfig.get()
    with open_dict(cfg):
        if cfg.get("out_dir") is None:
            cfg.out_dir = hc.runtime.output_dir

    def composer(config_name: str, overrides: list[str]) -> DictConfig:
        return hydra.compose(config_name=config_name, overrides=list(overrides))

    run(cfg, composer=composer, overrides=list(hc.overrides.task))


if __name__ == "__main__":
    main()
