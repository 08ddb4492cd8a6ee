"""pytest-benchmark: one cold solve of every problem class on every installed backend.

Group ``solve/<problem class>``: compare backends within a group, or a group across runs
with ``--benchmark-compare``. See ``bench_cases.py`` for the problem classes.
"""
from __future__ import annotations

import pytest

import bench_cases as cases


def _prepared(problem, backend: str):
    """What the backend gets, built outside the timer: the LQ problem for LQ-native backends,
    else the QP form the backend prefers (a qpsolvers.Problem passes through)."""
    import qpsolvers

    from solvers import open_session

    if isinstance(problem, qpsolvers.Problem):
        return problem, "qp"
    with open_session(backend, "default") as s:
        accepts, form = s.accepts, s.lq_form
    if accepts == "lq":
        return problem, "lq"
    return problem.compile(form).problem(), form


@pytest.mark.parametrize("backend", cases.backends())
@pytest.mark.parametrize("problem_class", cases.problem_class_names())
def test_solve(benchmark, problem_class, backend):
    from solvers import solve

    problem, origin = cases.problem_instance(problem_class)
    import qpsolvers

    if backend == "riccati" and isinstance(problem, qpsolvers.Problem):
        pytest.skip("riccati solves LQ problems, this class is a plain QP")
    payload, form = _prepared(problem, backend)
    res = cases.run_timed(benchmark, lambda: solve(payload, backend, "default"),
                          group=f"solve/{problem_class}", origin=origin, form=form, n=int(payload.q.shape[0])
                          if hasattr(payload, "q") and getattr(payload, "P", None) is not None else None)
    benchmark.extra_info.update(status=str(res.status), success=bool(res.success()),
                                iterations=res.iterations, solve_time=res.solve_time, setup_time=res.setup_time)
