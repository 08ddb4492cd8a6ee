"""`cablebench check`: passes on its own baseline, fails with a readable diff when a metric moves."""
from __future__ import annotations

import json

from bench.check import check_run, tolerance, update_baseline
from bench.cli import main
from bench.runner import run_sweep
from bench.suites import build_specs


def _sweep(tmp_path):
    specs = build_specs(scenario="t4.2-three-doors,t4.4-spiral-two", controller="lqr,pd", n_steps=40)
    run_sweep(specs, tmp_path / "run", progress=False)
    return specs


def test_check_passes_on_its_own_baseline_and_fails_on_a_perturbation(tmp_path, capsys):
    specs = _sweep(tmp_path)
    base = tmp_path / "baseline.csv"
    assert update_baseline(tmp_path / "run", base) == len(specs)
    assert base.stat().st_size < 20_000  # small enough to commit
    rep = check_run(tmp_path / "run", base)
    assert rep.ok and rep.n_compared == len(specs), rep.text()
    assert main(["check", str(tmp_path / "run"), "--baseline", str(base)]) == 0

    # move one metric beyond its tolerance and another within it
    row_file = tmp_path / "run" / "rows" / f"{specs[0].run_id}.json"
    row = json.loads(row_file.read_text())
    old = row["rmse_x"]
    row["rmse_x"] = old * 1.5 + 1e-3
    row["rmse_y"] = row["rmse_y"] + 0.5 * tolerance("rmse_y", row["rmse_y"])  # inside the tolerance: not reported
    row_file.write_text(json.dumps(row))
    rep = check_run(tmp_path / "run", base)
    assert not rep.ok
    text = rep.text()
    assert "rmse_x" in text and "rmse_y" not in text and f"{old:.6g} ->" in text
    assert specs[0].run_id in text and "FAILED" in text
    capsys.readouterr()
    assert main(["check", str(tmp_path / "run"), "--baseline", str(base)]) == 1
    assert "rmse_x" in capsys.readouterr().out


def test_status_change_and_missing_runs(tmp_path):
    specs = _sweep(tmp_path)
    base = tmp_path / "baseline.csv"
    update_baseline(tmp_path / "run", base)
    f = tmp_path / "run" / "rows" / f"{specs[1].run_id}.json"
    row = json.loads(f.read_text())
    row["status"] = "diverged"
    f.write_text(json.dumps(row))
    (tmp_path / "run" / "rows" / f"{specs[2].run_id}.json").unlink()
    rep = check_run(tmp_path / "run", base)
    assert not rep.ok
    assert any(c.metric == "status" and c.new == "diverged" for c in rep.regressions)
    assert len(rep.missing) == 1
