"""What an ILQR run returns: the plan :class:`ILQRSolution` and its per-iteration history
(:class:`IterationRecord`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from solvers.types import QPResult


@dataclass
class IterationRecord:
    """One ILQR iteration. Entry 0 of a history is the initial nominal (no solve)."""

    iteration: int
    cost: float  # true nonlinear cost of the nominal after this iteration
    alpha: float = float("nan")  # accepted step size (NaN: no step taken)
    backtracks: int = 0
    expected: float = float("nan")  # directional derivative D (< 0 for a descent step)
    status: str = "nominal"  # nominal, accepted, converged, no_descent, line_search_failed, solve_failed
    result: QPResult | None = None
    times: dict[str, float] = field(default_factory=dict)  # jacobians, solve, gains, line_search

    def summary(self) -> dict[str, Any]:
        """The record as a flat dict (the solve's status and time, not the solve itself)."""
        r = self.result
        return {"iteration": self.iteration, "cost": self.cost, "alpha": self.alpha,
                "backtracks": self.backtracks, "expected": self.expected, "status": self.status,
                "solve_status": None if r is None else str(r.status),
                "solve_time": None if r is None else r.solve_time, **self.times}


@dataclass
class ILQRSolution:
    """A plan: nominal X (N+1, nx), U (N, nu), feedback gains K (N, nu, nx) (u = U + K(x - X))."""

    X: np.ndarray
    U: np.ndarray
    K: np.ndarray
    cost: float
    history: list[IterationRecord]
    stop_reason: str
    time: float

    @property
    def results(self) -> list[QPResult]:
        """The solves of the iterations, in order (entry 0, the nominal, has none)."""
        return [h.result for h in self.history if h.result is not None]

    @property
    def costs(self) -> np.ndarray:
        """The true cost after each iteration (entry 0: the initial nominal)."""
        return np.array([h.cost for h in self.history])

    @property
    def converged(self) -> bool:
        """Whether the iterations stopped at a stationary nominal (not at a cap or failure)."""
        return self.stop_reason in ("converged", "no_descent")

    def summary(self) -> list[dict[str, Any]]:
        """The history as a list of flat dicts (``IterationRecord.summary``)."""
        return [h.summary() for h in self.history]
