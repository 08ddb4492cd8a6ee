"""OSQP through its own API: one solver object per session, updated in place.

New vectors only: ``update(q, l, u)``, no refactorisation. Same sparsity, new values:
``update(Px, Ax)``, a numeric refactorisation. Anything else: a new ``setup``. OSQP keeps
its previous iterate; the session passes the previous solution explicitly (``warm_start``),
and a cold start resets it to zero.
"""
from __future__ import annotations

import time

import numpy as np
import osqp
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import (Backend, Conversions, RawSolution, WarmStart, as_csc, bounds, has_box,
               same_pattern)
from .options import osqp as osqp_options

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
    blocks, lo, hi = [], [], []
    if problem.G is not None:
        blocks.append(conv.get("G", problem.G, as_csc))
        lo.append(np.full(problem.h.shape, -np.inf))
        hi.append(problem.h)
    if problem.A is not None:
        blocks.append(conv.get("A", problem.A, as_csc))
        lo.append(problem.b)
        hi.append(problem.b)
    box = has_box(problem)
    if box:
        lb, ub = bounds(problem)
        lo.append(lb)
        hi.append(ub)
    A = conv.get("stack", (*blocks, box, n), lambda _: _stack(blocks, box, n))
    empty = np.zeros(0)
    return P, A, np.concatenate(lo) if lo else empty, np.concatenate(hi) if hi else empty


def _stack(blocks: list[sp.csc_matrix], box: bool, n: int) -> sp.csc_matrix:
    blocks = blocks + [sp.identity(n, format="csc")] if box else blocks
    return sp.vstack(blocks, format="csc") if blocks else sp.csc_matrix((0, n))


class OsqpBackend(Backend):
    """Native OSQP with setup reuse and warm starts."""

    warm_starts = True

    def __init__(self, name, profile, time_limit=None):
        super().__init__(name, profile, time_limit)
        self._conv = Conversions()
        self._solver: osqp.OSQP | None = None
        self._data: tuple[sp.csc_matrix, sp.csc_matrix] | None = None

    def _update(self, P: sp.csc_matrix, A: sp.csc_matrix, q, l, u) -> str:
        """Bring the solver to the new data the cheapest valid way; returns which way."""
        if self._solver is not None and self._data is not None:
            P0, A0 = self._data
            if P is P0 and A is A0:
                self._solver.update(q=q, l=l, u=u)
                return "vectors"
            if same_pattern(P, P0) and same_pattern(A, A0):
                self._solver.update(q=q, l=l, u=u, Px=P.data, Ax=A.data)
                self._data = (P, A)
                return "values"
        self._solver = osqp.OSQP()
        self._solver.setup(P, q, A, l, u, verbose=False,
                           **osqp_options(self.profile, self.time_limit))
        self._data = (P, A)
        return "setup"

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        t0 = time.perf_counter()
        P, A, l, u = osqp_form(problem, self._conv)
        how = self._update(P, A, problem.q, l, u)
        solver = self._solver
        if warm is None:
            solver.warm_start(x=np.zeros(problem.q.shape[0]), y=np.zeros(A.shape[0]))
        else:
            solver.warm_start(x=warm.x, y=_stack_duals(problem, warm, A.shape[0]))
        setup_time = time.perf_counter() - t0
        res = solver.solve(raise_error=False)
        info = res.info
        status = STATUS.get(info.status_val, Status.ERROR)
        out = RawSolution(status, iterations=int(info.iter), setup_time=setup_time,
                          solve_time=info.solve_time + info.polish_time,
                          message=info.status, extra={"update": how, "polish": info.status_polish})
        if status in (Status.OPTIMAL, Status.INACCURATE, Status.MAX_ITER, Status.TIME_LIMIT):
            m = problem.G.shape[0] if problem.G is not None else 0
            p = problem.A.shape[0] if problem.A is not None else 0
            lam = np.array(res.y)  # rows [G; A; I]
            out.x = np.array(res.x)
            out.z = lam[:m] if problem.G is not None else None
            out.y = lam[m : m + p] if problem.A is not None else None
            out.z_box = lam[m + p :] if has_box(problem) else None
        return out


def _stack_duals(problem: qpsolvers.Problem, warm: WarmStart, m: int) -> np.ndarray:
    """OSQP's y = [z; y; z_box] from a qpsolvers-convention warm start (zeros where absent)."""
    parts = []
    if problem.G is not None:
        parts.append(warm.z if warm.z is not None else np.zeros(problem.G.shape[0]))
    if problem.A is not None:
        parts.append(warm.y if warm.y is not None else np.zeros(problem.A.shape[0]))
    if has_box(problem):
        parts.append(warm.z_box if warm.z_box is not None else np.zeros(problem.q.shape[0]))
    y = np.concatenate(parts) if parts else np.zeros(0)
    return y if y.shape == (m,) else np.zeros(m)


def backends() -> dict[str, type[Backend]]:
    return {"osqp": OsqpBackend}
