"""The backend protocol: what a backend gets (:class:`WarmStart`), returns
(:class:`RawSolution`) and implements (:class:`Backend`), and the status words helper
:func:`classify`.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..types import Profile, Status


@dataclass
class WarmStart:
    """An initial guess in qpsolvers' conventions (duals as in ``qpsolvers.Solution``)."""

    x: np.ndarray
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None


@dataclass
class RawSolution:
    """What a backend returns: the solver's answer before any accuracy check.

    ``solve_time`` is the solver library's own work in this call, its setup or update
    included (see ``solvers.types``); ``setup_time`` the backend's preparation outside the
    library (conversions, model builds; 0 when everything was reused).
    """

    status: Status
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None
    iterations: int | None = None
    setup_time: float = float("nan")
    solve_time: float = float("nan")
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


class Backend(abc.ABC):
    """One solver behind a uniform call; an instance lives as long as its session.

    Class attributes say what the session hands over: ``accepts`` is "qp" (a
    qpsolvers.Problem) or "lq" (an LQData); ``lq_form`` the QP form an LQ problem is compiled
    to for this backend; ``warm_starts`` whether a session warm-starts it from its previous
    solution by default.
    """

    accepts: str = "qp"
    lq_form: str = "sparse"
    warm_starts: bool = False

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        self.name = name
        self.profile = profile
        self.time_limit = time_limit

    @abc.abstractmethod
    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """Solve ``problem``, reusing whatever setup is still valid; may raise."""

    def prepare(self, problem: Any) -> None:
        """Build what depends only on ``problem``'s structure (generated code, a compiled
        solver) before the first solve, so that a caller's setup time holds it; may raise.
        The default does nothing: most backends set up in their first solve, timed there
        as its ``setup_time``."""

    def close(self) -> None:
        """Release solver resources."""


def traits(backend: Backend) -> tuple[str, str, bool]:
    """What a session needs to know of a backend: (accepts, lq_form, warm_starts)."""
    return backend.accepts, backend.lq_form, backend.warm_starts


Factory = Callable[[str, Profile, "float | None"], Backend]


def classify(found: bool, x: np.ndarray | None, text: str) -> Status:
    """Normalised status from a solver's success flag and its own status words.

    For interfaces that report no normalised status (qpsolvers, CasADi); a point returned
    without success is INACCURATE, not OPTIMAL, whatever the residuals say.
    """
    if found:
        return Status.OPTIMAL
    t = text.lower().replace("_", " ")
    if "infeas" in t or "unbounded" in t:
        return Status.INFEASIBLE
    if "iter" in t:
        return Status.MAX_ITER
    if "time" in t:
        return Status.TIME_LIMIT
    return Status.INACCURATE if x is not None else Status.ERROR
