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
from solvers.types import QPResult


@dataclass
class ControlOutput:
    """One control step: the commanded input, the solve behind it (if any), diagnostics.

    ``results`` holds every solve the step made (ILQR makes several); ``result`` is the one
    whose statistics the step reports (the last, or the only one).
    """

    u: np.ndarray
    results: list[QPResult] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def result(self) -> QPResult | None:
        return self.results[-1] if self.results else None


def verified(result: QPResult | None, settings: str) -> bool:
    """The suite's verdict on one solve, the only rule by which a controller may apply it:
    ``result.success(settings)`` (status optimal, finite x, residuals within the profile's
    tolerance, optimality certified by duals or a reference cost). A solver's own status
    is its claim; this is the check. Anything else is a failed solve: the controller falls
    back and the step counts as failed in the metrics, the report and the export."""
    return result is not None and result.success(settings)


class Controller(ABC):
    """Base class: ``setup`` builds the problems once (timed), ``control`` runs every step.

    The contract the harness reads (``bench.suites``), declared here with its defaults:

    - ``name``, ``description``;
    - ``uses_backend``: whether ``backend`` picks the solver of an optimisation problem;
    - ``default_backend``: the backend used when none is given;
    - ``uses_horizon``: whether the controller has a prediction horizon (None: as
      ``uses_backend``); the horizon is the constructor's ``horizon`` argument (default
      the scenario's), never written into the scenario;
    - ``supported_backends``: None (every installed backend), names or prefixes ending in
      "/", or a callable ``(installed) -> names``;
    - ``supported_systems``: None (all), or system names and quad counts;
    - ``options_schema``: the options it accepts (``problems.controllers.options``);
      ``validate_options`` checks user input against it before any run starts.
    """

    name: ClassVar[str]
    description: ClassVar[str]
    uses_backend: ClassVar[bool] = False
    default_backend: ClassVar[str | None] = None
    uses_horizon: ClassVar[bool | None] = None
    supported_backends: ClassVar[Sequence[str] | str | Callable[[list[str]], list[str]] | None] = None
    supported_systems: ClassVar[Sequence[str | int] | str | int | None] = None
    options_schema: ClassVar[Mapping[str, Option] | None] = None  # None: not declared yet

    def __init__(self, inst: ScenarioInstance, *, backend: str | None = None,
                 settings: str = "default", horizon: int | None = None, **options: Any) -> None:
        if backend is not None and not self.uses_backend:
            raise ValueError(f"controller {self.name!r} solves no optimisation problem; do not pass a backend")
        if horizon is not None and not self.has_horizon():
            raise ValueError(f"controller {self.name!r} has no prediction horizon; do not pass a horizon")
        if "N" in options and self.has_horizon():  # the thesis' name for the horizon
            n = options.pop("N")
            if horizon is not None and n != horizon:
                raise ValueError(f"controller {self.name!r}: horizon={horizon!r} and option N={n!r} disagree; give one")
            horizon = n
        self.inst = inst
        self.system = inst.system
        self.backend = backend or self.default_backend
        self.settings = settings
        self.options = self.validate_options(options)
        h = horizon if horizon is not None else inst.scenario.horizon
        if isinstance(h, bool) or int(h) != h or int(h) < 1:
            raise ValueError(f"controller {self.name!r}: horizon must be a positive integer, got {h!r}")
        self.horizon = int(h)
        t0 = time.perf_counter()
        self.setup()
        self.setup_time = time.perf_counter() - t0

    @classmethod
    def has_horizon(cls) -> bool:
        """Whether the controller predicts over a horizon (``uses_horizon``, default ``uses_backend``)."""
        return bool(cls.uses_backend if cls.uses_horizon is None else cls.uses_horizon)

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
        x = np.asarray(x, dtype=float)
        if x.shape != (self.system.nx,):
            raise ValueError(f"controller {self.name!r}: state must have {self.system.nx} entries, got {x.shape}")
        if not np.all(np.isfinite(x)):
            bad = [self.system.state_names[i] for i in np.flatnonzero(~np.isfinite(x))]
            raise ValueError(f"controller {self.name!r} got a non-finite state at step {k}: {bad}")
        out = self.control(k, x)
        if not np.all(np.isfinite(out.u)):
            raise FloatingPointError(f"controller {self.name!r} produced a non-finite input at step {k}")
        return out

    def close(self) -> None:
        """Release solver sessions and worker processes."""

    def __enter__(self) -> "Controller":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
