"""``run(cfg)``: evaluate a pose model on a test set (Algorithm 1, then section 3's metrics).

The library side of ``python eval.py``. One evaluation:

1. the test set: ``cfg.data`` (the synthetic set is generated on first use by
   ``data.synthetic.ensure_dataset``), test subjects ``cfg.data.test_subjects``;
2. the model: ``cfg.checkpoint``, a ``model.pt`` of ``train.py`` or a published
   pose-release ``.mat`` (RGB models; their parts are mapped to the CAD-60 joints through
   the skeleton's joint mapping);
3. a torch ``DataLoader`` (``eval.num_workers`` workers, batches of equal-size frames),
   Algorithm 1 per batch (:mod:`dpm4d_torch.pipeline`), a tqdm bar;
4. PCK and APK at every ``eval.alphas`` (percent), mean joint errors in pixels and in
   millimetres (section 3), grouped head ... ankle by :mod:`dpm4d_torch.evaluation.metrics`;
5. ``OUT/metrics.json``, ``OUT/report.md`` (the paper's table layout) and the pictures;
   ``OUT/predictions.jsonl``, every frame's predictions (:mod:`dpm4d_torch.evaluation.predictions`),
   from which ``python -m dpm4d_torch.evaluation.score`` recomputes metrics.json.

An experiment (``cfg.experiment``: ``+experiment=table1`` ...; ``configs/experiment/``)
trains its rows' models and evaluates each as above: :mod:`dpm4d_torch.experiments`, the
level above training and evaluation (``python eval.py`` runs :func:`dpm4d_torch.experiments.run`).

The library never imports hydra: objects are built from ``_target_`` by the small
:func:`dpm4d_torch.config.instantiate`.

The package's modules: :mod:`.frames` (collation),
:mod:`.records` (:class:`Predictions`, :class:`Evaluation`), :mod:`.loop` (:func:`evaluate`),
:mod:`.builders` (test set, segmenter, lifter), :mod:`.single` (:func:`evaluate_config`),
:mod:`.outputs` (metrics, JSON) and :mod:`.reporting` (report.md, the pictures, the
experiments' table). Every module logs to this package's logger (``dpm4d_torch.evaluation.run``).
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path
from typing import Any, Iterator

from dpm4d_torch._config_checks import check_eval_config
from dpm4d_torch.allocator import retain_freed_memory
from dpm4d_torch.evaluation import sharding
from dpm4d_torch.io import output_lock

from dpm4d_torch.model.loading import load_estimator  # noqa: F401  (re-exported: the one loader of every entry point)
from dpm4d_torch.config import (  # noqa: F401  (the names callers and tests import from here)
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
from dpm4d_torch.evaluation.predictions import _json_safe  # noqa: F401
from dpm4d_torch.evaluation.run.outputs import (  # noqa: F401
    evaluated_poses,
    metrics_dict,
    _num,
    _summary,
    write_json,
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
    "evaluation_output",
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


@contextlib.contextmanager
def evaluation_output(cfg: Any) -> Iterator[Any]:
    """The checks and the output folder of an evaluation or an experiment: every setting,
    the model, data and output folders checked before any work (``ConfigError``), freed
    memory retained (:mod:`dpm4d_torch.allocator`), ``cfg.out_dir`` made and locked (one
    evaluation per folder) while the block runs. Yields the torchrun context
    (:func:`dpm4d_torch.evaluation.sharding.process_group`; one process: not ``active``)."""
    if cfg.get("out_dir") is None:
        raise ValueError("out_dir: where to write metrics.json / report.md is not set")
    check_eval_config(cfg)  # every setting, the model, data and output folders, before any work (ConfigError)
    retain_freed_memory()  # per-frame buffers stay mapped (dpm4d_torch.allocator)
    out = Path(str(cfg.out_dir))
    out.mkdir(parents=True, exist_ok=True)
    # under torchrun: the ranks share the test frames, rank 0 holds the lock and writes
    with sharding.process_group() as ctx, sharding.main_only(lambda: output_lock(out, ".eval.lock", "an evaluation"),
                                                             "locking the output folder", ctx):
        yield ctx


def run(cfg: Any) -> dict:
    """Evaluate the model of ``cfg`` on its test set; returns the metrics dict written.

    Args:
        cfg: the composed ``configs/eval.yaml`` (``out_dir`` set: eval.py fills it from
            ``hydra.run.dir``). An experiment (``cfg.experiment``) trains its rows' models:
            :func:`dpm4d_torch.experiments.run` runs it (``python eval.py`` does).

    Returns:
        The metrics.json content.
    """
    if cfg.get("experiment") is not None:
        raise ValueError("cfg.experiment: an experiment trains its rows' models; dpm4d_torch.experiments.run(cfg, "
                         "composer=..., overrides=...) runs it (python eval.py +experiment=NAME does)")
    with evaluation_output(cfg):
        return evaluate_config(cfg, cfg.out_dir).metrics
