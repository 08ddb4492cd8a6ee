"""Nonlinear MPC (thesis section 5.3) on CasADi, and its real-time-iteration variant.

``nmpc`` solves the multiple-shooting NLP of :mod:`problems.nmpc_problem` (RK4 of the
nonlinear plant, eq. 5.2's cost with the scenario's Q, R, Qf, per-rotor thrust limits,
the scenario's state bounds hard or soft) to convergence every control step, warm-started
from the shifted previous solution (primal and multipliers). ``nmpc_rti`` takes one
Gauss-Newton SQP step per control step (real-time iteration, Diehl et al.).

Why Gauss-Newton fails far from the reference (measured on t5.2-spiral, N = 50, first
step from (-1, 1.5, 0), 1.8 m off): the plan cannot reach the reference within the 1 s
horizon (rotors saturate), so the tracking residuals and with them the costates (the
multipliers of the gap rows, ~1e3-1e4 with Q = 100 on the position) are large, and the
constraint curvature sum_k lam_k' F''(x_k, u_k) that Gauss-Newton drops dominates the
Hessian: a "large-residual" problem. Full Gauss-Newton steps then 2-cycle (objective
alternating 7943.5 / 7939.1, ||d|| = 5.14, inf_pr 0.08 for 60 iterations); IPOPT with
the Gauss-Newton Hessian hits max_iter 200 (dual infeasibility stuck at 4-16) on the first
three steps. The exact Hessian converges: IPOPT 154 iterations cold, then 5-12 warm.

Backends (stable names, the ``backend`` argument):
- ``casadi/ipopt`` (the default: the only backend that converges every step of the
  approach): interior point (MUMPS), our structure-exploiting Jacobian and exact Hessian
  by default (``hessian="gauss-newton"`` available; see above why not by default);
  adaptive barrier update, warm-started (warm_start_init_point, bound pushes 1e-9,
  bound_relax_factor 0 so that the returned point satisfies the bounds exactly).
- ``casadi/fatrop``: structure-exploiting interior point. CasADi's fatrop interface
  detects the OCP structure itself (the NLP is written for it: stage-wise variables,
  gap rows ``x_{k+1} - F(x_k, u_k)`` first in each stage, equality flags) but accepts no
  user Jacobian or Hessian ("Unknown option: hess_lag"; a non-exact
  hessian_approximation fails an assertion): it always uses CasADi's own AD of the whole
  NLP and the exact Hessian. Why it is slow (fatrop's own statistics, N = 20, two quads,
  6 iterations): 2.63 s in all, of which the Hessian 2.01 s (336 ms per evaluation) and the
  Jacobian 0.56 s, fatrop's own search-direction computation 0.03 s: ~98 % is CasADi's AD
  of the MX graph. ``expand=True`` (the NLP in SX; the default here) halves it (1.55 s,
  Hessian 190 ms per evaluation; build 24 s at N = 20); jit-compiling the NLP derivatives
  with gcc -O1 had not finished compiling after 10 minutes (N = 20) and was abandoned;
  the NLP written with ``F.map(N)`` instead of N calls is no cheaper (N = 50, MX: Hessian
  671 ms, Jacobian 171 ms per evaluation) and its jit compile too had not finished after
  8 minutes. No multiplier warm start exists: fatrop 1.1.8 has no warm_start_init_point
  ("Fatrop option not supported"), and CasADi's interface passes fatrop the primal guess
  only (get_initial_xk/uk; lam_g0/lam_x0 are ignored) and creates a new fatrop solver per
  call. What is left is the barrier: a shifted guess is started by a second instance with
  ``FATROP_WARM`` (mu_init 1e-4, bound_push = bound_frac = 1e-6; the cold start keeps
  fatrop's defaults). Measured on t5.2-spiral, N = 20, the IPOPT closed loop's shifted
  plan as the guess: step 200 (tracking) 9 -> 5 iterations (0.83 -> 0.51 s; mu_init 1e-5
  and pushes 1e-7 also 5), step 30 (approach) 26 -> 13 (mu_init 1e-3 alone: 23; 1e-6 and
  pushes 1e-8: 17), step 5 (approach) 186 -> 14, all at IPOPT's solution to 3e-3 / 1e-6.
  The cost: two instances, 57 s to build at N = 50. What it does not fix is the approach
  itself (t5.2-spiral, N = 50, load ~2 on 2 cores): the cold step 0 ends at max_iter 201
  (45 s, primal feasible to 1e-8, dual residual 1.3e-3, applied), and every step after
  it starts from such an unconverged iterate: steps 1-10 all max_iter 201 (47-51 s each,
  dual residual 5e-3 falling to 2e-4), the run stopped there. A converged guess is what the
  warm barrier needs (step 5 from IPOPT's plan: 14 iterations); the cold start is open: at
  N = 20, step 1 from the reference guess, mu_init 1e-2, 1e-1 (default) and 1 all end at
  max_iter 201 (IPOPT: 23 iterations).
- ``casadi/sqpmethod+<qp>``: CasADi's SQP with the QP plugin <qp>, Gauss-Newton Hessian
  by default (convex QPs), damped by sqpmethod's line search on its L1 merit with at most
  ``SQP_MAX_ITER_LS`` = 5 backtracks (steps >= 0.8^5 = 0.33), capped at ``SQP_MAX_ITER``
  iterations; an iterate at the cap is recorded as MAX_ITER and applied if feasible to
  ``accept_tol`` (a dynamically feasible plan, as an RTI iterate is). Why 5, measured with
  piqp: t5.2-spiral, N = 50, the first 8 approach steps: full steps 2-cycle (above); 30
  backtracks converge the first step (64 iterations) but then stall at the cap with the
  dual residual at 5-10 (steps down to 1e-3: the merit's penalty is the largest multiplier,
  ~1e4, so second-order gap increases veto good steps, the Maratos effect); 5 backtracks
  converge 7 of the 8 steps (36-47 iterations; the 8th at the cap of 50 with dual residual
  1.2e-6). One quad from (-1, 1.5, 0), N = 20: full steps 21 iterations, 30 backtracks
  max_iter 100, 5 backtracks 25. Warm starts with multipliers still pay for the merit (one
  quad, N = 8: 5 iterations warm vs 4 cold; full steps 3): ``second_order_corrections``
  removes that (3) but far from the reference made every step worse (50 iterations,
  infeasible, 20 s each), so it is off. The exact Hessian needs convexification for these
  QP solvers: "regularize" crawls (steps ~1e-2), "eigen-reflect"/"eigen-clip" end after
  one iteration with CasADi failing in stats() ("basic_string: construction from null").
  Per-QP cost at N = 50 (load ~10 on 2 cores):
  piqp ~0.1 s, hpipm (soft=False) ~0.1 s (18 iterations; 1 s at iter_max 200 with the
  complementarity tolerance at 1e-8, see ``qp_options``), osqp: the first step (50
  iterations) unfinished after 100 s. Measured earlier (session 1) on the
  constrained NMPC QPs (one quad N=8 and two quads N=20, rotor rows + state bounds):
  works: piqp (right, fastest: 2 ms / 12 ms per QP), qpoases (right, slow: 0.3 s /
  72 s cold), nlpsol (IPOPT as the QP solver: right, slow), hpipm (only with hard bounds,
  ``soft=False``: CasADi's hpipm interface admits no controls at the terminal stage, where
  our terminal slacks sit; 1.9 s per QP at N=50 before the tolerance fix above); osqp
  (right to ~1e-7 but hits max_iter at eps 1e-8: 0.8 s / 5.6 s). Unusable: qrqp (returns "success" with a state bound
  violated by 0.05 and the objective 3x too low whenever state bounds and the rotor rows
  are both present; fine without state bounds), highs (QP primal right, but inside
  sqpmethod the iteration stalls at dual residual ~55: Search_Direction_Becomes_Too_Small),
  proxqp (claims PRIMAL_INFEASIBLE), daqp (status 0, returns zeros), ipqp (max_iter /
  Non_Regular_Sensitivities), superscs (25-150 s, inaccurate), fatrop as a QP plugin
  (fails after 890 iterations), clp/cbc ("Not an LP"), cplex/gurobi (plugin not found).
- ``nmpc_rti`` also takes ``casadi/<qp>``: our own Gauss-Newton RTI step, one QP of the
  CasADi conic plugin <qp> per control step (one Jacobian evaluation per step, where
  sqpmethod with max_iter=1 evaluates it twice).

Closed loop, Table 5.2 (N = 50, 1500 steps, compiled=True, load 7-14 on 2 cores; the
figures in the session-2 report): IPOPT completes both scenarios without a failed solve
(median 0.35/0.56 s per step, 2 iterations); sqpmethod+hpipm (soft=False) 0 (eight) and 6
(spiral) MAX_ITER steps, all in the approach and applied; sqpmethod+piqp 9 on the spiral
(session 1, full steps: 58, 57 of them not applied); nmpc_rti+piqp 2-3. All reach the same
payload RMSE to 4 digits; the failures sit in the first 1.2 s.

Accuracy profiles (``settings``) map to one tolerance for every backend, set explicitly
(never the solvers' defaults, which differ): "default" and "mid" 1e-6, "low" 1e-3,
"high" 1e-9; IPOPT's tol, constr_viol_tol, dual_inf_tol, compl_inf_tol; sqpmethod's
tol_pr, tol_du; fatrop's tol; the QP subproblems at tol / 100 (at most 1e-8).

Warm starts: every solve starts from the previous iterate (converged or not, if finite),
shifted by the steps since; the applied input falls back to the last *accepted* plan.

Every solve is reported as a QPResult: ``x`` the NLP primal (all stages), ``y`` lam_g,
``z_box`` lam_x (CasADi's signs), ``iterations``, ``solve_time`` the solver's own
t_wall_total, ``wall_time`` the whole control call, and residuals computed the same way
for every backend, unscaled, at the returned point: ``primal_residual`` the max
constraint violation, ``dual_residual`` the inf-norm of the Lagrangian gradient (plus any
multiplier of the wrong sign), ``duality_gap`` the max complementarity; the solvers'
own (scaled) figures go in ``extra``. A failed solve is recorded and a fallback applied
(the last accepted plan, shifted; past its end, the reference input), never raised.
"""
from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from problems.controllers.base import ControlOutput, Controller
from problems.nmpc_problem import NMPCProblem, linear_model, nonlinear_model
from solvers.types import QPResult, Status, get_profile

#: QP plugins of CasADi's conic interface that sqpmethod / the RTI step may use.
QP_PLUGINS = ("qrqp", "osqp", "proxqp", "highs", "daqp", "qpoases", "piqp", "ipqp", "hpipm",
              "superscs", "fatrop", "clp", "nlpsol")
NLP_TOL = {"default": 1e-6}  # profiles without eps_abs: the suite's explicit NMPC default
SQP_MAX_ITER = 50  # sqpmethod's iteration cap (nmpc); an unconverged but feasible iterate is applied (accept_tol)
#: backtracks of sqpmethod's line search (factor 0.8 each), so a step is never below 0.33:
#: enough damping to break Gauss-Newton's 2-cycle, too little for the Maratos-inflated L1
#: merit to shrink the steps to nothing (see the module docstring)
SQP_MAX_ITER_LS = 5
#: fatrop's barrier start for a shifted (warm) primal guess: mu_init 1e-4 with bound push and
#: fraction 1e-6 (fatrop's defaults kept for the cold start); measured on t5.2-spiral,
#: N = 20, from a converged shifted plan: step 200 9 -> 5 iterations, step 30 26 -> 13, step 5
#: 186 -> 14 (see the module docstring)
FATROP_WARM = {"mu_init": 1e-4, "bound_push": 1e-6, "bound_frac": 1e-6}

_IPOPT_STATUS = {
    "Solve_Succeeded": Status.OPTIMAL,
    "Solved_To_Acceptable_Level": Status.INACCURATE,
    "Feasible_Point_Found": Status.INACCURATE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
    "Maximum_CpuTime_Exceeded": Status.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": Status.TIME_LIMIT,
}
_UNIFIED_STATUS = {
    "SOLVER_RET_SUCCESS": Status.OPTIMAL,
    "SOLVER_RET_INFEASIBLE": Status.INFEASIBLE,
    "SOLVER_RET_LIMITED": Status.MAX_ITER,
}


def _casadi_qp_plugins(installed: list[str]) -> list[str]:
    """The CasADi conic plugins the solver registry found working here."""
    return [b.split("/", 1)[1] for b in installed if b.startswith("casadi/")]


def parse_backend(backend: str) -> tuple[str, str | None]:
    """("ipopt" | "fatrop" | "sqpmethod" | "conic", qp plugin or None) of a backend name."""
    if not isinstance(backend, str) or not backend.startswith("casadi/"):
        raise ValueError(f"unknown NMPC backend {backend!r}: expected 'casadi/ipopt', 'casadi/fatrop', "
                         "'casadi/sqpmethod+<qp plugin>' (or, for nmpc_rti, 'casadi/<qp plugin>')")
    rest = backend[len("casadi/"):]
    if rest in ("ipopt", "fatrop"):
        return rest, None
    if rest.startswith("sqpmethod+"):
        qp = rest[len("sqpmethod+"):]
        if qp not in QP_PLUGINS:
            raise ValueError(f"unknown QP plugin {qp!r} in {backend!r}; choose one of {QP_PLUGINS}")
        return "sqpmethod", qp
    if rest in QP_PLUGINS:
        return "conic", rest
    raise ValueError(f"unknown NMPC backend {backend!r}: expected 'casadi/ipopt', 'casadi/fatrop', "
                     f"'casadi/sqpmethod+<qp>' or 'casadi/<qp>' with <qp> one of {QP_PLUGINS}")


def profile_tol(settings: str) -> float:
    """The NLP tolerance of an accuracy profile (one value for every backend)."""
    prof = get_profile(settings)
    return NLP_TOL.get(prof.name, 1e-6) if prof.eps_abs is None else float(prof.eps_abs)


def qp_options(plugin: str, tol: float, *, structure: dict | None = None) -> dict:
    """Explicit options for a CasADi conic plugin at QP tolerance `tol`, printing off."""
    if plugin in ("qrqp", "ipqp"):
        return {"print_iter": False, "print_header": False, "print_info": False,
                "constr_viol_tol": tol, "dual_inf_tol": tol, "max_iter": 1000, "error_on_fail": False}
    if plugin == "osqp":
        return {"osqp": {"eps_abs": tol, "eps_rel": 0.0, "max_iter": 20000, "polish": True, "verbose": False},
                "warm_start_primal": True, "warm_start_dual": True, "error_on_fail": False}
    if plugin == "proxqp":
        return {"proxqp": {"eps_abs": tol, "eps_rel": 0.0, "max_iter": 10000, "verbose": False,
                           "backend": "sparse"},
                "warm_start_primal": True, "warm_start_dual": True, "error_on_fail": False}
    if plugin == "highs":
        return {"highs": {"primal_feasibility_tolerance": tol, "dual_feasibility_tolerance": tol,
                          "output_flag": False}, "error_on_fail": False}
    if plugin == "daqp":
        return {"daqp": {"primal_tol": tol, "dual_tol": tol}, "error_on_fail": False}
    if plugin == "piqp":
        return {"piqp": {"eps_abs": tol, "eps_rel": 0.0, "verbose": False}, "error_on_fail": False}
    if plugin == "qpoases":
        return {"printLevel": "none", "sparse": True, "error_on_fail": False}
    if plugin == "hpipm":
        # complementarity 10x looser: at 1e-8 hpipm hit iter_max 200 on every NMPC QP (two
        # quads, N = 50), at 1e-7 it converged in 15-18 iterations (measured)
        opts = {"hpipm": {"mode": "robust", "res_g_max": tol, "res_b_max": tol, "res_d_max": tol,
                          "res_m_max": 10 * tol, "iter_max": 200, "warm_start": 0}, "error_on_fail": False}
        if structure:
            opts.update(structure)
        return opts
    if plugin == "superscs":
        return {"superscs": {"eps": tol, "verbose": 0}, "error_on_fail": False}
    if plugin == "fatrop":
        opts = {"fatrop": {"tol": tol, "print_level": 0}, "error_on_fail": False}
        if structure:
            opts.update(structure)
        return opts
    if plugin == "nlpsol":
        return {"nlpsol": "ipopt", "nlpsol_options": {"ipopt": {"print_level": 0, "sb": "yes", "tol": tol},
                                                      "print_time": False}, "error_on_fail": False}
    return {"error_on_fail": False}


def hpipm_structure(prob: NMPCProblem) -> dict:
    """The N, nx, nu, ng options hpipm's conic needs (it segfaults here without them)."""
    nx = [len(st.x) for st in prob.stages]
    nu = [len(st.u) + len(st.s) for st in prob.stages]
    ng = [len(st.x0) + len(st.ug) + len(st.xb) for st in prob.stages]
    return {"N": prob.N, "nx": nx, "nu": nu, "ng": ng}


def _status(stats: dict, kind: str, rti: bool, max_iter: int | None = None) -> Status:
    rs = str(stats.get("return_status", ""))
    n_it = int(stats.get("iter_count", 0) or 0)
    if kind == "ipopt" and rs in _IPOPT_STATUS:
        st = _IPOPT_STATUS[rs]
    elif stats.get("success", False):
        st = Status.OPTIMAL
    elif rs == "Search_Direction_Becomes_Too_Small":  # stalled at a point: flag, let residuals judge
        st = Status.INACCURATE
    elif rs == "Maximum_Iterations_Exceeded":
        st = Status.MAX_ITER
    elif "time" in rs.lower():
        st = Status.TIME_LIMIT
    elif "infeasib" in rs.lower():
        st = Status.INFEASIBLE
    elif max_iter is not None and n_it >= max_iter:  # fatrop reports its limit as a number only
        st = Status.MAX_ITER
    else:
        st = _UNIFIED_STATUS.get(str(stats.get("unified_return_status", "")), Status.ERROR)
    if rti and st is Status.MAX_ITER and int(stats.get("iter_count", 0) or 0) >= 1:
        st = Status.OPTIMAL  # one SQP iteration done: what an RTI step is
    return st


class NMPCController(Controller):
    """Nonlinear MPC solved to convergence every step (see the module docstring).

    Options (keyword arguments of make_controller):
    N or horizon (default the scenario's), hessian ("gauss-newton" | "exact"; default
    exact for IPOPT, Gauss-Newton for SQP and RTI; fatrop is always exact), model ("nonlinear" | "linear": the exact ZOH linearisation about the
    trim), substeps (RK4 steps per sample, 1), state_bounds (True: the scenario's),
    soft (True, as the LMPC: exact-penalty slacks on the state bounds; False: hard; or a
    mask over the state), rho (1e4, the LMPC's), 
    rho_quad (0), input_constraints (True), warm_start ("shift" | "cold"), max_iter
    (per backend default), time_limit (s: IPOPT's wall-time limit, and a solve that
    overruns it counts as TIME_LIMIT and is not applied), accept_tol (1e-4: an INACCURATE
    or MAX_ITER iterate this feasible is still applied), solver_options (dict merged into
    the nlpsol options), compiled (False: True evaluates the per-stage Jacobian as compiled
    C, cached on disk, ~30 s the first time per model; about 3x faster), init_iterations
    (nmpc_rti: Gauss-Newton steps on the first, cold step).
    """

    name = "nmpc"

    @staticmethod
    def supported_backends(installed: list[str]) -> list[str]:
        """NLP solvers, and sqpmethod with every working CasADi QP plugin (for sweeps)."""
        return ["casadi/ipopt", "casadi/fatrop"] + [f"casadi/sqpmethod+{p}" for p in _casadi_qp_plugins(installed)]
    description = "nonlinear MPC (thesis 5.3): multiple shooting on RK4, CasADi NLP re-solved each step"
    uses_backend = True
    default_backend = "casadi/ipopt"
    rti = False

    _KNOWN = {"N", "horizon", "hessian", "model", "substeps", "state_bounds", "soft", "rho", "rho_quad",
              "input_constraints", "warm_start", "max_iter", "time_limit", "accept_tol",
              "solver_options", "init_iterations", "compiled"}

    # ------------------------------------------------------------------ setup
    def setup(self) -> None:
        o = dict(self.options)
        unknown = set(o) - self._KNOWN
        if unknown:
            raise ValueError(f"controller {self.name!r}: unknown options {sorted(unknown)}; "
                             f"known: {sorted(self._KNOWN)}")
        inst, s = self.inst, self.system
        self.kind, self.qp = parse_backend(self.backend)
        if self.kind == "conic" and not self.rti:
            raise ValueError(f"backend {self.backend!r} is a single QP step: use it with 'nmpc_rti', "
                             "or 'casadi/sqpmethod+<qp>' for nmpc")
        self.N = int(o.get("N") or o.get("horizon") or inst.scenario.horizon)
        # exact for the interior-point NLP solvers (Gauss-Newton diverges far from the
        # reference, see the module docstring), Gauss-Newton for SQP/RTI (convex QPs)
        self.hessian = o.get("hessian", "exact" if self.kind in ("ipopt", "fatrop") else "gauss-newton")
        if self.hessian not in ("gauss-newton", "exact"):
            raise ValueError(f"hessian must be 'gauss-newton' or 'exact', got {self.hessian!r}")
        if self.kind == "fatrop":
            self.hessian = "exact"  # CasADi's fatrop interface takes no user Hessian
        if self.rti and self.hessian != "gauss-newton":
            raise ValueError("nmpc_rti uses the Gauss-Newton Hessian")
        self.warm = o.get("warm_start", "shift")
        if self.warm not in ("shift", "cold"):
            raise ValueError(f"warm_start must be 'shift' or 'cold', got {self.warm!r}")
        self.tol = profile_tol(self.settings)
        self.time_limit = o.get("time_limit")
        self.accept_tol = float(o.get("accept_tol", 1e-4))
        x_eq, u_eq = inst.trim
        model = o.get("model", "nonlinear")
        if model == "nonlinear":
            F = nonlinear_model(s, inst.dt, int(o.get("substeps", 1)))
        elif model == "linear":
            F = linear_model(s, x_eq, u_eq, inst.dt)
        else:
            raise ValueError(f"model must be 'nonlinear' or 'linear', got {model!r}")
        u_con = inst.actuators.input_constraints() if o.get("input_constraints", True) else None
        xb = inst.state_bounds if o.get("state_bounds", True) else None
        self.problem = NMPCProblem(F, self.N, inst.Q, inst.R, inst.Qf, u_con=u_con, x_bounds=xb,
                                   soft=o.get("soft", True), rho=float(o.get("rho", 1e4)),
                                   rho_quad=float(o.get("rho_quad", 0.0)),
                                   compiled=bool(o.get("compiled", False)))
        self.max_iter = o.get("max_iter")
        self.init_iterations = int(o.get("init_iterations", 1))
        self._make_solver(o.get("solver_options") or {})
        self._guess = None  # (k, w, lam_g, lam_x) of the last finite iterate (the next warm start)
        self._plan = None  # (k, U) of the last accepted plan

    def _make_solver(self, extra: dict) -> None:
        prob, tol = self.problem, self.tol
        qp_tol = min(1e-8, tol * 1e-2)
        common = {"print_time": False, "record_time": True, "error_on_fail": False}
        if self.kind == "ipopt":
            ip = {"print_level": 0, "sb": "yes", "tol": tol, "constr_viol_tol": tol,
                  "dual_inf_tol": tol, "compl_inf_tol": tol, "acceptable_tol": max(tol, 1e-6) * 100,
                  "max_iter": int(self.max_iter or 200), "linear_solver": "mumps",
                  "warm_start_init_point": "yes" if self.warm == "shift" else "no",
                  "warm_start_bound_push": 1e-9, "warm_start_mult_bound_push": 1e-9,
                  "warm_start_slack_bound_push": 1e-9, "bound_relax_factor": 0.0,
                  "mu_strategy": "adaptive", "mu_init": 1e-1 if self.warm == "cold" else 1e-3,
                  "hessian_approximation": "exact"}
            if self.time_limit:
                ip["max_wall_time"] = float(self.time_limit)
            opts = dict(common, ipopt=ip, jac_g=prob.jac_g_fn, hess_lag=prob.hess_lag(self.hessian, triu=True))
            plugin = "ipopt"
        elif self.kind == "fatrop":
            # expand: CasADi's AD of the NLP in SX rather than MX (measured 1.7x faster
            # derivatives, N=20); fatrop's own linear algebra is ~1 % of its time
            fo = {"print_level": 0, "tol": tol, "max_iter": int(self.max_iter or 200)}
            opts = dict(common, structure_detection="auto", equality=prob.equality, expand=True, fatrop=fo)
            # fatrop gets the primal guess only (no multipliers, no warm_start_init_point: see
            # the module docstring), so a warm start differs from a cold one only in its
            # barrier: a second instance starts a shifted guess at a small barrier and bound push
            if self.warm == "shift":
                wopts = dict(opts, fatrop=dict(fo, **FATROP_WARM))
                wopts.update(extra)
                self._solver_warm = ca.nlpsol("nmpc_fatrop_warm", "fatrop", prob.nlp, wopts)
            plugin = "fatrop"
        elif self.kind == "sqpmethod":
            qo = qp_options(self.qp, qp_tol, structure=hpipm_structure(prob) if self.qp == "hpipm" else None)
            opts = dict(common, qpsol=self.qp, qpsol_options=qo, tol_pr=tol, tol_du=tol,
                        max_iter=int(1 if self.rti else (self.max_iter or SQP_MAX_ITER)),
                        print_header=False, print_iteration=False, print_status=False,
                        jac_fg=prob.jac_fg_fn, hess_lag=prob.hess_lag(self.hessian, triu=False))
            # the line search on sqpmethod's L1 merit globalises Gauss-Newton: with full steps
            # it 2-cycles far from the reference (see the module docstring); the RTI step is a
            # full step by definition
            opts["max_iter_ls"] = 0 if self.rti else SQP_MAX_ITER_LS
            plugin = "sqpmethod"
        else:  # our own Gauss-Newton QP step (nmpc_rti)
            self._make_conic(qp_tol)
            return
        opts.update(extra)
        self.solver = ca.nlpsol(f"nmpc_{plugin}", plugin, prob.nlp, opts)
        self._solver_cold = self.solver

    def _make_conic(self, qp_tol: float) -> None:
        prob = self.problem
        self._H = ca.DM(ca.Sparsity.diag(prob.n_w), 0.0) + ca.sparsify(ca.DM(prob.H_gn))  # block pattern
        Hsp = self._H.sparsity()
        Jsp = prob.jac_fg_fn.sparsity_out(3)
        qo = qp_options(self.qp, qp_tol, structure=hpipm_structure(prob) if self.qp == "hpipm" else None)
        self.solver = ca.conic("nmpc_rti_qp", self.qp, {"h": Hsp, "a": Jsp}, qo)

    # ------------------------------------------------------------------ per step
    def _initial(self, k: int, x: np.ndarray, Xr, Ur):
        prob = self.problem
        if self.warm == "shift" and self._guess is not None:
            k0, w, lg, lx = self._guess
            for _ in range(max(0, k - k0)):  # one shift per step since that solution
                w, lg, lx = prob.shift(w, lg, lx)
            X, U, S = prob.unpack(w)
            X[0] = x
            return prob.pack(X, U, S if prob.ns else None), lg, lx, True
        return prob.initial_guess(x, Xr, Ur), np.zeros(prob.n_g), np.zeros(prob.n_w), False

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        t_start = time.perf_counter()
        prob = self.problem
        Xr, Ur = self.inst.ref_window(k, self.N + 1)
        Ur = Ur[: self.N]
        p = prob.params(x, Xr, Ur)
        w0, lg0, lx0, warm = self._initial(k, x, Xr, Ur)
        t_prep = time.perf_counter() - t_start
        try:
            if self.kind == "conic":
                sol, stats, n_it = self._rti_step(w0, p, lg0, lx0, iterations=self.init_iterations if not warm else 1)
            else:
                if self.kind == "fatrop":  # the instance for this start (self.solver: the last used)
                    self.solver = self._solver_warm if warm else self._solver_cold
                sol = self.solver(x0=w0, p=p, lbg=prob.lbg, ubg=prob.ubg, lbx=prob.lbx, ubx=prob.ubx,
                                  lam_g0=lg0, lam_x0=lx0)
                stats = self.solver.stats()
                n_it = stats.get("iter_count")
            error = None
        except Exception as exc:  # recorded, never raised
            sol, stats, n_it, error = None, {}, None, f"{type(exc).__name__}: {exc}"
        res = self._result(sol, stats, n_it, error, p, warm, t_prep)
        accepted = self._accept(res)
        if res.found and np.all(np.isfinite(res.y)) and np.all(np.isfinite(res.z_box)):
            # the next solve starts from this iterate even if it is not applied: an
            # unconverged (max_iter) iterate is a better guess than the last plan shifted
            # again, and later solves keep iterating on it (as an RTI scheme would)
            self._guess = (k, res.x, res.y, res.z_box)
        if accepted:
            _, U, _ = prob.unpack(res.x)
            self._plan = (k, U)
            u, fallback = U[0].copy(), None
        else:
            u, fallback = self._fallback(k, Ur)
        res.extra["accepted"] = accepted
        res.extra["fallback"] = fallback
        res.wall_time = time.perf_counter() - t_start
        info = {"fallback": fallback, "warm": warm, "max_slack": res.extra.get("max_slack", 0.0)}
        return ControlOutput(u=u, results=[res], info=info)

    def _rti_step(self, w, p, lam_g, lam_x, iterations: int = 1):
        """Gauss-Newton SQP step(s) with full steps: linearise at w, one QP, w += dw."""
        prob = self.problem
        n_done, st = 0, {}
        t_jac = t_qp = 0.0
        p0 = time.process_time()
        for _ in range(max(1, iterations)):
            t0 = time.perf_counter()
            f, grad, g, J = prob.jac_fg_fn(w, p)
            t1 = time.perf_counter()
            g = np.asarray(g).ravel()
            r = self.solver(h=self._H, g=grad, a=J, lba=prob.lbg - g, uba=prob.ubg - g,
                            lbx=prob.lbx - w, ubx=prob.ubx - w, x0=np.zeros(prob.n_w),
                            lam_a0=lam_g, lam_x0=lam_x)
            st = self.solver.stats()
            t2 = time.perf_counter()
            t_jac += t1 - t0
            t_qp += t2 - t1
            n_done += 1
            w = w + np.asarray(r["x"]).ravel()
            lam_g, lam_x = np.asarray(r["lam_a"]).ravel(), np.asarray(r["lam_x"]).ravel()
            if not st.get("success", False):
                break
        stats = {"return_status": st.get("return_status", ""), "success": bool(st.get("success", False)),
                 "unified_return_status": st.get("unified_return_status", ""),
                 "t_wall_total": t_jac + t_qp, "t_wall_jacobian": t_jac, "t_wall_QP": t_qp,
                 "t_proc_total": time.process_time() - p0,
                 "qp_iter_count": st.get("iter_count")}
        return {"x": w, "lam_g": lam_g, "lam_x": lam_x, "f": prob.cost(w, p)}, stats, n_done

    def _result(self, sol, stats, n_it, error, p, warm, t_prep) -> QPResult:
        prob = self.problem
        if sol is None:
            return QPResult(backend=self.backend, status=Status.ERROR, found=False, settings=self.settings,
                            message=error or "no solution", setup_time=t_prep,
                            extra={"warm": warm})
        w = np.asarray(sol["x"], float).ravel()
        lam_g = np.asarray(sol["lam_g"], float).ravel()
        lam_x = np.asarray(sol["lam_x"], float).ravel()
        limit = None if self.kind == "conic" else int(self.max_iter or (200 if self.kind in ("ipopt", "fatrop") else SQP_MAX_ITER))
        status = _status(stats, self.kind if self.kind != "conic" else "qp", self.rti, limit)
        found = bool(np.all(np.isfinite(w)))
        pr = du = gap = obj = float("nan")
        if found:
            try:
                pr, du, gap, obj = prob.kkt_residuals(w, p, lam_g, lam_x)
            except Exception:  # pragma: no cover - diagnostics must not end the loop
                pass
        elif status is Status.OPTIMAL:
            status = Status.ERROR
        solve_time = float(stats.get("t_wall_total", np.nan))
        if self.time_limit is not None and solve_time > self.time_limit and status is Status.OPTIMAL:
            status = Status.TIME_LIMIT
        extra: dict[str, Any] = {"return_status": stats.get("return_status"), "warm": warm,
                                 "max_slack": prob.max_slack(w) if found else float("nan")}
        its = stats.get("iterations")
        if isinstance(its, dict) and its.get("inf_pr"):
            extra["solver_inf_pr"] = float(its["inf_pr"][-1])
            extra["solver_inf_du"] = float(its["inf_du"][-1])
        for key in ("t_wall_QP", "t_wall_nlp_jac_fg", "t_wall_nlp_jac_g", "t_wall_nlp_hess_l",
                    "t_wall_jacobian", "qp_iter_count", "t_proc_total"):
            if key in stats:
                extra[key] = stats[key]
        if self.kind == "fatrop" and isinstance(stats.get("fatrop"), dict):
            extra["fatrop_time_total"] = stats["fatrop"].get("time_total")
        msg = str(stats.get("return_status", ""))
        if self.rti:
            msg = f"rti: one Gauss-Newton SQP step ({msg})" if msg else "rti: one Gauss-Newton SQP step"
        return QPResult(backend=self.backend, status=status, found=found, x=w, y=lam_g, z_box=lam_x,
                        objective=obj, iterations=None if n_it is None else int(n_it),
                        setup_time=t_prep, solve_time=solve_time, primal_residual=pr,
                        dual_residual=du, duality_gap=gap, settings=self.settings, message=msg,
                        extra=extra)

    def _accept(self, res: QPResult) -> bool:
        if not res.found:
            return False
        if res.status is Status.OPTIMAL:
            return True
        if res.status in (Status.INACCURATE, Status.MAX_ITER):  # a feasible iterate is still a plan
            return bool(res.primal_residual <= self.accept_tol)
        return False

    def _fallback(self, k: int, Ur: np.ndarray) -> tuple[np.ndarray, str]:
        if self._plan is not None:
            k0, U = self._plan
            if k - k0 < len(U):
                return U[k - k0].copy(), "shifted_plan"
        return Ur[0].copy(), "reference"


class NMPCRTIController(NMPCController):
    """Real-time iteration: one Gauss-Newton SQP step per control step, warm-started from
    the shifted previous iterate. Backends ``casadi/<qp>`` (our step: one Jacobian and
    one QP of CasADi's conic <qp>) or ``casadi/sqpmethod+<qp>`` (sqpmethod, max_iter=1,
    full step). Option ``init_iterations`` (1): full steps taken on the first, cold step."""

    name = "nmpc_rti"
    description = "nonlinear MPC by real-time iteration: one Gauss-Newton SQP step per control step"
    default_backend = "casadi/piqp"
    rti = True

    @staticmethod
    def supported_backends(installed: list[str]) -> list[str]:
        """One QP step of each working CasADi QP plugin, or one sqpmethod iteration."""
        plugins = _casadi_qp_plugins(installed)
        return [f"casadi/{p}" for p in plugins] + [f"casadi/sqpmethod+{p}" for p in plugins]

    def setup(self) -> None:
        super().setup()
        if self.kind not in ("conic", "sqpmethod"):
            raise ValueError(f"nmpc_rti needs 'casadi/<qp>' or 'casadi/sqpmethod+<qp>', got {self.backend!r}")
