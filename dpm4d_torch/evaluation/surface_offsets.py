"""``python -m dpm4d_torch.evaluation.surface_offsets PREDICTIONS.jsonl --out BODY.yaml``: a body config
whose surface offsets are fitted to an evaluation's lifted joints on labelled frames.

The fit is :func:`dpm4d_torch.kinematics.surface_offsets.fit_surface_offsets` (why and how:
that module); this reads ``eval.py``'s ``predictions.jsonl`` and the test set's labels (the
frames the evaluation ran on, named by its header's config: run it on a model's own training
subjects), starts from ``--body`` and writes the new body config (never over an existing
file; atomic, the umask's mode), whose comment lines say what was fitted from what. Then
``eval.py kinematics.body=BODY.yaml`` (a path) lifts with it. A bad argument is one line on
stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

import yaml
from omegaconf import OmegaConf

from dpm4d_torch._validation import check_int, check_new_file, check_positive
from dpm4d_torch.evaluation.predictions import read_predictions, write_new_file
from dpm4d_torch.evaluation.run import build_test_set
from dpm4d_torch.evaluation.score import data_config, predictions_from_records
from dpm4d_torch.io import load_yaml
from dpm4d_torch.kinematics.body import body_config_path, load_body
from dpm4d_torch.kinematics.surface_offsets import fit_surface_offsets, fitted_body_config

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.evaluation.surface_offsets",
                                 description="Fit a body config's surface offsets to an evaluation's lifted joints "
                                             "on labelled frames and write the new body config.")
    ap.add_argument("predictions", help="predictions.jsonl of eval.py on labelled frames (a model's training subjects)")
    ap.add_argument("--out", required=True, help="the body config to write (never over an existing file)")
    ap.add_argument("--body", default="default", help="the body config to start from: a name under configs/body or a YAML")
    ap.add_argument("--max-error-2d", type=float, default=0.1, help="a joint counts where its 2-D error < this x box height")
    ap.add_argument("--min-count", type=int, default=10, help="counted residuals a joint group needs")
    a = ap.parse_args(argv)
    try:
        out = check_new_file(a.out, "--out")
        check_positive(a.max_error_2d, "--max-error-2d")
        check_int(a.min_count, "--min-count", minimum=1)
        src = body_config_path(a.body)
        body = load_body(a.body)  # checks the file (the message names it)
        header, records = read_predictions(a.predictions)
        ds = build_test_set(OmegaConf.create({"data": data_config(header.get("config"))}))
        pr = predictions_from_records(header, records, ds, where=str(a.predictions))
        if pr.pred_3d is None or pr.gt_3d is None or pr.bbox is None:
            raise ValueError(f"{a.predictions}: no lifted 3-D joints, 3-D labels or person boxes to fit on")
        new, stats = fit_surface_offsets(pr.pred_3d, pr.gt_3d, pr.pred_2d, pr.gt_2d, pr.bbox[:, 3] - pr.bbox[:, 1],
                                         header["joints"], body.surface_offset, max_error_2d=a.max_error_2d,
                                         min_count=a.min_count)
    except (ValueError, TypeError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cfg = fitted_body_config(load_yaml(src), new, body.height)
    lines = [f"# {src.name} with surface_offset fitted by python -m dpm4d_torch.evaluation.surface_offsets",
             f"# to {a.predictions} ({len(records)} frames): " + "; ".join(
                 f"{k} {v['from_mm']:.1f} -> {v['to_mm']:.1f} mm ({v['count']} joints)" for k, v in stats.items())]
    write_new_file(out, ("\n".join(lines) + "\n" + yaml.safe_dump(cfg, sort_keys=False)).encode("utf-8"))
    for k, v in stats.items():
        told = "too few, kept" if v["median_mm"] is None else f"median residual {v['median_mm']:+.1f} mm"
        print(f"{k}: {v['count']} joints, {told}: {v['from_mm']:.1f} -> {v['to_mm']:.1f} mm")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
