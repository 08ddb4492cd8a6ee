r"""``sqp/<backend>``: a full SQP method on a :class:`solvers.nlp.ocp.MultipleShootingOCP`
whose every step is the stage-structured Gauss-Newton LQ step of ``rti/<backend>``
(:mod:`solvers.nlp.lq_step`), iterated to the NLP's tolerance.

Why: CasADi's sqpmethod hands the same Gauss-Newton QP to its conic plugin as one sparse
QP (t5.2-spiral, two quads, N = 50: 60 ms per iteration through piqp, 19 iterations median
on the approach); the LQ step takes it with the OCP's structure (a Riccati factorisation
screened against the rows, HPIPM's OCP interface) at about a sixth of that.

The method (the same globalisation as ``casadi/sqpmethod+<qp>``, so the two differ only
in how the step's QP is solved):

- step: the Gauss-Newton QP at the iterate (the cost's Hessian; the constraint curvature
  dropped), its multipliers the new multiplier estimates;
- merit: the exact l1 penalty ``f(w) + mu ||c(w)||_1`` over the rows and bounds, mu at least
  1.1 times the largest multiplier so far (the penalty is exact above |lambda|_inf);
- line search: Armijo backtracking (factor 0.8, at most ``SQP_MAX_ITER_LS`` = 5 backtracks, so
  a step is never below 0.33, as for sqpmethod: 30 backtracks stall on the Maratos-inflated
  merit) on the merit's directional derivative ``grad f'd - mu ||c(w)||_1``; the cost is
  quadratic, so ``grad f'd = (f(w + d) - f(w - d)) / 2`` exactly;
- termination: sqpmethod's test on the OCP's own KKT residuals
  (:meth:`MultipleShootingOCP.kkt_residuals`, the measure every NLP backend is verified by):
  the primal and the dual residual (unscaled inf-norms) within the profile's NLP tolerance;
  complementarity is the QPs' (each verified) and the session's verdict checks it at the
  profile's tolerance. The test takes the stage Jacobians the line search evaluated at the
  accepted point (no second evaluation); the session's verdict on the answer evaluates
  its own. Measured: a complementarity test at 1e-6 never passes on the Table
  5.2 approach, where slack multipliers near rho = 1e4 turn the QP's 1e-10 position error
  into 1.4e-6. Or ``max_iter`` (default ``SQP_MAX_ITER`` = 50) iterations, or the time limit;
- every step's QP is judged by the inner session (the solver's status and its residuals
  within the profile's tolerance); a QP that fails ends the solve with its status.

The stage functions at an accepted trial point are the next linearisation (one mapped
Jacobian call per trial point). Timing (``extra``): ``t_wall_jacobian``, ``t_wall_lq``,
``t_wall_QP`` summed over the iterations, ``t_wall_total`` (without the step QPs'
judging, ``verify_time``: the suite's); ``qp_iter_count`` the QP iterations summed,
``n_backtracks``.
"""
from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from ..types import Profile, Status, get_profile
from .casadi_nlp import SQP_MAX_ITER, SQP_MAX_ITER_LS, NLPWarmStart, profile_tol
from .lq_step import LQStepBackend, inner_backends
from .ocp import OCPProblem

__all__ = ["LQSQPBackend", "backends"]

PREFIX = "sqp/"
ARMIJO = 1e-4
BACKTRACK = 0.8


def backends() -> dict[str, Callable]:
    """``sqp/<name>`` for every backend that can take the LQ step (``rti/<name>``)."""
    return {PREFIX + name: LQSQPBackend for name in inner_backends()}


class LQSQPBackend(LQStepBackend):
    """Gauss-Newton SQP to convergence through the LQ/QP backend ``name[len("sqp/"):]`` (see
    the module docstring). Options: ``hessian`` (only "gauss-newton"), ``max_iter``;
    ``solver_options`` are refused (the inner backend runs at the profile's options)."""

    kind = "sqp"
    prefix = PREFIX

    @staticmethod
    def takes_rti_steps(name: str) -> bool:
        """No: its RTI step is ``rti/<backend>``'s (listed once, under that name)."""
        return False

    @staticmethod
    def solves_to_convergence(name: str) -> bool:
        """Yes: a full SQP method (nmpc lists it among the NLP solvers)."""
        return True

    def _check_options(self, name: str, profile: Profile, max_iter: int | None,
                       solver_options: dict | None) -> Profile:
        """The iteration limit and the NLP tolerance. The step's QP is asked for the NLP
        tolerance / 100 (at most 1e-8, as sqpmethod's QP plugins: a QP's dual residual is
        the next iterate's, so at the profile's own 1e-3 the iterations stall at the QP's
        accuracy) and judged at the caller's profile (same name and tol)."""
        if solver_options:
            raise ValueError(f"{name}: no solver_options (the inner QP backend runs at the profile's options)")
        if max_iter is not None and (isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1):
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.iteration_limit = int(max_iter) if max_iter is not None else SQP_MAX_ITER
        self.tol = profile_tol(profile)
        prof = get_profile(profile)
        self.qp_tol = prof.tol
        return Profile(prof.name, tol=prof.tol, eps_abs=self.tol * 1e-1, eps_rel=0.0,
                       max_iter=prof.max_iter)

    def solve(self, problem: OCPProblem, warm: Any) -> tuple[dict | None, dict, str | None]:
        """(solution, stats, error) of the NLP solved from ``warm`` (None: the OCP's rollout)."""
        ocp, p = problem.ocp, problem.p
        self.setup(ocp)
        t0 = time.perf_counter()
        if warm is None:
            from .casadi_nlp import _x0_ref

            warm = NLPWarmStart(ocp.initial_guess(*_x0_ref(problem)))
        w = np.asarray(warm.x, float).copy()
        lam_g = np.zeros(ocp.n_g) if warm.lam_g is None else np.asarray(warm.lam_g, float).copy()
        lam_x = np.zeros(ocp.n_w) if warm.lam_x is None else np.asarray(warm.lam_x, float).copy()
        tot = {"t_wall_jacobian": 0.0, "t_wall_lq": 0.0, "t_wall_QP": 0.0, "qp_iter_count": 0, "verify_time": 0.0}
        mu, n_bt, status, message, f = 0.0, 0, Status.MAX_ITER, "", float("nan")
        try:
            ta = time.perf_counter()
            ev = self.evaluate(*ocp.unpack(w)[:2])
            tot["t_wall_jacobian"] += time.perf_counter() - ta
            f0, v0 = ocp.cost(w, p), ocp.violation(w, ocp.constraint_values(w, p, ev[0], ev[2]))
            it = 0
            for it in range(1, self.iteration_limit + 1):
                sol, st, err = self.gauss_newton_step(problem, NLPWarmStart(w), evals=ev)
                for key in ("t_wall_lq", "t_wall_QP", "verify_time"):  # verify_time: the step QPs' judging
                    tot[key] += float(st.get(key, 0.0) or 0.0)
                tot["qp_iter_count"] += int(st.get("qp_iter_count") or 0)
                if sol is None or not self._qp_verified(st):
                    claimed = st.get("status")  # a claimed optimum that failed verification: an error
                    status = claimed if claimed not in (None, Status.OPTIMAL) else Status.ERROR
                    message = f"iteration {it}: the step's QP failed ({err or st.get('return_status', '')})"
                    break
                d = sol["x"] - w
                mu = max(mu, 1.1 * max(np.max(np.abs(sol["lam_g"]), initial=0.0),
                                       np.max(np.abs(sol["lam_x"]), initial=0.0)))
                f_full = ocp.cost(sol["x"], p)
                slope = 0.5 * (f_full - ocp.cost(w - d, p)) - mu * v0
                alpha = 1.0
                for ls in range(SQP_MAX_ITER_LS + 1):
                    wt = sol["x"] if ls == 0 else w + alpha * d
                    ta = time.perf_counter()
                    evt = self.evaluate(*ocp.unpack(wt)[:2])
                    tot["t_wall_jacobian"] += time.perf_counter() - ta
                    ft = f_full if ls == 0 else ocp.cost(wt, p)
                    vt = ocp.violation(wt, ocp.constraint_values(wt, p, evt[0], evt[2]))
                    if ft + mu * vt <= f0 + mu * v0 + ARMIJO * alpha * slope or ls == SQP_MAX_ITER_LS:
                        break
                    alpha *= BACKTRACK
                    n_bt += 1
                w, ev, f0, v0 = wt, evt, ft, vt  # the accepted point's stage values and merit terms
                lam_g += alpha * (sol["lam_g"] - lam_g)
                lam_x += alpha * (sol["lam_x"] - lam_x)
                pr, du, gap, f = ocp.kkt_residuals(w, p, lam_g, lam_x, evals=ev)  # ev: at w already
                if pr <= self.tol and du <= self.tol:  # sqpmethod's test (tol_pr, tol_du)
                    status = Status.OPTIMAL
                    break
                if self.time_limit is not None and time.perf_counter() - t0 > self.time_limit:
                    status, message = Status.TIME_LIMIT, f"time limit after {it} iterations"
                    break
            else:
                message = f"max_iter ({self.iteration_limit}) reached"
        except Exception as exc:  # recorded, never raised
            return None, {}, f"{type(exc).__name__}: {exc}"
        stats = dict(tot, status=status, success=status is Status.OPTIMAL, iter_count=it,
                     return_status=message or f"converged in {it} iterations", n_backtracks=n_bt,
                     t_wall_total=time.perf_counter() - t0 - tot["verify_time"])  # the step QPs' judging apart
        return {"x": w, "lam_g": lam_g, "lam_x": lam_x, "f": f}, stats, None

    def _qp_verified(self, stats: dict) -> bool:
        """The step's QP claimed an optimum and its residuals are within the profile's."""
        res = stats.get("qp_residuals", (np.nan,) * 3)
        return stats.get("status") is Status.OPTIMAL and bool(np.all(np.asarray(res) <= self.qp_tol))
