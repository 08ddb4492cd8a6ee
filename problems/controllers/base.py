"""The interface every controller offers the closed loop: built once for a scenario, then
asked for an input every control step."""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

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


class Controller(ABC):
    """Base class: ``setup`` builds the problems once (timed), ``control`` runs every step.

    Subclasses set ``name``, ``description`` and ``uses_backend`` (whether ``backend`` picks
    the solver of an optimisation problem solved online or offline).
    """

    name: ClassVar[str]
    description: ClassVar[str]
    uses_backend: ClassVar[bool] = False
    default_backend: ClassVar[str | None] = None

    def __init__(self, inst: ScenarioInstance, *, backend: str | None = None,
                 settings: str = "default", **options: Any) -> None:
        if backend is not None and not self.uses_backend:
            raise ValueError(f"controller {self.name!r} solves no optimisation problem; do not pass a backend")
        self.inst = inst
        self.system = inst.system
        self.backend = backend or self.default_backend
        self.settings = settings
        self.options = options
        t0 = time.perf_counter()
        self.setup()
        self.setup_time = time.perf_counter() - t0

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
