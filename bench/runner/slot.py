"""One worker process and the run it is busy with (``_Slot``): the one place that decides how
a run in a worker ended (its answer, its worker's death: "crashed", the watchdog: "timeout").
The processes and the Dask executors drive slots."""
from __future__ import annotations

import math
import os
import pickle
import signal
import time

from bench.runner.limits import Watchdog, process_cpu_time
from bench.runner.plugins import PLUGINS_ENV
from bench.runner.run import failed_row
from bench.runner.steps import step_file
from bench.runner.zygote import _recv, _send, _where, _zygote
from bench.suites import RunSpec


def _readable(f) -> bool:
    from multiprocessing.connection import wait

    return bool(wait([f], timeout=0))


class _Slot:
    """One worker process and the run it is busy with.

    ``outcome`` is the one place that decides how a run ended: by the worker's answer, by
    the worker's death ("crashed") or by the watchdog ("timeout"). A slot is only dropped
    after ``outcome`` has returned its run's result, so no run is ever lost."""

    def __init__(self, log: str | None = None) -> None:
        self.log = log
        self.zygote = _zygote(log)
        self.pid, self.stdin, self.stdout = self.zygote.spawn(log)
        self.code: int | None = None  # the exit code, once the worker has ended
        self.spec: RunSpec | None = None
        self.ready = False  # set by its "ready" message, sent once its plugins are loaded
        self.dead = False  # killed or died: the slot must be replaced
        self.started = time.monotonic()
        self.cpu0: float | None = None
        self.watchdog: Watchdog | None = None
        self.time_limit: float | None = None

    @property
    def busy(self) -> bool:
        return self.spec is not None

    def exited(self, timeout: float = 0.0) -> int | None:
        """The worker's exit code if it has ended (waiting up to ``timeout`` s), else None."""
        if self.code is None:
            self.code = self.zygote.exit_code(self.pid, timeout)
        return self.code

    def begin(self, spec: RunSpec, msg, watchdog: Watchdog, time_limit: float | None) -> None:
        """Hand the worker a run; a worker that is already gone shows in ``outcome``."""
        try:  # the previous run's last step is not this one's
            os.truncate(step_file(self.pid), 0)
        except OSError:
            pass
        self.spec, self.watchdog, self.time_limit = spec, watchdog, time_limit
        self.started, self.cpu0 = time.monotonic(), process_cpu_time(self.pid)
        try:
            _send(self.stdin, msg)
        except (BrokenPipeError, OSError):
            pass

    def cpu_used(self) -> float:
        """CPU seconds the worker used on its current run (NaN where /proc is missing)."""
        cpu = process_cpu_time(self.pid)
        return float("nan") if cpu is None or self.cpu0 is None else cpu - self.cpu0

    def overrun(self) -> bool:
        """Past the watchdog: the run's CPU time (wall time where /proc is missing), or the
        wall-clock backstop."""
        wall = time.monotonic() - self.started
        cpu = self.cpu_used()
        return (wall if math.isnan(cpu) else cpu) > self.watchdog.cpu or wall > self.watchdog.wall

    def outcome(self, readable: bool) -> dict | None:
        """The busy run's {"row", "trace"} once it has ended, else None. ``readable``: the
        worker's pipe has data (from ``wait``). A worker that died is read first (it may
        have sent its answer before dying); a dead or overrunning worker is killed and its
        run gets a "crashed" or "timeout" row."""
        if self.spec is None:
            return None
        dead = self.exited() is not None
        if readable or (dead and _readable(self.stdout)):
            try:
                res = _recv(self.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                dead = True
            else:
                self.spec = None
                return res
        if dead:
            code = self.exited(timeout=5.0)
            how = describe_exit(code) if code is not None else "it closed its pipe"
            return self._failed("crashed", f"worker process died ({how})")
        if self.overrun():
            return self._failed("timeout", f"killed at {self.watchdog.why}: {self.cpu_used():.1f} s CPU, "
                                           f"{time.monotonic() - self.started:.1f} s wall")
        return None

    def _failed(self, status: str, message: str) -> dict:
        row = failed_row(self.spec, status, message, time_limit=self.time_limit,
                         wall_time=time.monotonic() - self.started)
        row["cpu_time"] = self.cpu_used()
        self.kill()
        self.spec = None
        return {"row": row, "trace": None}

    def check_started(self, readable: bool) -> None:
        """Take the worker's "ready" message if it is there; a worker that dies while it
        starts means the environment is broken (every run would fail): say so."""
        if readable:
            try:
                if _recv(self.stdout) == "ready":
                    self.ready = True
                    return
            except (EOFError, OSError, pickle.UnpicklingError):
                pass
        if readable or self.exited() is not None:
            self.kill()
            raise RuntimeError(f"a worker process died while starting ({PLUGINS_ENV}="
                               f"{os.environ.get(PLUGINS_ENV, '')!r}); {_where(self.log)}")

    def kill(self) -> None:
        """Kill the worker and wait for the zygote's report of its end (the zygote removes
        its step file first)."""
        self.dead = True
        if self.exited() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except OSError:
                pass
            self.exited(timeout=5.0)
        for f in (self.stdin, self.stdout):
            try:
                f.close()
            except Exception:
                pass

    def stop(self) -> None:
        try:
            _send(self.stdin, None)
        except Exception:
            pass
        self.exited(timeout=2.0)
        self.kill()


def describe_exit(code: int | None) -> str:
    """A worker's exit code in words (``solvers.isolation.describe_exit``)."""
    from solvers.isolation import describe_exit as describe

    return describe(code)
