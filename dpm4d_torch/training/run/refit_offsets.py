"""``python -m dpm4d_torch.training.run.refit_offsets MODEL.pt --out NEW.pt``: a checkpoint's centre offsets fitted again.

The box-centre-to-part-point shifts (:func:`dpm4d_torch.training.centre_offsets.fit_centre_offsets`,
``train.centre_offsets``) measured on the training frames of the checkpoint's own config (its
data, ``train.num_frames`` of them, and its ``data.mix_with`` sets, segmented as its training
was: the fit training does at its end), or on another labelled set (``--data NAME --root DIR
--subjects ...``: a user's own frames); written to a new checkpoint, the model's templates as
they are; ``--part-size`` also measures the band of a person's part box size on them
(``train.part_size``, :mod:`dpm4d_torch.training.part_size`). A bad argument is one line on
stderr and exit status 2; ``--out`` is never overwritten.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

from dpm4d_torch._validation import check_new_file
from dpm4d_torch.config import load_data_config
from dpm4d_torch.model.checkpoint import load_checkpoint, save_checkpoint
from dpm4d_torch.training.centre_offsets import fit_centre_offsets
from dpm4d_torch.training.part_size import fit_part_size_range
from dpm4d_torch.training.run.frames import _load_frames, _segmenter, _training_sets

__all__ = ["main"]


def _frames_of(cfg: dict, data: str | None, root: str | None, subjects: Sequence[int] | None, dtype) -> list[dict]:
    """The labelled frames to fit on: the training frames of the config (its data, ``num_frames``
    of them, and its ``data.mix_with`` sets; segmented as its training was), or those of
    another data set."""
    train = cfg.get("train") or {}
    seg, bg = _segmenter(cfg), train.get("segmented_background") or 0.0
    if data is None and root is None and subjects is None:
        sets = _training_sets(cfg, train.get("num_frames"))
    else:
        d = dict(cfg["data"]) if data is None else load_data_config(data, "--data")
        if root is not None:
            d["root"], d["generate"] = str(root), None
        if subjects is not None:
            d["train_subjects"] = [int(s) for s in subjects]
        d["mix_with"] = []  # the named set's own frames
        sets = _training_sets({"data": d}, None)
    return [f for _, _, ds, idx in sets for f in _load_frames(ds, idx, seg, dtype, bg)]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dpm4d_torch.training.run.refit_offsets", description="Fit a checkpoint's centre offsets again (train.centre_offsets) and write a new checkpoint.")
    ap.add_argument("model", help="a model.pt written by train.py")
    ap.add_argument("--out", required=True, help="the new checkpoint (never over an existing file)")
    ap.add_argument("--data", default=None, help="data config name or YAML (default: the model's training data)")
    ap.add_argument("--root", default=None, help="the data set's folder (replaces data.root)")
    ap.add_argument("--subjects", type=int, nargs="+", default=None, help="subjects to fit on (replaces data.train_subjects)")
    ap.add_argument("--min-count", type=int, default=10, help="detections a (part, type) needs for its own median")
    ap.add_argument("--part-size", action="store_true",
                    help="RGB-D models: also measure the band of a person's part box size in mm on the same frames "
                         "(train.part_size), for a checkpoint trained without it")
    a = ap.parse_args(argv)
    try:
        out = check_new_file(a.out, "--out")
        if a.min_count < 1:
            raise ValueError(f"--min-count: expected an integer >= 1, got {a.min_count}")
        est, extra = load_checkpoint(a.model)
        cfg: Any = extra.get("config")
        if not isinstance(cfg, dict) or "data" not in cfg:
            raise ValueError(f"{a.model}: its extra data has no training config (written by train.py?)")
        if a.part_size and not est.uses_depth:
            raise ValueError(f"--part-size: {a.model} is an RGB model (no depth to size its people by)")
        frames = _frames_of(cfg, a.data, a.root, a.subjects, est.mixture.filters.dtype)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    offsets, stats = fit_centre_offsets(est, frames, min_count=a.min_count)
    est.centre_offsets = offsets
    extra = dict(extra)
    extra["centre_offsets"] = {"frames": stats["frames"], "of": stats["of"], "from": str(a.model)}
    msg = f"{out}: centre offsets from {stats['frames']} of {stats['of']} frames"
    if a.part_size:
        box_fraction = float(((cfg.get("train") or {}).get("positives") or {}).get("box_fraction", 0.2))
        band, st = fit_part_size_range(frames, est.skeleton, box_fraction, margin=2 ** (1 / est.mixture.interval))
        est.part_size_range = band
        extra["part_size"] = {**st, "from": str(a.model)}
        msg += "; no part size band (no frame with a camera and depth)" if band is None else \
            f"; part size band {band[0]:.0f}-{band[1]:.0f} mm from {st['frames']} frames"
    save_checkpoint(out, est, extra)
    print(msg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
