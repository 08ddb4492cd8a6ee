"""What the suites read from the registries (scenarios, controllers, installed backends) and
from the controller contract (``uses_backend``, ``has_horizon()``, ``supported_backends``,
``supported_systems``; see ``bench.suites``), and which scenario stands for a system."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from problems.controllers.base import Controller
    from problems.scenarios import Scenario

_QUADS = {"one": 1, "two": 2, "two-single": 2, "three": 3}


def installed_backends() -> list[str]:
    """``solvers.available_backends()``: the QP backends importable here."""
    from solvers import available_backends

    return list(available_backends())


def scenarios() -> "dict[str, Scenario]":
    """The scenario registry (``problems.scenarios.SCENARIOS``)."""
    from problems.scenarios import SCENARIOS

    return SCENARIOS


def controllers() -> "dict[str, type[Controller]]":
    """The controller registry (``problems.controllers.CONTROLLERS``)."""
    from problems.controllers import CONTROLLERS

    return CONTROLLERS


def n_quads(system: str) -> int:
    """The number of quadrotors of the named system."""
    if system in _QUADS:
        return _QUADS[system]
    from problems.systems import make_system

    return make_system(system).n_quads


def uses_horizon(cls: "type[Controller]") -> bool:
    """Whether controller class ``cls`` has a prediction horizon (``Controller.has_horizon``)."""
    return cls.has_horizon()


def backends_for(cls: "type[Controller]", installed: list[str] | None = None) -> list[str]:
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


def usable_backends(cls: "type[Controller]", installed: list[str] | None = None) -> list[str]:
    """The backends a run of ``cls`` may name: those of :func:`backends_for` (what suites
    sweep), and the controller's own default (a declaration trusted like a callable hook:
    e.g. nmpc_rti's casadi/piqp is its own CasADi QP call, not a registry backend)."""
    out = backends_for(cls, installed)
    if cls.uses_backend and cls.default_backend is not None and cls.default_backend not in out:
        out.append(cls.default_backend)
    return out


def supports(cls: "type[Controller]", scenario: "Scenario") -> bool:
    """Whether controller class ``cls`` can control the scenario's system."""
    allowed = cls.supported_systems
    if allowed is None:
        return True
    allowed = [allowed] if isinstance(allowed, (str, int)) else list(allowed)
    return scenario.system in allowed or n_quads(scenario.system) in allowed


def duration_free(sc: "Scenario") -> bool:
    """Whether the scenario's reference keeps its shape and speed when its duration is cut
    (a periodic reference with its own ``period``, like the eight and the spiral); piecewise
    paths are re-timed to their duration and would get faster instead."""
    import inspect

    try:
        from problems.references import REFERENCES

        return "period" in inspect.signature(REFERENCES[sc.reference]).parameters
    except Exception:
        return False


def starts_on_reference(sc: "Scenario") -> bool:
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
                   prefer_on_reference: bool = False) -> "Scenario | None":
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


def thesis_quads(cls: "type[Controller]", name: str) -> int:
    """The system size a controller is compared on in the thesis (1 if no table lists it)."""
    for sc in scenarios().values():
        if sc.table and name in sc.controllers and supports(cls, sc):
            return n_quads(sc.system)
    return 1 if supports(cls, representative(1) or _NoScenario()) else 2


class _NoScenario:
    system = "one"
