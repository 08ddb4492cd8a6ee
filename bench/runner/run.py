"""One run: a spec in, a store row and a trace out (``execute_run``), and the row of a run
that never finished (``failed_row``). Every executor calls these, so all give the same rows."""
from __future__ import annotations

import dataclasses
import json
import os
import re
import socket
import time
import traceback
from typing import TYPE_CHECKING

import numpy as np

from bench.runner.limits import _Deadline, _limit, planned_steps
from bench.runner.steps import _STEPS, _Steps
from bench.runner.threads import limited_blas_threads
from bench.suites import RunSpec

if TYPE_CHECKING:
    from bench.sim import Trace
    from problems.models import PayloadSystem

RUN_STATUSES = ("completed", "diverged", "error", "timeout", "crashed", "skipped")


def execute_run(spec: RunSpec | dict, *, time_limit: float | None = None,
                keep_trace: bool = True) -> dict:
    """Run one spec; never raises for a failing run. Returns {"row": dict, "trace": arrays|None}.

    This is the function every executor calls (in-process, in a worker process, or as a
    Dask task), so the three give the same rows; BLAS runs with one thread unless the
    environment says otherwise (:mod:`bench.runner.threads`).
    """
    with limited_blas_threads():
        return _execute_run(spec, time_limit=time_limit, keep_trace=keep_trace)


def _execute_run(spec: RunSpec | dict, *, time_limit: float | None, keep_trace: bool) -> dict:
    """:func:`execute_run`'s body."""
    if isinstance(spec, dict):
        spec = RunSpec.from_dict(spec)
    t0, c0 = time.perf_counter(), time.process_time()
    time_limit = _limit(spec, time_limit)
    row = _base_row(spec)
    row["time_limit"] = time_limit
    trace = None
    try:
        from bench.metrics import run_metrics
        from bench.sim import simulate
        from problems.controllers import CONTROLLERS, make_controller
        from problems.scenarios import get_scenario

        sc = get_scenario(spec.scenario)
        cls = CONTROLLERS.get(spec.controller)
        if cls is None:
            raise ValueError(f"unknown controller {spec.controller!r}; choose one of {sorted(CONTROLLERS)}")
        if spec.duration is not None:
            sc = dataclasses.replace(sc, duration=float(spec.duration))
        # the horizon goes to the controller, not into the scenario; until the controller
        # exists the row shows the one it is asked for (the scenario's by default)
        row["horizon"] = (spec.horizon or sc.horizon) if cls.has_horizon() else None
        np.random.seed(spec.seed)
        inst = sc.build()
        if spec.seed:  # seed s > 0: a reproducibly perturbed start (ScenarioInstance.perturbed_start)
            inst.x0 = inst.perturbed_start(spec.seed)
        ctl = make_controller(spec.controller, inst, backend=spec.backend, settings=spec.settings,
                              horizon=spec.horizon, **dict(spec.options))
        row["horizon"] = ctl.horizon  # the horizon the controller used (None: it has none)
        try:
            runner = ctl if time_limit is None else _Deadline(ctl, c0 + time_limit, time_limit)
            if _STEPS.sink is not None:  # the sweep shows this run's step k of K
                runner = _Steps(runner, planned_steps(spec) or 0, _STEPS.sink)
            tr = simulate(inst, runner, substeps=spec.substeps, n_steps=spec.n_steps)
        finally:
            try:
                ctl.close()
            except Exception:
                pass
        m = run_metrics(inst, tr)
        if tr.status == "error" and re.match(r"step \d+: RunTimeout\b", tr.message):
            m["status"] = "timeout"
        row.update({k: v for k, v in m.items() if k not in ("scenario", "controller", "settings")})
        row.update(_wall_stats(tr))
        row["backend"] = tr.backend or ""
        row["message_full"] = tr.message[:2000]
        trace = trace_arrays(tr, inst.system) if keep_trace else None  # the run's system: names and units
    except Exception as exc:  # setup or metric failure: recorded, never raised
        row.update(status="error", message=f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                   message_full=traceback.format_exc(limit=6)[-2000:], n_steps=0)
    row["wall_time"] = time.perf_counter() - t0
    row["cpu_time"] = time.process_time() - c0  # this process' CPU (all its threads): the cost under load
    return {"row": row, "trace": trace}


def _wall_stats(tr) -> dict:
    """Per-step wall time of the solve calls (solver + modelling layer), beside the
    solver-reported times of bench.metrics: the time a controller actually waits."""
    w = np.asarray(tr.solves.get("wall_time", []), float)
    w = w[np.isfinite(w)]
    if not w.size:
        return {"solve_wall_median": float("nan"), "solve_wall_p95": float("nan"), "solve_wall_max": float("nan")}
    return {"solve_wall_median": float(np.median(w)), "solve_wall_p95": float(np.percentile(w, 95)),
            "solve_wall_max": float(np.max(w))}


def _base_row(spec: RunSpec) -> dict:
    d = spec.to_dict()
    row = {"run_id": spec.run_id, "scenario": spec.scenario, "controller": spec.controller,
           "backend": spec.backend or "", "backend_requested": spec.backend or "",
           "settings": spec.settings, "horizon": spec.horizon,
           "seed": spec.seed, "repeat": spec.repeat, "n_steps_requested": spec.n_steps,
           "duration": spec.duration,
           "substeps": spec.substeps, "options": d["options"] or "",
           "spec": json.dumps(d, sort_keys=True, separators=(",", ":")), "host": socket.gethostname(),
           "pid": os.getpid(), "started_at": time.time()}
    try:
        from bench.suites import scenarios

        row["system"] = scenarios()[spec.scenario].system
    except Exception:
        row["system"] = ""
    return row


def failed_row(spec: RunSpec, status: str, message: str, *, time_limit: float | None = None,
               wall_time: float | None = None) -> dict:
    """The row of a run whose process died or was killed, or that was skipped (no metrics)."""
    row = _base_row(spec)
    row.update(status=status, message=message[:500], message_full=message[:2000], n_steps=0,
               time_limit=_limit(spec, time_limit))
    if wall_time is not None:
        row["wall_time"] = wall_time
    return row


def trace_arrays(trace: "Trace", system: "PayloadSystem") -> dict[str, np.ndarray]:
    """A Trace as plain arrays for the store's .npz (no pickles; ``bench.schema.TRACE``), with
    the state and input names and units of ``system`` (the run's plant)."""
    from bench.schema import input_units, state_units

    out = {"t": trace.t, "x": trace.x, "x_ref": trace.x_ref, "u_cmd": trace.u_cmd,
           "u_applied": trace.u_applied, "controller_time": trace.controller_time,
           "solve_status": np.asarray(trace.solve_status, dtype=str), "n_solves": trace.n_solves,
           "x_names": np.asarray(system.state_names, dtype=str),
           "x_units": np.asarray(state_units(system.state_names), dtype=str),
           "u_names": np.asarray(system.input_names, dtype=str),
           "u_units": np.asarray(input_units(system.input_names), dtype=str)}
    for f, v in trace.solves.items():
        out[f"solve_{f}"] = np.asarray(v, dtype=float)
    for f, v in trace.step_info.items():
        out[f"info_{f}"] = np.asarray(v, dtype=float)
    return out
