"""``python -m dpm4d_torch.demo``: the main job (``make demo``) on the embedded default data.

Runs every stage of the pipeline that exists, in order, for real, and writes its outputs
under ``outputs/demo`` of the current folder (``--out DIR`` to change; from a clone or an
installed package alike), through ``dpm4d-eval +experiment=demo`` (``python -m
dpm4d_torch.apps.eval``; ``configs/experiment/demo.yaml``: small data, short training):

1. ``generate``: the small synthetic RGB-D set (``data.synthetic.ensure_dataset``, under
   ``OUT/data``; done by the run on first use);
2. ``train``: the proposed 10-part RGB-D model (``training.run.run`` with the composed
   ``train.yaml`` + the row's overrides; ``OUT/models/ours-<config hash>/model.pt``, reused
   when the configuration is unchanged);
3. ``evaluate``: Algorithm 1 on the test subject, PCK/APK/errors, ``OUT/run/report.md``
   (the paper's table layout and the comparison with its numbers) and the pictures;
4. ``parse`` (``--with-parse``): the published PARSE model on the same frames, a second
   row of the same run (bar chart and qualitative rows of both models).

A stage whose module or function cannot be found (a broken install) stops the demo
before any work, exit 2, named in ``OUT/demo.md`` and on stderr; a stage that fails stops
the demo with its error (the log is ``OUT/logs/eval.log``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from dpm4d_torch.config import atomic_write_text
from dpm4d_torch.paths import REPO_ROOT, pose_release_dir


def _has(module: str, attr: str | None = None) -> bool:
    try:
        if importlib.util.find_spec(module) is None:
            return False
        if attr is None:
            return True
        return hasattr(importlib.import_module(module), attr)
    except ImportError:
        return False


def _missing(requirements: list[tuple[str, str | None]]) -> list[str]:
    return [m + (f".{a}" if a else "") for m, a in requirements if not _has(m, a)]


#: what each stage of the demo runs on
STAGE_NEEDS: dict[str, list[tuple[str, str | None]]] = {
    "generate": [("dpm4d_torch.data.synthetic", "ensure_dataset")],
    "train": [("dpm4d_torch.training.run", "run")],
    "parse": [("dpm4d_torch.compat.pose_release", "load_model")],
    "evaluate": [("dpm4d_torch.evaluation.run", "run"), ("dpm4d_torch.evaluation.metrics", None),
                 ("dpm4d_torch.model", "load_checkpoint"), ("dpm4d_torch.data.cad60", "CAD60Dataset"),
                 ("dpm4d_torch.kinematics.lifting", "make_lifter"), ("dpm4d_torch.segmentation.mser", "MSERSegmenter"),
                 ("dpm4d_torch.apps.eval", "main")],
}


def _cli(module: str, overrides: list[str], log: Path) -> None:
    """``python -m module overrides`` in the current folder, its output into ``log``."""
    cmd = [sys.executable, "-m", module, *overrides]
    print("  $ " + " ".join(cmd[1:]), flush=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=os.environ.copy())
    if proc.returncode != 0:
        tail = log.read_text()[-3000:]
        raise RuntimeError(f"{module} failed (exit {proc.returncode}); log {log}:\n{tail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path("outputs") / "demo"),
                    help="output folder (default outputs/demo in the current folder)")
    ap.add_argument("--with-parse", action="store_true", help="also evaluate the published PARSE model")
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers for the evaluation")
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / "data"
    ran: list[str] = []
    skipped: list[str] = []
    t0 = time.perf_counter()

    absent = {name: _missing(needs) for name, needs in STAGE_NEEDS.items()}
    absent = {name: miss for name, miss in absent.items() if miss}
    if absent:
        for name, miss in absent.items():
            print(f"error: {name}: not found in the installed package: {', '.join(miss)}", file=sys.stderr)
        lines = ["# dpm4d_torch demo", "", "## Not run: the installed package lacks", ""]
        lines += [f"- {name}: {', '.join(miss)}" for name, miss in absent.items()]
        atomic_write_text(out / "demo.md", "\n".join(lines) + "\n")
        return 2
    rows = ["ours"]
    if args.with_parse:
        pr = pose_release_dir()
        if pr is None or not (pr / "v1.4" / "PARSE_model.mat").is_file():
            skipped.append("parse: skipped, ../shared/refdata/pose-release/v1.4/PARSE_model.mat is absent")
        else:
            rows.append("parse")
    print(f"generate + train + evaluate: dpm4d-eval +experiment=demo (rows {rows})", flush=True)
    _cli(
        "dpm4d_torch.apps.eval",
        ["+experiment=demo", f"data.root={data_root}", f"experiment.model_cache={out / 'models'}",
         f"experiment.only=[{','.join(rows)}]", f"eval.num_workers={args.workers}", "eval.progress=false",
         f"hydra.run.dir={out / 'run'}"],
        out / "logs" / "eval.log",
    )
    summary = json.loads((out / "run" / "metrics.json").read_text())
    ran.append(f"generate: synthetic set in {data_root}" + (" (present)" if (data_root / "synthetic.json").is_file() else ""))
    for name, m in summary["rows"].items():
        ck = m["model"]["checkpoint"]
        if name == "ours":
            ran.append(f"train: {ck}")
        ran.append(f"evaluate {m['row']['label']}: {m['frames']} frames, {m['seconds_per_frame']:.2f} s per frame, "
                   f"PCK@0.1 mean {_pct(m['pck@0.1']['mean'])}, APK@0.1 mean {_pct(m['apk@0.1']['mean'])}; "
                   f"{out / 'run' / name / 'report.md'}")

    lines = ["# dpm4d_torch demo", ""]
    lines += ["## Stages run", ""] + ([f"- {r}" for r in ran] or ["- none"]) + [""]
    lines += ["## Stages skipped", ""] + ([f"- {s}" for s in skipped] or ["- none"]) + [""]
    rep = out / "run" / "report.md"
    if ran and rep.is_file():
        lines += ["## Report", "", f"(from {rep}; pictures beside it)", "", rep.read_text(), ""]
    lines.append(f"Total {time.perf_counter() - t0:.1f} s.")

    atomic_write_text(out / "demo.md", "\n".join(lines) + "\n")
    print(f"demo: {len(ran)} stage(s) run, {len(skipped)} skipped; summary in {out / 'demo.md'}")
    return 0


def _pct(v) -> str:
    return "n/a" if v is None else f"{v:.1f} %"


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
