"""Regression checks: compare a run's controller metrics with a stored baseline.

The baseline (``results/baselines/baseline.csv``) holds, per run of the ``baseline`` suite,
the run's identity and its plant-level outcomes; regenerate it with one command::

    cablebench run --suite baseline --out results/runs/baseline && cablebench check --update

Tolerances (``TOLERANCES``), per metric: a change is a regression when
|new - old| > max(floor, rtol |old|). The relative part (1 %) is well inside the 5 % change
the check must see; the floor is what the metric can resolve, so that a change of a small or
zero value is seen too:

- ``status`` and ``n_steps`` must be equal: a run that used to complete and now errors,
  diverges or stops early is a regression; one that used to fail and now completes is
  reported as an improvement, not a failure (update the baseline); a run that hit its
  per-run time limit on either side is listed as not comparable (the limit is the
  machine's verdict, not the code's);
- payload RMSE per axis and the maximum tracking error: floor 1e-7 m, rtol 1 %;
- state-bound violation: floor 1e-7 (SI: m, rad, m/s), rtol 1 %; rotor-limit violation of
  the applied inputs: floor 1e-9 N (the plant clips them: rounding, 1e-15 N, is all there
  is), rtol 1 %;
- failed solves and steps whose command was clipped at a rotor limit: exact (the runs are
  deterministic: the same code on the same inputs fails and saturates the same steps).

Measured (``tests/bench/test_check_tolerances.py``): the runs are bit-identical run to run;
the stored baseline's 9 significant digits round the values by at most 5e-9 of each; moving
the start state by 1e-12 (rounding-level noise) moves no RMSE by more than 2e-11 m. So the
floors sit four orders of magnitude above the noise and below the smallest 5 % change in the
baseline (3.5e-7 m: rmse_z of 6.9e-6 m).

Timing columns are never compared: timings belong to the machine, not to the code (the
baseline keeps each run's wall time only so that a test can pick the runs that fit a budget).
Both NaN counts as equal; NaN on one side only is a change.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_BASELINE = "baseline.csv"
ID_COLUMNS = ("run_id", "scenario", "controller", "backend", "settings", "horizon", "seed", "duration",
              "n_steps_requested")
EXACT = ("status", "n_steps")
TOLERANCES: dict[str, tuple[float, float]] = {  # metric -> (floor, rtol): |new - old| <= max(floor, rtol |old|)
    "rmse_x": (1e-7, 0.01), "rmse_y": (1e-7, 0.01), "rmse_z": (1e-7, 0.01),
    "max_tracking_error": (1e-7, 0.01),
    "max_state_violation": (1e-7, 0.01), "max_input_violation": (1e-9, 0.01),
    "n_failures": (0.0, 0.0), "n_saturated_steps": (0.0, 0.0),
}
INFO = ("wall_time", "spec")  # never compared: the run's wall time (for test budgets) and its spec
BASELINE_COLUMNS = ID_COLUMNS + EXACT + tuple(TOLERANCES) + INFO


@dataclass
class Change:
    """One metric of one run that differs from its baseline (``allowed``: its tolerance)."""

    label: str
    metric: str
    old: object
    new: object
    allowed: str = ""

    def line(self) -> str:
        """The change as one indented report line, with the delta and its tolerance."""

        def fmt(v):
            return f"{v:.6g}" if isinstance(v, float) else str(v)

        delta = ""
        if isinstance(self.old, (int, float)) and isinstance(self.new, (int, float)) and not isinstance(self.old, bool):
            try:
                delta = f"  (delta {float(self.new) - float(self.old):+.3g}"
                delta += f", allowed {self.allowed})" if self.allowed else ")"
            except (TypeError, ValueError):
                pass
        return f"  {self.label}: {self.metric} {fmt(self.old)} -> {fmt(self.new)}{delta}"


@dataclass
class CheckReport:
    """The outcome of comparing a run with a baseline: regressions, improvements, the runs
    missing on either side and those not comparable (a time limit hit)."""

    baseline: Path
    run_dir: Path
    n_compared: int = 0
    regressions: list[Change] = field(default_factory=list)
    improvements: list[Change] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)  # in the baseline, not in the run
    new: list[str] = field(default_factory=list)  # in the run, not in the baseline
    not_comparable: list[str] = field(default_factory=list)  # a time limit hit on either side

    @property
    def ok(self) -> bool:
        """Whether nothing regressed and no baseline run is missing."""
        return not self.regressions and not self.missing

    @property
    def exit_code(self) -> int:
        """0 when every compared metric is within tolerance, 1 on a regression or a missing run."""
        return 0 if self.ok else 1

    def text(self) -> str:
        """The report as `cablebench check` prints it, with the fix when it failed."""
        out = [f"cablebench check: {self.run_dir} against {self.baseline}: "
               f"{self.n_compared} runs compared, {len(self.regressions)} regressions, "
               f"{len(self.missing)} missing, {len(self.new)} without baseline"]
        if self.regressions:
            out.append("\nWhat moved beyond its tolerance:")
            out += [c.line() for c in self.regressions]
        if self.missing:
            out.append("\nIn the baseline but not in this run (spec changed or run missing):")
            out += [f"  {m}" for m in self.missing]
        if self.improvements:
            out.append("\nImproved (failed in the baseline, completes now; update the baseline):")
            out += [c.line() for c in self.improvements]
        if self.not_comparable:
            out.append("\nNot compared (a per-run time limit was hit; timings depend on the machine):")
            out += [f"  {m}" for m in self.not_comparable]
        if self.new:
            out.append("\nNo baseline yet (new controllers or scenarios; `cablebench check --update` adds them):")
            out += [f"  {m}" for m in self.new]
        if self.ok:
            out.append("\nOK: every compared metric is within tolerance.")
        else:
            out.append("\nFAILED. If the change is intended, regenerate the baseline:\n"
                       "  cablebench run --suite baseline --out results/runs/baseline && cablebench check --update")
        return "\n".join(out)


def tolerance(metric: str, old: float) -> float:
    """The largest change of ``metric`` from baseline value ``old`` that is not a regression."""
    floor, rtol = TOLERANCES[metric]
    return max(floor, rtol * abs(old)) if math.isfinite(old) else 0.0


class CheckUsageError(ValueError):
    """A check that cannot be made (no baseline file, an unreadable or empty baseline, no
    run directory): a usage error, exit code 2, never mistaken for a regression (exit 1)."""


def _label(r: dict) -> str:
    parts = [str(r.get("scenario")), str(r.get("controller"))]
    if _present(r.get("backend")):
        parts.append(str(r.get("backend")))
    if _present(r.get("horizon")):
        parts.append(f"N={int(float(r['horizon']))}")
    if _present(r.get("duration")):
        parts.append(f"T={float(r['duration']):g}s")
    if _present(r.get("seed")) and float(r["seed"]):
        parts.append(f"seed={int(float(r['seed']))}")
    return " ".join(parts) + f" [{r.get('run_id')}]"


def _present(v) -> bool:
    if v is None or v == "":
        return False
    try:
        return not math.isnan(float(v))
    except (TypeError, ValueError):
        return True


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _load_baseline(path: Path) -> dict[str, dict]:
    import pandas as pd

    df = pd.read_csv(path, keep_default_na=True)
    lacking = [c for c in ("run_id", "status") if c not in df.columns]
    if lacking:
        raise ValueError(f"no column {', '.join(lacking)}")
    return {str(r["run_id"]): r for r in df.to_dict("records")}


def _run_rows(run_dir: Path) -> dict[str, dict]:
    from bench.store import Store

    return {rid: r for rid, r in Store(run_dir).rows(reload=True).items() if int(_num(r.get("repeat", 0)) or 0) == 0}


def compare_rows(baseline: dict[str, dict], rows: dict[str, dict], report: CheckReport) -> CheckReport:
    """Compare run rows with baseline rows (both by run_id) into ``report``: status, step count
    and every metric of ``TOLERANCES``; returns the report."""
    for rid, old in baseline.items():
        new = rows.get(rid)
        label = _label(old)
        if new is None:
            report.missing.append(label)
            continue
        report.n_compared += 1
        old_status, new_status = str(old.get("status")), str(new.get("status"))
        if "timeout" in (old_status, new_status):  # a time limit is the machine's verdict, not the code's
            report.not_comparable.append(f"{label}: status {old_status} -> {new_status} (time limit)")
            continue
        if old_status != new_status:
            c = Change(label, "status", old_status, new_status)
            (report.improvements if new_status == "completed" else report.regressions).append(c)
            continue
        n_old, n_new = _num(old.get("n_steps")), _num(new.get("n_steps"))
        if not (n_old == n_new or (math.isnan(n_old) and math.isnan(n_new))):
            report.regressions.append(Change(label, "n_steps", n_old, n_new))
        for metric in TOLERANCES:
            a, b = _num(old.get(metric)), _num(new.get(metric))
            if math.isnan(a) and math.isnan(b):
                continue
            if math.isnan(a) or math.isnan(b) or abs(b - a) > tolerance(metric, a):
                report.regressions.append(Change(label, metric, a, b, f"{tolerance(metric, a):.3g}"))
    report.new = [_label(r) for rid, r in rows.items() if rid not in baseline]
    return report


def check_run(run_dir: str | Path, baseline: str | Path, *, only: set[str] | None = None) -> CheckReport:
    """Compare the run in ``run_dir`` with ``baseline`` (``only``: these run_ids only).
    Raises :class:`CheckUsageError` when there is nothing to compare against."""
    run_dir, baseline = Path(run_dir), Path(baseline)
    base = load_baseline(baseline, run_dir)
    if not run_dir.is_dir():
        raise CheckUsageError(f"no run directory {run_dir}; make one with "
                              f"`cablebench run --suite baseline --out {run_dir}`")
    if only is not None:
        base = {k: v for k, v in base.items() if k in only}
    return compare_rows(base, _run_rows(run_dir), CheckReport(baseline, run_dir))


def load_baseline(baseline: str | Path, run_dir: str | Path | None = None) -> dict[str, dict]:
    """run_id -> baseline row; :class:`CheckUsageError` naming the file and the fix when it
    is missing, unreadable or names no runs."""
    baseline = Path(baseline)
    fix = f"create it with `cablebench check {run_dir or 'RUN_DIR'} --update`"
    if not baseline.is_file():
        raise CheckUsageError(f"no baseline file {baseline}; {fix}, or pass --baseline FILE")
    try:
        base = _load_baseline(baseline)
    except Exception as exc:  # not a CSV, or no run_id column
        raise CheckUsageError(f"baseline file {baseline} is unreadable ({type(exc).__name__}: {exc}); {fix}") from None
    if not base:
        raise CheckUsageError(f"baseline file {baseline} names no runs; {fix}")
    return base


def baseline_specs(baseline: str | Path, *, budget: float | None = None) -> list:
    """The run specs behind a baseline file; with ``budget`` (s), the fastest runs whose
    recorded wall times add up to at most the budget (at least one)."""
    import pandas as pd

    from bench.suites import RunSpec

    df = pd.read_csv(baseline)
    if budget:
        df = df.assign(_t=df["wall_time"].fillna(0.0)).sort_values("_t", kind="stable")
        df = df[df["_t"].cumsum() <= budget] if (df["_t"].cumsum() <= budget).any() else df.head(1)
    return [RunSpec.from_dict(json.loads(r)) for r in df["spec"] if isinstance(r, str) and r]


def update_baseline(run_dir: str | Path, baseline: str | Path) -> int:
    """Write the baseline from a run (first repeat of each spec; identity and checked metrics only)."""
    import pandas as pd

    from bench.store import atomic_write

    rows = list(_run_rows(Path(run_dir)).values())
    if not rows:
        raise CheckUsageError(f"no finished runs in {run_dir} to make a baseline from; "
                              f"run `cablebench run --suite baseline --out {run_dir}` first")
    df = pd.DataFrame(rows)
    for c in BASELINE_COLUMNS:
        if c not in df:
            df[c] = float("nan")
    df = df[list(BASELINE_COLUMNS)].sort_values(["scenario", "controller", "backend", "run_id"], kind="stable")
    atomic_write(baseline, lambda f: f.write(df.to_csv(index=False, float_format="%.9g").encode()))
    return len(df)
