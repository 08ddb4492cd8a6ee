"""What a sweep runs: run specifications, their stable ids, the named suites, and the QP
problem classes the micro-benchmarks and the qpbenchmark export pose.

Everything here is generic over the registries (``problems.scenarios.SCENARIOS``,
``problems.controllers.CONTROLLERS``, ``solvers.available_backends()``): a controller,
scenario or backend registered elsewhere joins every suite without a change here.

The controller contract this module reads (declared with defaults on
``problems.controllers.base.Controller``):

- ``uses_backend``: an optimisation-based controller, swept over backends;
- ``has_horizon()`` (``uses_horizon``, default ``uses_backend``): its problem has a
  prediction horizon, the constructor's ``horizon`` (the runner passes the spec's);
- ``supported_backends``: a callable ``(installed names) -> names`` or an iterable of names
  or prefixes ending in "/" (e.g. ``("riccati", "osqp", "qpsolvers/")``); None: all;
- ``supported_systems``: system names (``"one"``, ``"two-single"``...) or quad counts it can
  control; None: all;
- ``check_arguments`` / ``accepts_option``: backend, profile, horizon and options checked
  against the declared ``options_schema``.

Validation: :func:`build_specs` (the API behind ``cablebench run``) refuses a bad selection
with a :class:`SpecError` naming the argument, the bad value and what is accepted, before
any run starts; :func:`validate_specs` checks specs made any other way. A value that is
named (a scenario, controller, backend, profile, horizon, option) must apply to at least one
run; combinations that do not apply (a one-quad scenario for a two-quad controller, a
backend of another controller) are left out of a grid.

Seeds: seed 0 is the scenario as the thesis states it; seed s > 0 perturbs the initial state
reproducibly (``numpy.random.default_rng(s)``): the payload (and with it the whole formation)
moves by N(0, 5 cm) per axis and every cable angle by N(0, 2 deg) (see ``bench.runner``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Iterable

import numpy as np

# ---- suite constants (documented in the README) ------------------------------------------
SHORT_HORIZON = 10  # prediction horizon of the default suite's short runs
SHORT_DURATION = 0.6  # s (30 steps at dt = 0.02 s): each (optimisation-based controller, backend) pair
SYSTEM_DURATION = 2.0  # s: every controller with its default backend on both thesis systems
DEFAULT_TIME_LIMIT = 10.0  # s per system run of the default suite (2 s of closed loop: 5 x real
#   time, setup included)
TABLE_STEP_BUDGET = 0.1  # s of CPU per planned step of a default-suite table run (5 control periods) ...
TABLE_SETUP_ALLOWANCE = 60.0  # ... plus this for its setup (a cold stage-library build takes ~20 s)
BASELINE_TIME_LIMIT = 60.0  # s per baseline run: the two-quad NMPC (IPOPT, taut-cable rows, far start) needs ~40 s
SHORT_TIME_LIMIT = 4.5  # s per backend-sweep run of the default suite (30 steps at N = 10): 1.5 s of
#   setup and 0.1 s (5 control periods) per step; slower is recorded as a timeout. Each timeout costs
#   the sweep its whole limit (5 s made the default run exceed 5 minutes); at 3 s casadi/ipopt, the
#   NMPC's default, timed out at 3.07 s (measured), so the NLP comparison lost its reference solver
SKIP_AFTER_TIMEOUTS = 2  # default suite: a backend that timed out this often is skipped for the rest
BASELINE_DURATION = 2.0  # s, regression baseline: optimisation-based controllers, default backend
MPC_LMPC_SCENARIO = "t5.1-spiral"  # the [mpc] study's QP backend sweep (two quads, Table 5.1)
MPC_LONG_HORIZON, MPC_LONG_STEPS = 200, 300  # ... also at N = 200, truncated to 300 steps (6 s)
MPC_STEP_BUDGET = 0.25  # s per planned step (12.5 control periods): the mpc suite's per-run limit
SUITES = {
    "default": "the thesis tables at full duration, each table's controllers with their default backend "
               "(a controller too slow for it by its stand-in: nmpc's rows by nmpc_rti; "
               f"{TABLE_STEP_BUDGET:g} s per step + {TABLE_SETUP_ALLOWANCE:g} s as the run's limit); every "
               "controller with its default backend on a one- "
               f"and a two-quad scenario where the tables do not already run it ({SYSTEM_DURATION:g} s); each "
               f"optimisation-based controller through every installed backend on its thesis system, on a "
               f"scenario that starts on its reference (horizon {SHORT_HORIZON}, {SHORT_DURATION:g} s); "
               f"{DEFAULT_TIME_LIMIT:g} s limit per run ({SHORT_TIME_LIMIT:g} s in the backend sweep); a backend "
               f"that timed out {SKIP_AFTER_TIMEOUTS} times is skipped for the rest of the sweep",
    "thesis": "every thesis table at thesis scale: each table's controllers, default backend, full duration",
    "mpc": f"the [mpc] study: lmpc on {MPC_LMPC_SCENARIO} through every QP backend it supports at N = 50 "
           f"(full duration) and N = {MPC_LONG_HORIZON} ({MPC_LONG_STEPS} steps); nmpc on every Table 5.2 "
           "scenario through every backend it supports; on every chapter-5 scenario (and the three-quad "
           "x5-*) every controller it compares, plus nmpc_rti where nmpc is, default backend, full duration; "
           f"{MPC_STEP_BUDGET:g} s per planned step as the run's time limit; a backend is skipped after 1 timeout",
    "full": "every scenario x every compatible controller x every compatible backend, full duration",
    "baseline": "the regression-check suite behind results/baselines (small, deterministic)",
}
_QUADS = {"one": 1, "two": 2, "two-single": 2, "three": 3}


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run. ``None`` fields mean "the scenario's / controller's default"."""

    scenario: str
    controller: str
    backend: str | None = None
    settings: str = "default"
    horizon: int | None = None
    seed: int = 0
    repeat: int = 0
    n_steps: int | None = None  # truncate the run to this many steps (the scenario is unchanged)
    substeps: int = 4
    duration: float | None = None  # override the scenario's duration (reference and plans re-sampled)
    options: tuple[tuple[str, Any], ...] = ()  # controller options, sorted (key, value) pairs
    time_limit: float | None = None  # s for this run (None: the sweep's); not part of the run_id

    # fields that say how a run is executed, not what is run: left out of the run_id, so that
    # resuming a sweep with another time limit does not redo its finished runs
    NOT_IDENTITY: ClassVar[tuple[str, ...]] = ("time_limit",)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["options"] = dict(self.options)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        known = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        kw["options"] = tuple(sorted(dict(kw.get("options") or {}).items()))
        return cls(**kw)

    @property
    def run_id(self) -> str:
        """A stable 12-hex-digit hash of the spec. Fields at their default are left out of
        the hash, so adding a defaulted field later keeps every existing id."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        d = {k: v for k, v in self.to_dict().items()
             if v != defaults[k] and not (k == "options" and not v) and k not in self.NOT_IDENTITY}
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]

    def label(self) -> str:
        parts = [self.scenario, self.controller]
        if self.backend:
            parts.append(self.backend)
        if self.settings != "default":
            parts.append(self.settings)
        if self.horizon is not None:
            parts.append(f"N={self.horizon}")
        if self.duration is not None:
            parts.append(f"T={self.duration:g}s")
        if self.n_steps is not None:
            parts.append(f"steps={self.n_steps}")
        if self.seed:
            parts.append(f"seed={self.seed}")
        if self.repeat:
            parts.append(f"rep={self.repeat}")
        return " ".join(parts)


# ---- registries --------------------------------------------------------------------------
def installed_backends() -> list[str]:
    """``solvers.available_backends()``: the QP backends importable here."""
    from solvers import available_backends

    return list(available_backends())


def scenarios() -> dict:
    from problems.scenarios import SCENARIOS

    return SCENARIOS


def controllers() -> dict:
    from problems.controllers import CONTROLLERS

    return CONTROLLERS


def n_quads(system: str) -> int:
    if system in _QUADS:
        return _QUADS[system]
    from problems.systems import make_system

    return make_system(system).n_quads


def uses_horizon(cls) -> bool:
    """Whether controller class ``cls`` has a prediction horizon (``Controller.has_horizon``)."""
    return cls.has_horizon()


def backends_for(cls, installed: list[str] | None = None) -> list[str]:
    """The installed backends controller class ``cls`` can run on ([] if it uses none)."""
    if not cls.uses_backend:
        return []
    installed = installed_backends() if installed is None else list(installed)
    hook = cls.supported_backends
    if hook is None:
        return installed
    if callable(hook):  # trusted as given: a controller may name backends beyond the QP registry
        return list(hook(installed))
    pats = [hook] if isinstance(hook, str) else list(hook)
    exact = [p for p in pats if not p.endswith("/") and p not in installed]
    return [b for b in installed if any(b == p or (p.endswith("/") and b.startswith(p)) for p in pats)] + exact


def usable_backends(cls, installed: list[str] | None = None) -> list[str]:
    """The backends a run of ``cls`` may name: those of :func:`backends_for` (what suites
    sweep), and the controller's own default (a declaration trusted like a callable hook:
    e.g. nmpc_rti's casadi/piqp is its own CasADi QP call, not a registry backend)."""
    out = backends_for(cls, installed)
    if cls.uses_backend and cls.default_backend is not None and cls.default_backend not in out:
        out.append(cls.default_backend)
    return out


def supports(cls, scenario) -> bool:
    """Whether controller class ``cls`` can control the scenario's system."""
    allowed = cls.supported_systems
    if allowed is None:
        return True
    allowed = [allowed] if isinstance(allowed, (str, int)) else list(allowed)
    return scenario.system in allowed or n_quads(scenario.system) in allowed


def duration_free(sc) -> bool:
    """Whether the scenario's reference keeps its shape and speed when its duration is cut
    (a periodic reference with its own ``period``, like the eight and the spiral); piecewise
    paths are re-timed to their duration and would get faster instead."""
    import inspect

    try:
        from problems.references import REFERENCES

        return "period" in inspect.signature(REFERENCES[sc.reference]).parameters
    except Exception:
        return False


def starts_on_reference(sc) -> bool:
    """Whether the scenario starts on its reference (no named payload start, or one at the
    reference's first point); the chapter-5 scenarios start up to 1.8 m away, which makes
    the first solves of a closed loop far costlier than the rest."""
    if sc.start is None:
        return True
    try:
        from problems.references import make_reference

        first = make_reference(sc.reference, **sc.reference_params).pos[0]
    except Exception:
        return False
    return bool(np.allclose(first, sc.start, atol=1e-9))


def _chapters(controller: str | None) -> set[str]:
    """The thesis chapters whose tables compare ``controller``."""
    return {s.table.split(".")[0] for s in scenarios().values() if s.table and controller in s.controllers}


def representative(system_quads: int, controller: str | None = None, *, prefer_duration_free: bool = False,
                   prefer_on_reference: bool = False):
    """The scenario that stands for a system in the default suite: among registered scenarios
    with that many quads, the first by these preferences, most important first:
    (with ``prefer_on_reference``) one that starts on its reference; a thesis-table scenario
    comparing ``controller``; one from a chapter whose tables compare ``controller``; (with
    ``prefer_duration_free``) one whose reference can be shortened; any thesis-table scenario.
    Registry order breaks ties."""
    pool = [s for s in scenarios().values() if n_quads(s.system) == system_quads]
    if not pool:
        return None
    chapters = _chapters(controller)

    def score(s):
        return ((starts_on_reference(s) if prefer_on_reference else True),
                bool(s.table) and controller in s.controllers,
                bool(s.table) and s.table.split(".")[0] in chapters,
                duration_free(s) if prefer_duration_free else True,
                bool(s.table))

    return max(pool, key=score)  # max keeps the first of equal scores


def _short(sc, duration: float = SHORT_DURATION) -> dict:
    """How a suite shortens a scenario to ``duration``: cut its duration when the reference
    allows it (offline plans then shrink too), else truncate the run."""
    if duration >= sc.duration:
        return {}
    if duration_free(sc):
        return {"duration": duration}
    return {"n_steps": int(round(duration / sc.dt))}


def thesis_quads(cls, name: str) -> int:
    """The system size a controller is compared on in the thesis (1 if no table lists it)."""
    for sc in scenarios().values():
        if sc.table and name in sc.controllers and supports(cls, sc):
            return n_quads(sc.system)
    return 1 if supports(cls, representative(1) or _NoScenario()) else 2


class _NoScenario:
    system = "one"


# ---- suites ------------------------------------------------------------------------------
def _spec(scenario: str, controller: str, backend: str | None, **kw) -> RunSpec:
    kw = {k: v for k, v in kw.items() if v is not None or k in ("backend",)}
    return RunSpec(scenario=scenario, controller=controller, backend=backend, **kw)


def _dedupe(specs: Iterable[RunSpec]) -> list[RunSpec]:
    seen, out = set(), []
    for s in specs:
        if s.run_id not in seen:
            seen.add(s.run_id)
            out.append(s)
    return out


def _default_suite() -> list[RunSpec]:
    ctrls, scs = controllers(), scenarios()
    installed = installed_backends()
    tables: list[RunSpec] = []
    # 1. the thesis tables at full duration: each table's controllers (or their declared
    #    stand-in, Controller.table_stand_in) with their default backend
    for sc in scs.values():
        if not sc.table:
            continue
        limit = TABLE_SETUP_ALLOWANCE + TABLE_STEP_BUDGET * round(sc.duration / sc.dt)
        for c in sc.controllers:
            cls = ctrls.get(c)
            stand = getattr(cls, "table_stand_in", None)
            if stand in ctrls:
                c, cls = stand, ctrls[stand]
            if cls is None or not supports(cls, sc):
                continue
            tables.append(_spec(sc.name, c, None, time_limit=limit))
    # 3. each optimisation-based controller through every installed backend, on its thesis system
    sweeps: list[RunSpec] = []
    for c, cls in ctrls.items():
        if not cls.uses_backend or not getattr(cls, "sweep_in_default", True):
            continue
        sc = representative(thesis_quads(cls, c), c, prefer_duration_free=True, prefer_on_reference=True)
        if sc is None or not supports(cls, sc):
            continue
        for b in backends_for(cls, installed):
            sweeps.append(_spec(sc.name, c, b, horizon=SHORT_HORIZON if uses_horizon(cls) else None,
                                time_limit=SHORT_TIME_LIMIT, **_short(sc, SHORT_DURATION)))
    # 2. every controller with its default backend on both thesis systems, unless 1 or 3 runs it there
    covered = {(s.controller, n_quads(scs[s.scenario].system)) for s in tables + sweeps}
    systems: list[RunSpec] = []
    for quads in (1, 2):
        for c, cls in ctrls.items():
            if (c, quads) in covered:
                continue
            sc = representative(quads, c, prefer_duration_free=cls.uses_backend,
                                prefer_on_reference=cls.uses_backend)
            if sc is None or not supports(cls, sc):
                continue
            if cls.uses_backend:
                systems.append(_spec(sc.name, c, None, horizon=SHORT_HORIZON if uses_horizon(cls) else None,
                                     time_limit=DEFAULT_TIME_LIMIT, **_short(sc, SYSTEM_DURATION)))
            else:
                systems.append(_spec(sc.name, c, None, time_limit=DEFAULT_TIME_LIMIT))
    return _dedupe(tables + systems + sweeps)


def _thesis_suite() -> list[RunSpec]:
    """Each table's controllers themselves (nmpc solved to convergence) and their declared
    stand-ins, default backend, full duration."""
    ctrls = controllers()
    names = lambda sc: [n for c in sc.controllers for n in (c, getattr(ctrls.get(c), "table_stand_in", None))]
    specs = [_spec(sc.name, c, None) for sc in scenarios().values() if sc.table
             for c in names(sc) if c in ctrls and supports(ctrls[c], sc)]
    return _dedupe(specs)


def _full_suite() -> list[RunSpec]:
    ctrls = controllers()
    installed = installed_backends()
    specs = []
    for sc in scenarios().values():
        for c, cls in ctrls.items():
            if not supports(cls, sc):
                continue
            for b in backends_for(cls, installed) or [None]:
                specs.append(_spec(sc.name, c, b))
    return _dedupe(specs)


def _baseline_suite() -> list[RunSpec]:
    """Small and deterministic: every non-optimisation controller (PD, LQR...) on every
    chapter-4 table scenario at full length; every optimisation-based controller with its
    default backend on a one- and a two-quad scenario, shortened to 2 s."""
    ctrls = controllers()
    specs = []
    for sc in scenarios().values():
        if not sc.table.startswith("4."):
            continue
        for c, cls in ctrls.items():
            if not cls.uses_backend and supports(cls, sc):
                specs.append(_spec(sc.name, c, None))
    for quads in (1, 2):
        for c, cls in ctrls.items():
            sc = representative(quads, c, prefer_duration_free=True)
            if cls.uses_backend and sc is not None and supports(cls, sc):
                short = {"duration": BASELINE_DURATION} if duration_free(sc) else \
                    {"n_steps": int(round(BASELINE_DURATION / sc.dt))}
                specs.append(_spec(sc.name, c, None, horizon=SHORT_HORIZON if uses_horizon(cls) else None,
                                   **short))
    return _dedupe([dataclasses.replace(x, time_limit=BASELINE_TIME_LIMIT) for x in specs])


def _mpc_suite() -> list[RunSpec]:
    """The [mpc] study (thesis chapter 5), one command for the closing note's tables:

    1. lmpc on ``MPC_LMPC_SCENARIO`` through every QP backend it supports at the scenario's
       horizon (N = 50) for the
       whole scenario (1500 steps), and at N = ``MPC_LONG_HORIZON`` for ``MPC_LONG_STEPS``
       steps (a timing table: 300 steps cover the start-up transient and 5 s of tracking,
       at a fifth of the cost of 1500);
    2. nmpc on every Table 5.2 scenario (the scenarios whose table compares it) through every
       backend it supports, at the scenario's horizon, whole scenario;
    3. on every chapter-5 scenario (tables 5.x and the three-quad x5-* scenarios) every
       controller it compares, plus nmpc_rti where nmpc is compared, default backend, whole
       scenario (a run of 1 or 2 with the same backend is not repeated).

    Per-run limit: ``MPC_STEP_BUDGET`` s per planned step (375 s for 1500 steps; a backend
    slower than 12.5 control periods per step on average is recorded as a timeout)."""
    ctrls, scs = controllers(), scenarios()
    installed = installed_backends()
    ch5 = [sc for sc in scs.values() if sc.table.startswith("5.") or sc.name.startswith("x5")]
    specs: list[RunSpec] = []
    if MPC_LMPC_SCENARIO in scs and "lmpc" in ctrls:
        for b in backends_for(ctrls["lmpc"], installed):
            specs.append(_spec(MPC_LMPC_SCENARIO, "lmpc", b))  # the scenario's horizon, N = 50
            specs.append(_spec(MPC_LMPC_SCENARIO, "lmpc", b, horizon=MPC_LONG_HORIZON, n_steps=MPC_LONG_STEPS))
    if "nmpc" in ctrls:
        for sc in ch5:
            if sc.table and "nmpc" in sc.controllers and supports(ctrls["nmpc"], sc):
                specs += [_spec(sc.name, "nmpc", b) for b in backends_for(ctrls["nmpc"], installed)]
    for sc in ch5:
        for c in dict.fromkeys(list(sc.controllers) + (["nmpc_rti"] if "nmpc" in sc.controllers else [])):
            cls = ctrls.get(c)
            if cls is not None and supports(cls, sc):  # the default backend by name: one run, not two
                specs.append(_spec(sc.name, c, cls.default_backend if cls.uses_backend else None))
    out = []
    for x in _dedupe(specs):
        steps = x.n_steps or int(round(scs[x.scenario].duration / scs[x.scenario].dt))
        out.append(dataclasses.replace(x, time_limit=MPC_STEP_BUDGET * steps))
    return out


_BUILDERS = {"default": _default_suite, "thesis": _thesis_suite, "mpc": _mpc_suite, "full": _full_suite,
             "baseline": _baseline_suite}
_SKIP_AFTER = {"default": SKIP_AFTER_TIMEOUTS, "mpc": 1}  # suites that skip a backend after K timeouts


def skip_after_timeouts(suite_name: str | None) -> int | None:
    """How many timeouts of a backend the named suite tolerates before it skips the backend's
    remaining runs (None: never skips). mpc: 1, since a backend too slow at N = 50 is slower
    still at N = 200, and a Table 5.2 scenario costs up to 375 s."""
    return _SKIP_AFTER.get(suite_name or "")


def suite(name: str) -> list[RunSpec]:
    """The named suite's runs (``SUITES``)."""
    if name not in _BUILDERS:
        raise SpecError("suite", name, f"unknown suite; accepted: {_names(_BUILDERS)}")
    return _BUILDERS[name]()


def _split(values) -> list[str]:
    out: list[str] = []
    if isinstance(values, (str, int)):
        values = [values]
    for v in values or []:
        out += [p.strip() for p in str(v).split(",") if p.strip()]
    return out


# ---- validation ------------------------------------------------------------------------------
#: build_specs argument / RunSpec field -> the `cablebench run` flag that sets it
FLAGS = {"suite": "--suite", "scenario": "--scenario", "controller": "--controller", "backend": "--backend",
         "settings": "--settings", "horizon": "--horizon", "seeds": "--seed", "seed": "--seed",
         "repeats": "--repeats", "repeat": "--repeats", "n_steps": "--steps", "duration": "--duration",
         "substeps": "--substeps", "options": "--option", "time_limit": "--time-limit"}
RESERVED_OPTIONS = ("horizon", "backend", "settings")  # constructor arguments, set by their own fields


class SpecError(ValueError):
    """A selection or run spec that cannot run, refused before any run starts: ``field`` is
    the argument at fault (a build_specs keyword or RunSpec field; ``FLAGS`` names its CLI
    flag), ``value`` the bad value, ``problem`` what is wrong and what is accepted."""

    def __init__(self, field: str, value: Any, problem: str) -> None:
        self.field, self.value, self.problem = field, value, problem
        super().__init__(self.message(field))

    def message(self, name: str | None = None) -> str:
        """One line: ``name`` (default: the field), the value, the problem."""
        return f"{name or self.field} {_show(self.value)}: {self.problem}"

    def for_cli(self) -> str:
        return self.message(FLAGS.get(self.field, self.field))


def _show(value: Any) -> str:
    return value if isinstance(value, str) else repr(value)


def _names(values: Iterable[Any]) -> str:
    return ", ".join(str(v) for v in values) or "none"


def _integer(field: str, value: Any, low: int) -> int:
    """``value`` as an integer >= ``low`` (an integral float or a numeric string too)."""
    try:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        out = int(value)
    except (TypeError, ValueError, OverflowError):
        raise SpecError(field, value, f"not an integer; accepted: an integer >= {low}") from None
    if out < low:
        raise SpecError(field, value, f"out of range; accepted: an integer >= {low}")
    return out


def _positive(field: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise SpecError(field, value, "not a number; accepted: a number > 0") from None
    if not (math.isfinite(out) and out > 0):
        raise SpecError(field, value, "out of range; accepted: a finite number > 0")
    return out


def _option_text(options: dict) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in options.items())


def _systems(cls) -> str:
    allowed = cls.supported_systems
    allowed = [allowed] if isinstance(allowed, (str, int)) else list(allowed or [])
    return " or ".join(f"{a}-quad systems" if isinstance(a, int) else f"system {a!r}" for a in allowed)


def validate_spec(spec: RunSpec, *, allowed: dict[str, list[str]] | None = None) -> None:
    """Refuse a spec that cannot run (SpecError naming the field, the value, what is
    accepted): unknown names, a scenario the controller cannot control, a backend it cannot
    use, a profile or horizon it has no use for, numbers out of range, options its schema
    refuses (``Controller.check_arguments``). ``allowed``: controller -> its backends, if
    already computed."""
    from solvers.types import PROFILES

    scs, ctrls = scenarios(), controllers()
    if spec.scenario not in scs:
        raise SpecError("scenario", spec.scenario, f"unknown scenario; accepted: {_names(scs)}")
    if spec.controller not in ctrls:
        raise SpecError("controller", spec.controller, f"unknown controller; accepted: {_names(ctrls)}")
    sc, cls = scs[spec.scenario], ctrls[spec.controller]
    if not supports(cls, sc):
        raise SpecError("controller", spec.controller, f"cannot control scenario {sc.name!r} (system "
                        f"{sc.system!r}); accepted: {_systems(cls)}")
    if spec.backend is not None and not cls.uses_backend:
        raise SpecError("backend", spec.backend, f"controller {spec.controller!r} solves no optimisation "
                                                 "problem; give no backend")
    if spec.backend is not None:
        ok = allowed[spec.controller] if allowed and spec.controller in allowed else usable_backends(cls)
        if spec.backend not in ok:
            raise SpecError("backend", spec.backend, f"not a backend of controller {spec.controller!r}; "
                                                     f"accepted: {_names(ok)}")
    if spec.settings not in PROFILES:
        raise SpecError("settings", spec.settings, f"unknown accuracy profile; accepted: {_names(PROFILES)}")
    if spec.settings != "default" and not cls.uses_backend:
        raise SpecError("settings", spec.settings, f"controller {spec.controller!r} solves no optimisation "
                                                   "problem; give no accuracy profile")
    if spec.horizon is not None:
        if not cls.has_horizon():
            raise SpecError("horizon", spec.horizon, f"controller {spec.controller!r} has no prediction "
                                                     "horizon; give no horizon")
        _integer("horizon", spec.horizon, 1)
    _integer("seed", spec.seed, 0)
    _integer("repeat", spec.repeat, 0)
    _integer("substeps", spec.substeps, 1)
    if spec.n_steps is not None:
        _integer("n_steps", spec.n_steps, 1)
    if spec.duration is not None:
        _positive("duration", spec.duration)
        if round(float(spec.duration) / sc.dt) < 1:
            raise SpecError("duration", spec.duration, f"shorter than one control step of scenario "
                                                       f"{sc.name!r}; accepted: >= {sc.dt:g} s")
    if spec.time_limit is not None:
        _positive("time_limit", spec.time_limit)
    options = dict(spec.options)
    for key in options:
        if key in RESERVED_OPTIONS:
            raise SpecError("options", _option_text(options), f"{key!r} is not a controller option: set it "
                                                              f"with the {key} field ({FLAGS[key]})")
    try:
        cls.check_arguments(backend=spec.backend, settings=spec.settings, horizon=spec.horizon, options=options)
    except ValueError as exc:  # with the fields above checked, only the options are left
        raise SpecError("options", _option_text(options), str(exc)) from None


def validate_specs(specs: Iterable[RunSpec]) -> None:
    """:func:`validate_spec` for every spec (the backend lists computed once)."""
    installed = installed_backends()
    allowed = {c: usable_backends(cls, installed) for c, cls in controllers().items()}
    for s in specs:
        validate_spec(s, allowed=allowed)


def build_specs(suite_name: str | None = None, *, scenario=None, controller=None, backend=None,
                settings=None, horizon=None, seeds=None, repeats: int = 1, n_steps: int | None = None,
                duration: float | None = None, substeps: int | None = None,
                options: dict | None = None) -> list[RunSpec]:
    """The runs one ``cablebench run`` asks for, validated (SpecError before any run).

    With a suite name (or with no selection at all, the default suite) the suite's runs are
    filtered by the given scenarios / controllers / backends and overridden by the given
    settings / horizons / steps, then multiplied by seeds and repeats. With ``scenario`` or
    ``controller`` and no suite, the explicit grid: scenarios (all if none) x controllers
    (all compatible if none) x backends (given ones the controller can use, ``all``, or the
    controller's default); pairs that do not apply are left out. Settings go to
    optimisation-based controllers, horizons to those with a horizon, each option to the
    controllers that declare it; a value that applies to no run is an error."""
    from solvers.types import PROFILES

    sc_names, c_names, b_names = _split(scenario), _split(controller), _split(backend)
    settings_l = _split(settings) or None
    horizons = [_integer("horizon", h, 1) for h in _split(horizon)] or None
    seeds_l = [_integer("seeds", s, 0) for s in _split(seeds)] or [0]
    repeats = _integer("repeats", repeats, 1)
    n_steps = None if n_steps is None else _integer("n_steps", n_steps, 1)
    substeps = None if substeps is None else _integer("substeps", substeps, 1)
    duration = None if duration is None else _positive("duration", duration)
    options = dict(options or {})
    ctrls, scs = controllers(), scenarios()
    for n in sc_names:
        if n not in scs:
            raise SpecError("scenario", n, f"unknown scenario; accepted: {_names(scs)}")
    for n in c_names:
        if n not in ctrls:
            raise SpecError("controller", n, f"unknown controller; accepted: {_names(ctrls)}")
    for st in settings_l or []:
        if st not in PROFILES:
            raise SpecError("settings", st, f"unknown accuracy profile; accepted: {_names(PROFILES)}")
    installed = installed_backends()
    allowed = {c: usable_backends(cls, installed) for c, cls in ctrls.items()}
    every_backend = list(dict.fromkeys(b for c in (c_names or ctrls) for b in allowed[c]))
    whose = f"controller {', '.join(c_names)}" if c_names else "any controller"
    for b in b_names:
        if b != "all" and not every_backend:
            raise SpecError("backend", b, f"{whose} solves no optimisation problem; give no backend")
        if b != "all" and b not in every_backend:
            raise SpecError("backend", b, f"not a backend of {whose}; accepted: {_names(every_backend)}")
    if suite_name is None and (sc_names or c_names):
        base = []
        for sn in sc_names or list(scs):
            for cn in c_names or list(ctrls):
                cls = ctrls[cn]
                if not supports(cls, scs[sn]):
                    continue
                if not cls.uses_backend:
                    bs = [None]
                elif not b_names:
                    bs = [None]
                elif b_names == ["all"]:
                    bs = backends_for(cls, installed) or [None]
                else:
                    bs = [b for b in b_names if b in allowed[cn]]
                base += [_spec(sn, cn, b) for b in bs]
        for cn in c_names:
            if not any(s.controller == cn for s in base):
                cls = ctrls[cn]
                where = [n for n in (sc_names or scs) if supports(cls, scs[n])]
                raise SpecError("controller", cn, f"can run on none of the selected scenarios ({_names(sc_names)})"
                                + (f" with backend {_names(b_names)}" if where and b_names else "")
                                + f"; accepted: {_systems(cls) or 'every system'}")
        for sn in sc_names:
            if not any(s.scenario == sn for s in base):
                raise SpecError("scenario", sn, f"none of the selected controllers ({_names(c_names)}) can control "
                                                f"it (system {scs[sn].system!r})")
    else:
        name = suite_name or "default"
        base = suite(name)
        for fld, names in (("scenario", sc_names), ("controller", c_names)):
            if names:
                kept = [s for s in base if getattr(s, fld) in names]
                if not kept:
                    raise SpecError(fld, names[0], f"not in suite {name!r}; accepted: "
                                                   f"{_names(dict.fromkeys(getattr(s, fld) for s in base))}")
                base = kept
        if b_names and b_names != ["all"]:
            kept = [s for s in base if s.backend in b_names or (s.backend is None and not ctrls[s.controller].uses_backend)]
            if not any(s.backend in b_names for s in kept):
                raise SpecError("backend", b_names[0], f"not a backend of suite {name!r}'s selection; accepted: "
                                                       f"{_names(dict.fromkeys(s.backend for s in base if s.backend))}")
            base = kept
    selected = list(dict.fromkeys(s.controller for s in base))
    optimising = [c for c in selected if ctrls[c].uses_backend]
    if b_names and not optimising:
        raise SpecError("backend", b_names[0], f"the selected controllers ({_names(selected)}) solve no optimisation "
                                               "problem; give no backend")
    if settings_l and not optimising:
        raise SpecError("settings", settings_l[0], f"the selected controllers ({_names(selected)}) solve no "
                                                   "optimisation problem; give no accuracy profile")
    if horizons and not any(ctrls[c].has_horizon() for c in selected):
        raise SpecError("horizon", horizons[0], f"the selected controllers ({_names(selected)}) have no prediction "
                                                "horizon; give no horizon")
    for key in options:
        if key in RESERVED_OPTIONS:
            raise SpecError("options", _option_text({key: options[key]}),
                            f"{key!r} is not a controller option: set it with the {key} argument ({FLAGS[key]})")
        if not any(ctrls[c].accepts_option(key) for c in selected):
            known = "; ".join(f"{c}: {_names(ctrls[c].options_schema or {})}" for c in selected)
            raise SpecError("options", _option_text({key: options[key]}),
                            f"no selected controller has option {key!r}; accepted: {known}")
    if "N" in options:  # the thesis' name of the horizon: one spelling, one run_id
        if horizons:
            raise SpecError("options", _option_text({"N": options["N"]}), f"the horizon is given twice (horizon "
                                                                          f"{_names(horizons)}); give it once")
        try:
            horizons = [_integer("horizon", options["N"], 1)]
        except SpecError as exc:
            raise SpecError("options", _option_text({"N": options["N"]}), exc.problem) from None
        del options["N"]
    out = []
    for s in base:
        cls = ctrls[s.controller]
        opts = tuple(sorted((k, v) for k, v in options.items() if cls.accepts_option(k)))
        for st in (settings_l if settings_l and cls.uses_backend else [s.settings]):
            for h in (horizons if horizons and cls.has_horizon() else [s.horizon]):
                for seed in seeds_l:
                    for rep in range(repeats):
                        out.append(dataclasses.replace(
                            s, settings=st, horizon=h, seed=seed, repeat=rep,
                            n_steps=n_steps if n_steps is not None else s.n_steps,
                            duration=duration if duration is not None else s.duration,
                            substeps=substeps or s.substeps, options=opts or s.options))
    out = _dedupe(out)
    for spec in out:
        validate_spec(spec, allowed=allowed)
    return out


# ---- QP problem classes (micro-benchmarks, qpbenchmark export) ----------------------------
@dataclass
class ProblemInstance:
    """One QP instance: the problem in LQ form (or a plain qpsolvers.Problem) and its name."""

    name: str
    problem_class: str
    problem: Any  # solvers.lq.LQData or qpsolvers.Problem
    meta: dict = field(default_factory=dict)


def lq_tracking(inst, *, horizon: int = 20, k: int = 0, x0=None, rotor_limits: bool = True,
                state_bounds: bool = True, soft: bool = True):
    """The constrained LQ tracking problem of a built scenario at step k from state x0, as an
    LQData: ``problems.lq_tracking.LQTracking``, the LMPC's problem (exact ZOH linearisation
    about the trim, the scenario's Q, R, Qf, the reference window from step k, rotor rows
    lo <= G u <= hi, the scenario's state bounds with exact-penalty slacks when ``soft``)."""
    from problems.lq_tracking import LQTracking

    x0 = inst.x0 if x0 is None else np.asarray(x0, float)
    return LQTracking(inst, N=horizon, input_limits=rotor_limits, state_bounds=state_bounds,
                      soft=soft).lq_at(k, x0)


def _game_controller(inst, horizon: int | None):
    from problems.controllers import make_controller

    return make_controller("game", inst, horizon=horizon)  # its own recursions: no session


def game_team(inst, *, horizon: int | None = None, k: int = 0, x0=None):
    """The game's team QP at step k (``problems.game.team_lq``): both players minimise the
    leader's cost J1 over the stacked input [u1; u2], unconstrained, in deviation coordinates
    about the trim (what the "game" controller solves first every step), over ``horizon``
    steps (None: the scenario's)."""
    from problems import game as G

    ctl = _game_controller(inst, horizon)
    return G.team_lq(ctl.game_at(k, inst.x0 if x0 is None else np.asarray(x0, float)))


def game_follower(inst, *, horizon: int | None = None, k: int = 0, x0=None):
    """The follower's QP at step k (``problems.game.follower_lq``): minimise J2 over u2 with the
    leader's incentive strategy (designed on the team optimum) substituted into the dynamics and
    into J2 (what the "game" controller solves second every step)."""
    from problems import game as G

    ctl = _game_controller(inst, horizon)
    g = ctl.game_at(k, inst.x0 if x0 is None else np.asarray(x0, float))
    return G.follower_lq(g, G.design_incentive(g, G.solve_team(g), last_stage=ctl.last_stage))


def problem_classes() -> dict[str, dict]:
    """Problem class name -> {scenario, horizon, builder(inst, horizon=, k=, x0=) -> LQData}:
    the QPs the micro-benchmarks (tests/benchmarks) time on every backend and that
    ``cablebench export`` adds to a qpbenchmark test set (at step 0, the scenario's start).

    - ``lq-tracking-one`` / ``-two``: the LQ tracking QP with rotor rows of the one- and the
      two-quad representative scenario, N = 20 (no state bounds there);
    - ``lmpc-soft-two``: the LMPC's QP on ``MPC_LMPC_SCENARIO`` at its horizon: rotor rows, the
      section-5.4 state bounds softened by exact-penalty slacks (the plant starts 1 m from the
      reference, so bounds and rotor rows are active);
    - ``game-team-two`` / ``game-follower-two``: the two QPs of the incentive game on the game's
      representative scenario at its horizon (equality-constrained: the game has no bounds)."""
    classes: dict[str, dict] = {}
    for quads, tag in ((1, "one"), (2, "two")):
        sc = representative(quads)
        if sc is not None:
            classes[f"lq-tracking-{tag}"] = {"scenario": sc.name, "horizon": 20, "builder": lq_tracking}
    scs, ctrls = scenarios(), controllers()
    if MPC_LMPC_SCENARIO in scs:
        sc = scs[MPC_LMPC_SCENARIO]
        classes[f"lmpc-soft-{_tag(sc)}"] = {"scenario": sc.name, "horizon": sc.horizon, "builder": lq_tracking}
    if "game" in ctrls:
        sc = representative(2, "game", prefer_duration_free=True)
        if sc is not None and supports(ctrls["game"], sc):
            classes[f"game-team-{_tag(sc)}"] = {"scenario": sc.name, "horizon": sc.horizon, "builder": game_team}
            classes[f"game-follower-{_tag(sc)}"] = {"scenario": sc.name, "horizon": sc.horizon,
                                                    "builder": game_follower}
    return classes


def _tag(sc) -> str:
    return {1: "one", 2: "two", 3: "three"}.get(n_quads(sc.system), f"{n_quads(sc.system)}quads")
