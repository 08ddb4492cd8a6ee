"""The generated acados OCP of an NLP structure, for :mod:`solvers.acados.nlp_backend`:
:func:`_model_functions` (the OCP's discrete map, path rows and their Jacobians as acados'
external functions) and :func:`_acados_ocp` (the AcadosOcp with placeholder values).
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..nlp.casadi_nlp import SQP_MAX_ITER
from ..nlp.ocp import MultipleShootingOCP
from . import build

#: the QP solver's iteration cap (generated, and set at run time)
QP_ITER_MAX = 100


def _model_functions(name: str, ocp: MultipleShootingOCP) -> list[ca.Function]:
    """acados' discrete-dynamics functions from the OCP's map and fast Jacobian:
    ``(x, u, p) -> x+`` and ``(x, u, p) -> (x+, [dF/du, dF/dx]')``; with path rows, the
    constraint functions ``(x, u, z, p) -> h`` and ``-> (h, [dh/du, dh/dx]', dh/dz')``."""
    m = ocp.model
    x, u, p = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.nu), ca.SX.sym("p", 0)
    xn, J = m.F_jac(x, u)
    jac_ut_xt = ca.vertcat(J[:, m.nx:].T, J[:, :m.nx].T)
    fns = [ca.Function(f"{name}_dyn_disc_phi_fun", [x, u, p], [m.F(x, u)]),
           ca.Function(f"{name}_dyn_disc_phi_fun_jac", [x, u, p], [xn, jac_ut_xt])]
    if ocp.nh:
        z = ca.SX.sym("z", 0)
        hv, Jh = ocp.path.h_jac(x, u)
        fns += [ca.Function(f"{name}_constr_h_fun", [x, u, z, p], [hv]),
                ca.Function(f"{name}_constr_h_fun_jac_uxt_zt", [x, u, z, p],
                            [hv, ca.vertcat(Jh[:, m.nx:].T, Jh[:, :m.nx].T), ca.SX(0, ocp.nh)])]
    return fns


def _acados_ocp(name: str, ocp: MultipleShootingOCP, st: dict) -> Any:
    """The AcadosOcp of a structure (placeholder values: the backend sets them at run time)."""
    nx, nu, N, ng = st["nx"], st["nu"], st["N"], st["ng"]
    o = build.ls_ocp(name, nx, nu, N)
    m, c, k = o.model, o.cost, o.constraints
    m.disc_dyn_expr = ocp.model.F(m.x, m.u)  # for the record only: the functions are ours
    if ng:
        k.C, k.D, k.lg, k.ug = np.zeros((ng, nx)), np.zeros((ng, nu)), -np.ones(ng), np.ones(ng)
    if st["nh"]:  # for the dimensions only: the functions are ours (_model_functions)
        m.con_h_expr = ocp.path.h(m.x, m.u)
        k.lh, k.uh = -np.ones(st["nh"]), np.ones(st["nh"])
    ib, isb = np.asarray(st["idxbx"], int), np.asarray(st["idxsbx"], int)
    if len(ib):
        k.idxbx, k.lbx, k.ubx = ib, -np.ones(len(ib)), np.ones(len(ib))
        k.idxbx_e, k.lbx_e, k.ubx_e = ib, -np.ones(len(ib)), np.ones(len(ib))
    if len(isb):
        ns = len(isb)
        k.idxsbx, k.idxsbx_e = isb, isb
        c.zl = c.zu = c.Zl = c.Zu = np.ones(ns)
        c.zl_e = c.zu_e = c.Zl_e = c.Zu_e = np.ones(ns)
    so = o.solver_options
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = st["nlp_solver"]
    so.qp_solver = st["qp_solver"]
    if st["qp_solver"].startswith("PARTIAL"):
        so.qp_solver_cond_N = st["cond_N"]
    so.hessian_approx = st["hessian"]
    so.tf = float(N)  # time step 1: acados scales stage costs by it
    so.nlp_solver_max_iter = SQP_MAX_ITER
    so.qp_solver_iter_max = QP_ITER_MAX
    so.print_level = 0
    so.ext_fun_compile_flags = build.CFLAGS
    return o
