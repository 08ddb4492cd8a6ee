"""Clarabel through its own API: one solver object per session, data updated in place.

Clarabel is an interior-point method (no warm start); a session saves the setup
(equilibration workspace, KKT ordering and symbolic factorisation) through
``DefaultSolver.update``. Clarabel's presolve, which drops infinite bounds, would forbid
such updates, so it is off and ``finite_form`` drops rows with infinite right-hand sides
instead (a change in which rows are finite changes the pattern: a new setup).
"""
from __future__ import annotations

import time

import clarabel
import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import (Backend, Conversions, FiniteForm, RawSolution, WarmStart, as_csc, finite_form,
               same_pattern)
from .options import clarabel as clarabel_options

_S = clarabel.SolverStatus
STATUS = {
    _S.Solved: Status.OPTIMAL,
    _S.AlmostSolved: Status.INACCURATE,
    _S.PrimalInfeasible: Status.INFEASIBLE,
    _S.DualInfeasible: Status.INFEASIBLE,
    _S.AlmostPrimalInfeasible: Status.INFEASIBLE,
    _S.AlmostDualInfeasible: Status.INFEASIBLE,
    _S.MaxIterations: Status.MAX_ITER,
    _S.MaxTime: Status.TIME_LIMIT,
    _S.InsufficientProgress: Status.INACCURATE,
}


class ClarabelBackend(Backend):
    """Native Clarabel: [A; G'] x + s = [b; h'], s in {0}^p x R+^m, setup reused."""

    def __init__(self, name, profile, time_limit=None):
        super().__init__(name, profile, time_limit)
        self._conv = Conversions()
        self._solver = None
        self._data: tuple | None = None

    def _update(self, problem: qpsolvers.Problem) -> tuple[str, FiniteForm]:
        """Bring the solver to the new data the cheapest valid way; returns which way."""
        c = self._conv
        ff = finite_form(problem, c, as_csc)
        fp = ff.problem
        P = c.get("triu P", fp.P, lambda M: sp.triu(M, format="csc"))
        A = fp.A
        n = fp.q.shape[0]
        M = c.get("stack", (A, fp.G, n), lambda _: _stack(A, fp.G, n))
        rhs = np.concatenate([v for v in (fp.b, fp.h) if v is not None] or [np.zeros(0)])
        p = A.shape[0] if A is not None else 0
        if self._solver is not None and self._data[0] == p:
            _, P0, M0 = self._data
            if P is P0 and M is M0:
                self._solver.update(q=fp.q, b=rhs)
                return "vectors", ff
            if same_pattern(P, P0) and same_pattern(M, M0):
                self._solver.update(P=P.data, A=M.data, q=fp.q, b=rhs)
                self._data = (p, P, M)
                return "values", ff
        cones = ([clarabel.ZeroConeT(p)] if p else []) + (
            [clarabel.NonnegativeConeT(M.shape[0] - p)] if M.shape[0] > p else [])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        for key, value in clarabel_options(self.profile, self.time_limit).items():
            setattr(settings, key, value)
        self._solver = clarabel.DefaultSolver(P, fp.q, M, rhs, cones, settings)
        self._data = (p, P, M)
        return "setup", ff

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        t0 = time.perf_counter()
        how, ff = self._update(problem)
        t1 = time.perf_counter()
        sol = self._solver.solve()
        solve_time = time.perf_counter() - t1  # Clarabel's own solve_time adds its setup's
        status = STATUS.get(sol.status, Status.ERROR)
        out = RawSolution(status, iterations=int(sol.iterations), setup_time=t1 - t0,
                          solve_time=solve_time, message=str(sol.status),
                          extra={"update": how})
        if status in (Status.OPTIMAL, Status.INACCURATE, Status.MAX_ITER, Status.TIME_LIMIT):
            lam = np.asarray(sol.z)
            p = problem.A.shape[0] if problem.A is not None else 0
            out.x = np.asarray(sol.x)
            out.y = lam[:p] if problem.A is not None else None
            out.z, out.z_box = ff.duals(problem, lam[p:])
        return out


def _stack(A: sp.csc_matrix | None, G: sp.csc_matrix | None, n: int) -> sp.csc_matrix:
    blocks = [B for B in (A, G) if B is not None]
    return sp.vstack(blocks, format="csc") if blocks else sp.csc_matrix((0, n))


def backends() -> dict[str, type[Backend]]:
    return {"clarabel": ClarabelBackend}
