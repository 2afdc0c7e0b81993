"""The mixture of parts that stage 2 starts from: clusters, co-occurrences and rigid templates.

After the part types are clustered (:mod:`.clustering`) and the rigid templates trained
(:mod:`.rigid`), the joint model of equation 2 is initialised as the reference does
(fmp-reference "Training", "Spring init"):

- one filter per (part, type): the stage-1 template (or zeros);
- the v1.4 ``"pair"`` layout: one bias and one spring per (parent type, child type) pair
  that co-occurs among the positives; the other pairs are forbidden (index -1, scored
  -1e10); biases 0, springs ``w = [0.01, 0, 0.01, 0]`` on ``(dx², dx, dy², dy)``;
- anchors from the mean child-parent offset of the positives with that pair. The model
  stores the reference's 1-based anchor ``ax`` (``dx = x_par + ax - 1 - x_child`` on
  0-based cells) = the 0-based anchor of :func:`.clustering.init_anchors` plus 1.
"""

from __future__ import annotations

import torch

from dpm4d_torch._validation import check_tensor
from dpm4d_torch.model.dpm import MixtureOfParts
from dpm4d_torch.training.clustering import SPRING_INIT

__all__ = ["initial_mixture"]


def initial_mixture(
    parents: list[int],
    anchors0: torch.Tensor,
    cooc: torch.Tensor,
    filters: torch.Tensor,
    *,
    sbin: int,
    interval: int,
    groups: dict[str, tuple[int, int]],
    skeleton=None,
    thresh: float = -1.0,
) -> MixtureOfParts:
    """Build the ``"pair"``-layout :class:`MixtureOfParts` of the initial joint model.

    Args:
        parents: ``(P,)`` 0-based parents, -1 for the root.
        anchors0: ``(P, T, T, 2)`` 0-based anchors (cells) per (part, parent type, child type).
        cooc: ``(P, T, T)`` bool, the pairs that co-occur (others forbidden).
        filters: ``(P, T, C, fs, fs)`` initial templates (dtype of the model).
        sbin, interval, groups, skeleton, thresh: as :class:`MixtureOfParts`.

    Returns:
        the model (biases 0, springs ``[0.01, 0, 0.01, 0]``).
    """
    filters = check_tensor(filters, "filters", ["P", "T", "C", "fs", "fs"], floating=True)
    p, t = filters.shape[:2]
    anchors0 = check_tensor(anchors0, "anchors0", [p, t, t, 2], floating=True)
    cooc = check_tensor(cooc, "cooc", [p, t, t], dtypes=(torch.bool,))
    if len(parents) != p:
        raise ValueError(f"parents: expected {p} entries (one per part of filters), got {len(parents)}")
    dt = filters.dtype
    bias_index = torch.full((p, t, t), -1, dtype=torch.int64)
    def_index = torch.full((p, t, t), -1, dtype=torch.int64)
    anchors = []
    nb = t  # the root biases come first
    for i in range(1, p):
        if not bool(cooc[i].any()):
            raise ValueError(f"cooc: part {i} has no co-occurring (parent type, child type) pair")
        for l in range(t):
            for k in range(t):
                if bool(cooc[i, l, k]):
                    bias_index[i, l, k] = nb
                    def_index[i, l, k] = len(anchors)
                    ax, ay = (int(v) + 1 for v in anchors0[i, l, k].round().tolist())
                    anchors.append([ax, ay, 0])
                    nb += 1
    nd = len(anchors)
    springs = torch.tensor([list(SPRING_INIT)] * nd, dtype=dt).reshape(nd, 4)
    return MixtureOfParts(
        list(int(v) for v in parents),
        filters.reshape(p * t, *filters.shape[2:]).detach().clone(),
        torch.zeros(nb, dtype=dt),
        springs,
        torch.tensor(anchors, dtype=torch.int64).reshape(nd, 3),
        torch.arange(p * t, dtype=torch.int64).view(p, t),
        torch.arange(t, dtype=torch.int64),
        bias_index,
        def_index,
        sbin=sbin,
        interval=interval,
        thresh=thresh,
        spring_layout="pair",
        groups=groups,
        skeleton=skeleton,
    )
