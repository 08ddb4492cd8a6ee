"""How a child process ended, in words: shared by the isolated sessions' workers
(:mod:`solvers.isolation`) and the CasADi plugin probe (:mod:`solvers.backends.casadi_backend`),
so that a backend module need not import the isolation layer above it."""
from __future__ import annotations

import signal


def describe_exit(code: int | None) -> str:
    """``exit code -11, SIGSEGV`` style text for a process exit code (None: still running)."""
    if code is None:
        return "still running"
    if code < 0:
        return f"exit code {code}, {signal.Signals(-code).name}"
    return f"exit code {code}"
