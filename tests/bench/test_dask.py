"""The same sweep through Dask gives the same metrics (timings aside) as the serial run:
once with a LocalCluster of 2 worker processes, once through a real scheduler's address
(a `dask scheduler` and two `dask worker` processes started here on 127.0.0.1)."""
from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.runner import run_sweep
from bench.store import TIMING_COLUMNS, Store
from bench.suites import build_specs

REPO = Path(__file__).resolve().parents[2]
IGNORED = set(TIMING_COLUMNS) | {"message_full"}


def _specs():
    specs = build_specs(scenario="t4.2-three-doors,t4.4-spiral-two", controller="pd,lqr", n_steps=40)
    specs += build_specs(scenario="t4.3-eight", controller="lmpc", backend="osqp", horizon=8, duration=0.4)
    return specs


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run_sweep(_specs(), out, progress=False)
    return Store(out).rows()


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return a == b
        return (math.isnan(fa) and math.isnan(fb)) or math.isclose(fa, fb, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _assert_same_metrics(serial, other):
    assert set(serial) == set(other)
    for rid, row in serial.items():
        o = other[rid]
        assert row["status"] == "completed", row.get("message")
        diff = {k: (row[k], o.get(k)) for k in row if k not in IGNORED and not _same(row[k], o.get(k))}
        assert not diff, f"{row['scenario']} {row['controller']}: {diff}"


@pytest.mark.slow
def test_local_cluster_matches_serial(serial_rows, tmp_path):
    run_sweep(_specs(), tmp_path, executor="dask", workers=2, progress=False)
    rows = Store(tmp_path).rows()
    _assert_same_metrics(serial_rows, rows)
    env = Store(tmp_path).environment()
    assert env["executor"].startswith("dask") and len(env["workers"]) == 2
    assert len({r["pid"] for r in rows.values()}) == 2  # both worker processes worked


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


@pytest.mark.slow
def test_real_scheduler_matches_serial(serial_rows, tmp_path):
    dask = shutil.which("dask")
    base = [dask] if dask else [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    if not dask:
        pytest.skip("the `dask` command is not installed")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(REPO))  # the workers import this tree
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                               "--idle-timeout", "300"], env=env, cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for i in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{i}",
                                           "--local-directory", str(tmp_path / f"w{i}")],
                                          env=env, cwd=tmp_path, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        from dask.distributed import Client

        deadline = time.monotonic() + 90
        client = None
        while client is None:
            try:
                client = Client(address, timeout=5)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        client.wait_for_workers(2, timeout=90)
        client.close()
        run_sweep(_specs(), tmp_path / "out", executor="dask", scheduler=address, progress=False)
    finally:
        _stop(procs)
    rows = Store(tmp_path / "out").rows()
    _assert_same_metrics(serial_rows, rows)
    env_doc = Store(tmp_path / "out").environment()
    assert env_doc["executor"] == f"dask ({address})" and len(env_doc["workers"]) == 2
