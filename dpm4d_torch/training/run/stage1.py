"""Stage 1 of the trainer: part types, rigid templates, the initial model (or a published one), the regulariser's prior."""

from __future__ import annotations

import math
import time

import torch

from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.clustering import cluster_part_types, cooccurrence, init_anchors
from dpm4d_torch.inference.detect import part_boxes as detection_boxes
from dpm4d_torch.training.initial_model import initial_mixture
from dpm4d_torch.training.latent_svm import positive_threshold
from dpm4d_torch.training.negatives import random_placements
from dpm4d_torch.training.positives import label_placement
from dpm4d_torch.training.rigid import train_rigid_templates
from dpm4d_torch.training.run.frames import _overlaps
from dpm4d_torch.training.run.crops import _published_mixture, published_parts
from dpm4d_torch.model.skeleton import load_skeleton


class _Stage1:
    # ---------------------------------------------------------------- stage 1
    def stage1(self) -> None:
        ts = self.settings
        cl = ts.clusters
        pt = cluster_part_types(self.all_points, list(self.skeleton.parents), self.cell_px, num_types=self.num_types,
                                restarts=cl.restarts, iters=cl.iters, min_size=cl.min_size, seed=self.seed)
        self.types_all = pt.types
        self.pos_types = pt.types[self.pos_index]
        co = cooccurrence(pt.types, list(self.skeleton.parents), self.num_types)
        anchors0, _ = init_anchors(self.all_points, list(self.skeleton.parents), self.cell_px, pt.types, self.num_types)
        self.info(f"types: {int(pt.valid.sum())} of {pt.valid.numel()} (part, type) clusters kept")
        # positive windows at the label placement
        t1 = time.perf_counter()
        wins = []
        for sl, pyr in self.pos_pyramids(ts.positives.batch):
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
        total = ts.negatives.random_windows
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
        filters, _ = train_rigid_templates(pos_w.to(self.dtype), types, neg_w.to(self.dtype), self.num_types,
                                           C=ts.sgd.C, pos_weight=ts.sgd.pos_weight, steps=ts.stage1.steps, lr=ts.stage1.lr)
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
        self.published_thresh = float(mix.thresh)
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
        sg = self.settings.sgd
        mode = sg.prior
        if mode == "zero" or (mode == "auto" and not self.settings.published):
            return None
        dual = sg.solver == "dual" and not self.learned and not self.ctx.active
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

    def svm_constant(self, centred: bool) -> float:
        """The SVM constant of the rounds: ``sgd.prior_C`` while the regulariser is centred on
        a published model's weights (``centred``) and it is set, else ``sgd.C``. The smaller
        constant of a fine-tuning keeps more of what the published model knew: the 26-part
        model fine-tuned on domain A keeps 62.7 of PARSE's 66.2 PCK@0.2 on real photos at
        0.00005, 51.2 at the reference's 0.002 (docs/results/crossdomain.md)."""
        sg = self.settings.sgd
        return sg.prior_C if centred and sg.prior_C is not None else sg.C

    def final_threshold(self, pos_scores: torch.Tensor) -> float:
        """The detection threshold saved with the model: the ``thresh_percentile``-th
        percentile of the positives' scores (the reference), and, after ``init_from`` with
        ``thresh_at_most_published``, at most the published model's own. A fine-tuned model
        scores its own training frames high, so their percentile lies above the scores it
        gives another domain's people (domain B: no pose found at it); the published
        threshold was set by its authors on real photos."""
        ts = self.settings
        thresh = positive_threshold(pos_scores, ts.thresh_percentile) if pos_scores.numel() else -1.0
        pub = getattr(self, "published_thresh", None)
        if ts.init_from and pub is not None and ts.thresh_at_most_published and pub < thresh:
            self.info(f"threshold {thresh:.4f} (the positives' percentile) lowered to the published model's {pub:.4f} "
                      "(train.thresh_at_most_published)")
            thresh = pub
        return float(thresh)
