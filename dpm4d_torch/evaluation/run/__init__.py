"""``run(cfg)``: evaluate a pose model on a test set (Algorithm 1, then section 3's metrics).

The library side of ``python eval.py``. One evaluation:

1. the test set: ``cfg.data`` (the synthetic set is generated on first use by
   ``data.synthetic.ensure_dataset``), test subjects ``cfg.data.test_subjects``;
2. the model: ``cfg.checkpoint``, a ``model.pt`` of ``train.py`` or a published
   pose-release ``.mat`` (RGB models; their parts are mapped to the CAD-60 joints through
   the skeleton's joint mapping);
3. a torch ``DataLoader`` (``eval.num_workers`` workers, batches of equal-size frames),
   Algorithm 1 per batch (:mod:`dpm4d_torch.evaluation.pipeline`), a tqdm bar;
4. PCK and APK at every ``eval.alphas`` (percent), mean joint errors in pixels and in
   millimetres (section 3), grouped head ... ankle by :mod:`dpm4d_torch.evaluation.metrics`;
5. ``OUT/metrics.json``, ``OUT/report.md`` (the paper's table layout) and the pictures;
   ``OUT/predictions.jsonl``, every frame's predictions (:mod:`dpm4d_torch.evaluation.predictions`),
   from which ``python -m dpm4d_torch.evaluation.score`` recomputes metrics.json.

With ``cfg.experiment`` (``+experiment=table1`` ...; ``configs/experiment/``) it runs the
experiment's rows instead (:func:`run_experiment`): each row's train/eval configs composed
from the experiment's overrides, its model trained by ``training.run.run`` unless one with
the same config hash exists (:func:`train_or_reuse`), every row evaluated as above, then
the table over the rows, the seconds per frame, the comparison with the paper's numbers
(quoted in the YAML) and the two-model pictures.

The library never imports hydra: ``eval.py`` passes a ``composer(config_name, overrides)``
(hydra's compose API) for the experiments, and objects are built from ``_target_`` by the
small :func:`instantiate` (:mod:`.config`).

The package's modules: :mod:`.config` (the config toolkit), :mod:`.frames` (collation),
:mod:`.records` (:class:`Predictions`, :class:`Evaluation`), :mod:`.loop` (:func:`evaluate`),
:mod:`.builders` (test set, segmenter, lifter), :mod:`.single` (:func:`evaluate_config`),
:mod:`.outputs` (metrics, JSON), :mod:`.experiments` and :mod:`.reporting` (report.md,
pictures). Every module logs to this package's logger (``dpm4d_torch.evaluation.run``).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Sequence

from dpm4d_torch.model.loading import load_estimator  # noqa: F401  (re-exported: the one loader of every entry point)
from dpm4d_torch.evaluation.run.config import (  # noqa: F401  (the names callers and tests import from here)
    atomic_write_text,
    _build_nested,
    config_hash,
    instantiate,
    _locate,
    _plain,
    resolve_path,
)
from dpm4d_torch.evaluation.run.frames import (  # noqa: F401
    collate_frames,
    _to_chw_float,
)
from dpm4d_torch.evaluation.run.records import (  # noqa: F401
    Evaluation,
    Predictions,
)
from dpm4d_torch.evaluation.run.loop import (  # noqa: F401
    evaluate,
    _sequence_keys,
)
from dpm4d_torch.evaluation.run.builders import (  # noqa: F401
    build_lifter,
    build_segmenter,
    build_test_set,
    depth_lifter,
)
from dpm4d_torch.evaluation.run.single import (  # noqa: F401
    _DTYPES,
    evaluate_config,
    frame_loader,
    _keep_indices,
    _recorder,
    _write_predictions,
)
from dpm4d_torch.evaluation.run.outputs import (  # noqa: F401
    evaluated_poses,
    _json_safe,
    metrics_dict,
    _num,
    _summary,
    write_json,
)
from dpm4d_torch.evaluation.run.experiments import (  # noqa: F401
    Composer,
    _override_key,
    row_configs,
    run_experiment,
    split_overrides,
    _TRAIN_GROUPS,
    train_or_reuse,
)
from dpm4d_torch.evaluation.run.reporting import (  # noqa: F401
    comparison_markdown,
    _fmt,
    PAPER_COLUMNS,
    paper_rows,
    _plots_module,
    _plots_pictures,
    polisphere_fits,
    _report_module,
    write_evaluation,
    write_experiment_report,
    write_pictures,
    write_png,
)


logger = logging.getLogger(__name__)

__all__ = [
    "run",
    "evaluate",
    "collate_frames",
    "instantiate",
    "resolve_path",
    "config_hash",
    "atomic_write_text",
    "Predictions",
    "Evaluation",
    "evaluate_config",
    "evaluated_poses",
    "metrics_dict",
    "run_experiment",
    "row_configs",
    "train_or_reuse",
    "split_overrides",
    "load_estimator",
    "build_test_set",
    "build_segmenter",
    "build_lifter",
    "depth_lifter",
    "frame_loader",
    "paper_rows",
    "comparison_markdown",
    "polisphere_fits",
    "write_pictures",
    "write_evaluation",
    "write_experiment_report",
    "write_json",
    "write_png",
]


def run(cfg: Any, *, composer: Composer | None = None, overrides: Sequence[str] = ()) -> dict:
    """Evaluate as ``cfg`` says (``python eval.py``); returns the metrics dict written.

    Args:
        cfg: the composed ``configs/eval.yaml`` (``out_dir`` set: eval.py fills it from
            ``hydra.run.dir``).
        composer: ``composer(config_name, overrides) -> cfg`` (hydra's compose API, passed by
            eval.py), needed by experiments to compose their rows' train/eval configs.
        overrides: the command line's overrides (experiment rows inherit them).

    Returns:
        The metrics.json content: one evaluation's, or ``{"experiment", "rows": {...}}``.
    """
    if cfg.get("out_dir") is None:
        raise ValueError("out_dir: where to write metrics.json / report.md is not set")
    from dpm4d_torch._config_checks import check_eval_config
    from dpm4d_torch.allocator import retain_freed_memory
    from dpm4d_torch.io import output_lock

    check_eval_config(cfg)  # every setting, the model, data and output folders, before any work (ConfigError)
    retain_freed_memory()  # per-frame buffers stay mapped (dpm4d_torch.allocator)
    out = Path(str(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    from dpm4d_torch.evaluation import sharding

    # under torchrun: the ranks share the test frames, rank 0 holds the lock and writes
    with sharding.process_group() as ctx, sharding.main_only(lambda: output_lock(out, ".eval.lock", "an evaluation"),
                                                             "locking the output folder", ctx):
        if cfg.get("experiment") is not None:
            if ctx.active:
                from dpm4d_torch._validation import ConfigError

                raise ConfigError("experiment: an experiment runs in one process (torchrun shards one evaluation)")
            return run_experiment(cfg, composer, overrides)
        return evaluate_config(cfg, cfg.out_dir).metrics
