"""A thesis row filled by the controller's declared stand-in (``Controller.table_stand_in``):
the default suite runs nmpc_rti in nmpc's Table 5.2 rows; the report names it."""
from __future__ import annotations

import pandas as pd

from bench.report import table_run


def _row(controller, n_steps, status, backend=""):
    return {"scenario": "t5.2-spiral", "controller": controller, "backend": backend, "seed": 0, "repeat": 0,
            "settings": "default", "n_steps": n_steps, "status": status, "run_id": f"{controller}{n_steps}"}


def test_the_stand_in_fills_a_row_its_controller_did_not_cover():
    df = pd.DataFrame([_row("nmpc", 6, "timeout", "casadi/ipopt"), _row("nmpc_rti", 1500, "completed", "rti/riccati+piqp"),
                       _row("lmpc", 30, "diverged", "riccati+piqp")])
    r, ran = table_run(df, "t5.2-spiral", "nmpc")
    assert ran == "nmpc_rti" and r["n_steps"] == 1500
    r, ran = table_run(df, "t5.2-spiral", "lmpc")  # no stand-in declared: its own run, even a failed one
    assert ran == "lmpc" and r["status"] == "diverged"


def test_the_controllers_own_full_run_comes_first():
    df = pd.DataFrame([_row("nmpc", 1500, "completed", "casadi/ipopt"), _row("nmpc_rti", 1500, "completed")])
    assert table_run(df, "t5.2-spiral", "nmpc")[1] == "nmpc"
    assert table_run(pd.DataFrame([_row("nmpc_rti", 1500, "completed")]), "t5.2-spiral", "nmpc")[1] == "nmpc_rti"
    assert table_run(pd.DataFrame([_row("lmpc", 1, "error")]), "t5.2-spiral", "nmpc") == (None, "nmpc")


def test_a_window_ordering_that_does_not_hold_gives_its_measured_reason():
    from bench.report.thesis import _window_ordering
    from problems.scenarios import get_scenario

    sc = get_scenario("t5.2-spiral")
    canon = {"nmpc": {"status": "completed", "n_steps": 1500, **{f"rmse_{a}_disturbed": v for a, v in
                                                                 zip("xyz", (0.0008, 0.0050, 0.0209))}},
             "lmpc": {"status": "completed", "n_steps": 1500, **{f"rmse_{a}_disturbed": v for a, v in
                                                                 zip("xyz", (0.0006, 0.0049, 0.0187))}}}
    orderings = []
    text = _window_ordering(sc, canon, "disturbed", 20.0, 30.0, "5.2", orderings)
    assert "**does not hold**" in text and not orderings[0]["holds"]
    assert "Measured: lmpc beats nmpc in x (0.0006 vs 0.0008 m)" in text and "z (0.0187 vs 0.0209 m)" in text


def test_a_thesis_row_names_a_run_that_is_not_of_the_default_profile_seed_or_repeat():
    """A store that holds only "low"-profile runs of seed 1 for a row: the row's run is one of
    them, and the table's backend cell says so; a default run's cell is its backend alone."""
    from bench.report.thesis import run_label, thesis_tables

    low = {**_row("lmpc", 1500, "completed", "riccati+piqp"), "settings": "low", "seed": 1, "repeat": 2}
    assert run_label(low) == "riccati+piqp, profile low, seed 1, repeat 2"
    assert run_label(_row("lmpc", 1500, "completed", "riccati+piqp")) == "riccati+piqp"
    md, _ = thesis_tables(pd.DataFrame([{**low, "rmse_x": 0.3, "rmse_y": 0.3, "rmse_z": 0.1}]))
    assert "| riccati+piqp, profile low, seed 1, repeat 2 |" in md


def test_failures_name_the_seed_and_repeat_where_they_vary_and_mark_cut_messages(tmp_path):
    from bench.report.cells import excerpt
    from bench.report.drawing import _Context
    from bench.report.failures import section_failures

    assert excerpt("abc", 3) == "abc" and excerpt("abcd", 3) == "ab…"
    long = "left the model's domain at step 2: " + "cable 1 slack " * 20
    runs = [{**_row("lmpc", 2, "diverged", "piqp"), "seed": s, "repeat": k, "message": long, "run_id": f"r{s}{k}"}
            for s in (0, 1) for k in (0, 1)]
    md = section_failures(_Context(None, pd.DataFrame(runs), [], tmp_path, 0, "", []))
    assert "| profile | seed | repeat | status |" in md
    assert md.count(long[:159] + "…") == 4 and long not in md
    md = section_failures(_Context(None, pd.DataFrame(runs[:1]), [], tmp_path, 0, "", []))
    assert "| seed |" not in md  # nothing varies: no column
