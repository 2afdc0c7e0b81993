"""The trainer: set-up (positives, negatives), the loop of rounds and its solvers."""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import time
from pathlib import Path
from typing import Any

import torch

from dpm4d_torch.io import dumps_json
from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.examples import DenseExamples, ExampleBank, LinearExamples, score_batch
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
from dpm4d_torch.training.negatives import HardNegativeCache
from dpm4d_torch.training.positives import background_boxes, pad_beyond_frame, part_boxes
from dpm4d_torch.training.structured import PoseConstraints, pair_hinge
from dpm4d_torch.training.run.config import STATE_FILE, _DTYPES, _atomic_text, _instantiate, _merge_settings
from dpm4d_torch.training.run.frames import (
    _even_subset,
    _generated_rooms,
    _negative_photos,
    _clutter_negatives,
    _load_frames,
    _has_person_free_frames,
    _negative_frames,
    _segmenter,
    _training_sets,
)
from dpm4d_torch.training.run.crops import _placed_joints, _positive_crops, _pyramid
from dpm4d_torch.training.run.stage1 import _Stage1
from dpm4d_torch.training.run.stage2 import _Stage2, _config_hash, _root_groups, _root_max
from dpm4d_torch.training.run.checkpoints import _Checkpoints
from dpm4d_torch._train_settings import positive_sizing
from dpm4d_torch.training.run.settings import ModelSettings, TrainSettings, with_defaults
from dpm4d_torch.model.dpm import MixtureOfParts
from dpm4d_torch.model.skeleton import load_skeleton

logger = logging.getLogger(__package__)  # the trainer's messages keep the name dpm4d_torch.training.run


class _Trainer(_Stage1, _Stage2, _Checkpoints):
    def __init__(self, cfg: dict, ctx: D.Context):
        cfg = {**cfg, "train": with_defaults(cfg["train"])}  # the settings it lacks from configs/train/default.yaml
        self.cfg = cfg
        self.given = copy.deepcopy(cfg)  # as given (before train.by_skeleton): what a resume compares
        self.ctx = ctx
        self.t0 = time.perf_counter()
        self.model_settings = ModelSettings.from_config(cfg["model"])
        self.skeleton = load_skeleton(self.model_settings.skeleton)
        tc = cfg["train"]
        top = tc.get("by_skeleton") or {}
        if not isinstance(top, dict):
            raise ValueError(f"train.by_skeleton: expected a mapping skeleton -> settings, got {type(top).__name__}")
        merged = top.get(self.skeleton.name)
        if merged:  # in place: self.cfg (the checkpoint's config) holds the settings trained with
            _merge_settings(tc, merged, "train")
        self.settings = TrainSettings.from_config(tc)  # every setting, parsed once
        if merged:
            self.info(f"train: {self.skeleton.name} settings {merged} (train.by_skeleton)")
        self.prior: dict[str, torch.Tensor] = {}  # the regulariser's centres by parameter name (train.sgd.prior)
        self.dtype = _DTYPES[self.settings.dtype]
        dev = self.settings.device
        if dev == "auto":
            dev = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(dev)
        self.out = Path(cfg["out_dir"])
        self.seed = self.settings.seed
        self.spring_floor = self.settings.sgd.spring_floor
        self.log: list[dict] = []

    # ---------------------------------------------------------------- logging
    def info(self, msg: str) -> None:
        """A progress message (rank 0 only) to this module's logger: INFO with
        ``train.verbose`` (hydra's console and ``OUT/train.log``), DEBUG without."""
        if self.ctx.main:
            level = logging.INFO if self.settings.verbose else logging.DEBUG
            logger.log(level, "[train %7.1fs] %s", time.perf_counter() - self.t0, msg)

    def bar(self, total: int, desc: str):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, disable=not (self.ctx.main and self.settings.progress), leave=False)

    # ---------------------------------------------------------------- set-up
    def setup(self) -> None:
        cfg, ts = self.cfg, self.settings

        self.num_types = self.model_settings.num_types
        self.fs = self.model_settings.filter_size
        self.interval = self.model_settings.interval
        self.pad = max(self.fs - 2, 0)
        self.backbone = _instantiate(cfg["features"]).to(device=self.device, dtype=self.dtype)
        # a learned backbone (ConvBackbone) is trained end to end: no feature caches, examples
        # are (image, level, cells, types) re-scored through the backbone at every step
        self.learned = any(p.requires_grad for p in self.backbone.parameters())
        if self.learned and ts.positives.beyond_frame != "zeros":
            raise ValueError(f"train.positives.beyond_frame: {ts.positives.beyond_frame} needs a fixed feature "
                             "backbone (the positives' pyramids are masked once); a learned one (features=conv) takes zeros")
        self.sbin = int(self.backbone.sbin)
        torch.manual_seed(self.seed)
        # data, and the data.mix_with sets whose training frames (and person-free frames) join it
        sets = _training_sets(cfg, ts.num_frames)
        self.root = sets[0][1]
        for key, _, ds, _ in sets:
            if not getattr(ds, "has_depth", True) and getattr(self.backbone, "uses_depth", False):
                raise ValueError(f"{key}: {type(ds).__name__} gives RGB photos without depth; the features "
                                 f"({type(self.backbone).__name__}) need depth: train an RGB model (e.g. model=dpm26_rgb features=hog)")
        seg = _segmenter(cfg)
        bg = ts.segmented_background
        frames = []
        for key, root, ds, idx in sets:
            more = _load_frames(ds, idx, seg, self.dtype, bg)
            if more and frames and more[0]["joints"].shape != frames[0]["joints"].shape:
                raise ValueError(f"{key}: its frames have {more[0]['joints'].shape[0]} joints, data's "
                                 f"{frames[0]['joints'].shape[0]}: mix data sets of one joint layout")
            frames += more
            if key == "data":
                self.info(f"{len(idx)} training frames of {len(ds)} ({cfg['data'].get('train_subjects')}), "
                          f"rank {self.ctx.rank}/{self.ctx.world}")
            else:
                self.info(f"{len(idx)} more training frames of {len(ds)} from {root} ({key})")
        self.frames = frames  # kept for train.centre_offsets, fitted on them at the end
        if ts.positives.size_from == "auto":
            own = all(_has_person_free_frames(root) for _, root, _, _ in sets)  # every set: a user's among them is not
            sizing = positive_sizing("auto", own)
            ts = self.settings = dataclasses.replace(ts, positives=dataclasses.replace(ts.positives, size_from=sizing))
            if isinstance(cfg["train"].get("positives"), dict):  # the checkpoint's config says what was used
                cfg["train"]["positives"]["size_from"] = sizing
            self.info(f"positives sized from the {sizing} joints (positives.size_from auto: "
                      f"{'person-free frames in the data' if own else 'no person-free frames in the data'})")
        # every rank builds all positives' points (clustering needs all), keeps its shard's images
        pos = _positive_crops(frames, self.skeleton, ts, self.fs, self.sbin, self.dtype)
        self.num_pos_all = int(pos["points"].shape[0])
        mine = torch.tensor(D.shard(self.num_pos_all, self.ctx), dtype=torch.int64)
        self.all_points = pos["points"]
        self.pos_rgb, self.pos_depth = pos["rgb"][mine], pos["depth"][mine]
        self.pos_inside = None if pos["inside"] is None else pos["inside"][mine]
        self.pos_points = pos["points"][mine]
        self.pos_index = mine
        self.box_px, self.cell_px = pos["box"], pos["cell"]
        self.label_boxes = part_boxes(self.pos_points, self.box_px)
        self.info(f"{self.num_pos_all} positives (crops {tuple(pos['rgb'].shape[-2:])}, part box {self.box_px:.1f} px)")
        # negatives: empty scenes and the background strips of some positive frames (sharded)
        nc = ts.negatives
        # negatives.segmented: false keeps the negatives' depth as the sensor gives it (walls,
        # furniture), so that depth texture alone does not separate them from the people
        neg_seg = seg if nc.segmented else None
        negs = []
        for _, root, _, _ in sets:
            negs += _negative_frames(root, neg_seg, self.dtype, nc.max_frames, bg)
        rooms = nc.rooms(bool(negs))
        if rooms:
            negs += _generated_rooms(rooms, neg_seg, self.dtype, bg)
            self.info(f"{rooms} person-free rooms from the synthetic generator (negatives.generated_rooms)")
        photos = _negative_photos(nc.photos, nc.photos_max_side, bool(getattr(self.backbone, "uses_depth", False)),
                                  self.dtype, nc.photos_depth, neg_seg, bg)
        if photos:
            negs += photos
            self.info(f"{len(photos)} person-free photos from {nc.photos} (negatives.photos)")
        clutter = _clutter_negatives(nc.clutter, bool(getattr(self.backbone, "uses_depth", False)), self.dtype, neg_seg, bg)
        if clutter:
            negs += clutter
            self.info(f"{len(clutter)} generated clutter images (negatives.clutter)")
        whole = nc.positive_frames == "frames"
        for f in [frames[i] for i in _even_subset(len(frames), nc.strip_frames(len(frames)))]:
            j = f["joints"][_placed_joints(f)]
            h, w = f["rgb"].shape[-2:]
            depth = f["depth"] if (neg_seg is not None or seg is None) else f["dataset"][f["index"]]["depth"].to(self.dtype)
            margin = nc.margin_fraction * float((j.amax(0) - j.amin(0)).max())
            person = torch.cat([j.amin(0), j.amax(0)])
            if whole:  # the whole frame, mined outside the person's box grown by the margin
                exclude = person + torch.tensor([-margin, -margin, margin, margin], dtype=person.dtype)
                negs.append({"rgb": f["rgb"], "depth": depth, "exclude": exclude.to(torch.float64)})
                continue
            for (x1, y1, x2, y2) in background_boxes(h, w, person, nc.min_size, margin):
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
        if self.settings.negatives.cache_pyramids and not self.learned:
            self._neg_pyr[i] = p
        return p

    def pos_pyramids(self, batch: int):
        """Pyramids of the warped positives, batch by batch, cut to the levels where a window
        can overlap a label box with IoU > iou (cached when ``positives.cache_pyramids``)."""
        from types import SimpleNamespace

        pc = self.settings.positives
        iou = pc.iou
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
            levels = pyr.levels[a:b]
            if self.pos_inside is not None:  # positives.beyond_frame=padding (a test image's padding) or blank (0)
                levels = pad_beyond_frame(levels, pyr.scales[a:b], pyr.padx, pyr.pady, self.pos_inside[sl],
                                          self.backbone.truncation_channels, fill=pc.beyond_frame)
            sub = SimpleNamespace(levels=levels, scales=pyr.scales[a:b], padx=pyr.padx, pady=pyr.pady, first=a)
            if pc.cache_pyramids and not self.learned:
                cache[s] = sub
            yield sl, sub


    # ---------------------------------------------------------------- the loop
    def train(self) -> dict:
        ts = self.settings
        state_file = self.out / STATE_FILE
        resume = ts.resume and state_file.is_file()
        saved = torch.load(state_file, weights_only=True) if resume else None
        if saved is not None and int(saved.get("world", 1)) != self.ctx.world:
            raise ValueError(f"{state_file}: written by {saved.get('world')} ranks, resuming with {self.ctx.world}")
        if ts.init_from:  # (with init_rgb_from too: refused by TrainSettings.from_config)
            self.from_published(ts.init_from)  # also on resume: its weights are the prior's centre
        if saved is not None:
            self.types_all = saved["pos_types"]
            if self.types_all is not None:
                self.pos_types = self.types_all[self.pos_index]
            self.mixture = self._mixture_from_state(saved)
            self.backbone.load_state_dict(saved["backbone"])
        elif not ts.init_from:
            self.stage1()
            if ts.init_rgb_from:
                self.rgb_from_published(ts.init_rgb_from)
        self.mixture.to(self.device)
        params = [p for p in self.mixture.parameters() if p.requires_grad]
        if self.learned:
            params += [p for p in self.backbone.parameters() if p.requires_grad]
        if saved is not None and saved.get("prior") is not None:
            self.prior = {k: v.to(device=self.device, dtype=self.dtype) for k, v in saved["prior"].items()}
        centres = self.prior_centres(params)
        C = self.svm_constant(centres is not None)
        sg = ts.sgd
        if C != sg.C:
            self.info(f"train.sgd.prior_C: C = {C:g} while fine-tuning about the published weights (sgd.C {sg.C:g})")
        opt = _instantiate(ts.optimizer)(params)
        gen = torch.Generator().manual_seed(self.seed + 1 + self.ctx.rank)
        nc = ts.negatives
        cache = HardNegativeCache(nc.cache_size, margin=-1.0)
        self.poses = PoseConstraints(ts.structured)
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
        settings = SGDSettings(C=C, pos_weight=sg.pos_weight, steps=sg.steps, pos_batch=sg.pos_batch,
                               neg_batch=sg.neg_batch)
        solver = sg.solver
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
        ds = DualSettings(C=C, pos_weight=sg.pos_weight, gap=sg.gap, max_epochs=sg.max_epochs, spring_floor=floor)
        fb = FullBatchSettings(C=C, pos_weight=sg.pos_weight, max_steps=sg.max_steps, tol=sg.tol, window=sg.window,
                               decay=sg.decay, min_lr_factor=sg.min_lr_factor)
        rounds = ts.rounds
        from tqdm import tqdm

        bar = tqdm(total=rounds, initial=start, desc="rounds", disable=not (self.ctx.main and ts.progress))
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
                struct = self.poses.mine(self.mixture, self.pos_pyramids(ts.positives.batch), self.label_boxes,
                                         self.pos_index, self.bank_scores(bank), self.fs, ts.radius, _config_hash,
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
                struct_hinge = float(D.all_sum(self.poses.objective_term(bank.meta[:, 0], C), self.ctx))
                self.poses.cache.shrink(evict_easy=False)
            neg_scores = torch.cat(D.all_gather_objects(cache.scores.clone(), self.ctx))
            # a root location's cached configurations share one slack (its highest score)
            neg_root = torch.cat(D.all_gather_objects(_root_max(cache.keys, cache.scores), self.ctx))
            with torch.no_grad():
                hinge = C * (sg.pos_weight * torch.relu(1 - pos_scores).sum() + torch.relu(1 + neg_root).sum())
                obj = float(regularizer(params, centres)) + float(hinge) + struct_hinge
            kept = int(D.all_sum(cache.shrink(evict_easy=nc.evict_easy), self.ctx))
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
        thresh = self.final_threshold(pos_scores)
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
        opt = _instantiate(self.settings.full_batch_optimizer)(params)
        red = (lambda t: D.all_sum_tensor(t, self.ctx)) if self.ctx.active else None
        return full_batch_round(lambda: lin.scores(self.mixture), labels, params, opt, n_pos, n_neg, fb, all_sum=red,
                                after_step=lambda: project_springs_(self.mixture.springs.data, self.spring_floor), progress=progress,
                                groups=groups.to(self.device), extra_hinge=extra, centres=centres)

    def _mixture_from_state(self, saved: dict):
        st, cf = saved["mixture"], saved["mixture_config"]
        m = MixtureOfParts(cf["parents"], st["filters"], st["biases"], st["springs"], st["anchors"], st["filter_index"],
                           st["root_bias_index"], st["bias_index"], st["def_index"], sbin=cf["sbin"], interval=cf["interval"],
                           thresh=cf["thresh"], spring_layout=cf["spring_layout"],
                           groups={k: tuple(v) for k, v in cf["groups"].items()}, skeleton=self.skeleton, meta=cf.get("meta"))
        return m.to(device=self.device, dtype=self.dtype)


def _peak_rss_mb() -> float:
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    except Exception:  # pragma: no cover
        return float("nan")
