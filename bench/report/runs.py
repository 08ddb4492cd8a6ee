"""The suite's verdict on one run (succeeded, fraction of failed solves, ranking key,
accuracy, wall time), and the registry look-ups the sections make about a run."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from bench.report.cells import _is_nan, _num0

if TYPE_CHECKING:
    import pandas as pd

ACCURACY_FLOOR = 1e-10  # residuals below this count as this: a tenth of the tightest profile's
#   tolerance (high, 1e-9); ratios to exact zeros would make every other residual infinitely worse


def succeeded(row: "pd.Series | dict") -> bool:
    """The suite's verdict on a run: completed, and no failed solve (``n_failures``, counted
    from the per-step verification, never from the solver's status)."""
    nf = row.get("n_failures")
    return row.get("status") == "completed" and (_is_nan(nf) or int(float(nf)) == 0)


def failure_fraction(row: "pd.Series | dict") -> float:
    """Fraction of the run's solving steps whose solve failed (the suite's verdict); 1 for a
    run that did not complete, 0 for a completed run that solved nothing. Stores written
    before ``n_solve_steps`` existed divide by the steps run."""
    if row.get("status") != "completed":
        return 1.0
    nf = _num0(row.get("n_failures"))
    solved = row.get("n_solve_steps")
    solved = _num0(row.get("n_steps")) if _is_nan(solved) else float(solved)
    return nf / solved if solved > 0 else 0.0


def rank_key(row: "pd.Series | dict", t: float) -> tuple[float, float]:
    """How every ranking orders runs: fewer failed solves first, then less time ``t``."""
    return failure_fraction(row), (t if np.isfinite(t) else math.inf)


def accuracy(row: "pd.Series | dict") -> float:
    """The run's worst KKT residual: max(primal, dual, gap) over its steps, at least ``ACCURACY_FLOOR``."""
    vals = [float(row.get(k)) for k in ("primal_residual_max", "dual_residual_max", "duality_gap_max")
            if not _is_nan(row.get(k))]
    return max(max(vals), ACCURACY_FLOOR) if vals else float("nan")


def _wall(row, stat: str) -> float:
    """Per-step wall time of the solve call (stored, or solver time + median overhead)."""
    v = row.get(f"solve_wall_{stat}")
    if not _is_nan(v):
        return float(v)
    t = row.get("solve_time_median" if stat == "median" else "solve_time_max")
    return float(t) + _num0(row.get("overhead_median")) if not _is_nan(t) else float("nan")


def _uses_backend(controller: str) -> bool:
    try:
        from bench.suites import controllers

        cls = controllers().get(controller)
        return bool(cls and cls.uses_backend)
    except Exception:
        return False


def _default_backend(controller: str) -> str | None:
    try:
        from bench.suites import controllers

        return getattr(controllers().get(controller), "default_backend", None)
    except Exception:
        return None


def _stand_in(controller: str) -> str | None:
    try:
        from bench.suites import controllers

        return getattr(controllers().get(controller), "table_stand_in", None)
    except Exception:
        return None


def _scenario(name: str):
    try:
        from bench.suites import scenarios

        return scenarios().get(name)
    except Exception:
        return None
