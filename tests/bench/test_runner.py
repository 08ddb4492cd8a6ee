"""Sweeps: run ids, resume after a kill, crash and timeout isolation, the processes executor."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.runner import execute_run, run_sweep
from bench.store import Store
from bench.suites import RunSpec, build_specs

REPO = Path(__file__).resolve().parents[2]
CALLS: list[str] = []


def _specs(n_seeds=3, steps=30):
    return build_specs(scenario="t4.2-three-doors", controller="pd,lqr", seeds=",".join(map(str, range(n_seeds))),
                       n_steps=steps)


def test_run_id_is_stable_and_ignores_defaulted_fields():
    a = RunSpec("t4.2-three-doors", "lqr")
    assert a.run_id == RunSpec.from_dict(a.to_dict()).run_id
    assert a.run_id == "38137458ebfd"  # the hashing scheme is part of the store format
    assert RunSpec("t4.2-three-doors", "lqr", seed=1).run_id != a.run_id
    assert len({s.run_id for s in _specs()}) == 6


def counting_run(spec, **kw):
    spec = RunSpec.from_dict(spec) if isinstance(spec, dict) else spec
    CALLS.append(spec.run_id)
    return execute_run(spec, **kw)


def test_interrupted_sweep_resumes_with_only_the_missing_runs(tmp_path):
    specs = _specs()
    state = {"n": 0}

    def dies_at_third(spec, **kw):
        state["n"] += 1
        if state["n"] == 3:
            raise KeyboardInterrupt  # like Ctrl-C or a kill in the middle of the sweep
        return execute_run(spec, **kw)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(specs, tmp_path, run_fn=dies_at_third, progress=False, isolate=False)
    assert len(Store(tmp_path).done_ids()) == 2
    assert len(pd.read_csv(tmp_path / "runs.csv")) == 2  # the table was written on the way out
    CALLS.clear()
    res = run_sweep(specs, tmp_path, run_fn=counting_run, progress=False, isolate=False)
    assert res.n_skipped == 2 and res.n_run == 4
    assert CALLS == [s.run_id for s in specs[2:]]  # exactly the missing runs, in order
    df = pd.read_csv(tmp_path / "runs.csv")
    assert sorted(df["run_id"]) == sorted(s.run_id for s in specs)
    CALLS.clear()
    assert run_sweep(specs, tmp_path, run_fn=counting_run, progress=False, isolate=False).n_run == 0 and not CALLS


def test_killed_process_then_rerun_completes_only_missing(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "bench.cli", "run", "--scenario", "t4.2-three-doors", "--controller", "pd,lqr",
           "--seed", "0,1,2", "--steps", "150", "--out", str(out), "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            rows = list((out / "rows").glob("*.json")) if (out / "rows").is_dir() else []
            if len(rows) >= 2:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(10)
    done = {p.stem: p.stat().st_mtime_ns for p in (out / "rows").glob("*.json")}
    assert 1 <= len(done) < 6, "the sweep should have been killed midway"
    # nothing is corrupt: every row parses, every trace loads, the table (if any) parses
    for p in (out / "rows").glob("*.json"):
        json.loads(p.read_text())
    for p in (out / "traces").glob("*.npz"):
        with np.load(p) as z:
            z["x"]
    if (out / "runs.csv").exists():
        pd.read_csv(out / "runs.csv")
    r = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{6 - len(done)} runs made, {len(done)} already in the store" in r.stdout
    after = {p.stem: p.stat().st_mtime_ns for p in (out / "rows").glob("*.json")}
    assert len(after) == 6
    assert all(after[k] == v for k, v in done.items())  # finished runs were not redone
    df = pd.read_csv(out / "runs.csv")
    assert len(df) == 6 and set(df["status"]) == {"completed"}


def test_failures_are_recorded_not_raised(tmp_path):
    specs = [RunSpec("t4.2-three-doors", "no-such-controller"), RunSpec("t4.2-three-doors", "lqr", n_steps=20),
             RunSpec("t4.2-three-doors", "lqr", n_steps=20, seed=5)]
    res = run_sweep(specs, tmp_path, progress=False, time_limit=None)
    rows = Store(tmp_path).rows()
    assert rows[specs[0].run_id]["status"] == "error"
    assert "no-such-controller" in rows[specs[0].run_id]["message"]
    assert rows[specs[1].run_id]["status"] == "completed"
    assert res.n_run == 3


def test_time_limit_ends_a_run_with_status_timeout(tmp_path):
    row = execute_run(RunSpec("t4.2-three-doors", "pd", n_steps=500), time_limit=1e-6)["row"]
    assert row["status"] == "timeout" and row["n_steps"] < 500


def test_seed_perturbs_the_start_reproducibly():
    a = execute_run(RunSpec("t4.2-three-doors", "lqr", n_steps=20, seed=3))
    b = execute_run(RunSpec("t4.2-three-doors", "lqr", n_steps=20, seed=3))
    c = execute_run(RunSpec("t4.2-three-doors", "lqr", n_steps=20))
    assert np.array_equal(a["trace"]["x"], b["trace"]["x"])
    assert not np.allclose(a["trace"]["x"][0], c["trace"]["x"][0])


def crash_on_seed_one(spec, **kw):
    """A run that kills its worker process (like a segfaulting solver) for seed 1."""
    spec = RunSpec.from_dict(spec) if isinstance(spec, dict) else spec
    if spec.seed == 1:
        os._exit(3)
    return execute_run(spec, **kw)


def test_processes_executor_isolates_a_crashing_run(tmp_path):
    specs = build_specs(scenario="t4.2-three-doors", controller="lqr", seeds="0,1,2", n_steps=20)
    run_sweep(specs, tmp_path, executor="processes", workers=2, run_fn=crash_on_seed_one, progress=False)
    rows = Store(tmp_path).rows()
    status = {s.seed: rows[s.run_id]["status"] for s in specs}
    assert status == {0: "completed", 1: "crashed", 2: "completed"}
    assert "exit code 3" in rows[specs[1].run_id]["message"]
    serial = execute_run(specs[2])["row"]
    assert serial["rmse_x"] == pytest.approx(rows[specs[2].run_id]["rmse_x"], rel=1e-12)


SYNC_ENV = "CABLEBENCH_TEST_SYNC"  # the directory where the runs of the race test meet


def _wait_for(path: Path, what: str, timeout: float = 120.0) -> None:
    """Wait until ``path`` exists (the timeout only turns a deadlock into a failure)."""
    end = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > end:
            raise TimeoutError(f"{what}: {path.name} did not appear in {timeout:g} s")
        time.sleep(0.01)


def _gone(pid: int) -> bool:
    """The process has exited (a zombie waiting to be reaped counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except (FileNotFoundError, ProcessLookupError):  # gone before open, or between open and read
        return True


def paired_run(spec, **kw):
    """Pairs of runs (seeds 2p, 2p+1) in flight together: the odd one kills its worker
    exactly while the sweep's process is recording the even one's row."""
    spec = RunSpec.from_dict(spec) if isinstance(spec, dict) else spec
    sync, pair = Path(os.environ[SYNC_ENV]), spec.seed // 2
    if spec.seed % 2:
        (sync / f"started-{pair}").write_text(str(os.getpid()))
        _wait_for(sync / f"recording-{pair}", "the sibling's row being recorded")
        os._exit(3)
    _wait_for(sync / f"started-{pair}", "the crashing run starting")
    return execute_run(spec, **kw)


def test_processes_executor_keeps_every_row_when_a_worker_dies_during_recording(tmp_path, monkeypatch):
    """The race of a loaded machine, forced: a worker dies while the sweep's process is
    busy writing a sibling's row. Both orders of the two workers occur (the second pair is
    listed crasher first, so the worker that ran the first sibling gets the second crasher)."""
    import bench.runner.executors.processes as runner  # the executor that records each row

    if not Path(f"/proc/{os.getpid()}/stat").exists():
        pytest.skip("needs /proc to see a worker's death")
    sync = tmp_path / "sync"
    sync.mkdir()
    monkeypatch.setenv(SYNC_ENV, str(sync))
    record = runner._record

    def record_while_the_crasher_dies(store, bar, row, trace=None):
        if row["status"] == "completed":
            pair = row["seed"] // 2
            pid = int((sync / f"started-{pair}").read_text())
            (sync / f"recording-{pair}").touch()
            end = time.monotonic() + 120
            while not _gone(pid) and time.monotonic() < end:
                time.sleep(0.01)
        record(store, bar, row, trace)

    monkeypatch.setattr(runner, "_record", record_while_the_crasher_dies)
    specs = build_specs(scenario="t4.2-three-doors", controller="lqr", seeds="0,1,3,2", n_steps=20)
    run_sweep(specs, tmp_path / "out", executor="processes", workers=2, run_fn=paired_run, progress=False)
    rows = Store(tmp_path / "out").rows()
    assert sorted(rows) == sorted(s.run_id for s in specs)  # no row lost
    status = {s.seed: rows[s.run_id]["status"] for s in specs}
    assert status == {0: "completed", 1: "crashed", 2: "completed", 3: "crashed"}
    assert all("exit code 3" in rows[s.run_id]["message"] for s in specs if s.seed % 2)


def test_watchdog_without_a_time_limit_scales_with_the_planned_steps():
    from bench.runner import (DEFAULT_SETUP_ALLOWANCE, DEFAULT_STEP_ALLOWANCE, WALL_BACKSTOP, planned_steps,
                              run_watchdog)

    assert planned_steps(RunSpec("t4.2-three-doors", "lqr")) == 2000  # 40 s at 50 Hz
    assert planned_steps(RunSpec("t4.2-three-doors", "lqr", duration=2.0)) == 100
    assert planned_steps(RunSpec("t4.2-three-doors", "lqr", n_steps=30, duration=2.0)) == 30
    w = run_watchdog(RunSpec("t4.2-three-doors", "lqr", n_steps=30))
    assert w.cpu == DEFAULT_SETUP_ALLOWANCE + 30 * DEFAULT_STEP_ALLOWANCE and w.wall == WALL_BACKSTOP * w.cpu
    assert "default watchdog" in w.why and "30 planned steps" in w.why
    limited = run_watchdog(RunSpec("t4.2-three-doors", "lqr", n_steps=30, time_limit=4.0))
    assert limited.cpu == 6.0 and "4 s time limit" in limited.why  # hard_deadline(4) = 4 + max(2, 0.8)
    assert run_watchdog(RunSpec("t4.2-three-doors", "lqr", n_steps=30), time_limit=30.0).cpu == 36.0
    unknown = run_watchdog(RunSpec("no-such-scenario", "lqr"))  # fails at once when it runs
    assert unknown.cpu == DEFAULT_SETUP_ALLOWANCE


def hang_on_seed_one(spec, **kw):
    """Seed 1: a solve that never returns, busy in compiled code (no Python bytecode of the
    run sees its time limit); seed 2: one blocked without using CPU."""
    spec = RunSpec.from_dict(spec) if isinstance(spec, dict) else spec
    if spec.seed == 1:
        import numpy as np

        a = np.random.default_rng(0).normal(size=(200, 200))
        while True:
            a = np.tanh(a @ a)
    if spec.seed == 2:
        time.sleep(3600)
    return execute_run(spec, **kw)


def test_isolated_serial_kills_a_hung_run(tmp_path, monkeypatch):
    import bench.runner.limits as runner

    monkeypatch.setattr(runner, "HARD_GRACE", 1.0)  # hard deadline: 2 + 1 = 3 s of the worker's CPU time
    monkeypatch.setattr(runner, "WALL_BACKSTOP", 4.0)  # ... or 12 s of wall time (the blocked run)
    specs = build_specs(scenario="t4.2-three-doors", controller="lqr", seeds="0,1,2,3", n_steps=20)
    run_sweep(specs, tmp_path, isolate=True, time_limit=2.0, run_fn=hang_on_seed_one, progress=False)
    rows = Store(tmp_path).rows()
    assert [rows[s.run_id]["status"] for s in specs] == ["completed", "timeout", "timeout", "completed"]
    for s in specs[1:3]:
        assert "hard deadline" in rows[s.run_id]["message"]
    assert Store(tmp_path).environment()["executor"] == "serial (isolated worker process)"


def test_a_backend_that_keeps_timing_out_is_skipped(tmp_path):
    from bench.runner import failed_row

    calls = []

    def slow_backend(spec, **kw):
        calls.append(spec.backend)
        status = "timeout" if spec.backend == "slow" else "completed"
        return {"row": failed_row(spec, status, "synthetic"), "trace": None}

    specs = [RunSpec("t4.3-eight", "lmpc", backend=b, seed=i) for i in range(4) for b in ("slow", "fast")]
    run_sweep(specs, tmp_path, run_fn=slow_backend, skip_after_timeouts=2, progress=False, isolate=False)
    rows = Store(tmp_path).rows()
    assert calls.count("slow") == 2 and calls.count("fast") == 4
    assert [rows[s.run_id]["status"] for s in specs if s.backend == "slow"] == ["timeout"] * 2 + ["skipped"] * 2


def test_per_step_progress_is_throttled_and_read_back(tmp_path, monkeypatch):
    """A running run reports its step to a small file the sweep polls, at most every
    STEP_REPORT_INTERVAL (no clock is asserted: the interval is made long)."""
    import bench.runner.steps as runner

    monkeypatch.setattr(runner, "STEP_REPORT_INTERVAL", 3600.0)
    monkeypatch.setattr(runner, "step_file", lambda pid: str(tmp_path / f"steps-{pid}"))
    seen = []
    ctl = runner._Steps(lambda k, x: k, 50, lambda k, n: seen.append((k, n)))
    assert [ctl(k, None) for k in range(5)] == list(range(5))
    assert seen == [(0, 50)]  # one report in the interval, the controller called every step
    sink = runner._StepSink()
    sink.to_file(runner.step_file(123))
    sink.sink(7, 50)
    sink.sink(12, 50)  # overwrites in place
    assert runner.read_step(123) == (12, 50)
    assert runner.read_step(456) is None


def test_progress_bar_shows_the_running_step():
    import bench.runner.terminal as runner
    from bench.suites import RunSpec

    class Bar:
        postfix = None

        def set_postfix_str(self, text, refresh=True):
            self.postfix = text

    bar = Bar()
    runner._show_steps(bar, [(RunSpec("t5.1-spiral", "lmpc", backend="piqp"), (37, 50))])
    assert bar.postfix == "t5.1-spiral lmpc piqp step 37/50"
