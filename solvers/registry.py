"""Backend names, from guarded imports: a missing package means its backends are not listed.

Names are stable strings: ``cvxpy/<SOLVER>``, ``qpsolvers/<solver>``, ``casadi/<plugin>``,
and the natives ``osqp``, ``piqp``, ``proxqp``, ``clarabel`` (QP backends); the LQ backends
``riccati``, ``riccati+<qp>`` (screened Riccati with an active-set QP fallback), ``hpipm``
(HPIPM's OCP QP) and ``acados/hpipm``; and the NLP backends ``casadi/ipopt``,
``casadi/fatrop``, ``casadi/sqpmethod+<qp>`` (:mod:`solvers.nlp.casadi_nlp`), ``acados/sqp_rti``
and ``acados/sqp`` (:mod:`solvers.acados`, once ``cablebench setup acados`` has run), on
:class:`solvers.nlp.ocp.MultipleShootingOCP` problems, listed by ``available_backends("nlp")``
or ``("all")`` so that QP callers keep iterating over QP and LQ backends only.
Each family module lists what works here (``backends()``); a name's family is read from its
prefix, so asking for ``osqp`` never imports cvxpy nor runs CasADi's plugin probe. Test
doubles and experiments join through :func:`register`. A factory whose ``accepts`` is
"nlp" opens an :class:`solvers.nlp.casadi_nlp.NLPSession` instead of a QP session.

:func:`check_backend` is the one place a backend name is validated (the suite's callers,
controllers and harness use it), with the one error message. The registry sits on the
session layer (:mod:`solvers.backends`) and composes the isolation wrapper
(:mod:`solvers.isolation`, imported lazily, given what it needs as arguments); neither of
them imports the registry.
"""
from __future__ import annotations

import functools
import importlib
from typing import Any, Iterable

from .backends import Factory, Session
from .types import Profile, QPResult, get_profile

#: name prefix (before the first "/" or "+") -> the modules that list its backends
FAMILIES: dict[str, tuple[str, ...]] = {
    "cvxpy": ("solvers.backends.cvxpy_backend",),
    "qpsolvers": ("solvers.backends.qpsolvers_backend",),
    "casadi": ("solvers.backends.casadi_backend", "solvers.nlp.casadi_nlp"),
    "osqp": ("solvers.backends.osqp_native",),
    "piqp": ("solvers.backends.piqp_native",),
    "proxqp": ("solvers.backends.proxqp_native",),
    "clarabel": ("solvers.backends.clarabel_native",),
    "riccati": ("solvers.backends.riccati_backend", "solvers.backends.riccati_screen"),
    "hpipm": ("solvers.backends.hpipm_ocp",),
    "acados": ("solvers.acados.backends",),
    "rti": ("solvers.nlp.lq_step",),
    "sqp": ("solvers.nlp.lq_sqp",),
}

_registered: dict[str, Factory] = {}


def _load(module: str) -> dict[str, Factory]:
    try:
        mod = importlib.import_module(module)
    except (ImportError, OSError):  # package missing, or its shared library fails to load
        return {}
    return mod.backends()


def unavailable_families() -> dict[str, str]:
    """Family prefix -> why it lists no backend here (its package is missing or broken, or
    its module's ``unavailable()`` says why: acados before ``cablebench setup acados``)."""
    out: dict[str, str] = {}
    for prefix, modules in FAMILIES.items():
        for module in modules:
            try:
                mod = importlib.import_module(module)
            except (ImportError, OSError) as exc:
                out[prefix] = f"{type(exc).__name__}: {exc}"
                break
            why = getattr(mod, "unavailable", lambda: "")()
            if why:
                out[prefix] = why
                break
    return out


def _prefix(name: str) -> str:
    return name.split("/", 1)[0].split("+", 1)[0]


def _kind(make: Factory) -> str:
    return "nlp" if getattr(make, "accepts", "qp") == "nlp" else "qp"


@functools.cache
def _family(prefix: str, kind: str = "qp") -> dict[str, Factory]:
    """The backends of one kind ("qp": QP and LQ backends, or "nlp") one family provides
    here; {} if its package is missing or broken."""
    found = {n: f for module in FAMILIES.get(prefix, ()) for n, f in _load(module).items()}
    return {n: f for n, f in found.items() if _prefix(n) == prefix and _kind(f) == kind}


def family_modules() -> tuple[str, ...]:
    """Every module of the family table, in table order (what an isolated session's
    forkserver preloads, so that its workers start without importing solver packages)."""
    return tuple(module for modules in FAMILIES.values() for module in modules)


def family_backends(prefix: str, kind: str = "qp") -> dict[str, Factory]:
    """Name -> factory of the ``kind`` backends family ``prefix`` provides here ({} if none)."""
    return dict(_family(prefix, kind))


def provides(name: str) -> bool:
    """Whether ``name`` is registered or its family (read from its prefix) provides it here,
    without listing the other families: a family's ``backends()`` asks this of the backends
    it builds on (``riccati+<qp>``), which :func:`factory`'s error for a missing name,
    listing every family, would ask again."""
    prefix = _prefix(name)
    return name in _registered or name in _family(prefix) or name in _family(prefix, "nlp")


def available_backends(kind: str = "qp") -> list[str]:
    """Every backend name of ``kind`` that is installed and works here, then registered ones:
    "qp" (the default: QP and LQ backends, what QP callers iterate over), "nlp"
    (casadi/ipopt, casadi/fatrop, casadi/sqpmethod+<qp>, acados/sqp_rti, acados/sqp) or "all"."""
    if kind not in ("qp", "nlp", "all"):
        raise ValueError(f"kind must be 'qp', 'nlp' or 'all', got {kind!r}")
    kinds = ("qp", "nlp") if kind == "all" else (kind,)
    names = [name for k in kinds for prefix in FAMILIES for name in _family(prefix, k)]
    names += [name for name, f in _registered.items() if name not in names and (kind == "all" or _kind(f) == kind)]
    return names


def _unknown_backend(name: str, names: list[str], kind: str) -> ValueError:
    """The suite's one error for a backend name that cannot be used here."""
    listed = ", ".join(names) or "none"
    if kind != "all" and name not in names and name in available_backends("all"):
        return ValueError(f"backend {name!r} is not a {kind} backend; available here: {listed}")
    return ValueError(f"unknown backend {name!r}; available here: {listed}")


def check_backend(name: str, kind: str = "all", *, among: Iterable[str] | None = None) -> str:
    """Validate a backend name before anything runs; return it unchanged.

    ``name`` must be a backend of ``kind`` ("qp": QP and LQ backends, "nlp" or "all")
    installed or registered here, or, when ``among`` is given (e.g. the backends a
    controller supports), one of those names. Raises ValueError
    ``unknown backend 'x'; available here: a, b, ...`` (``backend 'x' is not a qp backend;
    ...`` for a name of another kind), the same message wherever a name is checked.
    """
    if not isinstance(name, str):
        raise ValueError(f"backend name must be a string, got {name!r}")
    names = list(among) if among is not None else available_backends(kind)
    if name in names:
        return name
    raise _unknown_backend(name, names, "all" if among is not None else kind)


def accepts(name: str) -> str:
    """What backend ``name`` solves: "qp" (any QP: a qpsolvers.Problem, a ParametricQP or
    an LQData), "lq" (stage-structured LQ problems only: an LQData or a ParametricQP) or
    "nlp" (a MultipleShootingOCP)."""
    return getattr(factory(name), "accepts", "qp")


def is_nlp(name: str) -> bool:
    """Whether ``name`` is an NLP backend (its sessions solve OCPs, not QPs)."""
    return accepts(name) == "nlp"


def register(name: str, factory: Factory, *, replace: bool = False) -> None:
    """Add a backend under ``name``: ``factory(name, profile, time_limit) -> Backend``.

    For isolated sessions the factory must be picklable (a module-level class or function).
    """
    prefix = _prefix(name)
    if not replace and (name in _registered or name in _family(prefix) or name in _family(prefix, "nlp")):
        raise ValueError(f"backend {name!r} already exists; pass replace=True to override it")
    _registered[name] = factory


def unregister(name: str) -> None:
    """Remove a backend added with :func:`register`."""
    _registered.pop(name, None)


def factory(name: str) -> Factory:
    """The factory behind ``name``; ValueError listing the available names otherwise."""
    if name in _registered:
        return _registered[name]
    prefix = _prefix(name)
    found = _family(prefix).get(name) or _family(prefix, "nlp").get(name)
    if found is None:
        raise _unknown_backend(name, available_backends("all"), "all")
    return found


def open_session(
    backend: str,
    settings: str | Profile = "default",
    *,
    time_limit: float | None = None,
    isolate: bool = False,
    options: dict | None = None,
) -> Any:
    """A session solving problems with ``backend`` at accuracy profile ``settings``.

    Re-solves reuse the backend's setup. ``time_limit`` (seconds per solve) is passed to
    solvers that have such an option, and a solve that overruns it is reported as
    ``time_limit``; it is a hard limit only with ``isolate=True``, where the solve runs in a
    worker process that is killed when the limit passes (and a crash of the solver is an
    ``error`` result instead of the end of the program). ``options`` are backend options
    (NLP backends: ``hessian``, ``max_iter``, ``solver_options``); QP backends take none.
    NLP sessions run in-process (``isolate=True`` is refused: their compiled OCP functions
    are not sent to a worker; the harness isolates whole runs instead).
    """
    profile = get_profile(settings)
    make = factory(backend)
    if time_limit is not None and not time_limit > 0:
        raise ValueError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
    if getattr(make, "accepts", "qp") == "nlp":
        if isolate:
            raise ValueError(f"{backend!r} is an NLP backend: isolate=True is not supported for NLP "
                             "sessions (run the whole loop in an isolated worker, as the harness does)")
        from .nlp.casadi_nlp import NLPSession

        return NLPSession(backend, make, profile, time_limit, options)
    if options:
        raise ValueError(f"backend {backend!r} takes no options, got {sorted(options)}")
    if isolate:
        from .isolation import IsolatedSession

        return IsolatedSession(backend, make, profile, time_limit, preload=family_modules())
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
