"""Tests of training.latent_svm: hinge loss, regulariser, spring projection, SGD vs the optimum."""

import numpy as np
import pytest
import scipy.optimize
import torch

from dpm4d_torch.training import latent_svm as ls

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_hinge_hand_computed(dtype):
    sp = torch.tensor([2.0, 0.5, -1.0], dtype=dtype)   # hinges 0, 0.5, 2
    sn = torch.tensor([-3.0, -0.5, 1.0], dtype=dtype)  # hinges 0, 0.5, 2
    got = ls.hinge_loss(sp, sn, C=0.1, pos_weight=2.0)
    torch.testing.assert_close(got, torch.tensor(0.1 * (2 * 2.5 + 2.5), dtype=dtype))
    assert float(ls.hinge_loss(sp[:0], sn[:0], C=1.0)) == 0.0
    with pytest.raises(ValueError, match="C"):
        ls.hinge_loss(sp, sn, C=0.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_regularizer_skips_forbidden(dtype):
    a = torch.tensor([1.0, 2.0], dtype=dtype)
    b = torch.tensor([[-1e10, 3.0]], dtype=dtype)
    torch.testing.assert_close(ls.regularizer([a, b]), torch.tensor(0.5 * 14, dtype=dtype))
    torch.testing.assert_close(ls.objective(torch.tensor([0.0], dtype=dtype), torch.tensor([0.0], dtype=dtype), [a], 1.0, 2.0),
                               torch.tensor(2.5 + 3.0, dtype=dtype))


@pytest.mark.parametrize("dtype", DTYPES)
def test_project_springs(dtype):
    w = torch.tensor([[-0.5, -0.2, 0.3, 0.1], [0.02, 5.0, -1.0, -3.0]], dtype=dtype, requires_grad=True)
    ls.project_springs_(w)
    torch.testing.assert_close(w.detach(), torch.tensor([[0.01, -0.2, 0.3, 0.1], [0.02, 5.0, 0.01, -3.0]], dtype=dtype))
    with pytest.raises(ValueError, match="springs"):
        ls.project_springs_(torch.zeros(3))


def _toy(dtype):
    g = torch.Generator().manual_seed(0)
    xp = torch.randn(40, 2, generator=g, dtype=torch.float64) * 0.7 + torch.tensor([1.5, 1.0])
    xn = torch.randn(80, 2, generator=g, dtype=torch.float64) * 0.7 - torch.tensor([1.0, 1.5])
    return xp.to(dtype), xn.to(dtype)


def _full_objective(theta, xp, xn, C, pw):
    w, b = theta[:2], theta[2]
    sp, sn = xp @ w + b, xn @ w + b
    return 0.5 * (theta ** 2).sum() + C * (pw * np.maximum(0, 1 - sp).sum() + np.maximum(0, 1 + sn).sum())


@pytest.mark.parametrize("dtype", DTYPES)
def test_sgd_reaches_the_svm_optimum(dtype):
    xp, xn = _toy(dtype)
    C, pw = 0.05, 2.0
    theta = torch.zeros(3, dtype=dtype, requires_grad=True)

    def score_fn(ip, ineg):
        return xp[ip] @ theta[:2] + theta[2], xn[ineg] @ theta[:2] + theta[2]

    opt = torch.optim.SGD([theta], lr=0.5, momentum=0.9)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=150, gamma=0.3)
    settings = ls.SGDSettings(C=C, pos_weight=pw, steps=1, pos_batch=20, neg_batch=40)
    g = torch.Generator().manual_seed(0)
    for _ in range(600):
        ls.sgd_round(score_fn, [theta], opt, 40, 80, settings, g)
        sched.step()
    xpn, xnn = xp.double().numpy(), xn.double().numpy()
    best = scipy.optimize.minimize(_full_objective, np.zeros(3), args=(xpn, xnn, C, pw), method="Nelder-Mead",
                                   options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000})
    got = _full_objective(theta.detach().double().numpy(), xpn, xnn, C, pw)
    assert got <= best.fun * 1.01 + 1e-6
    # and it separates the toy data almost perfectly
    acc = ((xp @ theta[:2] + theta[2] > 0).double().mean() + (xn @ theta[:2] + theta[2] < 0).double().mean()) / 2
    assert float(acc) > 0.95


def test_sgd_round_is_deterministic_and_calls_hooks():
    xp, xn = _toy(torch.float64)
    out = []
    for _ in range(2):
        theta = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        calls = []
        opt = torch.optim.SGD([theta], lr=0.1)
        st = ls.sgd_round(lambda ip, ineg: (xp[ip] @ theta[:2] + theta[2], xn[ineg] @ theta[:2] + theta[2]), [theta], opt, 40, 80,
                          ls.SGDSettings(C=0.1, steps=5), torch.Generator().manual_seed(3),
                          after_step=lambda: calls.append(1), progress=lambda s, l: None)
        assert len(calls) == 5 and st["steps"] == 5 and st["loss"] > 0
        out.append(theta.detach().clone())
    assert torch.equal(out[0], out[1])


@pytest.mark.parametrize("dtype", DTYPES)
def test_positive_threshold(dtype):
    s = torch.arange(101, dtype=dtype)
    assert ls.positive_threshold(s) == pytest.approx(5.0)
    assert ls.positive_threshold(torch.tensor([1.0, 3.0], dtype=dtype), 50) == pytest.approx(2.0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_full_batch_round_reaches_the_svm_optimum(dtype):
    xp, xn = _toy(dtype)
    C, pw = 0.05, 2.0
    theta = torch.zeros(3, dtype=dtype, requires_grad=True)
    x = torch.cat([xp, xn])
    labels = torch.cat([torch.ones(40), -torch.ones(80)]).to(dtype)
    calls = []
    st = ls.full_batch_round(lambda: x @ theta[:2] + theta[2], labels, [theta], torch.optim.Adam([theta], lr=0.05), 40, 80,
                             ls.FullBatchSettings(C=C, pos_weight=pw, max_steps=1000, tol=1e-4, window=10, min_lr_factor=1e-3),
                             after_step=lambda: calls.append(1))
    xpn, xnn = xp.double().numpy(), xn.double().numpy()
    best = scipy.optimize.minimize(_full_objective, np.zeros(3), args=(xpn, xnn, C, pw), method="Nelder-Mead",
                                   options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20000})
    got = _full_objective(theta.detach().double().numpy(), xpn, xnn, C, pw)
    assert got <= best.fun * 1.01 + 1e-6
    assert st["objective"] == pytest.approx(got, rel=1e-4) and st["objective_start"] > got
    assert len(calls) == st["steps"] and 0 < st["steps"] < 1000 and st["decays"] > 0
    acc = ((xp @ theta[:2] + theta[2] > 0).double().mean() + (xn @ theta[:2] + theta[2] < 0).double().mean()) / 2
    assert float(acc) > 0.95


def test_full_batch_round_stops_early_and_is_deterministic():
    xp, xn = _toy(torch.float64)
    x = torch.cat([xp, xn])
    labels = torch.cat([torch.ones(40), -torch.ones(80)]).double()
    out = []
    for _ in range(2):
        theta = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        st = ls.full_batch_round(lambda: x @ theta[:2] + theta[2], labels, [theta], torch.optim.Adam([theta], lr=0.05), 40, 80,
                                 ls.FullBatchSettings(C=0.05, max_steps=5000, tol=1e-3, window=10))
        assert st["steps"] < 5000  # the relative-decrease rule ends it
        out.append(theta.detach().clone())
    assert torch.equal(out[0], out[1])
