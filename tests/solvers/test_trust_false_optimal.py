"""Five real backends claim "optimal" on an infeasible or unbounded QP (measured here with
qpsolvers 4.13, cvxpy 1.9.3, CasADi 3.8.2, HiGHS 1.16, daqp 0.11): the suite's verdict,
``QPResult.success``, is False for each at every accuracy profile, and the export's success
rates count them as failures. Their status stays what the solver claimed."""
from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import available_backends, save_problem, solve
from solvers.types import PROFILES


def inconsistent_equalities() -> qpsolvers.Problem:
    """x1 + x2 = 0 and x1 + x2 = 1: no feasible point."""
    return qpsolvers.Problem(sp.identity(2, format="csc"), np.zeros(2),
                             A=sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]])), b=np.array([0.0, 1.0]))


def unbounded_with_row() -> qpsolvers.Problem:
    """min 1/2 x1^2 - x2 s.t. x1 <= 1: x2 -> +inf, no minimum."""
    return qpsolvers.Problem(sp.csc_matrix(np.diag([1.0, 0.0])), np.array([0.0, -1.0]),
                             sp.csc_matrix(np.array([[1.0, 0.0]])), np.array([1.0]))


def unbounded_with_box() -> qpsolvers.Problem:
    """min 1/2 x1^2 - x2 s.t. x >= (-1, 0): x2 -> +inf, no minimum."""
    return qpsolvers.Problem(sp.csc_matrix(np.diag([1.0, 0.0])), np.array([0.0, -1.0]),
                             lb=np.array([-1.0, 0.0]))


CASES = {  # backend -> the QP it was measured to claim optimal on
    "qpsolvers/daqp": inconsistent_equalities,
    "cvxpy/HIGHS": unbounded_with_row,
    "qpsolvers/highs": unbounded_with_row,
    "casadi/highs": unbounded_with_row,
    "casadi/hpipm": unbounded_with_box,
}
INSTALLED = set(available_backends())


def _installed(backend: str) -> None:
    if backend not in INSTALLED:
        pytest.skip(f"{backend} is not installed here")


@pytest.mark.parametrize("backend", sorted(CASES))
def test_false_optimal_claims_are_failures(backend):
    _installed(backend)
    for profile in PROFILES:
        res = solve(CASES[backend](), backend, profile)
        assert not res.success(), (backend, profile, res.status, res.x)
        assert not res.success("default") and not res.success("low")


def test_the_export_counts_them_as_failures(tmp_path):
    from bench.export import suite_success

    backends = [b for b in CASES if b in INSTALLED]
    if not backends:
        pytest.skip("none of the five backends is installed here")
    (tmp_path / "data").mkdir()
    for fn in {*CASES.values()}:
        save_problem(tmp_path / "data" / f"{fn.__name__}.npz", fn())
    df = suite_success(tmp_path, profile="low", backends=backends)
    assert len(df) == len(backends) * 3 and not df["success"].any()
    for b in backends:  # the status column is the solver's own claim, the verdict is separate
        row = df[(df["backend"] == b) & (df["problem"] == CASES[b].__name__)].iloc[0]
        assert row["status"] == str(solve(CASES[b](), b, "low").status)
