"""CasADi's NLP solvers as a backend family of the solver layer: ``casadi/ipopt``,
``casadi/fatrop`` and ``casadi/sqpmethod+<qp>``, on :class:`solvers.nlp.ocp.MultipleShootingOCP`
problems, plus the real-time-iteration step (one Gauss-Newton SQP step, one QP of the
``<qp>`` conic) of the sqpmethod backends.

A session (:class:`NLPSession`, from ``solvers.open_session``) builds one solver per OCP
(``setup``, timed by the caller: code generation and compilation happen there) and solves
instances (:class:`solvers.nlp.ocp.OCPProblem`) warm-started from a previous result.
Every solve returns a :class:`solvers.types.QPResult`: ``x`` the NLP primal, ``y`` lam_g,
``z_box`` lam_x (CasADi's signs), ``status`` normalised from the solver's return status,
the residuals computed by the OCP the same way for every backend (unscaled: max
constraint violation, inf-norm of the Lagrangian's gradient, max complementarity), so
``result.success(settings)`` is the verdict. An RTI step's result is its QP's: the QP's
own residuals (``primal/dual_residual``, ``duality_gap``) certify that the step is the
exact Gauss-Newton step; the NLP's constraint violation after the step is
``ocp.primal_residual(res.x, p)`` (the nmpc_rti controller records it per step as a
deferred diagnostic, ``nlp_primal_residual``, outside its timed step).

Accuracy profiles map to one NLP tolerance for every backend ("default" and "mid" 1e-6,
"low" 1e-3, "high" 1e-9): IPOPT's tol, constr_viol_tol, dual_inf_tol, compl_inf_tol;
sqpmethod's tol_pr, tol_du; fatrop's tol; the QP subproblems at tol / 100 (at most 1e-8).
Time limits: IPOPT's max_wall_time; every backend reports a solve that overran the
limit as ``time_limit`` (sqpmethod and fatrop have no time-limit option, so theirs is a
verdict after the fact; hard limits come from the harness' worker process).

Why each backend's options are what they are, with the measurements behind them (and why
``casadi/fatrop``, ``casadi/sqpmethod+osqp`` and ``+qpoases`` do not finish the Table 5.2
NMPC loops): docs/nlp.md.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import casadi as ca
import numpy as np

from ..types import Profile, QPResult, Status, all_finite, get_profile
from .accuracy import kkt_measures
from .conic_options import QP_PLUGINS, VIA_NLPSOL, conic_plugin, ipopt_options, qp_options
from .ocp import MultipleShootingOCP, OCPProblem

__all__ = ["FATROP_WARM", "NLPBackend", "NLPSession", "NLPWarmStart", "SQP_MAX_ITER", "SQP_MAX_ITER_LS",
           "backends", "parse", "profile_tol"]

NLP_TOL = {"default": 1e-6}  # profiles without eps_abs: the suite's explicit NLP default
SQP_MAX_ITER = 50
SQP_MAX_ITER_LS = 5
IPOPT_MAX_ITER = 200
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


def parse(name: str) -> tuple[str, str | None]:
    """("ipopt" | "fatrop" | "sqpmethod", qp plugin or None) of a backend name."""
    rest = name[len("casadi/"):] if isinstance(name, str) and name.startswith("casadi/") else None
    if rest in ("ipopt", "fatrop"):
        return rest, None
    if rest is not None and rest.startswith("sqpmethod+"):
        qp = rest[len("sqpmethod+"):]
        if qp in QP_PLUGINS:
            return "sqpmethod", qp
        raise ValueError(f"unknown QP plugin {qp!r} in {name!r}; choose one of {', '.join(QP_PLUGINS)}")
    raise ValueError(f"unknown NLP backend {name!r}: expected 'casadi/ipopt', 'casadi/fatrop' or "
                     f"'casadi/sqpmethod+<qp>' with <qp> one of {', '.join(QP_PLUGINS)}")


def backends() -> dict[str, Callable]:
    """The NLP backends this CasADi build provides."""
    out: dict[str, Callable] = {}
    for solver in ("ipopt", "fatrop"):
        if ca.has_nlpsol(solver):
            out[f"casadi/{solver}"] = NLPBackend
    if ca.has_nlpsol("sqpmethod"):
        out.update({f"casadi/sqpmethod+{qp}": NLPBackend for qp in QP_PLUGINS
                    if ca.has_conic(conic_plugin(qp)) and (qp not in VIA_NLPSOL or ca.has_nlpsol(qp))})
    return out


def profile_tol(settings: str | Profile) -> float:
    """The NLP tolerance of an accuracy profile (one value for every backend)."""
    prof = get_profile(settings)
    return NLP_TOL.get(prof.name, 1e-6) if prof.eps_abs is None else float(prof.eps_abs)


@dataclass
class NLPWarmStart:
    """A primal-dual initial guess in CasADi's conventions (lam_g, lam_x may be None: zeros)."""

    x: np.ndarray
    lam_g: np.ndarray | None = None
    lam_x: np.ndarray | None = None


def _status(stats: dict, kind: str, max_iter: int | None) -> Status:
    if isinstance(stats.get("status"), Status):  # a backend that maps its own codes (acados)
        return stats["status"]
    rs = str(stats.get("return_status", ""))
    n_it = int(stats.get("iter_count", 0) or 0)
    if kind == "ipopt" and rs in _IPOPT_STATUS:
        return _IPOPT_STATUS[rs]
    if stats.get("success", False):
        return Status.OPTIMAL
    if rs == "Search_Direction_Becomes_Too_Small":  # stalled at a point: flagged
        return Status.INACCURATE
    if rs == "Maximum_Iterations_Exceeded":
        return Status.MAX_ITER
    if "time" in rs.lower():
        return Status.TIME_LIMIT
    if "infeasib" in rs.lower():
        return Status.INFEASIBLE
    if max_iter is not None and n_it >= max_iter:  # fatrop reports its limit as a number only
        return Status.MAX_ITER
    return _UNIFIED_STATUS.get(str(stats.get("unified_return_status", "")), Status.ERROR)


class NLPBackend:
    """One CasADi NLP solver (and, for sqpmethod, its RTI step) for the OCPs of one session.

    Options: ``hessian`` ("exact" | "gauss-newton"; default exact for ipopt/fatrop,
    Gauss-Newton for sqpmethod; fatrop is always exact), ``max_iter`` (default per solver),
    ``solver_options`` (a dict merged into the nlpsol options).
    """

    accepts = "nlp"

    @staticmethod
    def takes_rti_steps(name: str) -> bool:
        """Whether backend ``name`` takes real-time iterations (``rti_step``): sqpmethod,
        whose QP solver takes the Gauss-Newton step."""
        return parse(name)[0] == "sqpmethod"

    @staticmethod
    def solves_to_convergence(name: str) -> bool:
        """Every CasADi NLP backend solves an OCP to convergence."""
        return True

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None, *,
                 hessian: str | None = None, max_iter: int | None = None,
                 solver_options: dict | None = None) -> None:
        self.name, self.profile, self.time_limit = name, profile, time_limit
        self.kind, self.qp = parse(name)
        self.hessian = hessian or ("exact" if self.kind in ("ipopt", "fatrop") else "gauss-newton")
        if self.hessian not in ("exact", "gauss-newton"):
            raise ValueError(f"hessian must be 'exact' or 'gauss-newton', got {self.hessian!r}")
        if self.kind == "fatrop" and self.hessian != "exact":
            raise ValueError("casadi/fatrop takes no user Hessian: it always uses the exact one")
        if max_iter is not None and (isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1):
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.max_iter = int(max_iter) if max_iter is not None else None
        self.extra = dict(solver_options or {})
        self.tol = profile_tol(profile)
        self._ocp: MultipleShootingOCP | None = None
        self._solvers: dict[str, Any] = {}

    @property
    def iteration_limit(self) -> int:
        """The solver's iteration limit: ``max_iter`` if given, else the method's default."""
        return self.max_iter or (SQP_MAX_ITER if self.kind == "sqpmethod" else IPOPT_MAX_ITER)

    # ------------------------------------------------------------------ setup
    def setup(self, ocp: MultipleShootingOCP) -> None:
        """Build the solver(s) for ``ocp`` (compiles its stage functions on first use)."""
        if self._ocp is ocp:
            return
        self._ocp, self._solvers = ocp, {}
        tol = self.tol
        common = {"print_time": False, "record_time": True, "error_on_fail": False}
        if self.kind == "ipopt":
            ip = dict(ipopt_options(tol, self.iteration_limit), acceptable_tol=max(tol, 1e-6) * 100,
                      warm_start_bound_push=1e-9, warm_start_mult_bound_push=1e-9,
                      warm_start_slack_bound_push=1e-9, hessian_approximation="exact")
            if self.time_limit:
                ip["max_wall_time"] = float(self.time_limit)
            base = dict(common, jac_g=ocp.jac_g_fn, hess_lag=ocp.hess_lag(self.hessian, triu=True))
            for mode, extra in (("cold", {"warm_start_init_point": "no", "mu_init": 1e-1}),
                                ("warm", {"warm_start_init_point": "yes", "mu_init": 1e-3})):
                opts = dict(base, ipopt=dict(ip, **extra))
                opts.update(self.extra)
                self._solvers[mode] = ca.nlpsol(f"ocp_ipopt_{mode}", "ipopt", ocp.nlp, opts)
        elif self.kind == "fatrop":
            fo = {"print_level": 0, "tol": tol, "max_iter": self.iteration_limit}
            base = dict(common, structure_detection="auto", equality=ocp.equality)
            nlp = ocp.nlp_ad()
            for mode, f_opts in (("cold", fo), ("warm", dict(fo, **FATROP_WARM))):
                opts = dict(base, fatrop=f_opts)
                opts.update(self.extra)
                self._solvers[mode] = ca.nlpsol(f"ocp_fatrop_{mode}", "fatrop", nlp, opts)
        else:
            qo = qp_options(self.qp, self.qp_tol, gap_tol=tol,
                            structure=ocp.hpipm_structure() if self.qp == "hpipm" else None)
            opts = dict(common, qpsol=conic_plugin(self.qp), qpsol_options=qo, tol_pr=tol, tol_du=tol,
                        max_iter=self.iteration_limit, max_iter_ls=SQP_MAX_ITER_LS,
                        print_header=False, print_iteration=False, print_status=False,
                        jac_fg=ocp.jac_fg_fn, hess_lag=ocp.hess_lag(self.hessian, triu=False))
            opts.update(self.extra)
            solver = ca.nlpsol("ocp_sqpmethod", "sqpmethod", ocp.nlp, opts)
            self._solvers = {"cold": solver, "warm": solver}

    @property
    def qp_tol(self) -> float:
        """The QP subproblems' tolerance: the NLP's / 100, at most 1e-8."""
        return min(1e-8, self.tol * 1e-2)

    @property
    def step_qp(self) -> str:
        """The QP plugin of the Gauss-Newton steps (the RTI step, the initial plan): the
        sqpmethod backend's own, else hpipm where CasADi has it, else piqp."""
        if self.qp is not None:
            return self.qp
        return "hpipm" if ca.has_conic("hpipm") else "piqp"

    def _qp_setup(self, ocp: MultipleShootingOCP) -> Any:
        if self._ocp is not ocp:
            self.setup(ocp)
        if "qp" not in self._solvers:
            H = ocp.cost_hessian_dm()
            qp = self.step_qp
            # (the gap at the QP tolerance: a Gauss-Newton step's answer is applied as it is)
            qo = qp_options(qp, self.qp_tol, structure=ocp.hpipm_structure() if qp == "hpipm" else None)
            self._solvers["qp"] = ca.conic("ocp_gn_qp", conic_plugin(qp), {"h": H.sparsity(), "a": ocp.jac_fg_fn.sparsity_out(3)}, qo)
            self._H = H
        return self._solvers["qp"]

    # ------------------------------------------------------------------ solves
    def solve(self, problem: OCPProblem, warm: NLPWarmStart | None) -> tuple[dict | None, dict, str | None]:
        """(solution, stats, error) of one NLP solve from ``warm`` (None: a cold start)."""
        ocp = problem.ocp
        self.setup(ocp)
        if warm is None:
            w0, lg0, lx0 = ocp.initial_guess(*_x0_ref(problem)), np.zeros(ocp.n_g), np.zeros(ocp.n_w)
        else:
            w0 = warm.x
            lg0 = np.zeros(ocp.n_g) if warm.lam_g is None else warm.lam_g
            lx0 = np.zeros(ocp.n_w) if warm.lam_x is None else warm.lam_x
        # a primal-dual warm start (a previous solution) gets the warm instance; a primal guess
        # alone (an initial plan) starts cold: an interior point needs its multipliers
        solver = self._solvers["warm" if warm is not None and warm.lam_g is not None else "cold"]
        try:
            sol = solver(x0=w0, p=problem.p, lbg=ocp.lbg, ubg=ocp.ubg, lbx=ocp.lbx, ubx=ocp.ubx,
                         lam_g0=lg0, lam_x0=lx0)
            return sol, solver.stats(), None
        except Exception as exc:  # recorded, never raised
            return None, {}, f"{type(exc).__name__}: {exc}"

    def rti_step(self, problem: OCPProblem, warm: NLPWarmStart) -> tuple[dict | None, dict, str | None]:
        """One Gauss-Newton SQP step with a full step: linearise at ``warm.x``, one QP, x += dx
        (the Hessian: the cost's, whatever ``hessian`` the NLP solves use)."""
        if self.kind != "sqpmethod":
            raise ValueError(f"the RTI step needs a 'casadi/sqpmethod+<qp>' backend, got {self.name!r}")
        if self.hessian != "gauss-newton":
            raise ValueError("the RTI step uses the Gauss-Newton Hessian")
        return self.gauss_newton_step(problem, warm)

    def gauss_newton_step(self, problem: OCPProblem, warm: NLPWarmStart) -> tuple[dict | None, dict, str | None]:
        """(solution, stats, error) of one full Gauss-Newton SQP step from ``warm.x`` with the
        QP plugin ``step_qp``; the stats hold the QP's residuals (``qp_residuals``)."""
        ocp = problem.ocp
        qp = self._qp_setup(ocp)
        w = np.asarray(warm.x, float)
        lam_g = np.zeros(ocp.n_g) if warm.lam_g is None else warm.lam_g
        lam_x = np.zeros(ocp.n_w) if warm.lam_x is None else warm.lam_x
        try:
            t0 = time.perf_counter()
            f, grad, g, J = ocp.jac_fg_fn(w, problem.p)
            t1 = time.perf_counter()
            g = np.asarray(g).ravel()
            lba, uba, lbx, ubx = ocp.lbg - g, ocp.ubg - g, ocp.lbx - w, ocp.ubx - w
            r = qp(h=self._H, g=grad, a=J, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=np.zeros(ocp.n_w),
                   lam_a0=lam_g, lam_x0=lam_x)
            t2 = time.perf_counter()
            st = qp.stats()
            d, la, lx = (np.asarray(r[k], float).ravel() for k in ("x", "lam_a", "lam_x"))
            Hd = ca.mtimes(self._H, ca.DM(d))
            Ad = np.asarray(ca.mtimes(J, ca.DM(d)), float).ravel()
            grad_lag = np.asarray(Hd + grad + ca.mtimes(J.T, ca.DM(la)), float).ravel() + lx
            qp_res = kkt_measures(d, Ad, grad_lag, la, lx, lba, uba, lbx, ubx)
            qp_obj = float(0.5 * d @ np.asarray(Hd).ravel() + np.asarray(grad).ravel() @ d)
            t3 = time.perf_counter()
        except Exception as exc:
            return None, {}, f"{type(exc).__name__}: {exc}"
        stats = {"return_status": st.get("return_status", ""), "success": bool(st.get("success", False)),
                 "unified_return_status": st.get("unified_return_status", ""), "iter_count": 1,
                 "t_wall_total": t2 - t0, "t_wall_jacobian": t1 - t0, "t_wall_QP": t2 - t1,
                 "qp_iter_count": st.get("iter_count"), "qp_residuals": qp_res, "qp_objective": qp_obj,
                 "verify_time": t3 - t2}
        return {"x": w + d, "lam_g": la, "lam_x": lx, "f": f}, stats, None

    def close(self) -> None:
        """Drop the built solvers (the next ``setup`` builds them again)."""
        self._solvers, self._ocp = {}, None


def _x0_ref(problem: OCPProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x0, X_ref, U_ref) back from a parameter vector."""
    ocp, p = problem.ocp, problem.p
    nx, nu, N = ocp.nx, ocp.nu, ocp.N
    return p[:nx], p[nx:nx + (N + 1) * nx].reshape(N + 1, nx), p[nx + (N + 1) * nx:].reshape(N, nu)


class NLPSession:
    """Solves OCP instances with one NLP backend at one accuracy profile (the NLP
    counterpart of ``solvers.backends.Session``): statuses, residuals and timings the same
    way for every backend, results as :class:`QPResult`."""

    def __init__(self, name: str, factory: Callable, profile: Profile, time_limit: float | None,
                 options: dict | None = None) -> None:
        self.name, self.profile, self.time_limit = name, profile, time_limit
        self.backend: NLPBackend = factory(name, profile, time_limit, **(options or {}))
        self.warm_starts = True
        self.setup_time = 0.0

    def setup(self, ocp: MultipleShootingOCP, *, steps: bool = False) -> float:
        """Build the solver for ``ocp`` now (code generation and compilation included, so that
        the caller's setup time holds them), with ``steps`` also the QP of the Gauss-Newton
        steps (RTI, initial plan); returns the seconds it took."""
        t0 = time.perf_counter()
        self.backend.setup(ocp)
        if steps:
            self.backend._qp_setup(ocp)
        self.setup_time = time.perf_counter() - t0
        return self.setup_time

    def solve(self, problem: OCPProblem, warm_start: Any = None, *,
              reference: QPResult | float | None = None) -> QPResult:
        """Solve ``problem`` to convergence from ``warm_start`` (a QPResult or NLPWarmStart
        of the same OCP, or a primal vector; None: the OCP's rollout guess). ``reference``
        (a result or an objective value) fills ``cost_error``."""
        t0 = time.perf_counter()
        warm = _as_warm(warm_start)
        sol, stats, error = self.backend.solve(problem, warm)
        res = self._result(problem, sol, stats, error, rti=False)
        res.extra["warm"] = warm is not None and warm.lam_g is not None
        if reference is not None and np.isfinite(res.objective):
            f_ref = reference.objective if isinstance(reference, QPResult) else float(reference)
            res.cost_error = abs(res.objective - f_ref) / max(1.0, abs(f_ref))
        res.wall_time = time.perf_counter() - t0 - res.verify_time  # the judging apart, as a QP session's
        return res

    def rti_step(self, problem: OCPProblem, warm_start: Any) -> QPResult:
        """One real-time iteration from ``warm_start`` (the shifted previous iterate)."""
        return self._step(problem, warm_start, self.backend.rti_step)

    def initial_plan(self, problem: OCPProblem) -> QPResult:
        """A cheap cold-start plan: one Gauss-Newton QP step from the reference (x_0 the
        initial state, then the reference states and inputs): the linear MPC plan along the
        reference, with the rows and soft bounds of the OCP. Verified like an RTI step."""
        x0, X_ref, U_ref = _x0_ref(problem)
        w = problem.ocp.initial_guess(x0, X_ref, U_ref, "reference")
        return self._step(problem, NLPWarmStart(w), self.backend.gauss_newton_step)

    def _step(self, problem: OCPProblem, warm_start: Any, step: Callable) -> QPResult:
        t0 = time.perf_counter()
        warm = _as_warm(warm_start)
        if warm is None:
            raise ValueError("a Gauss-Newton step needs a linearisation point: pass the previous "
                             "(shifted) iterate or an initial guess as warm_start")
        sol, stats, error = step(problem, warm)
        res = self._result(problem, sol, stats, error, rti=True)
        res.wall_time = time.perf_counter() - t0 - res.verify_time
        return res

    def _result(self, problem: OCPProblem, sol, stats, error, rti: bool) -> QPResult:
        ocp, b = problem.ocp, self.backend
        name, settings = self.name, self.profile.name
        if sol is None:
            return QPResult(backend=name, status=Status.ERROR, found=False, settings=settings,
                            message=error or "no solution", extra={})
        w = np.asarray(sol["x"], float).ravel()
        lam_g = np.asarray(sol["lam_g"], float).ravel()
        lam_x = np.asarray(sol["lam_x"], float).ravel()
        found = all_finite(w)
        if rti:
            status = Status.OPTIMAL if stats.get("success") else _status(stats, "qp", None)
        else:
            status = _status(stats, b.kind, b.iteration_limit)
        extra: dict[str, Any] = {"return_status": stats.get("return_status"),
                                 "max_slack": ocp.max_slack(w) if found else float("nan")}
        pr = du = gap = float("nan")
        obj = float("nan")
        t_judge = time.perf_counter()
        if found:
            try:
                if rti:
                    pr, du, gap = stats["qp_residuals"]
                    obj = ocp.cost(w, problem.p)
                    extra["qp_objective"] = stats["qp_objective"]
                else:
                    pr, du, gap, obj = ocp.kkt_residuals(w, problem.p, lam_g, lam_x)
            except Exception as exc:  # pragma: no cover - diagnostics must not end a loop
                extra["residual_error"] = f"{type(exc).__name__}: {exc}"
        elif status is Status.OPTIMAL:
            status = Status.ERROR
        verify_time = time.perf_counter() - t_judge + float(stats.get("verify_time", 0.0) or 0.0)
        solve_time = float(stats.get("t_wall_total", np.nan))
        if self.time_limit is not None and solve_time > self.time_limit and status is Status.OPTIMAL:
            status = Status.TIME_LIMIT
        its = stats.get("iterations")
        if isinstance(its, dict) and its.get("inf_pr"):
            extra["solver_inf_pr"] = float(its["inf_pr"][-1])
            extra["solver_inf_du"] = float(its["inf_du"][-1])
        for key in ("t_wall_QP", "t_wall_nlp_jac_fg", "t_wall_nlp_jac_g", "t_wall_nlp_hess_l",
                    "t_wall_jacobian", "t_wall_lq", "qp_wall", "qp_path", "qp_iter_count", "qp_warm_start",
                    "t_proc_total"):
            if key in stats:
                extra[key] = stats[key]
        if isinstance(stats.get("fatrop"), dict):
            extra["fatrop_time_total"] = stats["fatrop"].get("time_total")
        msg = str(stats.get("return_status", ""))
        if rti:
            msg = f"rti: one Gauss-Newton SQP step ({msg})" if msg else "rti: one Gauss-Newton SQP step"
        n_it = stats.get("iter_count")
        return QPResult(backend=name, status=status, found=found, x=w, y=lam_g, z_box=lam_x,
                        objective=obj, iterations=None if n_it is None else int(n_it),
                        setup_time=0.0, solve_time=solve_time, verify_time=verify_time, primal_residual=pr,
                        dual_residual=du, duality_gap=gap, settings=settings, message=msg, extra=extra)

    def close(self) -> None:
        """Release the backend's solvers."""
        self.backend.close()

    def __enter__(self) -> "NLPSession":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _as_warm(w: Any) -> NLPWarmStart | None:
    if w is None or isinstance(w, NLPWarmStart):
        return w
    if isinstance(w, QPResult):
        if w.x is None or not all_finite(w.x):
            return None
        return NLPWarmStart(w.x, w.y, w.z_box)
    if isinstance(w, np.ndarray):
        return NLPWarmStart(w)
    raise TypeError(f"warm_start must be a QPResult, NLPWarmStart, a primal vector or None, got {type(w).__name__}")
