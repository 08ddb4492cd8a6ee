"""ProxQP (proxsuite) through its own API: one QP object per session, updated in place.

Box bounds are stacked under G as identity rows (l <= Cx <= u), in both the dense and the
sparse variant: proxsuite's dense native box constraints reject a dual warm start of their
size. The dense variant is used when every matrix is a dense array, the sparse one
otherwise. A warm start passes (x, y, z) (``WARM_START``) and keeps the proximal and
penalty parameters (rho, mu_eq, mu_in) the previous solve ended with: with proxsuite's
initial ones instead, a warm start took 1255 iterations where a cold start took 24 on a
perturbed n = 500 QP here (2 with them kept). A cold start resets them and uses
proxsuite's default equality-constrained initial guess.
"""
from __future__ import annotations

import time

import numpy as np
import proxsuite
import qpsolvers
import scipy.sparse as sp

from ..types import Status
from . import (Backend, Conversions, RawSolution, WarmStart, all_dense, as_csc, as_dense,
               bounds, has_box, same_structure)
from .options import proxqp as proxqp_options

_proxqp = proxsuite.proxqp
_Out = _proxqp.QPSolverOutput
STATUS = {
    _Out.PROXQP_SOLVED: Status.OPTIMAL,
    _Out.PROXQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _Out.PROXQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    _Out.PROXQP_DUAL_INFEASIBLE: Status.INFEASIBLE,
    _Out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: Status.INACCURATE,
}


def _stack(G, box: bool, n: int, dense: bool):
    """C = [G; I] (identity rows only with a box), in the variant's matrix type."""
    blocks = ([G] if G is not None else []) + ([sp.identity(n, format="csc")] if box else [])
    if not blocks:
        return None
    C = sp.vstack(blocks, format="csc")
    return C.toarray() if dense else C


class ProxqpBackend(Backend):
    """Native ProxQP (dense or sparse) with setup reuse and warm starts."""

    warm_starts = True

    def __init__(self, name, profile, time_limit=None):
        super().__init__(name, profile, time_limit)
        self._conv = Conversions()
        self._solver = None
        self._data: tuple | None = None
        self._last_params: dict | None = None  # proximal and penalty parameters at the end

    def _matrices(self, problem: qpsolvers.Problem, dense: bool) -> tuple:
        c, n, box = self._conv, problem.q.shape[0], has_box(problem)
        conv = as_dense if dense else as_csc
        G = c.get("G", problem.G, conv)
        return (c.get("P", problem.P, conv), c.get("A", problem.A, conv),
                c.get("C", (G, box, n), lambda _: _stack(G, box, n, dense)))

    def _params(self, warm: WarmStart | None) -> dict:
        if self._solver is None:
            return {}
        if warm is not None and self._last_params is not None:
            return self._last_params
        s = self._solver.settings
        return dict(rho=s.default_rho, mu_eq=s.default_mu_eq, mu_in=s.default_mu_in)

    def _vectors(self, problem: qpsolvers.Problem) -> dict:
        lo, hi = [], []
        if problem.G is not None:
            lo.append(np.full(problem.h.shape, -np.inf))
            hi.append(problem.h)
        if has_box(problem):
            lb, ub = bounds(problem)
            lo.append(lb)
            hi.append(ub)
        return dict(g=problem.q, b=problem.b, l=np.concatenate(lo) if lo else None,
                    u=np.concatenate(hi) if hi else None)

    def _update(self, problem: qpsolvers.Problem, params: dict) -> str:
        """Bring the model to the new data the cheapest valid way; returns which way.

        ``params`` (rho, mu_eq, mu_in) are set along with an update: the previous solve's
        for a warm start, proxsuite's defaults for a cold one.
        """
        dense = all_dense(problem)
        layout = (dense, has_box(problem))
        mats = (problem.P, problem.A, problem.G)
        vectors = self._vectors(problem)
        if self._solver is not None and self._data[0] == layout:
            _, mats0, conv0 = self._data
            if all(a is b for a, b in zip(mats, mats0)):
                self._solver.update(**vectors, **params)
                return "vectors"
            conv = self._matrices(problem, dense)
            if all(map(same_structure, conv, conv0)):
                H, A, C = conv
                self._solver.update(H=H, A=A, C=C, **vectors, **params)
                self._data = (layout, mats, conv)
                return "values"
        conv = self._matrices(problem, dense)
        H, A, C = conv
        n = problem.q.shape[0]
        n_eq = A.shape[0] if A is not None else 0
        n_in = C.shape[0] if C is not None else 0
        qp = (_proxqp.dense if dense else _proxqp.sparse).QP(n, n_eq, n_in)
        qp.settings.verbose = False
        qp.settings.compute_timings = True
        for key, value in proxqp_options(self.profile, self.time_limit).items():
            setattr(qp.settings, key, value)
        qp.init(H, problem.q, A, vectors["b"], C, vectors["l"], vectors["u"])
        self._solver, self._data = qp, (layout, mats, conv)
        return "setup"

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        t0 = time.perf_counter()
        how = self._update(problem, self._params(warm))
        qp = self._solver
        setup_time = time.perf_counter() - t0
        if warm is None:
            qp.settings.initial_guess = _proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.solve()
        else:
            qp.settings.initial_guess = _proxqp.InitialGuess.WARM_START
            qp.solve(warm.x, *_duals(problem, warm))
        info = qp.results.info
        status = STATUS.get(info.status, Status.ERROR)
        out = RawSolution(status, iterations=int(info.iter), setup_time=setup_time,
                          solve_time=info.solve_time * 1e-6,  # proxsuite reports microseconds
                          message=str(info.status).split(".")[-1], extra={"update": how})
        self._last_params = dict(rho=info.rho, mu_eq=info.mu_eq, mu_in=info.mu_in)
        if status in (Status.OPTIMAL, Status.INACCURATE, Status.MAX_ITER):
            r = qp.results
            m = problem.G.shape[0] if problem.G is not None else 0
            out.x = np.array(r.x)
            out.y = np.array(r.y) if problem.A is not None else None
            out.z = np.array(r.z[:m]) if problem.G is not None else None
            out.z_box = np.array(r.z[m:]) if has_box(problem) else None
        return out


def _duals(problem: qpsolvers.Problem, warm: WarmStart) -> tuple[np.ndarray | None, ...]:
    """(y, z) for proxsuite: z stacks G's and the box's multipliers; None where unknown."""
    y = warm.y if problem.A is not None else None
    parts = []
    if problem.G is not None:
        parts.append(warm.z)
    if has_box(problem):
        parts.append(warm.z_box)
    z = None if not parts or any(p is None for p in parts) else np.concatenate(parts)
    return y, z


def backends() -> dict[str, type[Backend]]:
    return {"proxqp": ProxqpBackend}
