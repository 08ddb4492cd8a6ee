"""Validation of run specs: ``SpecError`` (the argument at fault, its bad value, what is
accepted; ``FLAGS`` names its CLI flag) and ``validate_spec`` / ``validate_specs``, so that a
bad selection is refused before any run starts."""
from __future__ import annotations

import math
from typing import Any, Iterable

from bench.suites.contract import controllers, installed_backends, scenarios, supports, usable_backends
from bench.suites.spec import RunSpec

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
        """The message with the field named by its command-line flag (``--backend``...)."""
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
