"""The serial (isolated) and processes executors: a pool of worker processes (``_Slot``), one
run at a time each, every run under its watchdog; a dead worker is replaced, its run recorded."""
from __future__ import annotations

from bench.runner.limits import run_watchdog
from bench.runner.record import _record
from bench.runner.slot import _Slot
from bench.runner.steps import read_step
from bench.runner.terminal import _show_steps


def _run_processes(todo, store, n_workers, time_limit, keep_traces, bar, run_fn=None) -> None:
    """The serial (isolated) and processes executors: ``n_workers`` worker processes."""
    from multiprocessing.connection import wait

    queue = list(todo)
    log = str(store.root / "workers.log")
    slots: list[_Slot] = [_Slot(log) for _ in range(min(n_workers, len(queue)))]
    try:
        while queue or any(s.busy for s in slots):
            for i, s in enumerate(slots):
                if s.ready and not s.busy and s.exited() is not None:  # died idle: no run lost
                    s.kill()
                    slots[i] = s = _Slot(log)
                while s.ready and not s.busy and queue:
                    spec = queue.pop(0)
                    skipped = store.breaker.skip(spec)
                    if skipped is not None:
                        _record(store, bar, skipped)
                        continue
                    s.begin(spec, (run_fn, spec.to_dict(), time_limit, keep_traces),
                            run_watchdog(spec, time_limit), time_limit)
            watched = [s.stdout for s in slots if s.busy or not s.ready]
            ready = wait(watched, timeout=0.5) if watched else []
            _show_steps(bar, [(s.spec, read_step(s.pid)) for s in slots if s.busy])
            for i, s in enumerate(slots):
                if not s.ready:  # starting: its first message says it has loaded the plugins
                    s.check_started(s.stdout in ready)
                    continue
                res = s.outcome(s.stdout in ready)
                if res is None:
                    continue
                _record(store, bar, res["row"], res.get("trace"))
                if s.dead:
                    slots[i] = _Slot(log) if queue else None
            slots = [s for s in slots if s is not None]  # dead ones are not replaced once the queue is empty
    finally:
        for s in slots:
            s.stop()
