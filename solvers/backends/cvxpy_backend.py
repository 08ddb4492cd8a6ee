"""cvxpy with each QP-capable solver it finds: one compiled DPP model per session.

The model's Parameters are the vectors (q, b, h, lb, ub) and its constants the matrices, so
a re-solve with new vectors only re-applies parameters to the cached canonicalisation (as
the design notes measured, parameterising anything bigger makes compilation explode). A
new matrix object, or a change in which bounds are finite, rebuilds and recompiles the
model; that time is reported as ``setup_time``. Rows with infinite bounds are left out of
the model (cvxpy rejects infinite parameter values), their multipliers reported as 0.

A solve runs cvxpy's pipeline in its three documented steps (``get_problem_data``,
``SolvingChain.solve_via_data``, ``unpack_results``) so that the solver call can be timed
apart from cvxpy's parameter application and result unpacking. ``solve_time`` is the
solver's own total for the call where cvxpy passes it on with a known meaning
(``REPORTED_TIME``), else our clock around ``solve_via_data`` (the solver interface, i.e.
cvxpy's conversion to the solver's format plus the library call). ``setup_time`` is the
model rebuild (when matrices changed) plus ``get_problem_data``.
"""
from __future__ import annotations

import time
import warnings
from typing import Any, Callable

import cvxpy as cp
import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..types import Profile, Status
from . import Backend, RawSolution, WarmStart, as_csc
from .options import options

# QP-capable solvers: cvxpy's QP interfaces, plus conic ones that take QPs through second-
# order cones. MILP-only or LP-only interfaces (SCIPY, GLPK, CBC...) are not listed, nor
# ECOS_BB (ECOS plus branch and bound, the same solver on continuous problems).
CANDIDATES = ("CLARABEL", "DAQP", "ECOS", "HIGHS", "OSQP", "PIQP", "PROXQP", "QPALM", "SCS")
# cvxpy hands these a dense problem: give them the condensed LQ form. (PROXQP stays on
# cvxpy's default dense backend: cvxpy 1.9's sparse path passes proxsuite 0.8 an argument
# its sparse QP rejects.)
DENSE = {"DAQP", "PROXQP"}
QUIET = {"HIGHS": {"output_flag": False}}
EXTRA = {"PIQP": {"compute_timings": True}}  # else PIQP reports run_time = 0
# Solvers never warm-started through cvxpy: cvxpy 1.9's cached-solver path for PROXQP passes
# proxsuite 0.8's dense QP.update an argument it rejects (a TypeError on every warm re-solve,
# measured here), so each PROXQP solve sets up a new solver.
COLD_ONLY = {"PROXQP"}


def _stats_total(stats: Any) -> float:
    return stats.setup_time + stats.solve_time


# What cvxpy's solver_stats hold for each solver, in seconds (cvxpy 1.9 interfaces): the
# solver's total for the call, setup included (these interfaces set up a new solver object
# per call, or update a cached one and report the update in the same total).
REPORTED_TIME: dict[str, Callable[[Any], float]] = {
    "DAQP": _stats_total,  # DAQP's setup_time (equality factorisation) + solve_time
    "ECOS": _stats_total,  # ECOS's tsetup + tsolve
    "SCS": _stats_total,  # SCS's setup + solve, converted from ms by cvxpy
    "HIGHS": lambda st: st.solve_time,  # Highs.getRunTime()
    "OSQP": lambda st: st.solve_time,  # OSQP's run_time: setup or update + solve + polish
    "PIQP": lambda st: st.solve_time,  # PIQP's run_time (compute_timings): setup/update + solve
    "QPALM": lambda st: st.solve_time,  # QPALM's run_time: setup + solve
}
# Not listed, timed around solve_via_data instead: CLARABEL (its solve_time adds the setup
# of the cached solver's construction to every warm re-solve), PROXQP (cvxpy reads run_time,
# which proxsuite reports in microseconds and only with compute_timings, which cvxpy's
# interface does not pass on: it is 0).

STATUS = {
    cp.OPTIMAL: Status.OPTIMAL,
    cp.OPTIMAL_INACCURATE: Status.INACCURATE,
    cp.INFEASIBLE: Status.INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: Status.INFEASIBLE,
    cp.UNBOUNDED: Status.INFEASIBLE,  # dual infeasible
    cp.UNBOUNDED_INACCURATE: Status.INFEASIBLE,
    cp.USER_LIMIT: Status.MAX_ITER,
}


class _Model:
    """The DPP model of one problem structure: matrices fixed, vectors as Parameters."""

    def __init__(self, problem: qpsolvers.Problem):
        n = problem.q.shape[0]
        self.key = (problem.P, problem.G, problem.A, *self.layout(problem))
        self.x = cp.Variable(n)
        self.q = cp.Parameter(n)
        self.rows = tuple(None if v is None else np.flatnonzero(np.isfinite(v))
                          for v in (problem.h, problem.lb, problem.ub))
        h_rows, lb_rows, ub_rows = self.rows
        cons, self.params = [], {}
        if problem.A is not None:
            self.params["b"] = cp.Parameter(problem.A.shape[0])
            cons.append(_mat(problem.A) @ self.x == self.params["b"])
        if problem.G is not None and h_rows.size:
            self.params["h"] = cp.Parameter(h_rows.size)
            cons.append(_mat(problem.G)[h_rows] @ self.x <= self.params["h"])
        if lb_rows is not None and lb_rows.size:
            self.params["lb"] = cp.Parameter(lb_rows.size)
            cons.append(self.x[lb_rows] >= self.params["lb"])
        if ub_rows is not None and ub_rows.size:
            self.params["ub"] = cp.Parameter(ub_rows.size)
            cons.append(self.x[ub_rows] <= self.params["ub"])
        self.cons = dict(zip(self.params, cons))
        cost = 0.5 * cp.quad_form(self.x, cp.psd_wrap(_mat(problem.P))) + self.q @ self.x
        self.prob = cp.Problem(cp.Minimize(cost), cons)

    @staticmethod
    def layout(problem: qpsolvers.Problem) -> tuple:
        """Which bounds are finite: part of the model's structure."""
        return tuple(None if v is None else np.isfinite(v).tobytes()
                     for v in (problem.h, problem.lb, problem.ub))

    def matches(self, problem: qpsolvers.Problem) -> bool:
        P, G, A, *layout = self.key
        return (problem.P is P and problem.G is G and problem.A is A
                and self.layout(problem) == tuple(layout))

    def set_values(self, problem: qpsolvers.Problem) -> None:
        h_rows, lb_rows, ub_rows = self.rows
        self.q.value = problem.q
        values = {"b": problem.b,
                  "h": problem.h[h_rows] if h_rows is not None else None,
                  "lb": problem.lb[lb_rows] if lb_rows is not None else None,
                  "ub": problem.ub[ub_rows] if ub_rows is not None else None}
        for name, param in self.params.items():
            param.value = values[name]

    def duals(self, problem: qpsolvers.Problem) -> tuple:
        """qpsolvers' (y, z, z_box) from the constraints' dual values."""
        h_rows, lb_rows, ub_rows = self.rows
        n = problem.q.shape[0]
        dual = {k: c.dual_value for k, c in self.cons.items()}
        if any(v is None for v in dual.values()):
            return None, None, None
        y = np.asarray(dual["b"], dtype=float) if "b" in dual else None
        z = None
        if problem.G is not None:
            z = np.zeros(problem.G.shape[0])
            if "h" in dual:
                z[h_rows] = dual["h"]
        z_box = None
        if problem.lb is not None or problem.ub is not None:
            z_box = np.zeros(n)
            if "lb" in dual:
                z_box[lb_rows] -= dual["lb"]
            if "ub" in dual:
                z_box[ub_rows] += dual["ub"]
        return y, z, z_box


def _mat(M):
    return as_csc(M) if sp.issparse(M) else M


class CvxpyBackend(Backend):
    """``cvxpy/<SOLVER>``: parameters updated, the compiled model reused."""

    warm_starts = True  # cvxpy's warm_start: reuse its cached solver object (OSQP, Clarabel)

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self.solver = name.split("/", 1)[1]
        self.lq_form = "condensed" if self.solver in DENSE else "sparse"
        self.warm_starts = self.solver not in COLD_ONLY
        self._model: _Model | None = None
        self._options = {**options(self.solver.lower(), profile, time_limit),
                         **QUIET.get(self.solver, {}), **EXTRA.get(self.solver, {})}

    def _update(self, problem: qpsolvers.Problem) -> float:
        """Make the model current; returns the time spent rebuilding it (0 if reused)."""
        if self._model is not None and self._model.matches(problem):
            self._model.set_values(problem)
            return 0.0
        t0 = time.perf_counter()
        self._model = _Model(problem)
        self._model.set_values(problem)
        self._model.prob.get_problem_data(self.solver, solver_opts=self._options)  # compile once
        return time.perf_counter() - t0

    def _run(self, warm: bool) -> tuple[float, float]:
        """cvxpy's solve, step by step: (get_problem_data time, solve_via_data time)."""
        prob = self._model.prob
        t0 = time.perf_counter()
        data, chain, inverse = prob.get_problem_data(self.solver, solver_opts=self._options)
        t1 = time.perf_counter()
        solution = chain.solve_via_data(prob, data, warm, False, dict(self._options))
        t2 = time.perf_counter()
        prob.unpack_results(solution, chain, inverse)
        return t1 - t0, t2 - t1

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        """Update the model's parameters (rebuilding it if the structure changed) and solve."""
        build_time = self._update(problem)
        model = self._model
        if warm is not None:
            model.x.value = warm.x
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # cvxpy warns on inaccurate solutions
                data_time, interface_time = self._run(warm is not None and self.warm_starts)
        except cp.error.SolverError as exc:
            return RawSolution(Status.ERROR, setup_time=build_time, message=f"SolverError: {exc}")
        stats = model.prob.solver_stats
        reported = REPORTED_TIME.get(self.solver)
        status = STATUS.get(model.prob.status, Status.ERROR)
        out = RawSolution(status, iterations=stats.num_iters,
                          setup_time=build_time + data_time,
                          solve_time=interface_time if reported is None else reported(stats),
                          message=str(model.prob.status),
                          extra={"rebuilt": build_time > 0})
        if status not in (Status.INFEASIBLE, Status.ERROR) and model.x.value is not None:
            out.x = np.asarray(model.x.value, dtype=float)
            out.y, out.z, out.z_box = model.duals(problem)
        return out


def backends() -> dict[str, type[Backend]]:
    """``cvxpy/<SOLVER>`` -> factory, for the candidate solvers cvxpy has installed."""
    installed = set(cp.installed_solvers())
    return {f"cvxpy/{s}": CvxpyBackend for s in CANDIDATES if s in installed}
