"""Per-step progress of a running run: the run reports "step k of K" (to a small file when it
runs in a worker process), and the sweeping process reads it back for its progress bar."""
from __future__ import annotations

import os
import time
from typing import Any, Callable

STEP_REPORT_INTERVAL = 0.25  # s: a running run reports its step at most this often


class _Steps:
    """A controller proxy that reports the step it is asked for to ``sink(k, total)``, at
    most every ``STEP_REPORT_INTERVAL`` s (one clock read per step otherwise: nothing a run
    can measure)."""

    def __init__(self, controller, total: int, sink: Callable[[int, int], None]) -> None:
        self._ctl, self._total, self._sink, self._next = controller, total, sink, 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctl, name)

    def __call__(self, k: int, x):
        now = time.monotonic()
        if now >= self._next:
            self._next = now + STEP_REPORT_INTERVAL
            try:
                self._sink(k, self._total)
            except Exception:  # progress is informative, never a run's failure
                pass
        return self._ctl(k, x)


class _StepSink:
    """Where runs of this process report their steps: None (nobody listens), a file the
    sweeping process polls (a worker process: ``step_file``), or a callback (in-process runs)."""

    def __init__(self) -> None:
        self.sink: Callable[[int, int], None] | None = None

    def to_file(self, path: str) -> None:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        self.sink = lambda k, n: os.pwrite(fd, f"{k} {n}".ljust(32).encode(), 0)


_STEPS = _StepSink()


def step_file(pid: int) -> str:
    """The file worker ``pid`` writes "k K" to while a run is at step k of K."""
    import tempfile

    return os.path.join(tempfile.gettempdir(), f"cablebench-steps-{pid}")


def read_step(pid: int) -> tuple[int, int] | None:
    """(k, K) from worker ``pid``'s step file, or None (no run reported yet)."""
    try:
        with open(step_file(pid), "rb") as f:
            k, n = f.read(32).split()[:2]
        return int(k), int(n)
    except (OSError, ValueError):
        return None
