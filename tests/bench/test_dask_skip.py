"""The Dask executor skips a backend that keeps timing out (the rule of the other executors)
and prints the dashboard's address when it starts a LocalCluster."""
from __future__ import annotations

import pytest

from bench.runner import failed_row, run_sweep
from bench.store import Store
from bench.suites import RunSpec

pytest.importorskip("dask.distributed")


def slow_backend(spec, **kw):
    """Backend "slow" always times out (module level: pickled by reference into the workers)."""
    spec = RunSpec.from_dict(spec) if isinstance(spec, dict) else spec
    return {"row": failed_row(spec, "timeout" if spec.backend == "slow" else "completed", "synthetic"),
            "trace": None}


@pytest.mark.slow
def test_dask_skips_a_backend_that_keeps_timing_out(tmp_path, capsys):
    specs = [RunSpec("t4.3-eight", "lmpc", backend=b, seed=i) for i in range(4) for b in ("slow", "fast")]
    run_sweep(specs, tmp_path, executor="dask", workers=1, run_fn=slow_backend, skip_after_timeouts=2,
              progress=False)
    rows = Store(tmp_path).rows()
    # one worker thread, one run in flight: the third and fourth "slow" runs are never started
    assert [rows[s.run_id]["status"] for s in specs if s.backend == "slow"] == ["timeout"] * 2 + ["skipped"] * 2
    assert [rows[s.run_id]["status"] for s in specs if s.backend == "fast"] == ["completed"] * 4
    err = capsys.readouterr().err
    assert "Dask LocalCluster: dashboard at http://" in err, err[-500:]
