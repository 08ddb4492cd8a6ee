"""Backend names, from guarded imports: a missing package means its backends are not listed.

Names are stable strings: ``cvxpy/<SOLVER>``, ``qpsolvers/<solver>``, ``casadi/<plugin>``,
and the natives ``osqp``, ``piqp``, ``proxqp``, ``clarabel``, ``riccati``. Each family
module lists what works here (``backends()``); a name's family is read from its prefix, so
asking for ``osqp`` never imports cvxpy nor runs CasADi's plugin probe. Test doubles and
experiments join through :func:`register`.
"""
from __future__ import annotations

import functools
import importlib
from typing import Any

from .backends import Factory, Session
from .types import Profile, QPResult, get_profile

FAMILIES: dict[str, str] = {  # name prefix -> module of solvers.backends
    "cvxpy": "cvxpy_backend",
    "qpsolvers": "qpsolvers_backend",
    "casadi": "casadi_backend",
    "osqp": "osqp_native",
    "piqp": "piqp_native",
    "proxqp": "proxqp_native",
    "clarabel": "clarabel_native",
    "riccati": "riccati_backend",
}

_registered: dict[str, Factory] = {}


@functools.cache
def _family(prefix: str) -> dict[str, Factory]:
    """The backends one family provides here; {} if its package is missing or broken."""
    module = FAMILIES.get(prefix)
    if module is None:
        return {}
    try:
        mod = importlib.import_module(f"{__package__}.backends.{module}")
    except (ImportError, OSError):  # package missing, or its shared library fails to load
        return {}
    return mod.backends()


def available_backends() -> list[str]:
    """Every backend name that is installed and works here, then registered ones."""
    names = [name for prefix in FAMILIES for name in _family(prefix)]
    return names + [name for name in _registered if name not in names]


def register(name: str, factory: Factory, *, replace: bool = False) -> None:
    """Add a backend under ``name``: ``factory(name, profile, time_limit) -> Backend``.

    For isolated sessions the factory must be picklable (a module-level class or function).
    """
    if not replace and (name in _registered or name in _family(name.split("/", 1)[0])):
        raise ValueError(f"backend {name!r} already exists; pass replace=True to override it")
    _registered[name] = factory


def unregister(name: str) -> None:
    """Remove a backend added with :func:`register`."""
    _registered.pop(name, None)


def factory(name: str) -> Factory:
    """The factory behind ``name``; ValueError listing the available names otherwise."""
    if name in _registered:
        return _registered[name]
    found = _family(name.split("/", 1)[0]).get(name)
    if found is None:
        raise ValueError(
            f"unknown backend {name!r}; available here: {', '.join(available_backends())}"
        )
    return found


def open_session(
    backend: str,
    settings: str | Profile = "default",
    *,
    time_limit: float | None = None,
    isolate: bool = False,
) -> Any:
    """A session solving problems with ``backend`` at accuracy profile ``settings``.

    Re-solves reuse the backend's setup. ``time_limit`` (seconds per solve) is passed to
    solvers that have such an option, and a solve that overruns it is reported as
    ``time_limit``; it is a hard limit only with ``isolate=True``, where the solve runs in a
    worker process that is killed when the limit passes (and a crash of the solver is an
    ``error`` result instead of the end of the program).
    """
    profile = get_profile(settings)
    make = factory(backend)
    if time_limit is not None and not time_limit > 0:
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    if isolate:
        from .isolation import IsolatedSession

        return IsolatedSession(backend, make, profile, time_limit)
    return Session(backend, make, profile, time_limit)


def solve(
    problem: Any,
    backend: str = "clarabel",
    settings: str | Profile = "default",
    *,
    time_limit: float | None = None,
    isolate: bool = False,
    reference: QPResult | float | None = None,
    warm_start: QPResult | Any = None,
) -> QPResult:
    """Solve one problem (qpsolvers.Problem, LQData or ParametricQP) in a fresh session."""
    with open_session(backend, settings, time_limit=time_limit, isolate=isolate) as session:
        return session.solve(problem, warm_start, reference=reference)
