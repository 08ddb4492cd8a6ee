"""The interface every controller offers the closed loop: built once for a scenario, then
asked for an input every control step."""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Mapping, Sequence

import numpy as np

from problems.controllers.options import Option, OptionError, validate_options
from problems.scenarios import ScenarioInstance
from solvers.types import QPResult, Status, all_finite, get_profile

_HORIZON = Option(int, low=1, nullable=False)


@dataclass
class ControlOutput:
    """One control step: the commanded input, the solve behind it (if any), diagnostics.

    ``results`` holds every solve the step made (ILQR makes several); ``result`` is the one
    whose statistics the step reports (the last, or the only one).
    """

    u: np.ndarray
    results: list[QPResult] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    #: diagnostics that the input does not depend on (e.g. the plan's active-constraint
    #: counts), computed by :meth:`details` after the step's clock stops: a benchmark must
    #: not time its own instrumentation as the controller's work
    deferred: Callable[[], dict[str, Any]] | None = None

    @property
    def result(self) -> QPResult | None:
        """The step's last solve (the one whose solution was applied, or tried), or None."""
        return self.results[-1] if self.results else None

    def details(self) -> dict[str, Any]:
        """``info`` with the deferred diagnostics merged in (computed on the first call)."""
        if self.deferred is not None:
            compute, self.deferred = self.deferred, None
            self.info.update(compute())
        return self.info


def verified(result: QPResult | None, settings: str) -> bool:
    """The suite's verdict on one solve, the only rule by which a controller may apply it:
    ``result.success(settings)`` (status optimal, finite x, residuals within the profile's
    tolerance, optimality certified by duals or a reference cost). A solver's own status
    is its claim; this is the check. Anything else is a failed solve: the controller falls
    back and the step counts as failed in the metrics, the report and the export."""
    return result is not None and result.success(settings)


def failed_solve(backend: str | None, settings: Any, exc: BaseException) -> QPResult:
    """A solve that raised, as a failed result (status error, the exception as its message):
    a backend's crash is a failed solve like any other, recorded, never raised."""
    name = settings if isinstance(settings, str) else getattr(settings, "name", "custom")
    return QPResult(backend=backend or "", status=Status.ERROR, found=False, settings=name,
                    message=f"{type(exc).__name__}: {exc}"[:500])


class Controller(ABC):
    """Base class: ``setup`` builds the problems once (timed), ``control`` runs every step.

    The contract the harness reads (``bench.suites``), declared here with its defaults:

    - ``name``, ``description``;
    - ``uses_backend``: whether ``backend`` picks the solver of an optimisation problem;
    - ``default_backend``: the backend used when none is given;
    - ``uses_horizon``: whether the controller has a prediction horizon (None: as
      ``uses_backend``); ``self.horizon`` is the constructor's ``horizon`` argument (or
      option ``N``; default the scenario's), None for a controller without one, never
      written into the scenario. Reference windows come from the instance
      (``inst.ref_window(k, n)``), which holds the last sample past the reference's end, so
      any horizon works on any scenario;
    - ``supported_backends``: None (every installed backend), names or prefixes ending in
      "/", or a callable ``(installed) -> names``;
    - ``supported_systems``: None (all), or system names and quad counts;
    - ``options_schema``: the options it accepts (``problems.controllers.options``), read
      by ``setup`` from ``self.options`` (typed, defaults filled in);
      ``check_arguments`` checks backend, profile, horizon and options against all this
      without a scenario, so a harness refuses a bad run before any starts;
    - ``table_stand_in``: None, or the name of a controller of the same method that the
      default suite runs in this controller's thesis-table rows when this one is too slow
      for it (the report fills the row with that run and names it; the thesis suite runs
      this controller itself);
    - ``sweep_in_default``: whether the default suite sweeps its backends (False for a
      controller whose subproblems are a QP class another controller's sweep already
      covers; the ``full`` suite sweeps every one);
    - ``accept(result)``: the only rule by which ``control`` may apply a solve.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    uses_backend: ClassVar[bool] = False
    default_backend: ClassVar[str | None] = None
    uses_horizon: ClassVar[bool | None] = None
    supported_backends: ClassVar[Sequence[str] | str | Callable[[list[str]], list[str]] | None] = None
    supported_systems: ClassVar[Sequence[str | int] | str | int | None] = None
    options_schema: ClassVar[Mapping[str, Option] | None] = None  # None: not declared yet
    table_stand_in: ClassVar[str | None] = None
    sweep_in_default: ClassVar[bool] = True

    def __init__(self, inst: ScenarioInstance, *, backend: str | None = None,
                 settings: str = "default", horizon: int | None = None, **options: Any) -> None:
        # the scenario's option defaults for this controller (Scenario.controller_options)
        options = {**getattr(inst.scenario, "controller_options", {}).get(self.name, {}), **options}
        horizon, self.options = self.check_arguments(backend=backend, settings=settings, horizon=horizon,
                                                     options=options)
        self.inst = inst
        self.system = inst.system
        self.backend = backend or self.default_backend
        self.settings = settings
        if not self.has_horizon():
            horizon = None
        elif horizon is None:
            horizon = self._positive_horizon(inst.scenario.horizon)
        self.horizon: int | None = horizon  # the prediction horizon this controller uses (None: it has none)
        t0 = time.perf_counter()
        self.setup()
        self.setup_time = time.perf_counter() - t0

    @classmethod
    def has_horizon(cls) -> bool:
        """Whether the controller predicts over a horizon (``uses_horizon``, default ``uses_backend``)."""
        return bool(cls.uses_backend if cls.uses_horizon is None else cls.uses_horizon)

    @classmethod
    def check_arguments(cls, *, backend: str | None = None, settings: Any = "default",
                        horizon: Any = None, options: Mapping[str, Any] | None = None
                        ) -> tuple[int | None, dict[str, Any]]:
        """Everything the constructor checks before it sees a scenario, so that a harness can
        refuse a bad run before any starts: a backend or an accuracy profile only for a
        controller that solves an optimisation problem (the profile one of
        ``solvers.PROFILES``), a horizon (or option ``N``, its alias) only for one with a
        horizon and then a positive integer, the options against ``options_schema``.
        Returns (the horizon, None for the scenario's; the typed options with defaults).
        Raises ValueError (:class:`OptionError` for options) naming what is wrong."""
        options = dict(options or {})
        if backend is not None and not cls.uses_backend:
            raise ValueError(f"controller {cls.name!r} solves no optimisation problem; do not pass a backend "
                             f"(got {backend!r})")
        if isinstance(settings, str):
            get_profile(settings)  # ValueError naming the profiles for an unknown name
            if settings != "default" and not cls.uses_backend:
                raise ValueError(f"controller {cls.name!r} solves no optimisation problem; do not pass an "
                                 f"accuracy profile (got {settings!r})")
        if "N" in options and cls.has_horizon():  # the thesis' name for the horizon
            n = cls._positive_horizon(options.pop("N"), "option N")
            if horizon is not None and n != cls._positive_horizon(horizon):
                raise ValueError(f"controller {cls.name!r}: horizon={horizon!r} and option N={n!r} disagree; "
                                 "give one")
            horizon = n
        if horizon is not None:
            if not cls.has_horizon():
                raise ValueError(f"controller {cls.name!r} has no prediction horizon; do not pass a horizon "
                                 f"(got {horizon!r})")
            horizon = cls._positive_horizon(horizon)
        return horizon, cls.validate_options(options)

    @classmethod
    def _positive_horizon(cls, value: Any, what: str = "horizon") -> int:
        try:
            return _HORIZON.coerce(value)
        except ValueError:
            raise ValueError(f"controller {cls.name!r}: {what} must be a positive integer, got {value!r}") from None

    @classmethod
    def accepts_option(cls, name: str) -> bool:
        """Whether option ``name`` means something to this controller (any, for an undeclared schema)."""
        return cls.options_schema is None or name in cls.options_schema or (name == "N" and cls.has_horizon())

    @classmethod
    def validate_options(cls, options: Mapping[str, Any]) -> dict[str, Any]:
        """``options`` typed and completed with the schema's defaults; OptionError otherwise."""
        if cls.options_schema is None:
            return dict(options)
        return validate_options(cls.name, cls.options_schema, options)

    def accept(self, result: QPResult | None) -> bool:
        """Whether a solve may be applied: the suite's verdict (:func:`verified`) at this
        controller's accuracy profile."""
        return verified(result, self.settings)

    def setup(self) -> None:
        """Build what the controller needs before the loop starts (gains, problems, sessions)."""

    @abstractmethod
    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """The input for step k at state x."""

    def __call__(self, k: int, x: np.ndarray) -> ControlOutput:
        """``control(k, x)`` with the state checked (shape, finite) and the input checked finite."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.system.nx,):
            raise ValueError(f"controller {self.name!r}: state must have {self.system.nx} entries, got {x.shape}")
        if not all_finite(x):
            bad = [self.system.state_names[i] for i in np.flatnonzero(~np.isfinite(x))]
            raise ValueError(f"controller {self.name!r} got a non-finite state at step {k}: {bad}")
        out = self.control(k, x)
        if not all_finite(out.u):
            raise FloatingPointError(f"controller {self.name!r} produced a non-finite input at step {k}")
        return out

    def close(self) -> None:
        """Release solver sessions and worker processes."""

    def __enter__(self) -> "Controller":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
