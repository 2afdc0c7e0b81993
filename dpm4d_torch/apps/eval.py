"""Evaluate a pose model: ``dpm4d-eval [overrides]`` (= ``python eval.py``).

Algorithm 1, then PCK / APK / errors. Fills ``out_dir`` from ``hydra.run.dir`` and calls
:func:`dpm4d_torch.experiments.run`, giving it a ``composer`` (hydra's compose API) with
which experiments (``+experiment=table1`` ...) compose the train/eval configs of their rows;
hydra's log of the run is ``OUT/eval.log``. Examples::

    dpm4d-eval data=cad60 data.root=DIR data.test_subjects=[4] checkpoint=OUT/model.pt hydra.run.dir=OUT2
    dpm4d-eval +experiment=table2 hydra.run.dir=outputs/table2

``python -m dpm4d_torch.apps.eval`` is the same app. A bad setting or folder
(:class:`dpm4d_torch._validation.ConfigError`, found before any work) is one line on stderr
and exit status 2.
"""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, open_dict

from dpm4d_torch._validation import ConfigError
from dpm4d_torch.experiments import run
from dpm4d_torch.paths import config_dir

__all__ = ["main"]


@hydra.main(version_base="1.3", config_path=str(config_dir()), config_name="eval")
def main(cfg: DictConfig) -> None:
    hc = HydraConfig.get()
    with open_dict(cfg):
        if cfg.get("out_dir") is None:
            cfg.out_dir = hc.runtime.output_dir

    def composer(config_name: str, overrides: list[str]) -> DictConfig:
        return hydra.compose(config_name=config_name, overrides=list(overrides))

    try:
        m = run(cfg, composer=composer, overrides=list(hc.overrides.task))
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    rows = m["rows"] if "rows" in m else {"model": m}
    for name, r in rows.items():
        pck = r.get("pck@0.1", {}).get("mean")
        apk = r.get("apk@0.1", {}).get("mean")
        print(f"{name}: {r['frames']} frames, {r['seconds_per_frame']:.3f} s/frame, "
              f"PCK@0.1 mean {'n/a' if pck is None else f'{pck:.2f}'}, APK@0.1 mean {'n/a' if apk is None else f'{apk:.2f}'}")
    print(f"metrics.json and report.md in {cfg.out_dir}")


if __name__ == "__main__":
    main()
