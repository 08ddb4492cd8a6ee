"""Non-convex QPs and contradictory bounds are refused before any backend is called.

Before this check, diag(1, -1) over a box was reported optimal by 15 of the 31 QP backends,
14 of them at the saddle point x = 0 (objective 0; the minimum is -0.5 at a corner).
"""
from __future__ import annotations

import re

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

import solvers.types as types
from solvers import available_backends, open_session, registry, solve
from solvers.backends import Backend, RawSolution
from solvers.types import NonConvexError, Status, check_convex

CALLS: list[str] = []


class SpyBackend(Backend):
    """Records that it was asked to solve (it must never be, for a refused problem)."""

    def solve(self, problem, warm):
        CALLS.append(self.name)
        return RawSolution(Status.ERROR, message="the spy does not solve")


@pytest.fixture
def spy(monkeypatch):
    monkeypatch.setitem(registry._registered, "test/spy", SpyBackend)
    CALLS.clear()
    return "test/spy"


def saddle(dense: bool = False) -> qpsolvers.Problem:
    P = np.diag([1.0, -1.0])
    return qpsolvers.Problem(P if dense else sp.csc_matrix(P), np.zeros(2), lb=-np.ones(2), ub=np.ones(2))


QP_BACKENDS = [b for b in available_backends() if b != "riccati"] + ["riccati"]


@pytest.mark.parametrize("dense", [False, True], ids=["sparse", "dense"])
def test_saddle_is_refused_by_every_backend_path(dense, spy):
    for backend in QP_BACKENDS + [spy]:
        with pytest.raises(NonConvexError, match=r"P is not positive semidefinite, so the QP is not convex: "
                                                 r"P has an eigenvalue of (at most )?-1\b.*along variables \[1\]"):
            solve(saddle(dense), backend)
    with pytest.raises(NonConvexError):  # a worker-process session validates in the parent
        solve(saddle(dense), spy, isolate=True)
    assert CALLS == []  # refused before the backend was asked


def test_contradictory_bounds_are_refused_by_every_backend(spy):
    problem = qpsolvers.Problem(sp.identity(3, format="csc"), np.zeros(3),
                                lb=np.array([0.0, 2.0, -1.0]), ub=np.array([1.0, 1.0, 1.0]))
    for backend in QP_BACKENDS + [spy]:
        with pytest.raises(ValueError, match=r"lb\[1\] = 2 > ub\[1\] = 1: the bounds of variable 1 contradict"):
            solve(problem, backend)
    assert CALLS == []
    problem.lb = np.array([0.0, 1.0, -np.inf])  # equal bounds and infinite ones are fine
    assert solve(problem, "clarabel", "high").success()


def test_psd_but_singular_p_passes_and_is_solved():
    # 1/2 (x1 + x2)^2 - (x1 + x2): minimised wherever x1 + x2 = 1, f = -1/2 (closed form)
    P = np.ones((2, 2))
    for M in (P, sp.csc_matrix(P)):
        res = solve(qpsolvers.Problem(M, -np.ones(2), lb=-np.ones(2), ub=np.ones(2)), "clarabel", "high")
        assert res.success() and res.objective == pytest.approx(-0.5, abs=1e-8)
        assert res.x.sum() == pytest.approx(1.0, abs=1e-8)
    check_convex(sp.csc_matrix((5, 5)))  # P = 0 (an LP) is convex
    check_convex(np.zeros((5, 5)))


def _smallest_eigenvalue_claim(message: str) -> float:
    return float(re.search(r"eigenvalue of (?:at most )?(\S+),", message).group(1))


def random_block_diagonal(rng, sizes, negative: set[int], margin: float) -> tuple[sp.csc_matrix, float]:
    """Symmetric blocks of the given sizes (some sparse inside), PSD except the blocks in
    ``negative``, which get the smallest eigenvalue -margin x their scale; returns (P, the
    exact smallest eigenvalue)."""
    blocks, lam_min = [], np.inf
    for i, m in enumerate(sizes):
        rank = max(1, m // 2)
        L = rng.standard_normal((m, rank)) * (rng.random((m, rank)) < min(0.6, 3.0 / m))  # large: sparse
        B = L @ L.T
        B[np.arange(m - 1), np.arange(1, m)] += 0.3  # a chain keeps the block one connected block
        B[np.arange(1, m), np.arange(m - 1)] += 0.3
        lam = np.linalg.eigvalsh(B)
        B -= lam[0] * np.eye(m)  # now exactly PSD with a zero eigenvalue
        if i in negative:
            B -= margin * np.abs(B).sum(axis=1).max() * np.eye(m)
        lam_min = min(lam_min, np.linalg.eigvalsh(B)[0])
        blocks.append(B)
    perm = rng.permutation(sum(sizes))  # interleave the blocks' variables
    P = sp.block_diag(blocks, format="csr")[perm][:, perm]
    return sp.csc_matrix((P + P.T) / 2), float(lam_min)


@pytest.mark.parametrize("dense_max", [types.DENSE_MAX, 100], ids=["dense-cholesky", "sparse-ldl"])
def test_check_convex_agrees_with_dense_eigenvalues(monkeypatch, dense_max):
    """Independent check: refused exactly when numpy's eigenvalues say P is indefinite beyond
    the tolerance (margins of 1e-6 x scale and more, far from the 1e-9 tolerance), through every
    path: batched small blocks, dense Cholesky, and (DENSE_MAX lowered) the sparse LDL^T."""
    monkeypatch.setattr(types, "DENSE_MAX", dense_max)
    rng = np.random.default_rng(7)
    sizes = [1, 2, 3, 3, 30, 64, 65, 150, 400]
    for trial in range(12):
        neg = set(rng.choice(len(sizes), size=int(rng.integers(0, 3)), replace=False).tolist())
        margin = float(10.0 ** rng.uniform(-6, -1))
        P, lam_min = random_block_diagonal(rng, sizes, neg, margin)
        for M in (P, P.toarray()):
            if not neg:
                check_convex(M)
                continue
            with pytest.raises(NonConvexError) as err:
                check_convex(M)
            claim = _smallest_eigenvalue_claim(str(err.value))
            # the reported value is an eigenvalue of P, or an upper bound of its smallest (a witness)
            # (printed to 3 digits)
            assert lam_min * (1 + 1e-2) <= claim < 0, (trial, claim, lam_min)


def test_tolerance_is_relative_to_the_scale_of_p():
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((80, 80)))
    for scale in (1e-6, 1.0, 1e6):
        lam = scale * np.concatenate([np.linspace(1.0, 2.0, 79), [-1e-13]])  # rounding-level negative
        check_convex(Q @ np.diag(lam) @ Q.T)
        check_convex(sp.csc_matrix(Q @ np.diag(lam) @ Q.T))
        lam[-1] = -1e-6 * scale
        for M in (Q @ np.diag(lam) @ Q.T, sp.csc_matrix(Q @ np.diag(lam) @ Q.T)):
            with pytest.raises(NonConvexError):
                check_convex(M)


def test_negative_curvature_in_a_small_block_beside_a_large_one_is_refused():
    # a block of scale 1e6 does not hide -1e-4 in another block (tolerances are per block)
    P = sp.diags([1e6, 1e6, -1e-4]).tocsc()
    with pytest.raises(NonConvexError, match=r"along variables \[2\]"):
        check_convex(P)
    check_convex(sp.diags([1e6, 1e6, -1e-20]).tocsc())  # rounding noise of the whole P passes


def test_convexity_is_checked_only_when_the_matrices_change(monkeypatch):
    calls = []
    original = types.check_convex
    monkeypatch.setattr(types, "check_convex", lambda P: (calls.append(P.shape), original(P))[1])
    P = sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 2.0]]))
    with open_session("clarabel", "high") as session:
        for q in ([1.0, 0.0], [0.0, 1.0], [1.0, 1.0]):  # new vectors only
            assert session.solve(qpsolvers.Problem(P, np.array(q), lb=-np.ones(2), ub=np.ones(2))).success()
        assert len(calls) == 1
        P2 = sp.csc_matrix(np.array([[3.0, 1.0], [1.0, 3.0]]))
        assert session.solve(qpsolvers.Problem(P2, np.ones(2), lb=-np.ones(2), ub=np.ones(2))).success()
        assert len(calls) == 2
        with pytest.raises(NonConvexError):  # a matrix changed in place is noticed and checked
            P2.data[:] = [1.0, 2.0, 2.0, 1.0]
            session.solve(qpsolvers.Problem(P2, np.ones(2), lb=-np.ones(2), ub=np.ones(2)))
        assert len(calls) == 3
