"""``build_specs``: the runs one ``cablebench run`` asks for, from a suite or from the explicit
grid of scenarios x controllers x backends, multiplied by settings, horizons, seeds and
repeats, and validated before any run starts."""
from __future__ import annotations

import dataclasses
from typing import Iterable, Union

from bench.suites.builders import _dedupe, _spec, suite
from bench.suites.contract import backends_for, controllers, installed_backends, scenarios, supports, usable_backends
from bench.suites.spec import RunSpec
from bench.suites.validation import (FLAGS, RESERVED_OPTIONS, SpecError, _integer, _names, _option_text,
                                     _positive, _systems, validate_spec)

#: a selection: one name or number, a comma-separated string, or an iterable of them; None: none
Names = Union[str, int, Iterable[Union[str, int]], None]


def _split(values) -> list[str]:
    out: list[str] = []
    if isinstance(values, (str, int)):
        values = [values]
    for v in values or []:
        out += [p.strip() for p in str(v).split(",") if p.strip()]
    return out


def build_specs(suite_name: str | None = None, *, scenario: Names = None, controller: Names = None,
                backend: Names = None, settings: Names = None, horizon: Names = None, seeds: Names = None,
                repeats: int = 1, n_steps: int | None = None,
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
