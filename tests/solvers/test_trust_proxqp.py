"""Native proxqp on QPs with inequality rows and no equality rows (dense G alone made the
dense variant raise "ValueError: blocks must be 2-D"), against a solution known by
construction (KKT conditions) and against qpsolvers/proxqp and clarabel."""
from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import available_backends, open_session, solve
from solvers.metrics import kkt_qp


def inequality_qp(n: int, m: int, *, box: bool, dense: bool, seed: int) -> tuple[qpsolvers.Problem, np.ndarray]:
    """A strictly convex QP with inequality rows and no equality rows, its solution x*.

    With a box: ``kkt_qp`` without equality rows. Without: x*, the active rows and their
    multipliers are drawn, q follows from stationarity (P x* + q + G' z* = 0)."""
    if box:
        problem, sol = kkt_qp(n, m, 0, seed=seed, dense=dense)
        problem.A = problem.b = None
        return problem, sol.x
    rng = np.random.default_rng(seed)
    L = rng.standard_normal((n, n))
    P = L @ L.T + np.eye(n)
    G = rng.standard_normal((m, n))
    x = rng.standard_normal(n)
    active = np.arange(m) < (m + 1) // 2
    z = np.where(active, rng.uniform(0.5, 1.5, m), 0.0)
    h = G @ x + np.where(active, 0.0, rng.uniform(0.5, 1.5, m))
    q = -(P @ x + G.T @ z)
    mats = (P, G) if dense else (sp.csc_matrix(P), sp.csc_matrix(G))
    return qpsolvers.Problem(mats[0], q, mats[1], h), x


@pytest.mark.parametrize("dense", [True, False], ids=["dense", "sparse"])
@pytest.mark.parametrize("box", [False, True], ids=["rows-only", "rows-and-box"])
def test_native_proxqp_solves_inequality_only_qps(dense, box):
    others = [b for b in ("qpsolvers/proxqp", "clarabel") if b in available_backends()]
    for seed in range(3):
        problem, x_star = inequality_qp(8, 5, box=box, dense=dense, seed=seed)
        res = solve(problem, "proxqp", "high")
        assert res.success(), (res.status, res.message)
        assert np.allclose(res.x, x_star, atol=1e-6)
        for b in others:
            ref = solve(problem, b, "high")
            assert ref.success() and np.allclose(res.x, ref.x, atol=1e-6), b


def test_native_proxqp_keeps_its_setup_across_inequality_only_solves():
    problem, x_star = inequality_qp(8, 5, box=False, dense=True, seed=4)
    with open_session("proxqp", "high") as session:
        first = session.solve(problem)
        problem.q = problem.q + 0.0  # same matrices, new vector object
        again = session.solve(problem)
    assert first.success() and again.success()
    assert again.extra["update"] == "vectors" and np.allclose(again.x, x_star, atol=1e-6)
