"""What the native backends (OSQP, PIQP, ProxQP, Clarabel) share: one solver object per
session, brought to each new problem the cheapest valid way.

A subclass maps a problem to its solver's form (:meth:`NativeBackend._form`: a layout, the
matrices in the solver's format and whatever else it needs) and says how to set up, update
and run its solver. This base picks the path and times the call:

- "vectors": same layout, the same matrix objects: only vectors are passed, nothing is
  refactorised (``Conversions`` keeps converted matrices while the caller's stay the same);
- "values": same layout and sparsity (or dense shape), new numbers: a numeric update;
- "setup": anything else: a new solver object.

Timing (see ``solvers.types`` for the table per backend): ``solve_time`` is everything the
solver library did in this call (setup or update, iterations, polishing), the solver's own
total when it reports one (:attr:`Run.reported`), otherwise our clock around the library
calls; ``setup_time`` is our conversion to the solver's form, outside the library.
"""
from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..types import Profile, Status
from . import Backend, Conversions, RawSolution, WarmStart, same_structure

# statuses after which the solver's iterate is returned (for inspection, judged by residuals)
RETURNS_POINT = (Status.OPTIMAL, Status.INACCURATE, Status.MAX_ITER, Status.TIME_LIMIT)


@dataclass
class Form:
    """A problem in one solver's terms.

    ``layout`` (compared by value) and the sparsity of ``mats`` (compared by identity, then
    by structure) decide the update path; ``data`` is whatever else the subclass needs.
    """

    layout: Any
    mats: tuple
    data: Any = None


@dataclass
class Run:
    """What one solver run reported: its own status code, iterations, its own time for the
    whole call in seconds (None if it reports none), a message and backend extras."""

    code: Any
    iterations: int | None
    reported: float | None
    message: str
    extra: dict[str, Any] = field(default_factory=dict)


class NativeBackend(Backend):
    """One solver object per session, set up once and updated in place."""

    STATUS: ClassVar[dict[Any, Status]] = {}

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self._conv = Conversions()
        self._solver: Any = None
        self._current: Form | None = None

    @abc.abstractmethod
    def _form(self, problem: qpsolvers.Problem) -> Form:
        """The problem in the solver's terms (conversions cached in ``self._conv``)."""

    @abc.abstractmethod
    def _setup(self, form: Form) -> Any:
        """A new solver object holding ``form``."""

    @abc.abstractmethod
    def _update(self, form: Form, values: bool, warm: WarmStart | None) -> None:
        """Pass ``form``'s vectors to ``self._solver``, and its matrix values if ``values``."""

    @abc.abstractmethod
    def _run(self, form: Form, warm: WarmStart | None) -> Run:
        """Solve with ``self._solver`` (from ``warm`` if given, else cold)."""

    @abc.abstractmethod
    def _unpack(self, problem: qpsolvers.Problem, form: Form, out: RawSolution) -> None:
        """Set ``out.x`` and the duals in qpsolvers' conventions from the solver's results."""

    def _path(self, form: Form) -> str:
        old = self._current
        if self._solver is None or old is None or old.layout != form.layout:
            return "setup"
        if all(a is b for a, b in zip(form.mats, old.mats)):
            return "vectors"
        return "values" if all(map(same_structure, form.mats, old.mats)) else "setup"

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        """Set the solver up (or update it in place if the structure is unchanged) and solve."""
        t0 = time.perf_counter()
        form = self._form(problem)
        t1 = time.perf_counter()
        how = self._path(form)
        if how == "setup":
            self._solver, self._current = None, None  # a failed setup leaves nothing stale
            self._solver = self._setup(form)
        else:
            self._update(form, how == "values", warm)
        self._current = form
        run = self._run(form, warm)
        library = time.perf_counter() - t1
        status = self.STATUS.get(run.code, Status.ERROR)
        out = RawSolution(status, iterations=run.iterations, setup_time=t1 - t0,
                          solve_time=library if run.reported is None else run.reported,
                          message=run.message, extra={"update": how, **run.extra})
        if status in RETURNS_POINT:
            self._unpack(problem, form, out)
        return out


def stack(blocks: list, n: int) -> sp.csc_matrix:
    """The blocks (sparse or dense, n columns) stacked as one CSC matrix; (0, n) if none."""
    blocks = [B for B in blocks if B is not None]
    return sp.vstack(blocks, format="csc") if blocks else sp.csc_matrix((0, n))


def identity_rows(box: bool, n: int) -> list:
    """[I_n] when there is a box to stack as rows, else []."""
    return [sp.identity(n, format="csc")] if box else []


def concat(parts: list) -> np.ndarray:
    """The non-None vectors joined (an empty vector if none)."""
    parts = [v for v in parts if v is not None]
    return np.concatenate(parts) if parts else np.zeros(0)
