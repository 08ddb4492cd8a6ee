"""Data types shared by every backend: statuses, accuracy profiles and the solve result.

This module is the bottom of the suite: it knows nothing of quadrotors, only of QPs.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class Status(str, enum.Enum):
    """Normalised solve status, the same vocabulary for every backend."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"  # the solver returned a point but flagged low accuracy
    INFEASIBLE = "infeasible"  # primal (or dual) infeasibility certificate
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    ERROR = "error"  # exception, crash, unsupported problem, unknown solver status

    def __str__(self) -> str:  # so f-strings and tables print "optimal", not "Status.OPTIMAL"
        return self.value


@dataclass(frozen=True)
class Profile:
    """An accuracy profile as in qpbenchmark: what the solver is asked for, what success means.

    ``tol`` is the bound every residual (primal, dual, duality gap) must meet for a solve to
    count as a success; ``eps_abs``/``eps_rel`` are what each backend's own options are set
    to (None: leave the solver's defaults, the "default" profile).
    """

    name: str
    tol: float
    eps_abs: float | None
    eps_rel: float | None
    max_iter: int | None = None


PROFILES: dict[str, Profile] = {
    # qpbenchmark's "default" profile keeps each solver's own defaults and judges success
    # with the low-accuracy tolerance.
    "default": Profile("default", tol=1e-3, eps_abs=None, eps_rel=None),
    "low": Profile("low", tol=1e-3, eps_abs=1e-3, eps_rel=0.0),
    "mid": Profile("mid", tol=1e-6, eps_abs=1e-6, eps_rel=0.0),
    "high": Profile("high", tol=1e-9, eps_abs=1e-9, eps_rel=0.0),
}


def get_profile(settings: str | Profile) -> Profile:
    """Return the profile named ``settings``; a clear error for an unknown name."""
    if isinstance(settings, Profile):
        return settings
    try:
        return PROFILES[settings]
    except KeyError:
        raise ValueError(
            f"unknown accuracy profile {settings!r}; choose one of {sorted(PROFILES)}"
        ) from None


@dataclass
class QPResult:
    """Everything one solve reports, computed the same way for every backend.

    Times are in seconds. ``setup_time`` is what the backend spent building or updating its
    own data (factorisation, canonicalisation), ``solve_time`` what the solver itself reports
    (or measures around its solve call), ``wall_time`` the whole call including the modelling
    layer (cvxpy compilation, qpsolvers conversions, our own bookkeeping).
    Residuals follow qpsolvers' definitions (``qpsolvers.Solution``) and are NaN when no
    primal point was found; duals are None where a backend does not return them.
    """

    backend: str
    status: Status
    found: bool
    x: np.ndarray | None = None
    y: np.ndarray | None = None  # equality multipliers (A x = b)
    z: np.ndarray | None = None  # inequality multipliers (G x <= h)
    z_box: np.ndarray | None = None  # box multipliers (lb <= x <= ub)
    objective: float = float("nan")
    iterations: int | None = None
    setup_time: float = float("nan")
    solve_time: float = float("nan")
    wall_time: float = float("nan")
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")
    duality_gap: float = float("nan")
    cost_error: float = float("nan")  # |f(x) - f(x_ref)| / max(1, |f(x_ref)|) vs a high-accuracy reference
    settings: str = "default"
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def success(self, profile: str | Profile | None = None) -> bool:
        """Found, and primal, dual residuals and duality gap all within the profile's tolerance."""
        tol = get_profile(profile or self.settings).tol
        if not self.found or self.x is None:
            return False
        res = (self.primal_residual, self.dual_residual, self.duality_gap)
        return all(np.isfinite(r) and r <= tol for r in res if not np.isnan(r)) and np.isfinite(
            self.primal_residual
        )
