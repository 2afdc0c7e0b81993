"""evaluation: Algorithm 1 over a test set, section 3's metrics, the reports.

* :mod:`.metrics` — PCK, APK, joint errors (pixels, mm), grouped head ... ankle.
* :mod:`.predictions` — the predictions file (one record per frame) metrics are recomputed from.
* :mod:`.run` — one evaluation from a config (:func:`dpm4d_torch.evaluation.run.run`,
  :func:`evaluate_config`); :mod:`.score` — metrics from a predictions file
  (:func:`dpm4d_torch.evaluation.score.score`).
* :mod:`.report` — report.md and the paper's tables; :mod:`.realphotos` — the real-photo metric.
* :mod:`.surface_offsets` — a body config with surface offsets fitted to a predictions file
  (``python -m dpm4d_torch.evaluation.surface_offsets``).
* :mod:`.plots` (matplotlib, imported on use) and :mod:`.sharding` (torchrun).

``run``, ``score`` name submodules here; their functions are ``evaluation.run.run`` and
``evaluation.score.score``. Experiments (train, then evaluate) are :mod:`dpm4d_torch.experiments`.
"""

from .metrics import (
    apk,
    box_scale,
    group_joints,
    GROUPS,
    joint_coverage,
    joint_errors,
    PAPER_GROUPS,
    pck,
    PRCurve,
    precision_recall,
    select_top_detection,
    tight_boxes,
    voc_ap,
)
from .predictions import (
    dumps_line,
    FORMAT,
    frame_records,
    ID_KEYS,
    joint_reasons,
    LIMB_JOINTS,
    make_header,
    predictions_text,
    read_predictions,
    UNITS,
    VERSION,
    write_predictions,
)
from .report import KEYPOINT_ROWS, PAPER_COLUMNS, paper_table, parse_paper_table, write_report
from .run import (
    atomic_write_text,
    build_lifter,
    build_segmenter,
    build_test_set,
    collate_frames,
    comparison_markdown,
    config_hash,
    depth_lifter,
    evaluate,
    evaluate_config,
    evaluated_poses,
    Evaluation,
    evaluation_output,
    frame_loader,
    instantiate,
    load_estimator,
    metrics_dict,
    paper_rows,
    polisphere_fits,
    Predictions,
    resolve_path,
    write_evaluation,
    write_experiment_report,
    write_json,
    write_pictures,
    write_png,
)

__all__ = [
    "GROUPS",
    "PAPER_GROUPS",
    "PRCurve",
    "tight_boxes",
    "box_scale",
    "select_top_detection",
    "pck",
    "precision_recall",
    "apk",
    "voc_ap",
    "joint_coverage",
    "joint_errors",
    "group_joints",
    "FORMAT",
    "VERSION",
    "ID_KEYS",
    "LIMB_JOINTS",
    "UNITS",
    "frame_records",
    "joint_reasons",
    "make_header",
    "dumps_line",
    "predictions_text",
    "write_predictions",
    "read_predictions",
    "PAPER_COLUMNS",
    "KEYPOINT_ROWS",
    "paper_table",
    "parse_paper_table",
    "write_report",
    "JOINT_GROUPS",
    "REALDATA_SETS",
    "realdata_sets",
    "score_predictions",
    "realphoto_check",
    "format_table",
    "predictions_from_records",
    "data_config",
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


# The two command-line modules load on first use: imported here, `python -m
# dpm4d_torch.evaluation.score` (or .realphotos) would find itself imported before it ran, and
# runpy warns of that on every call.
_LAZY = {
    **{n: "realphotos" for n in ("format_table", "JOINT_GROUPS", "REALDATA_SETS", "realdata_sets",
                                 "realphoto_check", "score_predictions")},
    **{n: "score" for n in ("data_config", "predictions_from_records")},
}


def __getattr__(name: str):
    import importlib

    if name in ("score", "realphotos"):
        return importlib.import_module(f"{__name__}.{name}")
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
