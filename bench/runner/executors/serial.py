"""The serial executor without isolation (``isolate=False``): runs one after another in this
process (for debugging, and for a ``run_fn`` that cannot be pickled). A run that raises is
recorded ("error"), but a crash ends the sweep and a hang stalls it."""
from __future__ import annotations

from bench.runner.record import _record
from bench.runner.run import failed_row
from bench.runner.steps import _STEPS
from bench.runner.terminal import _show_steps


def _run_serial(todo, store, run_fn, time_limit, keep_traces, bar) -> None:
    try:
        for spec in todo:
            _STEPS.sink = None if bar is None else (lambda k, n, spec=spec: _show_steps(bar, [(spec, (k, n))]))
            skipped = store.breaker.skip(spec)
            if skipped is not None:
                _record(store, bar, skipped)
                continue
            try:
                res = run_fn(spec, time_limit=time_limit, keep_trace=keep_traces)
            except Exception as exc:  # a run function that raises (execute_run never does)
                res = {"row": failed_row(spec, "error", f"{type(exc).__name__}: {exc}"), "trace": None}
            _record(store, bar, res["row"], res.get("trace"))
    finally:
        _STEPS.sink = None
