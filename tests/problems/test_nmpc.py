"""Nonlinear MPC (problems/nmpc_problem.py, problems/controllers/nmpc.py): the transcription
against CasADi's own AD and against the LQ solution on the linearised plant, backend
agreement, warm starts, soft constraints, RTI, and failures that are recorded, not raised.

Fast by design: one quad (16 states), short horizons; no wall-clock assertions."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import qpsolvers

from problems.controllers import CONTROLLERS, make_controller
from problems.controllers.nmpc import parse_backend, profile_tol
from problems.nmpc_problem import NMPCProblem, nonlinear_model
from problems.scenarios import Scenario
from solvers.lq import solve_riccati, tracking_lq
from solvers.types import Status

N = 8


Q_CH5 = (100, 1, 100, 1, 100, 1) + (1,) * 10  # chapter 5's weights, for one quad
R_CH5 = (0.01, 0.1, 0.1, 0.1)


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


def test_registered():
    assert "nmpc" in CONTROLLERS and "nmpc_rti" in CONTROLLERS
    assert parse_backend("casadi/sqpmethod+osqp") == ("sqpmethod", "osqp")
    assert parse_backend("casadi/ipopt") == ("ipopt", None)
    assert parse_backend("casadi/piqp") == ("conic", "piqp")
    with pytest.raises(ValueError, match="unknown NMPC backend"):
        parse_backend("osqp")
    assert profile_tol("high") == 1e-9 and profile_tol("default") == 1e-6


def test_structured_derivatives_match_casadi_ad(inst):
    """Our Jacobian and exact Hessian (per-stage functions scattered into the NLP pattern)
    equal CasADi's AD of the whole NLP, with soft and hard bounds."""
    F = nonlinear_model(inst.system, inst.dt)
    rng = np.random.default_rng(1)
    for soft in (False, True):
        prob = NMPCProblem(F, 4, inst.Q, inst.R, inst.Qf, u_con=inst.actuators.input_constraints(),
                           x_bounds=inst.state_bounds, soft=soft, rho_quad=2.0)
        X, U = inst.ref_window(0, 5)
        p = prob.params(inst.x0, X, U[:4])
        w = prob.initial_guess(inst.x0, X, U[:4]) + 0.05 * rng.standard_normal(prob.n_w)
        lam = rng.standard_normal(prob.n_g)
        wv, pv = prob.w_sym, prob.p_sym
        J_ad = ca.Function("J", [wv, pv], [ca.jacobian(prob.g_expr, wv)])(w, p)
        g, J = prob.jac_g_fn(w, p)
        np.testing.assert_allclose(np.asarray(g).ravel(),
                                   np.asarray(ca.Function("g", [wv, pv], [prob.g_expr])(w, p)).ravel(), atol=1e-12)
        np.testing.assert_allclose(J.full(), J_ad.full(), atol=1e-11)
        lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", prob.n_g)
        H_ad = ca.Function("H", [wv, pv, lf, lg], [ca.hessian(lf * prob.f_expr + ca.dot(lg, prob.g_expr), wv)[0]])
        H = prob.hess_lag("exact")(w, p, 0.7, lam)
        np.testing.assert_allclose(H.full(), H_ad(w, p, 0.7, lam).full(), atol=1e-9)
        Hu = prob.hess_lag("exact", triu=True)(w, p, 0.7, lam).full()
        np.testing.assert_allclose(Hu + np.triu(Hu, 1).T, H.full(), atol=1e-12)
        np.testing.assert_allclose(prob.hess_lag("gauss-newton")(w, p, 1.0, lam).full(), prob.H_gn)


def test_shift_moves_stages(inst):
    F = nonlinear_model(inst.system, inst.dt)
    prob = NMPCProblem(F, 4, inst.Q, inst.R, inst.Qf, x_bounds=inst.state_bounds, soft=True)
    rng = np.random.default_rng(2)
    X, U, S = rng.standard_normal((5, 16)), rng.standard_normal((4, 4)), rng.random((4, prob.ns))
    w = prob.pack(X, U, S)
    Xu, Uu, Su = prob.unpack(w)
    np.testing.assert_array_equal(Xu, X), np.testing.assert_array_equal(Uu, U), np.testing.assert_array_equal(Su, S)
    lam = rng.standard_normal(prob.n_g)
    w2, lam2, _ = prob.shift(w, lam, np.zeros(prob.n_w))
    X2, U2, S2 = prob.unpack(w2)
    np.testing.assert_array_equal(X2[:4], X[1:]), np.testing.assert_array_equal(U2[:3], U[1:])
    np.testing.assert_allclose(X2[4], np.asarray(F(X[4], U[3])).ravel())
    np.testing.assert_array_equal(S2[:3], S[1:])
    st = prob.stages
    np.testing.assert_array_equal(lam2[st[0].gap], lam[st[1].gap])
    np.testing.assert_array_equal(lam2[st[1].xb], lam[st[2].xb])
    np.testing.assert_array_equal(lam2[st[0].x0], lam[st[0].gap])


def test_fatrop_layout_is_detected(inst):
    """The NLP is written the way fatrop's structure detection needs it: it finds N stages
    of (nx, nu + slacks) and solves to the same plan as IPOPT."""
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", settings="high")
    fa = make_controller("nmpc", inst, backend="casadi/fatrop", settings="high")
    u_ip, u_fa = ip(0, inst.x0), fa(0, inst.x0)
    assert u_fa.result.status is Status.OPTIMAL, u_fa.result.message
    st = fa.solver.stats()
    assert st["N"] == N and list(st["nx"]) == [16] * (N + 1)
    assert list(st["nu"]) == [4] + [4 + fa.problem.ns] * (N - 1) + [fa.problem.ns]
    np.testing.assert_allclose(u_fa.u, u_ip.u, atol=1e-6, rtol=1e-6)
    assert fa.solver is fa._solver_cold  # the first solve is cold


def test_fatrop_warm_instance_reaches_the_ipopt_solution(inst):
    """From the second step on fatrop starts the shifted plan with its warm instance (small
    barrier and bound push, FATROP_WARM) and still reaches IPOPT's KKT point."""
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", settings="high")
    fa = make_controller("nmpc", inst, backend="casadi/fatrop", settings="high")
    x = inst.x0
    for k in range(2):
        a, b = ip(k, x), fa(k, x)
        x = x + 0.01 * np.arange(len(x)) / len(x)  # any nearby state: the same for both
    assert b.info["warm"] and fa.solver is fa._solver_warm
    assert fa.solver.stats()["fatrop"]["iterations_count"] >= 1
    assert b.result.status is Status.OPTIMAL, b.result.message
    assert b.result.primal_residual < 1e-8 and b.result.dual_residual < 1e-6
    np.testing.assert_allclose(b.u, a.u, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("backend,opts", [("casadi/sqpmethod+piqp", {}),
                                          ("casadi/sqpmethod+hpipm", {"soft": False})])
def test_ipopt_and_sqp_agree_on_first_input(inst, backend, opts):
    """Same problem, same start: IPOPT (exact Hessian) and SQP (Gauss-Newton; piqp on the
    soft problem, hpipm on the hard one, which has the same solution since the exact
    penalty leaves the slacks at zero) reach the same KKT point; the rotor limit and the
    ceiling are active there."""
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", hessian="exact", settings="high")
    sq = make_controller("nmpc", inst, backend=backend, settings="mid", **opts)
    a, b = ip(0, inst.x0), sq(0, inst.x0)
    for out, tol in ((a, 1e-9), (b, 1e-6)):
        r = out.result
        assert r.status is Status.OPTIMAL and out.info["fallback"] is None, r.message
        assert r.primal_residual < 1e-8 and r.dual_residual < tol and r.duality_gap < tol
        assert r.iterations >= 1 and r.success()
        assert r.solve_time > 0 and r.wall_time >= r.solve_time
    np.testing.assert_allclose(a.u, b.u, atol=1e-5, rtol=1e-6)
    Xa, Ua, _ = ip.problem.unpack(a.result.x)
    Xb, Ub, _ = sq.problem.unpack(b.result.x)  # (the hard problem has no slacks)
    np.testing.assert_allclose(Xa, Xb, atol=1e-5)
    np.testing.assert_allclose(Ua, Ub, atol=1e-5)
    _, U, _ = sq.problem.unpack(b.result.x)
    G, lo, hi = inst.actuators.input_constraints()
    assert np.max(U @ G.T) > hi[0] - 1e-6 or np.min(U @ G.T) < lo[0] + 1e-6  # a rotor limit is active
    X, _, _ = sq.problem.unpack(b.result.x)
    assert np.max(X[1:, inst.system.x_index("zP")]) > -0.29 - 1e-6  # the ceiling is active
    assert b.result.extra["max_slack"] < 1e-7  # feasible: the exact penalty leaves s = 0


def _lq(inst, x0, k=0, constrained=False):
    x_eq, u_eq = inst.trim
    Ad, Bd = inst.system.linearize(x_eq, u_eq, dt=inst.dt)
    Xr, Ur = inst.ref_window(k, N + 1)
    kw = {}
    if constrained:
        G, lo, hi = inst.actuators.input_constraints()
        kw = dict(D=np.vstack([G, -G]), d=np.concatenate([hi - G @ u_eq, -(lo - G @ u_eq)]))
    return tracking_lq(Ad, Bd, inst.Q, inst.R, inst.Qf, x0 - x_eq, Xr - x_eq, Ur[:N] - u_eq, **kw)


@pytest.mark.parametrize("backend", ["casadi/sqpmethod+piqp", "casadi/ipopt"])
def test_linear_plant_equals_lq_solution(inst, backend):
    """NMPC on the linearised plant (exact ZOH of xdot = A dx + B du) is the LQ problem:
    unconstrained it equals the Riccati solution, with the rotor limits the QP solution."""
    x0 = inst.x0
    ctl = make_controller("nmpc", inst, backend=backend, model="linear", input_constraints=False,
                          state_bounds=False, settings="high")
    out = ctl(0, x0)
    X, U, _ = ctl.problem.unpack(out.result.x)
    Xl, Ul, _ = solve_riccati(_lq(inst, x0))
    x_eq, u_eq = inst.trim
    np.testing.assert_allclose(X, Xl + x_eq, atol=1e-7)
    np.testing.assert_allclose(U, Ul + u_eq, atol=1e-7)
    # with the rotor rows (active at this start): a QP solver on the LQ problem's QP form
    ctl = make_controller("nmpc", inst, backend=backend, model="linear", state_bounds=False, settings="high")
    out = ctl(0, x0)
    X, U, _ = ctl.problem.unpack(out.result.x)
    qp = _lq(inst, x0, constrained=True).compile("sparse")
    sol = qpsolvers.solve_problem(qp.problem(), "clarabel", tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                                  tol_feas=1e-12)
    assert sol.found
    Xq, Uq = qp.unpack(sol.x)
    G, lo, hi = inst.actuators.input_constraints()
    assert np.max(U @ G.T - hi) > -1e-6  # a rotor limit is active
    np.testing.assert_allclose(U, Uq + u_eq, atol=1e-6)
    np.testing.assert_allclose(X, Xq + x_eq, atol=1e-6)


WARM_CASES = [("casadi/ipopt", {}),
              # sqpmethod with full steps or with second-order corrections; with the plain
              # line search (the default) the warm multipliers raise the L1 merit's penalty
              # and the Maratos effect costs iterations (measured 5 warm vs 4 cold), so
              # there only the solution is compared (test_line_search_...)
              ("casadi/sqpmethod+piqp", {"solver_options": {"max_iter_ls": 0}}),
              ("casadi/sqpmethod+piqp", {"solver_options": {"second_order_corrections": True}})]


@pytest.mark.parametrize("backend,opts", WARM_CASES)
def test_warm_start_reduces_iterations(inst, backend, opts):
    """The second solve of a shifted problem needs fewer iterations from the shifted
    solution (primal and multipliers) than from the cold reference guess."""
    warm = make_controller("nmpc", inst, backend=backend, **opts)
    cold = make_controller("nmpc", inst, backend=backend, warm_start="cold", **opts)
    out0 = warm(0, inst.x0)
    x1 = np.asarray(warm.problem.F(inst.x0, out0.u)).ravel()  # exactly the predicted state
    w, c = warm(1, x1), cold(1, x1)
    assert w.info["warm"] and not c.info["warm"]
    assert w.result.status is Status.OPTIMAL and c.result.status is Status.OPTIMAL
    assert w.result.iterations < c.result.iterations, (backend, w.result.iterations, c.result.iterations)
    np.testing.assert_allclose(w.u, c.u, atol=1e-4)


def test_line_search_sqp_reaches_the_ipopt_solution_warm_and_cold(inst):
    """The default sqpmethod (Gauss-Newton, line search) on the second, shifted problem:
    warm- and cold-started it ends at IPOPT's solution (exact Hessian, cold)."""
    sq = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp")
    out0 = sq(0, inst.x0)
    x1 = np.asarray(sq.problem.F(inst.x0, out0.u)).ravel()
    w = sq(1, x1)
    c = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp", warm_start="cold")(1, x1)
    ip = make_controller("nmpc", inst, backend="casadi/ipopt", warm_start="cold", settings="high")(1, x1)
    for out in (w, c, ip):
        assert out.result.status is Status.OPTIMAL, out.result.message
    assert w.info["warm"] and not c.info["warm"]
    np.testing.assert_allclose(w.u, ip.u, atol=1e-4)
    np.testing.assert_allclose(c.u, ip.u, atol=1e-4)


def test_defaults_per_backend(inst):
    """IPOPT is the default backend with the exact Hessian; SQP and RTI use Gauss-Newton
    (RTI: full steps by definition); bad options are refused with a ValueError."""
    d = make_controller("nmpc", inst)
    assert d.backend == "casadi/ipopt" and d.hessian == "exact"
    sq = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp")
    assert sq.hessian == "gauss-newton"
    rti = make_controller("nmpc_rti", inst, backend="casadi/sqpmethod+piqp")
    assert rti.hessian == "gauss-newton"
    with pytest.raises(ValueError, match="Gauss-Newton"):
        make_controller("nmpc_rti", inst, backend="casadi/piqp", hessian="exact")
    with pytest.raises(ValueError, match="hessian must be"):
        make_controller("nmpc", inst, hessian="bfgs")


def test_soft_bounds_record_slack_and_hard_infeasibility_falls_back():
    """Started 5 cm beyond the wall: the soft problem is solved with a positive slack
    (recorded), the hard one is infeasible: recorded, and the reference input applied."""
    inst = scenario(state_bounds={"yP": (-1.0, 0.15)}).build()  # y0 = 0.2 violates y <= 0.15
    soft = make_controller("nmpc", inst, backend="casadi/ipopt")
    out = soft(0, inst.x0)
    assert out.result.status is Status.OPTIMAL and out.info["fallback"] is None
    assert out.info["max_slack"] > 1e-3 and out.result.extra["max_slack"] == out.info["max_slack"]
    hard = make_controller("nmpc", inst, backend="casadi/ipopt", soft=False, max_iter=60)
    out = hard(0, inst.x0)
    assert out.result.status in (Status.INFEASIBLE, Status.MAX_ITER, Status.ERROR)
    assert out.result.extra["accepted"] is False and out.info["fallback"] == "reference"
    np.testing.assert_allclose(out.u, inst.ref_window(0, 1)[1][0])


def test_failed_solves_are_recorded_with_fallbacks(inst):
    """A solver that stops early or raises never ends the loop: the status is recorded and
    the last accepted plan, shifted, is applied."""
    ctl = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp")
    good = ctl(0, inst.x0)
    _, plan, _ = ctl.problem.unpack(good.result.x)

    def boom(**kwargs):
        raise RuntimeError("solver crashed")

    ctl.solver = boom
    out = ctl(1, inst.x0)
    assert out.result.status is Status.ERROR and "solver crashed" in out.result.message
    assert out.info["fallback"] == "shifted_plan"
    np.testing.assert_array_equal(out.u, plan[1])
    out = ctl(3, inst.x0)
    np.testing.assert_array_equal(out.u, plan[3])
    # an iteration limit: not converged and not feasible enough to apply
    lim = make_controller("nmpc", inst, backend="casadi/ipopt", max_iter=1, accept_tol=0.0)
    out = lim(0, inst.x0)
    assert out.result.status is Status.MAX_ITER and out.info["fallback"] == "reference"


def test_rti_converges_to_the_nmpc_solution(inst):
    """Repeated RTI steps on the same state and reference are Gauss-Newton SQP iterations:
    they reach the converged NMPC plan. Both RTI flavours (our QP step, sqpmethod with
    max_iter=1) take identical full steps (sqpmethod none once its tolerance is met)."""
    ref = make_controller("nmpc", inst, backend="casadi/sqpmethod+piqp", settings="high")(0, inst.x0)
    ours = make_controller("nmpc_rti", inst, backend="casadi/piqp")
    sqp = make_controller("nmpc_rti", inst, backend="casadi/sqpmethod+piqp")
    for i in range(10):
        a, b = ours(0, inst.x0), sqp(0, inst.x0)
        assert a.result.status is Status.OPTIMAL and a.result.iterations == 1
        assert b.result.status is Status.OPTIMAL and b.result.iterations <= 1  # 0: converged
        np.testing.assert_allclose(a.result.x, b.result.x, atol=1e-6)
        if i == 0:  # (the first input sits on the rotor limit from the start: compare plans)
            first_gap = abs(a.result.x - ref.result.x).max()
    assert abs(a.result.x - ref.result.x).max() < 1e-6 < 1e-4 < first_gap
    np.testing.assert_allclose(a.u, ref.u, atol=1e-6)


def test_closed_loop_smoke(inst):
    from bench.metrics import run_metrics
    from bench.sim import simulate

    ctl = make_controller("nmpc_rti", inst, backend="casadi/piqp")
    tr = simulate(inst, ctl, n_steps=10)
    m = run_metrics(inst, tr)
    assert tr.status == "completed" and m["n_failures"] == 0
    assert np.all(np.isfinite(tr.solves["solve_time"]))


def test_compile_function_caches_and_matches(tmp_path):
    """The compiled-C path (used with compiled=True for the per-stage Jacobian) returns the
    same values as CasADi's VM and builds each library once."""
    from problems.nmpc_problem import compile_function

    x = ca.SX.sym("x", 3)
    f = ca.Function("tiny_jac", [x], [ca.sin(x) * x[0], ca.jacobian(ca.sin(x) * x[0], x)])
    g = compile_function(f, flags=("-O0",), cache_dir=tmp_path)
    v = np.array([0.3, -1.2, 2.0])
    for a, b in zip(f(v), g(v)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-15)
    libs = list((tmp_path / "casadi").glob("*.so"))
    compile_function(f, flags=("-O0",), cache_dir=tmp_path)
    assert len(libs) == 1 and list((tmp_path / "casadi").glob("*.so")) == libs
