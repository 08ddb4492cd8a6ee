"""The nonlinear MPC problem of thesis section 5.3, built from a scenario: the payload
system's prediction model and the scenario's weights and bounds, posed as the generic
multiple-shooting OCP of :mod:`solvers.nlp.ocp` (which knows nothing of quadrotors).

The prediction model (:func:`prediction_model`): ``substeps`` RK4 steps per control
interval (default one; the plant integrates with four) of the Lagrangian dynamics
``M(q) qdd = r(x, u)`` (:class:`problems.models.PayloadSystem`), with the Jacobian from
RK4's variational equations and the mass-matrix solve kept out of automatic
differentiation (:func:`solvers.nlp.model.second_order`): the two-quad Jacobian has
33,705 SX nodes instead of 155,685 for CasADi's AD of ``RK4(solve(M, r))`` (the timings
are in :mod:`solvers.nlp.derivatives`). The values are the same function (to rounding: the LDL
factorisation instead of CasADi's QR).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import casadi as ca
import numpy as np

from problems.models import PayloadSystem, Trim
from solvers.nlp.model import rk4, second_order
from solvers.nlp.ocp import MultipleShootingOCP, PathConstraint, StageModel

if TYPE_CHECKING:
    from problems.scenarios import ScenarioInstance

__all__ = ["linear_model", "nmpc_ocp", "prediction_model", "tension_constraint"]


def prediction_model(system: PayloadSystem, dt: float, substeps: int = 1) -> StageModel:
    """F(x, u) -> x+: ``substeps`` RK4 steps of the nonlinear plant (no disturbance) over dt,
    with its Jacobian from the variational equations (see the module docstring)."""
    x, u = ca.SX.sym("x", system.nx), ca.SX.sym("u", system.nu)
    M, r = system.f_mass_rhs(x, u, ca.DM.zeros(system.nw))
    xdot_jac = second_order(x, u, M, r, np.arange(0, system.nx, 2), np.arange(1, system.nx, 2))
    return StageModel(*rk4(xdot_jac, dt, substeps))


def linear_model(system: PayloadSystem, x_eq: np.ndarray, u_eq: np.ndarray, dt: float) -> StageModel:
    """F(x, u) = x_eq + Ad (x - x_eq) + Bd (u - u_eq): the exact ZOH discretisation of the
    linearisation about (x_eq, u_eq)."""
    Ad, Bd = system.linearize(x_eq, u_eq, dt=dt)
    x, u = ca.SX.sym("x", system.nx), ca.SX.sym("u", system.nu)
    xn = ca.DM(x_eq) + ca.mtimes(ca.DM(Ad), x - ca.DM(x_eq)) + ca.mtimes(ca.DM(Bd), u - ca.DM(u_eq))
    return StageModel(ca.Function("F_lin", [x, u], [xn], ["x", "u"], ["xnext"]))


def nmpc_ocp(inst: ScenarioInstance, horizon: int, *, model: str = "nonlinear", substeps: int = 1,
             soft: bool | Sequence[bool] = True, rho: float = 1e4, rho_quad: float = 0.0,
             state_bounds: bool = True, input_constraints: bool = True, compiled: bool | str = "first-order",
             tension_floor: float | None = None) -> MultipleShootingOCP:
    """The NMPC's OCP for a scenario instance: its Q, R, Qf, the per-rotor thrust limits
    (``input_constraints``), its state bounds (``state_bounds``; ``soft``: exact-penalty
    slacks, as the LMPC), over ``horizon`` intervals of the scenario's dt; with
    ``tension_floor`` the cable-tension path rows (:func:`tension_constraint`)."""
    s = inst.system
    if model == "nonlinear":
        stage = prediction_model(s, inst.dt, substeps)
    elif model == "linear":
        x_eq, u_eq = inst.trim
        stage = linear_model(s, x_eq, u_eq, inst.dt)
    else:
        raise ValueError(f"model must be 'nonlinear' or 'linear', got {model!r}")
    u_con = inst.actuators.input_constraints() if input_constraints else None
    xb = inst.state_bounds if state_bounds else None
    path = None if tension_floor is None else tension_constraint(s, inst.trim, tension_floor)
    return MultipleShootingOCP(stage, horizon, inst.Q, inst.R, inst.Qf, u_con=u_con, x_bounds=xb, path=path,
                               soft=soft, rho=rho, rho_quad=rho_quad, compiled=compiled)


def tension_constraint(system: PayloadSystem, trim: Trim, floor: float) -> PathConstraint:
    """Each cable's tension (``PayloadSystem.f_tensions``, no disturbance) at least ``floor``
    times its value at the trim: the taut-cable hypothesis as a path constraint."""
    if not floor >= 0:
        raise ValueError(f"tension_floor must be >= 0 (a fraction of the trim tension), got {floor!r}")
    x, u = ca.SX.sym("x", system.nx), ca.SX.sym("u", system.nu)
    T = system.f_tensions(x, u, ca.DM.zeros(system.nw))
    T_trim = system.tensions(*trim)
    if np.any(T_trim <= 0):
        raise ValueError(f"the trim's cable tensions {T_trim} are not positive: no taut-cable trim")
    return PathConstraint(ca.Function("tension", [x, u], [T]), floor * T_trim, np.inf)
