"""Stage 2 of the trainer: latent positives, hard negatives mined into the cache, the scores of the examples."""

from __future__ import annotations

import math

import torch

from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.examples import ExampleBank, crop_configurations, score_batch
from dpm4d_torch.inference.detect import part_boxes as detection_boxes
from dpm4d_torch.training.latent import hard_negatives, latent_positives
from dpm4d_torch.training.negatives import HardNegativeCache
from dpm4d_torch.training.positives import overlap_masks
from dpm4d_torch.training.run.frames import _off_the_person


class _Stage2:
    # ---------------------------------------------------------------- stage 2
    def relabel(self) -> ExampleBank:
        bank = ExampleBank(self.mixture.num_parts)
        pc = self.settings.positives
        for sl, pyr in self.pos_pyramids(pc.batch):
            lb = self.label_boxes[sl].to(self.dtype)
            ty = self.pos_types[sl] if self.pos_types is not None else None
            res = latent_positives(self.mixture, pyr.levels, pyr.scales, pyr.padx, pyr.pady, lb, ty,
                                   iou=pc.iou, radius=self.settings.radius)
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
        nc = self.settings.negatives
        new = 0
        n = len(self.negs)
        k = nc.per_round
        todo = list(range(n)) if not k or k >= n else [(r * k + j) % n for j in range(k)]
        viol = cells = 0
        thresh = nc.thresh
        seed = nc.seed_per_image
        # the first round also takes every image's `seed_per_image` best root locations whatever
        # their score (see configs/train/default.yaml, negatives.seed_per_image)
        seeding = r == 0 and seed is not None and seed > 0
        for i in todo:
            pyr = self.neg_pyramid(i)
            mx = nc.max_per_image
            ex = self.negs[i].get("exclude")
            want = max(mx, seed) if (seeding and mx is not None) else mx
            d = hard_negatives(self.mixture, pyr.levels, pyr.scales, pyr.padx, pyr.pady, thresh,
                               want if (ex is None or want is None) else 3 * want, radius=self.settings.radius,
                               min_per_image=seed if seeding else None, spread=nc.select in ("spread", "mixed"),
                               hardest_share=0.5 if nc.select == "mixed" else 0.0)[0]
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
            chash = _config_hash(d["cells"], d["types"]) if nc.per_configuration else torch.zeros_like(d["level"])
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
        nc = self.settings.negatives
        k = nc.pose_per_image
        if k <= 0 or self.learned:
            return 0
        thresh = nc.thresh
        piou = nc.pose_iou
        new = 0
        for sl, pyr in self.pos_pyramids(self.settings.positives.batch):
            # more candidates than kept: the best ones are often right poses, which are skipped
            ds = hard_negatives(self.mixture, pyr.levels, pyr.scales, pyr.padx, pyr.pady, thresh, 4 * k,
                                radius=self.settings.radius)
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
        batch = self.settings.positives.batch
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
