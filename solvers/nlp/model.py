"""Building blocks of fast discrete-time models: a mass-matrix solve kept out of automatic
differentiation, and RK4 with its sensitivities propagated alongside (the variational
equations), both as expanded SX so that they generate compact C.

Why (measured on a 26-state, 8-input mechanical system, one RK4 step, CasADi 3.8):
differentiating ``RK4(solve(M(q), r(x, u)))`` with CasADi's AD gives a 155,685-node
Jacobian; the same Jacobian from the variational equations of RK4 (``rk4``: four
evaluations of the continuous Jacobian, chained) has 59,827 nodes, and with the
continuous Jacobian written implicitly (``second_order``: ``d qdd = M^-1 (dr - dM qdd)``,
one LDL factorisation of M shared by the value and every column) 33,705. See
:mod:`solvers.nlp.derivatives` for the timings.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["ldl_solve", "rk4", "second_order"]


def _zero(e: ca.SX) -> bool:
    return e.is_zero()


def ldl_solve(M: ca.SX, B: ca.SX) -> ca.SX:
    """X with M X = B for a symmetric positive definite SX matrix M (no pivoting: M is a
    mass matrix), by an LDL' factorisation written out entry by entry so that structural
    zeros of M (block-diagonal mass matrices) cost nothing; one factorisation for every
    column of B."""
    n = M.shape[0]
    if M.shape != (n, n) or B.shape[0] != n:
        raise ValueError(f"ldl_solve: M must be square and B have {n} rows, got {M.shape}, {B.shape}")
    L: list[list[ca.SX | None]] = [[None] * n for _ in range(n)]
    D: list[ca.SX] = []
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            if L[j][k] is not None:
                d = d - L[j][k] * L[j][k] * D[k]
        D.append(d)
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                if L[i][k] is not None and L[j][k] is not None:
                    v = v - L[i][k] * L[j][k] * D[k]
            L[i][j] = None if _zero(v) else v / d
    cols = []
    for c in range(B.shape[1]):
        y = [B[i, c] for i in range(n)]
        for i in range(n):
            for k in range(i):
                if L[i][k] is not None:
                    y[i] = y[i] - L[i][k] * y[k]
        y = [y[i] / D[i] for i in range(n)]
        for i in reversed(range(n)):
            for k in range(i + 1, n):
                if L[k][i] is not None:
                    y[i] = y[i] - L[k][i] * y[k]
        cols.append(ca.vertcat(*y))
    return ca.horzcat(*cols)


def second_order(x: ca.SX, u: ca.SX, M: ca.SX, r: ca.SX, iq: np.ndarray | list[int], iqd: np.ndarray | list[int],
                 name: str = "xdot_jac") -> ca.Function:
    """``(x, u) -> (xdot, d xdot / d(x, u))`` of a mechanical system ``M(x) qdd = r(x, u)``
    whose state holds q at ``iq`` and qdot at ``iqd``: ``xdot[iq] = x[iqd]``,
    ``xdot[iqd] = qdd``. The solve is not differentiated: ``d qdd = M^-1 (dr - (dM) qdd)``
    (the Jacobian of ``r - M a`` with ``a`` held fixed, then ``a = qdd``), with one
    :func:`ldl_solve` factorisation for the value and all columns."""
    iq, iqd = np.asarray(iq, int), np.asarray(iqd, int)
    nx, nu, nq = x.numel(), u.numel(), len(iq)
    if M.shape != (nq, nq) or r.shape != (nq, 1) or len(iqd) != nq or 2 * nq != nx:
        raise ValueError("second_order: M (nq, nq), r (nq,), iq and iqd of nq = nx/2 entries expected")
    xu = ca.vertcat(x, u)
    a = ca.SX.sym("a", nq)
    qdd = ldl_solve(M, r)
    Rz = ca.substitute(ca.jacobian(r - ca.mtimes(M, a), xu), a, qdd)
    dqdd = ldl_solve(M, Rz)
    xdot = ca.SX.zeros(nx)
    J = ca.SX.zeros(nx, nx + nu)
    for i in range(nq):
        xdot[int(iq[i])] = x[int(iqd[i])]
        J[int(iq[i]), int(iqd[i])] = 1
        xdot[int(iqd[i])] = qdd[i]
        J[int(iqd[i]), :] = dqdd[i, :]
    return ca.Function(name, [x, u], [xdot, J], ["x", "u"], ["xdot", "jac"])


def rk4(xdot_jac: ca.Function, dt: float, substeps: int = 1) -> tuple[ca.Function, ca.Function]:
    """``F(x, u) -> x+`` (``substeps`` RK4 steps over ``dt``, u held) and
    ``F_jac(x, u) -> (x+, dF/d(x, u))`` from the variational equations: each RK4 stage
    ``k = f(z)`` carries ``K = (df/dz) dz/d(x, u)``, so the Jacobian costs four continuous
    Jacobians and their products instead of the AD of the whole step (expanded SX)."""
    if not dt > 0 or int(substeps) != substeps or substeps < 1:
        raise ValueError(f"rk4: dt > 0 and an integer substeps >= 1 expected, got {dt!r}, {substeps!r}")
    nx, nu = xdot_jac.size1_in(0), xdot_jac.size1_in(1)
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    h = float(dt) / int(substeps)
    Eu = ca.horzcat(ca.SX.zeros(nu, nx), ca.SX.eye(nu))

    def stage(z, S):
        k, J = xdot_jac(z, u)
        return k, ca.mtimes(J, ca.vertcat(S, Eu))

    xk, S = x, ca.horzcat(ca.SX.eye(nx), ca.SX.zeros(nx, nu))
    for _ in range(int(substeps)):
        k1, K1 = stage(xk, S)
        k2, K2 = stage(xk + h / 2 * k1, S + h / 2 * K1)
        k3, K3 = stage(xk + h / 2 * k2, S + h / 2 * K2)
        k4, K4 = stage(xk + h * k3, S + h * K3)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        S = S + h / 6 * (K1 + 2 * K2 + 2 * K3 + K4)
    # the value alone, without the sensitivities (what rollouts and line searches need)
    xv = x
    for _ in range(int(substeps)):
        k1 = xdot_jac(xv, u)[0]
        k2 = xdot_jac(xv + h / 2 * k1, u)[0]
        k3 = xdot_jac(xv + h / 2 * k2, u)[0]
        k4 = xdot_jac(xv + h * k3, u)[0]
        xv = xv + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    F = ca.Function("F", [x, u], [xv], ["x", "u"], ["xnext"])
    F_jac = ca.Function("F_jac", [x, u], [xk, S], ["x", "u"], ["xnext", "jac"])
    return F, F_jac
