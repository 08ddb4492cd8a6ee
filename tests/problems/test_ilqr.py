"""ILQR (thesis section 4.3): monotone cost, convergence to the direct NLP optimum, LQR as
iteration 1's nominal, backend independence (the riccati iterates through every QP backend
that certifies the LQ subproblems; the others are strict expected failures with their
measured reason), failure recording; planner mode."""
import casadi as ca
import numpy as np
import pytest

from bench.metrics import run_metrics
from bench.sim import simulate
from problems.controllers import make_controller
import solvers
from problems.controllers.ilqr import make_ilqr
from problems.scenarios import get_scenario
from solvers.backends import Backend, RawSolution
from solvers.types import Status

K0, N = 200, 50  # a short window of the eight, one quad
# 30 samples of ILQR: the offline plan's length (ilqr, pd_planner), the receding horizon (ilqr_rh)
LENGTH_30 = {"ilqr": {"plan_steps": 30}, "pd_planner": {"plan_steps": 30}, "ilqr_rh": {"horizon": 30}}


@pytest.fixture(scope="module")
def inst():
    return get_scenario("t4.3-eight").build()


@pytest.fixture(scope="module")
def window(inst):
    X_ref, U_ref = inst.ref_window(K0, N + 1)
    s = inst.system
    x0 = X_ref[0].copy()
    x0[s.x_index("xP")] += 0.15
    x0[s.x_index("zP")] -= 0.1
    x0[s.x_index("alpha1")] += np.radians(8)
    x0[s.x_index("beta1")] -= np.radians(5)
    x0[s.x_index("dyP")] += 0.3
    return x0, X_ref, U_ref[:N]


def nlp_optimum(inst, ilqr, x0, X_ref, U_ref):
    """The same horizon problem by direct multiple shooting (same F, same cost) with IPOPT."""
    F = ilqr.ev.model.F
    nx, nu = inst.system.nx, inst.system.nu
    opti = ca.Opti()
    X = opti.variable(nx, N + 1)
    U = opti.variable(nu, N)
    Q, R, Qf = (ca.DM(M) for M in (inst.Q, inst.R, inst.Qf))
    J = 0
    for k in range(N):
        dx, du = X[:, k] - X_ref[k], U[:, k] - U_ref[k]
        J += 0.5 * (ca.bilin(Q, dx, dx) + ca.bilin(R, du, du))
        opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k]))
    dx = X[:, N] - X_ref[N]
    J += 0.5 * ca.bilin(Qf, dx, dx)
    opti.subject_to(X[:, 0] == x0)
    opti.minimize(J)
    opti.set_initial(X, X_ref.T)
    opti.set_initial(U, U_ref.T)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    sol = opti.solve()
    return float(sol.value(J)), np.asarray(sol.value(U)).T.reshape(N, nu)


def test_cost_falls_monotonically_and_reaches_the_nlp_optimum(inst, window):
    x0, X_ref, U_ref = window
    ilqr = make_ilqr(inst, "riccati", "default", {})
    sol = ilqr.solve(x0, X_ref, U_ref, iterations=50, tol=1e-12)
    costs = sol.costs
    assert len(costs) >= 3
    assert np.all(np.diff(costs) <= 1e-12 * costs[0]), costs
    assert costs[-1] < 0.9 * costs[0]  # the perturbation makes the LQR nominal clearly suboptimal
    assert sol.converged, sol.stop_reason
    J_nlp, U_nlp = nlp_optimum(inst, ilqr, x0, X_ref, U_ref)
    assert sol.cost == pytest.approx(J_nlp, rel=1e-7)
    np.testing.assert_allclose(sol.U, U_nlp, atol=1e-4 * np.abs(U_nlp).max())
    # the nominal is always a rollout of the model under its inputs
    np.testing.assert_allclose(ilqr.ev.model.rollout(x0, sol.U), sol.X, atol=1e-10)


def test_iteration_one_nominal_is_the_lqr_closed_loop(inst, window):
    x0, X_ref, U_ref = window
    ilqr = make_ilqr(inst, "riccati", "default", {})
    sol0 = ilqr.solve(x0, X_ref, U_ref, iterations=0)
    lqr = make_controller("lqr", inst)
    X = [x0]
    for k in range(N):
        X.append(ilqr.ev.model.step(X[-1], lqr(K0 + k, X[-1]).u))
    np.testing.assert_allclose(sol0.X, np.array(X), atol=1e-10)
    assert sol0.history[0].cost == pytest.approx(ilqr.cost(sol0.X, sol0.U, X_ref, U_ref))
    sol1 = ilqr.solve(x0, X_ref, U_ref, iterations=1)
    assert sol1.history[0].cost == sol0.cost  # iteration 1 starts from the LQR nominal
    assert sol1.cost < sol0.cost


def test_zero_iterations_is_the_lqr_controller_on_the_plant(inst):
    ilqr = simulate(inst, make_controller("ilqr", inst, iterations=0), n_steps=150)
    lqr = simulate(inst, make_controller("lqr", inst), n_steps=150)
    np.testing.assert_allclose(ilqr.u_cmd, lqr.u_cmd, atol=1e-9)


QP_BACKENDS = [b for b in solvers.available_backends() if b != "riccati"]
# backend -> (the status of its first uncertified solve, what was measured at "mid": residuals
# primal, dual, gap against mid's 1e-6): the ILQR stops at that solve ("solve_failed")
FAILS: dict[str, tuple[str, str]] = {
    "cvxpy/ECOS": ("optimal", "dual 3.2e-05, gap 5.7e-06"),
    "qpsolvers/ecos": ("optimal", "dual 1.8e-04, gap 1.1e-05"),
    "cvxpy/HIGHS": ("optimal", "gap 1.6e-06"),
    "qpsolvers/highs": ("optimal", "gap 1.6e-06"),
    "casadi/highs": ("optimal", "gap 1.6e-06"),
    "cvxpy/QPALM": ("optimal", "gap 5.2e-04"),
    "qpsolvers/qpalm": ("optimal", "gap 5.2e-04"),
    "casadi/proxqp": ("optimal", "gap 8.3e-04"),
    "casadi/superscs": ("optimal", "dual 2.7e-04, gap 3.0e-05"),
}


class NotCertified(AssertionError):
    """An LQ subproblem the backend does not certify: the expected failure of a ``FAILS`` entry."""


def _backend_params():
    """Every QP backend (all run: the slowest, casadi/superscs, takes 8 s here at "mid");
    the listed failures are strict expected failures."""
    def marks(b):
        if b not in FAILS:
            return []
        return [pytest.mark.xfail(raises=NotCertified, strict=True, reason=f"{b}: {FAILS[b][0]}, {FAILS[b][1]}")]

    return [pytest.param(b, marks=marks(b), id=b) for b in QP_BACKENDS]


@pytest.mark.parametrize("backend", _backend_params())
def test_every_qp_backend_gives_the_riccati_iterates(inst, window, backend):
    """The LQ subproblem through every QP backend that certifies it at "mid" (the suite's
    MPC profile) gives the riccati iterates, to mid's tol; a backend that does not is a
    listed expected failure."""
    x0, X_ref, U_ref = window
    settings = "mid"
    sol = make_ilqr(inst, backend, settings, {}).solve(x0, X_ref, U_ref, iterations=3, tol=0.0)
    bad = [r for r in sol.results if not r.success(settings)]
    if bad or len(sol.results) != 3:
        r = bad[0] if bad else sol.history[-1].result
        measured = (f"{r.status}, primal {r.primal_residual:.1e}, dual {r.dual_residual:.1e}, gap "
                    f"{r.duality_gap:.1e} ({r.message[:60]}); stop: {sol.stop_reason}")
        listed = FAILS.get(backend)
        if listed is not None and listed[0] != str(r.status):
            raise AssertionError(f"{backend} ends {r.status}, listed as {listed[0]}: {measured}")
        raise NotCertified(f"{backend} does not certify the ILQR subproblems at 'mid': {measured}")
    ref = make_ilqr(inst, "riccati", settings, {}).solve(x0, X_ref, U_ref, iterations=3, tol=0.0)
    assert [h.status for h in sol.history] == [h.status for h in ref.history]
    assert all(r.backend == backend for r in sol.results)
    tol = solvers.get_profile(settings).tol
    np.testing.assert_allclose(sol.costs, ref.costs, rtol=tol)
    np.testing.assert_allclose(sol.U, ref.U, rtol=0, atol=tol * np.abs(ref.U).max())
    np.testing.assert_allclose(sol.X, ref.X, rtol=0, atol=tol * np.abs(ref.X).max())


class _Crashing(Backend):
    accepts = "lq"

    def solve(self, problem, warm):
        raise RuntimeError("solver crashed")


class _GivesUp(Backend):
    accepts = "lq"

    def solve(self, problem, warm):
        return RawSolution(Status.MAX_ITER, x=np.zeros(problem.N * (problem.nx + problem.nu)))


@pytest.fixture
def broken_backends():
    solvers.register("test/crash", _Crashing, replace=True)
    solvers.register("test/max_iter", _GivesUp, replace=True)
    yield
    solvers.unregister("test/crash")
    solvers.unregister("test/max_iter")


def test_failing_backend_is_recorded_not_raised(inst, window, broken_backends):
    x0, X_ref, U_ref = window
    ilqr = make_ilqr(inst, "test/crash", "default", {})
    sol = ilqr.solve(x0, X_ref, U_ref, iterations=4)
    assert sol.stop_reason == "solve_failed"
    assert [h.status for h in sol.history] == ["nominal", "solve_failed"]
    r = sol.history[1].result
    assert r.status is Status.ERROR and not r.found and "solver crashed" in r.message
    lqr0 = make_ilqr(inst, "riccati", "default", {}).solve(x0, X_ref, U_ref, iterations=0)
    np.testing.assert_array_equal(sol.U, lqr0.U)  # the last nominal (LQR) is kept

    sol = make_ilqr(inst, "test/max_iter", "default", {}).solve(x0, X_ref, U_ref, iterations=4)
    assert sol.stop_reason == "solve_failed" and sol.history[1].result.status is Status.MAX_ITER

    # and through the closed loop: the run completes and counts the failure at step 0
    for name in ("ilqr", "ilqr_rh", "pd_planner"):
        ctl = make_controller(name, inst, backend="test/crash", **LENGTH_30[name])
        trace = simulate(inst, ctl, n_steps=30)
        m = run_metrics(inst, trace)
        assert trace.status == "completed", name
        assert m["n_failures"] >= 1 and m["failure_statuses"].startswith("error"), name
    with pytest.raises(ValueError, match="unknown backend .no-such-backend.; available here"):
        make_controller("ilqr", inst, backend="no-such-backend", plan_steps=30)


@pytest.mark.parametrize("name", ["ilqr", "ilqr_rh", "pd_planner"])
def test_nan_state_raises_a_clear_error(inst, name):
    ctl = make_controller(name, inst, **LENGTH_30[name])
    x = inst.x0.copy()
    x[inst.system.x_index("beta1")] = np.nan
    with pytest.raises(ValueError, match="non-finite state.*beta1"):
        ctl(0, x)
    trace = simulate(inst, ctl, n_steps=5)  # the closed loop records it instead
    assert trace.status == "completed"


def test_offline_controller_reports_the_plan_at_step_zero(inst):
    ctl = make_controller("ilqr", inst, plan_steps=80, iterations=2)
    out0, out1 = ctl(0, inst.x0), ctl(1, inst.x0)
    assert len(out0.results) == 2 and out1.results == []
    assert [h["iteration"] for h in out0.info["ilqr"]] == [0, 1, 2]
    with pytest.raises(ValueError, match=r"unknown options \['iteratons'\]"):
        make_controller("ilqr", inst, iteratons=3)
    with pytest.raises(ValueError, match="terminal='dare' is not accepted"):
        make_controller("ilqr", inst, plan_steps=20, terminal="dare")
    np.testing.assert_array_equal(make_ilqr(inst, "riccati", "default", {"terminal": "lqr"}).Qf,
                                  make_controller("lqr", inst).P)


def test_receding_horizon_tracks_and_warm_starts(inst):
    ctl = make_controller("ilqr_rh", inst, horizon=25, iterations=2)
    trace = simulate(inst, ctl, n_steps=40)
    assert trace.status == "completed"
    assert np.all(trace.n_solves >= 1) and np.all(trace.n_solves <= 2)
    lqr = simulate(inst, make_controller("lqr", inst), n_steps=40)
    err = lambda tr: np.sqrt(np.mean((tr.x[:, 0:6:2] - tr.x_ref[:, 0:6:2]) ** 2))
    assert err(trace) < 1.5 * err(lqr)  # sane: no worse than the LQR it starts from
    # warm start: the shifted previous policy starts below the cold (LQR) nominal
    k = trace.n_steps - 1
    X_ref, U_ref = inst.ref_window(k, 26)
    cold = ctl.ilqr.solve(trace.x[k], X_ref, U_ref[:25], iterations=0)
    assert ctl._prev.history[0].cost < cold.cost


def test_planner_tracks_the_ilqr_plan(inst):
    pd = make_controller("pd", inst)
    pp = make_controller("pd_planner", inst, plan_steps=100, iterations=2)
    plan = pp.plan
    s = inst.system
    np.testing.assert_allclose(pp._pos[:, 0], [s.positions(x)[1][0] for x in plan.X])
    assert not np.allclose(pp._pos[: len(plan.X)], pd._pos[: len(plan.X)])
    trace = simulate(inst, pp, n_steps=100)
    assert trace.status == "completed" and trace.n_solves[0] == 2
