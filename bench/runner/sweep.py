"""A sweep: every spec not yet in the store, through the chosen executor, resumably.

Resume: a spec whose run_id already has a row in the store is skipped (``rerun_failed``
also redoes runs whose status is not "completed"; ``rerun`` redoes everything).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Iterable

from bench.runner.executors.dask import _run_dask
from bench.runner.executors.processes import _run_processes
from bench.runner.executors.serial import _run_serial
from bench.runner.plugins import load_plugins
from bench.runner.record import _Breaker
from bench.runner.run import execute_run
from bench.runner.terminal import _progress
from bench.store import Store
from bench.suites import RunSpec

if TYPE_CHECKING:
    import pandas as pd

FINISHED_OK = {"completed"}


@dataclass
class SweepResult:
    """What ``run_sweep`` did: its store, its specs, how many ran and how many were already
    there, and its wall time."""

    store: Store
    specs: list[RunSpec]
    n_run: int
    n_skipped: int
    wall_time: float

    def table(self) -> pd.DataFrame:
        """This sweep's rows (in spec order) from the store."""
        import pandas as pd

        rows = self.store.rows()
        return pd.DataFrame([rows[s.run_id] for s in self.specs if s.run_id in rows])


def pending(specs: Iterable[RunSpec], store: Store, *, rerun: bool = False,
            rerun_failed: bool = False) -> list[RunSpec]:
    """The specs still to run: those without a row in the store (``rerun_failed``: also those
    whose run did not complete; ``rerun``: all)."""
    if rerun:
        return list(specs)
    rows = store.rows(reload=True)
    todo = []
    for s in specs:
        r = rows.get(s.run_id)
        if r is None or (rerun_failed and r.get("status") not in FINISHED_OK):
            todo.append(s)
    return todo


def run_sweep(specs: list[RunSpec], out: str | os.PathLike | Store, *, executor: str = "serial",
              workers: int | None = None, scheduler: str | None = None, time_limit: float | None = None,
              progress: bool = True, rerun: bool = False, rerun_failed: bool = False, keep_traces: bool = True,
              isolate: bool = True, skip_after_timeouts: int | None = None,
              run_fn: Callable[..., dict] | None = None) -> SweepResult:
    """Run every spec not yet in the store at ``out``; see ``bench.runner``.

    ``isolate`` (serial executor; the other executors always isolate): True (the default)
    runs each spec in a worker process under the watchdog; False runs them in this process.
    ``skip_after_timeouts`` (serial and processes executors): once a backend has timed out
    this many times in this sweep, its remaining runs are recorded as "skipped" unrun.
    ``run_fn(spec, time_limit=, keep_trace=) -> {"row", "trace"}`` replaces ``execute_run``
    (tests; in worker processes it must be importable by reference)."""
    from bench.environment import capture

    t0 = time.perf_counter()
    load_plugins()  # here too: what the workers can run, this process can name
    store = out if isinstance(out, Store) else Store(out)
    store.root.mkdir(parents=True, exist_ok=True)
    store.add_specs([s.to_dict() | {"run_id": s.run_id} for s in specs])
    todo = pending(specs, store, rerun=rerun, rerun_failed=rerun_failed)
    n_skipped = len(specs) - len(todo)
    run_fn = run_fn or execute_run
    worker_fn = None if run_fn is execute_run else run_fn  # workers call execute_run by default
    env = capture()
    bar = _progress(len(specs), n_skipped, progress)
    store.breaker = _Breaker(skip_after_timeouts)
    try:
        if not todo:
            store.write_environment(env, executor=executor, workers=store.environment().get("workers"))
        elif executor == "serial" and isolate:
            store.write_environment(env, executor="serial (isolated worker process)")
            _run_processes(todo, store, 1, time_limit, keep_traces, bar, worker_fn)
        elif executor == "serial":
            store.write_environment(env, executor="serial (in process)")
            _run_serial(todo, store, run_fn, time_limit, keep_traces, bar)
        elif executor == "processes":
            store.write_environment(env, executor="processes")
            _run_processes(todo, store, workers or os.cpu_count() or 1, time_limit, keep_traces, bar, worker_fn)
        elif executor == "dask":
            _run_dask(todo, store, env, workers, scheduler, time_limit, keep_traces, bar, worker_fn)
        else:
            raise ValueError(f"unknown executor {executor!r}; choose serial, processes or dask")
    finally:
        if bar is not None:
            bar.close()
        store.write_table()
    return SweepResult(store, list(specs), len(todo), n_skipped, time.perf_counter() - t0)
