"""cablebench's solver layer: QP types, interchangeable backends, solution accuracy.

The bottom of the suite; it knows nothing of quadrotors. A problem (``qpsolvers.Problem``,
or an LQ optimal-control problem from ``solvers.lq``) is solved by a backend named by a
stable string (see :func:`available_backends`), once with :func:`solve` or repeatedly in a
session from :func:`open_session` that keeps the backend's setup between solves. Every
result is a :class:`QPResult` with normalised status, timings and qpsolvers' residuals.
"""
from .io import load_problem, save_problem
from .registry import (
    available_backends,
    check_backend,
    factory,
    open_session,
    register,
    solve,
    unregister,
)
from .types import PROFILES, Profile, QPResult, Status, get_profile

__all__ = [
    "PROFILES",
    "Profile",
    "QPResult",
    "Status",
    "available_backends",
    "check_backend",
    "factory",
    "get_profile",
    "load_problem",
    "open_session",
    "register",
    "save_problem",
    "solve",
    "unregister",
]
