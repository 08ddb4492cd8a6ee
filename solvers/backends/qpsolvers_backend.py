"""Every solver qpsolvers finds here, called through ``qpsolvers.solve_problem``.

qpsolvers keeps no solver object between calls, so each solve is a full setup, which
``solve_time`` includes (see ``REPORTED_TIME``); ``setup_time`` is the conversions outside
the solver, ours and qpsolvers'. What a session still saves is our side of the
conversion: dense or CSC copies of the matrices are made once per matrix object. Dense
solvers get dense matrices (and the condensed form of LQ problems), sparse ones CSC.
qpsolvers may return an ``x`` with ``found=False``; such a point is kept for inspection
under a non-optimal status.
"""
from __future__ import annotations

import time
import warnings
from typing import Any, Callable

import numpy as np
import qpsolvers

from ..types import Profile, Status
from . import (Backend, Conversions, FiniteForm, RawSolution, WarmStart, as_csc, as_dense,
               classify, finite_form)
from .options import options

DENSE_SOLVERS = {"cvxopt", "daqp", "qpoases", "quadprog", "qpax", "pyqpmad"}
# Solvers given the FiniteForm: ECOS rejects any infinite bound; SCS's linear cone fails on
# an infinite h (its box cone takes infinite bounds); PIQP prints a warning per solve.
FINITE_FORM = {"ecos": True, "scs": False, "piqp": False}  # solver -> move the box into G
QUIET = {"highs": {"output_flag": False}}


def _info(ex: dict) -> Any:
    return ex.get("info")


# The solver's own total for the call, in seconds, read from qpsolvers' extras: qpsolvers
# sets up a new solver object per call, so that is setup + solve (+ polish). Others (daqp,
# highs, quadprog) report none here: qpsolvers' own clock around the library's solve call
# is used, which for daqp and quadprog (one-call APIs) includes their setup, and for HiGHS
# the run() after passModel. ``extras`` keys as in qpsolvers 4.13.
REPORTED_TIME: dict[str, Callable[[dict], float]] = {
    "clarabel": lambda ex: ex["solve_time"],  # a fresh solver: its setup + solve timers
    "ecos": lambda ex: ex["timing"]["tsetup"] + ex["timing"]["tsolve"],
    "osqp": lambda ex: _info(ex).run_time,
    "piqp": lambda ex: _info(ex).run_time,  # with compute_timings (EXTRA)
    "proxqp": lambda ex: _info(ex).run_time * 1e-6,  # microseconds, with compute_timings
    "qpalm": lambda ex: _info(ex).run_time,
    "scs": lambda ex: (ex["setup_time"] + ex["solve_time"]) * 1e-3,  # SCS reports milliseconds
}
EXTRA = {"piqp": {"compute_timings": True}, "proxqp": {"compute_timings": True}}
ITERATIONS: dict[str, Callable[[dict], int]] = {
    "ecos": lambda ex: ex["iter"],
    "osqp": lambda ex: _info(ex).iter,
    "piqp": lambda ex: _info(ex).iter,
    "proxqp": lambda ex: _info(ex).iter,
    "qpalm": lambda ex: _info(ex).iter,
    "quadprog": lambda ex: ex["iterations"][0],
    "scs": lambda ex: ex["iter"],
}


def _status_text(ex: dict) -> str:
    """The solver's own status words, wherever qpsolvers put them in ``extras``."""
    parts = [ex.get(k) for k in ("status", "infostring")]
    info = _info(ex)
    if info is not None:
        parts.append(getattr(info, "status", None))
    return " ".join(str(p) for p in parts if p is not None)


class QpsolversBackend(Backend):
    """``qpsolvers/<solver>``: one call of qpsolvers.solve_problem per solve."""

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self.solver = name.split("/", 1)[1]
        self.dense = self.solver in DENSE_SOLVERS
        self.lq_form = "condensed" if self.dense else "sparse"
        self._conv = Conversions()
        self._options = {**options(self.solver, profile, time_limit), **QUIET.get(self.solver, {}),
                         **EXTRA.get(self.solver, {})}

    def _convert(self, problem: qpsolvers.Problem) -> qpsolvers.Problem | FiniteForm:
        convert = as_dense if self.dense else as_csc
        if self.solver in FINITE_FORM:
            return finite_form(problem, self._conv, convert, move_box=FINITE_FORM[self.solver])
        c = self._conv
        return qpsolvers.Problem(c.get("P", problem.P, convert), problem.q,
                                 c.get("G", problem.G, convert), problem.h,
                                 c.get("A", problem.A, convert), problem.b,
                                 problem.lb, problem.ub)

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        """Convert the problem to the solver's form and call qpsolvers.solve_problem once."""
        t0 = time.perf_counter()
        converted = self._convert(problem)
        qp = converted.problem if isinstance(converted, FiniteForm) else converted
        convert_time = time.perf_counter() - t0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # qpsolvers warns on every non-optimal exit
            sol = qpsolvers.solve_problem(qp, solver=self.solver,
                                          initvals=None if warm is None else warm.x,
                                          verbose=False, **self._options)
        ex = sol.extras or {}
        x = None if sol.x is None else np.asarray(sol.x, dtype=float)
        status = classify(bool(sol.found), x, _status_text(ex))
        # qpsolvers' build + solve window minus the solver's own total: its conversions
        solve_time = _reported(REPORTED_TIME, self.solver, ex, sol.solve_time)
        window = (sol.build_time or 0.0) + (sol.solve_time or 0.0)
        out = RawSolution(status, x=x, setup_time=convert_time + max(0.0, window - solve_time),
                          solve_time=solve_time,
                          iterations=_reported(ITERATIONS, self.solver, ex, None),
                          message=_status_text(ex) or ("found" if sol.found else "not found"))
        if status is Status.INFEASIBLE:
            out.x = None
        elif x is not None:
            box = problem.lb if problem.lb is not None else problem.ub
            out.y = _dual(sol.y, problem.A)
            out.z, out.z_box = _dual(sol.z, problem.G), _dual(sol.z_box, box)
            if isinstance(converted, FiniteForm):
                out.z, moved = (converted.duals(problem, sol.z) if sol.z is not None
                                else (None, None))
                if converted.move_box:
                    out.z_box = moved
        return out


def _reported(table: dict, solver: str, ex: dict, fallback: Any) -> Any:
    try:
        return table[solver](ex)
    except (KeyError, AttributeError, TypeError, IndexError):
        return fallback


def _dual(v: np.ndarray | None, block: Any) -> np.ndarray | None:
    """A multiplier vector, or None where the constraint block is absent or no dual came."""
    return None if block is None or v is None else np.asarray(v, dtype=float)


def backends() -> dict[str, type[Backend]]:
    """``qpsolvers/<solver>`` -> factory, for every solver qpsolvers finds installed."""
    return {f"qpsolvers/{s}": QpsolversBackend for s in sorted(qpsolvers.available_solvers)}
