"""The regression check's tolerances against the stored baseline: every cell kind of
results/baselines/baseline.csv, moved by 5 % and by its floor, is flagged; an unperturbed
copy and a move within the tolerance pass; the runs behind the baseline are reproducible
far inside the tolerances; a check that cannot be made is a usage error, not a regression."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from bench.check import (DEFAULT_BASELINE, TOLERANCES, CheckReport, CheckUsageError, baseline_specs, check_run,
                         compare_rows, tolerance, update_baseline)
from bench.runner import execute_run
from bench.store import Store

BASELINE = Path(__file__).resolve().parents[2] / "results" / "baselines" / DEFAULT_BASELINE
ROUNDING = 1e-12  # values below are rounding (e.g. a clipped rotor thrust 8.9e-16 N over its limit)
pytestmark = pytest.mark.skipif(not BASELINE.is_file(), reason=f"no baseline at {BASELINE}")


@pytest.fixture(scope="module")
def base() -> dict[str, dict]:
    df = pd.read_csv(BASELINE)
    return {str(r["run_id"]): r for r in df.to_dict("records")}


def _compare(base, rows) -> CheckReport:
    return compare_rows(base, rows, CheckReport(BASELINE, Path("copy")))


def _comparable(base) -> list[str]:
    """Run ids the check compares metric by metric (a time limit hit makes a run not comparable)."""
    return [rid for rid, r in base.items() if r["status"] != "timeout"]


def _moved(base, rid, metric, value) -> dict[str, dict]:
    rows = {k: dict(v) for k, v in base.items()}
    rows[rid][metric] = value
    return rows


def _flags(base, rid, metric, value) -> bool:
    rep = _compare(base, _moved(base, rid, metric, value))
    assert not rep.missing
    hits = [(c.label, c.metric) for c in rep.regressions]
    assert all(rid in label and m == metric for label, m in hits), hits  # nothing else moved
    return bool(hits)


def test_an_unperturbed_copy_passes(base, tmp_path):
    rep = _compare(base, {k: dict(v) for k, v in base.items()})
    assert rep.ok and not rep.regressions and rep.n_compared == len(base)
    # through a store on disk as well (rows as JSON, as a sweep writes them)
    store = Store(tmp_path)
    for r in base.values():
        store.add({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} | {"repeat": 0})
    rep = check_run(tmp_path, BASELINE)
    assert rep.ok and rep.n_compared == len(base), rep.text()
    assert len(rep.not_comparable) == len(base) - len(_comparable(base))


@pytest.mark.parametrize("metric", list(TOLERANCES))
def test_a_five_percent_change_of_every_cell_is_flagged(base, metric):
    """Every cell above rounding moved by +-5 % is flagged; every cell (zeros included) moved by 1.5 x
    its tolerance (the floor, for small values and zeros) is flagged; half of it is not."""
    floor, rtol = TOLERANCES[metric]
    assert rtol < 0.05  # the relative part alone lets 5 % through nowhere
    cells = [(rid, float(base[rid][metric])) for rid in _comparable(base)]
    assert cells
    for rid, old in cells:
        if abs(old) > ROUNDING:  # a 5 % change of every value above rounding is beyond its floor
            assert 0.05 * abs(old) > tolerance(metric, old), (metric, rid, old)
            for sign in (1, -1):
                assert _flags(base, rid, metric, old * (1 + sign * 0.05)), (metric, rid, old, sign)
        tol = tolerance(metric, old)
        step = 1.5 * tol if tol else 1.0  # exact counts: one more failed solve
        assert _flags(base, rid, metric, old + step), (metric, rid, old)
        assert not _flags(base, rid, metric, old + 0.5 * tolerance(metric, old)), (metric, rid, old)
        assert _flags(base, rid, metric, float("nan"))  # a metric that stops being computed


def test_status_and_step_changes_are_flagged(base):
    for rid in _comparable(base):
        old = base[rid]
        assert _flags(base, rid, "n_steps", old["n_steps"] - 1)
        if old["status"] == "completed":  # a diverged baseline run that completes is no regression
            assert _flags(base, rid, "status", "diverged")
    timeout = [rid for rid in base if rid not in _comparable(base)]
    for rid in timeout:  # the machine's verdict: listed, never a regression
        rep = _compare(base, _moved(base, rid, "rmse_x", 2 * base[rid]["rmse_x"]))
        assert rep.ok and any(rid in m for m in rep.not_comparable)


def test_the_baseline_runs_are_reproducible_far_inside_the_tolerances(tmp_path):
    """The fastest baseline runs, run twice: the second run checked against a baseline made
    from the first moves no metric by more than a thousandth of its tolerance (measured:
    bit-identical)."""
    specs = baseline_specs(BASELINE, budget=5.0)  # the fastest recorded runs (lmpc, ilqr, pd_planner, ...)
    assert len(specs) >= 3
    runs = []
    for i in range(2):
        store = Store(tmp_path / f"run{i}")
        for spec in specs:
            store.add(execute_run(spec, keep_trace=False)["row"])
        runs.append(store.rows())
    first, second = runs
    assert all(r["status"] == "completed" for r in first.values())
    for rid, a in first.items():
        b = second[rid]
        for metric in TOLERANCES:
            x, y = float(a[metric]), float(b[metric])
            assert abs(x - y) <= 1e-3 * tolerance(metric, x) or (math.isnan(x) and math.isnan(y)), (rid, metric, x, y)
    update_baseline(tmp_path / "run0", tmp_path / "first.csv")
    assert check_run(tmp_path / "run1", tmp_path / "first.csv").ok


def test_a_check_that_cannot_be_made_is_a_usage_error(tmp_path):
    run = tmp_path / "run"
    Store(run).add({"run_id": "x", "scenario": "s", "controller": "c", "status": "completed", "repeat": 0})
    with pytest.raises(CheckUsageError, match="no baseline file .*missing.csv.*--update"):
        check_run(run, tmp_path / "missing.csv")
    (tmp_path / "empty.csv").write_text("run_id,status\n")
    with pytest.raises(CheckUsageError, match="names no runs"):
        check_run(run, tmp_path / "empty.csv")
    (tmp_path / "junk.csv").write_bytes(b"\x00\x01 not a table\n")
    with pytest.raises(CheckUsageError, match="unreadable"):
        check_run(run, tmp_path / "junk.csv")
    with pytest.raises(CheckUsageError, match="no run directory"):
        check_run(tmp_path / "nowhere", BASELINE)
    with pytest.raises(CheckUsageError, match="no finished runs"):
        update_baseline(tmp_path / "nowhere", tmp_path / "new.csv")
    assert not (tmp_path / "new.csv").exists()
    rep = check_run(run, BASELINE)  # a real comparison: every baseline run is missing -> exit 1
    assert rep.missing and rep.exit_code == 1


def test_the_report_names_the_cell_and_its_allowed_change(base):
    rid = _comparable(base)[0]
    old = float(base[rid]["rmse_x"])
    rep = _compare(base, _moved(base, rid, "rmse_x", old * 1.05))
    (change,) = rep.regressions
    assert change.metric == "rmse_x" and change.allowed == f"{tolerance('rmse_x', old):.3g}"
    text = rep.text()
    assert rid in text and "rmse_x" in text and "FAILED" in text
    json.dumps([c.line() for c in rep.regressions])  # plain text lines
