"""What a sweep runs: run specifications, their stable ids, the named suites, and the QP
problem classes the micro-benchmarks and the qpbenchmark export pose.

Everything here is generic over the registries (``problems.scenarios.SCENARIOS``,
``problems.controllers.CONTROLLERS``, ``solvers.available_backends()``): a controller,
scenario or backend registered elsewhere joins every suite without a change here.

Optional controller class attributes this module honours (all have safe defaults):

- ``uses_backend`` (bool, base class): an optimisation-based controller, swept over backends;
- ``uses_horizon`` (bool, default ``uses_backend``): its problem has a prediction horizon,
  read from ``inst.scenario.horizon`` (the runner sets it with ``dataclasses.replace``);
- ``supported_backends``: a callable ``(installed names) -> names`` or an iterable of names
  or prefixes ending in "/" (e.g. ``("riccati", "osqp", "qpsolvers/")``); default: all;
- ``supported_systems``: system names (``"one"``, ``"two-single"``...) or quad counts it can
  control; default: all.

Seeds: seed 0 is the scenario as the thesis states it; seed s > 0 perturbs the initial state
reproducibly (``numpy.random.default_rng(s)``): the payload (and with it the whole formation)
moves by N(0, 5 cm) per axis and every cable angle by N(0, 2 deg) (see ``bench.runner``).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

# ---- suite constants (documented in the README) ------------------------------------------
SHORT_HORIZON = 10  # prediction horizon of the default suite's short runs
SHORT_DURATION = 0.6  # s (30 steps at dt = 0.02 s): each (optimisation-based controller, backend) pair
SYSTEM_DURATION = 2.0  # s: every controller with its default backend on both thesis systems
TABLE_DURATION = 4.0  # s: thesis-table runs of optimisation-based controllers in the default suite
DEFAULT_TIME_LIMIT = 15.0  # s per run in the default and baseline suites (hard kill at 1.5 x + 10 s)
SKIP_AFTER_TIMEOUTS = 2  # default suite: a backend that timed out this often is skipped for the rest
BASELINE_DURATION = 2.0  # s, regression baseline: optimisation-based controllers, default backend
SUITES = {
    "default": "the thesis tables (PD/LQR at full duration, optimisation-based controllers with their "
               f"default backend for {TABLE_DURATION:g} s); every controller with its default backend on a one- "
               f"and a two-quad scenario ({SYSTEM_DURATION:g} s); each optimisation-based controller through "
               f"every installed backend on its thesis system (horizon {SHORT_HORIZON}, {SHORT_DURATION:g} s); "
               f"{DEFAULT_TIME_LIMIT:g} s limit per run; a backend that timed out {SKIP_AFTER_TIMEOUTS} times "
               "is skipped for the rest of the sweep",
    "thesis": "every thesis table at thesis scale: each table's controllers, default backend, full duration",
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
        d = {k: v for k, v in self.to_dict().items() if v != defaults[k] and not (k == "options" and not v)}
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
def solvers_api(name: str):
    """``solvers.<name>`` (available_backends, solve, open_session, save_problem), falling
    back to ``solvers.registry`` while the package does not re-export it; None if absent."""
    import importlib

    for mod in ("solvers", "solvers.registry", "solvers.io"):
        try:
            fn = getattr(importlib.import_module(mod), name, None)
        except ImportError:
            fn = None
        if fn is not None:
            return fn
    return None


def installed_backends() -> list[str]:
    """``solvers.available_backends()``, or [] while the solvers registry is not there."""
    fn = solvers_api("available_backends")
    if fn is None:
        return []
    try:
        return list(fn())
    except Exception:
        return []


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
    return bool(getattr(cls, "uses_horizon", getattr(cls, "uses_backend", False)))


def backends_for(cls, installed: list[str] | None = None) -> list[str]:
    """The installed backends controller class ``cls`` can run on ([] if it uses none)."""
    if not getattr(cls, "uses_backend", False):
        return []
    installed = installed_backends() if installed is None else list(installed)
    hook = getattr(cls, "supported_backends", None)
    if hook is None:
        return installed
    if callable(hook):  # trusted as given: a controller may name backends beyond the QP registry
        return list(hook(installed))
    pats = [hook] if isinstance(hook, str) else list(hook)
    exact = [p for p in pats if not p.endswith("/") and p not in installed]
    return [b for b in installed if any(b == p or (p.endswith("/") and b.startswith(p)) for p in pats)] + exact


def supports(cls, scenario) -> bool:
    """Whether controller class ``cls`` can control the scenario's system."""
    allowed = getattr(cls, "supported_systems", None)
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


def representative(system_quads: int, controller: str | None = None, *, prefer_duration_free: bool = False):
    """The scenario that stands for a system in the default suite: among registered scenarios
    with that many quads, the first that is a thesis-table scenario comparing ``controller``,
    else the first table scenario, else the first one (with ``prefer_duration_free``, those
    whose reference can be shortened come first at each level)."""
    pool = [s for s in scenarios().values() if n_quads(s.system) == system_quads]
    preds = [lambda s: s.table and controller in s.controllers, lambda s: s.table, lambda s: True]
    if prefer_duration_free:
        preds = [lambda s, p=p: p(s) and duration_free(s) for p in preds] + preds
    for pred in preds:
        hit = [s for s in pool if pred(s)]
        if hit:
            return hit[0]
    return None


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
    specs: list[RunSpec] = []
    # 1. the thesis tables: each table's controllers with their default backend
    for sc in scs.values():
        if not sc.table:
            continue
        for c in sc.controllers:
            cls = ctrls.get(c)
            if cls is None or not supports(cls, sc):
                continue
            specs.append(_spec(sc.name, c, None, **(_short(sc, TABLE_DURATION) if cls.uses_backend else {})))
    # 2. every controller with its default backend on both thesis systems
    for quads in (1, 2):
        for c, cls in ctrls.items():
            sc = representative(quads, c, prefer_duration_free=cls.uses_backend)
            if sc is None or not supports(cls, sc):
                continue
            if cls.uses_backend:
                specs.append(_spec(sc.name, c, None, horizon=SHORT_HORIZON if uses_horizon(cls) else None,
                                   **_short(sc, SYSTEM_DURATION)))
            else:
                specs.append(_spec(sc.name, c, None))
    # 3. each optimisation-based controller through every installed backend, on its thesis system
    for c, cls in ctrls.items():
        if not cls.uses_backend:
            continue
        sc = representative(thesis_quads(cls, c), c, prefer_duration_free=True)
        if sc is None or not supports(cls, sc):
            continue
        for b in backends_for(cls, installed):
            specs.append(_spec(sc.name, c, b, horizon=SHORT_HORIZON if uses_horizon(cls) else None,
                               **_short(sc, SHORT_DURATION)))
    return _dedupe(specs)


def _thesis_suite() -> list[RunSpec]:
    ctrls = controllers()
    specs = [_spec(sc.name, c, None) for sc in scenarios().values() if sc.table
             for c in sc.controllers if c in ctrls and supports(ctrls[c], sc)]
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
    return _dedupe(specs)


_BUILDERS = {"default": _default_suite, "thesis": _thesis_suite, "full": _full_suite,
             "baseline": _baseline_suite}


def suite(name: str) -> list[RunSpec]:
    if name not in _BUILDERS:
        raise ValueError(f"unknown suite {name!r}; choose one of {sorted(_BUILDERS)}")
    return _BUILDERS[name]()


def _split(values) -> list[str]:
    out: list[str] = []
    if isinstance(values, (str, int)):
        values = [values]
    for v in values or []:
        out += [p.strip() for p in str(v).split(",") if p.strip()]
    return out


def build_specs(suite_name: str | None = None, *, scenario=None, controller=None, backend=None,
                settings=None, horizon=None, seeds=None, repeats: int = 1, n_steps: int | None = None,
                duration: float | None = None, substeps: int | None = None,
                options: dict | None = None) -> list[RunSpec]:
    """The runs one ``cablebench run`` asks for.

    With a suite name (or with no selection at all, the default suite) the suite's runs are
    filtered by the given scenarios / controllers / backends and overridden by the given
    settings / horizons / steps, then multiplied by seeds and repeats. With ``scenario`` or
    ``controller`` and no suite, the explicit grid: scenarios (all if none) x controllers
    (all compatible if none) x backends (given ones, ``all``, or the controller's default)."""
    sc_names, c_names, b_names = _split(scenario), _split(controller), _split(backend)
    settings_l = _split(settings) or None
    horizons = [int(h) for h in _split(horizon)] or None
    seeds_l = [int(s) for s in _split(seeds)] or [0]
    ctrls, scs = controllers(), scenarios()
    for n in sc_names:
        if n not in scs:
            raise ValueError(f"unknown scenario {n!r}; choose one of {sorted(scs)}")
    for n in c_names:
        if n not in ctrls:
            raise ValueError(f"unknown controller {n!r}; choose one of {sorted(ctrls)}")
    installed = installed_backends()
    if suite_name is None and (sc_names or c_names):
        base = []
        for sn in sc_names or list(scs):
            sc = scs[sn]
            for cn in c_names or list(ctrls):
                cls = ctrls[cn]
                if not supports(cls, sc):
                    if c_names and sc_names:  # asked for explicitly: run it and record the failure
                        base.append(_spec(sn, cn, None))
                    continue
                if cls.uses_backend:
                    if not b_names:
                        bs = [None]
                    elif b_names == ["all"]:
                        bs = backends_for(cls, installed) or [None]
                    else:
                        bs = b_names
                else:
                    bs = [None]
                base += [_spec(sn, cn, b) for b in bs]
    else:
        base = suite(suite_name or "default")
        if sc_names:
            base = [s for s in base if s.scenario in sc_names]
        if c_names:
            base = [s for s in base if s.controller in c_names]
        if b_names and b_names != ["all"]:
            base = [s for s in base if s.backend in b_names or (s.backend is None and not ctrls[s.controller].uses_backend)]
    out = []
    opts = tuple(sorted((options or {}).items()))
    for s in base:
        cls = ctrls[s.controller]
        for st in settings_l or [s.settings]:
            for h in (horizons if horizons and uses_horizon(cls) else [s.horizon]):
                for seed in seeds_l:
                    for rep in range(max(1, int(repeats))):
                        out.append(dataclasses.replace(
                            s, settings=st if cls.uses_backend else "default", horizon=h, seed=seed,
                            repeat=rep, n_steps=n_steps if n_steps is not None else s.n_steps,
                            duration=duration if duration is not None else s.duration,
                            substeps=substeps or s.substeps, options=opts or s.options))
    return _dedupe(out)


# ---- QP problem classes (micro-benchmarks, qpbenchmark export) ----------------------------
@dataclass
class ProblemInstance:
    """One QP instance: the problem in LQ form (or a plain qpsolvers.Problem) and its name."""

    name: str
    problem_class: str
    problem: Any  # solvers.lq.LQData or qpsolvers.Problem
    meta: dict = field(default_factory=dict)


def lq_tracking(inst, *, horizon: int = 20, k: int = 0, x0=None, rotor_limits: bool = True):
    """The constrained LQ tracking problem of a built scenario at step k from state x0, as
    an LQData: ``problems.lq_tracking.LQTracking`` (the LMPC's problem) when it is there,
    else the same problem built here (exact ZOH affine linearisation about the trim, the
    scenario's Q, R, Qf, the reference window from step k, rotor limits lo <= G u <= hi)."""
    x0 = inst.x0 if x0 is None else np.asarray(x0, float)
    try:
        from problems.lq_tracking import LQTracking
    except ImportError:
        LQTracking = None
    if LQTracking is not None:
        return LQTracking(inst, N=horizon, input_limits=rotor_limits).lq_at(k, x0)
    from solvers.lq import tracking_lq

    s = inst.system
    x_eq, u_eq = inst.trim
    A, B, c = s.affine_discretize(x_eq, u_eq, inst.dt)
    x_ref, u_ref = inst.ref_window(k, horizon + 1)
    kw = {}
    if rotor_limits:
        G, lo, hi = inst.actuators.input_constraints()
        kw = dict(D=np.vstack([G, -G]), d=np.concatenate([hi, -lo]))
    return tracking_lq(A, B, inst.Q, inst.R, inst.Qf, x0, x_ref, u_ref[:horizon], c=c, N=horizon, **kw)


def problem_classes() -> dict[str, dict]:
    """Problem class name -> {scenario, builder(inst, horizon, k, x0) -> problem, horizon}.

    Today the LQ tracking QP of both thesis systems; the MPC and game QPs join here as
    their modules land (a builder may return an LQData or a qpsolvers.Problem)."""
    classes: dict[str, dict] = {}
    for quads, tag in ((1, "one"), (2, "two")):
        sc = representative(quads)
        if sc is not None:
            classes[f"lq-tracking-{tag}"] = {"scenario": sc.name, "horizon": 20, "builder": lq_tracking}
    return classes
