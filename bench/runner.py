"""Sweeps: run a list of run specs through an executor into a results store, resumably.

Executors
---------
``serial`` (the default, timing-clean): one run after another in this process. A run that
raises is recorded with status "error"; the plant simulator already turns controller
exceptions and divergence into statuses. Ctrl-C stops the sweep; finished runs are kept.
With ``isolate`` the runs still go one at a time, in one worker process that is replaced
when it dies or overruns the hard deadline (see ``processes``): the only way to bound a
single solve that never returns (a time limit in-process is cooperative).

``processes``: a pool of ``workers`` fresh (spawned) worker processes with the BLAS/OpenMP
thread variables set to 1 (as Dask's nanny does), one run at a time each. A worker that
dies (segfault, os._exit, out of memory) is replaced and its run recorded as "crashed"; one
that overruns the hard deadline (below) is killed and its run recorded as
"timeout".

``dask``: a LocalCluster of ``workers`` processes with one thread each, or an existing
scheduler at ``scheduler`` ("tcp://host:8786"). Runs are tasks returning their row and
trace to this process, which writes the store, so workers need the package installed but no
shared file system. A run whose worker dies repeatedly is recorded as "crashed".

Every executor enforces the time limit cooperatively: the controller is asked for no new
input after the limit, the run ends with status "timeout" (setup is not interruptible). A
run's limit is its spec's ``time_limit`` (the suites set one per part), else the sweep's
``time_limit``. Limits count the CPU time of the process running the run (all its threads;
workers run BLAS with one thread), not wall time: on a machine shared with other jobs a run
gets the same verdict as on an idle one (on an idle machine the two agree for the
single-threaded solvers here). The hard deadline (processes, isolated serial) is
``hard_deadline(limit)`` = limit + max(``HARD_GRACE``, limit / 5) of the worker's CPU time
(Linux, from /proc; elsewhere wall time), with a wall-clock backstop of ``WALL_BACKSTOP`` x
that for a run blocked without using CPU. The grace is short on purpose: a run still in its
solve at the limit is a timeout either way (the next step's check ends it); waiting longer
only keeps its partial trace.

Resume: a spec whose run_id already has a row in the store is skipped (``rerun_failed``
also redoes runs whose status is not "completed"; ``rerun`` redoes everything).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import re
import socket
import struct
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import numpy as np

from bench.store import Store
from bench.suites import RunSpec, uses_horizon

FINISHED_OK = {"completed"}
RUN_STATUSES = ("completed", "diverged", "error", "timeout", "crashed", "skipped")
SEED_POS_STD = 0.05  # m, payload start perturbation per axis for seed > 0
SEED_ANGLE_STD = 2.0  # deg, cable angle perturbation for seed > 0
HARD_GRACE = 2.0  # s: least grace past the time limit before a worker is killed (see hard_deadline)
WALL_BACKSTOP = 10.0  # a worker is also killed after this x its hard deadline of wall time (verdicts
#   stay CPU-based while the worker gets at least a tenth of a core)
THREAD_DEFAULTS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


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


def trace_arrays(trace) -> dict[str, np.ndarray]:
    """A Trace as plain arrays for the store's .npz (no pickles)."""
    out = {"t": trace.t, "x": trace.x, "x_ref": trace.x_ref, "u_cmd": trace.u_cmd,
           "u_applied": trace.u_applied, "controller_time": trace.controller_time,
           "solve_status": np.asarray(trace.solve_status, dtype=str), "n_solves": trace.n_solves}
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
        if spec.horizon is not None:
            sc = dataclasses.replace(sc, horizon=int(spec.horizon))
        if spec.duration is not None:
            sc = dataclasses.replace(sc, duration=float(spec.duration))
        row["horizon"] = int(sc.horizon) if uses_horizon(cls) else None
        np.random.seed(spec.seed)
        inst = sc.build()
        perturb_initial_state(inst, spec.seed)
        kwargs: dict = dict(spec.options)
        if spec.backend is not None:
            kwargs["backend"] = spec.backend
        if spec.settings != "default" or cls.uses_backend:
            kwargs["settings"] = spec.settings
        ctl = make_controller(spec.controller, inst, **kwargs)
        try:
            runner = ctl if time_limit is None else _Deadline(ctl, c0 + time_limit, time_limit)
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
        trace = trace_arrays(tr) if keep_trace else None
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
              isolate: bool = False, skip_after_timeouts: int | None = None,
              run_fn: Callable[..., dict] | None = None) -> SweepResult:
    """Run every spec not yet in the store at ``out``; see the module docstring.

    ``isolate`` (serial executor): run one at a time in a worker process that is killed at
    the hard deadline, so that a solve that never returns cannot stall the sweep.
    ``skip_after_timeouts`` (serial and processes executors): once a backend has timed out
    this many times in this sweep, its remaining runs are recorded as "skipped" unrun.
    ``run_fn(spec, time_limit=, keep_trace=) -> {"row", "trace"}`` replaces ``execute_run``
    (tests; for the processes and dask executors it must be importable by reference)."""
    from bench.environment import capture

    t0 = time.perf_counter()
    store = out if isinstance(out, Store) else Store(out)
    store.root.mkdir(parents=True, exist_ok=True)
    store.add_specs([s.to_dict() | {"run_id": s.run_id} for s in specs])
    todo = pending(specs, store, rerun=rerun, rerun_failed=rerun_failed)
    n_skipped = len(specs) - len(todo)
    run_fn = run_fn or execute_run
    env = capture()
    bar = _progress(len(specs), n_skipped, progress)
    store.breaker = _Breaker(skip_after_timeouts)
    try:
        if not todo:
            store.write_environment(env, executor=executor, workers=store.environment().get("workers"))
        elif executor == "serial" and isolate:
            store.write_environment(env, executor="serial (isolated worker process)")
            _run_processes(todo, store, 1, time_limit, keep_traces, bar, None if run_fn is execute_run else run_fn)
        elif executor == "serial":
            store.write_environment(env, executor="serial")
            _run_serial(todo, store, run_fn, time_limit, keep_traces, bar)
        elif executor == "processes":
            store.write_environment(env, executor="processes")
            _run_processes(todo, store, workers or os.cpu_count() or 1, time_limit, keep_traces, bar,
                           None if run_fn is execute_run else run_fn)
        elif executor == "dask":
            _run_dask(todo, store, env, workers, scheduler, time_limit, keep_traces, bar, run_fn)
        else:
            raise ValueError(f"unknown executor {executor!r}; choose serial, processes or dask")
    finally:
        if bar is not None:
            bar.close()
        store.write_table()
    return SweepResult(store, list(specs), len(todo), n_skipped, time.perf_counter() - t0)


def _progress(total: int, done: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="run", file=sys.stderr, dynamic_ncols=True,
                desc="cablebench", leave=True)


def _tick(bar, row: dict) -> None:
    if bar is None:
        return
    bar.set_postfix_str(f"{row.get('scenario')} {row.get('controller')} {row.get('backend') or ''} "
                        f"-> {row.get('status')}"[:70])
    bar.update(1)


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
    for spec in todo:
        skipped = store.breaker.skip(spec)
        if skipped is not None:
            _record(store, bar, skipped)
            continue
        try:
            res = run_fn(spec, time_limit=time_limit, keep_trace=keep_traces)
        except Exception as exc:  # a run function that raises (execute_run never does)
            res = {"row": failed_row(spec, "error", f"{type(exc).__name__}: {exc}"), "trace": None}
        _record(store, bar, res["row"], res.get("trace"))


# ---- processes executor -----------------------------------------------------------------
# Workers are plain `python -c` subprocesses speaking length-prefixed pickles over their
# stdin/stdout (not multiprocessing: spawn re-imports the parent's __main__, which breaks
# for `python -c`/stdin parents, and fork is unsafe with threaded BLAS/CasADi). A worker's
# own stdout (solver banners, also from C) goes to its stderr, which is appended to
# <store>/workers.log.
_HEADER = struct.Struct("!Q")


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


def _stdio_worker() -> None:
    """Entry point of a worker process: (sys.path), then (run_fn, spec, limit, keep) -> result."""
    proto_in = os.fdopen(os.dup(0), "rb")
    proto_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed, by Python or by C, goes to the log, not into the protocol
    sys.stdout = sys.stderr
    path = _recv(proto_in)
    sys.path[:] = list(path) + [p for p in sys.path if p not in path]  # import what the parent imports
    _warm_up()
    _send(proto_out, "ready")
    while True:
        try:
            msg = _recv(proto_in)
        except (EOFError, KeyboardInterrupt):
            return
        if msg is None:
            return
        fn, spec, limit, keep = msg
        _send(proto_out, (fn or execute_run)(spec, time_limit=limit, keep_trace=keep))


def _warm_up() -> None:
    """Import the plant, controllers and every solver backend before the first run (~2 s), so
    that a fresh worker's first run does not spend its time limit on imports."""
    try:
        import bench.metrics  # noqa: F401
        import problems.controllers  # noqa: F401
        import problems.scenarios  # noqa: F401
        from bench.suites import installed_backends

        installed_backends()
    except Exception:  # a broken import shows in the run that needs it, with its traceback
        pass


class _Slot:
    """One worker process and the run it is busy with."""

    def __init__(self, log) -> None:
        env = dict(os.environ)
        for k, v in THREAD_DEFAULTS.items():
            env.setdefault(k, v)
        self.proc = subprocess.Popen([sys.executable, "-c", "import bench.runner as r; r._stdio_worker()"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, env=env)
        _send(self.proc.stdin, list(sys.path))
        self.spec: RunSpec | None = None
        self.ready = False  # set by its "ready" message, sent after the warm-up imports
        self.started = time.monotonic()
        self.cpu0: float | None = None
        self.hard: float | None = None

    def begin(self, hard: float | None) -> None:
        """Start the clocks of a new run with hard deadline ``hard`` (CPU s; None: none)."""
        self.started, self.cpu0, self.hard = time.monotonic(), process_cpu_time(self.proc.pid), hard

    def cpu_used(self) -> float:
        """CPU seconds the worker used on its current run (NaN where /proc is missing)."""
        cpu = process_cpu_time(self.proc.pid)
        return float("nan") if cpu is None or self.cpu0 is None else cpu - self.cpu0

    def overrun(self) -> bool:
        """Past the hard deadline: the run's CPU time (wall time where /proc is missing) or
        ``WALL_BACKSTOP`` x it of wall time."""
        if self.hard is None:
            return False
        wall = time.monotonic() - self.started
        cpu = self.cpu_used()
        return (wall if math.isnan(cpu) else cpu) > self.hard or wall > WALL_BACKSTOP * self.hard

    def check_started(self, readable: bool) -> None:
        """Take the worker's "ready" message if it is there; a worker that dies while it
        starts means the environment is broken (every run would fail): say so."""
        if readable:
            try:
                if _recv(self.proc.stdout) == "ready":
                    self.ready = True
                    return
            except (EOFError, OSError, pickle.UnpicklingError):
                pass
        if readable or self.proc.poll() is not None:
            self.kill()
            raise RuntimeError("a worker process died while starting; its output is in workers.log")

    def submit(self, msg) -> None:
        _send(self.proc.stdin, msg)

    def kill(self) -> None:
        try:
            self.proc.kill()
        except Exception:
            pass
        try:
            self.proc.wait(5)
        except Exception:
            pass
        for f in (self.proc.stdin, self.proc.stdout):
            try:
                f.close()
            except Exception:
                pass

    def stop(self) -> None:
        try:
            _send(self.proc.stdin, None)
            self.proc.wait(2)
        except Exception:
            pass
        if self.proc.poll() is None:
            self.kill()


def _run_processes(todo, store, n_workers, time_limit, keep_traces, bar, run_fn=None) -> None:
    from multiprocessing.connection import wait

    queue = list(todo)
    log = open(store.root / "workers.log", "ab")
    slots = [_Slot(log) for _ in range(min(n_workers, len(queue)))]
    try:
        while queue or any(s.spec is not None for s in slots):
            for s in slots:
                while s.ready and s.spec is None and queue:
                    skipped = store.breaker.skip(queue[0])
                    if skipped is None:
                        break
                    queue.pop(0)
                    _record(store, bar, skipped)
                if s.ready and s.spec is None and queue:
                    s.spec = queue.pop(0)
                    s.begin(hard_deadline(_limit(s.spec, time_limit)))
                    try:
                        s.submit((run_fn, s.spec.to_dict(), time_limit, keep_traces))
                    except (BrokenPipeError, OSError):
                        pass  # the worker is gone: detected below
            watched = [s for s in slots if s.spec is not None or not s.ready]
            ready = wait([s.proc.stdout for s in watched], timeout=0.5)
            for i, s in enumerate(slots):
                if not s.ready:  # starting: its first message says it has imported everything
                    s.check_started(s.proc.stdout in ready)
                    continue
                if s.spec is None:
                    continue
                res, failure = None, None
                if s.proc.stdout in ready:
                    try:
                        res = _recv(s.proc.stdout)
                    except (EOFError, OSError, pickle.UnpicklingError):
                        s.proc.wait(5)
                        failure = ("crashed", f"worker process died (exit code {s.proc.returncode})")
                elif s.proc.poll() is not None:
                    failure = ("crashed", f"worker process died (exit code {s.proc.returncode})")
                elif s.overrun():
                    failure = ("timeout", f"killed after the hard deadline of {s.hard:g} s (CPU; "
                                          f"{time.monotonic() - s.started:.1f} s wall)")
                if res is not None:
                    _record(store, bar, res["row"], res.get("trace"))
                    s.spec = None
                elif failure is not None:
                    row = failed_row(s.spec, *failure, time_limit=time_limit, wall_time=time.monotonic() - s.started)
                    row["cpu_time"] = s.cpu_used()
                    _record(store, bar, row)
                    s.kill()
                    s.spec = None
                    if queue:
                        slots[i] = _Slot(log)
            slots = [s for s in slots if s.proc.poll() is None]  # killed ones not replaced (queue empty)
    finally:
        for s in slots:
            s.stop()
        log.close()


# ---- dask executor ------------------------------------------------------------------------
def _worker_environment() -> dict:
    from bench.environment import capture

    return capture(backends=True)


def _run_dask(todo, store, env, workers, scheduler, time_limit, keep_traces, bar, run_fn=execute_run) -> None:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout=30)
    else:
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                               processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        try:
            worker_envs = client.run(_worker_environment)
        except Exception as exc:  # environment capture is informative, never fatal
            worker_envs = {"error": f"{type(exc).__name__}: {exc}"}
        store.write_environment(env, executor=f"dask ({scheduler or 'LocalCluster'})", workers=worker_envs)
        by_key = {}
        futures = []
        for spec in todo:
            f = client.submit(run_fn, spec.to_dict(), time_limit=time_limit, keep_trace=keep_traces,
                              key=f"cablebench-run-{spec.run_id}", pure=False)
            by_key[f.key] = spec
            futures.append(f)
        try:
            for fut in as_completed(futures):
                spec = by_key[fut.key]
                try:
                    res = fut.result()
                except Exception as exc:  # KilledWorker, lost connection, a raising task
                    status = "crashed" if type(exc).__name__ in ("KilledWorker", "CommClosedError") else "error"
                    res = {"row": failed_row(spec, status, f"{type(exc).__name__}: {exc}"), "trace": None}
                _record(store, bar, res["row"], res.get("trace"))
                fut.release()
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---- summary --------------------------------------------------------------------------------
def summary_table(df, max_rows: int = 400) -> str:
    """A plain-text table of a sweep's rows for the terminal."""
    if df is None or not len(df):
        return "(no runs)"
    cols = [("scenario", "scenario"), ("controller", "ctrl"), ("backend", "backend"), ("settings", "prof"),
            ("horizon", "N"), ("seed", "seed"), ("status", "status"), ("n_steps", "steps"),
            ("rmse_x", "rmse_x"), ("rmse_y", "rmse_y"), ("rmse_z", "rmse_z"), ("n_failures", "fails"),
            ("solve_time_median", "solve_med_ms"), ("solve_time_max", "solve_max_ms"), ("wall_time", "wall_s")]
    lines = []
    for _, r in df.head(max_rows).iterrows():
        cells = []
        for c, _h in cols:
            v = r.get(c, "")
            if c.startswith("solve_time"):
                v = "" if v is None or _nan(v) else f"{1e3 * float(v):.3f}"
            elif c.startswith("rmse"):
                v = "" if v is None or _nan(v) else f"{float(v):.4f}"
            elif c == "wall_time":
                v = "" if v is None or _nan(v) else f"{float(v):.1f}"
            elif c == "horizon":
                v = "" if v is None or _nan(v) else str(int(v))
            cells.append("" if v is None else str(v))
        lines.append(cells)
    heads = [h for _, h in cols]
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(heads)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*heads), fmt.format(*("-" * w for w in widths))] + [fmt.format(*c) for c in lines]
    if len(df) > max_rows:
        out.append(f"... {len(df) - max_rows} more rows in the store")
    return "\n".join(out)


def _nan(v) -> bool:
    try:
        return bool(np.isnan(float(v)))
    except (TypeError, ValueError):
        return False
