"""Small problems for the acados tests (quick to generate and compile), shared by the test
modules and the child processes they start."""
from __future__ import annotations

import json
import sys

import casadi as ca
import numpy as np

from solvers.acados import install
from solvers.nlp.model import rk4
from solvers.nlp.ocp import MultipleShootingOCP, StageModel

INST, WHY = install.locate()
SKIP_REASON = f"acados is not set up ({WHY})"


def planar_quad(dt: float = 0.05) -> StageModel:
    """A planar quadrotor (x, z, theta and their rates; two rotor thrusts), RK4 over dt."""
    x, u = ca.SX.sym("x", 6), ca.SX.sym("u", 2)
    m, inertia, arm, g = 1.0, 0.02, 0.2, 9.81
    thrust = u[0] + u[1]
    xdot = ca.vertcat(x[3], x[4], x[5], -thrust * ca.sin(x[2]) / m, thrust * ca.cos(x[2]) / m - g,
                      (u[1] - u[0]) * arm / inertia)
    f = ca.Function("xdot_jac", [x, u], [xdot, ca.jacobian(xdot, ca.vertcat(x, u))])
    return StageModel(*rk4(f, dt))


#: the planar OCP's weights and bounds: rotor limits as rows, the height (one-sided) and the
#: tilt soft, the horizontal speed a hard bound
Q = np.diag([10.0, 10.0, 1.0, 1.0, 1.0, 0.1])
R = np.diag([0.1, 0.1])
X_LO = np.array([-np.inf, 0.0, -0.4, -1.0, -np.inf, -np.inf])
X_HI = np.array([np.inf, np.inf, 0.4, 1.0, np.inf, np.inf])
SOFT = np.array([False, True, True, False, False, False])
X0 = np.array([3.0, -0.05, 0.35, 0.0, -1.0, 0.0])  # below the floor, tilted: bounds active


def planar_ocp(N: int = 10, *, hard_bounds: str = "box", rho_quad: float = 0.0, weight: float = 1.0,
               model: StageModel | None = None) -> MultipleShootingOCP:
    return MultipleShootingOCP(model or planar_quad(), N, weight * Q, R, 5 * weight * Q,
                               u_con=(np.eye(2), np.zeros(2), np.full(2, 8.0)), x_bounds=(X_LO, X_HI),
                               soft=SOFT, rho=1e3, rho_quad=rho_quad, hard_bounds=hard_bounds)


def planar_problem(ocp: MultipleShootingOCP, x0: np.ndarray = X0):
    """Hover at (0, 1) from x0."""
    N = ocp.N
    Xr = np.zeros((N + 1, 6))
    Xr[:, 1] = 1.0
    return ocp.problem(x0, Xr, np.full((N, 2), 9.81 / 2))


def child_build(root: str) -> None:
    """Build (or load) the planar SQP solver in the solver cache ``root`` and print its
    Build as JSON (run in a separate process by the cache tests)."""
    from solvers.acados import build
    from solvers.acados.nlp_backend import AcadosNLPBackend, _acados_ocp, _model_functions
    from solvers.types import get_profile

    ocp = planar_ocp()
    st = AcadosNLPBackend("acados/sqp", get_profile("default")).structure(ocp)
    _, b = build.solver(st, lambda n: _acados_ocp(n, ocp, st), lambda n: _model_functions(n, ocp), root=root)
    print(json.dumps(b.__dict__))


if __name__ == "__main__":
    child_build(sys.argv[1])


def constrained_lq(seed: int, N: int = 8, nx: int = 5, nu: int = 2):
    """A random time-varying LQ problem whose input bounds, hard state bounds, soft state
    bound and general rows cut its unconstrained optimum: rows 0-2 one-sided (row 1 soft,
    row 1 missing at stage 3), rows 3 and 4 each other's negation (one two-sided row)."""
    import dataclasses

    from lq_cases import random_lq
    from solvers.lq import solve_riccati

    rng = np.random.default_rng(seed)
    lq = random_lq(rng, N, nx, nu)
    _, U0, _ = solve_riccati(lq)
    Uf = 0.5 * U0
    Xf = lq.rollout(Uf)
    ub = 1.01 * np.abs(Uf).max()
    xb = np.full(nx, np.inf)
    xb[0] = 1.01 * np.abs(Xf[1:, 0]).max()
    xb[1] = 0.5 * np.abs(Xf[1:, 1]).max()  # soft: violated by the unconstrained plan
    C, D = rng.standard_normal((3, nx)), rng.standard_normal((3, nu))
    C, D = np.vstack([C, C[:1], -C[:1]]), np.vstack([D, D[:1], -D[:1]])
    d = np.einsum("ij,kj->ki", C, Xf[:-1]) + np.einsum("ij,kj->ki", D, Uf)
    d = np.vstack([d.max(axis=0) + 0.01] * N)
    d[3, 1] = np.inf
    return dataclasses.replace(lq, u_lb=-ub, u_ub=ub, x_lb=-xb, x_ub=xb, C=C, D=D, d=d,
                               soft_x=np.array([False, True, False, False, False]),
                               soft_cd=np.array([False, True, False, False, False]), rho=50.0, rho_quad=0.5)
