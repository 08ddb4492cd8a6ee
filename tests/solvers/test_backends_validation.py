"""Bad input is refused before solving, with a message naming what is wrong."""
import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import Status, available_backends, open_session, solve
from solvers.metrics import kkt_qp
from solvers.registry import accepts


def good() -> qpsolvers.Problem:
    problem, _ = kkt_qp(4, 2, 1, seed=0)
    return problem


def with_(**changes) -> qpsolvers.Problem:
    problem = good()
    for key, value in changes.items():
        setattr(problem, key, value)
    return problem


@pytest.mark.parametrize("problem, message", [
    (with_(P=sp.csc_matrix(np.triu(np.ones((4, 4))) + np.eye(4))), "P is not symmetric"),
    (with_(P=np.ones((4, 3))), "P must be a square matrix"),
    (with_(q=np.zeros(5)), r"q has shape \(5,\); it must be a vector of length 4"),
    (with_(G=sp.csc_matrix(np.ones((2, 3)))), "G has shape"),
    (with_(h=np.zeros(3)), "h has shape"),
    (with_(b=None), "A is given without b"),
    (with_(lb=np.zeros(2)), "lb has shape"),
    (with_(q=np.array([0.0, np.nan, 0.0, 0.0])), r"q\[1\] = nan"),
    (with_(lb=np.array([0.0, np.inf, 0.0, 0.0])), r"lb\[1\] = inf: lb must be finite \(or -inf"),
    (with_(A=sp.csc_matrix(np.array([[1.0, np.inf, 0.0, 0.0]]))), "A holds NaN or inf"),
])
def test_malformed_problems_raise_value_error(problem, message):
    with pytest.raises(ValueError, match=message):
        solve(problem, "clarabel")


def test_infinite_bounds_where_they_mean_no_constraint_are_accepted():
    assert solve(with_(ub=np.full(4, np.inf), lb=np.full(4, -np.inf)), "osqp", "mid").success()


def test_unknown_names_list_the_choices():
    with pytest.raises(ValueError, match="unknown backend 'nosuch'; available here: .*clarabel"):
        solve(good(), "nosuch")
    with pytest.raises(ValueError, match=r"unknown accuracy profile 'ultra'; choose one of \["):
        open_session("osqp", "ultra")
    with pytest.raises(ValueError, match="time_limit must be a positive"):
        open_session("osqp", time_limit=0)
    with pytest.raises(ValueError, match="cannot solve a dict"):
        solve({"P": 1}, "osqp")


@pytest.mark.parametrize("backend", [b for b in available_backends() if accepts(b) == "lq"])
def test_a_qp_handed_to_an_lq_native_backend_is_refused_with_a_recorded_error(backend):
    """The session refuses it without calling the backend (nothing to set up or solve) and
    records why, so a sweep keeps going."""
    with open_session(backend) as session:
        session.prepare(good())
        result = session.solve(good())
    assert result.status is Status.ERROR and not result.success()
    assert result.message == (f"{backend} solves LQ optimal control problems (solvers.lq.LQData or "
                              "ParametricQP), not a qpsolvers.Problem; pick a QP backend")
