"""Structured margin constraints on the positives: the labelled pose beats the person's wrong poses.

The reference's latent SVM (fmp-reference "Training") constrains every score on its own:
the labelled configuration of a positive ``S(y+) >= 1``, every background configuration
``S(y) <= -1``. Nothing in it asks that a *wrong pose of the same person* (a raised hand
placed at the hip, where the arms-down types put it) score below the right one, and a
10-part model, whose hand is one template at the end of one long spring, settles there
(docs/training.md, "Accuracy of the 10-part RGB-D model": the training subjects' own
raised hands are missed). This adds the structured-SVM constraints

    S(y+_i) - S(y) >= Δ_i(y)     for every wrong configuration y of positive i,

with the loss ``Δ`` of :func:`dpm4d_torch.training.latent.most_violated` (``loss_per_part``
per part off its label, capped), one slack per positive over all its constraints, to the
round's objective: ``+ C · weight · Σ_i max(0, max_y Δ_i(y) - S(y+_i) + S(y))``. Every
round, loss-augmented inference on each positive's crop finds its most violated ``y``
(types latent, the root on the person; with the default per-part loss, for every part the
best configuration with that part off its label, so each part must win by a margin over
its best wrong placement); violated ones enter a bounded cache that, like the
hard negatives', keeps earlier constraints across rounds. With the configurations fixed
the term is convex in the parameters, so the full-batch solver minimises it exactly.
"""

from __future__ import annotations

import math

import torch

from dpm4d_torch._train_settings import StructuredSettings  # train.structured, parsed with the other settings
from dpm4d_torch._validation import check_tensor
from dpm4d_torch.training.examples import crop_configurations, recrop_configuration, score_batch
from dpm4d_torch.training.latent import most_violated
from dpm4d_torch.training.negatives import HardNegativeCache

__all__ = ["StructuredSettings", "PoseConstraints", "pair_hinge"]


def pair_hinge(owner_rows: torch.Tensor, rows: torch.Tensor, loss: torch.Tensor, weight: float):
    """``hinge(scores)``: ``weight · Σ_i max(0, max_{j of i} loss_j - s[owner_j] + s[rows_j])``.

    Args:
        owner_rows: ``(M,)`` int64 row of each constraint's positive in the score vector.
        rows: ``(M,)`` int64 row of each constraint's wrong configuration.
        loss: ``(M,)`` float, its margin ``Δ``.
        weight: multiplies the sum (``C · structured.weight``).

    Returns:
        a function of the ``(N,)`` scores giving the scalar term (differentiable); one slack
        per positive (the constraints of one positive share it).
    """
    m = owner_rows.shape[0]
    check_tensor(rows, "rows", [m], floating=False, nonempty=False)
    check_tensor(loss, "loss", [m], floating=True, nonempty=False)
    uniq, inv = torch.unique(owner_rows, return_inverse=True)

    def hinge(s):
        if m == 0:
            return s.sum() * 0
        v = loss.to(s.dtype) - s[owner_rows] + s[rows]
        worst = torch.full((uniq.numel(),), -math.inf, dtype=s.dtype, device=s.device).scatter_reduce(0, inv, v, "amax", include_self=False)
        return weight * torch.relu(worst).sum()

    return hinge


class PoseConstraints:
    """The cache of violated wrong-pose constraints of the positives, across rounds.

    Entries are keyed ``[positive, level, root x, root y, configuration hash]`` (``positive``:
    the global index of the warped positive; ``level``: its index in the positive's
    pyramid as :meth:`Trainer.pos_pyramids` gives it); payload ``crop`` / ``pos`` /
    ``types`` as the hard negatives', ``loss`` its margin and ``owner`` the positive. The
    cache's score of an entry is its violation ``Δ - S(y+) + S(y)`` (margin 0: entries
    below are satisfied).
    """

    def __init__(self, settings: StructuredSettings):
        self.settings = settings
        self.cache = HardNegativeCache(settings.cache_size, margin=0.0)

    def __len__(self) -> int:
        return len(self.cache)

    def part_indices(self, skeleton) -> list[int] | None:
        """The parts of the per-part losses (``parts``: names; null: every part but the root),
        then the root (0) where ``root`` is on; None for the Hamming loss."""
        if self.settings.loss == "hamming":
            return None
        if self.settings.parts is None:
            idx = list(range(1, skeleton.num_parts))
        else:
            idx = [skeleton.index(n) for n in self.settings.parts]
            if 0 in idx:
                raise ValueError(f"train.structured.parts: the root {skeleton.part_names[0]!r} is not a per-part loss; "
                                 "train.structured.root asks for its constraint")
        return idx + [0] if self.settings.root else idx

    def mine(self, model, batches, label_boxes: torch.Tensor, pos_index: torch.Tensor, pos_score: dict[int, float],
             filter_size: int, radius, config_hash, parts: list[int] | None = None) -> dict:
        """Loss-augmented inference on every positive; the violated ones enter the cache.

        Args:
            model: the current :class:`MixtureOfParts`.
            batches: ``(slice, pyramid)`` pairs of the positives (``Trainer.pos_pyramids``).
            label_boxes: ``(N, P, 4)`` this rank's label boxes.
            pos_index: ``(N,)`` global index of this rank's positives.
            pos_score: global index -> ``S(y+)`` of this round's latent positives.
            filter_size, radius: the model's template side and the DT window.
            config_hash: ``(cells, types) -> (D,)`` int64 key column.
            parts: :meth:`part_indices`.

        Returns:
            ``{"violated": k, "new": n, "wrong_parts": mean wrong parts of the violated}``.
        """
        st = self.settings
        keys, scores, crops, local, types, loss, owner = [], [], [], [], [], [], []
        wrong = 0
        for sl, pyr in batches:
            res = most_violated(model, pyr.levels, pyr.scales, pyr.padx, pyr.pady, label_boxes[sl].to(pyr.levels[0].dtype),
                                st.loss_per_part, st.max_loss, st.wrong_iou, parts=parts, radius=radius)
            for j, r in [(j, r) for j, rs in enumerate(res) for r in rs]:
                g = int(pos_index[sl.start + j])
                if r is None or r["loss"] <= 0 or g not in pos_score:
                    continue
                v = r["loss"] - pos_score[g] + r["score"]
                if v <= 0:
                    continue
                c, loc = crop_configurations(pyr.levels[r["level"]][j], r["cells"][None].to(pyr.levels[0].device), filter_size)
                keys.append(torch.cat([torch.tensor([g, r["level"], int(r["cells"][0, 0]), int(r["cells"][0, 1])]),
                                       config_hash(r["cells"][None], r["types"][None])]))
                scores.append(v)
                crops.append(c[0].cpu())
                local.append(loc.cpu())
                types.append(r["types"])
                loss.append(r["loss"])
                owner.append(g)
                wrong += int(r["wrong"].sum())
        if not keys:
            return {"violated": 0, "new": 0, "wrong_parts": 0.0}
        new = self.cache.add(torch.stack(keys), torch.tensor(scores, dtype=torch.float64),
                             {"crop": crops, "pos": torch.cat(local), "types": torch.stack(types),
                              "loss": torch.tensor(loss, dtype=torch.float64), "owner": torch.tensor(owner, dtype=torch.int64)})
        return {"violated": len(keys), "new": new, "wrong_parts": wrong / len(keys)}

    def rows_for(self, bank_owner: torch.Tensor):
        """The constraints whose positive is in this round's bank: ``(entries, owner rows, loss)``
        (cache indices, the bank row of each one's positive, its margin).

        Args:
            bank_owner: ``(N_pos,)`` global index of each bank row's positive.
        """
        if len(self.cache) == 0:
            e = torch.zeros(0, dtype=torch.int64)
            return e, e, torch.zeros(0, dtype=torch.float64)
        where = {int(g): i for i, g in enumerate(bank_owner.tolist())}
        own = self.cache.payload["owner"].tolist()
        ent = torch.tensor([k for k, g in enumerate(own) if g in where], dtype=torch.int64)
        orow = torch.tensor([where[own[k]] for k in ent.tolist()], dtype=torch.int64)
        return ent, orow, self.cache.payload["loss"][ent]

    def objective_term(self, bank_owner: torch.Tensor, C: float) -> float:
        """``C · weight · Σ_positives max(0, worst violation)`` over the positives of ``bank_owner``
        under the violations of the last :meth:`rescore` (the value of :func:`pair_hinge`'s term:
        one slack per positive)."""
        ent, own, _ = self.rows_for(bank_owner)
        worst = torch.zeros(bank_owner.numel(), dtype=torch.float64).scatter_reduce(0, own, self.cache.scores[ent], "amax")
        return C * self.settings.weight * float(worst.sum())

    def rescore(self, model, pos_score: dict[int, float], device) -> int:
        """Recompute every entry's violation under ``model`` (entries whose positive has no
        latent configuration this round keep theirs); returns the number still violated."""
        if len(self.cache) == 0:
            return 0
        with torch.no_grad():
            s = []
            for a in range(0, len(self.cache), 256):
                b = min(a + 256, len(self.cache))
                s.append(score_batch(model, [t.to(device) for t in self.cache.payload["crop"][a:b]],
                                     self.cache.payload["pos"][a:b], self.cache.payload["types"][a:b]).to(torch.float64).cpu())
        s = torch.cat(s)
        own = self.cache.payload["owner"].tolist()
        v = self.cache.scores.clone()
        for k, g in enumerate(own):
            if g in pos_score:
                v[k] = float(self.cache.payload["loss"][k]) - pos_score[g] + float(s[k])
        self.cache.update_scores(v)
        return int((v > 0).sum())

    def state_dict(self) -> dict:
        """Tensors only; the crops are cut again from the positives' pyramids on restore."""
        c = self.cache
        return {"keys": c.keys, "scores": c.scores, "pos": c.payload.get("pos"), "types": c.payload.get("types"),
                "loss": c.payload.get("loss"), "owner": c.payload.get("owner")}

    def restore(self, state: dict | None, level_of, filter_size: int) -> None:
        """Refill the cache from :meth:`state_dict` (``level_of(positive, level) -> (C, h, w)``
        the positive's padded pyramid level; ``filter_size`` the template side)."""
        if not state or state.get("keys") is None or state["keys"].shape[0] == 0:
            return
        crops = [recrop_configuration(level_of(k[0], k[1]), k[2:4], pos, filter_size)
                 for k, pos in zip(state["keys"].tolist(), state["pos"])]
        self.cache.add(state["keys"], state["scores"], {"crop": crops, "pos": state["pos"], "types": state["types"],
                                                        "loss": state["loss"], "owner": state["owner"]})
