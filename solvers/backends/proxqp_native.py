"""ProxQP (proxsuite) through its own API: one QP object per session, updated in place.

Box bounds are stacked under G as identity rows (l <= Cx <= u), in both the dense and the
sparse variant: proxsuite's dense native box constraints reject a dual warm start of their
size. The dense variant is used when every matrix is a dense array, the sparse one
otherwise. A warm start passes (x, y, z) (``WARM_START``) and keeps the proximal and
penalty parameters (rho, mu_eq, mu_in) the previous solve ended with: with proxsuite's
initial ones instead, a warm start took 1255 iterations where a cold start took 24 on a
perturbed n = 500 QP here (2 with them kept). A cold start resets them and uses
proxsuite's default equality-constrained initial guess. ``solve_time`` is proxsuite's
``run_time`` (``compute_timings`` on; reported in microseconds): init or update plus solve.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import proxsuite
import qpsolvers

from ..types import Profile, Status
from . import RawSolution, WarmStart, all_dense, as_csc, as_dense, bounds, has_box
from .native import Form, NativeBackend, Run, concat, identity_rows, stack
from .options import options

_proxqp = proxsuite.proxqp
_Out = _proxqp.QPSolverOutput
STATUS = {
    _Out.PROXQP_SOLVED: Status.OPTIMAL,
    _Out.PROXQP_MAX_ITER_REACHED: Status.MAX_ITER,
    _Out.PROXQP_PRIMAL_INFEASIBLE: Status.INFEASIBLE,
    _Out.PROXQP_DUAL_INFEASIBLE: Status.INFEASIBLE,
    _Out.PROXQP_SOLVED_CLOSEST_PRIMAL_FEASIBLE: Status.INACCURATE,
}


class ProxqpBackend(NativeBackend):
    """Native ProxQP (dense or sparse) with setup reuse and warm starts."""

    warm_starts = True
    STATUS = STATUS

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self._last_params: dict | None = None  # proximal and penalty parameters at the end

    def _form(self, problem: qpsolvers.Problem) -> Form:
        c, n, box = self._conv, problem.q.shape[0], has_box(problem)
        dense = all_dense(problem)
        conv = as_dense if dense else as_csc
        G = c.get("G", problem.G, conv)
        C = c.get("C", (G, box, n), lambda _: _c_matrix(G, box, n, dense))
        lb, ub = bounds(problem) if box else (None, None)
        l = concat([None if G is None else np.full(problem.h.shape, -np.inf), lb])
        u = concat([problem.h, ub])
        vectors = dict(g=problem.q, b=problem.b, l=l if C is not None else None,
                       u=u if C is not None else None)
        return Form((dense, box), (c.get("P", problem.P, conv), c.get("A", problem.A, conv), C),
                    (problem, vectors))

    def _params(self, warm: WarmStart | None) -> dict:
        """(rho, mu_eq, mu_in) for an update: the previous solve's for a warm start,
        proxsuite's defaults for a cold one."""
        if warm is not None and self._last_params is not None:
            return self._last_params
        s = self._solver.settings
        return dict(rho=s.default_rho, mu_eq=s.default_mu_eq, mu_in=s.default_mu_in)

    def _setup(self, form: Form) -> Any:
        (H, A, C), v = form.mats, form.data[1]
        n = v["g"].shape[0]
        n_eq = A.shape[0] if A is not None else 0
        n_in = C.shape[0] if C is not None else 0
        qp = (_proxqp.dense if form.layout[0] else _proxqp.sparse).QP(n, n_eq, n_in)
        qp.settings.verbose = False
        qp.settings.compute_timings = True
        for key, value in options("proxqp", self.profile, self.time_limit).items():
            setattr(qp.settings, key, value)
        qp.init(H, v["g"], A, v["b"], C, v["l"], v["u"])
        return qp

    def _update(self, form: Form, values: bool, warm: WarmStart | None) -> None:
        H, A, C = form.mats
        matrices = dict(H=H, A=A, C=C) if values else {}
        self._solver.update(**matrices, **form.data[1], **self._params(warm))

    def _run(self, form: Form, warm: WarmStart | None) -> Run:
        qp, problem = self._solver, form.data[0]
        if warm is None:
            qp.settings.initial_guess = _proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.solve()
        else:
            qp.settings.initial_guess = _proxqp.InitialGuess.WARM_START
            qp.solve(warm.x, *_duals(problem, warm))
        info = qp.results.info
        self._last_params = dict(rho=info.rho, mu_eq=info.mu_eq, mu_in=info.mu_in)
        return Run(info.status, int(info.iter), info.run_time * 1e-6,  # microseconds
                   str(info.status).split(".")[-1])

    def _unpack(self, problem: qpsolvers.Problem, form: Form, out: RawSolution) -> None:
        r = self._solver.results
        m = problem.G.shape[0] if problem.G is not None else 0
        out.x = np.array(r.x)
        out.y = np.array(r.y) if problem.A is not None else None
        out.z = np.array(r.z[:m]) if problem.G is not None else None
        out.z_box = np.array(r.z[m:]) if has_box(problem) else None


def _c_matrix(G, box: bool, n: int, dense: bool):
    """C = [G; I] (identity rows only with a box), in the variant's matrix type; None if empty.

    The dense variant stacks with numpy: scipy's ``vstack`` of a lone dense G (no box rows
    beside it) fails ("blocks must be 2-D")."""
    if G is None and not box:
        return None
    if dense:
        return np.vstack([as_dense(G) if G is not None else np.zeros((0, n))] + ([np.eye(n)] if box else []))
    return stack([G, *identity_rows(box, n)], n)


def _duals(problem: qpsolvers.Problem, warm: WarmStart) -> tuple[np.ndarray | None, ...]:
    """(y, z) for proxsuite: z stacks G's and the box's multipliers; None where unknown."""
    y = warm.y if problem.A is not None else None
    parts = ([warm.z] if problem.G is not None else []) + ([warm.z_box] if has_box(problem) else [])
    z = None if not parts or any(p is None for p in parts) else np.concatenate(parts)
    return y, z


def backends() -> dict[str, type[NativeBackend]]:
    """The one backend name this module provides, with its class."""
    return {"proxqp": ProxqpBackend}
