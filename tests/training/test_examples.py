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


def _all_rows_groups(model, crops, local, types, chunk):
    """What the example set held before the two passes: each template's windows all
    gathered, then :func:`_distinct_rows` of them (the reference for the two-pass build)."""
    from dpm4d_torch.training import examples as ex

    n, p, dev, dt, pos, typ, fid = ex._fixed_configurations(model, crops, local, types)
    out = []
    for k in range(model.filters.shape[0]):
        if not bool((fid == k).any()):
            continue
        x, inv = ex._distinct_rows(ex._rows_of(lambda: ex._template_windows(model, crops, pos, fid, n, chunk, dev, dt), k))
        out.append((k, x, inv))
    return out


@pytest.mark.parametrize("collide", [False, True])
@pytest.mark.parametrize("dtype", DTYPES)
def test_linear_examples_two_passes_keep_what_all_rows_give(dtype, collide, make_model, monkeypatch):
    """The two-pass build holds only distinct windows and gives, bit for bit, the rows and
    indices of all windows gathered and made distinct at once, across chunk borders (repeats
    in other chunks and in the same chunk); with every key equal (a hash collision) the
    byte check sends the templates to the exact fallback."""
    from dpm4d_torch.training import examples as ex

    if collide:
        monkeypatch.setattr(ex, "_row_keys", lambda w: torch.zeros(w.shape[0], dtype=torch.int64))
    model = make_model(dtype)
    g = torch.Generator().manual_seed(7)
    level = torch.randn(1, 4, 20, 24, generator=g, dtype=torch.float64).to(dtype)
    base = torch.stack([torch.randint(0, 22, (6, 3), generator=g), torch.randint(0, 18, (6, 3), generator=g)], -1)
    pick = torch.randint(0, 6, (29,), generator=g)
    cells = base[pick]
    cells[::3, 2] = torch.tensor([21, 17])  # some share the root and part 1 only
    types = torch.randint(0, 2, (6, 3), generator=g)[pick]
    crops, local = crop_configurations(level[0], cells, 3)
    lin = LinearExamples(model, crops, local, types, chunk=5)
    want = _all_rows_groups(model, crops, local, types, 5)
    assert [k for k, *_ in lin.groups] == [k for k, *_ in want]
    for (k, x, inv, _), (_, wx, winv) in zip(lin.groups, want):
        assert torch.equal(x, wx) and (inv is None) == (winv is None) and (inv is None or torch.equal(inv, winv))
    assert sum(x.shape[0] for _, x, _, _ in lin.groups) < 3 * cells.shape[0]  # repeats kept once
    full = model.score_configuration([level], torch.zeros(29, dtype=torch.long), torch.zeros(29, dtype=torch.long), cells, types)
    _assert_scores_as_the_model(lin, model, full, g, dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("active", [1.0, 0.5, 0.1, 0.0])
def test_linear_examples_gradient_reads_only_active_windows(dtype, active, make_model, device):
    """The scores' backward sums only the windows with a non-zero gradient (examples beyond
    their margin give none): the forward is the plain product's bit for bit, the gradient its
    value, whatever share of the examples is active (none: exactly zero)."""
    model = make_model(dtype).to(device)
    g = torch.Generator().manual_seed(11)
    level = torch.randn(1, 4, 20, 24, generator=g, dtype=torch.float64).to(device=device, dtype=dtype)
    n = 60
    base = torch.stack([torch.randint(0, 22, (n, 3), generator=g), torch.randint(0, 18, (n, 3), generator=g)], -1)
    pick = torch.randint(0, 25, (n,), generator=g)
    cells = base[pick]  # repeated windows: the gather from the distinct rows
    cells[::2, 2] = base[: n // 2, 2]
    types = torch.randint(0, 2, (25, 3), generator=g)[pick]
    crops, local = crop_configurations(level[0], cells, 3)
    lin = LinearExamples(model, crops, local, types)
    assert any(inv is not None for _, _, inv, _ in lin.groups)
    got, want = lin.scores(model), lin.scores(model, active_rows=False)
    assert torch.equal(got, want)
    w = torch.randn(n, generator=g, dtype=torch.float64).to(dtype)
    w[torch.rand(n, generator=g) >= active] = 0  # the hinge's zero gradient beyond the margin
    w = w.to(device)
    params = [model.filters, model.biases, model.springs]
    ga = torch.autograd.grad((got * w).sum(), params)
    gb = torch.autograd.grad((want * w).sum(), params)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    for a, b in zip(ga, gb):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol)
    if active == 0.0:
        assert not bool(ga[0].any())
