"""The structure-exploiting speed reference: ``solvers.lq.solve_riccati`` as a backend.

It takes the LQ problem itself (an ``LQData``; sessions pass ``ParametricQP.lq``) and only
equality-constrained ones: no bounds, no general rows, no move blocking. Its answer is
returned in the sparse QP form's variables, z = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]
(the layout ``ParametricQP`` documents for that case) with the dynamics multipliers
y = -lambda (its documented sign), so the session judges it with the same residuals as
every QP backend, on the sparse QP it compiles after the clock has stopped.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..types import Status
from . import Backend, RawSolution, WarmStart, _lq_module


class RiccatiBackend(Backend):
    """Backward Riccati recursion and closed-loop rollout: exact, no iterations."""

    accepts = "lq"

    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """Solve an LQData by the Riccati recursion; bounded problems are refused as errors."""
        if problem.has_inequalities():
            return RawSolution(Status.ERROR, message="riccati handles equality-constrained LQ only")
        solve_riccati = _lq_module().solve_riccati
        t0 = time.perf_counter()
        try:
            X, U, lam = solve_riccati(problem)
        except ValueError as exc:  # move blocking, or R + B'PB not positive definite
            return RawSolution(Status.ERROR, message=str(exc))
        solve_time = time.perf_counter() - t0
        z = np.hstack([U, X[1:]]).ravel()
        return RawSolution(Status.OPTIMAL, x=z, y=-lam.ravel(), setup_time=0.0,
                           solve_time=solve_time, extra={"X": X, "U": U})


def backends() -> dict[str, type[Backend]]:
    """The one backend name this module provides, with its class."""
    return {"riccati": RiccatiBackend}
