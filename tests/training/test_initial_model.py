"""Tests of training.initial_model and training.rigid."""

import pytest
import torch

from dpm4d_torch.model.dpm import FORBIDDEN
from dpm4d_torch.training.initial_model import initial_mixture
from dpm4d_torch.training.rigid import train_rigid_templates

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_initial_mixture_rest_position_and_forbidden_pairs(dtype):
    parents = [-1, 0, 1]
    t = 2
    anchors0 = torch.zeros(3, t, t, 2, dtype=torch.float64)
    anchors0[1, :, :] = torch.tensor([0.0, 4.0])
    anchors0[2, 1, 0] = torch.tensor([-2.0, 3.0])
    anchors0[2, 0, 0] = torch.tensor([2.0, 3.0])
    cooc = torch.zeros(3, t, t, dtype=torch.bool)
    cooc[1] = True
    cooc[2, 1, 0] = cooc[2, 0, 0] = True
    filters = torch.randn(3, t, 4, 3, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64).to(dtype)
    m = initial_mixture(parents, anchors0, cooc, filters, sbin=4, interval=5, groups={"all": (0, 4)})
    assert m.num_parts == 3 and m.num_types == 2 and m.filters.dtype == dtype
    assert (m.def_index[2, :, 1] == -1).all() and (m.def_index[2, :, 0] >= 0).all()
    torch.testing.assert_close(m.springs.detach(), torch.tensor([[0.01, 0, 0.01, 0]] * 6, dtype=dtype))
    level = torch.randn(1, 4, 20, 20, generator=torch.Generator().manual_seed(1), dtype=torch.float64).to(dtype)
    z = torch.zeros(1, dtype=torch.long)
    # at the rest positions (0-based child = parent + anchor0) there is no deformation cost
    cells = torch.tensor([[[5, 2], [5, 6], [3, 9]]])
    types = torch.tensor([[1, 1, 0]])
    s = m.score_configuration([level], z, z, cells, types).detach()
    app = sum(float((filters[p, types[0, p]] * level[0, :, cells[0, p, 1]:cells[0, p, 1] + 3, cells[0, p, 0]:cells[0, p, 0] + 3]).sum())
              for p in range(3))
    assert float(s) == pytest.approx(app, abs=1e-4)
    # one cell away: cost 0.01
    cells2 = cells.clone()
    cells2[0, 2, 0] += 1
    s2 = m.score_configuration([level], z, z, cells2, types).detach()
    app2 = app - float((filters[2, 0] * level[0, :, 9:12, 3:6]).sum()) + float((filters[2, 0] * level[0, :, 9:12, 4:7]).sum())
    assert float(s2) == pytest.approx(app2 - 0.01, abs=1e-4)
    # forbidden pair
    s3 = m.score_configuration([level], z, z, cells, torch.tensor([[1, 1, 1]])).detach()
    assert float(s3) < FORBIDDEN / 2


@pytest.mark.parametrize("dtype", DTYPES)
def test_rigid_templates_separate_pattern_from_noise(dtype):
    g = torch.Generator().manual_seed(0)
    pattern = torch.randn(2, 2, 4, 3, 3, generator=g, dtype=torch.float64)  # (P, T, C, fs, fs)
    n, m = 60, 200
    types = torch.randint(0, 2, (n, 2), generator=g)
    noise = 0.5 * torch.randn(n, 2, 4, 3, 3, generator=g, dtype=torch.float64)
    pos = pattern[torch.arange(2)[None, :], types] + noise
    neg = 0.5 * torch.randn(m, 4, 3, 3, generator=g, dtype=torch.float64)
    f, b = train_rigid_templates(pos.to(dtype), types, neg.to(dtype), 2, C=0.05, steps=200, lr=0.05)
    assert f.shape == (2, 2, 4, 3, 3) and b.shape == (2, 2) and f.dtype == dtype
    for p in range(2):
        for t in range(2):
            cos = torch.nn.functional.cosine_similarity(f[p, t].double().flatten(), pattern[p, t].flatten(), dim=0)
            assert float(cos) > 0.8
            sel = types[:, p] == t
            sp = (pos[sel, p].to(dtype) * f[p, t]).sum((1, 2, 3)) + b[p, t]
            sn = (neg.to(dtype) * f[p, t]).sum((1, 2, 3)) + b[p, t]
            assert float((sp > 0).double().mean()) > 0.9 and float((sn < 0).double().mean()) > 0.9
