"""Nonlinear MPC (thesis section 5.3) and its real-time-iteration variant, on the NLP
backends of the solver layer (:mod:`solvers.nlp.casadi_nlp`).

``nmpc`` solves the multiple-shooting OCP of :func:`problems.nmpc_problem.nmpc_ocp` (RK4
of the nonlinear plant, eq. 5.2's cost with the scenario's Q, R, Qf, per-rotor thrust
limits, the scenario's state bounds soft or hard) to convergence every control step,
warm-started from the shifted previous iterate (primal and multipliers), through any NLP
backend that solves to convergence: ``sqp/<qp or lq backend>`` (a Gauss-Newton SQP on the
stage-structured LQ step, :mod:`solvers.nlp.lq_sqp`; the default ``sqp/riccati+piqp``),
``casadi/ipopt``, ``casadi/fatrop``, ``casadi/sqpmethod+<qp>``, ``acados/sqp``. ``nmpc_rti``
takes one Gauss-Newton SQP step per control step (real-time iteration, Diehl et al.): one
linearisation and one QP, through any backend that takes real-time iterations: ``rti/<qp or
lq backend>`` (the step as a stage-structured LQ problem, :mod:`solvers.nlp.lq_step`; the
default ``rti/riccati+piqp``), ``casadi/sqpmethod+<qp>`` (CasADi's conic on the NLP's sparse
Jacobian) or ``acados/sqp_rti``.

The first solve, from the scenario's start (Table 5.2: 2.5 m from the reference), starts
from a cheap plan (``initial_guess`` "plan", the default): one Gauss-Newton QP step from
the reference (x_0 the measured state), i.e. the linear MPC plan along the reference with
the rotor rows and soft bounds, verified by its QP residuals; its time counts in the first
step's solve time. Measured alternatives: the reference inputs rolled out ("rollout")
leave the formation hovering where it is, the reference states ("reference") leave
2.5 m shooting gaps, and a rollout under the trim LQR with the rotors clipped diverged
within the 1 s horizon (the saturated LQR diverges on the plant from this start too).

Cable tension (option ``cable_tension``, on by default; a reading beyond the thesis, which
poses no such constraint): without it every NMPC variant on Table 5.2 (N = 50) left the
model's domain around step 20-32 of the approach (``problems.domain``: a cable goes slack):
the plans cut both quads' thrust to zero to brake, which the rigid-link model allows and a
cable does not. The OCP therefore keeps each cable's predicted tension (the quad's Newton
law, ``PayloadSystem.f_tensions``) above ``tension_floor`` (default 0.1) times its trim
tension at stages 0..N-1; the margin covers the sampling (the plant is checked at every
step's end state) and Table 5.2's model mismatch.

Why Gauss-Newton fails far from the reference (measured on t5.2-spiral, N = 50, first
step): the plan cannot reach the reference within the 1 s horizon (rotors saturate), the
costates (the multipliers of the gap rows) reach 1e3-1e4, and the constraint curvature
sum_k lam_k' F''(x_k, u_k) that Gauss-Newton drops dominates the Hessian: full
Gauss-Newton steps 2-cycle, IPOPT with the Gauss-Newton Hessian hits max_iter on the first
three steps. The exact Hessian converges, and sqpmethod's line search (5 backtracks)
globalises Gauss-Newton (see :mod:`solvers.nlp.casadi_nlp`).

Verdict and fallback: a solve is applied only if ``self.accept(result)`` (the solver
claimed an optimum and the residuals, computed the same way for every backend, are
within the profile's tolerance; for an RTI step, its QP's). Any other answer is a failed
solve: the last accepted plan is applied, shifted by the steps since (past its end, the
reference input), and recorded (``info["fallback"]`` "shifted_plan" or "reference",
``info["status"]`` the solver's status). The next solve still starts from the latest
finite iterate, applied or not (an unconverged iterate is a better guess than the old
plan shifted again, and later solves keep iterating on it, as an RTI scheme does).
"""
from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np

from problems.controllers.base import ControlOutput, Controller
from problems.controllers.options import Option
from problems.nmpc_problem import nmpc_ocp
from solvers.nlp.casadi_nlp import NLPWarmStart
from solvers.types import QPResult, all_finite


def _soft(value: Any) -> None:
    if isinstance(value, list) and not all(isinstance(v, bool) for v in value):
        raise ValueError("a soft mask must be a list of true/false, one per state")


NMPC_SCHEMA: dict[str, Option] = {
    "hessian": Option(str, None, "Hessian of the Lagrangian (default: exact for ipopt/fatrop, Gauss-Newton "
                      "for sqpmethod and RTI)", choices=("exact", "gauss-newton")),
    "model": Option(str, "nonlinear", "prediction model: the nonlinear plant, or its exact ZOH "
                    "linearisation about the trim", choices=("nonlinear", "linear")),
    "substeps": Option(int, 1, "RK4 steps per control interval of the prediction model", low=1),
    "state_bounds": Option(bool, True, "the scenario's state bounds"),
    "soft": Option((bool, list), True, "soften the state bounds (exact penalty rho), or a mask over the state",
                   check=_soft),
    "rho": Option(float, 1e4, "linear slack weight (the LMPC's)", low=0.0, low_open=True),
    "rho_quad": Option(float, 0.0, "quadratic slack weight", low=0.0),
    "input_constraints": Option(bool, True, "the per-rotor thrust limits as rows"),
    "cable_tension": Option(bool, True, "keep every cable taut: predicted tension >= tension_floor x its "
                            "trim value at stages 0..N-1 (nonlinear path rows)"),
    "tension_floor": Option(float, 0.1, "the tension bound as a fraction of each cable's trim tension",
                            low=0.0),
    "warm_start": Option(str, "shift", "start from the shifted previous iterate, or cold every step",
                         choices=("shift", "cold")),
    "initial_guess": Option(str, "plan", "the cold start: one Gauss-Newton QP step from the reference "
                            "(the linear MPC plan along it), a rollout under the reference inputs, or the "
                            "reference states", choices=("plan", "rollout", "reference")),
    "max_iter": Option(int, None, "iteration limit (default per backend)", low=1),
    "time_limit": Option(float, None, "seconds per solve: IPOPT's wall-time limit, and a solve that overruns "
                         "it counts as time_limit", low=0.0, low_open=True),
    "solver_options": Option(dict, None, "options merged into the nlpsol options"),
    # first-order by default: the two-quad exact Hessian's -O1 build takes ~6 min of CPU, longer
    # than the harness' time limits allow a run (a killed build is never cached); "all" for
    # long runs (IPOPT, fatrop: 1.7 ms instead of 5.2 ms per stage Hessian once built)
    "compiled": Option(str, "first-order", "stage functions generated to C and compiled (cached on disk): "
                       "first-order (the map and its Jacobian; the exact Hessian in CasADi's VM), all "
                       "(the Hessian too: minutes to build once), or none", choices=("all", "first-order", "none")),
    "init_iterations": Option(int, 1, "nmpc_rti: Gauss-Newton steps on the first, cold step", low=1),
}


def _nlp_backends(rti: bool) -> list[str]:
    """The NLP backends installed here (``solvers.available_backends("nlp")``) that solve to
    convergence (nmpc: not acados/sqp_rti), or for RTI the ones that take real-time
    iterations (casadi/sqpmethod+<qp>, acados/sqp_rti); each backend class says which."""
    from solvers import available_backends, factory

    want = "takes_rti_steps" if rti else "solves_to_convergence"
    return [name for name in available_backends("nlp") if getattr(factory(name), want)(name)]


class NMPCController(Controller):
    """Nonlinear MPC solved to convergence every step (see the module docstring)."""

    name = "nmpc"
    description = "nonlinear MPC (thesis 5.3): multiple shooting on RK4, an NLP backend re-solved each step"
    uses_backend = True
    # measured fastest to convergence (two quads, N = 50, 1500 steps of t5.2-spiral, far start:
    # 34 ms median, first solve 1.6 s, 5 of 1500 solves unverified; IPOPT with the exact
    # Hessian in the VM: 2.6 s per step on the approach). See the README for the others.
    default_backend = "sqp/riccati+piqp"
    options_schema = NMPC_SCHEMA
    rti = False
    # Table 5.2 in the default suite: the real-time iteration, an NMPC scheme (the thesis does
    # not say how its NLPs were solved), to keep the default run near 5 minutes: solved to
    # convergence a 1500-step Table 5.2 loop takes about 90 s (sqp/riccati+piqp) against
    # about 25 s. The thesis suite runs nmpc itself.
    table_stand_in = "nmpc_rti"

    @staticmethod
    def supported_backends(installed: list[str]) -> list[str]:
        """Every NLP backend here: casadi/ipopt, casadi/fatrop, casadi/sqpmethod+<qp> (not
        drawn from ``installed``, the QP backends)."""
        return _nlp_backends(rti=False)

    # ------------------------------------------------------------------ setup
    def setup(self) -> None:
        """Check the backend, build the OCP and open its NLP session; code generation,
        compilation and the solver build happen here (the timed setup)."""
        from solvers import open_session

        o = self.options
        names = _nlp_backends(rti=self.rti)
        if self.backend not in names:
            what = ("a backend that takes real-time iterations" if self.rti else "an NLP backend")
            raise ValueError(f"{self.name} needs {what}, got {self.backend!r}; available here: "
                             f"{', '.join(names) or 'none'}")
        if self.rti and o["hessian"] not in (None, "gauss-newton"):
            raise ValueError("nmpc_rti uses the Gauss-Newton Hessian")
        self.N = self.horizon
        self.ocp = nmpc_ocp(self.inst, self.horizon, model=o["model"], substeps=o["substeps"], soft=o["soft"],
                            rho=o["rho"], rho_quad=o["rho_quad"], state_bounds=o["state_bounds"],
                            input_constraints=o["input_constraints"], compiled=o["compiled"],
                            tension_floor=o["tension_floor"] if o["cable_tension"] else None)
        backend_options = {k: o[k] for k in ("hessian", "max_iter", "solver_options") if o[k] is not None}
        self.session = open_session(self.backend, self.settings, time_limit=o["time_limit"],
                                    options=backend_options)
        self.hessian = self.session.backend.hessian
        self.warm = o["warm_start"]
        self.guess_mode = o["initial_guess"]
        # code generation, compilation, solver build (and the QP of the Gauss-Newton steps)
        self.session.setup(self.ocp, steps=self.rti or self.guess_mode == "plan")
        self.init_iterations = o["init_iterations"]
        self._guess: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None  # (k, w, lam_g, lam_x)
        self._plan: tuple[int, np.ndarray] | None = None  # (k, U) of the last accepted plan

    # ------------------------------------------------------------------ per step
    def _initial(self, k: int, x: np.ndarray, problem) -> tuple[NLPWarmStart, float, float]:
        """(start, the solver's seconds spent on it, the suite's seconds judging it): the
        shifted previous iterate (primal and multipliers), or the cold start of
        ``initial_guess``."""
        ocp = self.ocp
        if self.warm == "shift" and self._guess is not None:
            k0, w, lg, lx = self._guess
            for _ in range(min(max(0, k - k0), ocp.N)):  # one shift per step since that iterate
                w, lg, lx = ocp.shift(w, lg, lx)
            X, U, S = ocp.unpack(w)
            X[0] = x
            return NLPWarmStart(ocp.pack(X, U, S if ocp.ns else None), lg, lx), 0.0, 0.0
        judged = 0.0
        if self.guess_mode == "plan":
            plan = self.session.initial_plan(problem)
            if self.accept(plan):
                return NLPWarmStart(plan.x), plan.solve_time, plan.verify_time
            judged = plan.verify_time
            mode = "rollout"  # the plan failed: recorded in the step's result, a rollout instead
        else:
            mode = self.guess_mode
        Xr, Ur = self._ref
        return NLPWarmStart(ocp.initial_guess(x, Xr, Ur, mode)), 0.0, judged

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """Solve step k's OCP from state x (or take RTI steps) from the shifted previous
        iterate and apply the plan's first input; a rejected solve falls back (module docstring)."""
        t_start = time.perf_counter()
        Xr, Ur = self.inst.ref_window(k, self.N + 1)
        Ur = Ur[: self.N]
        problem = self.ocp.problem(x, Xr, Ur)
        self._ref = (Xr, Ur)
        warm, t_guess, judged_plan = self._initial(k, x, problem)
        t_prep = time.perf_counter() - t_start
        judged, solved = judged_plan, t_guess
        was_warm = warm.lam_g is not None
        if self.rti:
            n = 1 if warm.lam_g is not None else self.init_iterations
            for _ in range(n):
                res = self.session.rti_step(problem, warm)
                judged, solved = judged + res.verify_time, solved + res.solve_time
                if not (res.found and self.accept(res)):
                    break
                warm = NLPWarmStart(res.x, res.y, res.z_box)
        else:
            res = self.session.solve(problem, warm)
            judged, solved = judged + res.verify_time, solved + res.solve_time
        # the step's sums over its answers: the cold start's plan and every RTI iteration are
        # solver work of this step, and the suite judged each of them
        res.verify_time, res.solve_time = judged, solved
        res.setup_time = t_prep - t_guess - judged_plan
        res.extra["warm"] = was_warm
        if t_guess:
            res.extra["initial_plan_time"] = t_guess
        return self._apply(k, res, Ur, t_start, problem.p)

    def _apply(self, k: int, res: QPResult, Ur: np.ndarray, t_start: float, p: np.ndarray) -> ControlOutput:
        ocp = self.ocp
        accepted = self.accept(res)
        finite = res.found and all(v is not None and all_finite(v) for v in (res.x, res.y, res.z_box))
        if finite and (accepted or not self.rti):
            # the next start: an NLP iterate applied or not (see the module docstring); an RTI
            # step only if its QP was verified (an unsolved QP's step may be anything)
            self._guess = (k, res.x, res.y, res.z_box)
        if accepted:
            _, U, _ = ocp.unpack(res.x)
            self._plan = (k, U)
            u, fallback = U[0].copy(), ""
        else:
            u, fallback = self._fallback(k, Ur)
        res.extra["accepted"], res.extra["fallback"] = accepted, fallback
        res.wall_time = time.perf_counter() - t_start - res.verify_time  # the suite's judging apart
        info = {"fallback": fallback, "status": str(res.status), "warm": bool(res.extra.get("warm")),
                "max_slack": res.extra.get("max_slack", 0.0)}
        deferred = None
        if self.rti and res.found:  # the NLP's constraint violation after the step: not timed
            deferred = functools.partial(_nlp_violation, ocp, res.x, p)
        return ControlOutput(u=u, results=[res], info=info, deferred=deferred)

    def _fallback(self, k: int, Ur: np.ndarray) -> tuple[np.ndarray, str]:
        if self._plan is not None:
            k0, U = self._plan
            if k - k0 < len(U):
                return U[k - k0].copy(), "shifted_plan"
        return Ur[0].copy(), "reference"

    def close(self) -> None:
        """Close the NLP session."""
        self.session.close()


class NMPCRTIController(NMPCController):
    """Real-time iteration: one Gauss-Newton SQP step per control step (one linearisation,
    one QP of the backend's QP solver, a full step), from the shifted previous iterate."""

    name = "nmpc_rti"
    description = "nonlinear MPC by real-time iteration: one Gauss-Newton SQP step per control step"
    # measured fastest per RTI step (t5.2-spiral, N = 50, 300 steps, one sitting): rti/riccati+piqp
    # 10.0 ms median, acados/sqp_rti 22.6, rti/acados/hpipm 36.8, casadi/sqpmethod+piqp 68.6,
    # rti/piqp 85.7 (the same RMSE to 1e-4)
    default_backend = "rti/riccati+piqp"
    rti = True
    table_stand_in = None

    @staticmethod
    def supported_backends(installed: list[str]) -> list[str]:
        """The sqpmethod backends: their QP solver takes the step."""
        return _nlp_backends(rti=True)


def _nlp_violation(ocp: Any, w: np.ndarray, p: np.ndarray) -> dict[str, float]:
    """An RTI step's deferred diagnostic: ``nlp_primal_residual``, the OCP's constraint
    violation at the new iterate (its QP's residuals certify the step, not this)."""
    return {"nlp_primal_residual": ocp.primal_residual(w, p)}
