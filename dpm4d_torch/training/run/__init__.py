"""``run(cfg)``: train a mixture-of-parts pose model (the library side of ``python train.py``).

The stages of the reference training (fmp-reference "Training"; paper section 2.1):

1. **Positives** — the training frames of ``cfg.data`` (the synthetic set is generated on
   first use), optionally with MSER foreground segmentation of the depth
   (``segmentation.train``); part points from the dataset joints through the model's
   skeleton; part box side ``train.positives.box_fraction`` × the joint box's larger side;
   flips and rotations (:mod:`dpm4d_torch.training.positives`); every positive warped to one square crop at
   one scale (the part box becomes ``label_scale · sbin · filter_size`` pixels) so that all
   positives batch through one pyramid.
2. **Part types** — k-means of the part offsets (:mod:`dpm4d_torch.training.clustering`), anchors from the
   mean offsets, forbidden (parent type, child type) pairs from the co-occurrences.
3. **Stage 1** — rigid templates per (part, type), label windows against random windows
   of person-free images (:mod:`dpm4d_torch.training.rigid`), giving the initial joint model
   (:mod:`dpm4d_torch.training.initial_model`).
4. **Stage 2**, ``train.rounds`` rounds of: latent positives re-inferred (types fixed, IoU >
   0.3; :mod:`dpm4d_torch.training.latent`), hard negatives mined (root locations ≥ -1) into the bounded cache
   (:mod:`dpm4d_torch.training.negatives`), the latent-SVM objective minimised on the round's fixed examples
   with the springs projected (:mod:`dpm4d_torch.training.latent_svm`: full-batch steps to convergence through
   the linear form of ``score_configuration``, or minibatch SGD for a learned backbone;
   ``docs/training.md``, "The solver"), cache shrunk.
   A checkpoint with optimiser and RNG state is written atomically after every round, and
   a killed run resumes from it.
5. ``thresh`` = the 5th percentile of the positives' scores; outputs in ``cfg.out_dir``:
   ``model.pt`` (``model.checkpoint.save_checkpoint``), ``model.mat`` (pose-release
   layout, when ``compat.pose_release.save_model`` is available), ``config.yaml``,
   ``log.jsonl`` (one record per round), ``templates.png`` (Figure 1a) and
   ``tree_type<k>.png`` (Figure 1b).

``train.init_from`` starts from a published pose-release ``.mat`` (RGB fine-tuning): no
clustering or stage 1, types latent in the positives.

The library never imports hydra; objects are built from ``_target_`` with the small
:func:`dpm4d_torch.config.instantiate`. Distributed under torchrun: see
:mod:`dpm4d_torch.training.distributed` and ``docs/training.md``.

The package's modules: :mod:`.settings` (the typed settings, parsed once;
``configs/train/default.yaml`` the one source of their defaults), :mod:`.config` (config helpers, atomic writes), :mod:`.frames`
(training frames, negatives), :mod:`.crops` (warped positives, pyramids), and the trainer
(:mod:`.trainer`: set-up and the loop, with :mod:`.stage1`, :mod:`.stage2` and
:mod:`.checkpoints`). Every module logs to this package's logger
(``dpm4d_torch.training.run``).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Any

import torch

from dpm4d_torch.io import output_lock
from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.run.config import (  # noqa: F401  (the names callers and tests import from here)
    STATE_FILE,
    _DTYPES,
    _atomic_save,
    _atomic_text,
    _instantiate,
    _merge_settings,
    _plain,
    features_for_model,
)
from dpm4d_torch.training.run.crops import _placed_joints, _positive_crops, _published_mixture, _pyramid, published_parts  # noqa: F401
from dpm4d_torch.training.run.frames import (  # noqa: F401
    _dataset,
    _even_subset,
    _generated_rooms,
    _negative_photos,
    _clutter_negatives,
    _load_frames,
    _negative_frames,
    _off_the_person,
    _overlaps,
    _segmented,
    _segmenter,
)
from dpm4d_torch.training.run.stage2 import _config_hash, _root_groups, _root_max  # noqa: F401
from dpm4d_torch.training.run.settings import TrainSettings, train_defaults, with_defaults  # noqa: F401
from dpm4d_torch.training.run.trainer import _Trainer, _peak_rss_mb
from dpm4d_torch._config_checks import check_resume, check_train_config
from dpm4d_torch.inference import kernels


__all__ = ["run", "features_for_model", "STATE_FILE"]

logger = logging.getLogger(__name__)


def run(cfg: Any) -> Path:
    """Train the model ``cfg`` describes and write it to ``cfg.out_dir`` (see the module doc).

    Args:
        cfg: the composed config (``configs/train.yaml``): groups ``model``, ``features``,
            ``data``, ``segmentation``, ``train``, and ``out_dir``.

    Returns:
        the path of ``model.pt``.
    """
    c = _plain(cfg)
    if not isinstance(c, dict):
        raise ValueError(f"cfg: expected a mapping, got {type(c).__name__}")
    for key in ("model", "features", "data", "train"):
        if key not in c or c[key] is None:
            raise ValueError(f"cfg.{key}: missing (configs/train.yaml composes model, features, data, segmentation, train)")
    if not c.get("out_dir"):
        raise ValueError("cfg.out_dir: missing (train.py sets it from hydra.run.dir)")
    c = {**c, "train": with_defaults(c["train"])}  # the settings it lacks from configs/train/default.yaml, once

    ts = check_train_config(c)  # every setting (parsed), the data and output folders, before any work (ConfigError)
    out = Path(c["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    ctx = D.init(ts.distributed.backend)
    held = contextlib.ExitStack()
    # the same seed gives the same model: deterministic kernels (index_put with accumulation
    # in the backward of the template gathers is otherwise order-dependent on CPU)
    was_det = torch.are_deterministic_algorithms_enabled()
    was_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    # train.compile: the fused message-passing loops of inference (bit-identical answers, so
    # the same seed still gives the same model); null leaves DPM4D_COMPILE in charge

    was_compiled = kernels._state["enabled"]
    if ts.compile is not None:
        kernels.use_compiled(ts.compile)
    try:
        if ctx.main:  # one training per output folder (the lock of a dead process is taken over)
            held.enter_context(output_lock(out, ".train.lock", "a training"))
        check_resume(c, out / STATE_FILE)  # the state of another config is refused, not mixed in
        trainer = _Trainer(c, ctx)
        trainer.setup()
        summary = trainer.train()
        trainer.write_outputs(summary)
        trainer.info(f"done: thresh {summary['thresh']:.4f}, {summary['positives']} positives, "
                     f"{time.perf_counter() - trainer.t0:.1f} s, peak RSS {_peak_rss_mb():.0f} MB")
    finally:
        torch.use_deterministic_algorithms(was_det, warn_only=was_warn)
        kernels.use_compiled(was_compiled)
        D.shutdown(ctx)
        held.close()
    return out / "model.pt"
