"""PIQP through its own API: one solver object per session, updated in place.

PIQP is an interior-point method, so there is nothing to warm-start; what a session saves
is the setup (allocation, ordering, symbolic factorisation): ``update`` with new vectors, or
new matrix values of the same sparsity. The dense variant is used when every matrix of the
problem is a dense array (e.g. condensed MPC), the sparse one otherwise.
"""
from __future__ import annotations

import time

import numpy as np
import piqp
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import (Backend, Conversions, FiniteForm, RawSolution, WarmStart, all_dense, as_csc,
               as_dense, finite_form, has_box, same_structure)
from .options import piqp as piqp_options

STATUS = {
    piqp.PIQP_SOLVED: Status.OPTIMAL,
    piqp.PIQP_MAX_ITER_REACHED: Status.MAX_ITER,
    piqp.PIQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: Status.INFEASIBLE,
    piqp.PIQP_NUMERICS: Status.INACCURATE,
}


class PiqpBackend(Backend):
    """Native PIQP (sparse or dense) with setup reuse."""

    def __init__(self, name, profile, time_limit=None):
        super().__init__(name, profile, time_limit)
        self._conv = Conversions()
        self._solver = None
        self._data: tuple | None = None

    def _update(self, problem: qpsolvers.Problem) -> tuple[str, FiniteForm]:
        """Bring the solver to the new data the cheapest valid way; returns which way.

        Rows of G with an infinite h are dropped first (``finite_form``): PIQP would zero
        them itself, printing a warning on every solve.
        """
        dense = all_dense(problem)
        ff = finite_form(problem, self._conv, as_dense if dense else as_csc, move_box=False)
        fp = ff.problem
        triu = np.triu if dense else (lambda M: sp.triu(M, format="csc"))
        P = self._conv.get("triu P", fp.P, triu)
        mats = (P, fp.A, fp.G)
        layout = (dense, fp.lb is None, fp.ub is None)
        vectors = dict(c=fp.q, b=fp.b, h_u=fp.h, x_l=fp.lb, x_u=fp.ub)
        if self._solver is not None and self._data[0] == layout:
            mats0 = self._data[1]
            if all(a is b for a, b in zip(mats, mats0)):
                self._solver.update(**vectors)
                return "vectors", ff
            if all(map(same_structure, mats, mats0)):
                self._solver.update(P=P, A=fp.A, G=fp.G, **vectors)
                self._data = (layout, mats)
                return "values", ff
        solver = piqp.DenseSolver() if dense else piqp.SparseSolver()
        solver.settings.verbose = False
        solver.settings.compute_timings = True
        for key, value in piqp_options(self.profile, self.time_limit).items():
            setattr(solver.settings, key, value)
        solver.setup(P, fp.q, fp.A, fp.b, fp.G, None, fp.h, fp.lb, fp.ub)
        self._solver, self._data = solver, (layout, mats)
        return "setup", ff

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        t0 = time.perf_counter()
        how, ff = self._update(problem)
        setup_time = time.perf_counter() - t0
        code = self._solver.solve()
        result = self._solver.result
        info = result.info
        status = STATUS.get(code, Status.ERROR)
        out = RawSolution(status, iterations=int(info.iter), setup_time=setup_time,
                          solve_time=info.solve_time, message=str(code).split(".")[-1],
                          extra={"update": how})
        if status in (Status.OPTIMAL, Status.INACCURATE, Status.MAX_ITER):
            out.x = np.array(result.x)
            out.y = np.array(result.y) if problem.A is not None else None
            out.z = ff.duals(problem, np.array(result.z_u))[0] if problem.G is not None else None
            out.z_box = np.array(result.z_bu - result.z_bl) if has_box(problem) else None
        return out


def backends() -> dict[str, type[Backend]]:
    return {"piqp": PiqpBackend}
