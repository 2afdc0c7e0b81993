"""Experiments (``configs/experiment/*.yaml``): each row's configs composed, its model trained or reused, every row evaluated.

The level above training and evaluation: a row's model comes from
:func:`dpm4d_torch.training.run.run` (or a checkpoint), its numbers from
:func:`dpm4d_torch.evaluation.run.evaluate_config`, the table from
:func:`dpm4d_torch.evaluation.run.write_experiment_report`. ``python eval.py
+experiment=NAME`` runs :func:`run`, which is :func:`dpm4d_torch.evaluation.run.run` for a
config without an experiment.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Sequence

from omegaconf import OmegaConf

from dpm4d_torch._config_checks import check_eval_config, check_model_file, check_train_config
from dpm4d_torch._validation import ConfigError
from dpm4d_torch.config import _plain, config_hash, resolve_path
from dpm4d_torch.evaluation.run import (
    Evaluation,
    evaluate_config,
    evaluation_output,
    write_experiment_report,
    write_json,
)
from dpm4d_torch.evaluation.run import run as evaluate
from dpm4d_torch.training.run import features_for_model
from dpm4d_torch.training.run import run as train_run

__all__ = ["Composer", "run", "run_experiment", "row_configs", "train_or_reuse", "split_overrides"]


Composer = Callable[[str, Sequence[str]], Any]

# top-level keys of the train config an eval override may carry over to training
_TRAIN_GROUPS = ("data", "model", "features", "segmentation", "train", "body")


def _override_key(o: str) -> str:
    k = o.split("=", 1)[0].lstrip("+~")
    return k.split(".", 1)[0].split("@", 1)[0]


def split_overrides(overrides: Sequence[str]) -> tuple[list[str], list[str]]:
    """The command line's overrides an experiment row inherits: ``(for eval, for training)``.

    Drops ``experiment`` (the row composes without it), ``hydra.*`` and ``out_dir``;
    training gets only the groups it shares with evaluation (data, model, features,
    segmentation, train, body).
    """
    ev, tr = [], []
    for o in overrides:
        k = _override_key(o)
        if k in ("experiment", "hydra", "out_dir"):
            continue
        ev.append(o)
        if k in _TRAIN_GROUPS:
            tr.append(o)
    return ev, tr


def train_or_reuse(train_cfg: Any, cache_dir: str | os.PathLike, name: str) -> Path:
    """``model.pt`` for ``train_cfg``: reused when one with the same config hash exists.

    The model lives in ``cache_dir/<name>-<config_hash>/model.pt`` next to the
    ``train_config.json`` it was trained from; otherwise
    ``dpm4d_torch.training.run.run(train_cfg)`` trains it there (``out_dir`` set).
    """
    h = config_hash(train_cfg)
    folder = Path(cache_dir) / f"{name}-{h}"
    model = folder / "model.pt"
    if model.is_file():
        return model
    cfg = OmegaConf.create(_plain(train_cfg))
    OmegaConf.set_struct(cfg, False)
    cfg.out_dir = str(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "train_config.json", {"hash": h, "config": _plain(train_cfg)})
    train_run(cfg)
    if not model.is_file():
        raise ValueError(f"training for {name!r} finished without writing {model}")
    return model


def row_configs(cfg: Any, row: Any, composer: Composer, overrides: Sequence[str] = ()) -> tuple[Any, Any | None]:
    """The eval config of an experiment row and, when it trains, its train config.

    Overrides in this order (later wins): the experiment's ``common``, the command line's
    (:func:`split_overrides`), the row's ``overrides``; evaluation adds the row's ``test``
    (e.g. another ``data=`` than the training's: a cross-domain row), training adds the
    row's ``train`` and ignores ``segmentation.test`` (an evaluation switch), so rows
    differing only there share one model.
    """
    exp = cfg.experiment
    common = list(_plain(exp.get("common", [])) or [])
    cli_eval, cli_train = split_overrides(overrides)
    row_over = list(_plain(row.get("overrides", [])) or [])
    eval_cfg = composer("eval", common + cli_eval + row_over + list(_plain(row.get("test", [])) or []))
    OmegaConf.set_struct(eval_cfg, False)
    eval_cfg.out_dir = cfg.out_dir
    eval_cfg.eval = OmegaConf.merge(eval_cfg.eval, cfg.eval)  # the run's eval settings
    if row.get("checkpoint") is not None:
        return eval_cfg, None
    # segmentation.test is an evaluation switch: rows that differ only there (Table 1's
    # rows 1/2 and 3/4) share one trained model
    train_over = [o for o in common + cli_train + row_over
                  if _override_key(o) in _TRAIN_GROUPS and o.split("=", 1)[0].lstrip("+~") != "segmentation.test"]
    train_over = train_over + list(_plain(row.get("train", [])) or [])
    train_cfg = composer("train", train_over)
    # as train.py: without an explicit features=..., the model's own backbone
    OmegaConf.set_struct(train_cfg, False)
    train_cfg.features = features_for_model(train_cfg, train_over)
    return eval_cfg, train_cfg


def run_experiment(cfg: Any, composer: Composer | None, overrides: Sequence[str] = ()) -> dict:
    """All rows of ``cfg.experiment``: train (or reuse) each model, evaluate, compare.

    ``experiment.only`` (a list of row names, or null for all) selects rows.
    Writes per row ``OUT/<row>/metrics.json`` + ``report.md`` + pictures, and for the
    experiment ``OUT/metrics.json`` (``{"experiment": name, "rows": {row: metrics}}``),
    ``OUT/report.md`` (the table in the paper's layout, every row, and the comparison with
    the paper's numbers quoted in the experiment YAML) and the two-model pictures.
    """
    if composer is None:
        raise ValueError("composer: an experiment needs a composer(config_name, overrides) (eval.py passes hydra's)")
    exp = cfg.experiment
    out = Path(cfg.out_dir)
    cache = resolve_path(exp.get("model_cache")) or out / "models"
    results: list[Evaluation] = []
    only = _plain(exp.get("only"))
    names = [str(r.name) for r in exp.rows]
    if only is not None:
        unknown = [n for n in only if n not in names]
        if unknown:
            raise ValueError(f"experiment.only: unknown rows {unknown}; rows: {names}")
    rows = [r for r in exp.rows if only is None or str(r.name) in only]
    for row in rows:  # every row's configs checked before the first row's work
        eval_cfg, train_cfg = row_configs(cfg, row, composer, overrides)
        if row.get("checkpoint") is not None:
            check_model_file(row.checkpoint, f"experiment.rows.{row.name}.checkpoint")
        check_eval_config(eval_cfg, checkpoint=False)
        if train_cfg is not None:
            check_train_config(train_cfg)
    for row in rows:
        name = str(row.name)
        eval_cfg, train_cfg = row_configs(cfg, row, composer, overrides)
        ckpt = row.get("checkpoint")
        if ckpt is None:
            ckpt = train_or_reuse(train_cfg, cache, name)
        res = evaluate_config(eval_cfg, out / name, checkpoint=ckpt, name=name, label=str(row.get("label", name)))
        res.metrics["row"] = {"name": name, "label": res.label, "columns": _plain(row.get("columns", {})) or {}}
        results.append(res)
    summary = {
        "experiment": str(exp.name),
        "title": str(exp.get("title", exp.name)),
        "rows": {r.name: r.metrics for r in results},
    }
    write_json(out / "metrics.json", summary)
    write_experiment_report(cfg, results)
    return summary


def run(cfg: Any, *, composer: Composer | None = None, overrides: Sequence[str] = ()) -> dict:
    """Evaluate as ``cfg`` says (``python eval.py``): an experiment's rows, or one evaluation.

    Args:
        cfg: the composed ``configs/eval.yaml`` (``out_dir`` set: eval.py fills it from
            ``hydra.run.dir``), with ``experiment`` for an experiment
            (``+experiment=table1`` ...).
        composer: ``composer(config_name, overrides) -> cfg`` (hydra's compose API, passed by
            eval.py), needed by experiments to compose their rows' train/eval configs.
        overrides: the command line's overrides (experiment rows inherit them).

    Returns:
        The metrics.json content: ``{"experiment", "title", "rows": {...}}``, or without
        ``cfg.experiment`` the one evaluation's (:func:`dpm4d_torch.evaluation.run.run`).
    """
    if cfg.get("experiment") is None:
        return evaluate(cfg)
    with evaluation_output(cfg) as ctx:
        if ctx.active:
            raise ConfigError("experiment: an experiment runs in one process (torchrun shards one evaluation)")
        return run_experiment(cfg, composer, overrides)
