"""OSQP through its own API: one solver object per session, updated in place.

New vectors only: ``update(q, l, u)``, no refactorisation. Same sparsity, new values:
``update(Px, Ax)``, a numeric refactorisation. Anything else: a new ``setup``
(``native.NativeBackend`` picks the path). OSQP keeps its previous iterate; the session
passes the previous solution explicitly (``warm_start``), and a cold start resets it to
zero. ``solve_time`` is OSQP's ``run_time``: setup or update, solve and polish of this call.
"""
from __future__ import annotations

import numpy as np
import osqp
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import Conversions, RawSolution, WarmStart, as_csc, bounds, has_box
from .native import Form, NativeBackend, Run, concat, identity_rows, stack
from .options import options

_S = osqp.SolverStatus
STATUS = {
    _S.OSQP_SOLVED: Status.OPTIMAL,
    _S.OSQP_SOLVED_INACCURATE: Status.INACCURATE,
    _S.OSQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: Status.INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE: Status.INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE_INACCURATE: Status.INFEASIBLE,
    _S.OSQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _S.OSQP_TIME_LIMIT_REACHED: Status.TIME_LIMIT,
}


def osqp_form(problem: qpsolvers.Problem, conv: Conversions) -> tuple[sp.csc_matrix, ...]:
    """(triu P, [G; A; I], l, u): OSQP's l <= Ax <= u form, identity rows for the box."""
    n = problem.q.shape[0]
    P = conv.get("P", problem.P, lambda M: sp.triu(as_csc(M), format="csc"))
    G = conv.get("G", problem.G, as_csc)
    A = conv.get("A", problem.A, as_csc)
    box = has_box(problem)
    lb, ub = bounds(problem) if box else (None, None)
    M = conv.get("stack", (G, A, box, n), lambda _: stack([G, A, *identity_rows(box, n)], n))
    lo = concat([None if G is None else np.full(problem.h.shape, -np.inf), problem.b, lb])
    hi = concat([problem.h, problem.b, ub])
    return P, M, lo, hi


class OsqpBackend(NativeBackend):
    """Native OSQP with setup reuse and warm starts."""

    warm_starts = True
    STATUS = STATUS

    def _form(self, problem: qpsolvers.Problem) -> Form:
        P, A, l, u = osqp_form(problem, self._conv)
        return Form(None, (P, A), (problem, l, u))

    def _setup(self, form: Form) -> osqp.OSQP:
        (P, A), (problem, l, u) = form.mats, form.data
        solver = osqp.OSQP()
        solver.setup(P, problem.q, A, l, u, verbose=False,
                     **options("osqp", self.profile, self.time_limit))
        return solver

    def _update(self, form: Form, values: bool, warm: WarmStart | None) -> None:
        (P, A), (problem, l, u) = form.mats, form.data
        matrices = dict(Px=P.data, Ax=A.data) if values else {}
        self._solver.update(q=problem.q, l=l, u=u, **matrices)

    def _run(self, form: Form, warm: WarmStart | None) -> Run:
        problem, m = form.data[0], form.mats[1].shape[0]
        if warm is None:
            self._solver.warm_start(x=np.zeros(problem.q.shape[0]), y=np.zeros(m))
        else:
            self._solver.warm_start(x=warm.x, y=_stack_duals(problem, warm, m))
        self._result = self._solver.solve(raise_error=False)
        info = self._result.info
        return Run(info.status_val, int(info.iter), info.run_time, info.status,
                   {"polish": info.status_polish})

    def _unpack(self, problem: qpsolvers.Problem, form: Form, out: RawSolution) -> None:
        m = problem.G.shape[0] if problem.G is not None else 0
        p = problem.A.shape[0] if problem.A is not None else 0
        lam = np.array(self._result.y)  # rows [G; A; I]
        out.x = np.array(self._result.x)
        out.z = lam[:m] if problem.G is not None else None
        out.y = lam[m : m + p] if problem.A is not None else None
        out.z_box = lam[m + p :] if has_box(problem) else None


def _stack_duals(problem: qpsolvers.Problem, warm: WarmStart, m: int) -> np.ndarray:
    """OSQP's y = [z; y; z_box] from a qpsolvers-convention warm start (zeros where absent)."""
    parts = []
    if problem.G is not None:
        parts.append(warm.z if warm.z is not None else np.zeros(problem.G.shape[0]))
    if problem.A is not None:
        parts.append(warm.y if warm.y is not None else np.zeros(problem.A.shape[0]))
    if has_box(problem):
        parts.append(warm.z_box if warm.z_box is not None else np.zeros(problem.q.shape[0]))
    y = concat(parts)
    return y if y.shape == (m,) else np.zeros(m)


def backends() -> dict[str, type[NativeBackend]]:
    """The one backend name this module provides, with its class."""
    return {"osqp": OsqpBackend}
