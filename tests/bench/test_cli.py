"""CLI smoke tests: `cablebench run` (issue 4's single run), resume, list, report."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd

from bench.cli import main

REPO = Path(__file__).resolve().parents[2]


def _cablebench():
    exe = shutil.which("cablebench")
    return [exe] if exe else [sys.executable, "-m", "bench.cli"]


def test_a_closed_stdout_ends_quietly(tmp_path):
    """`cablebench list | head`: the reader closes the pipe before the listing is written;
    the command ends with 128 + SIGPIPE and nothing on stderr (no BrokenPipeError traceback)."""
    import signal

    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(_cablebench() + ["list"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before the child has written anything (its imports take longer)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 128 + signal.SIGPIPE, err
    assert "Traceback" not in err and "BrokenPipeError" not in err and not err.strip()


def test_single_run_prints_metrics_and_thesis_values(tmp_path):
    out = tmp_path / "tmp"
    cmd = _cablebench() + ["run", "--scenario", "t4.2-three-doors", "--controller", "lqr", "--steps", "50",
                           "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert "rmse_x" in r.stdout and "thesis" in r.stdout and "0.0260" in r.stdout
    thesis_line = next(line for line in r.stdout.splitlines() if line.startswith("  thesis"))
    assert thesis_line.split() == ["thesis", "0.0260", "0.0238", "0.0123"]  # its own row: no "(controller)"
    # only meaningful fields, in human units: no nan rows, no raw timestamps
    assert "nan" not in r.stdout.lower() and "e+09" not in r.stdout and " ms" in r.stdout
    assert "quad 1 angles" in r.stdout and "alpha1_min_deg" not in r.stdout
    df = pd.read_csv(out / "runs.csv")
    assert len(df) == 1 and df.loc[0, "status"] == "completed" and df.loc[0, "n_steps"] == 50
    assert (out / "environment.json").is_file() and len(list((out / "traces").glob("*.npz"))) == 1
    r2 = subprocess.run(cmd + ["--quiet"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert r2.stdout.strip().splitlines() == [r2.stdout.strip()]  # --quiet: the final line only
    assert "0 runs made, 1 already in the store" in r2.stdout and not r2.stderr.strip()


def test_list_report_and_errors(tmp_path, capsys):
    assert main(["list", "suites"]) == 0
    assert "default" in capsys.readouterr().out
    assert main(["run", "--scenario", "nope", "--controller", "lqr", "--out", str(tmp_path)]) == 2
    assert main(["run", "--scenario", "t4.4-spiral-two", "--controller", "pd", "--steps", "30", "--out",
                 str(tmp_path / "r"), "--quiet", "--report"]) == 0
    assert (tmp_path / "r" / "report" / "report.md").is_file()
    assert main(["report", str(tmp_path / "r")]) == 0


def test_list_controllers_shows_each_declared_option(capsys):
    from problems.controllers import CONTROLLERS
    from problems.controllers.options import describe_options

    assert main(["list", "controllers"]) == 0
    out = capsys.readouterr().out
    for name, cls in CONTROLLERS.items():
        assert f"  {name} " in out
        for key, text in describe_options(cls.options_schema or {}):
            assert f"{key}=" in out and text in out, (name, key)
    assert "a number > 0; default 1.0" in out  # pd's wn, as its schema states it


def test_sweep_prints_a_compact_summary_and_the_table_with_verbose(tmp_path, capsys):
    args = ["run", "--scenario", "t4.2-three-doors", "--controller", "lqr,pd", "--steps", "5",
            "--out", str(tmp_path / "r")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "statuses: completed 2" in out and "slowest runs:" in out and "full table: --verbose" in out
    assert "rmse_x m" not in out  # the per-run table only with --verbose
    assert main(args + ["--verbose"]) == 0
    out = capsys.readouterr().out
    assert "rmse_x m" in out and "t4.2-three-doors  lqr" in out
    assert main(args + ["--quiet"]) == 0
    assert capsys.readouterr().out.strip().startswith("0 runs made, 2 already in the store")


def test_sweep_summary_lists_failing_runs_with_their_message():
    from bench.cli import sweep_summary

    df = pd.DataFrame([{"scenario": "s", "controller": "lmpc", "backend": "osqp", "status": "completed",
                        "n_failures": 4, "failure_statuses": "optimal_unverified:4", "wall_time": 2.5},
                       {"scenario": "s", "controller": "nmpc", "backend": "casadi/ipopt", "status": "timeout",
                        "n_failures": 0, "message": "time limit of 10 s (CPU) reached", "wall_time": 12.0},
                       {"scenario": "s", "controller": "lmpc", "backend": "piqp", "status": "completed",
                        "n_failures": 0, "wall_time": 0.4}])
    text = sweep_summary(df, Path("/x/store"))
    lines = text.splitlines()
    assert lines[0] == "statuses: completed 2 (1 with failed solves), timeout 1"
    assert lines[2].split() == ["12.0", "s", "s", "nmpc", "casadi/ipopt", "(timeout)"]  # slowest first
    assert "400 ms" in text
    assert "timeout   s nmpc casadi/ipopt: time limit of 10 s (CPU) reached" in text
    assert "4 failed solves (optimal_unverified:4)" in text and "cablebench report /x/store" in text
    failing = lines[lines.index("failing runs (2):") + 1:-1]
    assert failing[0].startswith("  timeout") and failing[1].startswith("  completed")  # unfinished first


def test_sweep_summary_tells_runs_apart_by_the_axes_that_vary_and_marks_cut_messages():
    from bench.cli import sweep_summary

    row = {"scenario": "s", "controller": "lmpc", "backend": "piqp", "horizon": 50, "seed": 0,
           "n_failures": 1, "failure_statuses": "optimal_unverified:1", "wall_time": 1.0}
    long = "left the model's domain at step 2: " + "cable 1 slack " * 10
    df = pd.DataFrame([{**row, "status": "completed", "settings": s, "repeat": k} for s in ("low", "high")
                       for k in (0, 1)] + [{**row, "status": "diverged", "settings": "low", "repeat": 2,
                                            "n_failures": 0, "message": long}])
    lines = sweep_summary(df, Path("/x/store")).splitlines()
    failing = lines[lines.index("failing runs (5):") + 1:-1]
    assert failing[0] == "  diverged  s lmpc piqp settings=low repeat=2: " + long[:99] + "…"
    assert len(set(failing)) == 5  # no two lines alike
    assert "seed=" not in "".join(failing) and "horizon=" not in "".join(failing)  # (they do not vary)


def test_a_single_stand_in_run_prints_the_thesis_row_it_fills(capsys):
    """nmpc_rti stands in for Table 5.2's nmpc row (Controller.table_stand_in): a single run
    of it prints that row's thesis RMSE, named; a controller with no row prints none."""
    from bench.cli.run import _print_single

    row = {"scenario": "t5.2-spiral", "controller": "nmpc_rti", "backend": "acados/sqp_rti",
           "status": "completed", "rmse_x": 0.1, "rmse_y": 0.2, "rmse_z": 0.3, "n_steps": 20, "n_steps_planned": 1500}
    _print_single(row)
    thesis_line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("  thesis"))
    assert thesis_line.split() == ["thesis", "(nmpc)", "0.0052", "0.0032", "0.0015"]
    _print_single({**row, "controller": "lqr"})
    assert "thesis" not in capsys.readouterr().out
