"""pytest-benchmark: the NMPC's per-stage model derivatives and its real-time-iteration step,
two quads, N = 50 (t5.2-spiral). Group ``nmpc-stage/two``: one mapped evaluation of the
discrete map's Jacobian over the 50 stages (divide by 50 for per stage) for each
formulation (CasADi's AD of RK4(solve(M, r)), the pre-move model; the variational RK4 with
the LDL mass-matrix solve, the suite's model) in the virtual machine and compiled; group
``nmpc-rti/two``: one RTI step (linearisation + QP) per backend that takes them
(casadi/sqpmethod+<qp>, acados/sqp_rti); group ``nmpc-step-parts/two``: the suite's own
work in an RTI or SQP step beside the solver's (the Riccati factorisation of one
linearisation, the warm start's shift of an iterate and its multipliers). The first run of the
compiled cases builds the stage library (tens of seconds; cached on disk after)."""
from __future__ import annotations

import time

import numpy as np
import pytest

N = 50
#: an RTI step slower than this (s) gets 3 rounds instead of 10 (casadi/sqpmethod+qpoases:
#: over a minute per step on this machine, which made this case alone take over 10 minutes)
SLOW_STEP = 5.0


@pytest.fixture(scope="module")
def spiral():
    from problems.scenarios import get_scenario

    return get_scenario("t5.2-spiral").build()


def _points(inst):
    rng = np.random.default_rng(0)
    x_eq, u_eq = inst.trim
    X = x_eq[:, None] + 0.05 * rng.standard_normal((len(x_eq), N))
    U = u_eq[:, None] + 0.1 * rng.standard_normal((len(u_eq), N))
    return X, U


@pytest.mark.parametrize("formulation", ["ad-rk4-solve-vm", "variational-ldl-vm", "variational-ldl-compiled"])
def test_stage_jacobian(benchmark, spiral, formulation):
    import casadi as ca

    from problems.discrete import DiscreteModel
    from problems.nmpc_problem import prediction_model
    from solvers.nlp.ocp import MultipleShootingOCP

    if formulation == "ad-rk4-solve-vm":
        F = DiscreteModel(spiral.system, spiral.dt, 1).F
        x, u = ca.SX.sym("x", F.size1_in(0)), ca.SX.sym("u", F.size1_in(1))
        xn = F(x, u)
        fn = ca.Function("J", [x, u], [xn, ca.jacobian(xn, ca.vertcat(x, u))])
    else:
        model = prediction_model(spiral.system, spiral.dt)
        compiled = "first-order" if formulation.endswith("compiled") else "none"
        ocp = MultipleShootingOCP(model, N, spiral.Q, spiral.R, spiral.Qf, compiled=compiled)
        fn = ocp._library("jac")["F_jac"]
    mapped = fn.map(N)
    X, U = _points(spiral)
    mapped(X, U)
    benchmark.group = "nmpc-stage/two"
    benchmark.extra_info.update(stages=N, nodes=int(fn.n_nodes()) if fn.is_a("SXFunction") else None)
    benchmark.pedantic(mapped, args=(X, U), rounds=20, iterations=1, warmup_rounds=1)


def _rti_backends() -> list[str]:
    from problems.controllers.nmpc import _nlp_backends

    return _nlp_backends(rti=True)  # casadi/sqpmethod+<qp>, and acados/sqp_rti once set up


@pytest.mark.parametrize("backend", _rti_backends())
def test_rti_step(benchmark, spiral, backend):
    """One RTI step from the verified initial plan, every backend on the same iterate: the
    acados row is the peer the suite's CasADi RTI is measured against."""
    from problems.controllers import make_controller
    from solvers.nlp.casadi_nlp import NLPWarmStart

    ctl = make_controller("nmpc_rti", spiral, backend=backend)
    Xr, Ur = spiral.ref_window(0, N + 1)
    problem = ctl.ocp.problem(spiral.x0, Xr, Ur[:N])
    start = ctl.session.initial_plan(problem)
    warm = NLPWarmStart(start.x, start.y, start.z_box)
    benchmark.group = "nmpc-rti/two"
    benchmark.extra_info.update(backend=backend, path_rows=int(ctl.ocp.nh))
    t0 = time.perf_counter()
    ctl.session.rti_step(problem, warm)  # the warm-up round, timed to size the rounds
    slow = time.perf_counter() - t0 > SLOW_STEP
    benchmark.extra_info["rounds_reduced"] = slow
    benchmark.pedantic(ctl.session.rti_step, args=(problem, warm), rounds=3 if slow else 10, iterations=1)


@pytest.mark.parametrize("part", ["riccati_factor", "shift"])
def test_step_part(benchmark, spiral, part):
    """One of the step's own parts at the two-quad sizes (nx = 26, nu = 8, N = 50): what a
    change to the suite's modelling layer moves, apart from any solver."""
    from problems.nmpc_problem import nmpc_ocp
    from solvers.lq import LQData
    from solvers.lq.riccati import riccati_factor

    benchmark.group = "nmpc-step-parts/two"
    if part == "riccati_factor":  # the Jacobians of the stage map at points about the trim
        ocp = nmpc_ocp(spiral, N)
        X, U = _points(spiral)
        J = np.asarray(ocp._library("jac")["F_jac"].map(N)(X, U)[1]).reshape(ocp.nx, N, ocp.nx + ocp.nu)
        J = J.transpose(1, 0, 2)
        lq = LQData(A=J[:, :, :ocp.nx], B=J[:, :, ocp.nx:], Q=ocp.Q, R=ocp.R, QN=ocp.Qf, x0=spiral.x0)
        benchmark.pedantic(riccati_factor, args=(lq,), rounds=50, iterations=1, warmup_rounds=2)
    else:
        ocp = nmpc_ocp(spiral, N)
        Xr, Ur = spiral.ref_window(0, N + 1)
        w = ocp.initial_guess(spiral.x0, Xr, Ur[:N], "reference")
        rng = np.random.default_rng(0)
        lam_g, lam_x = rng.standard_normal(ocp.n_g), rng.standard_normal(ocp.n_w)
        benchmark.pedantic(ocp.shift, args=(w, lam_g, lam_x), rounds=200, iterations=1, warmup_rounds=2)
