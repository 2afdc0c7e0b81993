"""The compiled window kernel gives the eager loop's values bit for bit, and falls back cleanly."""

from __future__ import annotations

import pytest
import torch

import dpm4d_torch.inference.kernels as kernels

DTYPES = [torch.float32, torch.float64]

# inductor's own use of a deprecated torch.jit decorator, not ours
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script_method` is deprecated:DeprecationWarning")


def _naive(shifted, pen, size, axis):
    out = []
    for j in range(pen.shape[1]):
        out.append(shifted.narrow(axis, j, size) - pen[:, j, None, None])
    return torch.stack(out).amax(dim=0)


@pytest.fixture(scope="module")
def compiled():
    """The compiled kernel (the C kernel of dpm4d_torch.inference.native, which takes
    precedence on CPU, switched off), or a skip naming why this machine cannot compile it."""
    from dpm4d_torch.inference import native

    native.use_native(False)
    kernels.use_compiled(True)
    x = torch.zeros(1, 3, 2)
    try:
        kernels._compiled(1)(x, torch.zeros(1, 2), 2)
    except Exception as e:  # no C++ toolchain here: nothing to compare
        kernels.use_compiled(None)
        native.use_native(None)
        pytest.skip(f"torch.compile is unavailable on this machine ({type(e).__name__})")
    try:  # the per-process check every compiled variant passes before its first use
        kernels._check_variant(1, *_case(0, torch.float32, 2, 3, 5, 17, 1), 3)
    except kernels.CompiledMismatch as e:
        kernels.use_compiled(None)
        native.use_native(None)
        pytest.skip(f"{e}: the per-process check keeps the eager loop here "
                    "(test_compiled_mismatch_falls_back_to_eager)")
    yield
    if not kernels.compiled_enabled():  # a variant failed its check mid-test: eager answers, nothing compiled tested
        kernels.use_compiled(None)
        native.use_native(None)
        pytest.skip("a compiled variant failed the per-process check on this machine; the eager loop ran")
    kernels.use_compiled(None)
    native.use_native(None)


def _case(seed, dtype, n, h, w, k, axis):
    g = torch.Generator().manual_seed(seed)
    shape = (n, h + k - 1, w) if axis == 1 else (n, h, w + k - 1)
    shifted = (torch.randn(shape, generator=g, dtype=torch.float64) * 3).to(dtype)
    shifted[0, ..., :2] = float("-inf")  # empty stretches, as padding makes them
    pen = (torch.rand(n, k, generator=g, dtype=torch.float64) - 0.2).to(dtype)
    return shifted, pen


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("axis", [1, 2])
def test_compiled_equals_eager(compiled, dtype, axis):
    k = 17 if axis == 1 else 15  # the default radii's windows (a new K compiles a new kernel)
    for seed, (n, h, w) in enumerate([(7, 9, 11), (3, 20, 4), (1, 1, 1)]):
        shifted, pen = _case(seed, dtype, n, h, w, k, axis)
        size = h if axis == 1 else w
        got = kernels.window_max(shifted, pen, size, axis)
        kernels.use_compiled(False)
        ref = kernels.window_max(shifted, pen, size, axis)
        kernels.use_compiled(True)
        assert got.shape == (n, h, w)
        assert torch.equal(got, ref)
        assert torch.equal(ref, _naive(shifted, pen, size, axis))
        if axis == 2:  # lines read through an index (shared maps)
            index = torch.arange(n).flip(0).repeat(2)
            got_i = kernels.window_max(shifted, pen.repeat(2, 1), size, axis, index=index)
            assert torch.equal(got_i, _naive(shifted[index], pen.repeat(2, 1), size, axis))


_TWO_THREADS = """
import torch
import dpm4d_torch.inference.kernels as kernels
from dpm4d_torch.inference import native
native.use_native(False)
kernels.use_compiled(True)
g = torch.Generator().manual_seed(0)
shifted = torch.randn(7, 9 + 16, 11, generator=g)
shifted[0, :, :2] = float("-inf")
pen = torch.rand(7, 17, generator=g) - 0.2
got = kernels.window_max(shifted, pen, 9, 1)
kernels.use_compiled(False)
assert kernels.compiled_enabled() is False and torch.equal(got, kernels.window_max(shifted, pen, 9, 1))
print("equal")
"""


def test_compiled_kernel_under_two_openmp_threads(compiled):
    """With OMP_NUM_THREADS=2 inductor's multi-threaded code for the window kernel corrupted
    the heap (the process aborted); the kernels compile single-threaded, and give the eager
    values there too."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "OMP_NUM_THREADS": "2", "DPM4D_COMPILE": "1"}
    out = subprocess.run([sys.executable, "-c", _TWO_THREADS], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("equal")


@pytest.mark.parametrize("dtype", DTYPES)
def test_eager_blocks(monkeypatch, dtype):
    monkeypatch.setitem(kernels._state, "enabled", False)
    shifted, pen = _case(4, dtype, 9, 6, 5, 5, 2)
    whole = kernels.window_max(shifted, pen, 5, 2)
    monkeypatch.setattr(kernels, "_BLOCK_ELEMS", 40)  # one map per block
    assert torch.equal(kernels.window_max(shifted, pen, 5, 2), whole)
    assert torch.equal(whole, _naive(shifted, pen, 5, 2))


def test_failed_compile_warns_and_falls_back(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no compiler in this test")

    monkeypatch.setitem(kernels._state, "enabled", True)
    monkeypatch.setitem(kernels._state, "fns", {1: broken, 2: broken})
    shifted, pen = _case(1, torch.float32, 2, 4, 3, 3, 1)
    with pytest.warns(RuntimeWarning, match="eager loop"):
        got = kernels.window_max(shifted, pen, 4, 1)
    assert torch.equal(got, _naive(shifted, pen, 4, 1))
    assert kernels.compiled_enabled() is False  # no second attempt


def test_compiled_mismatch_falls_back_to_eager(monkeypatch):
    """A compiled kernel that runs but gives other values (as inductor's code did under
    ATEN_CPU_CAPABILITY=avx2 on an AVX512 CPU) is caught by the per-process check before its
    first answer is used: a warning, the eager values, and no compiled kernel afterwards."""
    def wrong(shifted, pen, size):
        out = _naive(shifted, pen, size, 1)
        out[..., 1:] = 0.0
        return out

    monkeypatch.setitem(kernels._state, "enabled", True)
    monkeypatch.setitem(kernels._state, "checked", set())
    monkeypatch.setitem(kernels._state, "fns", {1: wrong})
    shifted, pen = _case(1, torch.float64, 2, 4, 3, 3, 1)
    with pytest.warns(RuntimeWarning, match="differs from the eager loop"):
        got = kernels.window_max(shifted, pen, 4, 1)
    assert torch.equal(got, _naive(shifted, pen, 4, 1))
    assert kernels.compiled_enabled() is False


def test_compiled_check_passes_a_correct_kernel(monkeypatch):
    calls = []

    def right(shifted, pen, size):
        calls.append(shifted.shape)
        return _naive(shifted, pen, size, 1)

    monkeypatch.setitem(kernels._state, "enabled", True)
    monkeypatch.setitem(kernels._state, "checked", set())
    monkeypatch.setitem(kernels._state, "fns", {1: right})
    shifted, pen = _case(1, torch.float32, 2, 4, 3, 3, 1)
    assert torch.equal(kernels.window_max(shifted, pen, 4, 1), _naive(shifted, pen, 4, 1))
    n_first = len(calls)
    kernels.window_max(shifted, pen, 4, 1)
    assert n_first > 2 and len(calls) == n_first + 1  # probes once per variant, then straight through
    assert kernels.compiled_enabled() is True


def test_environment_switch(monkeypatch):
    monkeypatch.setitem(kernels._state, "enabled", None)
    monkeypatch.setenv("DPM4D_COMPILE", "0")
    assert kernels.compiled_enabled() is False
    monkeypatch.setenv("DPM4D_COMPILE", "1")
    assert kernels.compiled_enabled() is True
    monkeypatch.delenv("DPM4D_COMPILE")
    assert kernels.compiled_enabled() is False  # eager unless asked


def test_warm_up(compiled):
    kernels.warm_up((7, 8), torch.float32, num_types=4)  # the default windows: compiled, no error
    kernels.warm_up(None, torch.float32)  # exhaustive search: nothing to compile
    with pytest.raises(ValueError):
        kernels.warm_up((7,), torch.float32)


def test_window_size(monkeypatch):
    monkeypatch.setitem(kernels._state, "enabled", True)
    assert [kernels.window_size(k) for k in (1, 15, 32, 33)] == [32, 32, 32, 64]
    monkeypatch.setitem(kernels._state, "enabled", False)
    assert [kernels.window_size(k) for k in (1, 15, 33)] == [1, 15, 33]


@pytest.mark.parametrize("dtype", DTYPES)
def test_distance_transform_compiled_equals_exhaustive(compiled, dtype):
    """With the compiled kernel (windows widened to its lengths) the packed transform still
    equals the exhaustive search, values and arg-max."""
    from dpm4d_torch.inference.distance_transform import PackedCanvas, packed_distance_transform

    g = torch.Generator().manual_seed(2)
    cv = PackedCanvas((30, 7, 3), (40, 6, 2))
    s = cv.pack([(torch.randn(5, h, w, generator=g, dtype=torch.float64) * 2).to(dtype) for h, w in zip(cv.heights, cv.widths)])
    w = (torch.rand(5, 4, generator=g, dtype=torch.float64) * 0.05 + torch.tensor([0.002, -0.02, 0.002, -0.02], dtype=torch.float64)).to(dtype)
    off = torch.randint(-5, 6, (5, 2), generator=g)
    v, a = packed_distance_transform(s, w, off, cv, radius=(7, 8))
    ve, ae = packed_distance_transform(s, w, off, cv, radius=None)
    assert torch.equal(v, ve)
    assert torch.equal(a, ae)


@pytest.mark.parametrize("dtype", DTYPES)
def test_best_child_compiled_equals_eager(compiled, dtype):
    g = torch.Generator().manual_seed(9)
    b, n, rc, m, t = 2, 7, 13, 5, 4
    vals = torch.randint(-3, 3, (b, n, rc), generator=g).to(dtype)  # small integers: many exact ties
    idx = torch.randint(0, n, (m, t), generator=g)
    bias = torch.randint(-1, 2, (m, t), generator=g).to(dtype)
    forb = torch.rand(m, t, generator=g) < 0.3
    forb[0] = True  # a row with every pair forbidden
    msg, kb = kernels.best_child(vals, idx, bias, forb)
    kernels.use_compiled(False)
    msg0, kb0 = kernels.best_child(vals, idx, bias, forb)
    kernels.use_compiled(True)
    assert torch.equal(msg, msg0) and torch.equal(kb, kb0)
    # against the definition: max over k, lowest k among ties
    cand = torch.where(forb[None, :, :, None], torch.tensor(-1e10, dtype=dtype),
                       vals[:, idx] + bias[None, :, :, None])  # (B, M, T, RC)
    best = cand.amax(dim=2)
    first = (cand == best[:, :, None]).to(torch.int64).argmax(dim=2)
    assert torch.equal(msg0, best) and torch.equal(kb0.long(), first)
