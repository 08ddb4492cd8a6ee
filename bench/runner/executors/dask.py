"""The Dask executor: a LocalCluster of ``workers`` processes with one thread each, or an
existing scheduler. Each task runs its spec in a worker process of its own (``_Slot``, under
the same watchdog), so a crash or a hang is a row, never a lost Dask worker; tasks return
their row and trace, and this process writes the store (no shared file system needed)."""
from __future__ import annotations

import os
import sys
import threading

from bench.runner.limits import Watchdog, run_watchdog
from bench.runner.record import _record
from bench.runner.run import failed_row
from bench.runner.slot import _Slot
from bench.suites import RunSpec

_LOCAL = threading.local()  # a Dask worker thread's own worker process


def _isolated_task(run_fn, spec: dict, time_limit: float | None, keep_trace: bool, watchdog: Watchdog) -> dict:
    """A Dask task: run ``spec`` in this thread's worker process under ``watchdog`` (started
    on the first task, replaced after a crash or a kill)."""
    from multiprocessing.connection import wait

    slot = getattr(_LOCAL, "slot", None)
    if slot is None or slot.dead or slot.exited() is not None:
        if slot is not None:
            slot.kill()
        slot = _LOCAL.slot = _Slot(None)
    while not slot.ready:
        slot.check_started(bool(wait([slot.stdout], timeout=1.0)))
    slot.begin(RunSpec.from_dict(spec), (run_fn, spec, time_limit, keep_trace), watchdog, time_limit)
    while True:
        res = slot.outcome(bool(wait([slot.stdout], timeout=0.5)))
        if res is not None:
            return res


def _worker_environment() -> dict:
    from bench.environment import capture

    return capture(backends=True)


def _run_dask(todo, store, env, workers, scheduler, time_limit, keep_traces, bar, run_fn=None) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    import importlib.util

    cluster = None
    dashboard = importlib.util.find_spec("bokeh") is not None  # distributed serves it with bokeh
    if scheduler:
        client = Client(scheduler, timeout=30)
    else:  # ":0": a free port, so that two sweeps on one machine never collide
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, dashboard_address=":0" if dashboard else None)
        client = Client(cluster)
    link = client.dashboard_link if dashboard or scheduler else None
    msg = (f"Dask {'LocalCluster' if cluster else 'scheduler ' + scheduler}: dashboard at "
           f"{link or 'none (install bokeh>=3.1 for it)'}")
    if bar is not None:  # above the progress bar, not inside it
        bar.write(msg, file=sys.stderr)
    else:
        print(msg, file=sys.stderr, flush=True)
    try:
        try:
            worker_envs = client.run(_worker_environment)
        except Exception as exc:  # environment capture is informative, never fatal
            worker_envs = {"error": f"{type(exc).__name__}: {exc}"}
        store.write_environment(env, executor=f"dask ({scheduler or 'LocalCluster'})", workers=worker_envs)
        queue, by_key, running = list(todo), {}, as_completed(loop=client.loop)

        def submit() -> None:
            """Keep one task per worker thread in flight; the rest wait here, so that a backend
            that keeps timing out is skipped before its next run starts (``_Breaker``), as
            under the other executors."""
            threads = sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values())
            while queue and running.count() < max(1, threads):
                spec = queue.pop(0)
                skipped = store.breaker.skip(spec)
                if skipped is not None:
                    _record(store, bar, skipped)
                    continue
                f = client.submit(_isolated_task, run_fn, spec.to_dict(), time_limit, keep_traces,
                                  run_watchdog(spec, time_limit), key=f"cablebench-run-{spec.run_id}", pure=False)
                by_key[f.key] = spec
                running.add(f)

        submit()
        try:
            for fut in running:
                spec = by_key.pop(fut.key)
                try:
                    res = fut.result()
                except Exception as exc:  # KilledWorker, lost connection, a raising task
                    status = "crashed" if type(exc).__name__ in ("KilledWorker", "CommClosedError") else "error"
                    res = {"row": failed_row(spec, status, f"{type(exc).__name__}: {exc}"), "trace": None}
                _record(store, bar, res["row"], res.get("trace"))
                fut.release()
                submit()
        except BaseException:
            client.cancel(list(running.futures))
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
