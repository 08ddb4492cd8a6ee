"""Suite-wide pytest options: the regression check's time budget."""
from __future__ import annotations


def pytest_addoption(parser):
    parser.addoption("--regression-budget", type=float, default=10.0,
                     help="seconds of (baseline-recorded) run time the `regression` tests replay; "
                          "0 replays every baseline run (as `cablebench check` does)")
