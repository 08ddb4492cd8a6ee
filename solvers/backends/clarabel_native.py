"""Clarabel through its own API: one solver object per session, data updated in place.

Clarabel is an interior-point method (no warm start); a session saves the setup
(equilibration workspace, KKT ordering and symbolic factorisation) through
``DefaultSolver.update``. Clarabel's presolve, which drops infinite bounds, would forbid
such updates, so it is off and ``finite_form`` drops rows with infinite right-hand sides
instead (a change in which rows are finite changes the pattern: a new setup).

``solve_time`` is our clock around the constructor or ``update`` and ``solve``: Clarabel's
own ``solve_time`` adds the setup timer of the constructor to every later solve (measured
here with ``print_timers``: after an ``update`` it still reports the first setup), so it
overstates every re-solve of a session.
"""
from __future__ import annotations

import clarabel
import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import RawSolution, WarmStart, as_csc, finite_form
from .native import Form, NativeBackend, Run, concat, stack
from .options import options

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


class ClarabelBackend(NativeBackend):
    """Native Clarabel: [A; G'] x + s = [b; h'], s in {0}^p x R+^m, setup reused."""

    STATUS = STATUS

    def _form(self, problem: qpsolvers.Problem) -> Form:
        c = self._conv
        ff = finite_form(problem, c, as_csc)
        fp = ff.problem
        P = c.get("triu P", fp.P, lambda M: sp.triu(M, format="csc"))
        n = fp.q.shape[0]
        M = c.get("stack", (fp.A, fp.G, n), lambda _: stack([fp.A, fp.G], n))
        p = fp.A.shape[0] if fp.A is not None else 0
        return Form(p, (P, M), (ff, concat([fp.b, fp.h])))

    def _setup(self, form: Form) -> clarabel.DefaultSolver:
        p, (P, M), (ff, rhs) = form.layout, form.mats, form.data
        cones = ([clarabel.ZeroConeT(p)] if p else []) + (
            [clarabel.NonnegativeConeT(M.shape[0] - p)] if M.shape[0] > p else [])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        for key, value in options("clarabel", self.profile, self.time_limit).items():
            setattr(settings, key, value)
        return clarabel.DefaultSolver(P, ff.problem.q, M, rhs, cones, settings)

    def _update(self, form: Form, values: bool, warm: WarmStart | None) -> None:
        (P, M), (ff, rhs) = form.mats, form.data
        matrices = dict(P=P.data, A=M.data) if values else {}
        self._solver.update(q=ff.problem.q, b=rhs, **matrices)

    def _run(self, form: Form, warm: WarmStart | None) -> Run:
        self._result = sol = self._solver.solve()
        return Run(sol.status, int(sol.iterations), None, str(sol.status))

    def _unpack(self, problem: qpsolvers.Problem, form: Form, out: RawSolution) -> None:
        p, ff = form.layout, form.data[0]
        lam = np.asarray(self._result.z)
        out.x = np.asarray(self._result.x)
        out.y = lam[:p] if problem.A is not None else None
        out.z, out.z_box = ff.duals(problem, lam[p:])


def backends() -> dict[str, type[NativeBackend]]:
    """The one backend name this module provides, with its class."""
    return {"clarabel": ClarabelBackend}
