"""Fixtures of the training tests: a tiny random mixture of parts (built with its public constructor),
and one tiny trained model of stick-figure frames."""

import pytest
import torch

from dpm4d_torch.model.dpm import MixtureOfParts


def tiny_model(dtype=torch.float64, parents=(-1, 0, 0), t=2, c=4, fs=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = len(parents)
    nf = p * t
    filters = torch.randn(nf, c, fs, fs, generator=g, dtype=torch.float64).to(dtype)
    fi = torch.arange(nf).view(p, t)
    nb = t + (p - 1) * t * t
    biases = torch.randn(nb, generator=g, dtype=torch.float64).to(dtype)
    bi = torch.full((p, t, t), -1, dtype=torch.long)
    di = torch.full((p, t, t), -1, dtype=torch.long)
    k = t
    for i in range(1, p):
        for l in range(t):
            for m in range(t):
                bi[i, l, m] = k
                di[i, l, m] = k - t
                k += 1
    nd = (p - 1) * t * t
    springs = (torch.rand(nd, 4, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([0.01, 0, 0.01, 0])).to(dtype)
    anchors = torch.zeros(nd, 3, dtype=torch.long)
    anchors[:, :2] = torch.randint(-2, 4, (nd, 2), generator=g)
    return MixtureOfParts(list(parents), filters, biases, springs, anchors, fi, torch.arange(t), bi, di,
                          sbin=4, interval=5, thresh=-1.0, groups={"all": (0, c)})


@pytest.fixture
def make_model():
    return tiny_model


@pytest.fixture(scope="session")
def stick_model(tmp_path_factory):
    """``(root, out)``: 2 subjects x 6 stick-figure frames, and one round of the default
    training on subject 1 (``out/model.pt``: centre offsets and size band fitted)."""
    from .scenes import write_scenes
    from .test_run import tiny_cfg
    from dpm4d_torch.training.run import run

    root = tmp_path_factory.mktemp("stick")
    write_scenes(root, frames_per_subject=6, subjects=2, seed=0)
    out = tmp_path_factory.mktemp("trained")
    run(tiny_cfg(root, out, rounds=1))
    return root, out
