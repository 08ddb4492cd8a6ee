"""No fault of a backend ends a sweep: a segfaulting and a hanging test-double backend, run
through the LMPC beside healthy runs, under the serial defaults (no time limit: the default
watchdog), the processes executor and Dask. Every row is there, with the right status.

The doubles are registered in the test process and, through ``CABLEBENCH_PLUGINS``, in every
worker process the sweep starts (``bench.runner.load_plugins``)."""
from __future__ import annotations

import os
import signal
import tempfile
import time

import pytest

import bench.runner.limits as limits
import solvers
from bench.runner import PLUGINS_ENV, run_sweep
from bench.store import Store
from bench.suites import RunSpec
from solvers.backends import Backend

STEPS = 10


class Segfaults(Backend):
    """A solver that segfaults in its first solve."""

    def solve(self, problem, warm):
        os.kill(os.getpid(), signal.SIGSEGV)


class Aborts(Backend):
    """A solver whose C code aborts (SIGABRT) in its first solve."""

    def solve(self, problem, warm):
        os.abort()


class Hangs(Backend):
    """A solver that never returns, busy: no Python check of the run's time ever runs."""

    def solve(self, problem, warm):
        while True:
            pass


DOUBLES = {"test/segfault": Segfaults, "test/abort": Aborts, "test/hang": Hangs}


def register_doubles() -> None:
    """The plugin entry point the workers call (``CABLEBENCH_PLUGINS=<this module>:register_doubles``)."""
    for name, cls in DOUBLES.items():
        solvers.register(name, cls, replace=True)


@pytest.fixture
def doubles(monkeypatch):
    register_doubles()
    monkeypatch.setenv(PLUGINS_ENV, f"{__name__}:register_doubles")
    # the default watchdog, scaled down: 3 s + 0.1 s x 10 steps = 4 s of the worker's CPU time
    # (the healthy runs here use well under 1 s); a busy hang reaches it whatever the load
    monkeypatch.setattr(limits, "DEFAULT_SETUP_ALLOWANCE", 3.0)
    monkeypatch.setattr(limits, "DEFAULT_STEP_ALLOWANCE", 0.1)
    yield
    for name in DOUBLES:
        solvers.unregister(name)


def _end_zygote() -> None:
    """End this process' worker zygote, if one runs: the next sweep starts a fresh one, with
    the environment of then."""
    from bench.runner import zygote

    with zygote._ZYGOTE_LOCK:
        for z in zygote._ZYGOTE:
            z.close()
        zygote._ZYGOTE.clear()


@pytest.fixture
def step_dir(tmp_path, monkeypatch):
    """A temporary directory of the test's own for the workers' step files (TMPDIR, in a
    zygote started for the test), so that another sweep on the machine cannot show in it."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setenv("TMPDIR", str(d))
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    _end_zygote()
    yield d
    _end_zygote()


def _step_files_left(d, patience: float = 120.0) -> list[str]:
    """The workers' step files still in ``d`` once they are gone or ``patience`` s have
    passed: the zygote removes a worker's file when it reaps the worker, and a Dask
    worker's zygote when the Dask worker ends. A wait for that event, not a timing."""
    end = time.monotonic() + patience
    while (left := sorted(p.name for p in d.glob("cablebench-steps-*"))) and time.monotonic() < end:
        time.sleep(0.2)
    return left


def _specs():
    run = lambda backend, seed=0: RunSpec("t5.1-eight", "lmpc", backend=backend, horizon=10, n_steps=STEPS,
                                          seed=seed)
    return [run("osqp"), run("test/segfault"), run("clarabel"), run("test/hang"), run("test/abort"),
            run("osqp", seed=1)]


EXPECTED = ["completed", "crashed", "completed", "timeout", "crashed", "completed"]


def _check(out, specs):
    rows = Store(out).rows(reload=True)
    assert set(rows) == {s.run_id for s in specs}  # every row is there
    assert [rows[s.run_id]["status"] for s in specs] == EXPECTED, [rows[s.run_id].get("message") for s in specs]
    assert "SIGSEGV" in rows[specs[1].run_id]["message"]
    assert "SIGABRT" in rows[specs[4].run_id]["message"]
    hang = rows[specs[3].run_id]
    assert "default watchdog" in hang["message"] and "10 planned steps" in hang["message"], hang["message"]
    assert hang["time_limit"] is None and hang["cpu_time"] >= 4.0
    for s, status in zip(specs, EXPECTED):
        if status == "completed":
            assert rows[s.run_id]["n_steps"] == STEPS


def test_serial_defaults_survive_a_segfault_and_a_hang(tmp_path, doubles, step_dir):
    specs = _specs()
    run_sweep(specs, tmp_path, progress=False)  # the defaults: serial, no time limit
    _check(tmp_path, specs)
    assert Store(tmp_path).environment()["executor"] == "serial (isolated worker process)"
    assert len({r["pid"] for r in Store(tmp_path).rows().values() if r["status"] == "completed"}) >= 2
    assert _step_files_left(step_dir) == []  # stopped, crashed and killed workers alike


def test_processes_executor_survives_a_segfault_and_a_hang(tmp_path, doubles, step_dir):
    specs = _specs()
    run_sweep(specs, tmp_path, executor="processes", workers=2, progress=False)
    _check(tmp_path, specs)
    assert _step_files_left(step_dir) == []


@pytest.mark.slow
def test_dask_survives_a_segfault_and_a_hang(tmp_path, doubles, step_dir):
    pytest.importorskip("dask.distributed")
    specs = _specs()
    run_sweep(specs, tmp_path, executor="dask", workers=2, progress=False)
    _check(tmp_path, specs)
    assert _step_files_left(step_dir) == []  # each Dask worker's worker process ended with it


def test_a_worker_alive_when_its_zygote_ends_leaves_no_step_file(step_dir):
    """A worker still running when the sweeping process ends (its zygote ends with it, and
    the worker is killed with the zygote) leaves no step file behind."""
    from multiprocessing.connection import wait

    from bench.runner.slot import _Slot
    from bench.runner.steps import step_file

    slot = _Slot(None)
    while not slot.ready:
        slot.check_started(bool(wait([slot.stdout], timeout=1.0)))
    assert os.path.exists(step_file(slot.pid))  # written by the worker as it started
    _end_zygote()
    assert _step_files_left(step_dir) == []


def test_a_plugin_that_cannot_load_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv(PLUGINS_ENV, "no_such_module_here:register")
    with pytest.raises(RuntimeError, match="CABLEBENCH_PLUGINS: cannot load 'no_such_module_here:register'"):
        run_sweep(_specs()[:1], tmp_path, progress=False)
    assert not (tmp_path / "rows").exists()  # refused before any run


def test_the_cli_defaults_survive_a_segfault(tmp_path, doubles):
    """`cablebench run` without --time-limit or --isolate (the ad-hoc defaults) isolates its
    runs: the segfaulting backend (a plugin, validated as a --backend) is one crashed row."""
    from bench.cli import main

    out = tmp_path / "cli"
    rc = main(["run", "--scenario", "t5.1-eight", "--controller", "lmpc", "--backend", "osqp",
               "--backend", "test/segfault", "--backend", "clarabel", "--horizon", "10",
               "--steps", str(STEPS), "--out", str(out), "--quiet"])
    assert rc == 0
    statuses = sorted(r["status"] for r in Store(out).rows(reload=True).values())
    assert statuses == ["completed", "completed", "crashed"]


def test_the_cli_refuses_a_plugin_that_cannot_load(tmp_path, monkeypatch, capsys):
    from bench.cli import main

    monkeypatch.setenv(PLUGINS_ENV, "no_such_module_here")
    rc = main(["run", "--scenario", "t5.1-eight", "--controller", "lmpc", "--steps", "2",
               "--out", str(tmp_path / "x")])
    assert rc == 2 and "CABLEBENCH_PLUGINS: cannot load 'no_such_module_here'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
