"""The named suites (``SUITES``, ``suite(name)``) and their constants (documented in the
README): which scenarios, controllers and backends each one runs, for how long, under
which time limit."""
from __future__ import annotations

import dataclasses
from typing import Iterable

from bench.suites.contract import (backends_for, controllers, duration_free, installed_backends, n_quads,
                                   representative, scenarios, supports, thesis_quads, uses_horizon)
from bench.suites.spec import RunSpec
from bench.suites.validation import SpecError, _names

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


def _short(sc, duration: float = SHORT_DURATION) -> dict:
    """How a suite shortens a scenario to ``duration``: cut its duration when the reference
    allows it (offline plans then shrink too), else truncate the run."""
    if duration >= sc.duration:
        return {}
    if duration_free(sc):
        return {"duration": duration}
    return {"n_steps": int(round(duration / sc.dt))}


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
