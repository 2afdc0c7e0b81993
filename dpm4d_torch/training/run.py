"""``run(cfg)``: train a mixture-of-parts pose model (the library side of ``python train.py``).

The stages of the reference training (fmp-reference "Training"; paper section 2.1):

1. **Positives** — the training frames of ``cfg.data`` (the synthetic set is generated on
   first use), optionally with MSER foreground segmentation of the depth
   (``segmentation.train``); part points from the dataset joints through the model's
   skeleton; part box side ``train.positives.box_fraction`` × the joint box's larger side;
   flips and rotations (:mod:`.positives`); every positive warped to one square crop at
   one scale (the part box becomes ``label_scale · sbin · filter_size`` pixels) so that all
   positives batch through one pyramid.
2. **Part types** — k-means of the part offsets (:mod:`.clustering`), anchors from the
   mean offsets, forbidden (parent type, child type) pairs from the co-occurrences.
3. **Stage 1** — rigid templates per (part, type), label windows against random windows
   of person-free images (:mod:`.rigid`), giving the initial joint model
   (:mod:`.initial_model`).
4. **Stage 2**, ``train.rounds`` rounds of: latent positives re-inferred (types fixed, IoU >
   0.3; :mod:`.latent`), hard negatives mined (root locations ≥ -1) into the bounded cache
   (:mod:`.negatives`), the latent-SVM objective minimised on the round's fixed examples
   with the springs projected (:mod:`.latent_svm`: full-batch steps to convergence through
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
:func:`dpm4d_torch.evaluation.run.instantiate`. Distributed under torchrun: see
:mod:`.distributed` and ``docs/training.md``.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Any, Sequence

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

from dpm4d_torch.io import dumps_json, output_lock
from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.clustering import cluster_part_types, cooccurrence, init_anchors
from dpm4d_torch.training.examples import (
    DenseExamples,
    ExampleBank,
    LinearExamples,
    crop_configurations,
    recrop_configuration,
    score_batch,
)
from dpm4d_torch._config_checks import generated_room_count, positive_frame_mode, strip_frame_count
from dpm4d_torch.inference.detect import part_boxes as detection_boxes
from dpm4d_torch.training.initial_model import initial_mixture
from dpm4d_torch.training.latent import hard_negatives, latent_positives
from dpm4d_torch.training.latent_svm import (
    DualSettings,
    dual_coordinate_descent,
    FullBatchSettings,
    SGDSettings,
    full_batch_round,
    positive_threshold,
    project_springs_,
    regularizer,
    sgd_round,
)
from dpm4d_torch.training.negatives import HardNegativeCache, random_placements
from dpm4d_torch.training.positives import (
    background_boxes,
    box_size_from_joints,
    flip_example,
    label_placement,
    occlude_lower_body,
    overlap_masks,
    part_boxes,
    warp_crop,
)
from dpm4d_torch.training.rigid import train_rigid_templates
from dpm4d_torch.training.structured import PoseConstraints, StructuredSettings, pair_hinge

__all__ = ["run", "features_for_model", "STATE_FILE"]

STATE_FILE = "train_state.pt"
_DTYPES = {"float32": torch.float32, "float64": torch.float64}

logger = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# config helpers


def _plain(node: Any) -> Any:
    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


def _instantiate(node: Any, **kwargs):
    from dpm4d_torch.evaluation.run import instantiate

    return instantiate(node, **kwargs)


def features_for_model(cfg: Any, overrides: Sequence[str] = (), *, explicit: bool | None = None) -> Any:
    """The features node to train with: ``cfg.features``, or the model's expected one.

    ``configs/model/<name>.yaml`` names the backbone it expects (``features: hog``). When the
    user did not choose ``features=NAME`` (among ``overrides``, the whole task override list;
    or ``explicit`` False) and the model names one, that ``configs/features/<name>.yaml`` is
    used, so that ``model=dpm26_rgb`` trains the RGB baseline on RGB HOG; the command line's
    own ``features.<key>=<value>`` overrides are then applied to it, so that none is lost
    (others are ignored). Returns a plain dict.
    """
    from dpm4d_torch.paths import config_dir

    if explicit is None:
        explicit = any(str(o).split("=", 1)[0].lstrip("+~") == "features" for o in overrides)

    model = _plain(cfg.get("model")) or {}
    want = model.get("features") if isinstance(model, dict) else None
    if explicit or not want:
        return _plain(cfg.get("features"))
    f = config_dir() / "features" / f"{want}.yaml"
    if not f.is_file():
        raise ValueError(f"model.features: no features config {f}")
    node = OmegaConf.load(f)
    for o in overrides:
        key, eq, value = str(o).partition("=")
        name = key.lstrip("+~")
        if not name.startswith("features."):
            continue
        sub = name[len("features."):]
        if key.startswith("~"):
            parent, _, leaf = sub.rpartition(".")
            target = OmegaConf.select(node, parent) if parent else node
            if target is None or leaf not in target:
                raise ValueError(f"override {o!r}: features config {f.name} has no key {sub!r}")
            target.pop(leaf)
        elif eq:
            node = OmegaConf.merge(node, OmegaConf.from_dotlist([f"{sub}={value}"]))
    return _plain(node)


def _atomic_text(path: Path, text: str) -> None:
    from dpm4d_torch.evaluation.run import atomic_write_text

    atomic_write_text(path, text)


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


# --------------------------------------------------------------------------------------
# data


def _dataset(cfg: dict, subjects_key: str = "train_subjects"):
    data = cfg["data"]
    root = Path(os.path.expanduser(str(data["root"])))
    if data.get("generate"):
        from dpm4d_torch.data.synthetic import ensure_dataset

        ensure_dataset(root, **data["generate"])
    if not root.is_dir():
        raise ValueError(f"data.root: no such folder: {root}")
    if data.get(subjects_key) is None:  # photo sets (data=coco_keypoints, data=mpii) have no subjects
        return root, _instantiate(data["dataset"], root=str(root))
    return root, _instantiate(data["dataset"], root=str(root), subjects=list(data[subjects_key]))


def _segmenter(cfg: dict):
    seg = cfg.get("segmentation")
    if not seg or not bool(seg.get("train", False)):
        return None
    return _instantiate({k: v for k, v in seg.items() if k not in ("train", "test")})


def _segmented(depth: torch.Tensor, segmenter, background: float = 0.0) -> torch.Tensor:
    """``depth (1, H, W)`` with the readings outside the segmenter's foreground set to ``background``
    mm (0: no reading, as the evaluation pipeline does; holes stay holes)."""
    from dpm4d_torch.evaluation.pipeline import segment_depth  # the pipeline's own line 8

    out, keep = segment_depth(depth[None], segmenter)
    out, keep = out[0], keep[0]
    if background:
        out = torch.where(~keep & (depth > 0), torch.full((), float(background), dtype=depth.dtype), out)
    return out


def _merge_settings(base: dict, over: dict, path: str) -> None:
    """Deep-merge ``over`` into ``base`` in place; a key ``base`` lacks is an error naming it."""
    for k, v in over.items():
        if k not in base:
            raise ValueError(f"{path}.{k}: unknown setting (train.by_skeleton overrides existing settings only)")
        if isinstance(v, dict) and isinstance(base[k], dict):
            _merge_settings(base[k], v, f"{path}.{k}")
        else:
            base[k] = v


def _even_subset(n: int, k: int | None) -> list[int]:
    if k is None or k >= n:
        return list(range(n))
    return sorted({int(round(i * (n - 1) / max(k - 1, 1))) for i in range(k)})


def _load_frames(ds, indices: list[int], segmenter, dtype, background: float = 0.0) -> list[dict]:
    frames = []
    for i in indices:
        it = ds[i]
        if it.get("depth") is None:  # an RGB photo (data.photos): no reading anywhere, for RGB models
            it["depth"] = torch.zeros((1, *it["rgb"].shape[-2:]), dtype=dtype)
        depth = it["depth"].to(dtype)
        if segmenter is not None:
            depth = _segmented(depth, segmenter, background)
        j2d = it["joints_2d"].to(torch.float64)
        # labelled joints, in the image or not: a truncated person's joints beyond the frame
        # still place its parts (in the crop's padding, as the reference's labels do)
        labelled = torch.isfinite(j2d).all(-1)
        if "confidence" in it and "joints_3d" in it:  # CAD-60 layout (photo sets: their visible = labelled)
            labelled &= (it["confidence"] > 0) & (it["joints_3d"][:, 2] > 0)
        else:
            labelled &= it["visible"].bool()
        frames.append({"rgb": it["rgb"], "depth": depth, "joints": j2d, "visible": it["visible"].bool(),
                       "labelled": labelled | it["visible"].bool(), "index": i})
    return frames


def _negative_frames(root: Path, segmenter, dtype, limit: int | None, info=logger.info, background: float = 0.0) -> list[dict]:
    folder = root / "negatives"
    if not folder.is_dir():
        return []
    try:
        from dpm4d_torch.data.negatives import NegativeFrames
    except ImportError:
        info(f"dpm4d_torch.data.negatives.NegativeFrames is not available: {folder} NOT used "
             "(negatives from the background of positive frames only)")
        return []

    nf = NegativeFrames(root)
    out = []
    for i in _even_subset(len(nf), limit):
        it = nf[i]
        depth = it["depth"].to(dtype)
        if segmenter is not None:
            depth = _segmented(depth, segmenter, background)
        out.append({"rgb": it["rgb"], "depth": depth})
    return out


def _overlaps(boxes: torch.Tensor, box: torch.Tensor) -> torch.Tensor:
    """``(N,)`` whether the union of each row's boxes ``(N, P, 4)`` (or ``(N, 4)``) meets ``box`` ``(4,)``."""
    if boxes.dim() == 3:
        boxes = torch.cat([boxes[..., :2].amin(1), boxes[..., 2:].amax(1)], -1)
    b = box.to(boxes)
    return ~((boxes[:, 2] < b[0]) | (boxes[:, 0] > b[2]) | (boxes[:, 3] < b[1]) | (boxes[:, 1] > b[3]))


def _off_the_person(d: dict, boxes: torch.Tensor, exclude: torch.Tensor, keep: int | None) -> dict:
    """``hard_negatives``' result of one image without the configurations that meet
    ``exclude`` (the person, with a margin), at most ``keep`` of the rest (best first as given)."""
    n = int(d["scores"].shape[0])
    sel = (~_overlaps(boxes, exclude)).nonzero().flatten() if n else torch.zeros(0, dtype=torch.int64)
    if keep is not None:
        sel = sel[: int(keep)]
    return {k: (v[sel] if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == n else v) for k, v in d.items()}


def _generated_rooms(count: int, segmenter, dtype, background: float = 0.0) -> list[dict]:
    """Person-free rooms of the synthetic generator (its default settings) as negative frames."""
    from dpm4d_torch.data.synthetic import empty_rooms

    out = []
    for it in empty_rooms(count, seed=0):
        depth = it["depth"].to(dtype)
        if segmenter is not None:
            depth = _segmented(depth, segmenter, background)
        out.append({"rgb": it["rgb"], "depth": depth})
    return out


# --------------------------------------------------------------------------------------
# positives


def _published_mixture(path: str):
    """The :class:`MixtureOfParts` of a pose-release ``.mat`` (``shared:`` paths allowed)."""
    from dpm4d_torch.compat.pose_release import load_model
    from dpm4d_torch.evaluation.run import resolve_path

    m = load_model(str(resolve_path(path)))
    return getattr(m, "mixture", m)


def published_parts(skeleton, published) -> list[tuple[int, int]]:
    """``(part, published part)`` index pairs of the parts of ``skeleton`` that sit at the
    joint of a part of ``published`` (equal ``from_joints["parse"]`` rows: one joint each)."""
    a, b = skeleton.from_joints.get("parse"), published.from_joints.get("parse")
    if a is None or b is None:
        return []
    pairs = []
    for p in range(a.shape[0]):
        same = [q for q in range(b.shape[0]) if torch.equal(a[p], b[q])]
        if same and int((a[p] != 0).sum()) == 1:
            pairs.append((p, same[0]))
    return pairs


def _placed_joints(f: dict) -> torch.Tensor:
    """``(J,)`` bool: the joints that place a positive's parts: the labelled ones, in the frame
    or beyond it (``labelled``; frames without it: the visible ones)."""
    return f.get("labelled", f["visible"]) & torch.isfinite(f["joints"]).all(-1)


def _positive_crops(frames: list[dict], skeleton, tc: dict, fs: int, sbin: int, dtype) -> dict:
    """Warped, augmented positives: rgb (N, 3, S, S) uint8, depth (N, 1, S, S), points (N, P, 2)."""
    pc = tc["positives"]
    k0 = float(pc.get("label_scale", 1.0))
    box_px = fs * sbin * k0
    side = int(round(float(pc["crop_boxes"]) * box_px))
    flip_perm = skeleton.flip_tensor() if pc.get("flip", True) else None
    angles = [0.0] + [float(a) for a in pc.get("angles", [])]
    oc = dict(pc.get("occluders") or {})
    occ_p = float(oc.get("copies", 0.0) or 0.0)
    if not 0 <= occ_p <= 1:
        raise ValueError(f"train.positives.occluders.copies: expected a fraction in [0, 1], got {occ_p}")
    occ_gen = torch.Generator().manual_seed(int(tc.get("seed", 0)) + 17)
    truncated = bool(pc.get("keep_truncated", True))
    rgbs, deps, pts, src = [], [], [], []
    for f in frames:
        vis = f["visible"] & torch.isfinite(f["joints"]).all(-1)
        if int(vis.sum()) < 2:
            continue
        placed = _placed_joints(f) if truncated else vis
        joints = torch.where(placed[:, None], f["joints"], torch.zeros_like(f["joints"]))
        points = skeleton.part_points(joints[None], "cad60")[0].to(torch.float64)
        s = float(box_size_from_joints(f["joints"][None], float(pc["box_fraction"]), vis[None])[0])
        variants = [(f["rgb"], f["depth"], points)]
        if flip_perm is not None:
            variants.append(flip_example(f["rgb"], f["depth"], points, flip_perm))
        for rgb, dep, p in variants:
            centre = (p.amin(0) + p.amax(0)) / 2
            for a in angles:
                r, d, q = warp_crop(rgb, dep, p, centre, box_px / s, side, a)
                rgbs.append(r)
                deps.append(d)
                pts.append(q)
                src.append(f["index"])
                # a copy with a box in front of the legs (positives.occluders)
                if occ_p > 0 and float(torch.rand((), generator=occ_gen)) < occ_p:
                    ro, do = occlude_lower_body(r, d, q, occ_gen, tuple(oc.get("top", (0.5, 0.8))), tuple(oc.get("margin", (0.05, 0.4))))
                    rgbs.append(ro)
                    deps.append(do)
                    pts.append(q)
                    src.append(f["index"])
    if not rgbs:
        raise ValueError("data: no training frame has at least 2 visible joints")
    return {"rgb": torch.stack(rgbs), "depth": torch.stack(deps).to(dtype), "points": torch.stack(pts),
            "box": box_px, "cell": sbin * k0, "source": torch.tensor(src, dtype=torch.int64)}


def _pyramid(backbone, rgb_u8: torch.Tensor, depth: torch.Tensor | None, interval: int, pad: int, dtype, device):
    from dpm4d_torch.features.pyramid import feature_pyramid

    rgb = rgb_u8.to(device=device, dtype=dtype)
    dep = depth.to(device=device, dtype=dtype) if (depth is not None and backbone.uses_depth) else None
    with torch.no_grad():
        return feature_pyramid(backbone, rgb, dep, interval=interval, pad=pad)


# --------------------------------------------------------------------------------------
# the training state


class _Trainer:
    def __init__(self, cfg: dict, ctx: D.Context):
        self.cfg = cfg
        self.given = copy.deepcopy(cfg)  # as given (before train.by_skeleton): what a resume compares
        self.tc = cfg["train"]
        self.ctx = ctx
        self.prior: dict[str, torch.Tensor] = {}  # the regulariser's centres by parameter name (train.sgd.prior)
        self.dtype = _DTYPES[str(self.tc.get("dtype", "float32"))]
        dev = str(self.tc.get("device", "cpu"))
        if dev == "auto":
            dev = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(dev)
        self.out = Path(cfg["out_dir"])
        self.seed = int(self.tc.get("seed", 0))
        self.spring_floor = float(self.tc["sgd"].get("spring_floor", 0.01))
        self.log: list[dict] = []
        self.t0 = time.perf_counter()

    # ---------------------------------------------------------------- logging
    def info(self, msg: str) -> None:
        """A progress message (rank 0 only) to this module's logger: INFO with
        ``train.verbose`` (hydra's console and ``OUT/train.log``), DEBUG without."""
        if self.ctx.main:
            level = logging.INFO if self.tc.get("verbose", True) else logging.DEBUG
            logger.log(level, "[train %7.1fs] %s", time.perf_counter() - self.t0, msg)

    def bar(self, total: int, desc: str):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, disable=not (self.ctx.main and self.tc.get("progress", True)), leave=False)

    # ---------------------------------------------------------------- set-up
    def setup(self) -> None:
        cfg, tc = self.cfg, self.tc
        from dpm4d_torch.model.skeleton import load_skeleton

        mc = cfg["model"]
        self.skeleton = load_skeleton(mc["skeleton"])
        top = tc.get("by_skeleton") or {}
        if not isinstance(top, dict):
            raise ValueError(f"train.by_skeleton: expected a mapping skeleton -> settings, got {type(top).__name__}")
        if top.get(self.skeleton.name):
            _merge_settings(tc, top[self.skeleton.name], "train")
            self.info(f"train: {self.skeleton.name} settings {top[self.skeleton.name]} (train.by_skeleton)")
        self.num_types = int(mc.get("num_types", 6))
        self.fs = int(mc.get("filter_size", 5))
        self.interval = int(mc.get("interval", 5))
        self.pad = max(self.fs - 2, 0)
        self.backbone = _instantiate(cfg["features"]).to(device=self.device, dtype=self.dtype)
        # a learned backbone (ConvBackbone) is trained end to end: no feature caches, examples
        # are (image, level, cells, types) re-scored through the backbone at every step
        self.learned = any(p.requires_grad for p in self.backbone.parameters())
        self.sbin = int(self.backbone.sbin)
        torch.manual_seed(self.seed)
        self.root, ds = _dataset(cfg)
        if not getattr(ds, "has_depth", True) and getattr(self.backbone, "uses_depth", False):
            raise ValueError(f"data: {type(ds).__name__} gives RGB photos without depth; the features "
                             f"({type(self.backbone).__name__}) need depth: train an RGB model (e.g. model=dpm26_rgb features=hog)")
        seg = _segmenter(cfg)
        idx = _even_subset(len(ds), tc.get("num_frames"))
        self.info(f"{len(idx)} training frames of {len(ds)} ({cfg['data'].get('train_subjects')}), "
                  f"rank {self.ctx.rank}/{self.ctx.world}")
        bg = float(tc.get("segmented_background", 0.0) or 0.0)
        frames = _load_frames(ds, idx, seg, self.dtype, bg)
        # every rank builds all positives' points (clustering needs all), keeps its shard's images
        pos = _positive_crops(frames, self.skeleton, tc, self.fs, self.sbin, self.dtype)
        self.num_pos_all = int(pos["points"].shape[0])
        mine = torch.tensor(D.shard(self.num_pos_all, self.ctx), dtype=torch.int64)
        self.all_points = pos["points"]
        self.pos_rgb, self.pos_depth = pos["rgb"][mine], pos["depth"][mine]
        self.pos_points = pos["points"][mine]
        self.pos_index = mine
        self.box_px, self.cell_px = pos["box"], pos["cell"]
        self.label_boxes = part_boxes(self.pos_points, self.box_px)
        self.info(f"{self.num_pos_all} positives (crops {tuple(pos['rgb'].shape[-2:])}, part box {self.box_px:.1f} px)")
        # negatives: empty scenes and the background strips of some positive frames (sharded)
        nc = tc["negatives"]
        # negatives.segmented: false keeps the negatives' depth as the sensor gives it (walls,
        # furniture), so that depth texture alone does not separate them from the people
        neg_seg = seg if bool(nc.get("segmented", True)) else None
        negs = _negative_frames(self.root, neg_seg, self.dtype, nc.get("max_frames"), self.info, bg)
        rooms = generated_room_count(nc.get("generated_rooms", 0), bool(negs))
        if rooms:
            negs += _generated_rooms(rooms, neg_seg, self.dtype, bg)
            self.info(f"{rooms} person-free rooms from the synthetic generator (negatives.generated_rooms)")
        whole = positive_frame_mode(nc.get("positive_frames", "strips")) == "frames"
        for f in [frames[i] for i in _even_subset(len(frames), strip_frame_count(nc.get("from_positive_frames"), len(frames)))]:
            j = f["joints"][_placed_joints(f)]
            h, w = f["rgb"].shape[-2:]
            depth = f["depth"] if (neg_seg is not None or seg is None) else ds[f["index"]]["depth"].to(self.dtype)
            margin = float(nc.get("margin_fraction", 0.25)) * float((j.amax(0) - j.amin(0)).max())
            person = torch.cat([j.amin(0), j.amax(0)])
            if whole:  # the whole frame, mined outside the person's box grown by the margin
                exclude = person + torch.tensor([-margin, -margin, margin, margin], dtype=person.dtype)
                negs.append({"rgb": f["rgb"], "depth": depth, "exclude": exclude.to(torch.float64)})
                continue
            for (x1, y1, x2, y2) in background_boxes(h, w, person, int(nc.get("min_size", 48)), margin):
                negs.append({"rgb": f["rgb"][:, y1:y2 + 1, x1:x2 + 1], "depth": depth[:, y1:y2 + 1, x1:x2 + 1]})
        negs = [n for n in negs if min(n["rgb"].shape[-2:]) >= (self.fs + 2) * self.sbin]
        if self.learned:  # person-free tiles of the positives' crop size, so they batch with them
            side = int(self.pos_rgb.shape[-1])
            tiles = []
            for n in negs:
                h, w = n["rgb"].shape[-2:]
                if h < side or w < side or "exclude" in n:  # a tile could hold the person
                    continue
                for y in sorted({*range(0, h - side + 1, side), h - side}):
                    for x in sorted({*range(0, w - side + 1, side), w - side}):
                        tiles.append({"rgb": n["rgb"][:, y:y + side, x:x + side], "depth": n["depth"][:, y:y + side, x:x + side]})
            negs = tiles
        if not negs:
            raise ValueError("data: no negative images (no ROOT/negatives and no background strips of positive frames)")
        mine_n = D.shard(len(negs), self.ctx)
        self.negs = [negs[i] for i in mine_n]
        self.neg_ids = mine_n
        self.num_neg_frames = len(negs)
        self._neg_pyr: dict[int, Any] = {}
        self.info(f"{len(negs)} negative images ({len(self.negs)} on this rank)")

    def neg_pyramid(self, i: int):
        if i in self._neg_pyr:
            return self._neg_pyr[i]
        n = self.negs[i]
        p = _pyramid(self.backbone, n["rgb"][None], n["depth"][None], self.interval, self.pad, self.dtype, self.device)
        if self.tc["negatives"].get("cache_pyramids", True) and not self.learned:
            self._neg_pyr[i] = p
        return p

    def pos_pyramids(self, batch: int):
        """Pyramids of the warped positives, batch by batch, cut to the levels where a window
        can overlap a label box with IoU > iou (cached when ``positives.cache_pyramids``)."""
        from types import SimpleNamespace

        pc = self.tc["positives"]
        iou = float(pc.get("iou", 0.3))
        # centred equal-shape squares: IoU = (small/large)^2, so the window side must lie within
        # (sqrt(iou), 1/sqrt(iou)) x the label box side
        lo, hi = self.box_px * math.sqrt(iou), self.box_px / math.sqrt(iou)
        cache = getattr(self, "_pos_pyr", None)
        if cache is None:
            cache = self._pos_pyr = {}
        for s in range(0, self.pos_rgb.shape[0], batch):
            sl = slice(s, min(s + batch, self.pos_rgb.shape[0]))
            if s in cache:
                yield sl, cache[s]
                continue
            pyr = _pyramid(self.backbone, self.pos_rgb[sl], self.pos_depth[sl], self.interval, self.pad, self.dtype, self.device)
            win = pyr.scales * self.fs
            keep = ((win > lo) & (win < hi)).nonzero().flatten().tolist()
            if not keep:
                keep = [int(torch.argmin((torch.log(win) - math.log(self.box_px)).abs()))]
            a, b = keep[0], keep[-1] + 1
            sub = SimpleNamespace(levels=pyr.levels[a:b], scales=pyr.scales[a:b], padx=pyr.padx, pady=pyr.pady, first=a)
            if pc.get("cache_pyramids", True) and not self.learned:
                cache[s] = sub
            yield sl, sub

    # ---------------------------------------------------------------- stage 1
    def stage1(self) -> None:
        tc = self.tc
        cl = tc["clusters"]
        pt = cluster_part_types(self.all_points, list(self.skeleton.parents), self.cell_px, num_types=self.num_types,
                                restarts=int(cl.get("restarts", 100)), iters=int(cl.get("iters", 100)),
                                min_size=int(cl.get("min_size", 3)), seed=self.seed)
        self.types_all = pt.types
        self.pos_types = pt.types[self.pos_index]
        co = cooccurrence(pt.types, list(self.skeleton.parents), self.num_types)
        anchors0, _ = init_anchors(self.all_points, list(self.skeleton.parents), self.cell_px, pt.types, self.num_types)
        self.info(f"types: {int(pt.valid.sum())} of {pt.valid.numel()} (part, type) clusters kept")
        # positive windows at the label placement
        t1 = time.perf_counter()
        wins = []
        for sl, pyr in self.pos_pyramids(int(tc["positives"].get("batch", 16))):
            for j in range(sl.start, min(sl.stop, self.pos_rgb.shape[0])):
                lv, cells = label_placement(self.pos_points[j], self.box_px, pyr.scales, pyr.padx, pyr.pady, self.fs)
                level = pyr.levels[lv][j - sl.start]
                h, w = level.shape[-2:]
                cells[:, 0].clamp_(0, w - self.fs)
                cells[:, 1].clamp_(0, h - self.fs)
                wins.append(torch.stack([level[:, y:y + self.fs, x:x + self.fs] for x, y in cells.tolist()]).cpu())
        pos_w = torch.stack(wins)
        # random negative windows, spread over this rank's negative images
        g = torch.Generator().manual_seed(self.seed + 17 + self.ctx.rank)
        total = int(tc["negatives"].get("random_windows", 2000))
        per = max(1, math.ceil(total / max(len(self.negs) * self.ctx.world, 1)))
        neg_w = []
        for i in range(len(self.negs)):
            pyr = self.neg_pyramid(i)
            ex = self.negs[i].get("exclude")
            lv, cells = random_placements([tuple(l.shape[-2:]) for l in pyr.levels], per if ex is None else 3 * per, self.fs, g)
            if ex is not None:  # windows off the person only
                off = ~_overlaps(detection_boxes(cells[:, None], lv, pyr.scales, pyr.padx, pyr.pady, self.fs)[:, 0], ex)
                lv, cells = lv[off][:per], cells[off][:per]
            for l, (x, y) in zip(lv.tolist(), cells.tolist()):
                neg_w.append(pyr.levels[l][0, :, y:y + self.fs, x:x + self.fs].cpu())
        neg_w = torch.stack(neg_w)
        if self.ctx.active:
            pos_w = torch.cat(D.all_gather_objects(pos_w, self.ctx))
            neg_w = torch.cat(D.all_gather_objects(neg_w, self.ctx))
            order = torch.cat([torch.tensor(D.shard(self.num_pos_all, D.Context(r, self.ctx.world))) for r in range(self.ctx.world)])
            types = pt.types[order]
        else:
            types = self.pos_types
        s1 = tc["stage1"]
        filters, _ = train_rigid_templates(pos_w.to(self.dtype), types, neg_w.to(self.dtype), self.num_types,
                                           C=float(tc["sgd"]["C"]), pos_weight=float(tc["sgd"]["pos_weight"]),
                                           steps=int(s1.get("steps", 300)), lr=float(s1.get("lr", 0.01)))
        self.mixture = initial_mixture(list(self.skeleton.parents), anchors0, co, filters.to(self.dtype), sbin=self.sbin,
                                       interval=self.interval, groups=dict(self.backbone.groups), skeleton=self.skeleton)
        self.mixture.to(self.device)
        self.info(f"stage 1 ({time.perf_counter() - t1:.1f} s): {filters.shape[0] * filters.shape[1]} rigid templates from {pos_w.shape[0]} positives, "
                  f"{neg_w.shape[0]} random negative windows")

    def from_published(self, path: str) -> None:
        mix = _published_mixture(path)
        if mix.num_parts != self.skeleton.num_parts:
            raise ValueError(f"train.init_from: {path} has {mix.num_parts} parts, model.skeleton {self.skeleton.name!r} "
                             f"has {self.skeleton.num_parts}")
        if mix.channels != self.backbone.channels or mix.sbin != self.sbin:
            raise ValueError(f"train.init_from: {path} expects {mix.channels} channels at sbin {mix.sbin}; the features "
                             f"give {self.backbone.channels} at sbin {self.sbin} (use features=hog)")
        self.mixture = mix.to(device=self.device, dtype=self.dtype)
        self.interval = int(mix.interval)
        self.pos_types = None
        self.prior = {k: v.detach().clone() for k, v in self.mixture.named_parameters() if v.requires_grad}
        self.info(f"starting from {path} ({mix.num_parts} parts, types latent)")

    def rgb_from_published(self, path: str) -> None:
        """Start the RGB templates of the parts from a published pose-release model (real
        appearance), after stage 1 (whose depth templates, biases and springs stay).

        Each part takes the templates of the published part at the same joint (the
        skeletons' ``from_joints["parse"]`` rows are equal: the 10-part model's head, neck,
        shoulders, wrists, hips and ankles); each of its types the published type whose
        template is the most similar to its own stage-1 RGB template (cosine). With
        ``sgd.prior`` auto or init the regulariser is then ``½‖w − w₀‖²`` with ``w₀`` these
        RGB templates (the rest: 0), so stage 2 keeps them where the data do not object.
        """
        from dpm4d_torch.model.skeleton import load_skeleton

        pub = _published_mixture(path)
        rgb = self.mixture.groups.get("rgb")
        if rgb is None:
            raise ValueError(f"train.init_rgb_from: the features have no 'rgb' channel group ({dict(self.mixture.groups)})")
        g0, g1 = (int(v) for v in rgb)
        if pub.channels != g1 - g0 or pub.sbin != self.sbin or pub.filter_size != self.fs:
            raise ValueError(f"train.init_rgb_from: {path} has {pub.channels} channels, sbin {pub.sbin}, {pub.filter_size}x"
                             f"{pub.filter_size} templates; the model's RGB group has {g1 - g0} channels, sbin {self.sbin}, "
                             f"{self.fs}x{self.fs}")
        pub_sk = pub.skeleton if getattr(pub, "skeleton", None) is not None else load_skeleton("parse26")
        pairs = published_parts(self.skeleton, pub_sk)
        if not pairs:
            raise ValueError(f"train.init_rgb_from: no part of {self.skeleton.name!r} sits at the joint of a part of {pub_sk.name!r}")
        F = self.mixture.filters.data
        prior = torch.zeros_like(F)
        pub_f = pub.filters.detach().to(F)
        for p, q in pairs:
            cand = pub_f[pub.filter_index[q]]  # (T', C, fs, fs)
            cn = cand.flatten(1) / cand.flatten(1).norm(dim=1, keepdim=True).clamp_min(1e-12)
            for t in range(self.mixture.num_types):
                f = int(self.mixture.filter_index[p, t])
                own = F[f, g0:g1].flatten()
                k = int(torch.argmax(cn @ (own / own.norm().clamp_min(1e-12))))
                F[f, g0:g1] = cand[k]
                prior[f, g0:g1] = cand[k]
        self.prior = {"filters": prior}
        self.info(f"RGB templates of {len(pairs)} parts from {path} ({', '.join(self.skeleton.part_names[p] for p, _ in pairs)})")

    def prior_centres(self, params: list) -> list | None:
        """The regulariser's centre of every trained parameter (``train.sgd.prior``): None
        (``½‖w‖²``) for ``zero``; for ``init`` (``auto`` when the model starts from a published
        one) the published weights: all of them after ``init_from``, the RGB templates after
        ``init_rgb_from`` (0 elsewhere). The dual solver keeps ``½‖w‖²`` (``auto``) or refuses (``init``)."""
        sg = self.tc["sgd"]
        mode = str(sg.get("prior", "auto"))
        if mode not in ("auto", "zero", "init"):
            raise ValueError(f"train.sgd.prior: expected 'auto', 'zero' or 'init', got {mode!r}")
        published = bool(self.tc.get("init_from") or self.tc.get("init_rgb_from"))
        if mode == "zero" or (mode == "auto" and not published):
            return None
        dual = str(sg.get("solver", "minibatch")) == "dual" and not self.learned and not self.ctx.active
        if dual:
            if mode == "init":
                raise ValueError("train.sgd.prior=init: the dual solver solves ½‖w‖² only; use sgd.solver=full_batch")
            self.info("train.sgd.prior: ½‖w‖² with the dual solver (prior=init needs sgd.solver=full_batch)")
            return None
        if not self.prior:  # init_from (or prior=init from scratch): the starting weights
            self.prior = {k: v.detach().clone() for k, v in self.mixture.named_parameters() if v.requires_grad}
        named = dict(self.mixture.named_parameters())
        by_id = {id(v): k for k, v in named.items()}
        return [self.prior.get(by_id.get(id(p))) if id(p) in by_id else None for p in params]

    # ---------------------------------------------------------------- stage 2
    def relabel(self) -> ExampleBank:
        bank = ExampleBank(self.mixture.num_parts)
        pc = self.tc["positives"]
        for sl, pyr in self.pos_pyramids(int(pc.get("batch", 16))):
            lb = self.label_boxes[sl].to(self.dtype)
            ty = self.pos_types[sl] if self.pos_types is not None else None
            res = latent_positives(self.mixture, pyr.levels, pyr.scales, pyr.padx, pyr.pady, lb, ty,
                                   iou=float(pc.get("iou", 0.3)), radius=self.tc.get("radius", 8))
            for j, r in enumerate(res):
                if r is None:
                    continue
                if self.learned:  # keep the configuration itself: image, absolute level and cells
                    meta = torch.tensor([[sl.start + j, r["level"] + pyr.first, 0, 0]])
                    bank.add([torch.zeros(0)], r["cells"][None], r["types"][None], meta)
                    continue
                crops, local = crop_configurations(pyr.levels[r["level"]][j], r["cells"][None].to(pyr.levels[0].device), self.fs)
                meta = torch.tensor([[int(self.pos_index[sl.start + j]), r["level"] + pyr.first, int(r["cells"][0, 0]), int(r["cells"][0, 1])]])
                bank.add([c.cpu() for c in crops], local.cpu(), r["types"][None], meta)
        return bank

    def mine(self, cache: HardNegativeCache, r: int, bound: bool = False) -> int:
        """Mine this round's share of the negative images (``negatives.per_round`` of them,
        rotating through all; null: every image every round) into the cache. With ``bound``
        the cache is cut to its ``cache_size`` hardest after every image (the same entries as
        one cut at the end, as all scores are the current model's; memory stays at the bound)."""
        nc = self.tc["negatives"]
        new = 0
        n = len(self.negs)
        k = nc.get("per_round")
        todo = list(range(n)) if not k or k >= n else [(r * int(k) + j) % n for j in range(int(k))]
        if str(nc.get("select", "hardest")) not in ("hardest", "spread", "mixed"):
            raise ValueError(f"train.negatives.select: expected 'hardest', 'spread' or 'mixed', got {nc.get('select')!r}")
        viol = cells = 0
        thresh = float(nc.get("thresh", -1.0))
        seed = nc.get("seed_per_image")
        # the first round also takes every image's `seed_per_image` best root locations whatever
        # their score (see configs/train/default.yaml, negatives.seed_per_image)
        seeding = r == 0 and seed is not None and int(seed) > 0
        for i in todo:
            pyr = self.neg_pyramid(i)
            mx = nc.get("max_per_image")
            ex = self.negs[i].get("exclude")
            want = max(int(mx), int(seed)) if (seeding and mx is not None) else mx
            d = hard_negatives(self.mixture, pyr.levels, pyr.scales, pyr.padx, pyr.pady, thresh,
                               want if (ex is None or want is None) else 3 * int(want), radius=self.tc.get("radius", 8),
                               min_per_image=int(seed) if seeding else None, spread=str(nc.get("select", "hardest")) in ("spread", "mixed"),
                               hardest_share=0.5 if str(nc.get("select", "hardest")) == "mixed" else 0.0)[0]
            if ex is not None:  # a whole positive frame: only configurations that keep off the person
                d = _off_the_person(d, detection_boxes(d["cells"], d["level"], pyr.scales, pyr.padx, pyr.pady, self.fs), ex, want)
            viol += d["violating"]
            cells += d["cells_total"]
            if len(d["scores"]) == 0:
                continue
            # one entry per configuration: [image, level, root x, root y, configuration hash];
            # the configurations of one root location share its slack in the solver (the
            # reference's one slack per example), so a location's earlier configurations stay
            # constraints when the current model's best one there has moved
            chash = _config_hash(d["cells"], d["types"]) if nc.get("per_configuration", True) else torch.zeros_like(d["level"])
            keys = torch.stack([torch.full_like(d["level"], self.neg_ids[i]), d["level"], d["cells"][:, 0, 0], d["cells"][:, 0, 1],
                                chash], 1)
            if self.learned:
                payload = {"img": torch.full_like(d["level"], i), "level": d["level"], "cells": d["cells"], "types": d["types"]}
                new += cache.add(keys, d["scores"].to(torch.float64), payload)
                continue
            crops, local = [], []
            for l in d["level"].unique().tolist():
                sel = (d["level"] == l).nonzero().flatten()
                c, loc = crop_configurations(pyr.levels[l][0], d["cells"][sel].to(pyr.levels[0].device), self.fs)
                crops.append((sel, c, loc))
            order = torch.cat([s for s, _, _ in crops])
            flat_crops = [t.cpu() for _, c, _ in crops for t in c]
            flat_local = torch.cat([loc.cpu() for _, _, loc in crops])
            inv = torch.empty_like(order)
            inv[order] = torch.arange(order.numel())
            payload = {"crop": [flat_crops[k] for k in inv.tolist()], "pos": flat_local[inv], "types": d["types"]}
            new += cache.add(keys, d["scores"].to(torch.float64), payload)
            if bound and len(cache) > cache.capacity:
                cache.shrink(evict_easy=False)
        self.mine_stats = {"violating": viol, "cells": cells, "images": len(todo)}
        return new

    def mine_poses(self, cache: HardNegativeCache) -> int:
        """Wrong poses on the positives as hard negatives (``negatives.pose_per_image`` > 0): in
        every warped positive, the ``pose_per_image`` best root locations scoring >= ``thresh``
        whose configuration puts some part off its label (IoU <= ``pose_iou``) enter the cache
        like background negatives (a configuration of the person with, say, a hand on the
        torso must score below the margin too; the background images never ask for that)."""
        nc = self.tc["negatives"]
        k = int(nc.get("pose_per_image") or 0)
        if k <= 0 or self.learned:
            return 0
        thresh = float(nc.get("thresh", -1.0))
        piou = float(nc.get("pose_iou", 0.1))
        pc = self.tc["positives"]
        new = 0
        for sl, pyr in self.pos_pyramids(int(pc.get("batch", 16))):
            # more candidates than kept: the best ones are often right poses, which are skipped
            ds = hard_negatives(self.mixture, pyr.levels, pyr.scales, pyr.padx, pyr.pady, thresh, 4 * k,
                                radius=self.tc.get("radius", 8))
            shapes = [tuple(int(v) for v in lv.shape[-2:]) for lv in pyr.levels]
            for j, d in enumerate(ds):
                if len(d["scores"]) == 0:
                    continue
                gi = sl.start + j
                masks = overlap_masks(self.label_boxes[gi].to(torch.float64), shapes, pyr.scales, pyr.padx, pyr.pady,
                                      self.fs, piou)
                ok = torch.ones(len(d["scores"]), dtype=torch.bool)
                for n in range(len(d["scores"])):
                    m = masks[int(d["level"][n])]
                    c = d["cells"][n]
                    inb = (c[:, 1] < m.shape[1]) & (c[:, 0] < m.shape[2]) & (c >= 0).all(1)
                    right = torch.zeros(c.shape[0], dtype=torch.bool)
                    pi = inb.nonzero().flatten()
                    right[pi] = m[pi, c[pi, 1], c[pi, 0]].cpu()
                    ok[n] = bool(right.all())
                wrong = (~ok).nonzero().flatten()[:k]
                if wrong.numel() == 0:
                    continue
                lv, cells, types, sc = d["level"][wrong], d["cells"][wrong], d["types"][wrong], d["scores"][wrong]
                img = 1_000_000 + int(self.pos_index[gi])
                keys = torch.stack([torch.full_like(lv, img), lv, cells[:, 0, 0], cells[:, 0, 1], _config_hash(cells, types)], 1)
                crops, local = [], []
                for n in range(wrong.numel()):
                    c, loc = crop_configurations(pyr.levels[int(lv[n])][j], cells[n:n + 1].to(pyr.levels[0].device), self.fs)
                    crops.append(c[0].cpu())
                    local.append(loc.cpu())
                payload = {"crop": crops, "pos": torch.cat(local), "types": types}
                new += cache.add(keys, sc.to(torch.float64), payload)
        return new

    def image_scores(self, scorer, pos_bank, ip, cache, ineg) -> torch.Tensor:
        """Learned backbone: scores of positives ``ip`` and cached negatives ``ineg`` through the
        backbone (one pyramid of the batch's images, gradients to all parameters)."""
        rgb = [self.pos_rgb[int(pos_bank.meta[i, 0])] for i in ip.tolist()]
        dep = [self.pos_depth[int(pos_bank.meta[i, 0])] for i in ip.tolist()]
        lev = [pos_bank.meta[ip, 1]]
        cells = [pos_bank.positions[ip]]
        types = [pos_bank.types[ip]]
        if ineg.numel():
            for i in ineg.tolist():
                t = self.negs[int(cache.payload["img"][i])]
                rgb.append(t["rgb"])
                dep.append(t["depth"])
            lev.append(cache.payload["level"][ineg])
            cells.append(cache.payload["cells"][ineg])
            types.append(cache.payload["types"][ineg])
        n = len(rgb)
        r = torch.stack(rgb).to(device=self.device, dtype=self.dtype)
        d = torch.stack(dep).to(device=self.device, dtype=self.dtype) if self.backbone.uses_depth else None
        return scorer(None, torch.arange(n, device=self.device), torch.cat(lev).to(self.device), torch.cat(cells).to(self.device),
                      torch.cat(types).to(self.device), rgb=r, depth=d, interval=self.interval, pad=self.pad)

    def rescore_cache(self, cache: HardNegativeCache) -> None:
        if len(cache) == 0:
            return
        if self.learned:
            empty = ExampleBank(self.mixture.num_parts)
            with torch.no_grad():
                s = [self.image_scores(D.Scorer(self.mixture, self.backbone), empty, torch.zeros(0, dtype=torch.int64), cache,
                                       torch.arange(a, min(a + 32, len(cache)))).to(torch.float64).cpu()
                     for a in range(0, len(cache), 32)]
            cache.update_scores(torch.cat(s))
            return
        with torch.no_grad():
            s = []
            for a in range(0, len(cache), 256):
                b = min(a + 256, len(cache))
                s.append(score_batch(self.mixture, [t.to(self.device) for t in cache.payload["crop"][a:b]],
                                     cache.payload["pos"][a:b], cache.payload["types"][a:b]).to(torch.float64).cpu())
            cache.update_scores(torch.cat(s))

    def bank_scores(self, bank: ExampleBank) -> dict[int, float]:
        """Global positive index -> score of its latent configuration in ``bank``."""
        return dict(zip(bank.meta[:, 0].tolist(), self.scores_of(bank).tolist()))

    def pos_level(self, g: int, level: int) -> torch.Tensor:
        """``(C, h, w)`` level ``level`` (of :meth:`pos_pyramids`' cut) of global positive ``g``."""
        local = int((self.pos_index == int(g)).nonzero().flatten()[0])
        batch = int(self.tc["positives"].get("batch", 16))
        for sl, pyr in self.pos_pyramids(batch):
            if sl.start <= local < sl.stop:
                return pyr.levels[level][local - sl.start]
        raise IndexError(f"positive {g}: not on this rank")

    def scores_of(self, bank: ExampleBank) -> torch.Tensor:
        if self.learned:
            with torch.no_grad():
                sc = D.Scorer(self.mixture, self.backbone)
                out = [self.image_scores(sc, bank, torch.arange(a, min(a + 32, len(bank))), None, torch.zeros(0, dtype=torch.int64))
                       .to(torch.float64).cpu() for a in range(0, len(bank), 32)]
            return torch.cat(out) if out else torch.zeros(0, dtype=torch.float64)
        with torch.no_grad():
            out = []
            for a in range(0, len(bank), 256):
                idx = torch.arange(a, min(a + 256, len(bank)))
                out.append(score_batch(self.mixture, [bank.crops[i].to(self.device) for i in idx.tolist()],
                                       bank.positions[idx], bank.types[idx]).to(torch.float64).cpu())
            return torch.cat(out) if out else torch.zeros(0, dtype=torch.float64)

    # ---------------------------------------------------------------- checkpoints
    def save_state(self, r: int, cache: HardNegativeCache, opt, gen: torch.Generator) -> None:
        if self.learned:
            mine = {"keys": cache.keys, "payload": dict(cache.payload), "scores": cache.scores, "gen": gen.get_state()}
        else:
            mine = {"keys": cache.keys, "pos": cache.payload.get("pos"), "types": cache.payload.get("types"),
                    "scores": cache.scores, "gen": gen.get_state()}
        caches = D.all_gather_objects(mine, self.ctx)
        structured = D.all_gather_objects(self.poses.state_dict(), self.ctx)
        if not self.ctx.main:
            return
        state = {
            "round": r,
            "mixture": {k: v.detach().cpu().clone() for k, v in self.mixture.state_dict().items()},
            "mixture_config": self.mixture.config(),
            "backbone": {k: v.detach().cpu().clone() for k, v in self.backbone.state_dict().items()},
            "optimizer": opt.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "caches": caches,
            "structured": structured,
            "pos_types": self.pos_types_all_ranks(),
            "alpha": self.alpha_state(),
            "prior": {k: v.detach().cpu().clone() for k, v in self.prior.items()} if self.prior else None,
            "log": self.log,
            "world": self.ctx.world,
            "config": self.given,
        }
        _atomic_save(state, self.out / STATE_FILE)

    def alpha_state(self) -> dict:
        """The dual solver's variables (warm start of the next round): tensors only."""
        pa = getattr(self, "_alpha_pos", {})
        na = getattr(self, "_alpha_neg", {})
        k = torch.tensor(list(na.keys()), dtype=torch.int64) if na else torch.zeros(0, 5, dtype=torch.int64)
        return {"pos_index": torch.tensor(list(pa.keys()), dtype=torch.int64), "pos": torch.tensor(list(pa.values()), dtype=torch.float64),
                "neg_keys": k, "neg": torch.tensor(list(na.values()), dtype=torch.float64)}

    def load_alpha_state(self, st: dict | None) -> None:
        if not st:
            return
        self._alpha_pos = dict(zip(st["pos_index"].tolist(), st["pos"].tolist()))
        self._alpha_neg = dict(zip([tuple(k) for k in st["neg_keys"].tolist()], st["neg"].tolist()))

    def pos_types_all_ranks(self):
        return getattr(self, "types_all", None)

    def restore_cache(self, saved: dict, cache: HardNegativeCache) -> None:
        if saved["keys"] is None or saved["keys"].shape[0] == 0:
            return
        if "payload" in saved:  # learned backbone: the configurations themselves
            cache.add(saved["keys"], saved["scores"], saved["payload"])
            return
        crops = []
        for k, pos in zip(saved["keys"].tolist(), saved["pos"]):
            src, level, x, y = k[:4]
            pyr = self.neg_pyramid(self.neg_ids.index(src))
            crops.append(recrop_configuration(pyr.levels[level][0], (x, y), pos, self.fs))
        cache.add(saved["keys"], saved["scores"], {"crop": crops, "pos": saved["pos"], "types": saved["types"]})

    # ---------------------------------------------------------------- the loop
    def train(self) -> dict:
        tc = self.tc
        state_file = self.out / STATE_FILE
        resume = bool(tc.get("resume", True)) and state_file.is_file()
        saved = torch.load(state_file, weights_only=True) if resume else None
        if saved is not None and int(saved.get("world", 1)) != self.ctx.world:
            raise ValueError(f"{state_file}: written by {saved.get('world')} ranks, resuming with {self.ctx.world}")
        if tc.get("init_from") and tc.get("init_rgb_from"):
            raise ValueError("train.init_from and train.init_rgb_from: give one (a whole published model, or the RGB "
                             "templates of its parts)")
        if tc.get("init_from"):
            self.from_published(str(tc["init_from"]))  # also on resume: its weights are the prior's centre
        if saved is not None:
            from dpm4d_torch.model.dpm import MixtureOfParts  # noqa: F401  (the state holds its tensors)

            self.types_all = saved["pos_types"]
            if self.types_all is not None:
                self.pos_types = self.types_all[self.pos_index]
            self.mixture = self._mixture_from_state(saved)
            self.backbone.load_state_dict(saved["backbone"])
        elif not tc.get("init_from"):
            self.stage1()
            if tc.get("init_rgb_from"):
                self.rgb_from_published(str(tc["init_rgb_from"]))
        self.mixture.to(self.device)
        params = [p for p in self.mixture.parameters() if p.requires_grad]
        if self.learned:
            params += [p for p in self.backbone.parameters() if p.requires_grad]
        if saved is not None and saved.get("prior") is not None:
            self.prior = {k: v.to(device=self.device, dtype=self.dtype) for k, v in saved["prior"].items()}
        centres = self.prior_centres(params)
        opt = _instantiate(tc["optimizer"])(params)
        gen = torch.Generator().manual_seed(self.seed + 1 + self.ctx.rank)
        nc = tc["negatives"]
        cache = HardNegativeCache(int(nc.get("cache_size", 4000)), margin=-1.0)
        self.poses = PoseConstraints(StructuredSettings.from_config(tc.get("structured")))
        start = 0
        if saved is not None:
            opt.load_state_dict(saved["optimizer"])
            torch.set_rng_state(saved["torch_rng"])
            mine_state = saved["caches"][self.ctx.rank]
            gen.set_state(mine_state["gen"])
            self.restore_cache(mine_state, cache)
            self.load_alpha_state(saved.get("alpha"))
            self.poses.restore(saved.get("structured", [None] * self.ctx.world)[self.ctx.rank], self.pos_level, self.fs)
            self.log = list(saved["log"])
            start = int(saved["round"]) + 1
            self.info(f"resumed after round {start - 1} from {state_file}")
        scorer = D.wrap(D.Scorer(self.mixture, self.backbone if self.learned else None), self.ctx, self.device)
        sg = tc["sgd"]
        settings = SGDSettings(C=float(sg["C"]), pos_weight=float(sg["pos_weight"]), steps=int(sg["steps"]),
                               pos_batch=int(sg["pos_batch"]), neg_batch=int(sg["neg_batch"]))
        solver = str(sg.get("solver", "minibatch"))
        if solver not in ("dual", "full_batch", "minibatch"):
            raise ValueError(f"train.sgd.solver: expected 'dual', 'full_batch' or 'minibatch', got {solver!r}")
        if solver == "dual" and self.ctx.active:
            self.info("train.sgd.solver: 'dual' runs in one process; full_batch steps (DDP) under torchrun")
            solver = "full_batch"
        # a learned backbone changes the features at every step: no fixed linear example set
        full_batch = solver in ("full_batch", "dual") and not self.learned
        dual = solver == "dual" and not self.learned
        if self.poses.settings.active and (dual or not full_batch):
            # the constraints are solved with the round's fixed linear examples: not with a learned
            # backbone (its features move with every step) or the dual solver; said, not dropped silently
            why = "a learned backbone" if self.learned else f"sgd.solver={solver!r}"
            self.info(f"train.structured: off with {why} (the wrong-pose constraints need sgd.solver=full_batch "
                      "and a fixed backbone)")
            self.poses = PoseConstraints(dataclasses.replace(self.poses.settings, weight=0.0))
        floor = self.spring_floor
        ds = DualSettings(C=float(sg["C"]), pos_weight=float(sg["pos_weight"]), gap=float(sg.get("gap", 0.05)),
                          max_epochs=int(sg.get("max_epochs", 50)), spring_floor=floor)
        fb = FullBatchSettings(C=float(sg["C"]), pos_weight=float(sg["pos_weight"]), max_steps=int(sg.get("max_steps", 300)),
                               tol=float(sg.get("tol", 1e-3)), window=int(sg.get("window", 10)),
                               decay=float(sg.get("decay", 0.5)), min_lr_factor=float(sg.get("min_lr_factor", 0.05)))
        rounds = int(tc["rounds"])
        from tqdm import tqdm

        bar = tqdm(total=rounds, initial=start, desc="rounds", disable=not (self.ctx.main and tc.get("progress", True)))
        bank = None
        for r in range(start, rounds):
            t_round = time.perf_counter()
            bank = self.relabel()
            t_rel = time.perf_counter() - t_round
            new = self.mine(cache, r, bound=full_batch)
            pose_new = self.mine_poses(cache)
            new += pose_new
            struct = {"violated": 0, "new": 0, "wrong_parts": 0.0}
            if self.poses.settings.active:
                struct = self.poses.mine(self.mixture, self.pos_pyramids(int(tc["positives"].get("batch", 16))), self.label_boxes,
                                         self.pos_index, self.bank_scores(bank), self.fs, tc.get("radius", 8), _config_hash,
                                         self.poses.part_indices(self.skeleton))
                if len(self.poses) > self.poses.cache.capacity:
                    self.poses.cache.shrink(evict_easy=False)
            if full_batch and len(cache) > cache.capacity:
                # the bound holds for what is solved too: the cache_size hardest (all scores are
                # the current model's: the new ones just mined, the others rescored last round)
                cache.shrink(evict_easy=False)
            t_mine = time.perf_counter() - t_round - t_rel
            n_pos = int(D.all_sum(len(bank), self.ctx))
            n_neg = int(D.all_sum(len(cache), self.ctx))
            inner = self.bar(fb.max_steps + 1 if full_batch else settings.steps, f"sgd round {r}")

            def score_fn(ip, ineg, bank=bank):
                if self.learned:
                    s = self.image_scores(scorer, bank, ip, cache, ineg)
                    return s[: ip.numel()], s[ip.numel():]
                crops = [bank.crops[i].to(self.device) for i in ip.tolist()] + [cache.payload["crop"][i].to(self.device) for i in ineg.tolist()]
                pos = torch.cat([bank.positions[ip], cache.payload["pos"][ineg] if ineg.numel() else bank.positions[:0]])
                typ = torch.cat([bank.types[ip], cache.payload["types"][ineg] if ineg.numel() else bank.types[:0]])
                s = score_batch(scorer, crops, pos, typ)
                return s[: ip.numel()], s[ip.numel():]

            def progress(step, loss, inner=inner):
                inner.update(1)
                inner.set_postfix(loss=f"{loss:.4f}")

            if dual:
                stats = self.solve_dual(bank, cache, ds, torch.Generator().manual_seed(self.seed + 7 + 1000 * r))
            elif full_batch:
                stats = self.solve_round(bank, cache, params, n_pos, n_neg, fb, progress, centres)
            else:
                stats = sgd_round(score_fn, params, opt, n_pos, n_neg, settings, gen, local_pos=len(bank), local_neg=len(cache), centres=centres,
                                  after_step=lambda: project_springs_(self.mixture.springs.data, self.spring_floor), progress=progress)
            inner.close()
            t_sgd = time.perf_counter() - t_round - t_rel - t_mine
            self.rescore_cache(cache)
            pos_local = self.scores_of(bank)
            pos_scores = torch.cat(D.all_gather_objects(pos_local, self.ctx))
            struct_hinge, struct_left = 0.0, 0
            if self.poses.settings.active:
                struct_left = self.poses.rescore(self.mixture, dict(zip(bank.meta[:, 0].tolist(), pos_local.tolist())), self.device)
                struct_hinge = float(D.all_sum(self.poses.objective_term(bank.meta[:, 0], float(sg["C"])), self.ctx))
                self.poses.cache.shrink(evict_easy=False)
            neg_scores = torch.cat(D.all_gather_objects(cache.scores.clone(), self.ctx))
            # a root location's cached configurations share one slack (its highest score)
            neg_root = torch.cat(D.all_gather_objects(_root_max(cache.keys, cache.scores), self.ctx))
            with torch.no_grad():
                hinge = float(sg["C"]) * (float(sg["pos_weight"]) * torch.relu(1 - pos_scores).sum() + torch.relu(1 + neg_root).sum())
                obj = float(regularizer(params, centres)) + float(hinge) + struct_hinge
            kept = int(D.all_sum(cache.shrink(evict_easy=bool(nc.get("evict_easy", True))), self.ctx))
            rec = {
                "round": r, "objective": obj, "hinge": float(hinge), "sgd_loss": stats["loss"], "positives": n_pos,
                "positives_total": self.num_pos_all, "hard_negatives_new": int(D.all_sum(new, self.ctx)),
                "pose_negatives_new": int(D.all_sum(pose_new, self.ctx)),
                "structured": self.poses.settings.active,
                "structured_violated": int(D.all_sum(struct["violated"], self.ctx)),
                "structured_new": int(D.all_sum(struct["new"], self.ctx)),
                "structured_wrong_parts": struct["wrong_parts"],
                "structured_cache": int(D.all_sum(len(self.poses), self.ctx)),
                "structured_violated_after": int(D.all_sum(struct_left, self.ctx)),
                "structured_hinge": struct_hinge,
                "hard_negatives": n_neg, "cache_after_shrink": kept,
                "pos_score_mean": float(pos_scores.mean()) if pos_scores.numel() else None,
                "pos_score_p5": positive_threshold(pos_scores) if pos_scores.numel() else None,
                "pos_score_min": float(pos_scores.min()) if pos_scores.numel() else None,
                "neg_score_max": float(neg_scores.max()) if neg_scores.numel() else None,
                "negative_locations": int(neg_root.numel()),
                "seconds": time.perf_counter() - t_round, "seconds_relabel": t_rel, "seconds_mine": t_mine,
                "seconds_sgd": t_sgd, "peak_rss_mb": _peak_rss_mb(),
                "violating": int(D.all_sum(self.mine_stats["violating"], self.ctx)),
                "root_cells": int(D.all_sum(self.mine_stats["cells"], self.ctx)),
                "sgd_steps": stats.get("steps"), "duality_gap": stats.get("gap"),
            }
            self.log.append(rec)
            if self.ctx.main:
                _atomic_text(self.out / "log.jsonl", "".join(dumps_json(x) + "\n" for x in self.log))
            bar.update(1)
            bar.set_postfix(obj=f"{obj:.3f}", neg=n_neg, pos=f"{rec['pos_score_mean']:.2f}" if pos_scores.numel() else "-")
            self.info(f"round {r}: objective {obj:.4f}, {n_pos} positives (mean score {rec['pos_score_mean']}), "
                      f"{n_neg} hard negatives ({rec['hard_negatives_new']} new, {kept} kept), {rec['seconds']:.1f} s")
            self.save_state(r, cache, opt, gen)
        bar.close()
        if bank is None:
            bank = self.relabel()
        pos_scores = torch.cat(D.all_gather_objects(self.scores_of(bank), self.ctx))
        thresh = positive_threshold(pos_scores, float(tc.get("thresh_percentile", 5.0))) if pos_scores.numel() else -1.0
        self.mixture.thresh = float(thresh)
        return {"thresh": thresh, "positives": int(pos_scores.numel())}

    def solve_dual(self, bank: ExampleBank, cache: HardNegativeCache, ds: "DualSettings", gen: torch.Generator) -> dict:
        """The round's problem solved in its dual (:func:`dual_coordinate_descent`), warm-started
        from the last round's dual variables of the positives (by index) and of the cache
        entries still there (by key)."""
        crops = list(bank.crops) + (list(cache.payload["crop"]) if len(cache) else [])
        pos = torch.cat([bank.positions, cache.payload["pos"]]) if len(cache) else bank.positions
        typ = torch.cat([bank.types, cache.payload["types"]]) if len(cache) else bank.types
        with torch.no_grad():
            ex = DenseExamples(self.mixture, crops, pos, typ)
        labels = torch.cat([torch.ones(len(bank)), -torch.ones(len(cache))]).to(device=self.device, dtype=self.dtype)
        groups = torch.cat([torch.arange(len(bank)), _root_groups(cache.keys, len(bank))])
        pa = getattr(self, "_alpha_pos", {})
        na = getattr(self, "_alpha_neg", {})
        pkeys = bank.meta[:, 0].tolist()
        nkeys = [tuple(k) for k in cache.keys.tolist()] if len(cache) else []
        alpha = torch.tensor([pa.get(k, 0.0) for k in pkeys] + [na.get(k, 0.0) for k in nkeys], dtype=torch.float64)
        res = dual_coordinate_descent(ex, labels, self.mixture, ds, groups=groups.to(self.device), alpha=alpha, generator=gen)
        del ex
        a = res["alpha"].cpu().tolist()
        self._alpha_pos = dict(zip(pkeys, a[: len(pkeys)]))
        self._alpha_neg = {k: v for k, v in zip(nkeys, a[len(pkeys):]) if v > 0}
        self.info(f"  dual: {res['epochs']} epochs, {res['updates']} updates, primal {res['objective']:.5f}, "
                  f"dual {res['dual']:.5f}, gap {100 * res['gap']:.1f} %")
        return {"loss": res["objective"], "steps": res["epochs"], "gap": res["gap"], "dual": res["dual"]}

    def solve_round(self, bank: ExampleBank, cache: HardNegativeCache, params, n_pos: int, n_neg: int,
                    fb: FullBatchSettings, progress, centres=None) -> dict:
        """The round's objective on its fixed examples (this rank's positives and cached
        negatives), minimised to convergence by full-batch steps (:func:`full_batch_round`)
        through the linear form of the score (:class:`LinearExamples`)."""
        crops = list(bank.crops) + (list(cache.payload["crop"]) if len(cache) else [])
        pos = torch.cat([bank.positions, cache.payload["pos"]]) if len(cache) else bank.positions
        typ = torch.cat([bank.types, cache.payload["types"]]) if len(cache) else bank.types
        extra = None
        if self.poses.settings.active and len(self.poses):
            # the wrong-pose constraints of the positives in this round's bank, after the cache's rows
            ent, own, loss = self.poses.rows_for(bank.meta[:, 0])
            pc = self.poses.cache.payload
            crops += [pc["crop"][i] for i in ent.tolist()]
            pos = torch.cat([pos, pc["pos"][ent]])
            typ = torch.cat([typ, pc["types"][ent]])
            rows = torch.arange(ent.numel()) + len(bank) + len(cache)
            extra = pair_hinge(own.to(self.device), rows.to(self.device), loss.to(device=self.device, dtype=self.dtype),
                               fb.C * self.poses.settings.weight)
        with torch.no_grad():
            lin = LinearExamples(self.mixture, crops, pos, typ)
        labels = torch.cat([torch.ones(len(bank)), -torch.ones(len(cache))]).to(device=self.device, dtype=self.dtype)
        groups = torch.cat([torch.arange(len(bank)), _root_groups(cache.keys, len(bank))])
        opt = _instantiate(self.tc["full_batch_optimizer"])(params)
        red = (lambda t: D.all_sum_tensor(t, self.ctx)) if self.ctx.active else None
        return full_batch_round(lambda: lin.scores(self.mixture), labels, params, opt, n_pos, n_neg, fb, all_sum=red,
                                after_step=lambda: project_springs_(self.mixture.springs.data, self.spring_floor), progress=progress,
                                groups=groups.to(self.device), extra_hinge=extra, centres=centres)

    def _mixture_from_state(self, saved: dict):
        from dpm4d_torch.model.dpm import MixtureOfParts

        st, cf = saved["mixture"], saved["mixture_config"]
        m = MixtureOfParts(cf["parents"], st["filters"], st["biases"], st["springs"], st["anchors"], st["filter_index"],
                           st["root_bias_index"], st["bias_index"], st["def_index"], sbin=cf["sbin"], interval=cf["interval"],
                           thresh=cf["thresh"], spring_layout=cf["spring_layout"],
                           groups={k: tuple(v) for k, v in cf["groups"].items()}, skeleton=self.skeleton, meta=cf.get("meta"))
        return m.to(device=self.device, dtype=self.dtype)

    # ---------------------------------------------------------------- outputs
    def write_outputs(self, summary: dict) -> None:
        if not self.ctx.main:
            return
        from dpm4d_torch.model.checkpoint import save_checkpoint
        from dpm4d_torch.model.dpm import DPMPoseEstimator

        est = DPMPoseEstimator(self.backbone, self.mixture, self.skeleton, radius=self.tc.get("radius", 8))
        extra = {"config": self.cfg, "skeleton": self.skeleton.name, "thresh": summary["thresh"],
                 "rounds": len(self.log), "seconds": time.perf_counter() - self.t0}
        save_checkpoint(self.out / "model.pt", est, extra)
        try:
            from dpm4d_torch.compat.pose_release import save_model
        except ImportError:
            save_model = None
            self.info("compat.pose_release.save_model is not available: model.mat not written")
        if save_model is not None:
            try:
                save_model(self.mixture, str(self.out / "model.mat"))
            except Exception as e:  # the RGB-D / learned layouts may not fit the published format
                self.info(f"model.mat not written: {e}")
        _atomic_text(self.out / "config.yaml", OmegaConf.to_yaml(OmegaConf.create(self.cfg)))
        if self.tc.get("pictures", True):
            self.pictures()

    def pictures(self) -> None:
        from dpm4d_torch.training.visualize import save_image, templates_picture, tree_picture

        m = self.mixture
        p, t = m.num_parts, m.num_types
        f = m.filters.detach().cpu().to(torch.float64)[m.filter_index.cpu()]  # (P, T, C, fs, fs)
        groups = {k: tuple(v) for k, v in m.groups.items() if k != "truncation"}
        save_image(self.out / "templates.png", templates_picture(f, groups, bs=8))
        parents = m.parents.tolist()
        for k in range(min(4, t)):
            types = [k] * p
            anchors = torch.zeros(p, 2)
            for i in range(1, p):
                l = types[parents[i]]
                row = m.def_index[i, l].cpu()
                if int(row[types[i]]) < 0:
                    ok = (row >= 0).nonzero().flatten()
                    types[i] = int(ok[0]) if ok.numel() else types[i]
                d = int(m.def_index[i, l, types[i]])
                if d >= 0:
                    anchors[i] = (m.anchors[d, :2].cpu() - 1).to(anchors.dtype)
            tf = torch.stack([f[i, types[i]] for i in range(p)])
            save_image(self.out / f"tree_type{k}.png", tree_picture(parents, anchors, tf, groups, bs=6))


def _config_hash(cells: torch.Tensor, types: torch.Tensor) -> torch.Tensor:
    """``(D,)`` int64 hash of configurations (cells relative to the root, types): a cache key column."""
    v = torch.cat([(cells - cells[:, :1]).flatten(1), types.flatten(1)], 1).to(torch.int64) + 1024
    h = torch.zeros(v.shape[0], dtype=torch.int64)
    for k in range(v.shape[1]):  # polynomial hash mod 2^63 (int64 arithmetic wraps)
        h = h * 1000003 + v[:, k]
    return h & ((1 << 62) - 1)


def _root_groups(keys: torch.Tensor | None, offset: int = 0) -> torch.Tensor:
    """``(N,)`` int64: the root location (image, level, x, y) of every cached entry, numbered from ``offset``."""
    if keys is None or keys.shape[0] == 0:
        return torch.zeros(0, dtype=torch.int64)
    return torch.unique(keys[:, :4], dim=0, return_inverse=True)[1] + offset


def _root_max(keys: torch.Tensor | None, scores: torch.Tensor) -> torch.Tensor:
    """``(G,)`` the highest score of every root location's cached configurations."""
    g = _root_groups(keys)
    if g.numel() == 0:
        return scores[:0].clone()
    n = int(g.max()) + 1
    return torch.full((n,), -math.inf, dtype=scores.dtype).scatter_reduce(0, g, scores, "amax", include_self=False)


def _peak_rss_mb() -> float:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except Exception:  # pragma: no cover
        return float("nan")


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
    from dpm4d_torch._config_checks import check_resume, check_train_config

    check_train_config(c)  # every setting, the data and output folders, before any work (ConfigError)
    out = Path(c["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    ctx = D.init(c["train"].get("distributed", {}).get("backend") if c["train"].get("distributed") else None)
    held = contextlib.ExitStack()
    # the same seed gives the same model: deterministic kernels (index_put with accumulation
    # in the backward of the template gathers is otherwise order-dependent on CPU)
    was_det = torch.are_deterministic_algorithms_enabled()
    was_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True, warn_only=True)
    # train.compile: the fused message-passing loops of inference (bit-identical answers, so
    # the same seed still gives the same model); null leaves DPM4D_COMPILE in charge
    from dpm4d_torch.inference import kernels

    was_compiled = kernels._state["enabled"]
    if c["train"].get("compile") is not None:
        kernels.use_compiled(bool(c["train"]["compile"]))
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
