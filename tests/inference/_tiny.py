"""A tiny random mixture of parts for brute-force oracles (shared by the inference tests)."""

from __future__ import annotations

import torch

from dpm4d_torch.model.dpm import MixtureOfParts


def tiny_model(parents, t=2, c=3, fs=2, layout="pair", forbid=(), seed=0, dtype=torch.float64) -> MixtureOfParts:
    """Random templates/biases/springs; ``forbid``: (part, parent type, child type) triples."""
    g = torch.Generator().manual_seed(seed)
    p = len(parents)
    nf = p * t
    filters = torch.randn(nf, c, fs, fs, generator=g, dtype=torch.float64)
    bias_index = torch.full((p, t, t), -1, dtype=torch.long)
    def_index = torch.full((p, t, t), -1, dtype=torch.long)
    nb, nd = 1, 0
    for i in range(1, p):
        for l in range(t):
            for k in range(t):
                if (i, l, k) in forbid:
                    continue
                bias_index[i, l, k] = nb
                nb += 1
                if layout == "pair":
                    def_index[i, l, k] = nd
                    nd += 1
                else:
                    def_index[i, l, k] = (i - 1) * t + k
        if layout != "pair":
            nd = i * t
    biases = torch.randn(nb, generator=g, dtype=torch.float64) * 0.5
    springs = torch.rand(nd, 4, generator=g, dtype=torch.float64) * 0.3
    springs[:, 0] += 0.01
    springs[:, 2] += 0.01
    springs[:, 1] -= 0.15
    springs[:, 3] -= 0.15
    anchors = torch.zeros(nd, 3, dtype=torch.long)
    anchors[:, :2] = torch.randint(-1, 3, (nd, 2), generator=g)
    m = MixtureOfParts(
        parents, filters, biases, springs, anchors, torch.arange(nf).view(p, t),
        torch.zeros(t, dtype=torch.long), bias_index, def_index,
        sbin=4, interval=5, thresh=-1.0, spring_layout=layout,
    )
    return m.to(dtype)
