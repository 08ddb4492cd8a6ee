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


def test_single_run_prints_metrics_and_thesis_values(tmp_path):
    out = tmp_path / "tmp"
    cmd = _cablebench() + ["run", "--scenario", "t4.2-three-doors", "--controller", "lqr", "--steps", "50",
                           "--out", str(out), "--quiet"]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    assert "rmse_x" in r.stdout and "thesis" in r.stdout and "0.0260" in r.stdout
    df = pd.read_csv(out / "runs.csv")
    assert len(df) == 1 and df.loc[0, "status"] == "completed" and df.loc[0, "n_steps"] == 50
    assert (out / "environment.json").is_file() and len(list((out / "traces").glob("*.npz"))) == 1
    r2 = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert "0 runs made, 1 already in the store" in r2.stdout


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
