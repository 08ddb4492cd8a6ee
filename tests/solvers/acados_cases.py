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
