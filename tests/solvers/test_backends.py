"""Every available backend against QPs whose solution is known, and infeasible QPs."""
import dataclasses

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import PROFILES, Status, available_backends, solve
from solvers.lq import LQData
from solvers.registry import accepts
from solvers.metrics import kkt_qp

QP_BACKENDS = [b for b in available_backends() if accepts(b) == "qp"]  # generic QPs here

# Backends whose own stopping rules do not imply qpsolvers' residuals at "mid", measured
# here on kkt_qp problems: they must return a point they call optimal, and success() must
# never accept a wrong one, but they need not pass success().
LOOSE = {
    # qpbenchmark's mapping sets ECOS's feastol only: ECOS bounds the residuals of its own
    # SOCP reformulation, not the QP's dual residual
    "qpsolvers/ecos": "dual residual ~1e-4 with feastol = 1e-6",
    "cvxpy/ECOS": "dual residual ~1e-4 with feastol = 1e-6",
    "qpsolvers/highs": "duality gap ~2e-6: no gap tolerance, dual one at 1e-6",
    "cvxpy/HIGHS": "duality gap ~2e-6: no gap tolerance, dual one at 1e-6",
    "casadi/highs": "duality gap ~2e-6: no gap tolerance, dual one at 1e-6",
    "qpsolvers/qpalm": "duality gap ~2e-7, up to ~2e-6: QPALM has no gap criterion",
    "cvxpy/QPALM": "duality gap ~2e-6 on seed 0: QPALM has no gap criterion",
    "casadi/proxqp": "duality gap ~5e-6: CasADi forwards no duality-gap options to ProxQP",
    "casadi/superscs": "dual residual ~5e-5: SCS-type relative stopping rule",
    "casadi/qrqp": "returns infeasible points it calls optimal on some of these QPs",
}
# Backends that report no infeasibility certificate through their interface.
NO_CERTIFICATE = {"qpsolvers/daqp", "qpsolvers/quadprog", "qpsolvers/highs", "casadi/daqp",
                  "casadi/hpipm", "casadi/qrqp", "casadi/superscs"}


def accurate(x: np.ndarray, x_star: np.ndarray, tol: float) -> bool:
    """x within the sqrt(tol)-scaled distance that residuals of size tol allow."""
    return np.abs(x - x_star).max() <= np.sqrt(tol) * max(1.0, np.abs(x_star).max())


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_solves_known_qps_to_mid_accuracy(backend):
    tol = PROFILES["mid"].tol
    for seed in range(3):
        problem, known = kkt_qp(20, 8, 4, seed=seed)
        res = solve(problem, backend, "mid", reference=known.obj)
        assert res.status is Status.OPTIMAL, f"seed {seed}: {res.status} {res.message}"
        assert res.x.shape == known.x.shape
        if res.success():  # never a false success, whatever the backend
            assert accurate(res.x, known.x, tol), f"seed {seed}: success() on a wrong point"
        if backend not in LOOSE:
            assert res.success(), (f"seed {seed}: residuals {res.primal_residual:.1e} "
                                   f"{res.dual_residual:.1e} {res.duality_gap:.1e}")
            assert res.cost_error <= tol


@pytest.mark.parametrize("backend", ["osqp", "piqp", "proxqp", "clarabel", "qpsolvers/daqp"])
def test_dense_matrices_select_dense_paths(backend):
    problem, known = kkt_qp(12, 4, 2, seed=5, dense=True)
    res = solve(problem, backend, "high", reference=known.obj)
    assert res.success("mid") and accurate(res.x, known.x, PROFILES["mid"].tol)


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_infeasible_qp_is_reported_not_solved(backend):
    # x0 + x1 = 1 with x0, x1 <= 0.2
    problem = qpsolvers.Problem(sp.identity(2, format="csc"), np.zeros(2),
                                sp.identity(2, format="csc"), np.array([0.2, 0.2]),
                                sp.csc_matrix(np.ones((1, 2))), np.array([1.0]))
    res = solve(problem, backend, "mid")
    assert not res.success()
    if backend not in NO_CERTIFICATE:
        assert res.status is Status.INFEASIBLE, f"{res.status}: {res.message}"
        assert res.x is None


def lq_problem(**bounds) -> LQData:
    rng = np.random.default_rng(0)
    nx, nu = 4, 2
    return LQData(A=np.eye(nx) + 0.1 * rng.standard_normal((nx, nx)),
                  B=0.1 * rng.standard_normal((nx, nu)), Q=np.eye(nx), R=0.1 * np.eye(nu),
                  q=0.1 * rng.standard_normal(nx), x0=rng.standard_normal(nx), N=15, **bounds)


def test_riccati_is_judged_on_the_sparse_qp_and_agrees_with_qp_backends():
    lq = lq_problem()
    ric = solve(lq, "riccati")
    assert ric.status is Status.OPTIMAL and ric.extra["form"] == "sparse"
    assert ric.success("high")  # residuals of its z and y on the sparse QP
    sparse = lq.compile("sparse")
    np.testing.assert_allclose(ric.x, sparse.pack(ric.extra["X"], ric.extra["U"]), atol=1e-12)
    assert ric.objective == pytest.approx(lq.cost(ric.extra["X"], ric.extra["U"]), rel=1e-12)
    for backend in ("clarabel", "qpsolvers/daqp"):  # sparse and condensed forms
        res = solve(lq, backend, "high", reference=ric)
        assert res.extra["form"] == ("condensed" if backend == "qpsolvers/daqp" else "sparse")
        assert res.cost_error < 1e-9  # objectives are LQ costs, comparable across forms
        np.testing.assert_allclose(res.extra["U"], ric.extra["U"], atol=1e-6)


def test_riccati_refuses_what_it_cannot_solve():
    constrained = lq_problem(u_lb=-np.ones(2))
    res = solve(constrained, "riccati")
    assert res.status is Status.ERROR
    assert res.message == "riccati handles equality-constrained LQ only"
    assert solve(constrained, "piqp", "mid").success()
    qp = lq_problem().compile("sparse").problem()
    res = solve(qp, "riccati")
    assert res.status is Status.ERROR and "LQData" in res.message
    blocked = dataclasses.replace(lq_problem(), blocks=[5, 10])
    assert solve(blocked, "riccati").status is Status.ERROR
