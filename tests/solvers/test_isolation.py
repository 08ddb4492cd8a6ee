"""Time limits and crash isolation, with a scripted test-double backend."""
import os
import signal
import time

import numpy as np
import pytest
import qpsolvers

from solvers import Status, open_session, register, solve, unregister
from solvers.backends import Backend, RawSolution
from solvers.metrics import kkt_qp

SLEEP, SEGFAULT, EXIT, RAISE, NAP = 111.0, 222.0, 333.0, 444.0, 555.0


class Scripted(Backend):
    """Solves unconstrained QPs exactly; q[0] picks a misbehaviour (see the constants)."""

    def solve(self, problem, warm):
        action = problem.q[0]
        if action == SLEEP:
            time.sleep(60)
        elif action == NAP:
            time.sleep(0.3)
        elif action == SEGFAULT:
            os.kill(os.getpid(), signal.SIGSEGV)
        elif action == EXIT:
            os._exit(3)
        elif action == RAISE:
            raise RuntimeError("scripted failure")
        x = np.linalg.solve(np.asarray(problem.P), -problem.q)
        return RawSolution(Status.OPTIMAL, x=x, solve_time=0.0, extra={"pid": os.getpid()})


def broken_factory(name, profile, time_limit):
    raise RuntimeError("no licence")


def qp(action: float = 1.0) -> qpsolvers.Problem:
    return qpsolvers.Problem(np.eye(2), np.array([action, 2.0]))


@pytest.fixture
def scripted():
    register("test/scripted", Scripted)
    register("test/broken", broken_factory)
    yield "test/scripted"
    unregister("test/scripted")
    unregister("test/broken")


def test_timeout_kills_the_worker_and_the_next_solve_restarts_it(scripted):
    with open_session(scripted, "mid", time_limit=0.5, isolate=True) as sess:
        before = sess.solve(qp())
        cut = sess.solve(qp(SLEEP))
        after = sess.solve(qp())
    assert before.success() and after.success()
    assert cut.status is Status.TIME_LIMIT and "killed" in cut.message and cut.x is None
    assert after.extra["pid"] != before.extra["pid"] and "worker_start_time" in after.extra


@pytest.mark.parametrize("action, words", [(SEGFAULT, "SIGSEGV"), (EXIT, "exit code 3")])
def test_a_crash_is_an_error_and_the_run_continues(scripted, action, words):
    with open_session(scripted, "mid", isolate=True) as sess:
        crashed = sess.solve(qp(action))
        after = sess.solve(qp())
    assert crashed.status is Status.ERROR and words in crashed.message
    assert after.success()


def test_exceptions_become_error_results_in_process_and_isolated(scripted):
    assert "RuntimeError: scripted failure" in solve(qp(RAISE), scripted).message
    with open_session(scripted, isolate=True) as sess:
        res = sess.solve(qp(RAISE))
        assert res.status is Status.ERROR and "scripted failure" in res.message
        assert sess.solve(qp()).success()  # a Python exception does not kill the worker


def test_in_process_overrun_is_reported_with_its_solution(scripted):
    res = solve(qp(NAP), scripted, "mid", time_limit=0.05)
    assert res.status is Status.TIME_LIMIT and "over the time limit" in res.message
    assert res.x is not None and not res.success()


def test_a_backend_that_fails_to_start_reports_on_every_solve(scripted):
    for isolate in (False, True):
        with open_session("test/broken", isolate=isolate) as sess:
            results = [sess.solve(qp()) for _ in range(2)]
        assert all(r.status is Status.ERROR and "no licence" in r.message for r in results)


def test_isolated_sessions_keep_the_setup_across_the_pipe():
    problem, _ = kkt_qp(30, 10, 4, seed=0)
    with open_session("osqp", "mid", isolate=True) as sess:
        first = sess.solve(problem)
        second = sess.solve(qpsolvers.Problem(problem.P, problem.q * 1.01, problem.G, problem.h,
                                              problem.A, problem.b, problem.lb, problem.ub))
    assert (first.extra["update"], second.extra["update"]) == ("setup", "vectors")
    assert second.success() and "ipc_time" in second.extra


def test_isolation_needs_a_picklable_factory():
    register("test/lambda", lambda name, profile, time_limit: Scripted(name, profile))
    try:
        assert solve(qp(), "test/lambda").success()
        with pytest.raises(ValueError, match="picklable"):
            open_session("test/lambda", isolate=True)
    finally:
        unregister("test/lambda")
