"""Sweeps: run a list of run specs through an executor into a results store, resumably.

Isolation
---------
Every run of a sweep runs in a worker process, under every executor and whether or not it
has a time limit: a run that segfaults, calls os._exit or runs out of memory kills only its
worker, which is replaced, and the run is recorded as "crashed"; a run that overruns its
hard deadline (the watchdog, below) is killed and recorded as "timeout". No run ends or
stalls a sweep, and every other run's row is kept.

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

Worker processes are forked from a warm "zygote" process (see "worker processes" below)
with the BLAS/OpenMP thread variables set to 1 (as Dask's nanny does): the solver backends
are imported once, never charged to a run's time limit, and a replacement worker is ready in
milliseconds.

Time limits and the watchdog
----------------------------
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

Test doubles and experimental backends registered with ``solvers.register`` exist only in
the process that registered them. Name the modules that register them in the environment
variable ``CABLEBENCH_PLUGINS`` (comma-separated; "pkg.mod" imports the module, "pkg.mod:fn"
also calls ``fn()``): the sweep's process and every worker process (serial, processes and
Dask) load them before their first run (``load_plugins``).

Resume: a spec whose run_id already has a row in the store is skipped (``rerun_failed``
also redoes runs whose status is not "completed"; ``rerun`` redoes everything).
"""
from __future__ import annotations

import atexit
import dataclasses
import json
import math
import os
import pickle
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

from bench.store import Store
from bench.suites import RunSpec

FINISHED_OK = {"completed"}
RUN_STATUSES = ("completed", "diverged", "error", "timeout", "crashed", "skipped")
SEED_POS_STD = 0.05  # m, payload start perturbation per axis for seed > 0
SEED_ANGLE_STD = 2.0  # deg, cable angle perturbation for seed > 0
HARD_GRACE = 2.0  # s: least grace past the time limit before a worker is killed (see hard_deadline)
WALL_BACKSTOP = 10.0  # a worker is also killed after this x its hard deadline of wall time (verdicts
#   stay CPU-based while the worker gets at least a tenth of a core)
DEFAULT_SETUP_ALLOWANCE = 300.0  # s of CPU: the watchdog of a run without a time limit allows this ...
DEFAULT_STEP_ALLOWANCE = 5.0  # ... plus this per planned step (see the module docstring)
THREAD_DEFAULTS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
PLUGINS_ENV = "CABLEBENCH_PLUGINS"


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


def load_plugins(spec: str | None = None) -> list[str]:
    """Import the plugin modules named in ``CABLEBENCH_PLUGINS`` (or ``spec``): "pkg.mod"
    imports a module (which registers its backends on import), "pkg.mod:fn" also calls
    ``fn()`` (every time: it should register with ``replace=True``). Returns the entries."""
    import importlib

    text = os.environ.get(PLUGINS_ENV, "") if spec is None else spec
    loaded = []
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        module, _, fn = entry.partition(":")
        try:
            mod = importlib.import_module(module)
            if fn:
                getattr(mod, fn)()
        except Exception as exc:
            raise RuntimeError(f"{PLUGINS_ENV}: cannot load {entry!r}: {type(exc).__name__}: {exc}") from exc
        loaded.append(entry)
    return loaded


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


def _limit(spec: RunSpec, default: float | None) -> float | None:
    """The run's own time limit, else the sweep's."""
    return spec.time_limit if spec.time_limit is not None else default


def perturb_initial_state(inst, seed: int) -> None:
    """Seed s > 0: move the payload by N(0, 5 cm) per axis and each cable angle by N(0, 2 deg)."""
    if not seed:
        return
    rng = np.random.default_rng(int(seed))
    s = inst.system
    x0 = np.array(inst.x0, dtype=float)
    x0[0:6:2] += rng.normal(0.0, SEED_POS_STD, 3)
    for k in range(s.n_quads):
        for name in (f"alpha{k + 1}", f"beta{k + 1}"):
            x0[s.x_index(name)] += np.radians(rng.normal(0.0, SEED_ANGLE_STD))
    inst.x0 = x0  # a cached_property: assigning replaces the cached value


def trace_arrays(trace, system) -> dict[str, np.ndarray]:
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


def execute_run(spec: RunSpec | dict, *, time_limit: float | None = None,
                keep_trace: bool = True) -> dict:
    """Run one spec; never raises for a failing run. Returns {"row": dict, "trace": arrays|None}.

    This is the function every executor calls (in-process, in a worker process, or as a
    Dask task), so the three give the same rows.
    """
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
        perturb_initial_state(inst, spec.seed)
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


def failed_row(spec: RunSpec, status: str, message: str, *, time_limit: float | None = None,
               wall_time: float | None = None) -> dict:
    """The row of a run whose process died or was killed, or that was skipped (no metrics)."""
    row = _base_row(spec)
    row.update(status=status, message=message[:500], message_full=message[:2000], n_steps=0,
               time_limit=_limit(spec, time_limit))
    if wall_time is not None:
        row["wall_time"] = wall_time
    return row


# ---- sweeps --------------------------------------------------------------------------------
@dataclass
class SweepResult:
    store: Store
    specs: list[RunSpec]
    n_run: int
    n_skipped: int
    wall_time: float

    def table(self):
        """This sweep's rows (in spec order) from the store."""
        import pandas as pd

        rows = self.store.rows()
        return pd.DataFrame([rows[s.run_id] for s in self.specs if s.run_id in rows])


def pending(specs: Iterable[RunSpec], store: Store, *, rerun: bool = False,
            rerun_failed: bool = False) -> list[RunSpec]:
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
    """Run every spec not yet in the store at ``out``; see the module docstring.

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


def _progress(total: int, done: int, enabled: bool):
    """The sweep's progress bar (runs done of all, on stderr), or None."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="run", file=sys.stderr, dynamic_ncols=True,
                desc="cablebench", leave=True, mininterval=STEP_REPORT_INTERVAL)


def _run_name(spec_or_row) -> str:
    get = spec_or_row.get if isinstance(spec_or_row, dict) else lambda k: getattr(spec_or_row, k, None)
    backend = get("backend") or get("backend_requested") or ""
    return " ".join(str(v) for v in (get("scenario"), get("controller"), backend) if v)


def _show_steps(bar, running: list) -> None:
    """Postfix of the bar while runs are busy: each one's name and step k/K (``running``:
    (spec, (k, K) or None) pairs; K = 0: unknown)."""
    if bar is None or not running:
        return
    parts = []
    for spec, step in running:
        where = "" if step is None else f" step {step[0]}/{step[1]}" if step[1] else f" step {step[0]}"
        parts.append(_run_name(spec) + where)
    text = "; ".join(parts)[:90]
    if text != getattr(bar, "_cablebench_postfix", None):
        bar._cablebench_postfix = text
        bar.set_postfix_str(text)  # callers update at most a few times a second


def _tick(bar, row: dict) -> None:
    """One run done: the bar counts it and shows how it ended."""
    if bar is None:
        return
    wall = row.get("wall_time")
    took = f" in {_duration(wall)}" if isinstance(wall, (int, float)) and math.isfinite(wall) else ""
    bar._cablebench_postfix = None
    bar.set_postfix_str(f"{_run_name(row)} -> {row.get('status')}{took}"[:90], refresh=False)
    bar.update(1)


def _duration(seconds: float) -> str:
    """Seconds in a human unit: 850 ms, 12.3 s, 4 min 5 s."""
    if seconds < 1:
        return f"{1e3 * seconds:.0f} ms"
    if seconds < 60:
        return f"{seconds:.1f} s"
    return f"{int(seconds // 60)} min {seconds % 60:.0f} s"


class _Breaker:
    """Counts timeouts per explicitly requested backend (runs with the controller's default
    backend neither count nor are skipped); past the threshold, that backend's runs are skipped."""

    def __init__(self, threshold: int | None) -> None:
        self.threshold, self.counts = threshold, {}

    def note(self, row: dict) -> None:
        b = row.get("backend_requested")
        if row.get("status") == "timeout" and b:
            self.counts[b] = self.counts.get(b, 0) + 1

    def skip(self, spec: RunSpec) -> dict | None:
        n = self.counts.get(spec.backend or "", 0)
        if not self.threshold or not spec.backend or n < self.threshold:
            return None
        return failed_row(spec, "skipped", f"backend {spec.backend} timed out {n} times earlier in this sweep")


def _record(store, bar, row, trace=None) -> None:
    store.add(row, trace)
    store.breaker.note(row)
    _tick(bar, row)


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


# ---- worker processes ---------------------------------------------------------------------
# A worker is forked, on request, from a zygote: a `python -c` process (not multiprocessing:
# spawn re-imports the parent's __main__, which breaks for `python -c`/stdin parents) started
# once per sweeping process, in its own session, with the BLAS/OpenMP thread variables at 1.
# It imports the plant, the controllers and every solver backend, then waits single-threaded,
# having solved nothing, so a fork copies no solver state or thread pool (the reasoning of
# multiprocessing's forkserver). A fresh worker is ready in milliseconds instead of the
# seconds of those imports, so replacing a crashed or killed worker costs nothing, and the
# zygote serves every later sweep of the process. A worker speaks length-prefixed pickles
# over two pipes whose parent ends the zygote passes over a Unix socket; the zygote reaps its
# workers and reports their exit codes, and when it ends (with the sweeping process) its
# workers are killed (Linux). A worker's output (solver banners, also from C) goes to
# <store>/workers.log (for Dask: the Dask worker's log).
_HEADER = struct.Struct("!Q")
ZYGOTE_START_TIMEOUT = 300.0  # s for the zygote's imports (a few seconds here)


def _send(f, obj) -> None:
    blob = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_HEADER.pack(len(blob)) + blob)
    f.flush()


def _recv(f):
    head = f.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise EOFError("worker closed its pipe")
    n = _HEADER.unpack(head)[0]
    blob = f.read(n)
    if len(blob) < n:
        raise EOFError("worker died mid-message")
    return pickle.loads(blob)


def _serve(proto_in, proto_out) -> None:
    """A worker's loop: load the plugins, say "ready", then (run_fn, spec, limit, keep) ->
    result until told to stop. A plugin that fails to load ends the worker (see _Slot)."""
    load_plugins()
    _STEPS.to_file(step_file(os.getpid()))
    _send(proto_out, "ready")
    while True:
        try:
            msg = _recv(proto_in)
        except EOFError:
            return
        if msg is None:
            return
        fn, spec, limit, keep = msg
        _send(proto_out, (fn or execute_run)(spec, time_limit=limit, keep_trace=keep))


def _warm_up() -> None:
    """Import the plant, controllers and every solver backend (and probe them) once, in the
    zygote, so that no worker's run spends its time limit on imports."""
    try:
        import bench.metrics  # noqa: F401
        import problems.controllers  # noqa: F401
        import problems.scenarios  # noqa: F401
        from bench.suites import installed_backends

        installed_backends()
    except Exception:  # a broken import shows in the run that needs it, with its traceback
        pass


def _worker_env() -> dict[str, str]:
    env = dict(os.environ)
    for k, v in THREAD_DEFAULTS.items():
        env.setdefault(k, v)
    return env


def _zygote_main(fd: int) -> None:
    """Entry point of the zygote (see above): warm up, then fork workers until the sweeping
    process closes the socket."""
    import select

    sock = socket.socket(fileno=fd)
    os.dup2(2, 1)  # anything printed goes to the log, never into a protocol
    sys.stdout = sys.stderr
    path = pickle.loads(sock.recv(1 << 20))
    sys.path[:] = list(path) + [p for p in sys.path if p not in path]  # import what the parent imports
    _warm_up()
    wake_r, wake_w = os.pipe()  # a worker's end wakes the loop at once (SIGCHLD)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    sock.send(pickle.dumps(("ready", os.getpid())))
    while True:
        _reap(sock)
        readable = select.select([sock, wake_r], [], [], 1.0)[0]
        if wake_r in readable:
            os.read(wake_r, 4096)
        if sock not in readable:
            continue
        blob = sock.recv(1 << 20)
        msg = pickle.loads(blob) if blob else None
        if msg is None:
            return
        _fork_worker(sock, *msg[1:], zygote_fds=(wake_r, wake_w))


def _reap(sock) -> None:
    """Collect exited workers and report ("exited", pid, exit code; -N for signal N)."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        sock.send(pickle.dumps(("exited", pid, os.waitstatus_to_exitcode(status))))


def _fork_worker(sock, path: list[str], env: dict[str, str], log: str | None, *,
                 zygote_fds: tuple[int, ...] = ()) -> None:
    """Fork one worker; send the sweeping process its pid and its pipes' ends."""
    req_r, req_w = os.pipe()
    resp_r, resp_w = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            sock.close()
            for fd in (req_w, resp_r, *zygote_fds):
                os.close(fd)
            signal.set_wakeup_fd(-1)
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
            _die_with_parent()
            if log:
                out = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
                os.dup2(out, 1)
                os.dup2(out, 2)
                os.close(out)
            os.environ.clear()
            os.environ.update(env)
            sys.path[:] = list(path) + [p for p in sys.path if p not in path]
            _serve(os.fdopen(req_r, "rb"), os.fdopen(resp_w, "wb"))
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            sys.stderr.flush()
            os._exit(code)
    os.close(req_r)
    os.close(resp_w)
    socket.send_fds(sock, [pickle.dumps(("forked", pid))], [resp_r, req_w])
    os.close(resp_r)
    os.close(req_w)


def _die_with_parent() -> None:
    """Linux: be killed when the zygote ends (it ends with the sweeping process)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except Exception:
        pass


class _Zygote:
    """The sweeping process' end of the zygote (see above); one per process, shared by threads."""

    def __init__(self, log: str | None) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        out = open(log, "ab") if log else None
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", f"import bench.runner as r; r._zygote_main({theirs.fileno()})"],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                env=_worker_env(), start_new_session=True)
        finally:
            theirs.close()
            if out is not None:
                out.close()
        self.sock, self.log = ours, log
        self.lock = threading.Lock()
        self.exits: dict[int, int] = {}
        ours.send(pickle.dumps(list(sys.path)))
        got = self._next(ZYGOTE_START_TIMEOUT)
        if got is None or got[0][0] != "ready":
            self.close()
            raise RuntimeError(f"the worker zygote did not start; {_where(log)}")

    def _next(self, timeout: float, *, exits: bool = False):
        """The next message with its file descriptors, or None on timeout or when the zygote
        is gone. Exit reports are kept in ``exits`` (and returned only if ``exits``)."""
        import select

        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left < 0 or not select.select([self.sock], [], [], left)[0]:
                return None
            data, fds, _, _ = socket.recv_fds(self.sock, 1 << 16, 2)
            if not data:
                return None
            msg = pickle.loads(data)
            if msg[0] == "exited":
                self.exits[msg[1]] = msg[2]
                if not exits:
                    continue
            return msg, fds

    def spawn(self, log: str | None) -> tuple[int, Any, Any]:
        """A new worker: (pid, its request pipe, its answer pipe)."""
        with self.lock:
            try:
                self.sock.send(pickle.dumps(("fork", list(sys.path), _worker_env(), log)))
                got = self._next(60.0)
            except OSError:
                got = None
        if got is None or got[0][0] != "forked":
            raise RuntimeError(f"the worker zygote died; {_where(self.log)}")
        (_, pid), (resp_r, req_w) = got
        return pid, os.fdopen(req_w, "wb"), os.fdopen(resp_r, "rb")

    def exit_code(self, pid: int, timeout: float = 0.0) -> int | None:
        """The exit code of worker ``pid`` once it has ended (waiting up to ``timeout`` s), else None."""
        end = time.monotonic() + timeout
        with self.lock:
            while pid not in self.exits:
                if self._next(max(0.0, end - time.monotonic()), exits=True) is None:
                    break
            return self.exits.get(pid)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        try:
            self.sock.close()
        finally:
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


_ZYGOTE: list[_Zygote] = []  # this process' zygote, started by the first sweep that needs one
_ZYGOTE_LOCK = threading.Lock()


def _zygote(log: str | None) -> _Zygote:
    with _ZYGOTE_LOCK:
        if not (_ZYGOTE and _ZYGOTE[0].alive()):
            _ZYGOTE[:] = [_Zygote(log)]
            atexit.register(_ZYGOTE[0].close)
        return _ZYGOTE[0]


def _where(log: str | None) -> str:
    return f"its output is in {log}" if log else "its output is above"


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
        self.dead = True
        try:
            os.unlink(step_file(self.pid))
        except OSError:
            pass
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
    from solvers.isolation import describe_exit as describe

    return describe(code)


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


# ---- dask executor ------------------------------------------------------------------------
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


# ---- summary --------------------------------------------------------------------------------
def summary_table(df, max_rows: int = 400) -> str:
    """A plain-text table of a sweep's rows for the terminal (``--verbose``): times in ms
    (per step) and s (per run), blanks for what a run does not have, and only the columns
    some row fills."""
    if df is None or not len(df):
        return "(no runs)"
    cols = [("scenario", "scenario"), ("controller", "ctrl"), ("backend", "backend"), ("settings", "prof"),
            ("horizon", "N"), ("seed", "seed"), ("status", "status"), ("n_steps", "steps"),
            ("rmse_x", "rmse_x m"), ("rmse_y", "rmse_y m"), ("rmse_z", "rmse_z m"), ("n_failures", "failed"),
            ("solve_time_median", "solve med ms"), ("solve_time_max", "solve max ms"), ("wall_time", "run s")]
    lines = []
    for _, r in df.head(max_rows).iterrows():
        cells = []
        for c, _h in cols:
            v = r.get(c, "")
            if v is None or _nan(v):
                v = ""
            elif c.startswith("solve_time"):
                v = f"{1e3 * float(v):.3g}"
            elif c.startswith("rmse"):
                v = f"{float(v):.4f}"
            elif c == "wall_time":
                v = f"{float(v):.1f}"
            elif c in ("horizon", "seed", "n_steps", "n_failures"):
                v = str(int(float(v)))
            cells.append(str(v))
        lines.append(cells)
    keep = [i for i in range(len(cols)) if any(c[i] for c in lines)]
    heads = [cols[i][1] for i in keep]
    lines = [[c[i] for i in keep] for c in lines]
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(heads)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*heads), fmt.format(*("-" * w for w in widths))] + [fmt.format(*c).rstrip() for c in lines]
    if len(df) > max_rows:
        out.append(f"... {len(df) - max_rows} more rows in the store")
    return "\n".join(out)


def _nan(v) -> bool:
    """NaN or pandas' NA (nullable columns)."""
    if type(v).__name__ == "NAType":
        return True
    try:
        return bool(np.isnan(float(v)))
    except (TypeError, ValueError):
        return False
