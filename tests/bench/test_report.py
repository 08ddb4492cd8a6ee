"""`cablebench report` from a tiny sweep: thesis tables, solver tables, profiles, figures, failures."""
from __future__ import annotations

import numpy as np
import pytest

from bench.report import profile_ratios, shifted_geomean, write_report
from bench.runner import run_sweep
from bench.suites import RunSpec, build_specs


@pytest.fixture(scope="module")
def tiny_store(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "run"
    specs = build_specs(scenario="t4.2-three-doors", controller="lqr,pd")  # Table 4.2 at thesis length
    specs += build_specs(scenario="t4.3-eight", controller="lmpc", backend="osqp,clarabel,piqp",
                         horizon=8, duration=0.6)
    specs += [RunSpec("t4.3-eight", "lmpc", backend="no-such/backend", horizon=8, duration=0.6)]
    specs += [RunSpec("t5.1-spiral", "lmpc", horizon=8, n_steps=15)]  # one backend; soft state bounds
    run_sweep(specs, out, progress=False)
    return out, specs


def test_report_has_tables_figures_and_failures(tiny_store):
    out, specs = tiny_store
    path = write_report(out)
    md = path.read_text()
    for heading in ("## Environment", "## Thesis tables", "### Table 4.2", "## Solver comparison per scenario",
                    "## Performance profiles and shifted geometric means", "## Per-step solve times",
                    "## Payload trajectories", "## Failures"):
        assert heading in md, heading
    assert "0.0260" in md and "0.0930" in md  # the thesis' Table 4.2 values beside ours
    assert "Ordering by mean RMSE" in md
    assert "no-such/backend" in md and "error" in md  # the failure, with its status
    assert "s = 1 ms" in md
    figs = {p.name for p in (path.parent / "fig").glob("*.png")}
    assert {"profile_time.png", "profile_accuracy.png", "traj_t4.2-three-doors.png"} <= figs
    assert any(f.startswith("steps_t4.3-eight-lmpc") for f in figs)
    assert "steps_single-backend-1.png" in figs  # problems run by one backend share a figure
    assert sum(f.startswith("steps_") for f in figs) == 2
    for col in ("| steps |", "| state viol | input viol | slack max |", "| setup (ms) | overhead med (ms) |"):
        assert col in md, col
    assert "15 of 1500" not in md  # 15 steps were asked for: the run is not "stopped early"
    for f in figs:
        assert f"fig/{f}" in md
        assert (path.parent / "fig" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_shifted_geomean_and_profiles():
    assert shifted_geomean([2e-3, 2e-3]) == pytest.approx(2e-3)
    # a 10 s shift would make this the arithmetic mean; 1 ms keeps the geometric character
    v = [1e-4, 1e-2]
    assert shifted_geomean(v) < np.mean(v) * 0.6
    assert shifted_geomean(v, shift=10.0) == pytest.approx(np.mean(v), rel=1e-3)
    import pandas as pd

    g = pd.DataFrame([{"backend": "a", "status": "completed", "n_failures": 0, "n_steps": 9, "t": 1.0},
                      {"backend": "b", "status": "completed", "n_failures": 0, "n_steps": 9, "t": 4.0},
                      {"backend": "c", "status": "error", "n_failures": 0, "n_steps": 5, "t": 0.5},
                      {"backend": "d", "status": "completed", "n_failures": 2, "n_steps": 9, "t": 0.1},
                      {"backend": "e", "status": "error", "n_failures": 0, "n_steps": 0, "t": 0.1}])
    r = profile_ratios([g], lambda row: row["t"])
    assert r["a"][0] == 1.0 and r["b"][0] == 4.0
    assert np.isinf(r["c"][0]) and np.isinf(r["d"][0])  # failed mid-run, or with failed solves
    assert "e" not in r  # refused before its first step: left out of the aggregates


def test_table_51_is_judged_by_constraints_over_the_whole_run():
    """Table 5.1's claim (LMPC keeps the bounds on the plant, the saturated LQR does not)
    holds only over full-length runs; a shortened LMPC run is not comparable, not a failure."""
    from bench.report import _constraint_verdict
    from problems.scenarios import get_scenario

    sc = get_scenario("t5.1-spiral")
    n_full = int(round(sc.duration / sc.dt))
    lqr = {"status": "diverged", "n_steps": 16, "max_state_violation": 0.64}
    full = {"status": "completed", "n_steps": n_full, "max_state_violation": 2e-4}
    orderings = []
    text = _constraint_verdict(sc, {"lmpc": full, "lqr": lqr}, "5.1", orderings)
    assert "**holds**" in text and orderings[-1]["holds"]
    text = _constraint_verdict(sc, {"lmpc": dict(full, max_state_violation=0.05), "lqr": lqr}, "5.1", orderings)
    assert "**does not hold**" in text and "lmpc left the bounds" in text
    n = len(orderings)
    text = _constraint_verdict(sc, {"lmpc": dict(full, n_steps=100), "lqr": lqr}, "5.1", orderings)
    assert text.startswith("(constraint claim not comparable: lmpc ran shorter") and "100 of 1500" in text
    assert len(orderings) == n  # no verdict recorded
