"""Tests of dpm4d_torch.kinematics.dh: batched FK (eqs. 7-8) vs a naive loop and pytorch-kinematics."""

from __future__ import annotations

import math

import pytest
import torch

from dpm4d_torch.kinematics.dh import ChainPoints, build_chain, dh_matrices, forward_kinematics, limb_chains, sub_chain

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


class TestChainPoints:
    """ChainPoints (the lifting's candidate evaluator) against the pytorch-kinematics chains it is built from."""

    @staticmethod
    def _chain_frame(chain, name, q):
        return chain.forward_kinematics_tensor(q)[chain.frame_to_idx[name], :, :3, 3]

    @pytest.mark.parametrize("config", ["default"])
    def test_body_limbs_equal_the_chains_to_1e9_mm(self, config):
        from dpm4d_torch.kinematics.body import LIMBS, load_body

        body = load_body(config)
        chains = limb_chains(body.dh_tables(torch.float64), LIMBS)
        gen = torch.Generator().manual_seed(12)
        q = (torch.rand(3, 4, 40, 6, generator=gen, dtype=torch.float64) - 0.5) * 2 * math.pi
        for k in range(1, 7):
            got = ChainPoints(chains, f"_frame{k}")(q[..., :k])
            assert got.shape == (3, 4, 40, 3) and got.dtype == torch.float64
            for l, limb in enumerate(LIMBS):
                want = self._chain_frame(chains[l], f"{limb}_frame{k}", q[:, l].reshape(-1, 6))
                assert (got[:, l].reshape(-1, 3) - want).abs().max() <= 1e-9
        # and the chains are the DH product of eq. 8 (the body's tables)
        T = forward_kinematics(body.dh_tables()[2], q[:, 2].reshape(-1, 6))
        torch.testing.assert_close(ChainPoints(chains, "_frame6")(q)[:, 2].reshape(-1, 3), T[:, 6, :3, 3],
                                   atol=1e-9, rtol=0)

    @pytest.mark.parametrize("dtype", DTYPES)
    def test_random_tables(self, dtype):
        gen = torch.Generator().manual_seed(13)
        tables = torch.stack([_random_table(gen, torch.float64) for _ in range(3)])
        chains = limb_chains(tables)
        q = ((torch.rand(5, 3, 7, 6, generator=gen, dtype=torch.float64) - 0.5) * 6).to(dtype)
        got = ChainPoints(chains, "_frame6")(q)
        assert got.dtype == dtype
        tol = 1e-9 if dtype == torch.float64 else 2e-3
        for l in range(3):
            want = self._chain_frame(chains[l], f"limb{l}_frame6", q[:, l].reshape(-1, 6).double())
            torch.testing.assert_close(got[:, l].reshape(-1, 3).double(), want, atol=tol, rtol=0)

    def test_general_axes(self):
        """Joints about axes other than z (Rodrigues) against a hand-made pytorch-kinematics chain."""
        import pytorch_kinematics as pk

        gen = torch.Generator().manual_seed(14)
        dt = torch.float64

        def chain(axes):
            root = pk.Frame("c_frame0", link=pk.Link("l0"), joint=pk.Joint(dtype=dt))
            parent = root
            for i, ax in enumerate(axes, start=1):
                off = torch.eye(4, dtype=dt)
                off[:3, 3] = torch.randn(3, generator=gen, dtype=dt) * 100
                j = pk.Joint(f"q{i}", offset=pk.Transform3d(matrix=off.unsqueeze(0), dtype=dt), joint_type="revolute",
                             axis=ax, dtype=dt)
                f = pk.Frame(f"c_frame{i}", link=pk.Link(f"l{i}"), joint=j)
                parent.add_child(f)
                parent = f
            return pk.SerialChain(pk.Chain(root, dtype=dt), f"c_frame{len(axes)}", dtype=dt)

        axes = [(0.0, 1.0, 0.0), (0.6, 0.0, 0.8), (1.0, 0.0, 0.0)]
        chains = (chain(axes), chain([(0.0, 0.0, 1.0), (0.0, 0.8, 0.6), (0.48, 0.6, 0.64)]))
        q = torch.randn(2, 9, 3, generator=gen, dtype=dt)
        got = ChainPoints(chains, "_frame3")(q.unsqueeze(0))[0]
        for l in range(2):
            torch.testing.assert_close(got[l], self._chain_frame(chains[l], "c_frame3", q[l]), atol=1e-9, rtol=0)

    def test_chains_cached_and_errors(self):
        from dpm4d_torch.kinematics.body import load_body

        t = load_body().dh_tables()
        assert limb_chains(t) is limb_chains(t.clone())
        assert limb_chains(t)[0] is not limb_chains(t.float())[0]
        cp = ChainPoints(limb_chains(t), "_frame2")
        with pytest.raises(ValueError, match="q"):
            cp(torch.zeros(4, 5, 3, dtype=torch.float64))
        with pytest.raises(ValueError, match="frame"):
            ChainPoints(limb_chains(t), "_frame9")
        with pytest.raises(ValueError, match="dh_tables"):
            limb_chains(t[0])
        with pytest.raises(ValueError, match="frame_name"):
            sub_chain(limb_chains(t)[0], "no_such_frame")
        wrist = sub_chain(limb_chains(t)[0], "limb0_frame3")
        assert wrist is sub_chain(limb_chains(t)[0], "limb0_frame3") and wrist.n_joints == 3
