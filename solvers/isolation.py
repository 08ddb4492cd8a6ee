"""Hard time limits and crash isolation: a session whose backend lives in a worker process.

The worker is persistent (it keeps the backend's setup between solves, as an in-process
session does) and is started from a forkserver that has preloaded the solver packages:
measured here, a fresh worker is ready in about 7 ms (fork: 4-10 ms, spawn: 0.85 s), while
fork would copy solver thread pools (HiGHS, OpenMP) in whatever state they are. The
forkserver itself starts once per process (about 1 s with every solver package preloaded).

Problems go over a pipe. Matrices the worker already holds are not sent again: the parent
replaces a matrix it sent last time by a marker, the worker substitutes its copy, so the
backend still sees the same matrix object and reuses its setup. When a solve overruns the
time limit the worker is killed and the result is ``time_limit``; when the worker dies (a
segfault in a solver) the result is ``error`` with the exit code. The next solve starts a
new worker (its start-up is not counted in any solve's time).

This module depends only on the session layer below it (:mod:`solvers.backends`): what the
forkserver preloads is an argument (``preload``), passed by :func:`solvers.registry.open_session`
from its family table, so the registry composes isolation and nothing here imports the registry.
"""
from __future__ import annotations

import copy
import functools
import multiprocessing as mp
import pickle
import sys
import time
import weakref
from typing import Any, Sequence

import qpsolvers

from .backends import MATRICES, Factory, RawSolution, Session, WarmStart, traits
from .exitcodes import describe_exit  # noqa: F401  (re-exported: solvers.isolation.describe_exit)
from .types import Profile, Status

START_TIMEOUT = 120.0  # s, for a worker to import its backend and report ready


class _Same:
    """Marker for "the matrix you received last time in this slot"."""


@functools.cache
def _context(preload: tuple[str, ...] = ()) -> Any:
    """The forkserver context, preloading this module and the modules ``preload`` names (the
    registry passes every backend family module; one that fails to import is skipped). The
    forkserver starts once per process, so the first isolated session's list is the one used."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([__name__, *preload])
    return ctx


def _worker(conn: Any, blob: bytes, sys_path: list[str]) -> None:
    """Worker main loop: build the backend, then answer solve requests until told to stop."""
    sys.path[:] = sys_path  # so the factory's module (e.g. a test file) can be imported
    try:
        factory, name, profile, time_limit = pickle.loads(blob)
        backend = factory(name, profile, time_limit)
    except Exception as exc:
        conn.send(("failed", f"backend {name!r} failed to start: {type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", traits(backend)))
    held: dict[str, Any] = {}
    while True:
        try:
            message = conn.recv()
        except EOFError:
            return
        if message is None:
            backend.close()
            return
        payload, warm = message
        if isinstance(payload, qpsolvers.Problem):
            for key in MATRICES:
                M = getattr(payload, key)
                if isinstance(M, _Same):
                    setattr(payload, key, held[key])
                else:
                    held[key] = M
        t0 = time.perf_counter()
        try:
            raw = backend.solve(payload, warm)
        except Exception as exc:
            raw = RawSolution(Status.ERROR, message=f"{type(exc).__name__}: {exc}")
        conn.send((raw, time.perf_counter() - t0))


def _stop(proc: Any, conn: Any) -> None:
    """Ask the worker to finish, then make sure it is gone."""
    try:
        conn.send(None)
    except (OSError, ValueError):
        pass
    proc.join(timeout=2.0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    conn.close()


class IsolatedSession(Session):
    """A :class:`Session` running its backend in a worker process (see module docstring).

    ``wall_time`` is the in-process part (validation, LQ conversion) plus the worker's own
    time for the backend call; the pipe round trip is reported as ``extra["ipc_time"]``.
    A time limit is enforced with a grace of 0.1 s + 10 % for the round trip.
    """

    def __init__(self, name: str, factory: Factory, profile: Profile, time_limit: float | None,
                 *, preload: Sequence[str] = ()) -> None:
        self._preload = tuple(preload)
        try:
            self._blob = pickle.dumps((factory, name, profile, time_limit))
        except (pickle.PicklingError, AttributeError, TypeError) as exc:
            raise ValueError(
                f"an isolated session needs a picklable factory for {name!r} (a module-level "
                f"class or function): {exc}"
            ) from None
        self._proc: Any = None
        self._conn: Any = None
        self._sent: dict[str, Any] = {}
        self._startup_failed = self._closed = False
        self.worker_start_time = float("nan")  # s, of the last worker started
        super().__init__(name, factory, profile, time_limit)

    # -- worker lifecycle ------------------------------------------------------------------
    def _open(self) -> None:
        """Start a worker and wait until its backend is built."""
        ctx = _context(self._preload)
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, self._blob, list(sys.path)), daemon=True)
        t0 = time.perf_counter()
        proc.start()
        child.close()
        self._proc, self._conn, self._sent = proc, parent, {}
        self._finalizer = weakref.finalize(self, _stop, proc, parent)
        if not parent.poll(START_TIMEOUT):
            self._backend_error = f"worker for {self.name!r} did not start in {START_TIMEOUT:g} s"
            self._kill()
            return
        try:
            kind, info = parent.recv()
        except (EOFError, OSError):
            kind, info = "failed", f"worker for {self.name!r} died at start ({describe_exit(proc.exitcode)})"
        if kind == "ready":
            self._set_traits(info)
            self._backend_error = ""
            self.worker_start_time = time.perf_counter() - t0
        else:  # the factory raised: a restart would fail the same way
            self._backend_error, self._startup_failed = info, True
            self._kill()

    def _kill(self) -> None:
        if self._proc is not None:
            self._finalizer.detach()
            self._proc.kill()
            self._proc.join()
            self._conn.close()
        self._proc = self._conn = None
        self._sent = {}

    def close(self) -> None:
        """Stop the worker process (and its backend); the session cannot be reopened."""
        if self._proc is not None:
            self._finalizer()
        self._proc = self._conn = None
        self._closed = True

    # -- one solve -------------------------------------------------------------------------
    def _strip(self, payload: Any) -> Any:
        """The payload with matrices the worker already holds replaced by markers."""
        if not isinstance(payload, qpsolvers.Problem):
            return payload
        out = copy.copy(payload)
        for key in MATRICES:
            M = getattr(payload, key)
            if M is not None and self._sent.get(key) is M:
                setattr(out, key, _Same())
            else:
                self._sent[key] = M
        return out

    def _prepare_backend(self, problem: Any) -> None:
        """Nothing: the backend lives in the worker, which builds in its first solve."""

    def _call(self, payload: Any, warm: WarmStart | None) -> tuple[RawSolution, float]:
        if self._closed:
            return RawSolution(Status.ERROR, message="session is closed"), 0.0
        restarted = self._proc is None and not self._startup_failed
        if restarted:
            self._open()
        if self._proc is None:
            return RawSolution(Status.ERROR, message=self._backend_error), 0.0
        t0 = time.perf_counter()
        try:
            self._conn.send((self._strip(payload), warm))
            limit = self.time_limit
            ready = self._conn.poll(None if limit is None else 1.1 * limit + 0.1)
            if not ready:
                elapsed = time.perf_counter() - t0
                self._kill()
                return RawSolution(
                    Status.TIME_LIMIT,
                    message=f"killed after {elapsed:.3g} s: over the time limit of {limit:g} s",
                ), elapsed
            raw, worker_time = self._conn.recv()
        except (EOFError, OSError):
            elapsed = time.perf_counter() - t0
            self._proc.join(timeout=5.0)
            code = self._proc.exitcode
            self._kill()
            return RawSolution(
                Status.ERROR, message=f"solver process died ({describe_exit(code)})"
            ), elapsed
        except Exception as exc:  # e.g. a payload that cannot be pickled; the worker lives
            return RawSolution(Status.ERROR, message=f"{type(exc).__name__}: {exc}"), 0.0
        raw.extra["ipc_time"] = time.perf_counter() - t0 - worker_time
        if restarted:
            raw.extra["worker_start_time"] = self.worker_start_time
        return raw, worker_time
