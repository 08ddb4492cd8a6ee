"""The scenario data type (``Scenario``, ``Disturbance``), a built scenario
(``ScenarioInstance``: matrices, reference, start) and the registry the chapter modules
register into (``register``); the readings of the thesis are in ``problems.scenarios``."""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from problems.actuators import Actuators
from problems.models import PayloadSystem, Trim
from problems.reference_state import state_reference
from problems.systems import make_system

SEED_POS_STD = 0.05  # m, payload start perturbation per axis for seed > 0
SEED_ANGLE_STD = 2.0  # deg, cable angle perturbation for seed > 0


@dataclass(frozen=True)
class Disturbance:
    """An additive disturbance from `start` (s) until `end` (s, None: to the end).

    kind "thrust": `value` (N) added to the thrust of quad `quad` (None: every quad);
    kind "force": `value` (3,) world-frame force (N) on the payload (quad None) or on a quad.
    """

    kind: str
    value: float | tuple[float, float, float]
    start: float = 0.0
    end: float | None = None
    quad: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("thrust", "force"):
            raise ValueError(f"disturbance kind must be 'thrust' or 'force', got {self.kind!r}")
        if self.kind == "force" and np.shape(self.value) != (3,):
            raise ValueError("a 'force' disturbance needs a 3-vector value (N, world frame)")

    def active(self, t: float) -> bool:
        """Whether the disturbance acts at time t: in [start, end), with a 1e-12 s margin."""
        return t >= self.start - 1e-12 and (self.end is None or t < self.end - 1e-12)

    def apply(self, t: float, u: np.ndarray, w: np.ndarray, n_quads: int) -> None:
        """Add this disturbance at time t to the plant's input u and force vector w in place."""
        if not self.active(t):
            return
        quads = range(n_quads) if self.quad is None else [self.quad]
        if self.kind == "thrust":
            for k in quads:
                u[4 * k] += float(self.value)
        elif self.quad is None:
            w[0:3] += self.value
        else:
            w[3 + 3 * self.quad: 6 + 3 * self.quad] += self.value


@dataclass(frozen=True)
class Scenario:
    """One benchmark scenario as the thesis states it: system, reference, weights, bounds,
    disturbances and the table it reproduces; ``build()`` makes the arrays."""

    name: str
    description: str
    system: str  # a name of problems.systems.SYSTEMS
    reference: str  # a name of problems.references.REFERENCES
    duration: float  # s
    Q: tuple[float, ...]
    R: tuple[float, ...]
    Qf: tuple[float, ...] | None = None  # None: Q
    reference_params: dict = field(default_factory=dict)
    dt: float = 0.02
    start: tuple[float, float, float] | None = None  # payload start; None: the reference's first point
    cable_angles_deg: tuple[tuple[float, float], ...] | None = None  # formation; None: default
    reference_mode: str = "hover"
    # state bounds in the units they are printed in: positions m, angles deg: name -> (lo, hi)
    state_bounds: dict = field(default_factory=dict)
    # saturate the plant at the rotor limits (MPC constrains them). The thesis states limits
    # for chapter 5 only; the suite keeps them on every plant as the physical actuator, and
    # measured that they never engage in chapters 4 and 6: no clipped step in any of the 16
    # thesis runs of Tables 4.2-4.4 and 6.1 at full duration (metric n_saturated_steps, kept
    # in the regression baseline so that a change is seen)
    rotor_limits: bool = True
    disturbances: tuple[Disturbance, ...] = ()
    controllers: tuple[str, ...] = ()  # the controllers the thesis compares here
    thesis: dict = field(default_factory=dict)  # controller -> (rmse_x, rmse_y, rmse_z) as printed
    table: str = ""
    horizon: int = 50  # default prediction horizon for receding-horizon controllers
    # extra RMSE windows (name, t0, t1) in s, reported beside the full-run RMSE: where the
    # thesis' values cannot cover the whole run (e.g. an approach from far away)
    rmse_windows: tuple[tuple[str, float, float], ...] = ()
    # a table whose claim is about constraints, not RMSE (Table 5.1): the controllers the
    # thesis says keep the state bounds on the plant; the table's other controllers do not
    keeps_constraints: tuple[str, ...] = ()
    # the plant's parameters where they differ from the controllers' model (PayloadSystem
    # keywords, e.g. {"payload_mass": 0.24}): a model mismatch the controllers do not know
    plant_params: dict = field(default_factory=dict)
    # controller -> option defaults on this scenario (a reading of the thesis' setting, written
    # beside the scenario); options given to the controller override them
    controller_options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for w in self.rmse_windows:
            # a window past the (possibly shortened) duration is allowed: its RMSE is NaN
            if len(w) != 3 or not (0.0 <= float(w[1]) < float(w[2])):
                raise ValueError(f"scenario {self.name!r}: rmse_windows entry {w!r} must be "
                                 "(name, t0, t1) in seconds with 0 <= t0 < t1")

    def build(self) -> "ScenarioInstance":
        """The scenario with its system, trim, reference and weights built."""
        return ScenarioInstance(self)


def _diag(values: tuple[float, ...], n: int, what: str) -> np.ndarray:
    """Diagonal weight of size n from the printed entries (see the module docstring)."""
    v = np.ones(n)
    k = min(n, len(values))
    v[:k] = values[:k]
    if np.any(v < 0) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} weights must be finite and non-negative")
    return np.diag(v)


class ScenarioInstance:
    """A built scenario: system, trim, reference samples, full-state reference, weights."""

    def __init__(self, scenario: Scenario) -> None:
        from problems.references import make_reference

        self.scenario = scenario
        #: the controllers' model; ``plant`` is what the closed loop simulates (the same
        #: object unless the scenario declares ``plant_params``)
        self.system: PayloadSystem = make_system(scenario.system)
        self.plant: PayloadSystem = (make_system(scenario.system, scenario.plant_params)
                                     if scenario.plant_params else self.system)
        s = self.system
        self.dt = scenario.dt
        self.n_steps = int(round(scenario.duration / scenario.dt))
        self.cable_angles = (None if scenario.cable_angles_deg is None
                             else np.radians(np.asarray(scenario.cable_angles_deg, float)))
        self.trim: Trim = s.trim(self.cable_angles)
        # sampled over the duration only: receding-horizon windows past the end hold the last
        # sample (ref_window), so no horizon, however long, needs more reference than this
        self.reference = make_reference(scenario.reference, dt=scenario.dt, duration=scenario.duration,
                                        **scenario.reference_params)
        self.Q = _diag(scenario.Q, s.nx, "Q")
        self.Qf = _diag(scenario.Qf or scenario.Q, s.nx, "Qf")
        self.R = _diag(scenario.R, s.nu, "R")
        self.actuators = Actuators.for_system(s)

    @cached_property
    def state_ref(self) -> tuple[np.ndarray, np.ndarray]:
        """(X_ref (T, nx), U_ref (T, nu)) for every reference sample."""
        r = self.reference
        return state_reference(self.system, r.pos, r.vel, r.acc, dt=self.dt,
                               mode=self.scenario.reference_mode, cable_angles=self.cable_angles)

    def ref_window(self, k: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference states (n, nx) and inputs (n, nu) from step k, holding the last sample."""
        X, U = self.state_ref
        idx = np.minimum(np.arange(k, k + n), len(X) - 1)
        return X[idx], U[idx]

    @cached_property
    def x0(self) -> np.ndarray:
        """Initial state: on the reference (its first full-state sample, moving with it), or
        at rest in the hover formation at the scenario's payload start if it names one."""
        if self.scenario.start is None:
            return self.state_ref[0][0].copy()
        x = self.trim.x.copy()
        x[0:6:2] = np.asarray(self.scenario.start, float)
        return x

    def perturbed_start(self, seed: int) -> np.ndarray:
        """The initial state of seed ``seed``: ``x0`` for seed 0; for s > 0 the payload moved by
        N(0, 5 cm) per axis and each cable angle by N(0, 2 deg), drawn from
        ``numpy.random.default_rng(s)`` (the same start for the same seed, on any machine)."""
        x0 = np.array(self.x0, dtype=float)
        if not seed:
            return x0
        rng = np.random.default_rng(int(seed))
        s = self.system
        x0[0:6:2] += rng.normal(0.0, SEED_POS_STD, 3)
        for k in range(s.n_quads):
            for name in (f"alpha{k + 1}", f"beta{k + 1}"):
                x0[s.x_index(name)] += np.radians(rng.normal(0.0, SEED_ANGLE_STD))
        return x0

    @cached_property
    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) over the state in SI units (rad), +-inf where unbounded."""
        s = self.system
        lo, hi = np.full(s.nx, -np.inf), np.full(s.nx, np.inf)
        for name, (a, b) in self.scenario.state_bounds.items():
            i = s.x_index(name)
            scale = 1.0 if name.lstrip("d") in ("xP", "yP", "zP") else np.pi / 180  # m or deg
            lo[i] = -np.inf if a is None else a * scale
            hi[i] = np.inf if b is None else b * scale
        return lo, hi

    def state_violation(self, X: np.ndarray) -> np.ndarray:
        """Per-sample max violation of the declared state bounds (SI units, 0 inside)."""
        lo, hi = self.state_bounds
        v = np.maximum(np.asarray(X) - hi, lo - np.asarray(X))
        return np.maximum(0.0, np.max(v, axis=-1, initial=0.0))


SCENARIOS: dict[str, Scenario] = {}


def register(s: Scenario) -> Scenario:
    """Add a scenario to ``SCENARIOS`` (ValueError on a name taken); returns it."""
    if s.name in SCENARIOS:
        raise ValueError(f"scenario {s.name!r} registered twice")
    SCENARIOS[s.name] = s
    return s


def get_scenario(name: str) -> Scenario:
    """The registered scenario ``name``; ValueError listing the names if there is none."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}") from None

