"""Time limits and the watchdog: how long a run may take, and when its worker is killed.

Every executor enforces the time limit cooperatively: the controller is asked for no new
input after the limit, the run ends with status "timeout" (setup is not interruptible). A
run's limit is its spec's ``time_limit`` (the suites set one per part), else the sweep's
``time_limit``. Limits count the CPU time of the process running the run (all its threads;
workers run BLAS with one thread), not wall time: on a machine shared with other jobs a run
gets the same verdict as on an idle one (on an idle machine the two agree for the
single-threaded solvers here).

The watchdog kills a worker whose run passed its hard deadline (``run_deadline``), counted
in the worker's CPU time (Linux, from /proc; elsewhere wall time), with a wall-clock
backstop of ``WALL_BACKSTOP`` x that for a run blocked without using CPU:

- with a time limit: ``hard_deadline(limit)`` = limit + max(``HARD_GRACE``, limit / 5). The
  grace is short on purpose: a run still in its solve at the limit is a timeout either way
  (the next step's check ends it); waiting longer only keeps its partial trace;
- without one: ``DEFAULT_SETUP_ALLOWANCE`` + ``DEFAULT_STEP_ALLOWANCE`` x the run's planned
  steps (300 s + 5 s per step: 20 times the ``mpc`` suite's budget of 0.25 s per step, so
  only a run that is stuck, not one that is slow, meets it; a 100-step run is stopped
  after 800 s of CPU). Give a time limit to bound runs more tightly.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

from bench.suites import RunSpec

HARD_GRACE = 2.0  # s: least grace past the time limit before a worker is killed (see hard_deadline)
WALL_BACKSTOP = 10.0  # a worker is also killed after this x its hard deadline of wall time (verdicts
#   stay CPU-based while the worker gets at least a tenth of a core)
DEFAULT_SETUP_ALLOWANCE = 300.0  # s of CPU: the watchdog of a run without a time limit allows this ...
DEFAULT_STEP_ALLOWANCE = 5.0  # ... plus this per planned step (see the module docstring)


class RunTimeout(RuntimeError):
    """Raised in place of a control step once a run's time limit has passed."""


class _Deadline:
    """A controller proxy that refuses to act once the process' CPU time passed its
    deadline (cooperative time limit, see the module docstring)."""

    def __init__(self, controller, deadline: float, limit: float) -> None:
        self._ctl, self._deadline, self._limit = controller, deadline, limit

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctl, name)

    def __call__(self, k: int, x):
        if time.process_time() > self._deadline:
            raise RunTimeout(f"time limit of {self._limit:g} s (CPU) reached before step {k}")
        return self._ctl(k, x)


def hard_deadline(limit: float | None) -> float | None:
    """Seconds after which a worker busy with a run of time limit ``limit`` is killed."""
    return None if limit is None else float(limit) + max(HARD_GRACE, 0.2 * float(limit))


def planned_steps(spec: RunSpec) -> int | None:
    """The control steps a run is asked for (``n_steps``, else duration / dt); None when
    its scenario is unknown (the run then fails at once)."""
    if spec.n_steps is not None:
        return max(int(spec.n_steps), 0)
    from bench.suites import scenarios

    sc = scenarios().get(spec.scenario)
    if sc is None:
        return None
    duration = sc.duration if spec.duration is None else spec.duration
    return max(int(round(float(duration) / float(sc.dt))), 0)


def run_deadline(spec: RunSpec, time_limit: float | None = None) -> tuple[float, str]:
    """The watchdog's hard deadline (CPU s) of a run, and how it was set: the run's time
    limit's ``hard_deadline``, else the default allowance for its planned steps."""
    limit = _limit(spec, time_limit)
    if limit is not None:
        return hard_deadline(limit), f"the hard deadline of its {limit:g} s time limit"
    try:
        steps = planned_steps(spec) or 0
    except Exception:  # a malformed spec: the run reports it itself
        steps = 0
    deadline = DEFAULT_SETUP_ALLOWANCE + DEFAULT_STEP_ALLOWANCE * steps
    return deadline, (f"the default watchdog for runs without a time limit ({DEFAULT_SETUP_ALLOWANCE:g} s + "
                      f"{DEFAULT_STEP_ALLOWANCE:g} s x {steps} planned steps)")


def _limit(spec: RunSpec, default: float | None) -> float | None:
    """The run's own time limit, else the sweep's."""
    return spec.time_limit if spec.time_limit is not None else default


@dataclass(frozen=True)
class Watchdog:
    """When a worker busy with a run is killed: after ``cpu`` s of its CPU time (wall time
    where /proc is missing) or ``wall`` s of wall time; ``why`` says where the numbers came from."""

    cpu: float
    wall: float
    why: str


def run_watchdog(spec: RunSpec, time_limit: float | None = None) -> Watchdog:
    """The watchdog of one run (see the module docstring): computed by the sweep's process,
    so that every executor applies the same numbers."""
    cpu, why = run_deadline(spec, time_limit)
    return Watchdog(cpu, WALL_BACKSTOP * cpu, why)


_CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def process_cpu_time(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) a live process has used, from
    /proc/<pid>/stat; None where that is not available."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime, stime (fields 14, 15)
    except (OSError, IndexError, ValueError):
        return None
