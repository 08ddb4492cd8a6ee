"""The LMPC controllers ("lmpc", "ltv_mpc"): the unconstrained case equals the Riccati
solution, every QP backend agrees on the constrained first input, limits hold in closed
loop, failed solves fall back without ending the loop."""
import numpy as np
import pytest

import solvers
from bench.metrics import run_metrics
from bench.sim import simulate
from problems.controllers import make_controller
from problems.scenarios import Scenario, get_scenario
from problems.scenarios.ch4 import Q_TWO, R_TWO
from problems.scenarios.ch5 import CABLES
from solvers.backends import RawSolution
from solvers.backends.osqp_native import OsqpBackend
from solvers.types import Status

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def near_hover(offset=0.02, **kw):
    """Two quads in chapter 5's formation holding the origin from a small offset: nothing
    comes near the rotor limits or the (wide) state bounds."""
    base = dict(name="test-lmpc-hover", description="hover", system="two-single", reference="hover",
                duration=1.0, Q=Q_TWO, R=R_TWO, cable_angles_deg=CABLES,
                start=(offset, -offset, offset / 2), state_bounds={"xP": (-5.0, 5.0)}, horizon=30)
    base.update(kw)
    return Scenario(**base).build()


def test_inactive_constraints_lmpc_equals_riccati_solution():
    inst = near_hover()
    ctl = make_controller("lmpc", inst, backend="clarabel", settings="high")
    x, steps = inst.x0, 0
    stepper = inst.system.stepper(4)
    for k in range(15):
        out = ctl(k, x)
        assert out.details()["n_active"] == 0 and out.info["fallback"] == ""
        _, U_ric = ctl.ocp.solve_riccati(k, x)
        np.testing.assert_allclose(out.u, U_ric[0], atol=1e-6, err_msg=f"step {k}")
        X_plan, U_plan = ctl._plan
        np.testing.assert_allclose(U_plan, U_ric, atol=1e-5)
        x = np.asarray(stepper(x, out.u, np.zeros(inst.system.nw), inst.dt)).ravel()
        steps += 1
    assert steps == 15
    if "riccati" in solvers.available_backends():  # the structure-exploiting backend itself
        ric = make_controller("lmpc", inst, backend="riccati", input_limits=False, state_bounds=False)
        out = ric(0, inst.x0)
        assert out.info["fallback"] == ""
        np.testing.assert_allclose(out.u, ctl.ocp.solve_riccati(0, inst.x0)[1][0], atol=1e-8)


@pytest.fixture(scope="module")
def saturated_start():
    """Section 5.4.1's spiral from (0, 0, 0), 1 m from the reference: the rotor limits are
    active in the first input. N = 20 so that dense backends get a small condensed QP."""
    inst = get_scenario("t5.1-spiral").build()
    ref = make_controller("lmpc", inst, backend="clarabel", settings="high", N=20, state_bounds=False)
    out = ref(0, inst.x0)
    assert out.details()["n_active_u0"] > 0, "the rotor limits must be active in the first input"
    return inst, out.u


QP_BACKENDS = [b for b in solvers.available_backends() if b != "riccati"]
TIME_LIMIT = 60.0  # s per solve (hard: isolated): far above every solve here, so no verdict depends on the load
# measured here on this QP (N = 20): 9.4 s per solve (the others: at most 2 s); beyond this file's budget
SLOW = {"casadi/superscs": "9.4 s per solve on this QP (measured; it then fails verification: dual 7.4e-05)"}
# backend -> (the status it ends with, what was measured at "mid": residuals primal, dual,
# gap against mid's 1e-6, or the solver's message): the controller rejects its solve
FAILS: dict[str, tuple[str, str]] = {
    "cvxpy/ECOS": ("optimal", "dual 7.5e-04, gap 3.8e-03"),
    "qpsolvers/ecos": ("optimal", "dual 3.7e-04, gap 2.2e-03"),
    "cvxpy/HIGHS": ("optimal", "gap 1.0e-04"),
    "qpsolvers/highs": ("optimal", "gap 1.0e-04"),
    "casadi/highs": ("optimal", "gap 1.0e-04"),
    "cvxpy/PROXQP": ("optimal", "gap 1.2e-06"),
    "cvxpy/QPALM": ("optimal", "gap 1.1e-03"),
    "qpsolvers/qpalm": ("optimal", "gap 1.1e-03"),
    "casadi/qrqp": ("inaccurate", "SOLVER_RET_UNKNOWN: failed to calculate search direction"),
}

class NotCertified(AssertionError):
    """The controller rejected the backend's solve (a fallback): the expected failure of a
    ``FAILS`` entry."""


def _backend_params():
    out = []
    for b in QP_BACKENDS:
        marks = []
        if b in SLOW:
            marks = [pytest.mark.skip(reason=f"{b}: {SLOW[b]}")]
        elif b in FAILS:
            marks = [pytest.mark.xfail(raises=NotCertified, strict=True, reason=f"{b}: {FAILS[b][0]}, {FAILS[b][1]}")]
        out.append(pytest.param(b, marks=marks, id=b))
    return out


@pytest.mark.parametrize("backend", _backend_params())
def test_every_backend_agrees_on_the_first_input(saturated_start, backend):
    """A solve the controller applies is verified at "mid" and reproduces the reference input;
    a solve it rejects (a fallback) is a failure of the backend, never a pass or a skip."""
    inst, u_ref = saturated_start
    ctl = make_controller("lmpc", inst, backend=backend, settings="mid", N=20, state_bounds=False,
                          time_limit=TIME_LIMIT, isolate=True)
    try:
        out = ctl(0, inst.x0)
    finally:
        ctl.close()
    res = out.result
    if out.info["fallback"]:
        measured = (f"{res.status}; residuals {res.primal_residual:.1e} {res.dual_residual:.1e} "
                    f"{res.duality_gap:.1e}; {out.info['message'][:80]}")
        listed = FAILS.get(backend)
        if listed is not None and listed[0] != str(res.status):
            raise AssertionError(f"{backend} ends {res.status}, listed as {listed[0]}: {measured}")
        raise NotCertified(f"{backend}: the controller fell back ({out.info['fallback']}): {measured}")
    assert res.success("mid"), f"{backend}: an applied solve must be verified ({res.status})"
    err = float(np.max(np.abs(out.u - u_ref)))
    assert err <= 1e-5, f"{backend}: |du0| = {err:.2e}"  # mid's 1e-6 residuals: the input within 1e-5


def test_closed_loop_limits_hold_and_state_bounds_break_only_by_slack():
    """Section 5.4.1's spiral, 80 steps: the rotors are saturated at the plant and the plan
    respects them; the plan's states leave the bounds only by the slack it pays; the plant
    leaves them by no more than the recorded slack plus the one-step prediction error."""
    inst = get_scenario("t5.1-spiral").build()
    ctl = make_controller("lmpc", inst, backend="piqp", settings="mid", N=30)
    trace = simulate(inst, ctl, n_steps=80)
    assert trace.status == "completed"
    m = run_metrics(inst, trace)
    assert m["n_failures"] == 0
    assert m["max_input_violation"] < 1e-9  # the plant never gets more than the rotors give
    assert m["max_input_violation_cmd"] < 1e-5  # the LMPC itself asks for no more
    assert max(i["n_active_input"] for i in ctl.log) > 0  # the limits were really in play
    assert max(i["n_active_state"] for i in ctl.log) > 0
    ocp = ctl.ocp
    for info in ctl.log:  # the plan pays for every excursion with slack
        assert info["plan_violation"] <= info["max_slack"] + 1e-5
    pred_err = 0.0
    slack = np.array([i["max_slack"] for i in ctl.log])
    plant = inst.state_violation(trace.x[1:])
    A, B = ocp.A, ocp.B
    for k in range(len(slack)):
        dx, du = trace.x[k] - ocp.x_trim, trace.u_applied[k] - ocp.u_trim
        pred = ocp.x_trim + A @ dx + B @ du
        pred_err = max(pred_err, float(np.max(np.abs(pred - trace.x[k + 1])[ocp.bounded])))
    assert pred_err < 5e-3
    assert plant.max() <= slack.max() + pred_err + 1e-6


def test_failed_solves_fall_back_and_are_recorded():
    class Flaky(OsqpBackend):
        """OSQP that fails on calls 1, 4, 5 (0-based): before any plan, then twice in a row."""

        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.calls = -1

        def solve(self, problem, warm):
            self.calls += 1
            if self.calls in (0, 4, 5):
                return RawSolution(Status.ERROR, message="injected failure")
            return super().solve(problem, warm)

    solvers.register("test/flaky-osqp", Flaky, replace=True)
    try:
        inst = get_scenario("t5.1-eight").build()
        ctl = make_controller("lmpc", inst, backend="test/flaky-osqp", settings="mid", N=20)
        trace = simulate(inst, ctl, n_steps=8)
    finally:
        solvers.unregister("test/flaky-osqp")
    assert trace.status == "completed" and ctl.n_failures == 3
    log = ctl.log
    assert [i["fallback"] for i in log] == ["trim", "", "", "", "plan", "plan", "", ""]
    np.testing.assert_allclose(trace.u_cmd[0], inst.trim.u)
    # step 3's plan supplies steps 4 and 5: its second and third inputs
    assert "injected failure" in log[4]["message"] and log[4]["status"] == "error"
    assert trace.solve_status[4] == "error" and run_metrics(inst, trace)["n_failures"] == 3


def test_fallback_uses_the_shifted_plan():
    inst = get_scenario("t5.1-eight").build()
    ctl = make_controller("lmpc", inst, backend="osqp", settings="mid", N=20)
    out0 = ctl(0, inst.x0)
    X, U = ctl._plan
    ctl.session.close()  # every later solve now fails (closed session)
    out1, out2 = ctl(1, inst.x0), ctl(2, inst.x0)
    assert out1.info["fallback"] == out2.info["fallback"] == "plan"
    np.testing.assert_allclose(out1.u, U[1])
    np.testing.assert_allclose(out2.u, U[2])
    assert out0.info["fallback"] == "" and ctl.n_failures == 2


def test_move_blocking_and_condensed_form_in_the_controller():
    inst = get_scenario("t5.2-eight").build()
    ctl = make_controller("lmpc", inst, backend="qpsolvers/daqp", N=20, Nc=4)
    assert ctl.form == "condensed"  # the dense solver gets the condensed QP
    out = ctl(0, inst.x0)
    assert out.info["fallback"] == ""
    U = ctl._plan[1]
    np.testing.assert_allclose(U[3:], np.broadcast_to(U[3], U[3:].shape), atol=1e-12)
    sparse = make_controller("lmpc", inst, backend="clarabel", settings="high", N=20, Nc=4)
    np.testing.assert_allclose(sparse(0, inst.x0).u, out.u, atol=1e-5)


def test_warm_start_cuts_osqp_iterations():
    inst = get_scenario("t5.1-eight").build()
    its = {}
    for mode in ("auto", "none"):
        ctl = make_controller("lmpc", inst, backend="osqp", N=30, warm_start=mode)
        trace = simulate(inst, ctl, n_steps=25)
        its[mode] = np.median(trace.solves["iterations"][5:])
    assert its["auto"] < its["none"]


def test_ltv_mpc_along_a_hover_reference_matches_lmpc():
    """Along a "hover"-mode reference every linearisation point is the trim moved along
    the path, so the time-varying model (RK4 Jacobians, affine terms) must reproduce the
    time-invariant one (exact ZOH) up to the RK4 error: the two closed loops coincide."""
    inst = get_scenario("t5.1-eight").build()
    traces = {}
    for name in ("ltv_mpc", "lmpc"):
        ctl = make_controller(name, inst, backend="osqp", settings="mid", N=40)
        traces[name] = simulate(inst, ctl, n_steps=40)
        m = run_metrics(inst, traces[name])
        assert traces[name].status == "completed" and m["n_failures"] == 0
        assert m["max_input_violation_cmd"] < 1e-3
    A, B, c = ctl.ocp.linearization(0)
    assert np.abs(c).max() < 1e-12  # (lmpc: no affine term)
    ltv = make_controller("ltv_mpc", inst, backend="osqp", N=40).ocp
    A, B, c = ltv.linearization(10)
    assert np.abs(A[0] - ctl.ocp.A).max() < 1e-4 and np.abs(B[0] - ctl.ocp.B).max() < 1e-4
    assert np.abs(c).max() < 1e-6  # the hover trim moved along the path is an equilibrium
    np.testing.assert_allclose(traces["ltv_mpc"].x, traces["lmpc"].x, atol=1e-3)


def test_unknown_option_is_refused():
    inst = get_scenario("t5.1-eight").build()
    with pytest.raises(ValueError, match="unknown options"):
        make_controller("lmpc", inst, horizon_length=10)
    with pytest.raises(ValueError, match="warm_start"):
        make_controller("lmpc", inst, warm_start="sometimes")
