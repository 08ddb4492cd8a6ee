"""Nonlinear MPC (problems/nmpc_problem.py, problems/controllers/nmpc.py) on the NLP family
of the solver layer (solvers/nlp): the transcription against CasADi's own AD of the
pre-move model, the first input the committed code gave before the move, backend
agreement, warm starts, soft constraints, RTI, and failures that are recorded, not raised.

Fast by design: one quad (16 states), short horizons, the exact Hessian in the virtual
machine (``compiled="first-order"``: its -O1 build takes minutes); no wall-clock assertions."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import qpsolvers

import solvers

from problems.controllers import CONTROLLERS, make_controller
from problems.discrete import DiscreteModel
from problems.nmpc_problem import nmpc_ocp
from problems.scenarios import Scenario
from solvers.lq import solve_riccati, tracking_lq
from solvers.types import Status

N = 8
FO = {"compiled": "first-order"}  # the exact Hessian in the VM (tests stay cheap on an empty cache)

Q_CH5 = (100, 1, 100, 1, 100, 1) + (1,) * 10  # chapter 5's weights, for one quad
R_CH5 = (0.01, 0.1, 0.1, 0.1)

#: the plan of the committed code before the move (commit b26d7db, problems/nmpc_problem.py
#: and problems/controllers/nmpc.py): IPOPT, exact Hessian, "high", step 0 of ``scenario()``;
#: its first input, and sqpmethod+piqp's ("high") and 15 RTI steps of casadi/piqp's
PRE_MOVE_U = np.array([[1.09204376e+01, -1.45238023e-10, 9.85040076e-10, -2.05616748e-11],
                       [8.72899347e+00, -9.24253603e-05, 4.36446660e-04, 3.99287556e-09],
                       [5.79658354e+00, 4.15464814e-05, -2.54525388e-04, 9.66244697e-10]])
PRE_MOVE_FIRST = {"ipopt": 10.920437623889487, "sqp_piqp": 10.920437701444577, "rti_piqp": 10.920437700974478}


def scenario(**kw) -> Scenario:
    """One quad on the eight, started 0.3 m below and 0.5 m beside the reference with
    chapter 5's weights (the climb saturates rotors), a ceiling z <= -0.29 m 1 cm above the
    start, between it and the reference (z = 0), and attitude limits."""
    base = dict(name="test-nmpc", description="nmpc tests", system="one", reference="eight",
                duration=1.0, Q=Q_CH5, R=R_CH5, start=(-0.5, 0.2, -0.3), horizon=N,
                state_bounds={"zP": (-1.0, -0.29), "phi1": (-20.0, 20.0), "theta1": (-20.0, 20.0)})
    base.update(kw)
    return Scenario(**base)


@pytest.fixture(scope="module")
def inst():
    return scenario().build()


def test_registered_backends_and_schema():
    assert "nmpc" in CONTROLLERS and "nmpc_rti" in CONTROLLERS
    nlp = solvers.available_backends("nlp")
    assert {"casadi/ipopt", "casadi/fatrop", "casadi/sqpmethod+hpipm"} <= set(nlp)
    assert CONTROLLERS["nmpc"].supported_backends(["osqp"]) == [b for b in nlp if "sqp_rti" not in b
                                                                and not b.startswith("rti/")]
    assert CONTROLLERS["nmpc_rti"].supported_backends([]) == [b for b in nlp if "sqpmethod+" in b or "sqp_rti" in b
                                                              or b.startswith("rti/")]
    assert "rti/riccati+piqp" in nlp and CONTROLLERS["nmpc_rti"].default_backend == "rti/riccati+piqp"
    assert "sqp/riccati+piqp" in nlp and CONTROLLERS["nmpc"].default_backend == "sqp/riccati+piqp"
    with pytest.raises(ValueError, match="hessian"):
        CONTROLLERS["nmpc"].check_arguments(options={"hessian": "bfgs"})
    with pytest.raises(ValueError, match="unknown option"):
        CONTROLLERS["nmpc"].check_arguments(options={"accept_tol": 1e-4})


def test_bad_backends_are_refused(inst):
    with pytest.raises(ValueError, match="nmpc needs an NLP backend, got 'osqp'; available here: casadi/ipopt"):
        make_controller("nmpc", inst, backend="osqp")
    with pytest.raises(ValueError, match="takes real-time iterations, got 'casadi/ipopt'.*sqpmethod"):
        make_controller("nmpc_rti", inst, backend="casadi/ipopt")
    with pytest.raises(ValueError, match="Gauss-Newton"):
        make_controller("nmpc_rti", inst, backend="casadi/sqpmethod+piqp", hessian="exact")


def test_structured_derivatives_match_casadi_ad_of_the_pre_move_model(inst):
    """The fast model (variational RK4, LDL mass-matrix solve) is the pre-move model
    (CasADi's AD of RK4(solve(M, r))): the same g, Jacobian and exact Hessian of the NLP,
    through our scatter (IPOPT, sqpmethod) and through the external F with compiled
    derivatives (fatrop's NLP), with soft and hard bounds (the soft one with a copy stage)."""
    F_old = DiscreteModel(inst.system, inst.dt, 1).F
    rng = np.random.default_rng(1)
    for soft in (False, True):
        ocp = nmpc_ocp(inst, 4, soft=soft, rho_quad=2.0, compiled="first-order")
        assert ocp.copy_stage == soft
        X, U = inst.ref_window(0, 5)
        p = ocp.params(inst.x0, X, U[:4])
        w = ocp.initial_guess(inst.x0, X, U[:4]) + 0.05 * rng.standard_normal(ocp.n_w)
        lam = rng.standard_normal(ocp.n_g)
        wv, pv = ocp.w_sym, ocp.p_sym
        g_ref = ocp.g_expr(F_old)
        g, J = ocp.jac_g_fn(w, p)
        np.testing.assert_allclose(np.asarray(g).ravel(), np.asarray(ca.Function("g", [wv, pv], [g_ref])(w, p)).ravel(),
                                   atol=1e-12)
        J_ad = ca.Function("J", [wv, pv], [ca.jacobian(g_ref, wv)])(w, p)
        np.testing.assert_allclose(J.full(), J_ad.full(), atol=1e-11)
        lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", ocp.n_g)
        H_ad = ca.Function("H", [wv, pv, lf, lg], [ca.hessian(lf * ocp.f_expr + ca.dot(lg, g_ref), wv)[0]])(w, p, 0.7, lam)
        H = ocp.hess_lag("exact")(w, p, 0.7, lam)
        np.testing.assert_allclose(H.full(), H_ad.full(), atol=1e-9)
        Hu = ocp.hess_lag("exact", triu=True)(w, p, 0.7, lam).full()
        np.testing.assert_allclose(Hu + np.triu(Hu, 1).T, H.full(), atol=1e-12)
        np.testing.assert_allclose(ocp.hess_lag("gauss-newton")(w, p, 1.0, lam).full(), ocp.H_gn.toarray())
        nlp = ocp.nlp_ad()
        J2 = ca.Function("J", [wv, pv], [ca.jacobian(nlp["g"], wv)])(w, p)
        H2 = ca.Function("H", [wv, pv, lf, lg], [ca.hessian(lf * nlp["f"] + ca.dot(lg, nlp["g"]), wv)[0]])(w, p, 0.7, lam)
        np.testing.assert_allclose(J2.full(), J_ad.full(), atol=1e-11)
        np.testing.assert_allclose(H2.full(), H_ad.full(), atol=1e-9)


def test_the_first_input_is_the_one_before_the_move(inst):
    """IPOPT, sqpmethod (piqp), the SQP on the LQ step (riccati+piqp) and repeated RTI steps
    (piqp) at convergence give the plan the committed code gave before the NLP family
    existed (PRE_MOVE_*)."""
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", settings="high", **FO)
    sq = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp", settings="high")
    lq = make_controller("nmpc", inst, backend="sqp/riccati+piqp", settings="high")
    rti = make_controller("nmpc_rti", inst, backend="casadi/sqpmethod+piqp")
    a, b, d = ip(0, inst.x0), sq(0, inst.x0), lq(0, inst.x0)
    for _ in range(15):
        c = rti(0, inst.x0)
    for out, key in ((a, "ipopt"), (b, "sqp_piqp"), (d, "sqp_piqp"), (c, "rti_piqp")):
        assert out.info["fallback"] == "" and out.result.success(), (key, out.result.message)
        assert out.u[0] == pytest.approx(PRE_MOVE_FIRST[key], abs=1e-6)
        assert out.u[0] == pytest.approx(PRE_MOVE_U[0, 0], abs=1e-6)
    _, U, _ = ip.ocp.unpack(a.result.x)
    np.testing.assert_allclose(U[:3], PRE_MOVE_U, atol=1e-6)


def test_fatrop_layout_is_detected_and_reaches_ipopts_plan(inst):
    """The NLP is written the way fatrop's structure detection needs it: N + 1 stages with
    the copy stage (no controls at its end), slacks as controls; it reaches IPOPT's plan,
    first cold, then from the shifted plan with its warm instance."""
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", **FO)
    fa = make_controller("nmpc", inst, backend="casadi/fatrop", **FO)
    x = inst.x0
    for k in range(2):
        a, b = ip(k, x), fa(k, x)
        assert b.result.status is Status.OPTIMAL and b.result.success(), b.result.message
        # interior points at the default profile (tolerance 1e-6, scaled): within 0.05 % of
        # each other on the active rotor limit (measured: 3e-4 cold, 2e-3 warm, of 10.9 N)
        np.testing.assert_allclose(b.u, a.u, atol=5e-3)
        x = x + 0.01 * np.arange(len(x)) / len(x)  # any nearby state: the same for both
    assert b.info["warm"]
    st = fa.session.backend._solvers["warm"].stats()
    ns = fa.ocp.ns
    assert st["N"] == N + 1 and list(st["nx"]) == [16] * (N + 2)
    assert list(st["nu"]) == [4] + [4 + ns] * (N - 1) + [ns, 0]


@pytest.mark.parametrize("backend,opts", [("casadi/sqpmethod+piqp", {}), ("casadi/sqpmethod+hpipm", {}),
                                          ("casadi/sqpmethod+hpipm", {"soft": False}),
                                          ("sqp/riccati+piqp", {}), ("sqp/clarabel", {}),
                                          ("sqp/riccati+piqp", {"soft": False})])
def test_ipopt_and_sqp_agree(inst, backend, opts):
    """IPOPT (exact Hessian) and SQP (Gauss-Newton; hpipm given the OCP structure, soft and
    hard) reach the same KKT point, with a rotor limit and the ceiling active."""
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", settings="high", **FO)
    sq = make_controller("nmpc", inst, backend=backend, settings="mid", **opts)
    a, b = ip(0, inst.x0), sq(0, inst.x0)
    for out in (a, b):
        r = out.result
        assert r.status is Status.OPTIMAL and out.info["fallback"] == "" and r.success(), r.message
        assert r.iterations >= 1 and r.solve_time > 0 and r.wall_time >= r.solve_time
    assert b.result.dual_residual < 1e-6 and b.result.duality_gap < 1e-6
    Xa, Ua, _ = ip.ocp.unpack(a.result.x)
    Xb, Ub, _ = sq.ocp.unpack(b.result.x)
    np.testing.assert_allclose(Ua, Ub, atol=1e-5)
    np.testing.assert_allclose(Xa, Xb, atol=1e-5)
    G, lo, hi = inst.actuators.input_constraints()
    assert np.max(Ub @ G.T) > hi[0] - 1e-6  # a rotor limit is active
    assert np.max(Xb[1:, inst.system.x_index("zP")]) > -0.29 - 1e-6  # the ceiling is active
    assert b.result.extra["max_slack"] < 1e-7  # the exact penalty leaves s = 0


def _lq(inst, x0, constrained=False):
    x_eq, u_eq = inst.trim
    Ad, Bd = inst.system.linearize(x_eq, u_eq, dt=inst.dt)
    Xr, Ur = inst.ref_window(0, N + 1)
    kw = {}
    if constrained:
        G, lo, hi = inst.actuators.input_constraints()
        kw = dict(D=np.vstack([G, -G]), d=np.concatenate([hi - G @ u_eq, -(lo - G @ u_eq)]))
    return tracking_lq(Ad, Bd, inst.Q, inst.R, inst.Qf, x0 - x_eq, Xr - x_eq, Ur[:N] - u_eq, **kw)


@pytest.mark.parametrize("backend", ["casadi/sqpmethod+hpipm", "casadi/ipopt"])
def test_linear_plant_equals_lq_solution(inst, backend):
    """NMPC on the linearised plant is the LQ problem: unconstrained it equals the Riccati
    solution, with the rotor limits Clarabel's solution of the LQ problem's QP."""
    x0, (x_eq, u_eq) = inst.x0, inst.trim
    ctl = make_controller("nmpc", inst, backend=backend, model="linear", input_constraints=False,
                          state_bounds=False, settings="high", **FO)
    X, U, _ = ctl.ocp.unpack(ctl(0, x0).result.x)
    Xl, Ul, _ = solve_riccati(_lq(inst, x0))
    np.testing.assert_allclose(X, Xl + x_eq, atol=1e-7)
    np.testing.assert_allclose(U, Ul + u_eq, atol=1e-7)
    ctl = make_controller("nmpc", inst, backend=backend, model="linear", state_bounds=False, settings="high", **FO)
    X, U, _ = ctl.ocp.unpack(ctl(0, x0).result.x)
    qp = _lq(inst, x0, constrained=True).compile("sparse")
    sol = qpsolvers.solve_problem(qp.problem(), "clarabel", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    Xq, Uq = qp.unpack(sol.x)
    G, lo, hi = inst.actuators.input_constraints()
    assert sol.found and np.max(U @ G.T - hi) > -1e-6  # a rotor limit is active
    np.testing.assert_allclose(U, Uq + u_eq, atol=1e-6)
    np.testing.assert_allclose(X, Xq + x_eq, atol=1e-6)


@pytest.mark.parametrize("backend,opts", [("casadi/ipopt", FO),
                                          ("casadi/sqpmethod+piqp", {"solver_options": {"max_iter_ls": 0}})])
def test_warm_start_reduces_iterations(inst, backend, opts):
    """The second solve of a shifted problem needs fewer iterations from the shifted
    solution (primal and multipliers) than cold from a rollout of the reference inputs
    (from the default cold start, the Gauss-Newton plan, sqpmethod needs as few)."""
    warm = make_controller("nmpc", inst, backend=backend, **opts)
    cold = make_controller("nmpc", inst, backend=backend, warm_start="cold", initial_guess="rollout", **opts)
    out0 = warm(0, inst.x0)
    x1 = np.asarray(warm.ocp.F(inst.x0, out0.u)).ravel()  # exactly the predicted state
    w, c = warm(1, x1), cold(1, x1)
    assert w.info["warm"] and not c.info["warm"]
    assert w.result.success() and c.result.success()
    assert w.result.iterations < c.result.iterations, (backend, w.result.iterations, c.result.iterations)
    np.testing.assert_allclose(w.u, c.u, atol=1e-3)


@pytest.mark.parametrize("qp", ["piqp", "hpipm"])
def test_rti_converges_to_the_nmpc_solution(inst, qp):
    """Repeated RTI steps on the same state and reference are Gauss-Newton SQP iterations:
    each is verified by its QP's residuals, and they reach the converged NMPC plan."""
    ref = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp", settings="high")(0, inst.x0)
    rti = make_controller("nmpc_rti", inst, backend=f"casadi/sqpmethod+{qp}", initial_guess="rollout")
    gaps = []
    for _ in range(12):
        out = rti(0, inst.x0)
        r = out.result
        assert r.status is Status.OPTIMAL and r.iterations == 1 and out.info["fallback"] == "", r.message
        assert r.success() and r.dual_residual < 1e-6
        gaps.append(np.abs(r.x - ref.result.x).max())
    assert gaps[-1] < 1e-5 < 1e-4 < gaps[0] and np.all(np.diff(gaps[:3]) < 0)
    assert "nlp_primal_residual" not in out.info  # deferred: computed after the clock
    assert out.details()["nlp_primal_residual"] < 1e-8
    np.testing.assert_allclose(out.u, ref.u, atol=1e-5)


def test_qpoases_takes_the_rti_steps_with_the_dynamics_as_equalities():
    """qpOASES, told that rows with equal bounds are equalities (``enableEqualities``), takes
    the RTI steps of t4.3-eight (one quad, N = 10), each verified, the first step's input that
    of the same step through piqp. Without the option its initial homotopy stopped at a
    division by zero in the TQ factorisation on every step (measured)."""
    from problems.scenarios import get_scenario

    scen = get_scenario("t4.3-eight").build()
    ctl = make_controller("nmpc_rti", scen, backend="casadi/sqpmethod+qpoases", horizon=10)
    ref = make_controller("nmpc_rti", scen, backend="casadi/sqpmethod+piqp", horizon=10)(0, scen.x0)
    step, x = scen.plant.stepper(4), scen.x0
    for k in range(3):
        out = ctl(k, x)
        assert out.result.status is Status.OPTIMAL and out.result.success(), out.result.message
        if k == 0:
            np.testing.assert_allclose(out.u, ref.u, atol=1e-5)
        x = np.asarray(step(x, out.u, np.zeros(scen.plant.nw), scen.dt)).ravel()


def test_initial_plan_is_a_verified_qp_step_toward_the_reference(inst):
    """The cold start's plan: one Gauss-Newton QP step from the reference, verified by its
    QP residuals, starting at the measured state."""
    ctl = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp")
    Xr, Ur = inst.ref_window(0, N + 1)
    plan = ctl.session.initial_plan(ctl.ocp.problem(inst.x0, Xr, Ur[:N]))
    assert plan.success() and plan.iterations == 1
    X, U, _ = ctl.ocp.unpack(plan.x)
    np.testing.assert_allclose(X[0], inst.x0, atol=1e-9)
    G, lo, hi = inst.actuators.input_constraints()
    assert np.all(U @ G.T <= hi + 1e-6) and np.all(U @ G.T >= lo - 1e-6)
    out = ctl(0, inst.x0)
    assert out.result.extra["initial_plan_time"] > 0 and out.result.solve_time > out.result.extra["initial_plan_time"]


def test_soft_bounds_record_slack_and_hard_infeasibility_falls_back():
    """Started 5 cm beyond the wall: the soft problem is solved with a positive slack
    (recorded), the hard one is infeasible: recorded, and the reference input applied."""
    inst = scenario(state_bounds={"yP": (-1.0, 0.15)}).build()  # y0 = 0.2 violates y <= 0.15
    out = make_controller("nmpc", inst, backend="casadi/ipopt", **FO)(0, inst.x0)
    assert out.result.success() and out.info["fallback"] == ""
    assert out.info["max_slack"] > 1e-3 and out.result.extra["max_slack"] == out.info["max_slack"]
    hard = make_controller("nmpc", inst, backend="casadi/ipopt", soft=False, max_iter=60, initial_guess="rollout", **FO)
    out = hard(0, inst.x0)
    assert out.result.status in (Status.INFEASIBLE, Status.MAX_ITER, Status.ERROR)
    assert out.info["status"] == str(out.result.status) and out.info["fallback"] == "reference"
    np.testing.assert_allclose(out.u, inst.ref_window(0, 1)[1][0])


def test_failed_solves_are_recorded_with_fallbacks(inst):
    """A solver that raises, or stops at its iteration limit, never ends the loop: the
    status is recorded and the last accepted plan, shifted, is applied."""
    ctl = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp")
    good = ctl(0, inst.x0)
    _, plan, _ = ctl.ocp.unpack(good.result.x)

    def boom(*args, **kwargs):
        raise RuntimeError("solver crashed")

    for solver in ctl.session.backend._solvers:
        ctl.session.backend._solvers[solver] = boom
    out = ctl(1, inst.x0)
    assert out.result.status is Status.ERROR and "solver crashed" in out.result.message
    assert out.info["fallback"] == "shifted_plan" and out.info["status"] == "error"
    np.testing.assert_array_equal(out.u, plan[1])
    np.testing.assert_array_equal(ctl(3, inst.x0).u, plan[3])
    lim = make_controller("nmpc", inst, backend="casadi/ipopt", max_iter=1, **FO)
    out = lim(0, inst.x0)
    assert out.result.status is Status.MAX_ITER and out.info["fallback"] == "reference"


def test_closed_loop_smoke(inst):
    from bench.metrics import run_metrics
    from bench.sim import simulate

    ctl = make_controller("nmpc_rti", inst, backend="casadi/sqpmethod+hpipm")
    tr = simulate(inst, ctl, n_steps=10)
    assert tr.status == "completed" and run_metrics(inst, tr)["n_failures"] == 0
    assert np.all(np.isfinite(tr.solves["solve_time"])) and ctl.setup_time > 0


def test_tension_rows_keep_the_table_52_approach_taut():
    """Table 5.2's far start, two quads, RTI: without the cable-tension rows the plan brakes
    with the cables slack and the plant leaves the model's domain (measured: step 32; 44 on
    the nominal plant, 30 on the eight); with them every step's plant tensions stay
    positive. The rows are the plant's own tensions (PayloadSystem.f_tensions) at the
    trim's floor; the plant here is the mismatched one of Table 5.2 (payload +20 %)."""
    from bench.sim import simulate
    from problems.nmpc_problem import tension_constraint
    from problems.scenarios import get_scenario

    inst = get_scenario("t5.2-spiral").build()
    s = inst.system
    pc = tension_constraint(s, inst.trim, 0.1)
    np.testing.assert_allclose(pc.lo, 0.1 * s.tensions(*inst.trim))
    x, u = inst.x0, inst.trim.u
    np.testing.assert_allclose(np.asarray(pc.h(x, u)).ravel(), s.tensions(x, u), rtol=1e-12)
    runs = {}
    for taut in (False, True):
        # the VM, not the compiled stage library: its build (about 20 s) would dominate here
        ctl = make_controller("nmpc_rti", inst, backend="casadi/sqpmethod+piqp", cable_tension=taut,
                              compiled="none")
        try:
            runs[taut] = simulate(inst, ctl, n_steps=36)
        finally:
            ctl.close()
    assert runs[False].status == "diverged" and "slack" in runs[False].message
    tr = runs[True]
    assert tr.status == "completed", tr.message
    T = np.array([inst.plant.tensions(x, u) for x, u in zip(tr.x[1:], tr.u_applied)])
    assert T.min() > 0
