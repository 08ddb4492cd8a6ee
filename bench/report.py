"""`cablebench report`: a Markdown report with PNG figures from a results store.

Contents, in order: the sweep and its statuses; the environment; for each thesis table the
thesis' RMSE beside the suite's; per-scenario solver comparison tables; Dolan-More
performance profiles of time and of accuracy with shifted geometric means; per-step
solve-time distributions; 3-D and top-view payload trajectories; every failure with its
status.

Definitions used below (also printed in the report):

- a *problem* is one closed-loop task: (scenario, controller, profile, horizon, duration,
  steps, seed, repeat); the *solvers* compared on it are the backends that ran it;
- a run *succeeds* when it completed (no error, divergence, timeout or crash) and none of
  its solves failed, by the suite's verdict (``n_failures``, ``bench.metrics``): a step's
  solve fails unless the suite's verification accepted it and no fallback was applied,
  whatever status the solver claimed. The solver's statuses are shown as its claim;
- every ranking sorts by the fraction of failed solves (``failure_fraction``: a run that did
  not complete counts as 100 %), then by time;
- *time* is the median per-step solve time the solver reports (and, for the worst-case
  profile, the slowest step); *accuracy* is the run's worst KKT residual,
  max(primal residual, dual residual, duality gap) over its steps;
- shifted geometric mean: sgm = exp(mean(log(t + s))) - s with s = ``SHIFT`` = 1 ms, failures
  counted at ``FAIL_FACTOR`` x the slowest success on the same problem (at least one control
  period). qpbenchmark shifts by 10 s, which suits cold solves of seconds; for solves of
  0.01-10 ms it turns the mean arithmetic (log(t + s) ~ log s + t / s), dominated by the
  slowest problems. 1 ms is 5 % of the 20 ms control period: ratios between fast solvers
  survive, differences far below what matters for real-time control are damped.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from bench.store import Store, atomic_write

SHIFT = 1e-3  # s, shift of the shifted geometric means of times (see the module docstring)
FAIL_FACTOR = 10.0
ACCURACY_FLOOR = 1e-14  # residuals below this are treated as this (ratios of exact zeros)
MIN_COMMON = 2.0  # s: the shortest common stretch on which thesis orderings are compared
PROBLEM_KEYS = ("scenario", "controller", "settings", "horizon", "duration", "n_steps_requested", "seed", "repeat")


# ---- small helpers --------------------------------------------------------------------------
def md_table(headers: list[str], rows: list[list]) -> str:
    def cell(v) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _f(v, fmt: str = ".4f", empty: str = "") -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return empty if v in (None, "") else str(v)
    return empty if math.isnan(x) else format(x, fmt)


def _ms(v) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return ""
    if math.isnan(x):
        return ""
    x *= 1e3
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def _e(v) -> str:
    return _f(v, ".1e")


def _is_nan(v) -> bool:
    try:
        return math.isnan(float(v))
    except (TypeError, ValueError):
        return v is None or v == ""


def _slug(*parts) -> str:
    s = "-".join(str(p) for p in parts if not _is_nan(p))
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s)[:120]


def succeeded(row) -> bool:
    """The suite's verdict on a run: completed, and no failed solve (``n_failures``, counted
    from the per-step verification, never from the solver's status)."""
    nf = row.get("n_failures")
    return row.get("status") == "completed" and (_is_nan(nf) or int(float(nf)) == 0)


def failure_fraction(row) -> float:
    """Fraction of the run's solving steps whose solve failed (the suite's verdict); 1 for a
    run that did not complete, 0 for a completed run that solved nothing. Stores written
    before ``n_solve_steps`` existed divide by the steps run."""
    if row.get("status") != "completed":
        return 1.0
    nf = _num0(row.get("n_failures"))
    solved = row.get("n_solve_steps")
    solved = _num0(row.get("n_steps")) if _is_nan(solved) else float(solved)
    return nf / solved if solved > 0 else 0.0


def rank_key(row, t: float) -> tuple[float, float]:
    """How every ranking orders runs: fewer failed solves first, then less time ``t``."""
    return failure_fraction(row), (t if np.isfinite(t) else math.inf)


def accuracy(row) -> float:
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


def shifted_geomean(values, shift: float = SHIFT) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return float("nan")
    return float(np.exp(np.mean(np.log(np.maximum(v, 0.0) + shift))) - shift)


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


def _scenario(name: str):
    try:
        from bench.suites import scenarios

        return scenarios().get(name)
    except Exception:
        return None


# ---- the pieces -----------------------------------------------------------------------------
def problems(df):
    """Groups of runs of optimisation-based controllers comparable across backends."""
    import pandas as pd

    if not len(df):
        return []
    d = df[[_uses_backend(c) for c in df["controller"]]].copy()
    if not len(d):
        return []
    for k in PROBLEM_KEYS:
        if k not in d:
            d[k] = np.nan
    keyed = d.assign(_key=["|".join("" if _is_nan(r.get(k)) else str(r.get(k)) for k in PROBLEM_KEYS)
                           for _, r in d.iterrows()])
    groups = []
    for _, g in keyed.groupby("_key", sort=False):
        groups.append(g.drop(columns="_key").reset_index(drop=True))
    return [g for g in groups if len(g) and isinstance(g, pd.DataFrame)]


def canonical(df, scenario: str, controller: str):
    """The run standing for (scenario, controller) in thesis tables and trajectory plots:
    the longest run, preferring seed 0, the first repeat, the default profile and the
    controller's default backend."""
    d = df[(df["scenario"] == scenario) & (df["controller"] == controller)]
    if not len(d):
        return None
    default_b = _default_backend(controller) or ""

    def key(r):
        return (_num0(r.get("seed")) == 0, _num0(r.get("repeat")) == 0,
                _is_nan(r.get("n_steps_requested")) and _is_nan(r.get("duration")), _num0(r.get("n_steps")),
                r.get("settings") == "default", (r.get("backend") or "") in ("", default_b),
                r.get("status") == "completed")

    return max((r for _, r in d.iterrows()), key=key)


def _int(v) -> str:
    return "" if _is_nan(v) else str(int(float(v)))


def _num0(v) -> float:
    return 0.0 if _is_nan(v) else float(v)


def _window_rmse(trace, n: int) -> float:
    """Mean over the axes of the payload RMSE over the first n samples of a trace."""
    err = trace["x"][:n, 0:6:2] - trace["x_ref"][:n, 0:6:2]
    return float(np.mean(np.sqrt(np.mean(err**2, axis=0))))


def thesis_tables(df, store: Store | None = None) -> tuple[str, list[dict]]:
    """Markdown of every thesis table present in the store, and the per-table orderings.

    The ordering check compares mean RMSE over the axes. When every run is full length and
    completed it uses the stored metrics; otherwise (shortened or failed runs) it recomputes
    each run's RMSE from its trace over the first seconds they all have in common."""
    from collections import defaultdict

    by_table: dict[str, list] = defaultdict(list)
    for name in dict.fromkeys(df["scenario"]):
        sc = _scenario(name)
        if sc is not None and sc.table:
            by_table[sc.table].append(sc)
    if not by_table:
        return "No thesis-table scenario in this store.\n", []
    parts, orderings = [], []
    for table in sorted(by_table, key=lambda t: [int(x) if x.isdigit() else x for x in t.split(".")]):
        parts.append(f"### Table {table}\n")
        for sc in by_table[table]:
            ctrls = list(dict.fromkeys(list(sc.thesis) + list(sc.controllers)))
            rows, canon = [], {}
            for c in ctrls:
                r = canonical(df, sc.name, c)
                th = sc.thesis.get(c)
                if r is None and th is None:
                    continue
                cells = [c]
                cells += [_f(v, ".4f" if abs(v - round(v, 4)) < 1e-12 else ".5f") for v in th] if th else ["(not printed)", "", ""]
                if r is not None:
                    canon[c] = r
                    cells += [_f(r.get(f"rmse_{a}")) for a in "xyz"]
                    n = int(_num0(r.get("n_steps")))
                    full = n >= int(round(sc.duration / sc.dt))
                    length = f"{n} ({n * sc.dt:g} of {sc.duration:g} s)"
                    cells += [r.get("backend") or "", length + ("" if full else ", shortened"), r.get("status")]
                else:
                    cells += ["not run", "", "", "", "", ""]
                rows.append(cells)
                for name, t0, t1 in sc.rmse_windows if r is not None else ():
                    if _is_nan(r.get(f"rmse_x_{name}")):
                        continue  # the run did not reach the window's end
                    rows.append([f"{c}, {name} {t0:g}-{t1:g} s", *cells[1:4],
                                 *[_f(r.get(f"rmse_{a}_{name}")) for a in "xyz"], *cells[7:]])
            if not rows:
                continue
            parts.append(f"**{sc.name}** — {sc.description}\n")
            parts.append(md_table(["controller", "thesis x", "thesis y", "thesis z", "suite x", "suite y",
                                   "suite z", "backend", "steps", "status"], rows))
            parts.append("\n" + _ordering(sc, canon, store, table, orderings) + "\n")
            for name, t0, t1 in sc.rmse_windows:
                parts.append(_window_ordering(sc, canon, name, t0, t1, table, orderings) + "\n")
    return "\n".join(parts) + "\n", orderings


#: plant-level state-bound excursion (m or rad, ``max_state_violation``) within which a run
#: counts as keeping the constraints: the soft-constrained LMPC's measured excursions are
#: 2e-4 to 2e-3; 1e-2 is 1 cm or 0.57 deg
CONSTRAINT_TOL = 1e-2


def _constraint_verdict(sc, canon: dict, table: str, orderings: list) -> str:
    """Table 5.1's claim: the ``keeps_constraints`` controllers complete the whole run within
    the state bounds on the plant, the table's other controllers leave them or diverge."""
    ctrls = [c for c in sc.controllers if c in canon]
    if len(ctrls) < len(sc.controllers):
        missing = [c for c in sc.controllers if c not in canon]
        return f"(constraint claim not comparable: {', '.join(missing)} not run)"
    n_full = int(round(sc.duration / sc.dt))
    facts, holds = [], True
    for c in ctrls:
        r = canon[c]
        viol = float(_num0(r.get("max_state_violation")))
        n = int(_num0(r.get("n_steps")))
        kept = r.get("status") == "completed" and n >= n_full and viol <= CONSTRAINT_TOL
        expected = c in sc.keeps_constraints
        holds &= kept == expected
        what = ("kept the bounds" if kept else
                f"{r.get('status')} at step {n}" if r.get("status") != "completed" else
                f"ran {n} of {n_full} steps" if n < n_full else "left the bounds")
        facts.append(f"{c} {what} (largest excursion {viol:.3g})")
    short = [c for c in ctrls if canon[c].get("status") == "completed"
             and int(_num0(canon[c].get("n_steps"))) < n_full]
    if short:  # a shortened run that completed shows neither side of the claim
        return (f"(constraint claim not comparable: {', '.join(short)} ran shorter than the "
                f"{sc.duration:g} s the claim covers) Measured: {'; '.join(facts)}.")
    orderings.append({"table": table, "scenario": sc.name, "thesis": list(sc.keeps_constraints),
                      "suite": [c for c in ctrls if c in sc.keeps_constraints], "holds": holds,
                      "basis": f"constraint satisfaction on the plant, full duration, tolerance {CONSTRAINT_TOL:g}"})
    claim = (f"{', '.join(sc.keeps_constraints)} keeps the state bounds on the plant, "
             f"{', '.join(c for c in sc.controllers if c not in sc.keeps_constraints)} does not")
    return (f"Constraint claim (thesis: {claim}; tolerance {CONSTRAINT_TOL:g} m or rad, full duration): "
            f"{'; '.join(facts)} — **{'holds' if holds else 'does not hold'}**.")


def _ordering(sc, canon: dict, store: Store | None, table: str, orderings: list) -> str:
    if sc.keeps_constraints:
        return _constraint_verdict(sc, canon, table, orderings)
    th_mean = {c: float(np.mean(v)) for c, v in sc.thesis.items()}
    cands = {c: r for c, r in canon.items() if c in th_mean}
    if len(cands) < 2:
        return "(ordering not comparable: fewer than two of the thesis' controllers were run)"
    n_full = int(round(sc.duration / sc.dt))
    ours, basis = {}, ""
    if all(r.get("status") == "completed" and int(_num0(r.get("n_steps"))) >= n_full for r in cands.values()):
        ours = {c: float(np.nanmean([float(r.get(f"rmse_{a}")) for a in "xyz"])) for c, r in cands.items()}
        basis = "full duration"
    elif store is not None:
        traces = {c: store.load_trace(r["run_id"]) for c, r in cands.items()}
        traces = {c: t for c, t in traces.items() if t is not None and len(t.get("x", [])) > 1}
        if len(traces) >= 2:
            n = min(len(t["x"]) for t in traces.values())
            if (n - 1) * sc.dt < MIN_COMMON:
                return (f"(ordering not comparable: the runs share only {(n - 1) * sc.dt:g} s; "
                        f"at least {MIN_COMMON:g} s are needed) " + _why_not(sc, canon, list(cands), False))
            ours = {c: _window_rmse(t, n) for c, t in traces.items()}
            basis = f"the first {(n - 1) * sc.dt:g} s, common to these runs (the thesis' values cover {sc.duration:g} s)"
    if len(ours) < 2:
        return "(ordering not comparable: no common stretch of the runs) " + _why_not(sc, canon, list(cands), False)
    return "Ordering by mean RMSE over the axes: " + _verdict(sc, th_mean, ours, basis, table, orderings, canon)


def _verdict(sc, th_mean: dict, ours: dict, basis: str, table: str, orderings: list,
             canon: dict | None = None) -> str:
    """Compare the thesis' ordering of the controllers with the suite's (mean RMSE ``ours``
    over ``basis``), record it in ``orderings`` and say whether it holds."""
    t_order, s_order = sorted(ours, key=th_mean.get), sorted(ours, key=ours.get)
    holds = t_order == s_order
    orderings.append({"table": table, "scenario": sc.name, "thesis": t_order, "suite": s_order,
                      "holds": holds, "basis": basis})
    vals = ", ".join(f"{c} {ours[c]:.4f}" for c in s_order)
    text = (f"thesis {' < '.join(t_order)}; suite {' < '.join(s_order)} ({vals}; over {basis}) — "
            f"**{'holds' if holds else 'does not hold'}**.")
    return text if holds or canon is None else f"{text} {_why_not(sc, canon, t_order, basis == 'full duration')}"


def _why_not(sc, canon: dict, t_order: list, per_axis: bool = True) -> str:
    """What was measured where an ordering does not hold: the runs that did not complete
    (status, step, message), then (full-duration metrics) per axis the pairs the suite
    orders against the thesis."""
    facts = []
    for c in t_order:
        r = canon.get(c)
        if r is not None and r.get("status") != "completed":
            msg = str(r.get("message") or "").strip()
            facts.append(f"{c} {r.get('status')} at step {int(_num0(r.get('n_steps')))}"
                         + (f" ({msg[:160]})" if msg else ""))
    for i, a in enumerate(t_order if per_axis else []):
        for b in t_order[i + 1:]:  # the thesis has a before b
            ra, rb = canon.get(a), canon.get(b)
            if ra is None or rb is None:
                continue
            axes = [ax for ax in "xyz" if float(_num0(ra.get(f"rmse_{ax}"))) > float(_num0(rb.get(f"rmse_{ax}")))]
            if axes:
                facts.append(f"{b} beats {a} in " + ", ".join(
                    f"{ax} ({float(rb.get(f'rmse_{ax}')):.4f} vs {float(ra.get(f'rmse_{ax}')):.4f} m)" for ax in axes))
    return ("Measured: " + "; ".join(facts) + ".") if facts else ""


def _window_ordering(sc, canon: dict, name: str, t0: float, t1: float, table: str, orderings: list) -> str:
    """The thesis' ordering checked on one of the scenario's RMSE windows (stored metrics)."""
    th_mean = {c: float(np.mean(v)) for c, v in sc.thesis.items()}
    ours = {c: float(np.mean([float(r.get(f"rmse_{a}_{name}", np.nan)) for a in "xyz"]))
            for c, r in canon.items() if c in th_mean}
    ours = {c: v for c, v in ours.items() if np.isfinite(v)}
    if len(ours) < 2:
        return (f"(ordering over the {name} window not comparable: fewer than two runs reach {t1:g} s) "
                + _why_not(sc, canon, [c for c in canon if c in th_mean], False))
    return f"Over the {name} window: " + _verdict(sc, th_mean, ours, f"{t0:g}-{t1:g} s", table, orderings)


def _problem_title(g) -> str:
    r = g.iloc[0]
    bits = [f"{r['scenario']} / {r['controller']}", f"profile {r.get('settings')}"]
    if not _is_nan(r.get("horizon")):
        bits.append(f"N = {int(float(r['horizon']))}")
    if not _is_nan(r.get("duration")):
        bits.append(f"T = {float(r['duration']):g} s")
    if not _is_nan(r.get("n_steps_requested")):
        bits.append(f"{int(float(r['n_steps_requested']))} steps")
    if not _is_nan(r.get("seed")) and float(r["seed"]):
        bits.append(f"seed {int(float(r['seed']))}")
    if not _is_nan(r.get("repeat")) and float(r["repeat"]):
        bits.append(f"repeat {int(float(r['repeat']))}")
    return ", ".join(bits)


def comparison_table(g) -> str:
    """One problem's runs, a row per backend: outcome, plant-level constraint satisfaction and
    slack, per-step solve times, setup, overhead, iterations, worst residuals."""
    order = sorted(g.iterrows(), key=lambda ir: rank_key(ir[1], _wall(ir[1], "median")))
    rows = []
    for _, r in order:
        failed = _int(r.get("n_failures"))
        if failed and not _is_nan(r.get("n_solve_steps")):
            failed += f" of {_int(r.get('n_solve_steps'))}"
        if not _is_nan(r.get("failure_statuses")) and r.get("failure_statuses"):
            failed += f" ({r.get('failure_statuses')})"
        claims = "" if _is_nan(r.get("solve_statuses")) else str(r.get("solve_statuses"))
        rows.append([r.get("backend") or "(default)", r.get("status"), _steps(r), failed, claims,
                     _f(r.get("rmse_x")), _f(r.get("rmse_y")), _f(r.get("rmse_z")),
                     _e(r.get("max_state_violation")), _e(r.get("max_input_violation")), _e(r.get("slack_max")),
                     _ms(r.get("solve_time_median")), _ms(r.get("solve_time_p95")), _ms(r.get("solve_time_max")),
                     _ms(_wall(r, "median")), _ms(_wall(r, "max")),
                     _ms(r.get("setup_time")), _ms(r.get("overhead_median")), _f(r.get("iterations_median"), ".0f"),
                     _e(r.get("primal_residual_max")), _e(r.get("dual_residual_max")),
                     _e(r.get("duality_gap_max")), _e(r.get("cost_error_max"))])
    return md_table(["backend", "status", "steps", "failed solves (suite)", "solver statuses", "rmse x",
                     "rmse y", "rmse z",
                     "state viol", "input viol", "slack max", "solve med (ms)", "p95 (ms)", "max (ms)",
                     "wall med (ms)", "wall max (ms)", "setup (ms)", "overhead med (ms)", "iters med",
                     "primal res", "dual res", "gap", "cost err"], rows)


def _steps(r) -> str:
    """Steps run, and of how many planned when the run stopped early."""
    n, planned = _int(r.get("n_steps")), r.get("n_steps_planned")
    req = r.get("n_steps_requested")
    target = req if not _is_nan(req) else planned
    return n if _is_nan(target) or _int(target) == n else f"{n} of {_int(target)}"


def refused(row) -> bool:
    """A run that failed before its first control step: the controller refused the backend
    or could not be set up with it (listed under Failures, left out of the aggregates)."""
    return row.get("status") in ("error", "crashed") and _num0(row.get("n_steps")) == 0


def _comparable(groups):
    """The groups with the refused runs dropped."""
    out = []
    for g in groups:
        keep = [not refused(r) for _, r in g.iterrows()]
        out.append(g[keep].reset_index(drop=True))
    return out


def profile_ratios(groups, metric) -> dict[str, np.ndarray]:
    """Dolan-More ratios per backend over the problems with at least two backends."""
    per: dict[str, list[float]] = {}
    for g in _comparable(groups):
        if g["backend"].nunique() < 2:
            continue
        vals = {}
        for _, r in g.iterrows():
            v = metric(r)
            vals[r.get("backend") or "(default)"] = v if succeeded(r) and np.isfinite(v) and v > 0 else math.inf
        best = min(vals.values())
        for b, v in vals.items():
            per.setdefault(b, []).append(v / best if np.isfinite(best) and np.isfinite(v) else math.inf)
    return {b: np.asarray(v, float) for b, v in per.items()}


SGM_METRICS = (("solver time, median step", lambda r: float(r.get("solve_time_median"))),
               ("wall time, median step", lambda r: _wall(r, "median")),
               ("wall time, worst step", lambda r: _wall(r, "max")))


def sgm_table(groups, dt: float = 0.02) -> tuple[str, dict[str, float]]:
    """Shifted geometric means per backend (see the module docstring) of the per-run
    times in ``SGM_METRICS``, with success rates; returns (Markdown, sgm of the first)."""
    per: list[dict[str, list[float]]] = [{} for _ in SGM_METRICS]
    per_ok: dict[str, list[bool]] = {}
    per_failed: dict[str, list[float]] = {}
    for g in _comparable(groups):
        if g["backend"].nunique() < 2:
            continue
        ok = [succeeded(r) for _, r in g.iterrows()]
        for (_, metric), store in zip(SGM_METRICS, per):
            vals = [metric(r) if o else math.nan for (_, r), o in zip(g.iterrows(), ok)]
            good = [v for v in vals if np.isfinite(v)]
            penalty = FAIL_FACTOR * max(good + [dt])
            for (_, r), v in zip(g.iterrows(), vals):
                store.setdefault(r.get("backend") or "(default)", []).append(v if np.isfinite(v) else penalty)
        for (_, r), o in zip(g.iterrows(), ok):
            per_ok.setdefault(r.get("backend") or "(default)", []).append(o)
            per_failed.setdefault(r.get("backend") or "(default)", []).append(failure_fraction(r))
    if not per_ok:
        return "", {}
    sgms = [{b: shifted_geomean(v) for b, v in d.items()} for d in per]
    bests = [min(d.values()) for d in sgms]
    heads = ["backend", "failed solves", "success rate", "problems"]
    for name, _ in SGM_METRICS:
        heads += [f"sgm {name} (ms)", "relative"]
    rows = []
    ranked = sorted(sgms[1], key=lambda b: (float(np.mean(per_failed[b])), sgms[1][b]))
    for b in ranked:
        cells = [b, f"{100 * np.mean(per_failed[b]):.0f} %", f"{100 * np.mean(per_ok[b]):.0f} %", len(per_ok[b])]
        for d, best in zip(sgms, bests):
            cells += [_ms(d[b]), f"{d[b] / best:.2f}" if best > 0 else ""]
        rows.append(cells)
    return md_table(heads, rows), {b: sgms[1][b] for b in ranked}


SINGLES_PER_FIGURE = 12  # single-backend problems gathered into one per-step figure


def _solve_series(store: Store, row) -> np.ndarray | None:
    tr = store.load_trace(row["run_id"])
    if tr is not None and "solve_solve_time" in tr and np.isfinite(tr["solve_solve_time"]).any():
        return tr["solve_solve_time"]
    return None


def _step_figures(groups, store: Store):
    """(title, {label: per-step solve times}, file slug) of the per-step figures: one per
    problem with two or more backends (backend sweeps first), then the single-backend
    problems in figures of ``SINGLES_PER_FIGURE`` series labelled by problem."""
    multi = sorted((g for g in groups if g["backend"].nunique() >= 2), key=lambda g: -g["backend"].nunique())
    for g in multi:
        series = {}
        for _, r in g.iterrows():
            v = _solve_series(store, r)
            if v is not None:
                series[r.get("backend") or "(default)"] = v
        if series:
            yield (_problem_title(g), series,
                   _slug(*[g.iloc[0].get(k) for k in PROBLEM_KEYS]))
    singles = {}
    for g in groups:
        if g["backend"].nunique() >= 2:
            continue
        for _, r in g.iterrows():
            v = _solve_series(store, r)
            if v is not None:
                singles[f"{_problem_title(g)} [{r.get('backend') or 'default'}]"] = v
    names = list(singles)
    for i in range(0, len(names), SINGLES_PER_FIGURE):
        part = names[i:i + SINGLES_PER_FIGURE]
        n = i // SINGLES_PER_FIGURE + 1
        yield (f"Problems run by one backend ({n} of {math.ceil(len(names) / SINGLES_PER_FIGURE)})",
               {k: singles[k] for k in part}, f"single-backend-{n}")


# ---- the report -----------------------------------------------------------------------------
def write_report(run_dir: str | Path, out: str | Path | None = None, *, max_figures: int = 40) -> Path:
    from bench import plots
    from bench.environment import summary_rows

    store = Store(run_dir)
    df = store.table(reload=True)
    out = Path(out) if out else Path(run_dir) / "report"
    fig_dir = out / "fig"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for old in fig_dir.glob("*.png"):  # figures of an earlier report of this store
        old.unlink()
    env = store.environment()
    md: list[str] = [f"# cablebench report: `{Path(run_dir).name}`\n",
                     f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} from `{run_dir}` "
                     f"({len(df)} runs; table `runs.csv`, per-step traces in `traces/`).\n"]
    if len(df):
        counts = df["status"].value_counts().to_dict()
        md.append("Run statuses: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) +
                  f". Runs with failed solves: {int((df['n_failures'].fillna(0).astype(float) > 0).sum())}.\n")
        if "wall_time" in df:
            cpu = (f" (CPU time of the runs' processes: {df['cpu_time'].astype(float).sum():.1f} s)"
                   if "cpu_time" in df else "")
            md.append(f"Sum of run wall times: {df['wall_time'].astype(float).sum():.1f} s{cpu}.\n")

    # environment
    md.append("## Environment\n")
    client = env.get("client") or {}
    if client:
        md.append(f"Executor: {env.get('executor', '?')}.\n")
        md.append(md_table(["", ""], [list(r) for r in summary_rows(client)]))
        workers = env.get("workers") or {}
        if workers and isinstance(workers, dict):
            wrows = [[addr, w.get("host", ""), w.get("cpu_model", ""), w.get("cpu_count", ""),
                      ", ".join(f"{k}={v}" for k, v in (w.get("thread_env") or {}).items() if v)]
                     for addr, w in workers.items() if isinstance(w, dict)]
            if wrows:
                md.append("\nDask workers:\n\n" + md_table(["worker", "host", "CPU", "cores", "thread variables"], wrows))
    else:
        md.append("No environment.json in this store.")
    md.append("")

    # thesis tables
    md.append("## Thesis tables: the thesis' RMSE (m) beside the suite's\n")
    if len(df):
        text, _ = thesis_tables(df, store)
        md.append(text)

    # solver comparisons
    groups = problems(df)
    md.append("## Solver comparison per scenario\n")
    md.append("Sorted by the fraction of failed solves (a run that did not complete counts as 100 %), then "
              "median per-step wall time. *steps*: control steps run (of those "
              "planned, when the run stopped early); *failed solves (suite)*: steps whose solve failed by the "
              "suite's verdict (the solve was not verified at the run's accuracy profile, or a fallback input "
              "was applied), of the steps that solved, by category: the solver's status, *optimal_unverified* "
              "where the solver claimed optimal and the check refused the answer, *fallback*; *solver "
              "statuses*: what the solver claimed, per step; "
              "*state viol* / *input viol*: the worst excursion of the plant trajectory beyond the scenario's "
              "state bounds (m or rad) and of the applied rotor thrusts beyond their limits (N); *slack max*: "
              "the largest soft-constraint slack any plan used (MPC; empty where the controller has none). "
              "*solve* is the time the solver reports "
              "(as each backend reads it: a modelling layer can misreport it), *wall* the whole solve call the "
              "controller waits for (solver + modelling layer), *setup* the controller's one-off setup, "
              "*overhead* the median of wall minus solver time. Residuals and cost error are the worst over "
              "the run's steps. Times are summed over a step's solves (ILQR iterates several).\n")
    if not groups:
        md.append("No optimisation-based controller in this store.\n")
    for g in groups:
        md.append(f"### {_problem_title(g)}\n")
        md.append(comparison_table(g) + "\n")

    # aggregates
    md.append("## Performance profiles and shifted geometric means\n")
    md.append("A *problem* is one closed-loop task (scenario, controller, profile, horizon, duration, steps, "
              "seed, repeat) run by two or more backends. A run succeeds when it completed and none of its "
              "solves failed by the suite's verdict (a solver's claim of optimal counts only if verified); "
              "the table is sorted by the mean fraction of failed solves per problem (a run that did not "
              "complete counts as 100 %), then by the shifted geometric mean of the median per-step wall "
              "time. Runs that failed before their first step (the controller refused the backend, or its "
              "setup failed) are left out here and listed under Failures. Dolan-Moré profile: for each backend the fraction of problems it solved within a "
              "factor tau of the best backend on that problem (failures never count). "
              f"Shifted geometric mean: exp(mean(log(t + s))) - s with s = {SHIFT * 1e3:g} ms; failures count at "
              f"{FAIL_FACTOR:g}x the slowest success on the problem (at least one 20 ms control period). "
              "Why 1 ms and not qpbenchmark's 10 s: for solves of 0.01 to 10 ms a 10 s shift makes "
              "log(t + s) ≈ log(s) + t/s, i.e. an arithmetic mean dominated by the slowest problems; "
              "1 ms is 5 % of the control period, so ratios between fast solvers survive while differences "
              "far below what matters for real-time control are damped.\n")
    n_multi = sum(1 for g in _comparable(groups) if g["backend"].nunique() >= 2)
    if n_multi:
        figs = []
        for name, metric, label in (
                ("time", lambda r: float(r.get("solve_time_median")), "median per-step solver time"),
                ("wall", lambda r: _wall(r, "median"), "median per-step wall time of the solve call"),
                ("worst", lambda r: _wall(r, "max"), "worst-step wall time of the solve call"),
                ("accuracy", accuracy, "worst KKT residual (max of primal, dual, gap)")):
            ratios = profile_ratios(groups, metric)
            if ratios:
                p = plots.performance_profile(ratios, fig_dir / f"profile_{name}.png",
                                              title=f"Performance profile: {label} ({n_multi} problems)",
                                              xlabel=f"tau: within this factor of the best {label}")
                figs.append(f"![profile {name}](fig/{p.name})")
        md.append("\n\n".join(figs) + "\n")
        table, sg = sgm_table(groups)
        md.append(table + "\n")
        if sg:
            p = plots.bars({k: v * 1e3 for k, v in sg.items()}, fig_dir / "sgm_time.png",
                           title="Shifted geometric mean of the median per-step wall time of the solve (s = 1 ms)",
                           xlabel="ms", order=list(sg))
            md.append(f"![sgm](fig/{p.name})\n")
    else:
        md.append("No problem was run by two or more backends.\n")

    # per-step solve times
    md.append("## Per-step solve times\n")
    md.append("Left: solver time of every control step (log scale), so spikes show (legend up to 12 "
              "series; the right panel names them all); right: distribution per series (box = quartiles, "
              "whiskers 5-95 %, red dot = worst step). One figure per problem run by several backends; the "
              f"problems run by one backend only are gathered, {SINGLES_PER_FIGURE} to a figure.\n")
    n_fig = 0
    for title, series, slug in _step_figures(_comparable(groups), store):
        if n_fig >= max_figures:
            md.append(f"(further figures omitted: more than {max_figures})\n")
            break
        p = plots.solve_time_steps(series, fig_dir / f"steps_{slug}.png", title=title, budget=0.02)
        md.append(f"### {title}\n\n![steps](fig/{p.name})\n")
        n_fig += 1
    if n_fig == 0:
        md.append("No per-step solve times in this store.\n")

    # trajectories
    md.append("## Payload trajectories\n")
    md.append("Each scenario's canonical run per controller (longest, seed 0, default profile and backend) "
              "against the reference: 3-D view and top view.\n")
    n_traj = 0
    for name in dict.fromkeys(df["scenario"]) if len(df) else []:
        if n_traj >= max_figures:
            break
        ref, runs = None, {}
        for c in dict.fromkeys(df[df["scenario"] == name]["controller"]):
            r = canonical(df, name, c)
            tr = store.load_trace(r["run_id"]) if r is not None else None
            if tr is None or not len(tr.get("x", [])):
                continue
            pos = tr["x"][:, 0:6:2]
            if ref is None or len(tr["x_ref"]) > len(ref):
                ref = tr["x_ref"][:, 0:6:2]
            runs[f"{c} ({r.get('status')}, {len(pos) - 1} steps)"] = pos
        if ref is None:
            continue
        p = plots.trajectories(ref, runs, fig_dir / f"traj_{_slug(name)}.png", title=name)
        md.append(f"### {name}\n\n![trajectory](fig/{p.name})\n")
        n_traj += 1

    # failures
    md.append("## Failures\n")
    if len(df):
        bad = df[[not succeeded(r) for _, r in df.iterrows()]]
    else:
        bad = df
    if len(bad):
        rows = [[r["run_id"], r["scenario"], r["controller"], r.get("backend") or "", r.get("settings"),
                 r.get("status"), _int(r.get("n_failures")),
                 r.get("failure_statuses") if not _is_nan(r.get("failure_statuses")) else "",
                 (str(r.get("message")) if not _is_nan(r.get("message")) else "")[:160]]
                for _, r in bad.iterrows()]
        md.append(f"{len(bad)} of {len(df)} runs did not complete or had failed solves.\n")
        md.append(md_table(["run_id", "scenario", "controller", "backend", "profile", "status", "failed solves",
                            "solve statuses", "message"], rows))
    else:
        md.append("None: every run completed and every solve succeeded.")
    md.append("")
    path = atomic_write(out / "report.md", "\n".join(md) + "\n")
    return path
