"""Timing fields are consistent within each call, and every profile's options are accepted.

Not a speed test: each check compares numbers measured in the same call (the solver's own
time lies inside our clock around the call) or catches a unit slip (a solve reported in ms
or us read as seconds overruns the wall time; one reported 1000x too small falls under
the microsecond no 20-variable factorisation and solve can beat). Machine load only makes
every time longer, which none of these checks mind.
"""
import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import Status, available_backends, open_session, solve
from solvers.lq import LQData
from solvers.registry import accepts
from solvers.metrics import kkt_qp

QP_BACKENDS = [b for b in available_backends() if accepts(b) == "qp"]  # generic QPs here
UNIT_FLOOR = 1e-6  # s: see the module docstring


def equality_only(n: int = 30, p: int = 20, seed: int = 3) -> qpsolvers.Problem:
    """Equality constraints only: DAQP does all its work in its setup on such a QP, where
    the suite once reported its 40 ns "solve" phase alone."""
    rng = np.random.default_rng(seed)
    L = sp.random(n, n, density=0.2, random_state=rng)
    A = (sp.random(p, n, density=0.2, random_state=rng) + sp.eye(p, n)).tocsc()
    return qpsolvers.Problem((L @ L.T + sp.identity(n)).tocsc(), rng.standard_normal(n),
                             None, None, A, rng.standard_normal(p))


def nudged(problem: qpsolvers.Problem) -> qpsolvers.Problem:
    """Same matrix objects, new cost and looser inequalities: the re-solve path of every
    session (warm-started where the backend does so by default)."""
    return qpsolvers.Problem(problem.P, problem.q + 1e-3, problem.G, problem.h + 1e-3,
                             problem.A, problem.b, problem.lb, problem.ub)


def assert_consistent(res, what: str) -> None:
    assert res.status is not Status.ERROR, f"{what}: {res.message}"
    assert UNIT_FLOOR <= res.solve_time <= res.wall_time, (
        f"{what}: solve_time {res.solve_time:.3g} s outside [{UNIT_FLOOR:g}, wall_time "
        f"{res.wall_time:.3g} s]")
    assert 0.0 <= res.setup_time and res.setup_time + res.solve_time <= res.wall_time, (
        f"{what}: setup {res.setup_time:.3g} + solve {res.solve_time:.3g} > wall "
        f"{res.wall_time:.3g}")


@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_solve_time_lies_within_the_call(backend):
    problem, _ = kkt_qp(20, 8, 4, seed=0)
    with open_session(backend, "mid") as sess:  # setup, re-solve, new structure
        for label, p in (("first", problem), ("re-solve", nudged(problem)),
                         ("equality-only", equality_only())):
            assert_consistent(sess.solve(p), f"{backend} {label}")


def test_riccati_solve_time_lies_within_the_call():
    rng = np.random.default_rng(0)
    lq = LQData(A=np.eye(4) + 0.1 * rng.standard_normal((4, 4)), B=rng.standard_normal((4, 2)),
                Q=np.eye(4), R=np.eye(2), x0=np.ones(4), N=20)
    assert_consistent(solve(lq, "riccati"), "riccati")


@pytest.mark.parametrize("profile", ["default", "low", "high"])
@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_every_profile_is_accepted(backend, profile):
    """Option names and values of every profile are accepted (the libraries reject unknown
    setting names, e.g. OSQP raises "Unrecognized settings"), and an optimal answer is near
    the known optimum."""
    problem, known = kkt_qp(10, 4, 2, seed=1)
    res = solve(problem, backend, profile)
    assert res.status is not Status.ERROR, res.message
    if res.status is Status.OPTIMAL and profile != "default":
        assert np.abs(res.x - known.x).max() < 0.5
