"""Tests of solvers.lq: every check compares against an independent formulation or solver.

References used here (none of them shares code with solvers.lq's assembly):
- ``kkt_reference``: a dense KKT system written in this file, variables ordered
  [x_0..x_N, u_0..u_{N-1}] with x_0 = x0 as an explicit constraint, solved by numpy;
- ``cvxpy_reference``: the LQ problem written as a cvxpy model, solved by Clarabel;
- Clarabel (interior point, via qpsolvers) on our sparse and condensed QPs;
- scipy's DARE and python-control's dlqr for the infinite-horizon gain.
"""
from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import qpsolvers
import scipy.linalg as sla
import scipy.sparse as sp

from solvers.lq import (
    LQData,
    ParametricQP,
    blocks_for_control_horizon,
    dlqr,
    solve_riccati,
    tracking_lq,
)
from solvers.lq.validation import check_twin_values

CLARABEL_TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10,
                      tol_ktratio=1e-8, max_iter=200)


# ------------------------------------------------------------------------ fixtures
def random_lq(rng, nx=6, nu=2, N=10, **kw) -> LQData:
    """A random time-varying affine LQ problem with all linear terms present."""
    A = np.eye(nx) + 0.3 * rng.standard_normal((N, nx, nx)) / np.sqrt(nx)  # spectral radius ~1.3
    B = rng.standard_normal((N, nx, nu)) / np.sqrt(nx)
    M = rng.standard_normal((N + 1, nx, nx))
    Q = M @ np.swapaxes(M, 1, 2) / nx + 0.1 * np.eye(nx)
    M = rng.standard_normal((N, nu, nu))
    R = M @ np.swapaxes(M, 1, 2) / nu + 0.2 * np.eye(nu)
    args = dict(A=A, B=B, Q=Q, R=R, x0=rng.standard_normal(nx),
                c=0.1 * rng.standard_normal((N, nx)), q=rng.standard_normal((N + 1, nx)),
                r=rng.standard_normal((N, nu)))
    args.update(kw)
    return LQData(**args)


def solve_clarabel(problem: qpsolvers.Problem) -> qpsolvers.Solution:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # dense -> sparse conversion notices
        sol = qpsolvers.solve_problem(problem, "clarabel", **CLARABEL_TIGHT)
    return sol


def kkt_reference(lq: LQData):
    """Dense KKT solve, own ordering w = [x_0..x_N, u_0..u_{N-1}].

    Constraint rows: x_0 = x0 and A_k x_k + B_k u_k + c_k - x_{k+1} = 0, Lagrangian
    J + nu'(E w - e), so the multipliers of the dynamics rows are lambda_{k+1} directly.
    """
    N, nx, nu = lq.N, lq.nx, lq.nu
    nX = (N + 1) * nx
    n = nX + N * nu
    H = np.zeros((n, n))
    g = np.zeros(n)
    xs = lambda k: slice(k * nx, (k + 1) * nx)  # noqa: E731
    us = lambda k: slice(nX + k * nu, nX + (k + 1) * nu)  # noqa: E731
    for k in range(N + 1):
        H[xs(k), xs(k)] = lq.Q[k]
        g[xs(k)] = lq.q[k]
    for k in range(N):
        H[us(k), us(k)] = lq.R[k]
        g[us(k)] = lq.r[k]
    m = (N + 1) * nx
    E = np.zeros((m, n))
    e = np.zeros(m)
    E[:nx, xs(0)] = np.eye(nx)
    e[:nx] = lq.x0
    for k in range(N):
        rows = slice((k + 1) * nx, (k + 2) * nx)
        E[rows, xs(k)] = lq.A[k]
        E[rows, us(k)] = lq.B[k]
        E[rows, xs(k + 1)] = -np.eye(nx)
        e[rows] = -lq.c[k]
    K = np.block([[H, E.T], [E, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([-g, e]))
    w, mult = sol[:n], sol[n:]
    X = w[:nX].reshape(N + 1, nx)
    U = w[nX:].reshape(N, nu)
    lam = mult[nx:].reshape(N, nx)
    return X, U, lam


def cvxpy_reference(lq: LQData):
    """The constrained (hard) LQ problem written directly in cvxpy, solved by Clarabel."""
    cp = pytest.importorskip("cvxpy")
    N, nx, nu = lq.N, lq.nx, lq.nu
    X = cp.Variable((N + 1, nx))
    U = cp.Variable((N, nu))
    cons = [X[0] == lq.x0]
    J = 0
    for k in range(N):
        cons.append(X[k + 1] == lq.A[k] @ X[k] + lq.B[k] @ U[k] + lq.c[k])
        J += 0.5 * cp.quad_form(X[k], lq.Q[k]) + lq.q[k] @ X[k]
        J += 0.5 * cp.quad_form(U[k], lq.R[k]) + lq.r[k] @ U[k]
        if lq.u_lb is not None:
            cons.append(U[k] >= lq.u_lb[k])
        if lq.u_ub is not None:
            cons.append(U[k] <= lq.u_ub[k])
        if lq.x_lb is not None:
            fin = np.isfinite(lq.x_lb[k])
            cons.append(X[k + 1][fin] >= lq.x_lb[k][fin])
        if lq.x_ub is not None:
            fin = np.isfinite(lq.x_ub[k])
            cons.append(X[k + 1][fin] <= lq.x_ub[k][fin])
        if lq.d is not None:
            fin = np.isfinite(lq.d[k])
            cons.append(lq.C[k][fin] @ X[k] + lq.D[k][fin] @ U[k] <= lq.d[k][fin])
    J += 0.5 * cp.quad_form(X[N], lq.Q[N]) + lq.q[N] @ X[N]
    prob = cp.Problem(cp.Minimize(J), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    return X.value, U.value, prob.value


def constrained_lq(rng, N=10, nx=6, nu=2, **kw):
    """A random problem whose input bounds, state bounds and general rows are active."""
    lq0 = random_lq(rng, nx, nu, N)
    X0, U0, _ = solve_riccati(lq0)
    # the bounds hold for the feasible trajectory (Xf, Uf) and cut the unconstrained optimum
    Uf = 0.5 * U0
    Xf = lq0.rollout(Uf)
    ub = 1.01 * np.abs(Uf).max()
    xb = np.full(nx, np.inf)
    xb[0] = 1.01 * np.abs(Xf[1:, 0]).max()
    nc = 2
    C = rng.standard_normal((nc, nx))
    D = rng.standard_normal((nc, nu))
    g = np.einsum("ij,kj->ki", C, Xf[:-1]) + np.einsum("ij,kj->ki", D, Uf)
    d = g.max(axis=0) + 0.01
    d = np.vstack([d] * N)
    d[3, 1] = np.inf  # a missing row
    args = dict(u_lb=-ub, u_ub=ub, x_lb=-xb, x_ub=xb, C=C, D=D, d=d)
    args.update(kw)
    return dataclasses.replace(lq0, **args)


# ------------------------------------------------------------------------ Riccati vs QPs
@pytest.mark.parametrize("nx,nu,N,seed", [(6, 2, 10, 0), (6, 2, 10, 1), (3, 3, 1, 2), (26, 8, 50, 3)])
def test_riccati_equals_sparse_condensed_and_kkt(nx, nu, N, seed):
    rng = np.random.default_rng(seed)
    lq = random_lq(rng, nx, nu, N)
    X, U, lam = solve_riccati(lq)

    # first-order conditions, written out (module docstring's sign convention)
    Ls = max(1.0, np.abs(lam).max())
    np.testing.assert_allclose(lam[-1], lq.Q[N] @ X[N] + lq.q[N], atol=1e-10 * Ls)
    for k in range(N):
        if k:
            np.testing.assert_allclose(lam[k - 1], lq.Q[k] @ X[k] + lq.q[k] + lq.A[k].T @ lam[k],
                                       atol=1e-9 * Ls)
        np.testing.assert_allclose(lq.R[k] @ U[k] + lq.r[k] + lq.B[k].T @ lam[k], 0, atol=1e-9 * Ls)
        np.testing.assert_allclose(X[k + 1], lq.A[k] @ X[k] + lq.B[k] @ U[k] + lq.c[k],
                                   atol=1e-10 * max(1.0, np.abs(X).max()))

    Xk, Uk, lamk = kkt_reference(lq)
    scale = max(1.0, np.abs(Xk).max(), np.abs(Uk).max())
    np.testing.assert_allclose(X, Xk, atol=1e-9 * scale)
    np.testing.assert_allclose(U, Uk, atol=1e-9 * scale)
    np.testing.assert_allclose(lam, lamk, atol=1e-8 * max(1.0, np.abs(lamk).max()))

    qp = lq.compile("sparse")
    sol = solve_clarabel(qp.problem())
    assert sol.found
    Xs, Us = qp.unpack(sol.x)
    np.testing.assert_allclose(Us, Uk, atol=1e-6 * scale)
    np.testing.assert_allclose(Xs, Xk, atol=1e-6 * scale)
    # costates are minus qpsolvers' equality multipliers of the dynamics rows
    np.testing.assert_allclose(qp.costates(sol.y), lamk, atol=1e-6 * max(1.0, np.abs(lamk).max()))
    np.testing.assert_allclose(-np.asarray(sol.y), lamk.ravel(), atol=1e-6 * max(1.0, np.abs(lamk).max()))
    np.testing.assert_allclose(qp.pack_duals(lam), -lam.ravel())

    qc = lq.compile("condensed")
    pc = qc.problem()
    assert pc.G is None and pc.A is None
    v = np.linalg.solve(pc.P, -pc.q)  # unconstrained condensed QP
    Xc, Uc = qc.unpack(v)
    np.testing.assert_allclose(Uc, Uk, atol=1e-8 * scale)
    np.testing.assert_allclose(Xc, Xk, atol=1e-8 * scale)


def test_riccati_parameter_overrides_equal_rebuilt_problem():
    rng = np.random.default_rng(4)
    lq = random_lq(rng)
    new = dict(x0=rng.standard_normal(lq.nx), q=rng.standard_normal((lq.N + 1, lq.nx)),
               r=rng.standard_normal((lq.N, lq.nu)), c=rng.standard_normal((lq.N, lq.nx)))
    X1, U1, l1 = solve_riccati(lq, **new)
    X2, U2, l2 = kkt_reference(dataclasses.replace(lq, **new))
    np.testing.assert_allclose(U1, U2, atol=1e-9)
    np.testing.assert_allclose(X1, X2, atol=1e-9)
    np.testing.assert_allclose(l1, l2, atol=1e-8)
    # the stored problem is untouched (workspace reuse must not leak between calls)
    X3, U3, _ = solve_riccati(lq)
    np.testing.assert_allclose(U3, kkt_reference(lq)[1], atol=1e-9)


def test_riccati_refuses_inequalities_and_blocking():
    rng = np.random.default_rng(5)
    lq = random_lq(rng)
    with pytest.raises(ValueError, match="inequalit|bounds"):
        solve_riccati(dataclasses.replace(lq, u_ub=np.ones(lq.nu)))
    with pytest.raises(ValueError, match="blocking"):
        solve_riccati(dataclasses.replace(lq, blocks=[5, 5]))
    # infinite bounds are no constraint at all
    assert not dataclasses.replace(lq, u_ub=np.full(lq.nu, np.inf)).has_inequalities()
    B = lq.B.copy()
    B[:, :, 1] = 0.0  # R = 0 and an input without effect: R + B'PB singular
    bad = dataclasses.replace(lq, R=np.zeros((lq.nu, lq.nu)), B=B)
    with pytest.raises(ValueError, match="positive definite"):
        solve_riccati(bad)


# ------------------------------------------------------------------------ constrained QPs
@pytest.mark.parametrize("seed", [0, 1])
def test_constrained_sparse_equals_condensed_equals_cvxpy(seed):
    rng = np.random.default_rng(10 + seed)
    lq = constrained_lq(rng)
    assert lq.has_inequalities()
    Xr, Ur, Jr = cvxpy_reference(lq)
    for form in ("sparse", "condensed"):
        qp = lq.compile(form)
        sol = solve_clarabel(qp.problem())
        assert sol.found, form
        X, U = qp.unpack(sol.x)
        np.testing.assert_allclose(U, Ur, atol=2e-6, err_msg=form)
        np.testing.assert_allclose(X, Xr, atol=2e-6, err_msg=form)
        assert abs(lq.cost(X, U) - Jr) < 1e-6 * max(1, abs(Jr))
        assert abs(sol.obj + qp.objective_offset() - Jr) < 1e-6 * max(1, abs(Jr))
        viol = lq.violation(X, U)
        assert max(viol.values()) < 1e-7, viol
    # the constraints really are active somewhere (otherwise the test proves little)
    _, U0, _ = solve_riccati(dataclasses.replace(lq, u_lb=None, u_ub=None, x_lb=None, x_ub=None,
                                                 C=None, D=None, d=None))
    assert np.abs(U0 - Ur).max() > 1e-2


# ------------------------------------------------------------------------ cost
@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_cost_equals_qp_objective_plus_offset(form):
    rng = np.random.default_rng(20)
    lq = constrained_lq(rng, soft_x=True, soft_cd=np.array([True, False]), rho=3.0, rho_quad=0.5)
    qp = lq.compile(form)
    for _ in range(3):
        x0 = rng.standard_normal(lq.nx)
        U = rng.standard_normal((lq.N, lq.nu))
        X = lq.rollout(U, x0)  # consistent trajectory (the condensed form needs it)
        p = qp.problem(x0=x0)
        z = qp.pack(X, U)
        obj = 0.5 * z @ (p.P @ z) + p.q @ z
        # independent evaluation of the cost, by hand
        J = sum(0.5 * X[k] @ lq.Q[k] @ X[k] + lq.q[k] @ X[k] for k in range(lq.N + 1))
        J += sum(0.5 * U[k] @ lq.R[k] @ U[k] + lq.r[k] @ U[k] for k in range(lq.N))
        pen = 0.0
        for k in range(lq.N):
            s = np.maximum(0, np.maximum(X[k + 1] - lq.x_ub[k], lq.x_lb[k] - X[k + 1]))
            s = s[np.isfinite(lq.x_ub[k])]
            pen += np.sum(3.0 * s + 0.25 * s**2)
            g = lq.C[k] @ X[k] + lq.D[k] @ U[k] - lq.d[k]
            s = max(0.0, g[0]) if np.isfinite(lq.d[k][0]) else 0.0
            pen += 3.0 * s + 0.25 * s**2
        assert pen > 0
        assert lq.cost(X, U) == pytest.approx(J + pen, rel=1e-12, abs=1e-9)
        assert lq.cost(X, U, penalty=False) == pytest.approx(J, rel=1e-12, abs=1e-9)
        assert obj + qp.objective_offset(x0=x0) == pytest.approx(J + pen, rel=1e-10, abs=1e-8)


def test_tracking_cost_is_true_tracking_cost():
    rng = np.random.default_rng(21)
    nx, nu, N = 4, 2, 8
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    Q = np.diag(rng.uniform(1, 3, nx))
    R = np.diag(rng.uniform(0.1, 1, nu))
    Qf = 5 * Q
    xr = rng.standard_normal((N + 1, nx))
    ur = rng.standard_normal((N, nu))
    X = rng.standard_normal((N + 1, nx))
    U = rng.standard_normal((N, nu))
    for half, f in ((True, 0.5), (False, 1.0)):
        lq = tracking_lq(A, B, Q, R, Qf, X[0], xr, ur, half=half)
        J = sum(f * (X[k] - xr[k]) @ Q @ (X[k] - xr[k]) + f * (U[k] - ur[k]) @ R @ (U[k] - ur[k])
                for k in range(N)) + f * (X[N] - xr[N]) @ Qf @ (X[N] - xr[N])
        assert lq.cost(X, U) == pytest.approx(J, rel=1e-12)
        np.testing.assert_allclose(lq.q, -(2 * f) * np.vstack([xr[:N] @ Q, xr[N] @ Qf]), rtol=1e-13)
    # the minimiser does not depend on the 1/2 convention
    Ua = solve_riccati(tracking_lq(A, B, Q, R, Qf, X[0], xr, ur))[1]
    Ub = solve_riccati(tracking_lq(A, B, Q, R, Qf, X[0], xr, ur, half=False))[1]
    np.testing.assert_allclose(Ua, Ub, atol=1e-10)
    # objective offset with a new reference gives the true tracking cost too
    lq = tracking_lq(A, B, Q, R, Qf, X[0], xr, ur, u_lb=-5.0, u_ub=5.0)
    xr2 = rng.standard_normal((N + 1, nx))
    for form in ("sparse", "condensed"):
        qp = lq.compile(form)
        Xc = lq.rollout(U, X[0])
        p = qp.problem(x_ref=xr2)
        z = qp.pack(Xc, U)
        J2 = sum(0.5 * (Xc[k] - xr2[k]) @ Q @ (Xc[k] - xr2[k]) + 0.5 * (U[k] - ur[k]) @ R @ (U[k] - ur[k])
                 for k in range(N)) + 0.5 * (Xc[N] - xr2[N]) @ Qf @ (Xc[N] - xr2[N])
        val = 0.5 * z @ (p.P @ z) + p.q @ z + qp.objective_offset(x_ref=xr2)
        assert val == pytest.approx(J2, rel=1e-10)


# ------------------------------------------------------------------------ parametric QP
def _vectors(p):
    return {k: getattr(p, k) for k in ("q", "h", "b", "lb", "ub")}


def _assert_same_problem(p, ref):
    for name in ("P", "G", "A"):
        M, Mr = getattr(p, name), getattr(ref, name)
        assert (M is None) == (Mr is None), name
        if M is not None:
            Md = M.toarray() if sp.issparse(M) else M
            Mrd = Mr.toarray() if sp.issparse(Mr) else Mr
            np.testing.assert_allclose(Md, Mrd, rtol=1e-12, atol=1e-12, err_msg=name)
    for name, v in _vectors(p).items():
        vr = getattr(ref, name)
        assert (v is None) == (vr is None), name
        if v is not None:
            np.testing.assert_allclose(v, vr, rtol=1e-12, atol=1e-10, err_msg=name)


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_problem_reuses_matrices_and_parameterises_vectors(form):
    rng = np.random.default_rng(30)
    lq = constrained_lq(rng, soft_x=True)
    qp = lq.compile(form)
    p1 = qp.problem()
    x0 = rng.standard_normal(lq.nx)
    q = rng.standard_normal((lq.N + 1, lq.nx))
    r = rng.standard_normal((lq.N, lq.nu))
    c = rng.standard_normal((lq.N, lq.nx))
    p2 = qp.problem(x0=x0, q=q, r=r, c=c)
    # unpack uses the last call's x0 (and c)
    ref = dataclasses.replace(lq, x0=x0, q=q, r=r, c=c)
    sol = solve_clarabel(p2)
    X, U = qp.unpack(sol.x)
    np.testing.assert_allclose(X[0], x0)
    assert ref.violation(X, U)["dynamics"] < 1e-8
    p3 = qp.problem(x0=x0)
    X3, U3 = qp.unpack(sol.x, x0=x0, c=c)  # or is told them
    np.testing.assert_allclose(X3, X)
    for p in (p2, p3):
        assert p.P is p1.P and p.G is p1.G and p.A is p1.A
    _assert_same_problem(p1, lq.compile(form).problem())
    _assert_same_problem(p2, dataclasses.replace(lq, x0=x0, q=q, r=r, c=c).compile(form).problem())
    _assert_same_problem(p3, dataclasses.replace(lq, x0=x0).compile(form).problem())


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_problem_with_references(form):
    rng = np.random.default_rng(31)
    nx, nu, N = 5, 2, 12
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    Q, R, Qf = np.eye(nx), 0.1 * np.eye(nu), 3 * np.eye(nx)
    x0 = rng.standard_normal(nx)
    lq = tracking_lq(A, B, Q, R, Qf, x0, np.zeros(nx), None, N=N, u_lb=-1.0, u_ub=1.0)
    qp = lq.compile(form)
    xr = rng.standard_normal((N + 1, nx))
    ur = rng.standard_normal((N, nu))
    x1 = rng.standard_normal(nx)
    p = qp.problem(x0=x1, x_ref=xr, u_ref=ur)
    ref = tracking_lq(A, B, Q, R, Qf, x1, xr, ur, N=N, u_lb=-1.0, u_ub=1.0)
    _assert_same_problem(p, ref.compile(form).problem())
    with pytest.raises(ValueError, match="x_ref"):
        qp.problem(q=np.zeros(nx), x_ref=xr)
    with pytest.raises(ValueError, match="^x_ref"):
        qp.problem(x_ref=np.zeros((N, nx + 1)))


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_update_matrices_in_place(form):
    rng = np.random.default_rng(32)
    lq = constrained_lq(rng, soft_cd=True)
    A_before = lq.A.copy()
    qp = lq.compile(form, dense_blocks=True)
    P, Aeq, G = qp.P, qp.A, qp.G
    other = random_lq(rng, lq.nx, lq.nu, lq.N)
    C2 = rng.standard_normal(lq.C.shape)
    D2 = rng.standard_normal(lq.D.shape)
    qp.update_matrices(A=other.A, B=other.B, Q=other.Q, R=other.R, C=C2, D=D2, c=other.c)
    assert qp.P is P and qp.A is Aeq and qp.G is G
    ref_lq = dataclasses.replace(lq, A=other.A, B=other.B, Q=other.Q, R=other.R, C=C2, D=D2, c=other.c)
    x0 = rng.standard_normal(lq.nx)
    p = qp.problem(x0=x0)
    assert p.P is P
    _assert_same_problem(p, dataclasses.replace(ref_lq, x0=x0).compile(form).problem())
    # the caller's LQData is never modified
    np.testing.assert_array_equal(lq.A, A_before)
    assert qp.lq is not lq


def test_update_matrices_sparsity_pattern():
    rng = np.random.default_rng(33)
    nx, nu, N = 4, 2, 6
    A = np.diag(np.full(nx, 0.9))
    A[0, 1] = 0.1
    B = np.zeros((nx, nu))
    B[2, 0] = B[3, 1] = 1.0
    lq = LQData(A=A, B=B, Q=np.diag([1.0, 2, 3, 4]), R=np.eye(nu), x0=np.ones(nx), N=N)
    qp = lq.compile("sparse")
    nnzA = qp.A.nnz
    A2 = A.copy()
    A2[0, 1] = 0.3  # inside the pattern
    qp.update_matrices(A=A2)
    assert qp.A.nnz == nnzA
    _assert_same_problem(qp.problem(), dataclasses.replace(lq, A=A2).compile("sparse").problem())
    A3 = A.copy()
    A3[2, 3] = 0.5  # outside: the pattern is the data's nonzeros
    with pytest.raises(ValueError, match="^A:.*pattern"):
        qp.update_matrices(A=A3)
    # dense blocks allow anything, even after a backend pruned explicit zeros
    qd = lq.compile("sparse", dense_blocks=True)
    assert qd.A.nnz > nnzA
    Aref = qd.A
    qd.A.eliminate_zeros()
    qd.update_matrices(A=A3)
    assert qd.A is Aref
    _assert_same_problem(qd.problem(), dataclasses.replace(lq, A=A3).compile("sparse").problem())


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_pack_unpack_roundtrip(form):
    rng = np.random.default_rng(34)
    lq = constrained_lq(rng, soft_x=True, soft_cd=True, blocks=[3, 3, 4])
    qp = lq.compile(form)
    v = rng.standard_normal((3, lq.nu))
    U = v[[0, 0, 0, 1, 1, 1, 2, 2, 2, 2]]
    X = lq.rollout(U)
    z = qp.pack(X, U)
    assert z.shape == (qp.n_vars,)
    X2, U2 = qp.unpack(z, x0=lq.x0)
    np.testing.assert_allclose(U2, U)
    np.testing.assert_allclose(X2, X, atol=1e-12)
    np.testing.assert_allclose(qp.pack(X2, U2), z)
    assert np.all(qp.slacks(z) >= 0) and qp.slacks(z).size == qp.n_slack


# ------------------------------------------------------------------------ move blocking
def test_blocks_for_control_horizon():
    assert blocks_for_control_horizon(900, 120) == [1] * 119 + [781]
    assert blocks_for_control_horizon(5, 5) == [1] * 5
    assert blocks_for_control_horizon(5, 1) == [5]
    with pytest.raises(ValueError, match="Nc"):
        blocks_for_control_horizon(5, 6)
    # thesis size: the sparse form has Nc * nu input variables
    rng = np.random.default_rng(40)
    nx, nu = 3, 2
    lq = LQData(A=np.eye(nx), B=rng.standard_normal((nx, nu)), Q=np.eye(nx), R=np.eye(nu),
                x0=np.zeros(nx), N=900, blocks=blocks_for_control_horizon(900, 120), u_ub=1.0)
    qp = lq.compile("sparse")
    assert qp.n_vars == 120 * nu + 900 * nx and qp.n_eq == 900 * nx


def test_move_blocking_sparse_equals_condensed_equals_equality_rows():
    rng = np.random.default_rng(41)
    blocks = [1, 2, 3, 4]
    lq = constrained_lq(rng, blocks=blocks)
    lq_free = dataclasses.replace(lq, blocks=None)
    sols = {}
    for form in ("sparse", "condensed"):
        qp = lq.compile(form)
        assert qp.n_vars - (0 if form == "condensed" else lq.N * lq.nx) == len(blocks) * lq.nu
        sol = solve_clarabel(qp.problem())
        assert sol.found
        sols[form] = qp.unpack(sol.x)
    # independent: the unblocked sparse QP plus equality rows u_k = u_{k+1} inside blocks
    qf = lq_free.compile("sparse")
    p = qf.problem()
    rows = []
    k = 0
    for n in blocks:
        for j in range(k, k + n - 1):
            for i in range(lq.nu):
                row = np.zeros(qf.n_vars)
                row[qf.u_index[j, i]] = 1.0
                row[qf.u_index[j + 1, i]] = -1.0
                rows.append(row)
        k += n
    Aext = sp.vstack([p.A, sp.csc_matrix(np.array(rows))], format="csc")
    bext = np.concatenate([p.b, np.zeros(len(rows))])
    sol = solve_clarabel(qpsolvers.Problem(p.P, p.q, p.G, p.h, Aext, bext, p.lb, p.ub))
    assert sol.found
    Xe, Ue = qf.unpack(sol.x)
    for form, (X, U) in sols.items():
        np.testing.assert_allclose(U, Ue, atol=2e-6, err_msg=form)
        np.testing.assert_allclose(X, Xe, atol=2e-6, err_msg=form)
        assert lq.violation(X, U)["blocks"] == 0.0
    # blocking changed the answer (else the test proves little)
    Uf = qf.unpack(solve_clarabel(p).x)[1]
    assert np.abs(Uf - Ue).max() > 1e-3


# ------------------------------------------------------------------------ soft constraints
def _soft_case(rng):
    nx, nu, N = 4, 2, 8
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    return dict(A=A, B=B, Q=np.eye(nx), R=0.1 * np.eye(nu), N=N, u_lb=-0.2, u_ub=0.2), nx


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_soft_constraints_make_infeasible_problem_feasible(form):
    rng = np.random.default_rng(50)
    args, nx = _soft_case(rng)
    x0 = np.full(nx, 3.0)
    xb = np.full(nx, 1.0)  # x_1 cannot get inside from x0 = 3 with |u| <= 0.2
    hard = LQData(x0=x0, x_lb=-xb, x_ub=xb, **args)
    sol_h = solve_clarabel(hard.compile(form).problem())
    assert not sol_h.found
    soft = dataclasses.replace(hard, soft_x=True, rho=100.0)
    qp = soft.compile(form)
    assert qp.n_slack == soft.N * nx
    sol = solve_clarabel(qp.problem())
    assert sol.found
    X, U = qp.unpack(sol.x)
    s = qp.slacks(sol.x)
    assert s.max() > 0.5 and s.min() >= -1e-8
    # slacks (stage-major, components ascending) equal the violations they absorb
    np.testing.assert_allclose(s, np.maximum(0.0, np.abs(X[1:]) - 1.0).ravel(), atol=1e-6)
    assert soft.violation(X, U)["x"] > 0.5 and soft.violation(X, U)["u"] < 1e-8


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_exact_penalty_recovers_feasible_hard_solution(form):
    rng = np.random.default_rng(51)
    lq = constrained_lq(rng)
    hard_qp = lq.compile(form)
    sol_h = solve_clarabel(hard_qp.problem())
    assert sol_h.found
    Xh, Uh = hard_qp.unpack(sol_h.x)
    # multipliers of the constraints that get softened (states and C/D rows, not inputs)
    if form == "sparse":
        duals = np.concatenate([np.abs(sol_h.z), np.abs(sol_h.z_box[hard_qp.x_index]).ravel()])
    else:
        duals = np.abs(sol_h.z)
    lam_max = duals.max()
    assert lam_max > 1e-3  # some constraint is active
    # rho above the largest multiplier: the soft problem has the hard solution, s = 0
    soft = dataclasses.replace(lq, soft_x=True, soft_cd=True, rho=10 * lam_max + 1.0)
    qs = soft.compile(form)
    sol = solve_clarabel(qs.problem())
    X, U = qs.unpack(sol.x)
    np.testing.assert_allclose(U, Uh, atol=1e-5)
    np.testing.assert_allclose(X, Xh, atol=1e-5)
    assert np.abs(qs.slacks(sol.x)).max() < 1e-6
    # rho below the multipliers: the penalty is not exact, the constraints get violated
    weak = dataclasses.replace(soft, rho=1e-3 * lam_max)
    qw = weak.compile(form)
    sol = solve_clarabel(qw.problem())
    Xw, Uw = qw.unpack(sol.x)
    assert qw.slacks(sol.x).max() > 1e-4
    assert lq.violation(Xw, Uw)["x"] + lq.violation(Xw, Uw)["rows"] > 1e-4


# ------------------------------------------------------------------------ dlqr
def test_dlqr_matches_dare_control_and_riccati():
    rng = np.random.default_rng(60)
    nx, nu = 6, 2
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    Q = np.diag(rng.uniform(0.5, 2, nx))
    R = np.diag(rng.uniform(0.1, 1, nu))
    K, P = dlqr(A, B, Q, R)
    Pd = sla.solve_discrete_are(A, B, Q, R)
    np.testing.assert_allclose(P, Pd, rtol=1e-10, atol=1e-10)
    # DARE residual, written out
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(res).max() < 1e-8 * np.abs(P).max()
    assert np.all(np.abs(np.linalg.eigvals(A - B @ K)) < 1)
    control = pytest.importorskip("control")
    Kc, Pc, _ = control.dlqr(A, B, Q, R)
    np.testing.assert_allclose(K, Kc, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(P, Pc, rtol=1e-8, atol=1e-10)
    # finite horizon with the DARE solution as terminal cost: u_k = -K x_k at every stage
    lq = LQData(A=A, B=B, Q=Q, R=R, QN=P, x0=rng.standard_normal(nx), N=15)
    X, U, lam = solve_riccati(lq)
    np.testing.assert_allclose(U, -X[:-1] @ K.T, atol=1e-9)
    np.testing.assert_allclose(lam, X[1:] @ P, atol=1e-9)  # lambda_k = P x_k
    with pytest.raises(ValueError, match="^B"):
        dlqr(A, B[:-1], Q, R)


# ------------------------------------------------------------------------ bad input
def _base(rng, nx=3, nu=2, N=4):
    return dict(A=np.eye(nx), B=np.ones((nx, nu)), Q=np.eye(nx), R=np.eye(nu), x0=np.zeros(nx), N=N)


@pytest.mark.parametrize("change,name", [
    (dict(B=np.ones((4, 2))), "B"),
    (dict(A=np.ones((3, 2))), "A"),
    (dict(c=np.zeros((5, 3))), "c"),
    (dict(A=np.ones((5, 3, 3)), N=None, c=np.zeros((4, 3))), "c"),
    (dict(x0=np.zeros(4)), "x0"),
    (dict(x0=np.array([0.0, np.nan, 0.0])), "x0"),
    (dict(A=np.array([[1.0, 0, 0], [0, np.nan, 0], [0, 0, 1]])), "A"),
    (dict(B=np.full((3, 2), np.inf)), "B"),
    (dict(Q=np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])), "Q"),
    (dict(QN=np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]])), "QN"),
    (dict(Q=-np.eye(3)), "Q"),
    (dict(R=np.array([[1.0, 2.0], [0.0, 1.0]])), "R"),
    (dict(R=np.eye(3)), "R"),
    (dict(q=np.zeros(4)), "q"),
    (dict(r=np.zeros((4, 3))), "r"),
    (dict(u_lb=np.ones(2), u_ub=np.zeros(2)), "u_lb"),
    (dict(u_ub=np.array([np.nan, 1.0])), "u_ub"),
    (dict(x_lb=np.zeros(2)), "x_lb"),
    (dict(C=np.ones((2, 3))), "d"),
    (dict(C=np.ones((2, 3)), d=np.ones(3)), "C"),
    (dict(C=np.ones((2, 3)), D=np.ones((2, 3)), d=np.ones(2)), "D"),
    (dict(blocks=[2, 1]), "blocks"),
    (dict(blocks=[2, 0, 2]), "blocks"),
    (dict(N=None), "N"),
    (dict(N=0), "N"),
    (dict(soft_x=np.array([1, 0, 1])), "soft_x"),
    (dict(rho=-1.0), "rho"),
    (dict(rho=np.array([1.0, 2.0])), "rho"),
    (dict(Q=None), "Q"),
])
def test_bad_input_names_the_argument(change, name):
    args = _base(np.random.default_rng(0))
    args.update(change)
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        LQData(**args)


def test_declared_twins_are_checked_at_construction_and_update():
    """``cd_twins`` must pair rows both ways, of equal softness, as negations in C and D;
    ``check_twin_values`` (what a backend relying on the pairs calls after
    ``update_matrices``) tells which pair an update broke."""
    rows = np.array([[1.0, 0, 0, 1, 0], [-1.0, 0, 0, -1, 0], [0, 1.0, 0, 0, 1]])  # [C | D]
    args = dict(_base(np.random.default_rng(0)), C=rows[:, :3], D=rows[:, 3:], d=np.ones(3))
    lq = LQData(**args, cd_twins=[1, 0, -1])
    assert lq.cd_twins.tolist() == [1, 0, -1] and LQData(**args).cd_twins is None
    for twins, why in (([1, 0], "shape"), ([1.0, 0.0, -1.0], "integer"), ([1, 0, 3], "-1"),
                       ([1, 2, -1], "paired back"), ([0, -1, -1], "paired back"), ([2, -1, 0], "C rows")):
        with pytest.raises(ValueError, match=f"^cd_twins.*{why}"):
            LQData(**args, cd_twins=twins)
    with pytest.raises(ValueError, match="^cd_twins.*soft_cd"):
        LQData(**args, cd_twins=[1, 0, -1], soft_cd=np.array([True, False, False]))
    qp = lq.compile("sparse", dense_blocks=True)
    qp.update_matrices(C=2 * rows[:, :3], D=2 * rows[:, 3:])  # still negations
    check_twin_values(qp.lq.cd_twins, qp.lq.C, qp.lq.D)
    qp.update_matrices(D=rows[:, 3:] + [[0, 1], [0, 1], [0, 0]])
    with pytest.raises(ValueError, match="^cd_twins: row 1 is declared row 0 negated.*D rows"):
        check_twin_values(qp.lq.cd_twins, qp.lq.C, qp.lq.D)
    assert not lq.same_layout(dataclasses.replace(lq, cd_twins=None))


def test_bad_parameters_at_problem_time():
    lq = LQData(**_base(np.random.default_rng(0)))
    for form in ("sparse", "condensed"):
        qp = lq.compile(form)
        with pytest.raises(ValueError, match="^x0"):
            qp.problem(x0=np.zeros(4))
        with pytest.raises(ValueError, match="^q"):
            qp.problem(q=np.zeros((2, 3)))
        with pytest.raises(ValueError, match="^z"):
            qp.unpack(np.zeros(qp.n_vars + 1))
    with pytest.raises(ValueError, match="^form"):
        lq.compile("dense")
    with pytest.raises(ValueError, match="^lq"):
        ParametricQP("not an LQData")
    assert isinstance(lq.compile(), ParametricQP) and lq.compile().form == "sparse"
    with pytest.raises(ValueError, match="^X"):
        lq.cost(np.zeros((4, 3)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="^Qf"):
        tracking_lq(np.eye(2), np.ones((2, 1)), np.eye(2), np.eye(1), np.array([[1.0, 1], [0, 1]]),
                    np.zeros(2), None, None, N=3)


def test_time_invariant_broadcast_and_stored_shapes():
    rng = np.random.default_rng(70)
    args = _base(rng, 3, 2, 5)
    lq = LQData(**args, q=np.ones(3), qN=2 * np.ones(3), x_lb=-np.ones(3), u_ub=1.0)
    assert (lq.N, lq.nx, lq.nu) == (5, 3, 2)
    assert lq.A.shape == (5, 3, 3) and lq.B.shape == (5, 3, 2) and lq.c.shape == (5, 3)
    assert lq.Q.shape == (6, 3, 3) and lq.q.shape == (6, 3) and lq.R.shape == (5, 2, 2)
    np.testing.assert_array_equal(lq.q[-1], 2 * np.ones(3))
    assert lq.x_lb.shape == (5, 3) and lq.u_ub.shape == (5, 2) and lq.u_lb is None
    assert lq.QN is None and lq.qN is None  # folded into Q[N], q[N]
    # inputs are copied, never aliased
    A = np.eye(3)
    lq2 = LQData(**{**args, "A": A})
    A[0, 0] = 5
    assert lq2.A[0, 0, 0] == 1.0
    # N inferred from stacked inputs
    lq3 = LQData(**{**args, "N": None, "B": np.ones((7, 3, 2))})
    assert lq3.N == 7 and lq3.Q.shape == (8, 3, 3)


def test_riccati_long_horizon_open_loop_unstable():
    """Round-off asymmetry in P must not grow with A'(.)A (unstable A, long horizon)."""
    rng = np.random.default_rng(61)
    nx, nu, N = 6, 2, 400
    A = np.eye(nx) + 0.3 * rng.standard_normal((nx, nx))
    assert np.abs(np.linalg.eigvals(A)).max() > 1.2
    B = rng.standard_normal((nx, nu))
    Q, R = np.eye(nx), 0.1 * np.eye(nu)
    K, P = dlqr(A, B, Q, R)
    X, U, lam = solve_riccati(LQData(A=A, B=B, Q=Q, R=R, QN=P, x0=rng.standard_normal(nx), N=N))
    np.testing.assert_allclose(U, -X[:-1] @ K.T, atol=1e-8)


@pytest.mark.parametrize("repeated", [False, True])
def test_assembly_refresh_writes_every_slot_as_a_new_build(repeated):
    """``_Assembly.refresh`` into the same matrix equals a build from the new values: each
    part written straight to its slots where no (row, col) repeats, summed where one does;
    constant parts included (every slot is overwritten)."""
    from solvers.lq.assembly import _Assembly

    rng = np.random.default_rng(5)

    def assembly():
        asm = _Assembly((4, 5))
        asm.add([0, 1, 2], [0, 1, 2], "X", [0, 1, 2])
        asm.add([3], [4], scale=2.0)
        asm.add([0] if repeated else [2], [0] if repeated else [3], "Y", [1], scale=-1.0)
        return asm

    asm = assembly()
    M = asm.build(dict(X=rng.standard_normal(3), Y=rng.standard_normal(2)))
    assert asm._unique is (not repeated)
    new = dict(X=rng.standard_normal(3), Y=rng.standard_normal(2))
    M.data[:] = np.nan
    asm.refresh(M, new)
    np.testing.assert_array_equal(M.toarray(), assembly().build(new).toarray())
