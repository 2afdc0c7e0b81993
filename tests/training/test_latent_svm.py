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


def _configurations(dtype, n=160, seed=1):
    """A tiny mixture and n labelled configurations on random crops (positives brighter under part 0)."""
    from tests.training.conftest import tiny_model
    from dpm4d_torch.training.examples import DenseExamples, LinearExamples

    m = tiny_model(dtype, parents=(-1, 0, 0, 1), t=2, c=4, fs=3)
    g = torch.Generator().manual_seed(seed)
    labels = torch.where(torch.rand(n, generator=g) < 0.3, 1.0, -1.0).to(dtype)
    crops = [torch.randn(4, 8, 8, generator=g, dtype=torch.float64).to(dtype) for _ in range(n)]
    for i in range(n):
        if labels[i] > 0:
            crops[i][:, 2:5, 2:5] += 1.0
    pos = torch.randint(0, 6, (n, 4, 2), generator=g)
    pos[:, 0] = 2
    typ = torch.randint(0, 2, (n, 4), generator=g)
    return m, labels, DenseExamples(m, crops, pos, typ), LinearExamples(m, crops, pos, typ)


@pytest.mark.parametrize("dtype", DTYPES)
def test_dense_examples_score_as_the_model(dtype):
    m, _, ex, lin = _configurations(dtype)
    s = ex.scores(m.filters.detach().reshape(m.filters.shape[0], -1), m.biases.detach(), m.springs.detach())
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(s, lin.scores(m).detach(), atol=tol, rtol=tol)
    # ||x_i||^2 of the feature vector: the score's gradient norm
    i = 7
    params = [m.filters, m.biases, m.springs]
    grads = torch.autograd.grad(lin.scores(m)[i], params)
    assert float(ex.sqnorm[i]) == pytest.approx(float(sum(gr.pow(2).sum() for gr in grads)), rel=1e-4)


def test_dual_coordinate_descent_solves_the_round():
    """The dual solver reaches the primal optimum (a long projected full-batch run) with one
    slack per group of negative rows, the springs above their floor, deterministically."""
    C = 0.05
    m, labels, ex, lin = _configurations(torch.float64)
    n = len(ex)
    groups = torch.arange(n)
    neg = (labels < 0).nonzero().flatten()
    groups[neg] = 10_000 + torch.arange(neg.numel()) // 2  # two configurations per negative location
    res = ls.dual_coordinate_descent(ex, labels, m, ls.DualSettings(C=C, gap=1e-3, max_epochs=500), groups=groups,
                                     generator=torch.Generator().manual_seed(0))
    assert res["gap"] <= 1e-3 and res["dual"] <= res["objective"]
    assert float(m.springs.detach()[:, [0, 2]].min()) >= 0.01 - 1e-12
    hinge = ls.slack_hinge(labels, C, 2.0, groups)
    got = float((ls.regularizer([m.filters, m.biases, m.springs]) + hinge(lin.scores(m).detach())).detach())
    assert got == pytest.approx(res["objective"], rel=1e-9)
    w_dcd = [p.detach().clone() for p in (m.filters, m.biases, m.springs)]
    # the primal by many projected full-batch steps from zero
    m2, _, _, lin2 = _configurations(torch.float64)
    params = [m2.filters, m2.biases, m2.springs]
    with torch.no_grad():
        for p in params:
            p.zero_()
        ls.project_springs_(m2.springs.data)
    st = ls.full_batch_round(lambda: lin2.scores(m2), labels, params, torch.optim.Adam(params, lr=0.01), int((labels > 0).sum()),
                             neg.numel(), ls.FullBatchSettings(C=C, max_steps=4000, tol=1e-6, window=50, min_lr_factor=1e-3),
                             groups=groups, after_step=lambda: ls.project_springs_(m2.springs.data))
    assert res["objective"] <= st["objective"] * (1 + 1e-3)
    assert st["objective"] <= res["objective"] * (1 + 2e-3)
    # deterministic, and a warm start from its own solution needs (almost) no step
    m3, _, ex3, _ = _configurations(torch.float64)
    again = ls.dual_coordinate_descent(ex3, labels, m3, ls.DualSettings(C=C, gap=1e-3, max_epochs=500), groups=groups,
                                       generator=torch.Generator().manual_seed(0))
    assert all(torch.equal(a, p.detach()) for a, p in zip(w_dcd, (m3.filters, m3.biases, m3.springs)))
    warm = ls.dual_coordinate_descent(ex3, labels, m3, ls.DualSettings(C=C, gap=1e-3, max_epochs=500), groups=groups,
                                      alpha=again["alpha"], generator=torch.Generator().manual_seed(1))
    assert warm["epochs"] == 0 and warm["objective"] == pytest.approx(res["objective"], rel=1e-9)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_regularizer_about_a_centre(dtype):
    from dpm4d_torch.training.latent_svm import regularizer

    g = torch.Generator().manual_seed(0)
    w = [torch.randn(3, 4, generator=g, dtype=torch.float64).to(dtype), torch.randn(5, generator=g, dtype=torch.float64).to(dtype)]
    c = [torch.randn(3, 4, generator=g, dtype=torch.float64).to(dtype), None]
    w[1][2] = -1e10  # a forbidden pair: never regularised
    want = 0.5 * ((w[0] - c[0]) ** 2).sum() + 0.5 * (w[1][[0, 1, 3, 4]] ** 2).sum()
    torch.testing.assert_close(regularizer(w, c), want)
    torch.testing.assert_close(regularizer(w, [None, None]), regularizer(w))
    with pytest.raises(ValueError, match="centres"):
        regularizer(w, c[:1])


def test_full_batch_round_rests_at_the_centre_without_data_pressure():
    """With every example far outside the margin the hinge is 0: J = ½‖w − w₀‖², minimised at w₀."""
    from dpm4d_torch.training.latent_svm import FullBatchSettings, full_batch_round

    w = torch.nn.Parameter(torch.tensor([3.0, -2.0, 0.5], dtype=torch.float64))
    centre = torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    x = torch.tensor([[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0]], dtype=torch.float64)
    labels = torch.tensor([1.0, -1.0], dtype=torch.float64)

    def scores():
        return x @ w + labels * 50.0  # +50 for the positive, -50 for the negative: no hinge

    opt = torch.optim.Adam([w], lr=0.05)
    res = full_batch_round(scores, labels, [w], opt, 1, 1, FullBatchSettings(C=1.0, max_steps=3000, tol=1e-9), centres=[centre])
    torch.testing.assert_close(w.detach(), centre, atol=1e-3, rtol=0)
    assert res["objective"] < 1e-5
