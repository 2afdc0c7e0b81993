"""``python -m dpm4d_torch.demo``: the main job (``make demo``) on the embedded default data.

Runs every stage of the pipeline that exists, in order, for real, and writes its outputs
under ``outputs/demo`` (``--out DIR`` to change):

1. ``generate``: the small synthetic RGB-D set (``data.synthetic.ensure_dataset`` through
   ``configs/data/synthetic.yaml``, under ``OUT/data``);
2. ``train``: the proposed 10-part RGB-D model, ``python train.py`` (writes
   ``OUT/train/model.pt``);
3. ``evaluate``: ``python eval.py`` on the test subject (Algorithm 1, PCK/APK/errors,
   report.md, pictures under ``OUT/eval``);
4. ``parse``: optionally (``--with-parse``) the published PARSE model on the same frames.

Stages whose module is not in the package yet are skipped and named as such in
``OUT/demo.md`` and on stdout; a stage that fails stops the demo with its error.
The train/eval stages run the command-line entry points as subprocesses, so the demo
also exercises ``train.py`` / ``eval.py`` exactly as a user would.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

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


_EVAL_NEEDS = [
    ("dpm4d_torch.evaluation.run", "run"),
    ("dpm4d_torch.evaluation.metrics", None),
    ("dpm4d_torch.model.dpm", "load_checkpoint"),
    ("dpm4d_torch.data.cad60", "CAD60Dataset"),
]


def _cli(script: str, overrides: list[str], log: Path) -> None:
    cmd = [sys.executable, str(REPO_ROOT / script), *overrides]
    print("  $ " + " ".join(cmd[1:]), flush=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        proc = subprocess.run(cmd, cwd=REPO_ROOT, stdout=f, stderr=subprocess.STDOUT, env=os.environ.copy())
    if proc.returncode != 0:
        tail = log.read_text()[-3000:]
        raise RuntimeError(f"{script} failed (exit {proc.returncode}); log {log}:\n{tail}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(REPO_ROOT / "outputs" / "demo"), help="output folder (default outputs/demo)")
    ap.add_argument("--with-parse", action="store_true", help="also evaluate the published PARSE model")
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers for the evaluation")
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    data_root = out / "data"
    common = ["data=synthetic", f"data.root={data_root}"]
    ran: list[str] = []
    skipped: list[str] = []
    lines = ["# dpm4d_torch demo", ""]

    def stage(name: str, needs: list[tuple[str, str | None]], files: list[str] = ()) -> bool:
        miss = _missing(needs) + [f for f in files if not (REPO_ROOT / f).is_file()]
        if miss:
            msg = f"{name}: skipped, not in the package yet: {', '.join(miss)}"
            print(msg, flush=True)
            skipped.append(msg)
            return False
        print(f"{name}: running", flush=True)
        return True

    t0 = time.perf_counter()
    # 1. generate
    if stage("generate", [("dpm4d_torch.data.synthetic", "ensure_dataset")]):
        from omegaconf import OmegaConf

        from dpm4d_torch.data.synthetic import ensure_dataset

        gen = OmegaConf.to_container(OmegaConf.load(REPO_ROOT / "configs" / "data" / "synthetic.yaml").generate)
        ensure_dataset(data_root, **gen)
        ran.append(f"generate: synthetic set in {data_root} ({gen})")
    have_data = (data_root / "data1").is_dir()

    # 2. train
    model = out / "train" / "model.pt"
    if stage("train", [("dpm4d_torch.training.run", "run")], ["train.py"]):
        if not have_data:
            raise RuntimeError("train: the synthetic set is missing (the generate stage did not run)")
        _cli("train.py", common + [f"hydra.run.dir={out / 'train'}"], out / "logs" / "train.log")
        ran.append(f"train: {model}")

    # 3. evaluate
    if stage("evaluate", _EVAL_NEEDS, ["eval.py"]):
        if not model.is_file():
            msg = "evaluate: skipped, no trained model (the train stage did not run)"
            print(msg)
            skipped.append(msg)
        else:
            _cli(
                "eval.py",
                common + [f"checkpoint={model}", f"eval.num_workers={args.workers}", "eval.progress=false",
                          f"hydra.run.dir={out / 'eval'}"],
                out / "logs" / "eval.log",
            )
            ran.append(f"evaluate: {out / 'eval' / 'report.md'}")

    # 4. the published PARSE model on the same frames
    if args.with_parse:
        pr = pose_release_dir()
        mat = pr / "v1.4" / "PARSE_model.mat" if pr else None
        if mat is None or not mat.is_file():
            skipped.append("parse: skipped, ../shared/refdata/pose-release is absent")
        elif stage("parse", _EVAL_NEEDS + [("dpm4d_torch.compat.pose_release", "load_model")], ["eval.py"]) and have_data:
            _cli(
                "eval.py",
                common + [f"checkpoint={mat}", "model=dpm26_rgb", "features=hog", "segmentation.test=false",
                          f"eval.num_workers={args.workers}", "eval.progress=false", f"hydra.run.dir={out / 'parse'}"],
                out / "logs" / "parse.log",
            )
            ran.append(f"parse: {out / 'parse' / 'report.md'}")

    lines += ["## Stages run", ""] + ([f"- {r}" for r in ran] or ["- none"]) + [""]
    lines += ["## Stages skipped", ""] + ([f"- {s}" for s in skipped] or ["- none"]) + [""]
    for sub in ("eval", "parse"):
        rep = out / sub / "report.md"
        if rep.is_file():
            lines += [f"## {sub}", "", rep.read_text(), ""]
    lines.append(f"Total {time.perf_counter() - t0:.1f} s.")
    from dpm4d_torch.evaluation.run import atomic_write_text

    atomic_write_text(out / "demo.md", "\n".join(lines) + "\n")
    print(f"demo: {len(ran)} stage(s) run, {len(skipped)} skipped; summary in {out / 'demo.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
