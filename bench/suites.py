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
from typing import Any, ClassVar, Iterable

import numpy as np

# ---- suite constants (documented in the README) ------------------------------------------
SHORT_HORIZON = 10  # prediction horizon of the default suite's short runs
SHORT_DURATION = 0.6  # s (30 steps at dt = 0.02 s): each (optimisation-based controller, backend) pair
SYSTEM_DURATION = 2.0  # s: every controller with its default backend on both thesis systems
TABLE_DURATION = 2.0  # s: thesis-table runs of optimisation-based controllers in the default suite
#   (2 s = the report's shortest stretch on which it compares a table's orderings, MIN_COMMON)
DEFAULT_TIME_LIMIT = 10.0  # s per table / system run of the default suite (2 s of closed loop: 5 x
#   real time, setup included)
BASELINE_TIME_LIMIT = 15.0  # s per baseline run
SHORT_TIME_LIMIT = 5.0  # s per backend-sweep run of the default suite (30 steps at N = 10): a backend
#   slower than that averages > 8 control periods per step plus setup, and is recorded as a timeout
SKIP_AFTER_TIMEOUTS = 2  # default suite: a backend that timed out this often is skipped for the rest
BASELINE_DURATION = 2.0  # s, regression baseline: optimisation-based controllers, default backend
MPC_LMPC_SCENARIO = "t5.1-spiral"  # the [mpc] study's QP backend sweep (two quads, Table 5.1)
MPC_LONG_HORIZON, MPC_LONG_STEPS = 200, 300  # ... also at N = 200, truncated to 300 steps (6 s)
MPC_STEP_BUDGET = 0.25  # s per planned step (12.5 control periods): the mpc suite's per-run limit
SUITES = {
    "default": "the thesis tables (PD/LQR at full duration, optimisation-based controllers with their "
               f"default backend for {TABLE_DURATION:g} s); every controller with its default backend on a one- "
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
    # 1. the thesis tables: each table's controllers with their default backend
    for sc in scs.values():
        if not sc.table:
            continue
        for c in sc.controllers:
            cls = ctrls.get(c)
            if cls is None or not supports(cls, sc):
                continue
            tables.append(_spec(sc.name, c, None, time_limit=DEFAULT_TIME_LIMIT,
                                **(_short(sc, TABLE_DURATION) if cls.uses_backend else {})))
    # 3. each optimisation-based controller through every installed backend, on its thesis system
    sweeps: list[RunSpec] = []
    for c, cls in ctrls.items():
        if not cls.uses_backend:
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
                specs.append(_spec(sc.name, c, getattr(cls, "default_backend", None) if cls.uses_backend else None))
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


def _game_controller(inst):
    from problems.controllers import make_controller

    return make_controller("game", inst, N=inst.scenario.horizon)  # its own recursions: no session


def game_team(inst, *, horizon: int | None = None, k: int = 0, x0=None):
    """The game's team QP at step k (``problems.game.team_lq``): both players minimise the
    leader's cost J1 over the stacked input [u1; u2], unconstrained, in deviation coordinates
    about the trim (what the "game" controller solves first every step)."""
    from problems import game as G

    ctl = _game_controller(inst)
    return G.team_lq(ctl.game_at(k, inst.x0 if x0 is None else np.asarray(x0, float)))


def game_follower(inst, *, horizon: int | None = None, k: int = 0, x0=None):
    """The follower's QP at step k (``problems.game.follower_lq``): minimise J2 over u2 with the
    leader's incentive strategy (designed on the team optimum) substituted into the dynamics and
    into J2 (what the "game" controller solves second every step)."""
    from problems import game as G

    ctl = _game_controller(inst)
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
