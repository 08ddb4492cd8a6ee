"""Nonlinear path constraints h(x_k, u_k) of the generic multiple-shooting OCP (solvers/nlp/ocp.py
``PathConstraint``), on the two-link arm of test_nlp_ocp: a power-like row u1 * q2dot +
u2^2 / 10 <= 2 that binds on the way to the target. Its Jacobian and Hessian rows are checked
by finite differences of the OCP's own g, and the backends against each other."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import solvers
from solvers.nlp.casadi_nlp import NLPWarmStart
from solvers.nlp.ocp import MultipleShootingOCP, PathConstraint
from solvers.types import Status

from test_nlp_ocp import BACKENDS, N, instance, models, reaches_reference

H_MAX = 2.0


def path() -> PathConstraint:
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 2)
    return PathConstraint(ca.Function("power", [x, u], [u[0] * x[3] + u[1] ** 2 / 10]), -np.inf, H_MAX)


def ocp(compiled="none", with_path=True):
    fast, _ = models()
    x_lo, x_hi = np.full(4, -np.inf), np.full(4, np.inf)
    x_hi[0] = 0.1
    return MultipleShootingOCP(fast, N, np.diag([10, 1, 10, 1]), 0.01 * np.eye(2), np.diag([50, 5, 50, 5]),
                               u_con=(np.eye(2), np.array([-30.0, -15.0]), np.array([30.0, 15.0])),
                               x_bounds=(x_lo, x_hi), soft=True, rho=100.0, compiled=compiled,
                               path=path() if with_path else None)


def _h_values(o, w):
    X, U, _ = o.unpack(w)
    h = path().h
    return np.array([float(h(X[k], U[k])) for k in range(N)])


@pytest.mark.parametrize("compiled", ["none", "first-order"])
def test_path_rows_and_their_jacobian_match_finite_differences(compiled):
    o = ocp(compiled)
    rng = np.random.default_rng(0)
    w, p = rng.standard_normal(o.n_w), instance(o).p
    g, J = (np.asarray(a) for a in o.jac_g_fn(w, p))
    rows = np.concatenate([st.h for st in o.stages[:N]])
    assert len(rows) == N and o.hpipm_structure()["ng"][0] == 4 + 2 + 1  # x0, G u_0, h_0
    np.testing.assert_allclose(g.ravel()[rows], _h_values(o, w), rtol=1e-12, atol=1e-12)
    eps = 1e-6
    for j in rng.choice(o.n_w, 12, replace=False):
        e = np.zeros(o.n_w)
        e[j] = eps
        fd = (np.asarray(o.jac_g_fn(w + e, p)[0]) - np.asarray(o.jac_g_fn(w - e, p)[0])).ravel() / (2 * eps)
        np.testing.assert_allclose(J[rows, j], fd[rows], rtol=1e-6, atol=1e-7)


def test_exact_hessian_carries_the_path_curvature():
    """hess_lag(exact) = d/dw (grad f + J'lam) with the path rows' multipliers: checked by
    central differences of the OCP's gradient and Jacobian."""
    o = ocp()
    rng = np.random.default_rng(1)
    w, p, lam = rng.standard_normal(o.n_w), instance(o).p, np.zeros(o.n_g)
    for st in o.stages[:N]:
        lam[st.h] = rng.standard_normal(len(st.h))
    H = np.asarray(ca.densify(o.hess_lag("exact")(w, p, 0.0, lam)))

    def grad(v):
        return np.asarray(o.jac_g_fn(v, p)[1]).T @ lam

    eps = 1e-6
    for j in rng.choice(o.n_w, 12, replace=False):
        e = np.zeros(o.n_w)
        e[j] = eps
        np.testing.assert_allclose(H[:, j], (grad(w + e) - grad(w - e)) / (2 * eps), rtol=1e-5, atol=1e-6)
    assert np.abs(H).max() > 0  # the path curvature is there (lam on the gap rows is zero)


@pytest.mark.parametrize("compiled", ["none", "first-order"])
def test_lagrangian_values_equal_ad_of_the_nlp(compiled):
    """lagrangian_values (what kkt_residuals, the verdict on every NLP answer, measures)
    assembles J'lam stage by stage from the stage Jacobians; here it is CasADi's AD of
    f + lam_g'g + lam_x'w on the NLP's own expressions, with the path and soft rows, at a
    random point and multipliers. Given stage evaluations are what it uses."""
    o = ocp(compiled)
    rng = np.random.default_rng(2)
    w, p = rng.standard_normal(o.n_w), instance(o).p
    lam_g, lam_x = rng.standard_normal(o.n_g), rng.standard_normal(o.n_w)
    nlp = o.nlp
    lg, lx = ca.MX.sym("lg", o.n_g), ca.MX.sym("lx", o.n_w)
    lag = nlp["f"] + ca.dot(lg, nlp["g"]) + ca.dot(lx, nlp["x"])
    ref = ca.Function("ref", [nlp["x"], nlp["p"], lg, lx], [nlp["g"], ca.gradient(lag, nlp["x"]), nlp["f"]])
    g_ref, grad_ref, f_ref = (np.asarray(a).ravel() for a in ref(w, p, lam_g, lam_x))
    g, grad, f = o.lagrangian_values(w, p, lam_g, lam_x)
    scale = np.abs(grad_ref).max()
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-12 * np.abs(g_ref).max())
    np.testing.assert_allclose(grad, grad_ref, rtol=1e-12, atol=1e-12 * scale)
    assert f == pytest.approx(float(f_ref[0]), rel=1e-12)
    assert o.kkt_residuals(w, p, lam_g, lam_x)[1] == pytest.approx(np.abs(grad_ref).max(), rel=1e-12)

    X, U, _ = o.unpack(w)
    lib = o._library("jac")
    evals = [np.asarray(a) for a in (*lib["F_jac"].map(N)(X[:-1].T, U.T), *lib["h_jac"].map(N)(X[:-1].T, U.T))]
    np.testing.assert_allclose(o.lagrangian_values(w, p, lam_g, lam_x, evals)[1], grad, rtol=1e-12,
                               atol=1e-12 * scale)
    evals[1] = evals[1] * 1.01  # someone else's Jacobian: the answer follows it
    assert np.abs(o.lagrangian_values(w, p, lam_g, lam_x, evals)[1] - grad).max() > 1e-6 * scale


@pytest.fixture(scope="module")
def reference():
    o = ocp()
    res = solvers.solve(instance(o), "casadi/ipopt", "high")
    return o, res


def test_the_path_row_binds_and_changes_the_solution(reference):
    o, ref = reference
    assert ref.success("high"), ref.message
    h = _h_values(o, ref.x)
    assert h.max() <= H_MAX + 1e-7 and h.max() > H_MAX - 1e-6  # active
    lam_h = np.concatenate([ref.y[st.h] for st in o.stages[:N]])
    assert lam_h.max() > 1e-3  # a positive multiplier on the upper side
    free = ocp(with_path=False)
    res = solvers.solve(instance(free), "casadi/ipopt", "high")
    assert _h_values(free, res.x).max() > H_MAX + 0.5  # without the row the plan exceeds it


@pytest.mark.parametrize("backend", BACKENDS)
def test_backends_reach_ipopts_kkt_point_with_path_rows(reference, backend):
    reaches_reference(*reference, backend)


def test_rti_steps_converge_with_path_rows(reference):
    o, ref = reference
    problem = instance(o)
    with solvers.open_session("casadi/sqpmethod+piqp", "default") as s:
        s.setup(o, steps=True)
        res = s.initial_plan(problem)
        for _ in range(12):
            res = s.rti_step(problem, NLPWarmStart(res.x, res.y, res.z_box))
            assert res.success(), res.message
    np.testing.assert_allclose(o.unpack(res.x)[1], o.unpack(ref.x)[1], atol=1e-4)


def test_shift_moves_the_path_multipliers():
    o = ocp()
    rng = np.random.default_rng(2)
    w, lam_g = rng.standard_normal(o.n_w), rng.standard_normal(o.n_g)
    _, lg2 = o.shift(w, lam_g)
    st = o.stages
    for k in range(N - 1):
        np.testing.assert_array_equal(lg2[st[k].h], lam_g[st[k + 1].h])


def test_bad_path_constraints_are_refused():
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    wrong = ca.Function("h", [x, u], [u[0]])
    with pytest.raises(ValueError, match="path: h takes"):
        MultipleShootingOCP(models()[0], N, np.eye(4), np.eye(2), np.eye(4), path=(wrong, 0.0, 1.0))
    x4 = ca.SX.sym("x", 4)
    with pytest.raises(ValueError, match="lo > hi"):
        PathConstraint(ca.Function("h", [x4, u], [u[0]]), 1.0, 0.0)


def test_acados_meets_ipopt_on_the_path_constrained_problem(reference):
    from solvers.acados.backends import unavailable

    if unavailable():
        pytest.skip(unavailable())
    o, ref = reference
    res = solvers.solve(instance(o), "acados/sqp", "high", reference=ref)
    assert res.status is Status.OPTIMAL and res.success("default"), res.message
    np.testing.assert_allclose(o.unpack(res.x)[1], o.unpack(ref.x)[1], atol=1e-4)
    lam_h = lambda r: np.concatenate([r.y[st.h] for st in o.stages[:N]])  # noqa: E731
    np.testing.assert_allclose(lam_h(res), lam_h(ref), atol=1e-3 * max(1.0, np.abs(lam_h(ref)).max()))
