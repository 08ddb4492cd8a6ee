"""Sweeps: run a list of run specs through an executor into a results store, resumably.

Isolation
---------
Every run of a sweep runs in a worker process, under every executor and whether or not it
has a time limit: a run that segfaults, calls os._exit or runs out of memory kills only its
worker, which is replaced, and the run is recorded as "crashed"; a run that overruns its
hard deadline (the watchdog, ``bench.runner.limits``) is killed and recorded as "timeout".
No run ends or stalls a sweep, and every other run's row is kept.

Executors
---------
``serial`` (the default, timing-clean): one run after another, in one worker process.
``isolate=False`` runs them in this process instead (for debugging, and for a ``run_fn``
that cannot be pickled); then a run that raises is still recorded ("error"; the plant
simulator already turns controller exceptions and divergence into statuses), but a crash
ends the sweep and a hang stalls it. Ctrl-C stops the sweep; finished runs are kept.

``processes``: a pool of ``workers`` such worker processes, one run at a time each.

``dask``: a LocalCluster of ``workers`` processes with one thread each, or an existing
scheduler at ``scheduler`` ("tcp://host:8786"). Each task runs its spec in a worker process
of its own (started by the Dask worker on its first task and kept), under the same
watchdog, so a crash or a hang is a row, never a lost Dask worker. Tasks return their row
and trace to this process, which writes the store, so workers need the package installed
but no shared file system. A Dask worker that dies anyway, repeatedly, gives "crashed".

Worker processes are forked from a warm "zygote" process (``bench.runner.zygote``) with the
BLAS/OpenMP thread variables set to 1 (as Dask's nanny does): the solver backends are
imported once, never charged to a run's time limit, and a replacement worker is ready in
milliseconds.

Modules, in reading order
-------------------------
``sweep`` (``run_sweep``: specs in, store out, resumably) calls an executor of
``executors`` (``serial``, ``processes``, ``dask``); each hands specs to ``run``
(``execute_run``: one run, one row), in a worker process of ``slot`` / ``zygote``, under
the time limits and the watchdog of ``limits``; ``record`` writes a finished run,
``steps`` and ``terminal`` show progress, ``plugins`` loads ``CABLEBENCH_PLUGINS``.

The names below are re-exported for callers; tests that monkeypatch a constant or a helper
patch it in the module that uses it (e.g. ``bench.runner.limits.HARD_GRACE``).
"""
from __future__ import annotations

from bench.runner.limits import (DEFAULT_SETUP_ALLOWANCE, DEFAULT_STEP_ALLOWANCE, HARD_GRACE, WALL_BACKSTOP,
                                 RunTimeout, Watchdog, _Deadline, hard_deadline, planned_steps,
                                 process_cpu_time, run_deadline, run_watchdog)
from bench.runner.plugins import PLUGINS_ENV, load_plugins
from bench.runner.run import RUN_STATUSES, execute_run, failed_row, trace_arrays
from bench.runner.slot import describe_exit
from bench.runner.steps import STEP_REPORT_INTERVAL, read_step, step_file
from bench.runner.sweep import FINISHED_OK, SweepResult, pending, run_sweep
from bench.runner.terminal import summary_table
from bench.runner.threads import THREAD_DEFAULTS, limited_blas_threads
from bench.runner.zygote import ZYGOTE_START_TIMEOUT

__all__ = ["DEFAULT_SETUP_ALLOWANCE", "DEFAULT_STEP_ALLOWANCE", "FINISHED_OK", "HARD_GRACE", "PLUGINS_ENV",
           "RUN_STATUSES", "STEP_REPORT_INTERVAL", "THREAD_DEFAULTS", "limited_blas_threads", "WALL_BACKSTOP", "ZYGOTE_START_TIMEOUT",
           "RunTimeout", "SweepResult", "Watchdog", "_Deadline", "describe_exit", "execute_run", "failed_row",
           "hard_deadline", "load_plugins", "pending", "planned_steps", "process_cpu_time", "read_step",
           "run_deadline", "run_sweep", "run_watchdog", "step_file", "summary_table", "trace_arrays"]
