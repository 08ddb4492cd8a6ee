"""Accuracy profiles mapped onto each solver's own options, in the solver's own names.

One function per solver, shared by every interface that reaches it (native, qpsolvers,
cvxpy; CasADi wraps these dicts where its plugin forwards them), so "osqp at mid" means
the same settings whichever layer calls OSQP. Following qpbenchmark's solver_settings:
eps_abs bounds primal residual, dual residual and duality gap alike, eps_rel is their
relative part (0 in the explicit profiles).

The "default" profile keeps each library's own defaults. Where an interface replaces them
(cvxpy tightens OSQP to 1e-5 with polishing, SCS to 1e-5, ProxQP to 1e-8), the library
defaults are passed back explicitly, so "default" is the same solver whatever the layer.
"""
from __future__ import annotations

from typing import Any, Callable

from ..types import Profile

Options = dict[str, Any]


def _explicit(profile: Profile) -> bool:
    return profile.eps_abs is not None


def osqp(profile: Profile, time_limit: float | None) -> Options:
    """OSQP 1.x: ADMM; polishing (one KKT solve on the guessed active set) at mid and high."""
    if _explicit(profile):
        opts = {"eps_abs": profile.eps_abs, "eps_rel": profile.eps_rel,
                "polishing": profile.tol < 1e-3, "max_iter": profile.max_iter or 4000}
    else:  # OSQP's defaults, pinned against cvxpy's overrides
        opts = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False, "max_iter": 4000}
    if time_limit is not None:
        opts["time_limit"] = time_limit
    return opts


def scs(profile: Profile, time_limit: float | None) -> Options:
    if _explicit(profile):
        opts = {"eps_abs": profile.eps_abs, "eps_rel": profile.eps_rel}
    else:  # SCS 3 defaults, pinned against cvxpy's 1e-5
        opts = {"eps_abs": 1e-4, "eps_rel": 1e-4}
    opts["max_iters"] = profile.max_iter or 100_000
    if time_limit is not None:
        opts["time_limit_secs"] = time_limit
    return opts


def proxqp(profile: Profile, time_limit: float | None) -> Options:
    """ProxQP checks the duality gap only when asked (check_duality_gap)."""
    if _explicit(profile):
        opts = {"eps_abs": profile.eps_abs, "eps_rel": profile.eps_rel,
                "check_duality_gap": True, "eps_duality_gap_abs": profile.eps_abs,
                "eps_duality_gap_rel": profile.eps_rel}
    else:  # proxsuite defaults, pinned against cvxpy's 1e-8
        opts = {"eps_abs": 1e-5, "eps_rel": 0.0}
    opts["max_iter"] = profile.max_iter or 10_000
    return opts  # no time-limit option


def piqp(profile: Profile, time_limit: float | None) -> Options:
    opts: Options = {}
    if _explicit(profile):
        opts = {"eps_abs": profile.eps_abs, "eps_rel": profile.eps_rel,
                "check_duality_gap": True, "eps_duality_gap_abs": profile.eps_abs,
                "eps_duality_gap_rel": profile.eps_rel}
    if profile.max_iter:
        opts["max_iter"] = profile.max_iter
    return opts  # no time-limit option


def clarabel(profile: Profile, time_limit: float | None) -> Options:
    opts: Options = {}
    if _explicit(profile):
        opts = {"tol_feas": profile.eps_abs, "tol_gap_abs": profile.eps_abs,
                "tol_gap_rel": profile.eps_rel}
    if profile.max_iter:
        opts["max_iter"] = profile.max_iter
    if time_limit is not None:
        opts["time_limit"] = time_limit
    return opts


def ecos(profile: Profile, time_limit: float | None) -> Options:
    opts: Options = {}
    if _explicit(profile):
        opts = {"feastol": profile.eps_abs, "abstol": profile.eps_abs,
                "reltol": profile.eps_rel or profile.eps_abs}  # ECOS rejects reltol = 0
    if profile.max_iter:
        opts["max_iters"] = profile.max_iter
    return opts  # no time-limit option


def highs(profile: Profile, time_limit: float | None) -> Options:
    """HiGHS keeps primal feasibility rather than converging to it: its primal tolerance
    hardly matters for QPs (qpbenchmark's note, HiGHS issue 996)."""
    opts: Options = {}
    if _explicit(profile):
        opts = {"primal_feasibility_tolerance": profile.eps_abs,
                "dual_feasibility_tolerance": profile.eps_abs}
    if time_limit is not None:
        opts["time_limit"] = time_limit
    return opts


def qpalm(profile: Profile, time_limit: float | None) -> Options:
    opts: Options = {}
    if _explicit(profile):
        opts = {"eps_abs": profile.eps_abs, "eps_rel": profile.eps_rel}
    if profile.max_iter:
        opts["max_iter"] = profile.max_iter
    if time_limit is not None:
        opts["time_limit"] = time_limit
    return opts


def daqp(profile: Profile, time_limit: float | None) -> Options:
    """Dual active set: exact up to these feasibility tolerances."""
    opts: Options = {}
    if _explicit(profile):
        opts = {"primal_tol": profile.eps_abs, "dual_tol": profile.eps_abs}
    if profile.max_iter:
        opts["iter_limit"] = profile.max_iter
    return opts


def quadprog(profile: Profile, time_limit: float | None) -> Options:
    """Goldfarb-Idnani dual active set, exact in floating point: no options."""
    return {}


SOLVER_OPTIONS: dict[str, Callable[[Profile, "float | None"], Options]] = {
    "clarabel": clarabel, "daqp": daqp, "ecos": ecos, "highs": highs, "osqp": osqp,
    "piqp": piqp, "proxqp": proxqp, "qpalm": qpalm, "quadprog": quadprog, "scs": scs,
}


def options(solver: str, profile: Profile, time_limit: float | None = None) -> Options:
    """Options for ``solver`` (lowercase library name) at ``profile``; {} if unknown."""
    fn = SOLVER_OPTIONS.get(solver.lower())
    return fn(profile, time_limit) if fn else {}
