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
    assert {"profile_wall_qp.png", "profile_accuracy_qp.png", "sgm_qp.png", "traj_t4.2-three-doors.png"} <= figs
    assert not any(f.endswith("_nlp.png") for f in figs)  # no NLP backend ran: no NLP profile
    assert md.index("## Summary") < md.index("## Contents") < md.index("## Environment")
    assert "[Failures](#failures)" in md and "**Best backends per controller**" in md
    assert any(f.startswith("steps_t4.3-eight-lmpc") for f in figs)
    assert "steps_single-backend-1.png" in figs  # problems run by one backend share a figure
    # ... and one table, a row each, under the problem's name; the three-backend problem has its own
    singles = md[md.index("### Problems run by one backend\n"):md.index("## Performance profiles")]
    assert "| problem | backend |" in singles and "| t5.1-spiral / lmpc, profile default, N = 8, 15 steps |" in singles
    comparison = md[md.index("## Solver comparison"):md.index("## Performance profiles")]
    assert "### t5.1-spiral" not in comparison and "### t4.3-eight / lmpc" in comparison
    assert sum(f.startswith("steps_") for f in figs) == 2
    for col in ("| steps |", "| state viol | input viol | slack max |", "| setup (ms) | overhead med (ms) |"):
        assert col in md, col
    assert "15 of 1500" not in md  # 15 steps were asked for: the run is not "stopped early"
    for f in figs:
        assert f"fig/{f}" in md
        assert (path.parent / "fig" / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_in_worker_processes_give_the_same_report(tiny_store, tmp_path):
    """The figures render in a process pool by default; in this process (workers=1) the
    report and its figure set are the same (the text up to its timestamp line)."""
    out, _ = tiny_store
    pooled, serial = write_report(out, tmp_path / "pooled"), write_report(out, tmp_path / "serial", workers=1)
    strip = lambda p: [ln for ln in p.read_text().splitlines() if "generated" not in ln]
    assert strip(pooled) == strip(serial)
    figs = lambda p: sorted(f.name for f in (p.parent / "fig").glob("*.png"))
    assert figs(pooled) == figs(serial) and figs(pooled)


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
    from bench.report.thesis import _constraint_verdict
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


def _run(backend, t, *, status="completed", n_failures=0, controller="lmpc", worst=None):
    return {"scenario": "s", "controller": controller, "backend": backend, "settings": "default", "horizon": 10,
            "status": status, "n_failures": n_failures, "n_solve_steps": 10, "n_steps": 10,
            "solve_wall_median": t, "solve_wall_max": worst or 2 * t, "solve_time_median": t,
            "primal_residual_max": 1e-9, "dual_residual_max": 1e-9, "duality_gap_max": 1e-9}


def test_summary_ranks_fewest_failures_then_time_first():
    import pandas as pd

    from bench.report import best_backends

    g = pd.DataFrame([_run("osqp", 1e-4, n_failures=3), _run("piqp", 3e-3), _run("riccati+piqp", 1e-3),
                      _run("clarabel", 1e-3, worst=9e-3), _run("proxqp", 1e-5, status="timeout")])
    ranked = [e["backend"] for e in best_backends([g])["lmpc"]["ranked"]]
    # no failed solve before any failure (however fast); equal medians: the better worst step first
    assert ranked == ["riccati+piqp", "clarabel", "piqp", "osqp", "proxqp"]


def test_profiles_and_means_never_mix_qp_and_nlp_backends():
    import pandas as pd

    from bench.report import backend_kind, profile_ratios, sgm_data

    assert (backend_kind("piqp"), backend_kind("riccati+piqp"), backend_kind("casadi/ipopt")) == ("qp", "lq", "nlp")
    assert backend_kind("acados/sqp_rti+qpoases") == "nlp"  # judged by its name where not installed
    qp = pd.DataFrame([_run("piqp", 2e-3), _run("riccati+piqp", 1e-3)])
    nlp = pd.DataFrame([_run("casadi/ipopt", 4e-2, controller="nmpc"),
                        _run("casadi/fatrop", 3e-2, controller="nmpc")])
    r = profile_ratios([qp, nlp], lambda row: row["solve_wall_median"], {"qp", "lq"})
    assert set(r) == {"piqp", "riccati+piqp"} and r["piqp"][0] == 2.0
    r = profile_ratios([qp, nlp], lambda row: row["solve_wall_median"], {"nlp"})
    assert set(r) == {"casadi/ipopt", "casadi/fatrop"}
    assert [e["backend"] for e in sgm_data([qp, nlp], kinds={"nlp"})] == ["casadi/fatrop", "casadi/ipopt"]


def test_sgm_table_shows_no_time_for_a_backend_that_solved_nothing():
    import pandas as pd

    from bench.report import sgm_table

    g = pd.DataFrame([_run("piqp", 2e-3), _run("osqp", 1e-3, n_failures=10)])
    md, _ = sgm_table([g])
    row = next(ln for ln in md.splitlines() if ln.startswith("| osqp"))
    assert "none solved" in row and "100 %" in row


def test_accuracy_ratios_use_a_floor_not_exact_zeros():
    import pandas as pd

    from bench.report import ACCURACY_FLOOR, accuracy, profile_ratios

    a, b = _run("piqp", 1e-3), _run("clarabel", 1e-3)
    a.update(primal_residual_max=0.0, dual_residual_max=0.0, duality_gap_max=0.0)
    b.update(primal_residual_max=2 * ACCURACY_FLOOR, dual_residual_max=0.0, duality_gap_max=0.0)
    assert accuracy(a) == ACCURACY_FLOOR
    r = profile_ratios([pd.DataFrame([a, b])], accuracy)
    assert r["piqp"][0] == 1.0 and r["clarabel"][0] == pytest.approx(2.0)


def test_thesis_verdicts_list_each_outcome_with_its_basis():
    from bench.report import thesis_verdicts

    md = ("### Table 4.2\n\n**t4.2-a** — x\n\n| table |\n\nOrdering ...\n\n### Table 5.1\n\n**t5.1-b** — y\n\n"
          "(constraint claim not comparable: lmpc ran shorter than the 30 s the claim covers) Measured: z.\n")
    orderings = [{"table": "4.2", "scenario": "t4.2-a", "thesis": ["lqr", "pd"], "suite": ["pd", "lqr"],
                  "holds": False, "basis": "full duration"},
                 {"table": "4.3", "scenario": "t4.3-c", "thesis": ["ilqr", "lqr"], "suite": ["ilqr", "lqr"],
                  "holds": True, "basis": "the first 2 s, common to these runs (the thesis' values cover 40 s)"}]
    v = thesis_verdicts(md, orderings)
    assert [o for o, _ in v] == ["holds", "does not hold", "not comparable"]
    assert "the first 2 s of 40 s" in v[0][1] and "full duration" in v[1][1]
    assert v[2][1] == "Table 5.1 `t5.1-b`, constraint claim: lmpc ran shorter than the 30 s the claim covers"


def test_figures_keep_series_apart_and_axes_on_the_reference(tmp_path):
    from bench import plots

    names = [f"cvxpy/S{i}" for i in range(11)] + ["piqp", "osqp"]
    panels = plots.panels_by_family(names, {n: n.split("/")[0] if "/" in n else "native" for n in names})
    assert all(len(members) <= plots.PER_PANEL for _, members in panels)
    assert [len(m) for _, m in panels] == [6, 5, 2]  # balanced chunks, one family per panel
    ref = np.stack([np.cos(np.linspace(0, 6, 50)), np.sin(np.linspace(0, 6, 50)), np.zeros(50)], axis=1)
    lo, hi = plots.view_box(ref)
    diverged = np.array([[1.0, 0.0, 0.0], [1.5, 0.0, 0.0], [-37000.0, 0.0, 0.0], [-37001.0, 0.0, 0.0]])
    cut, k = plots.clip_to_box(diverged, lo, hi)
    assert k == 2 and len(cut) == 3  # cut where it leaves the reference's view
    p = plots.trajectories(ref, {"lqr": diverged, "lmpc": ref}, tmp_path / "t.png", title="t",
                           errors={"lqr": np.r_[0.0, 1.0, 3.7e4, 3.7e4], "lmpc": np.zeros(50)})
    assert p.read_bytes()[:4] == b"\x89PNG"
    rows = [{"name": "piqp", "value": 2.0, "success": 1.0, "problems": 3},
            {"name": "osqp", "value": float("nan"), "success": 0.0, "problems": 3}]
    assert plots.sgm_dots(rows, tmp_path / "s.png", title="t", xlabel="ms").is_file()


def test_a_repeated_run_is_one_problem_entry_with_median_times_and_its_worst_repeat():
    """``--repeats`` runs the same task again for timing statistics: the report folds them
    into one row per backend (times the median over the repeats, the row the repeat that
    fared worst), and one problem, not one per repeat; runs with other options stay apart."""
    import json

    import pandas as pd

    from bench.report import best_backends, comparison_table, problems, sgm_data

    def rep(backend, k, t, **kw):
        spec = {"backend": backend, "controller": "lmpc", "repeat": k, "options": kw.pop("options", {})}
        return {**_run(backend, t, **kw), "repeat": k, "seed": 0, "run_id": f"{backend}{k}{spec['options']}",
                "spec": json.dumps(spec)}

    df = pd.DataFrame([rep("piqp", 0, 1e-3), rep("piqp", 1, 3e-3), rep("piqp", 2, 2e-3),
                       rep("osqp", 0, 1e-4), rep("osqp", 1, 1e-4, status="timeout"), rep("osqp", 2, 5e-4),
                       rep("piqp", 0, 9e-3, options={"soft": False})])
    df["controller"] = "lmpc"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("bench.report.comparison._uses_backend", lambda c: True)
        groups = problems(df)
    assert len(groups) == 1  # one problem, not one per repeat
    g = groups[0]
    assert len(g) == 3 and sorted(g["repeats"]) == [1, 3, 3]  # the soft=False run is not a repeat
    # ... and is named apart from them, by the option that differs
    assert set(g["backend"]) == {"piqp [soft=default]", "piqp [soft=false]", "osqp"}
    piqp = g[g["backend"] == "piqp [soft=default]"].iloc[0]
    assert piqp["solve_wall_median"] == pytest.approx(2e-3)  # the median over the repeats, not repeat 0's
    assert (piqp["repeat_wall_min"], piqp["repeat_wall_max"]) == (pytest.approx(1e-3), pytest.approx(3e-3))
    osqp = g[g["backend"] == "osqp"].iloc[0]
    assert osqp["status"] == "timeout" and osqp["repeat"] == 1  # a failure in any repeat shows
    assert osqp["repeat_statuses"] == "completed 2, timeout 1"
    assert osqp["solve_wall_median"] == pytest.approx(1e-4)
    md = comparison_table(g)
    assert "| repeats |" in md and "3; wall med 1-3 ms" in md and "completed 2, timeout 1" in md
    assert all(e["problems"] == 1 for e in sgm_data(groups))
    ranked = best_backends(groups)["lmpc"]
    assert ranked["runs"] == 7 and ranked["problems"] == 1
    assert {e["backend"]: e["runs"] for e in ranked["ranked"]} == {"piqp [soft=default]": 3, "piqp [soft=false]": 1,
                                                                   "osqp": 3}
    assert {e["kind"] for e in ranked["ranked"]} == {"qp"}
    from bench.report import family, profile_ratios

    assert family("piqp [soft=false]") == "native QP"
    from pathlib import Path

    from bench.report import section_summary
    from bench.report.drawing import _Context

    summary = section_summary(_Context(None, df, groups, Path("."), 0, "", []))
    assert "2 backends (3 set-ups), 7 runs on 1 problem" in summary
    assert set(profile_ratios(groups, lambda row: row["solve_wall_median"])) == set(g["backend"])


def test_a_repeated_runs_step_figure_is_the_step_by_step_median_over_its_repeats():
    from bench.report.steps import _step_series

    traces = {"a": [1.0, 5.0, 3.0], "b": [2.0, 1.0, 3.0], "c": [3.0, 2.0, np.nan], "short": [1.0]}

    class Traces:
        def load_trace(self, run_id):
            return {"solve_wall_time": np.array(traces[run_id])}

    row = {"run_id": "b", "repeat_run_ids": ("a", "b", "c")}
    assert np.allclose(_step_series(Traces(), row), [2.0, 2.0, 3.0])
    # repeats that ran different steps (one stopped early): the row's own run
    assert np.allclose(_step_series(Traces(), {**row, "repeat_run_ids": ("a", "short")}), traces["b"])
    assert np.allclose(_step_series(Traces(), {"run_id": "a"}), traces["a"])


def test_the_per_step_labels_of_problems_run_by_one_backend_name_their_profile_and_seed():
    """Two single-backend problems that differ in their profile or seed only get two series
    (before, one label for both: the second overwrote the first)."""
    import pandas as pd

    from bench.report.steps import _step_figures

    class Traces:
        def load_trace(self, run_id):
            return {"solve_wall_time": np.full(3, float(len(run_id)))}

    rows = [{**_run("piqp", 1e-3), "run_id": "r" * (i + 1), "settings": s, "seed": seed}
            for i, (s, seed) in enumerate((("default", 0), ("low", 0), ("default", 1), ("default", 1)))]
    rows[3]["duration"] = 4.0  # the same name as rows[2]: kept apart by a number
    figs = list(_step_figures([pd.DataFrame([r]) for r in rows], Traces()))
    assert len(figs) == 1
    assert sorted(figs[0][1]) == ["s / lmpc, N 10 [piqp]", "s / lmpc, N 10, low [piqp]",
                                  "s / lmpc, N 10, seed 1 [piqp]", "s / lmpc, N 10, seed 1 [piqp] #2"]
