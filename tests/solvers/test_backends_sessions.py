"""Sessions: re-solves reuse each backend's setup; warm starts; LQ problems step by step."""
import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import Status, open_session, solve
from solvers.lq import LQData, tracking_lq
from solvers.metrics import fill_accuracy, kkt_qp
from solvers.types import QPResult


def perturbed(problem: qpsolvers.Problem, seed: int, scale: float = 1e-2) -> qpsolvers.Problem:
    """Same matrix objects, new vectors (what ParametricQP.problem hands over each step):
    a new cost and looser inequalities, so the problem stays feasible."""
    rng = np.random.default_rng(seed)
    return qpsolvers.Problem(problem.P, problem.q + scale * rng.standard_normal(problem.q.shape),
                             problem.G, problem.h + scale * rng.uniform(size=problem.h.shape),
                             problem.A, problem.b, problem.lb, problem.ub)


@pytest.mark.parametrize("backend", ["osqp", "piqp", "proxqp", "clarabel"])
def test_native_backends_update_in_place(backend):
    problem, _ = kkt_qp(30, 10, 4, seed=0)
    with open_session(backend, "mid") as sess:
        first = sess.solve(problem)
        solver = sess._backend._solver
        second = sess.solve(perturbed(problem, 1))
        assert (first.extra["update"], second.extra["update"]) == ("setup", "vectors")
        assert sess._backend._solver is solver
        scaled = qpsolvers.Problem(problem.P * 2.0, problem.q, problem.G, problem.h,
                                   problem.A, problem.b, problem.lb, problem.ub)
        third = sess.solve(scaled)  # new values, same sparsity: no new setup
        assert third.extra["update"] == "values" and third.success()
        smaller, _ = kkt_qp(12, 4, 2, seed=1)
        assert sess.solve(smaller).extra["update"] == "setup"
        assert all(r.success() for r in (first, second))


@pytest.mark.parametrize("backend", ["osqp", "proxqp"])
def test_warm_start_saves_iterations(backend):
    problem, _ = kkt_qp(60, 20, 8, seed=2)
    nearby = perturbed(problem, 3, scale=1e-3)
    with open_session(backend, "mid") as sess:
        sess.solve(problem)
        warm = sess.solve(nearby)  # default: from the previous solution
        cold = sess.solve(nearby, warm_start=False)
    assert warm.success() and cold.success()
    assert warm.iterations < cold.iterations
    if backend == "osqp":  # cold means cold (ProxQP keeps its preconditioner: +-1 iteration)
        with open_session(backend, "mid") as fresh:
            assert fresh.solve(nearby).iterations == cold.iterations


def test_explicit_warm_start_from_a_result():
    problem, _ = kkt_qp(40, 12, 5, seed=4)
    with open_session("proxqp", "mid") as sess:
        start = sess.solve(problem)
        again = sess.solve(problem, warm_start=start)
    assert again.success() and again.iterations <= start.iterations
    with pytest.raises(ValueError, match="warm start x has shape"):
        open_session("osqp").solve(problem, warm_start=np.zeros(3))


@pytest.mark.parametrize("backend", ["cvxpy/OSQP", "cvxpy/CLARABEL", "casadi/qpoases"])
def test_modelling_layers_build_once_per_structure(backend):
    problem, _ = kkt_qp(20, 8, 4, seed=5)
    with open_session(backend, "mid") as sess:
        first = sess.solve(problem)
        steps = [sess.solve(perturbed(problem, k)) for k in range(3)]
        new_matrix = qpsolvers.Problem(problem.P.copy(), problem.q, problem.G, problem.h,
                                       problem.A, problem.b, problem.lb, problem.ub)
        changed = sess.solve(new_matrix)
    assert first.extra["rebuilt"] and not any(s.extra["rebuilt"] for s in steps)
    assert all(s.success() for s in [first, *steps])
    assert changed.success()
    # cvxpy compiles its model again for a new matrix object; CasADi only for a new sparsity
    assert changed.extra["rebuilt"] == backend.startswith("cvxpy")


def test_qpsolvers_dense_solver_converts_each_matrix_once():
    problem, _ = kkt_qp(20, 8, 4, seed=6)  # sparse input, dense solver
    with open_session("qpsolvers/quadprog", "mid") as sess:
        sess.solve(problem)
        handed = sess._seen["P"][1]  # the session's snapshot of problem.P, what the backend got
        dense_P = sess._backend._conv.get("P", handed, lambda M: pytest.fail("reconverted"))
        assert isinstance(dense_P, np.ndarray)
        assert sess.solve(perturbed(problem, 7)).success()


def test_lq_steps_reuse_the_compiled_qp():
    rng = np.random.default_rng(1)
    lq = LQData(A=np.eye(3) + 0.1 * rng.standard_normal((3, 3)), B=rng.standard_normal((3, 1)),
                Q=np.eye(3), R=np.eye(1), x0=np.ones(3), N=10, u_lb=-0.5, u_ub=0.5)
    qp = lq.compile("sparse")
    with open_session("osqp", "mid") as sess:
        results = [sess.solve(qp.problem(x0=rng.standard_normal(3))) for _ in range(4)]
        assert [r.extra["update"] for r in results] == ["setup"] + ["vectors"] * 3
        whole = sess.solve(lq)  # an LQData: compiled by the session in the backend's form
    assert all(r.success() for r in results) and whole.extra["form"] == "sparse"
    assert whole.extra["U"].shape == (10, 1) and np.all(np.abs(whole.extra["U"]) <= 0.5 + 1e-6)


@pytest.mark.parametrize("isolate", [False, True])
def test_closed_session_reports_an_error(isolate):
    problem, _ = kkt_qp(5, 2, 1, seed=8)
    sess = open_session("clarabel", isolate=isolate)
    sess.close()
    res = sess.solve(problem)
    assert res.status is Status.ERROR and "closed" in res.message


@pytest.mark.parametrize("backend, isolate", [
    ("osqp", False), ("piqp", False), ("proxqp", False), ("clarabel", False),
    ("cvxpy/OSQP", False), ("casadi/osqp", False), ("qpsolvers/quadprog", False),
    ("osqp", True), ("qpsolvers/quadprog", True),
])
def test_matrices_changed_in_place_are_noticed(backend, isolate):
    rng = np.random.default_rng(2)
    lq = LQData(A=np.eye(3) + 0.1 * rng.standard_normal((3, 3)), B=rng.standard_normal((3, 1)),
                Q=np.eye(3), R=np.eye(1), x0=np.ones(3), N=8, u_lb=-0.5, u_ub=0.5)
    qp = lq.compile("sparse")
    with open_session(backend, "mid", isolate=isolate) as sess:
        sess.solve(qp.problem())
        qp.update_matrices(A=lq.A[0] * 0.9)  # writes into the existing matrix objects
        moved = sess.solve(qp.problem())
    assert moved.success(), moved.message
    fresh = lq.compile("sparse")
    fresh.update_matrices(A=lq.A[0] * 0.9)
    np.testing.assert_allclose(moved.x, solve(fresh.problem(), "clarabel", "high").x, atol=1e-4)


def test_a_matrix_written_in_place_after_another_was_solved_is_judged_on_its_new_values():
    """Objects A, A, B, then A written in place: the session hands backends (and the residuals'
    operator cache, which trusts identity for what the session hands) its own snapshots, so
    the third solve is judged on A's new values, not on what the cache saw at the first."""
    rng = np.random.default_rng(4)
    lq = LQData(A=np.eye(3) + 0.1 * rng.standard_normal((3, 3)), B=rng.standard_normal((3, 1)),
                Q=np.eye(3), R=np.eye(1), x0=np.ones(3), N=8, u_lb=-0.5, u_ub=0.5)
    first, other = lq.compile("sparse"), lq.compile("sparse")
    other.update_matrices(A=lq.A[0] * 0.8)
    with open_session("osqp", "mid") as sess:
        sess.solve(first.problem())
        sess.solve(first.problem())  # seen twice: the cache has its stacked operators
        sess.solve(other.problem())
        first.update_matrices(A=lq.A[0] * 0.9)  # writes into the first solve's objects
        res = sess.solve(first.problem())
    assert res.success(), res.message
    p = first.problem()  # the residuals again, on dense copies (no operator cache)
    dense = qpsolvers.Problem(*(M.toarray() if sp.issparse(M) else M
                                for M in (p.P, p.q, p.G, p.h, p.A, p.b, p.lb, p.ub)))
    again = fill_accuracy(QPResult(res.backend, res.status, True, x=res.x, y=res.y, z=res.z, z_box=res.z_box), dense)
    assert res.primal_residual == pytest.approx(again.primal_residual, rel=1e-9, abs=1e-14)
    assert res.dual_residual == pytest.approx(again.dual_residual, rel=1e-9, abs=1e-14)


@pytest.mark.parametrize("backend", ["riccati", "osqp", "qpsolvers/daqp"])
def test_one_lqdata_per_step_reuses_the_compiled_qp(backend):
    rng = np.random.default_rng(3)
    A, B = np.eye(3) + 0.1 * rng.standard_normal((3, 3)), rng.standard_normal((3, 1))
    steps = [tracking_lq(A, B, np.eye(3), np.eye(1), 2 * np.eye(3), rng.standard_normal(3),
                         x_ref=rng.standard_normal((11, 3)), N=10) for _ in range(3)]
    with open_session(backend, "high") as sess:
        results = [sess.solve(steps[0])]
        compiled = [hit[1] for hit in sess._compiled.values()]
        results += [sess.solve(lq) for lq in steps[1:]]  # new x0, references, constants
        assert [hit[1] for hit in sess._compiled.values()] == compiled  # not recompiled
    for lq, res in zip(steps, results):
        assert res.success()
        X, U = res.extra["X"], res.extra["U"]
        np.testing.assert_allclose(X[0], lq.x0)
        assert res.objective == pytest.approx(lq.cost(X, U), rel=1e-9, abs=1e-9)
    if backend == "osqp":
        assert [r.extra["update"] for r in results] == ["setup", "vectors", "vectors"]


def test_session_observers_see_every_solve_and_are_removed_on_exit():
    """solvers.backends.add_observer: called after each Session.solve with (session, problem,
    result), nested observers both called, each removed when its block ends."""
    from solvers.backends import add_observer

    seen, inner = [], []
    qp = LQData(A=np.eye(2), B=np.ones((2, 1)), Q=np.eye(2), R=np.eye(1), x0=np.ones(2), N=3).compile("sparse")
    with open_session("clarabel") as s:
        with add_observer(lambda sess, prob, res: seen.append((sess, prob, res))):
            first = s.solve(qp)
            with add_observer(lambda *a: inner.append(a)):
                s.solve(qp)
        s.solve(qp)  # no observer any more
    assert len(seen) == 2 and len(inner) == 1
    assert seen[0][0] is s and seen[0][1] is qp and seen[0][2] is first


def test_answer_is_the_backends_own_unjudged_and_validated_as_solve_is():
    """Session.answer (a backend handing a problem on, as riccati+<qp> does): the same
    point and iterations as solve, no verdict (a RawSolution: no residuals), no observer
    told, no default warm start, a WarmStart taken as it comes; bad input raises as in
    solve, and a refused problem is an error answer."""
    from solvers.backends import RawSolution, WarmStart, add_observer

    lq = LQData(A=np.eye(2), B=np.ones((2, 1)), Q=np.eye(2), R=np.eye(1), x0=np.ones(2), N=3)
    seen = []
    with open_session("clarabel") as s, add_observer(lambda *a: seen.append(a)):
        raw = s.answer(lq)
        assert seen == []
        res = s.solve(lq)
        handed = s.answer(lq, warm_start=WarmStart(res.x, res.y, res.z, res.z_box))  # as it came
        with pytest.raises(ValueError, match="cannot solve a str"):
            s.answer("not a problem")
    assert isinstance(raw, RawSolution) and not hasattr(raw, "primal_residual")
    np.testing.assert_array_equal(raw.x, res.x)
    assert raw.iterations == res.iterations and raw.status is res.status
    assert handed.status is Status.OPTIMAL
    np.testing.assert_allclose(handed.x, res.x, atol=1e-6)
    with open_session("riccati") as s:  # an LQ backend refuses a plain QP
        refused = s.answer(lq.compile("sparse").problem())
    assert refused.status is Status.ERROR and "LQ optimal control problems" in refused.message


def test_prepare_hands_the_backend_the_solve_payload_and_keeps_its_failure_for_the_solve():
    """Session.prepare gives the backend's ``prepare`` what ``solve`` would get (here the
    qpsolvers.Problem of the LQ's sparse form); a prepare that raises does not raise, and
    the solve after it is the backend's own verdict. Backends without a prepare are not
    called at all (no conversion is done for them)."""
    from solvers.backends import Session
    from solvers.backends.clarabel_native import ClarabelBackend
    from solvers.types import get_profile

    seen = []

    class Recording(ClarabelBackend):
        def prepare(self, problem):
            seen.append(problem)

    class Failing(ClarabelBackend):
        def prepare(self, problem):
            raise RuntimeError("no compiler")

    lq = tracking_lq(np.eye(2), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1), None, np.ones(2),
                     x_ref=np.zeros((6, 2)), N=5, u_lb=-np.ones(1), u_ub=np.ones(1))
    qp = lq.compile("sparse")
    for cls in (Recording, Failing):
        with Session("clarabel", cls, get_profile("default"), None) as s:
            assert s.prepare(qp) >= 0.0
            assert s.solve(qp).success("default")
    assert len(seen) == 1 and isinstance(seen[0], qpsolvers.Problem) and seen[0].P.shape == qp.problem().P.shape
