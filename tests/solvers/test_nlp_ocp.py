"""The NLP layer on a generic problem (solvers/nlp: model, ocp, casadi_nlp, and the registry's
NLP family): nothing here knows of quadrotors. A two-link arm (a mechanical system with a
configuration-dependent, non-diagonal mass matrix) steered to a target under input limits
and a soft state bound: the fast model equals CasADi's AD of the straightforward one, and
IPOPT, fatrop, sqpmethod (hpipm, piqp) and repeated RTI steps reach one KKT point."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import solvers
from solvers.nlp.casadi_nlp import NLPSession, NLPWarmStart
from solvers.nlp.model import ldl_solve, rk4, second_order
from solvers.nlp.ocp import MultipleShootingOCP, StageModel
from solvers.types import Status

DT, N = 0.05, 10


def arm():
    """x = [q1, q1dot, q2, q2dot] (interleaved like the suite's states), u = joint torques."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    q1, q2, qd = x[0], x[2], ca.vertcat(x[1], x[3])
    M = ca.vertcat(ca.horzcat(3 + 2 * ca.cos(q2), 1 + ca.cos(q2)), ca.horzcat(1 + ca.cos(q2), 1))
    c = ca.vertcat(-ca.sin(q2) * (2 * qd[0] * qd[1] + qd[1] ** 2), ca.sin(q2) * qd[0] ** 2)
    grav = 1.0 * ca.vertcat(2 * ca.cos(q1) + ca.cos(q1 + q2), ca.cos(q1 + q2))
    r = u - c - grav - 0.1 * qd
    return x, u, M, r


def models():
    x, u, M, r = arm()
    fast = StageModel(*rk4(second_order(x, u, M, r, [0, 2], [1, 3]), DT))
    xdot = ca.SX.zeros(4)
    xdot[0::2], xdot[1::2] = x[1::2], ca.solve(M, r)
    f = ca.Function("f", [x, u], [xdot])
    k1 = f(x, u); k2 = f(x + DT / 2 * k1, u); k3 = f(x + DT / 2 * k2, u); k4 = f(x + DT * k3, u)
    plain = ca.Function("F", [x, u], [x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    return fast, StageModel(plain)


def ocp(model, compiled="none", soft=True):
    x_lo, x_hi = np.full(4, -np.inf), np.full(4, np.inf)
    x_hi[0] = 0.1  # the target q1 = 0.5 lies beyond it: the soft bound is active
    return MultipleShootingOCP(model, N, np.diag([10, 1, 10, 1]), 0.01 * np.eye(2), np.diag([50, 5, 50, 5]),
                               u_con=(np.eye(2), np.array([-30.0, -15.0]), np.array([30.0, 15.0])),
                               x_bounds=(x_lo, x_hi), soft=soft, rho=100.0, compiled=compiled)


def instance(o):
    x_ref = np.array([0.5, 0.0, 0.3, 0.0])
    g = 1.0 * np.array([2 * np.cos(0.5) + np.cos(0.8), np.cos(0.8)])  # gravity torques at the target
    return o.problem(np.zeros(4), np.tile(x_ref, (N + 1, 1)), np.tile(g, (N, 1)))


def test_ldl_solve_matches_numpy_and_skips_structural_zeros():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 5))
    M = A @ A.T + 5 * np.eye(5)
    M[0, 3:] = M[3:, 0] = 0.0  # structural zeros stay zeros
    Ms = ca.SX(ca.DM(M))
    for i, j in ((0, 3), (0, 4), (3, 0), (4, 0)):
        Ms[i, j] = 0
    B = rng.standard_normal((5, 3))
    X = ca.evalf(ldl_solve(Ms, ca.SX(ca.DM(B))))
    np.testing.assert_allclose(np.asarray(X), np.linalg.solve(M, B), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="square"):
        ldl_solve(ca.SX.zeros(2, 3), ca.SX.zeros(2, 1))


def test_fast_model_equals_ad_of_the_plain_model():
    """The variational RK4 with the implicit mass-matrix derivative is the plain RK4 of
    solve(M, r) differentiated by CasADi, to rounding; its compiled code is the VM's."""
    fast, plain = models()
    rng = np.random.default_rng(3)
    for _ in range(3):
        x, u = rng.standard_normal(4), 5 * rng.standard_normal(2)
        for a, b in zip(fast.F_jac(x, u), plain.F_jac(x, u)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
        lam = rng.standard_normal(4)
        np.testing.assert_allclose(np.asarray(fast.hessian()(x, u, lam)), np.asarray(plain.hessian()(x, u, lam)),
                                   rtol=1e-10, atol=1e-11)
    vm = ocp(fast, "none")
    cc = ocp(fast, "all")
    x, u, lam = rng.standard_normal(4), rng.standard_normal(2), rng.standard_normal(4)
    vj, cj = vm._library("jac"), cc._library("jac")
    assert cc.codegen[0].path and not vm.codegen  # compiled (or loaded from the cache); the VM
    outs = [(vj["F"](x, u), cj["F"](x, u)), *zip(vj["F_jac"](x, u), cj["F_jac"](x, u))]
    for a, b in outs:
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(cc._library("hess")["F_hess"](x, u, lam)),
                               np.asarray(vm._library("hess")["F_hess"](x, u, lam)), rtol=1e-12, atol=1e-12)
    assert cc._library("hess")["F"].is_a("External") and vm._library("jac")["F"].is_a("MXFunction")


def test_registry_lists_the_nlp_family_and_opens_nlp_sessions():
    nlp = {"casadi/ipopt", "casadi/fatrop", "casadi/sqpmethod+hpipm", "casadi/sqpmethod+piqp"}
    assert nlp <= set(solvers.available_backends("nlp")) and nlp <= set(solvers.available_backends("all"))
    assert not nlp & set(solvers.available_backends())  # QP callers see QP backends only
    acados = {"acados/sqp_rti", "acados/sqp_rti+qpoases", "acados/sqp", "acados/sqp+qpoases"}  # once set up
    # rti/<qp or lq backend>: the RTI step through the QP/LQ families (solvers.nlp.lq_step)
    rti = {"rti/" + b for b in solvers.available_backends() if b.split("/")[0].split("+")[0] in
           ("riccati", "hpipm", "acados", "piqp", "clarabel", "osqp", "proxqp") and b != "riccati"}
    assert "rti/riccati+piqp" in rti
    # sqp/<the same backends>: that step iterated to convergence (solvers.nlp.lq_sqp)
    sqp = {"sqp/" + b[len("rti/"):] for b in rti}
    assert "osqp" in solvers.available_backends("all") and set(solvers.available_backends("nlp")) - nlp - {
        "casadi/sqpmethod+osqp", "casadi/sqpmethod+qpoases", "casadi/sqpmethod+ipopt"} - acados == rti | sqp
    assert solvers.registry.is_nlp("casadi/ipopt") and not solvers.registry.is_nlp("osqp")
    with solvers.open_session("casadi/sqpmethod+piqp", "mid", options={"max_iter": 20}) as s:
        assert isinstance(s, NLPSession) and s.backend.iteration_limit == 20
    with pytest.raises(ValueError, match="isolate"):
        solvers.open_session("casadi/ipopt", isolate=True)
    with pytest.raises(ValueError, match="takes no options"):
        solvers.open_session("osqp", options={"hessian": "exact"})
    with pytest.raises(ValueError, match="unknown backend"):
        solvers.open_session("casadi/sqpmethod+nope")
    with pytest.raises(ValueError, match="Hessian"):
        solvers.open_session("casadi/fatrop", options={"hessian": "gauss-newton"})


def test_piqp_tests_its_gap_at_the_nlps_tolerance():
    """CasADi's PIQP in sqpmethod gets the QP tolerance for its residuals and the NLP's for
    its duality gap (``qp_options``: at the QP's, the gap of t5.2's approach QPs stalls at a
    round-off floor near 3e-7 and PIQP ran to its iteration limit), never tighter than the
    residuals'; without ``gap_tol`` (the RTI step's QP) the gap is at the QP tolerance."""
    from solvers.nlp.conic_options import qp_options

    o = qp_options("piqp", 1e-8, gap_tol=1e-6)["piqp"]
    assert (o["eps_abs"], o["eps_rel"], o["eps_duality_gap_abs"]) == (1e-8, 0.0, 1e-6)
    assert qp_options("piqp", 1e-8, gap_tol=1e-10)["piqp"]["eps_duality_gap_abs"] == 1e-8
    assert qp_options("piqp", 1e-8)["piqp"]["eps_duality_gap_abs"] == 1e-8


@pytest.fixture(scope="module")
def reference():
    fast, _ = models()
    o = ocp(fast)
    return o, solvers.solve(instance(o), "casadi/ipopt", "high")


BACKENDS = ["casadi/fatrop", "casadi/sqpmethod+hpipm", "casadi/sqpmethod+piqp", "casadi/sqpmethod+ipopt",
            "sqp/riccati+piqp", "sqp/clarabel", "sqp/hpipm"]


def reaches_reference(o, ref, backend) -> None:
    """``backend`` at "mid" certifies its answer, and reaches IPOPT's ("high") cost and inputs."""
    res = solvers.solve(instance(o), backend, "mid", reference=ref)
    assert res.status is Status.OPTIMAL and res.success("default"), res.message
    assert res.cost_error < 1e-6
    np.testing.assert_allclose(o.unpack(res.x)[1], o.unpack(ref.x)[1], atol=1e-3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_backends_reach_ipopts_kkt_point(reference, backend):
    o, ref = reference
    assert ref.success("high") and o.unpack(ref.x)[0][:, 0].max() > 0.1 - 1e-6  # the state bound is active
    reaches_reference(o, ref, backend)


@pytest.mark.parametrize("backend", ["casadi/sqpmethod+hpipm", "casadi/sqpmethod+ipopt"])
def test_rti_steps_converge_and_are_verified_by_their_qp(reference, backend):
    o, ref = reference
    problem = instance(o)
    with solvers.open_session(backend, "default") as s:
        s.setup(o, steps=True)
        res = s.initial_plan(problem)
        assert res.success() and res.iterations == 1
        for _ in range(8):
            res = s.rti_step(problem, NLPWarmStart(res.x, res.y, res.z_box))
            assert res.status is Status.OPTIMAL and res.success(), res.message
        with pytest.raises(ValueError, match="linearisation point"):
            s.rti_step(problem, None)
    assert o.primal_residual(res.x, problem.p) < 1e-8
    np.testing.assert_allclose(o.unpack(res.x)[1], o.unpack(ref.x)[1], atol=1e-5)
    with solvers.open_session("casadi/ipopt") as s, pytest.raises(ValueError, match="sqpmethod"):
        s.rti_step(problem, NLPWarmStart(ref.x))


def test_shift_moves_every_stage_and_its_multipliers():
    fast, _ = models()
    o = ocp(fast)
    rng = np.random.default_rng(2)
    X, U, S = rng.standard_normal((N + 1, 4)), rng.standard_normal((N, 2)), rng.random((N, o.ns))
    w = o.pack(X, U, S)
    for a, b in zip(o.unpack(w), (X, U, S)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(w[o.idx_copy], X[-1])  # the copy stage holds x_N
    lam_g, lam_x = rng.standard_normal(o.n_g), rng.standard_normal(o.n_w)
    w2, lg2, lx2 = o.shift(w, lam_g, lam_x)
    X2, U2, S2 = o.unpack(w2)
    np.testing.assert_array_equal(X2[:N], X[1:]), np.testing.assert_array_equal(U2[:N - 1], U[1:])
    np.testing.assert_allclose(X2[N], np.asarray(o.F(X[N], U[N - 1])).ravel())
    np.testing.assert_array_equal(S2[:N - 1], S[1:])
    st = o.stages
    np.testing.assert_array_equal(lg2[st[0].gap], lam_g[st[1].gap])
    np.testing.assert_array_equal(lg2[st[1].xb], lam_g[st[2].xb])
    np.testing.assert_array_equal(lg2[st[0].x0], lam_g[st[0].gap])
    assert np.all(lx2[o.idx_copy] == 0)


def test_bad_input_is_refused_with_the_fix():
    fast, _ = models()
    with pytest.raises(ValueError, match="positive integer"):
        MultipleShootingOCP(fast, 0, np.eye(4), np.eye(2), np.eye(4))
    with pytest.raises(ValueError, match=r"Q must be \(4, 4\)"):
        MultipleShootingOCP(fast, 3, np.eye(3), np.eye(2), np.eye(4))
    with pytest.raises(ValueError, match="compiled must be"):
        MultipleShootingOCP(fast, 3, np.eye(4), np.eye(2), np.eye(4), compiled="fast")
    o = ocp(fast)
    with pytest.raises(ValueError, match="params"):
        o.params(np.zeros(4), np.zeros((N, 4)), np.zeros((N, 2)))
