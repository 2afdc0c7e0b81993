"""Tests of training.examples: scores on cached crops equal scores on the full level."""

import pytest
import torch

from dpm4d_torch.training.examples import ExampleBank, LinearExamples, crop_configurations, pad_crops, recrop_configuration

DTYPES = [torch.float32, torch.float64]


def _assert_scores_as_the_model(lin, model, full, g, dtype):
    """``lin``'s scores equal the model's ``full`` scores, and so do their gradients (it is the
    same linear function)."""
    got = lin.scores(model)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    torch.testing.assert_close(got, full, rtol=tol, atol=tol)
    w = torch.randn(full.shape[0], generator=g, dtype=torch.float64).to(dtype)
    ga = torch.autograd.grad((got * w).sum(), [model.filters, model.biases, model.springs], retain_graph=True)
    gb = torch.autograd.grad((full * w).sum(), [model.filters, model.biases, model.springs], retain_graph=True)
    for a, b in zip(ga, gb):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol)


@pytest.mark.parametrize("dtype", DTYPES)
def test_crop_scores_equal_full_level_scores(dtype, make_model):
    model = make_model(dtype)
    g = torch.Generator().manual_seed(1)
    level = torch.randn(1, 4, 20, 24, generator=g, dtype=torch.float64).to(dtype)
    d = 7
    cells = torch.stack([torch.randint(0, 24 - 3 + 1, (d, 3), generator=g),
                         torch.randint(0, 20 - 3 + 1, (d, 3), generator=g)], dim=-1)
    types = torch.randint(0, 2, (d, 3), generator=g)
    full = model.score_configuration([level], torch.zeros(d, dtype=torch.long), torch.zeros(d, dtype=torch.long), cells, types)
    crops, local = crop_configurations(level[0], cells, 3)
    assert all(c.shape[1] <= 20 and c.shape[2] <= 24 for c in crops)
    assert (local.amin(1) == 0).all()
    bank = ExampleBank(3)
    bank.add(crops, local, types, torch.arange(d * 4).view(d, 4))
    got = bank.score(model, torch.arange(d), chunk=3)
    torch.testing.assert_close(got, full, rtol=1e-5 if dtype == torch.float32 else 1e-12, atol=1e-5 if dtype == torch.float32 else 1e-12)
    # gradients reach the parameters
    got.sum().backward()
    assert model.filters.grad is not None and float(model.filters.grad.abs().sum()) > 0
    # selection and state round trip
    sub = ExampleBank.from_state_dict(bank.select(torch.tensor([5, 1])).state_dict())
    torch.testing.assert_close(sub.score(model, torch.arange(2)).detach(), full[[5, 1]].detach())
    assert sub.meta[:, 0].tolist() == [20, 4]


def test_pad_crops_and_errors():
    out = pad_crops([torch.ones(2, 3, 4), torch.ones(2, 5, 1)])
    assert out.shape == (2, 2, 5, 4) and float(out[0, :, 3:].sum()) == 0 and float(out[1, :, :, 1:].sum()) == 0
    with pytest.raises(ValueError, match="cells"):
        crop_configurations(torch.zeros(2, 5, 5), torch.tensor([[[3, 0]]]), 3)
    with pytest.raises(ValueError, match="crops"):
        pad_crops([])


@pytest.mark.parametrize("dtype", DTYPES)
def test_linear_examples_equal_score_configuration(dtype, make_model):
    model = make_model(dtype)
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():  # non-trivial biases and springs, so every term of the score counts
        model.biases.copy_(torch.randn(model.biases.shape, generator=g, dtype=torch.float64).to(dtype))
        model.springs.copy_(torch.rand(model.springs.shape, generator=g, dtype=torch.float64).to(dtype) * 0.2)
    level = torch.randn(1, 4, 20, 24, generator=g, dtype=torch.float64).to(dtype)
    d = 11
    cells = torch.stack([torch.randint(0, 24 - 3 + 1, (d, 3), generator=g),
                         torch.randint(0, 20 - 3 + 1, (d, 3), generator=g)], dim=-1)
    types = torch.randint(0, 2, (d, 3), generator=g)
    full = model.score_configuration([level], torch.zeros(d, dtype=torch.long), torch.zeros(d, dtype=torch.long), cells, types)
    crops, local = crop_configurations(level[0], cells, 3)
    lin = LinearExamples(model, crops, local, types, chunk=4)
    _assert_scores_as_the_model(lin, model, full, g, dtype)
    with pytest.raises(ValueError, match="positions"):
        LinearExamples(model, crops, local[:2], types)


@pytest.mark.parametrize("dtype", DTYPES)
def test_linear_examples_keep_shared_windows_once(dtype, make_model):
    """Configurations that share windows (the same root with other children, the same
    configuration twice) keep each distinct window once, and score and differentiate as
    the model does."""
    model = make_model(dtype)
    g = torch.Generator().manual_seed(3)
    level = torch.randn(1, 4, 20, 24, generator=g, dtype=torch.float64).to(dtype)
    cells = torch.tensor([[[4, 5], [8, 9], [12, 3]], [[4, 5], [8, 9], [2, 14]], [[4, 5], [8, 9], [12, 3]],
                          [[10, 10], [8, 9], [12, 3]]])
    types = torch.tensor([[0, 1, 1], [0, 1, 1], [0, 1, 1], [1, 1, 0]])
    d = cells.shape[0]
    full = model.score_configuration([level], torch.zeros(d, dtype=torch.long), torch.zeros(d, dtype=torch.long), cells, types)
    crops, local = crop_configurations(level[0], cells, 3)
    lin = LinearExamples(model, crops, local, types)
    # distinct (part, type, window): root (0,0)@(4,5) and (0,1)@(10,10); part 1 type 1 @(8,9) once;
    # part 2 type 1 @(12,3) and @(2,14), type 0 @(12,3)
    assert sum(x.shape[0] for _, x, _, _ in lin.groups) == 6
    assert sum(e.numel() for _, _, _, e in lin.groups) == 3 * d
    _assert_scores_as_the_model(lin, model, full, g, dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_recrop_configuration_is_the_crop_from_the_root_cell(dtype):
    g = torch.Generator().manual_seed(0)
    level = torch.randn(4, 20, 23, generator=g, dtype=torch.float64).to(dtype)
    cells = torch.tensor([[[9, 6], [4, 10], [12, 2]], [[0, 0], [15, 14], [3, 7]]])
    crops, local = crop_configurations(level, cells, 3)
    for d in range(2):
        again = recrop_configuration(level, cells[d, 0].tolist(), local[d], 3)
        assert torch.equal(again, crops[d])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_distinct_rows_match_bytes_wherever_rows_lie(dtype):
    """Equal rows are found by their bytes, at any position (a float dot product on some
    BLAS gives equal rows different values by their position), and a hash collision falls
    back to the exact sort."""
    from dpm4d_torch.training import examples as ex

    g = torch.Generator().manual_seed(5)
    base = torch.randn(37, 203, generator=g, dtype=torch.float64).to(dtype)
    pick = torch.randint(0, 37, (1000,), generator=g)
    x = base[pick]
    u, inv = ex._distinct_rows(x)
    assert u.shape[0] == torch.unique(pick).numel()
    assert torch.equal(u[inv], x)
    # -0.0 and 0.0 are different bytes: kept apart (a product of either is the same value)
    z = torch.zeros(3, 4, dtype=dtype)
    z[1, 2] = -0.0
    u, inv = ex._distinct_rows(z)
    assert u.shape[0] == 2 and torch.equal(u[inv], z)
    assert ex._distinct_rows(base)[1] is None  # all distinct


def test_distinct_rows_survive_a_hash_collision(monkeypatch):
    from dpm4d_torch.training import examples as ex

    x = torch.tensor([[1.0, 2.0], [3.0, 4.0], [1.0, 2.0], [5.0, 6.0]])
    monkeypatch.setattr(ex, "_row_keys", lambda w: torch.zeros(w.shape[0], dtype=torch.int64))
    u, inv = ex._distinct_rows(x)
    assert u.shape[0] == 3 and torch.equal(u[inv], x)
