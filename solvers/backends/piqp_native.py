"""PIQP through its own API: one solver object per session, updated in place.

PIQP is an interior-point method, so there is nothing to warm-start; what a session saves
is the setup (allocation, ordering, symbolic factorisation): ``update`` with new vectors, or
new matrix values of the same sparsity. The dense variant is used when every matrix of the
problem is a dense array (e.g. condensed MPC), the sparse one otherwise. Rows of G with an
infinite h are dropped first (``finite_form``): PIQP would zero them itself, printing a
warning on every solve. ``solve_time`` is PIQP's ``run_time`` (``compute_timings`` on):
setup or update plus solve of this call.
"""
from __future__ import annotations

import numpy as np
import piqp
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import RawSolution, WarmStart, all_dense, as_csc, as_dense, finite_form, has_box
from .native import Form, NativeBackend, Run
from .options import options

STATUS = {
    piqp.PIQP_SOLVED: Status.OPTIMAL,
    piqp.PIQP_MAX_ITER_REACHED: Status.MAX_ITER,
    piqp.PIQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: Status.INFEASIBLE,
    piqp.PIQP_NUMERICS: Status.INACCURATE,
}


class PiqpBackend(NativeBackend):
    """Native PIQP (sparse or dense) with setup reuse."""

    STATUS = STATUS

    def _form(self, problem: qpsolvers.Problem) -> Form:
        dense = all_dense(problem)
        ff = finite_form(problem, self._conv, as_dense if dense else as_csc, move_box=False)
        fp = ff.problem
        triu = np.triu if dense else (lambda M: sp.triu(M, format="csc"))
        P = self._conv.get("triu P", fp.P, triu)
        vectors = dict(c=fp.q, b=fp.b, h_u=fp.h, x_l=fp.lb, x_u=fp.ub)
        return Form((dense, fp.lb is None, fp.ub is None), (P, fp.A, fp.G), (ff, vectors))

    def _setup(self, form: Form) -> piqp.SparseSolver | piqp.DenseSolver:
        (P, A, G), fp = form.mats, form.data[0].problem
        solver = piqp.DenseSolver() if form.layout[0] else piqp.SparseSolver()
        solver.settings.verbose = False
        solver.settings.compute_timings = True
        for key, value in options("piqp", self.profile, self.time_limit).items():
            setattr(solver.settings, key, value)
        solver.setup(P, fp.q, A, fp.b, G, None, fp.h, fp.lb, fp.ub)
        return solver

    def _update(self, form: Form, values: bool, warm: WarmStart | None) -> None:
        (P, A, G), vectors = form.mats, form.data[1]
        matrices = dict(P=P, A=A, G=G) if values else {}
        self._solver.update(**matrices, **vectors)

    def _run(self, form: Form, warm: WarmStart | None) -> Run:
        code = self._solver.solve()
        info = self._solver.result.info
        return Run(code, int(info.iter), info.run_time, str(code).split(".")[-1])

    def _unpack(self, problem: qpsolvers.Problem, form: Form, out: RawSolution) -> None:
        result, ff = self._solver.result, form.data[0]
        out.x = np.array(result.x)
        out.y = np.array(result.y) if problem.A is not None else None
        out.z = ff.duals(problem, np.array(result.z_u))[0] if problem.G is not None else None
        out.z_box = np.array(result.z_bu - result.z_bl) if has_box(problem) else None


def backends() -> dict[str, type[NativeBackend]]:
    """The one backend name this module provides, with its class."""
    return {"piqp": PiqpBackend}
