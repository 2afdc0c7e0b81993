"""The trainer's state after every round (resumption) and its outputs (model.pt, model.mat, config.yaml, pictures)."""

from __future__ import annotations

import time

import torch
from omegaconf import OmegaConf

from dpm4d_torch.training import distributed as D
from dpm4d_torch.training.examples import recrop_configuration
from dpm4d_torch.training.centre_offsets import fit_centre_offsets
from dpm4d_torch.training.part_size import fit_part_size_range
from dpm4d_torch.training.negatives import HardNegativeCache
from dpm4d_torch.training.run.config import STATE_FILE, _atomic_save, _atomic_text
from dpm4d_torch.model.checkpoint import save_checkpoint
from dpm4d_torch.model.dpm import DPMPoseEstimator
from dpm4d_torch.training.visualize import save_image, templates_picture, tree_picture


class _Checkpoints:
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


    # ---------------------------------------------------------------- outputs
    def write_outputs(self, summary: dict) -> None:
        if not self.ctx.main:
            return

        est = DPMPoseEstimator(self.backbone, self.mixture, self.skeleton, radius=self.settings.radius)
        extra = {"config": self.cfg, "skeleton": self.skeleton.name, "thresh": summary["thresh"],
                 "rounds": len(self.log)}
        if self.settings.centre_offsets:
            offsets, st = fit_centre_offsets(est, self.frames)
            est.centre_offsets = offsets
            extra["centre_offsets"] = {"frames": st["frames"], "of": st["of"]}
            self.info(f"centre offsets (train.centre_offsets) from the person detected in {st['frames']} of {st['of']} "
                      f"training frames: at most {float(offsets.norm(dim=-1).max()):.2f} box sides")
        if self.settings.part_size and est.uses_depth:
            band, st = fit_part_size_range(self.frames, self.skeleton, self.settings.positives.box_fraction,
                                           margin=2 ** (1 / self.mixture.interval))
            est.part_size_range = band
            extra["part_size"] = st
            if band is None:
                self.info("part size band (train.part_size): no training frame has a camera and depth under its "
                          "parts; none set")
            else:
                self.info(f"part size band (train.part_size) from {st['frames']} of {st['of']} training frames: "
                          f"{band[0]:.0f}-{band[1]:.0f} mm")
        extra["seconds"] = time.perf_counter() - self.t0
        save_checkpoint(self.out / "model.pt", est, extra)
        try:
            from dpm4d_torch.compat.pose_release import save_model  # deferred: scipy, for model.mat only
        except ImportError:
            save_model = None
            self.info("compat.pose_release.save_model is not available: model.mat not written")
        if save_model is not None:
            try:
                save_model(self.mixture, str(self.out / "model.mat"))
            except Exception as e:  # the RGB-D / learned layouts may not fit the published format
                self.info(f"model.mat not written: {e}")
        _atomic_text(self.out / "config.yaml", OmegaConf.to_yaml(OmegaConf.create(self.cfg)))
        if self.settings.pictures:
            self.pictures()

    def pictures(self) -> None:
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
