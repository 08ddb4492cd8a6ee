"""Controller regression check against results/baselines (marker ``regression``).

Replays the baseline suite's runs (the fastest ones within ``--regression-budget`` seconds of
their recorded wall time; ``--regression-budget 0`` for all) and compares their plant-level
metrics with the stored baseline (``bench.check``'s tolerances). A failure prints the diff.
Regenerate the baseline after an intended change:

    cablebench run --suite baseline --out results/runs/baseline && cablebench check --update
"""
from __future__ import annotations

from pathlib import Path

import pytest

from bench.check import DEFAULT_BASELINE, baseline_specs, check_run
from bench.runner import run_sweep

BASELINE = Path(__file__).resolve().parents[2] / "results" / "baselines" / DEFAULT_BASELINE


@pytest.mark.regression
def test_controllers_match_the_baseline(tmp_path, request):
    if not BASELINE.is_file():
        pytest.skip(f"no baseline at {BASELINE}")
    budget = request.config.getoption("--regression-budget") or None
    specs = baseline_specs(BASELINE, budget=budget)
    assert specs, "the baseline names no runs"
    run_sweep(specs, tmp_path, progress=False, keep_traces=False)
    report = check_run(tmp_path, BASELINE, only={s.run_id for s in specs})
    assert report.n_compared == len(specs)
    assert report.ok, report.text()
