"""Tests of dpm4d_torch.kinematics.dh: batched FK (eqs. 7-8) vs a naive loop and pytorch-kinematics."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.kinematics.dh import build_chain, dh_matrices, forward_kinematics

DTYPES = [torch.float32, torch.float64]


def _random_table(gen: torch.Generator, dtype: torch.dtype) -> torch.Tensor:
    t = torch.empty(6, 4, dtype=torch.float64)
    t[:, 0] = (torch.rand(6, generator=gen, dtype=torch.float64) - 0.5) * 2 * math.pi
    t[:, 1] = torch.randn(6, generator=gen, dtype=torch.float64) * 50
    t[:, 2] = torch.rand(6, generator=gen, dtype=torch.float64) * 300
    t[:, 3] = (torch.rand(6, generator=gen, dtype=torch.float64) - 0.5) * 2 * math.pi
    return t.to(dtype)


def _naive_A(theta0, d, a, alpha, q):
    """Equation 7 written out entry by entry (Python floats)."""
    th = q + theta0
    ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha), math.sin(alpha)
    return [[ct, -ca * st, sa * st, a * ct], [st, ca * ct, -sa * ct, a * st], [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]]


def _matmul(A, B):
    return [[sum(A[i][k] * B[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def _naive_fk(table, q):
    """Plain loop over the batch and the six rows: ⁰T_k = A_1 ... A_k."""
    out = []
    for b in range(q.shape[0]):
        T = [[float(i == j) for j in range(4)] for i in range(4)]
        frames = [T]
        for i in range(6):
            row = table[b, i] if table.dim() == 3 else table[i]
            T = _matmul(T, _naive_A(*[float(v) for v in row], float(q[b, i])))
            frames.append(T)
        out.append(frames)
    return torch.tensor(out, dtype=torch.float64)


@pytest.mark.parametrize("dtype", DTYPES)
class TestForwardKinematics:
    def test_matches_naive_loop(self, dtype):
        gen = torch.Generator().manual_seed(0)
        table = _random_table(gen, dtype)
        q = ((torch.rand(9, 6, generator=gen, dtype=torch.float64) - 0.5) * 2 * math.pi).to(dtype)
        T = forward_kinematics(table, q)
        assert T.shape == (9, 7, 4, 4) and T.dtype == dtype
        ref = _naive_fk(table.double(), q.double())
        tol = 1e-9 if dtype == torch.float64 else 2e-3
        torch.testing.assert_close(T.double(), ref, atol=tol, rtol=0)

    def test_per_item_tables(self, dtype):
        gen = torch.Generator().manual_seed(1)
        tables = torch.stack([_random_table(gen, dtype) for _ in range(4)])
        q = torch.randn(4, 6, generator=gen, dtype=torch.float64).to(dtype)
        T = forward_kinematics(tables, q)
        for b in range(4):
            torch.testing.assert_close(T[b], forward_kinematics(tables[b], q[b : b + 1])[0])

    def test_frame0_identity_and_rigid(self, dtype):
        gen = torch.Generator().manual_seed(2)
        T = forward_kinematics(_random_table(gen, dtype), torch.randn(5, 6, generator=gen, dtype=dtype))
        eye = torch.eye(4, dtype=dtype).expand(5, 4, 4)
        torch.testing.assert_close(T[:, 0], eye)
        R = T[..., :3, :3]
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=dtype).expand_as(R), atol=tol, rtol=0)

    def test_hand_value(self, dtype):
        # Planar two-link arm: a2 = 300, a3 = 250, q2 = 90 deg -> end at (0, 300 + 250, 0) rotated.
        table = torch.zeros(6, 4, dtype=dtype)
        table[1, 2], table[2, 2] = 300.0, 250.0
        q = torch.zeros(1, 6, dtype=dtype)
        q[0, 1] = math.pi / 2
        T = forward_kinematics(table, q)
        torch.testing.assert_close(T[0, 6, :3, 3], torch.tensor([0.0, 550.0, 0.0], dtype=dtype), atol=1e-4, rtol=0)
        torch.testing.assert_close(T[0, 2, :3, 3], torch.tensor([0.0, 300.0, 0.0], dtype=dtype), atol=1e-4, rtol=0)

    def test_matches_pytorch_kinematics_chain(self, dtype):
        gen = torch.Generator().manual_seed(3)
        table = _random_table(gen, dtype)
        q = torch.randn(6, 6, generator=gen, dtype=dtype)
        chain = build_chain(table)
        fk = chain.forward_kinematics(q, end_only=False)
        T = forward_kinematics(table, q)
        tol = 1e-9 if dtype == torch.float64 else 2e-3
        for k in range(7):
            torch.testing.assert_close(fk[f"limb_frame{k}"].get_matrix(), T[:, k], atol=tol, rtol=0)

    def test_dh_matrices_product(self, dtype):
        gen = torch.Generator().manual_seed(4)
        table = _random_table(gen, dtype)
        q = torch.randn(3, 6, generator=gen, dtype=dtype)
        A = dh_matrices(table, q)
        T = forward_kinematics(table, q)
        tol = 1e-9 if dtype == torch.float64 else 2e-3
        torch.testing.assert_close(T[:, 3] @ A[:, 3], T[:, 4], atol=tol, rtol=0)

    def test_non_contiguous(self, dtype):
        gen = torch.Generator().manual_seed(5)
        table = _random_table(gen, dtype)
        q = torch.randn(6, 8, generator=gen, dtype=dtype).T[:, :6]
        assert not q.is_contiguous()
        torch.testing.assert_close(forward_kinematics(table, q), forward_kinematics(table, q.contiguous()))

    def test_errors(self, dtype):
        table = torch.zeros(6, 4, dtype=dtype)
        with pytest.raises(ValueError, match="dh"):
            forward_kinematics(torch.zeros(5, 4, dtype=dtype), torch.zeros(1, 6, dtype=dtype))
        with pytest.raises(ValueError, match="q"):
            forward_kinematics(table, torch.zeros(1, 5, dtype=dtype))
        with pytest.raises(ValueError, match="NaN"):
            forward_kinematics(table, torch.full((1, 6), float("nan"), dtype=dtype))
        other = torch.float64 if dtype == torch.float32 else torch.float32
        with pytest.raises(ValueError, match="dtype"):
            forward_kinematics(table, torch.zeros(1, 6, dtype=other))
        with pytest.raises(ValueError, match="batch"):
            forward_kinematics(torch.zeros(3, 6, 4, dtype=dtype), torch.zeros(2, 6, dtype=dtype))


def test_gradcheck_float64():
    gen = torch.Generator().manual_seed(6)
    table = _random_table(gen, torch.float64)
    q = torch.randn(2, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: forward_kinematics(table, x)[:, 6], (q,))
