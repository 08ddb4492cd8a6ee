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
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench import plots
from bench.store import Store, atomic_write

SHIFT = 1e-3  # s, shift of the shifted geometric means of times (see the module docstring)
FAIL_FACTOR = 10.0
ACCURACY_FLOOR = 1e-10  # residuals below this count as this: a tenth of the tightest profile's
#   tolerance (high, 1e-9); ratios to exact zeros would make every other residual infinitely worse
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
    """Missing: None, NaN, pandas' NA (nullable integer columns) or an empty string."""
    if v is None or type(v).__name__ == "NAType":
        return True
    try:
        return math.isnan(float(v))
    except (TypeError, ValueError):
        return isinstance(v, str) and v == ""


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


def _stand_in(controller: str) -> str | None:
    try:
        from bench.suites import controllers

        return getattr(controllers().get(controller), "table_stand_in", None)
    except Exception:
        return None


def table_run(df, scenario: str, controller: str):
    """(run, the controller that made it) for ``controller``'s row of a thesis table: its
    canonical run, or the run of its declared stand-in (``Controller.table_stand_in``: the
    default suite runs nmpc_rti in nmpc's rows) when that covers more of the scenario (more
    steps; completed before not)."""
    own = canonical(df, scenario, controller)
    stand = _stand_in(controller)
    alt = canonical(df, scenario, stand) if stand else None

    def cover(r):
        return (_num0(r.get("n_steps")), r.get("status") == "completed")

    if alt is not None and (own is None or cover(alt) > cover(own)):
        return alt, stand
    return own, controller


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
                r, ran = table_run(df, sc.name, c)
                th = sc.thesis.get(c)
                if r is None and th is None:
                    continue
                cells = [c if ran == c else f"{c} (run as {ran})"]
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
    if len(th_mean) < 2:
        return ("(ordering not comparable: the thesis prints no RMSE for this scenario"
                + (f", only for {', '.join(th_mean)})" if th_mean else ")"))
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
             canon: dict | None = None, suffix: str | None = None) -> str:
    """Compare the thesis' ordering of the controllers with the suite's (mean RMSE ``ours``
    over ``basis``), record it in ``orderings`` and say whether it holds."""
    t_order, s_order = sorted(ours, key=th_mean.get), sorted(ours, key=ours.get)
    holds = t_order == s_order
    orderings.append({"table": table, "scenario": sc.name, "thesis": t_order, "suite": s_order,
                      "holds": holds, "basis": basis})
    vals = ", ".join(f"{c} {ours[c]:.4f}" for c in s_order)
    text = (f"thesis {' < '.join(t_order)}; suite {' < '.join(s_order)} ({vals}; over {basis}) — "
            f"**{'holds' if holds else 'does not hold'}**.")
    if suffix is None:  # per-axis metrics exist for the full duration and the named windows
        suffix = "" if basis == "full duration" else None
    return text if holds or canon is None else f"{text} {_why_not(sc, canon, t_order, suffix is not None, suffix or '')}"


def _why_not(sc, canon: dict, t_order: list, per_axis: bool = True, suffix: str = "") -> str:
    """What was measured where an ordering does not hold: the runs that did not complete
    (status, step, message), then (stored metrics ``rmse_<axis><suffix>``: the full duration,
    or a named window) per axis the pairs the suite orders against the thesis."""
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
            key = lambda ax: f"rmse_{ax}{suffix}"
            axes = [ax for ax in "xyz" if float(_num0(ra.get(key(ax)))) > float(_num0(rb.get(key(ax))))]
            if axes:
                facts.append(f"{b} beats {a} in " + ", ".join(
                    f"{ax} ({float(rb.get(key(ax))):.4f} vs {float(ra.get(key(ax))):.4f} m)" for ax in axes))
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
    return f"Over the {name} window: " + _verdict(sc, th_mean, ours, f"{t0:g}-{t1:g} s", table, orderings, canon,
                                                  suffix=f"_{name}")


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


def backend_kind(name: str) -> str:
    """"qp", "lq" or "nlp" (``solvers.registry.accepts``); a backend not installed here is
    judged by its name."""
    from solvers.registry import accepts

    try:
        return accepts(name)
    except Exception:
        nlp = ("casadi/ipopt", "casadi/fatrop", "casadi/sqpmethod", "acados/sqp")
        lq = ("riccati", "hpipm", "acados/hpipm")
        return "nlp" if name.startswith(nlp) else "lq" if name.startswith(lq) else "qp"


KIND_GROUPS = (("QP and LQ", frozenset({"qp", "lq"}), "qp"), ("NLP", frozenset({"nlp"}), "nlp"))
NATIVE_QP = ("osqp", "piqp", "proxqp", "clarabel")


def family(name: str) -> str:
    """The family a backend is plotted with: its interface (cvxpy, qpsolvers, casadi conic,
    native QP), the structure-exploiting LQ solvers, or the NLP interfaces."""
    kind = backend_kind(name)
    prefix = name.split("/", 1)[0] if "/" in name else ""
    if kind == "lq":
        return "LQ (structure-exploiting)"
    if kind == "nlp":
        return f"{prefix or name} NLP"
    if name in NATIVE_QP:
        return "native QP"
    return {"cvxpy": "cvxpy", "qpsolvers": "qpsolvers", "casadi": "casadi conic"}.get(prefix, prefix or "other")


def _of_kinds(groups, kinds):
    """Each group reduced to its runs of backend ``kinds`` (None: all)."""
    if kinds is None:
        return list(groups)
    return [g[[backend_kind(b or "") in kinds for b in g["backend"]]].reset_index(drop=True) for g in groups]


def _comparable(groups):
    """The groups with the refused runs dropped."""
    out = []
    for g in groups:
        keep = [not refused(r) for _, r in g.iterrows()]
        out.append(g[keep].reset_index(drop=True))
    return out


def profile_ratios(groups, metric, kinds: set[str] | None = None) -> dict[str, np.ndarray]:
    """Dolan-More ratios per backend over the problems with at least two backends (of the
    backend ``kinds``, ``backend_kind``, when given: QP and NLP solvers never share a profile)."""
    per: dict[str, list[float]] = {}
    for g in _of_kinds(_comparable(groups), kinds):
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


def sgm_data(groups, dt: float = 0.02, kinds: set[str] | None = None) -> list[dict]:
    """Per backend (of ``kinds``), ranked like every ranking: the shifted geometric mean of
    each of ``SGM_METRICS`` over the problems it ran with another backend of those kinds
    (a failed run counts at the penalty of the module docstring), its success rate, mean
    fraction of failed solves and number of problems."""
    per: list[dict[str, list[float]]] = [{} for _ in SGM_METRICS]
    per_ok: dict[str, list[bool]] = {}
    per_failed: dict[str, list[float]] = {}
    for g in _of_kinds(_comparable(groups), kinds):
        if g["backend"].nunique() < 2:
            continue
        ok = [succeeded(r) for _, r in g.iterrows()]
        for (_, metric), store in zip(SGM_METRICS, per):
            vals = [metric(r) if o else math.nan for (_, r), o in zip(g.iterrows(), ok)]
            penalty = FAIL_FACTOR * max([v for v in vals if np.isfinite(v)] + [dt])
            for (_, r), v in zip(g.iterrows(), vals):
                store.setdefault(r.get("backend") or "(default)", []).append(v if np.isfinite(v) else penalty)
        for (_, r), o in zip(g.iterrows(), ok):
            per_ok.setdefault(r.get("backend") or "(default)", []).append(o)
            per_failed.setdefault(r.get("backend") or "(default)", []).append(failure_fraction(r))
    out = [{"backend": b, "sgm": [shifted_geomean(d[b]) for d in per], "success": float(np.mean(per_ok[b])),
            "failed": float(np.mean(per_failed[b])), "problems": len(per_ok[b])} for b in per_ok]
    return sorted(out, key=lambda e: (e["failed"], e["sgm"][1], e["backend"]))


def sgm_table(groups, dt: float = 0.02, kinds: set[str] | None = None) -> tuple[str, dict[str, float]]:
    """Shifted geometric means per backend (``sgm_data``) as Markdown, with success rates;
    a backend that solved none of its problems shows no time (its means would be the
    penalty alone). Returns (Markdown, backend -> sgm of the median wall time)."""
    data = sgm_data(groups, dt, kinds)
    if not data:
        return "", {}
    bests = [min((e["sgm"][i] for e in data if e["success"] > 0), default=math.nan) for i in range(len(SGM_METRICS))]
    heads = ["backend", "failed solves", "success rate", "problems"]
    for name, _ in SGM_METRICS:
        heads += [f"sgm {name} (ms)", "relative"]
    rows = []
    for e in data:
        cells = [e["backend"], f"{100 * e['failed']:.0f} %", f"{100 * e['success']:.0f} %", e["problems"]]
        for v, best in zip(e["sgm"], bests):
            cells += ["none solved", ""] if e["success"] == 0 else [_ms(v), f"{v / best:.2f}" if best > 0 else ""]
        rows.append(cells)
    return md_table(heads, rows), {e["backend"]: e["sgm"][1] for e in data}


SINGLES_PER_FIGURE = 8  # single-backend problems gathered into one per-step figure


def _step_series(store: Store, row) -> np.ndarray | None:
    """Per-step wall time of the solve calls of a run (solver time where no wall time is stored)."""
    tr = store.load_trace(row["run_id"])
    for key in ("solve_wall_time", "solve_solve_time"):
        if tr is not None and key in tr and np.isfinite(tr[key]).any():
            return tr[key]
    return None


def _short_title(r) -> str:
    """A run named in a few words: scenario / controller, horizon [backend]."""
    n = "" if _is_nan(r.get("horizon")) else f", N {_int(r.get('horizon'))}"
    return f"{r['scenario']} / {r['controller']}{n} [{r.get('backend') or 'default'}]"


def _ranked(g):
    """The rows of a problem in ranking order (``rank_key`` on the median wall time)."""
    return [r for _, r in sorted(g.iterrows(), key=lambda ir: rank_key(ir[1], _wall(ir[1], "median")))]


def _step_figures(groups, store: Store):
    """(title, {label: per-step times}, ranking, {label: failed fraction}, file slug) of the
    per-step figures: one per problem with two or more backends (backend sweeps first), then
    the single-backend problems, ``SINGLES_PER_FIGURE`` to a figure, labelled by problem."""
    multi = sorted((g for g in groups if g["backend"].nunique() >= 2), key=lambda g: -g["backend"].nunique())
    for g in multi:
        series, failed = {}, {}
        for r in _ranked(g):
            v = _step_series(store, r)
            if v is not None:
                name = r.get("backend") or "(default)"
                series[name], failed[name] = v, failure_fraction(r)
        if series:
            yield (_problem_title(g), series, list(series), failed, _slug(*[g.iloc[0].get(k) for k in PROBLEM_KEYS]))
    singles, failed = {}, {}
    for g in groups:
        if g["backend"].nunique() >= 2:
            continue
        for r in _ranked(g):
            v = _step_series(store, r)
            if v is not None:
                name = _short_title(r)
                singles[name], failed[name] = v, failure_fraction(r)
    names = sorted(singles, key=lambda n: (failed[n], float(np.nanmedian(singles[n]))))
    n_figs = math.ceil(len(names) / SINGLES_PER_FIGURE)
    for i in range(0, len(names), SINGLES_PER_FIGURE):
        part = names[i:i + SINGLES_PER_FIGURE]
        n = i // SINGLES_PER_FIGURE + 1
        yield (f"Problems run by one backend ({n} of {n_figs})", {k: singles[k] for k in part}, part,
               {k: failed[k] for k in part}, f"single-backend-{n}")


# ---- the summary ----------------------------------------------------------------------------
def best_backends(groups) -> dict[str, dict]:
    """Per controller that uses a backend: its backends ranked (fewest failed solves, then
    median per-step wall time of the solve, then the worst step, then accuracy), on the
    problems it ran with several backends (else on all its runs), with the run counts."""
    by_ctrl: dict[str, list] = {}
    for g in _comparable(groups):
        if len(g):
            by_ctrl.setdefault(g.iloc[0]["controller"], []).append(g)
    out = {}
    for ctrl, gs in by_ctrl.items():
        multi = [g for g in gs if g["backend"].nunique() >= 2]
        use = multi or gs
        per: dict[str, list] = {}
        for g in use:
            for _, r in g.iterrows():
                per.setdefault(r.get("backend") or "(default)", []).append(r)
        ranked = []
        for b, rows in per.items():
            done = [r for r in rows if r.get("status") == "completed"]
            med = [_wall(r, "median") for r in done]
            worst = [_wall(r, "max") for r in done]
            acc = [accuracy(r) for r in done]
            ranked.append({"backend": b, "kind": backend_kind(b), "runs": len(rows),
                           "failed": float(np.mean([failure_fraction(r) for r in rows])),
                           "median": _finite_stat(med, np.median), "worst": _finite_stat(worst, np.max),
                           "accuracy": _finite_stat(acc, np.max)})
        ranked.sort(key=lambda e: (e["failed"], *(v if np.isfinite(v) else math.inf
                                                  for v in (e["median"], e["worst"], e["accuracy"])), e["backend"]))
        out[ctrl] = {"ranked": ranked, "problems": len(use), "compared": bool(multi),
                     "runs": sum(len(g) for g in use)}
    return out


def _finite_stat(values, fn) -> float:
    v = [x for x in values if np.isfinite(x)]
    return float(fn(v)) if v else math.nan


def _backend_cell(e: dict) -> str:
    times = (f"{_ms(e['median'])} / {_ms(e['worst'])} ms" if np.isfinite(e["median"]) else "no time")
    acc = ("" if not np.isfinite(e["accuracy"]) else f", res ≤{ACCURACY_FLOOR:.0e}"
           if e["accuracy"] <= ACCURACY_FLOOR else f", res {e['accuracy']:.0e}")
    runs = f"{e['runs']} run{'s' if e['runs'] != 1 else ''}"
    return f"**{e['backend']}**: {100 * e['failed']:.0f} % failed, {times}{acc} ({runs})"


TOP = 3  # backends named per controller in the summary


def thesis_verdicts(thesis_md: str, orderings: list[dict]) -> list[tuple[str, str]]:
    """(outcome, line) of every thesis claim in the store: "holds" and "does not hold" from
    ``thesis_tables``' orderings, "not comparable" from its text, each with its basis."""
    out = []
    for o in orderings:
        claim = (f"{', '.join(o['thesis'])} keeps the state bounds" if "constraint" in o["basis"]
                 else f"thesis {' < '.join(o['thesis'])}, suite {' < '.join(o['suite'])}")
        basis = re.sub(r"the first (\S+) s, common to these runs \(the thesis' values cover (\S+) s\)",
                       r"the first \1 s of \2 s", o["basis"])
        out.append(("holds" if o["holds"] else "does not hold",
                    f"Table {o['table']} `{o['scenario']}`: {claim} (basis: {basis})"))
    table = scenario = None
    for line in thesis_md.splitlines():
        if m := re.match(r"### Table (\S+)", line):
            table = m.group(1)
        elif m := re.match(r"\*\*(\S+)\*\* — ", line):
            scenario = m.group(1)
        elif m := re.match(r"\((ordering|constraint claim)(?: over the (\S+) window)? not comparable: (.*?)\)(?: |$)",
                           line):
            what = "constraint claim" if m.group(1) != "ordering" else (
                f"ordering over the {m.group(2)} window" if m.group(2) else "ordering")
            out.append(("not comparable", f"Table {table} `{scenario}`, {what}: {m.group(3)}"))
    order = {"holds": 0, "does not hold": 1, "not comparable": 2}
    return sorted(out, key=lambda o: order[o[0]])


def _failed_line(status: str, rows) -> str:
    """One status' failing runs: count, grouped by controller and backend, one message."""
    by_ctrl: dict[str, list[str]] = {}
    for r in rows:
        by_ctrl.setdefault(r["controller"], []).append(r.get("backend") or "default")
    parts = []
    for ctrl, bs in sorted(by_ctrl.items(), key=lambda kv: -len(kv[1])):
        names = ", ".join(dict.fromkeys(bs[:3])) + (f", +{len(bs) - 3}" if len(bs) > 3 else "")
        parts.append(f"{ctrl} {len(bs)} ({names})")
    who, more = "; ".join(parts), ""
    msg = next((str(r.get("message")) for r in rows if not _is_nan(r.get("message")) and r.get("message")), "")
    msg = f" (e.g. \"{msg[:110]}\")" if msg else ""
    return f"- **{status}** ({len(rows)}): {who}{more}{msg}"


# ---- the sections ---------------------------------------------------------------------------
@dataclass
class _Context:
    """What the sections of one report share; ``draw`` renders its figures (in worker
    processes when ``pool`` is set: rendering is most of a report's time, 34 s of a default
    run's 38 s measured serially)."""

    store: Store
    df: Any
    groups: list
    fig_dir: Path
    max_figures: int
    thesis_md: str
    orderings: list[dict]
    pool: Any = None
    pending: list = field(default_factory=list)

    def draw(self, plot, *args, **kw) -> Path:
        """``plot(*args, **kw)`` (a ``bench.plots`` function taking the figure's path, a
        ``Path`` argument); returns that path at once, the figure written by ``finish``."""
        if self.pool is None:
            return plot(*args, **kw)
        self.pending.append(self.pool.submit(plot, *args, **kw))
        return next(a for a in (*args, *kw.values()) if isinstance(a, Path))

    def finish(self) -> None:
        """Wait for every figure; the first failure is raised (no report without its figures)."""
        for f in self.pending:
            f.result()
        self.pending.clear()


def section_summary(c: _Context) -> str:
    """The answers first: best backends per controller, thesis verdicts, what failed."""
    md = ["## Summary\n"]
    best = best_backends(c.groups)
    if best:
        md.append(f"**Best backends per controller**, ranked by the fraction of failed solves (a run that did not "
                  f"complete counts as 100 %), then the median per-step wall time of the solve call, then the worst "
                  f"step (median / worst, over the runs), then accuracy (*res*: worst KKT residual). Compared on "
                  f"the problems each controller ran with several backends; "
                  f"details in [Solver comparison](#solver-comparison-per-scenario).\n")
        rows = []
        for ctrl, b in best.items():
            kinds = sorted({e["kind"] for e in b["ranked"]})
            basis = (f"{len(b['ranked'])} backends, {b['runs']} runs on {b['problems']} problem"
                     f"{'s' if b['problems'] > 1 else ''}" if b["compared"] else f"one backend, {b['runs']} runs")
            top = [_backend_cell(e) for e in b["ranked"][:TOP]]
            rows.append([ctrl, "/".join(k.upper() for k in kinds), basis] + top + [""] * (TOP - len(top)))
        md.append(md_table(["controller", "kind", "compared on", "1st", "2nd", "3rd"], rows) + "\n")
    verdicts = thesis_verdicts(c.thesis_md, c.orderings)
    if verdicts:
        counts = {k: sum(v[0] == k for v in verdicts) for k in ("holds", "does not hold", "not comparable")}
        md.append(f"**Thesis verdicts**: {counts['holds']} hold, {counts['does not hold']} do not hold, "
                  f"{counts['not comparable']} not comparable "
                  f"([details](#thesis-tables-the-thesis-rmse-m-beside-the-suites)).\n")
        md += [f"- {outcome}: {line}" for outcome, line in verdicts]
        md.append("")
    df = c.df
    if len(df):
        counts = df["status"].value_counts().to_dict()
        n_fail = sum(1 for _, r in df.iterrows() if r.get("status") == "completed" and not succeeded(r))
        md.append(f"**What failed**: of {len(df)} runs, " + ", ".join(
            f"{n} {s}" + (f" ({n_fail} of them with failed solves)" if s == "completed" and n_fail else "")
            for s, n in sorted(counts.items(), key=lambda kv: (kv[0] != "completed", -kv[1]))) + ".\n")
        bad: dict[str, list] = {}
        for _, r in df.iterrows():
            if not succeeded(r):
                key = "completed with failed solves" if r.get("status") == "completed" else str(r.get("status"))
                bad.setdefault(key, []).append(r)
        md += [_failed_line(s, rows) for s, rows in sorted(bad.items(), key=lambda kv: -len(kv[1]))]
        md.append("\nEvery failing run with its message: [Failures](#failures).\n" if bad else
                  "Every run completed and every solve succeeded.\n")
    return "\n".join(md)


def section_environment(c: _Context) -> str:
    """The machine and software the runs were made on."""
    from bench.environment import summary_rows

    env = c.store.environment()
    md = ["## Environment\n"]
    client = env.get("client") or {}
    if not client:
        return "\n".join(md + ["No environment.json in this store.\n"])
    md.append(f"Executor: {env.get('executor', '?')}.\n")
    md.append(md_table(["", ""], [list(r) for r in summary_rows(client)]))
    workers = env.get("workers") or {}
    if workers and isinstance(workers, dict):
        wrows = [[addr, w.get("host", ""), w.get("cpu_model", ""), w.get("cpu_count", ""),
                  ", ".join(f"{k}={v}" for k, v in (w.get("thread_env") or {}).items() if v)]
                 for addr, w in workers.items() if isinstance(w, dict)]
        if wrows:
            md.append("\nDask workers:\n\n" + md_table(["worker", "host", "CPU", "cores", "thread variables"], wrows))
    if len(c.df) and "wall_time" in c.df:
        cpu = (f" (CPU time of the runs' processes: {c.df['cpu_time'].astype(float).sum():.1f} s)"
               if "cpu_time" in c.df else "")
        md.append(f"\nSum of run wall times: {c.df['wall_time'].astype(float).sum():.1f} s{cpu}.")
    return "\n".join(md) + "\n"


def section_thesis(c: _Context) -> str:
    """Each thesis table: the thesis' RMSE beside the suite's, and whether its ordering holds."""
    return "## Thesis tables: the thesis' RMSE (m) beside the suite's\n\n" + (c.thesis_md or "No runs.\n")


def section_comparison(c: _Context) -> str:
    """One table per problem: every backend's outcome, times and residuals."""
    md = ["## Solver comparison per scenario\n",
          "Sorted by the fraction of failed solves (a run that did not complete counts as 100 %), then "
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
          "the run's steps. Times are summed over a step's solves (ILQR iterates several).\n"]
    if not c.groups:
        md.append("No optimisation-based controller in this store.\n")
    for g in c.groups:
        md.append(f"### {_problem_title(g)}\n")
        md.append(comparison_table(g) + "\n")
    return "\n".join(md)


PROFILE_METRICS = (("wall", lambda r: _wall(r, "median"), "median per-step wall time of the solve call"),
                   ("worst", lambda r: _wall(r, "max"), "worst-step wall time of the solve call"),
                   ("accuracy", accuracy, f"worst KKT residual (max of primal, dual, gap; floor {ACCURACY_FLOOR:g})"))


def section_profiles(c: _Context) -> str:
    """Dolan-More profiles and shifted geometric means, QP/LQ and NLP backends apart."""
    md = ["## Performance profiles and shifted geometric means\n",
          "A *problem* is one closed-loop task (scenario, controller, profile, horizon, duration, steps, "
          "seed, repeat) run by two or more backends of one kind. QP and LQ backends (which solve the same "
          "QPs, the LQ ones from their stage structure) share the profiles; NLP backends have their own. "
          "A run succeeds when it completed and none of its "
          "solves failed by the suite's verdict (a solver's claim of optimal counts only if verified); "
          "the tables are sorted by the mean fraction of failed solves per problem (a run that did not "
          "complete counts as 100 %), then by the shifted geometric mean of the median per-step wall "
          "time. Runs that failed before their first step (the controller refused the backend, or its "
          "setup failed) are left out here and listed under Failures. Dolan-Moré profile: for each backend "
          "the fraction of problems it solved within a factor tau of the best backend on that problem "
          "(failures never count); one panel per backend family, the other families in grey. "
          f"Accuracy ratios are taken to residuals of at least {ACCURACY_FLOOR:g} (a tenth of the tightest "
          "profile's tolerance): below that, every answer is as accurate as any profile asks. "
          f"Shifted geometric mean: exp(mean(log(t + s))) - s with s = {SHIFT * 1e3:g} ms; failures count at "
          f"{FAIL_FACTOR:g}x the slowest success on the problem (at least one 20 ms control period); a "
          "backend that solved none of its problems shows no time. "
          "Why 1 ms and not qpbenchmark's 10 s: for solves of 0.01 to 10 ms a 10 s shift makes "
          "log(t + s) ≈ log(s) + t/s, i.e. an arithmetic mean dominated by the slowest problems; "
          "1 ms is 5 % of the control period, so ratios between fast solvers survive while differences "
          "far below what matters for real-time control are damped.\n"]
    any_kind = False
    for label, kinds, tag in KIND_GROUPS:
        gs = [g for g in _of_kinds(_comparable(c.groups), kinds) if g["backend"].nunique() >= 2]
        if not gs:
            continue
        any_kind = True
        md.append(f"### {label} backends ({len(gs)} problem{'s' if len(gs) > 1 else ''})\n")
        table, _ = sgm_table(c.groups, kinds=kinds)
        md.append(table + "\n")
        data = sgm_data(c.groups, kinds=kinds)
        dots = [{"name": e["backend"], "value": 1e3 * e["sgm"][1], "success": e["success"],
                 "problems": e["problems"]} for e in data]
        p = c.draw(plots.sgm_dots, dots, c.fig_dir / f"sgm_{tag}.png",
                   title=f"{label}: shifted geometric mean of the median per-step wall time (s = 1 ms)",
                   xlabel="ms (log scale: equal distances are equal ratios)")
        md.append(f"![sgm {tag}](fig/{p.name})\n")
        fam = {b: family(b) for g in gs for b in g["backend"]}
        for name, metric, what in PROFILE_METRICS:
            ratios = profile_ratios(c.groups, metric, kinds)
            if ratios:
                p = c.draw(plots.performance_profile, ratios, c.fig_dir / f"profile_{name}_{tag}.png", family=fam,
                           title=f"{label} backends: performance profile of the {what} ({len(gs)} problems)",
                           xlabel=f"within this factor of the best {name}")
                md.append(f"![profile {name} {tag}](fig/{p.name})\n")
    if not any_kind:
        md.append("No problem was run by two or more backends of one kind.\n")
    return "\n".join(md)


def section_steps(c: _Context) -> str:
    """Per-step solve-time figures, one per multi-backend problem, then the single-backend ones."""
    md = ["## Per-step solve times\n",
          "Wall time of each control step's solve call (what the controller waits for). Left: the best-"
          "ranked series step by step (log scale), so spikes show; right: every series, ranked top to "
          "bottom by failed solves then median (box = quartiles, whiskers 5-95 %, red dot = worst step; a "
          "label in red gives the fraction of failed solves). The dashed line is the 20 ms control period. "
          f"The problems run by one backend only are gathered, {SINGLES_PER_FIGURE} to a figure.\n"]
    n_fig = 0
    for title, series, order, failed, slug in _step_figures(_comparable(c.groups), c.store):
        if n_fig >= c.max_figures:
            md.append(f"(further figures omitted: more than {c.max_figures})\n")
            break
        p = c.draw(plots.solve_time_steps, series, c.fig_dir / f"steps_{slug}.png", title=title, budget=0.02,
                   order=order, failed=failed)
        md.append(f"### {title}\n\n![steps](fig/{p.name})\n")
        n_fig += 1
    if n_fig == 0:
        md.append("No per-step solve times in this store.\n")
    return "\n".join(md)


def section_trajectories(c: _Context) -> str:
    """Each scenario's canonical run per controller against the reference."""
    md = ["## Payload trajectories\n",
          "Each scenario's canonical run per controller (longest, seed 0, default profile and backend) "
          "against the reference: top view, and the payload's distance to its reference over time (log scale). "
          "The top view's axes are set by the reference and the starting points; a run that leaves them is "
          "cut there and marked with a red cross; a marker shows where each run ended.\n"]
    n_traj = 0
    for name in dict.fromkeys(c.df["scenario"]) if len(c.df) else []:
        if n_traj >= c.max_figures:
            md.append(f"(further figures omitted: more than {c.max_figures})\n")
            break
        ref, runs, errors, dt = None, {}, {}, 0.02
        for ctrl in dict.fromkeys(c.df[c.df["scenario"] == name]["controller"]):
            r = canonical(c.df, name, ctrl)
            tr = c.store.load_trace(r["run_id"]) if r is not None else None
            if tr is None or not len(tr.get("x", [])):
                continue
            if "t" in tr and len(tr["t"]) > 1:
                dt = float(tr["t"][1] - tr["t"][0])
            if ref is None or len(tr["x_ref"]) > len(ref):
                ref = tr["x_ref"][:, 0:6:2]
            label = f"{ctrl} ({r.get('status')}, {len(tr['x']) - 1} steps)"
            runs[label] = tr["x"][:, 0:6:2]
            errors[label] = np.linalg.norm(tr["x"][:, 0:6:2] - tr["x_ref"][:, 0:6:2], axis=1)
        if ref is None:
            continue
        p = c.draw(plots.trajectories, ref, runs, c.fig_dir / f"traj_{_slug(name)}.png", title=name, dt=dt,
                   errors=errors)
        md.append(f"### {name}\n\n![trajectory](fig/{p.name})\n")
        n_traj += 1
    return "\n".join(md)


def section_failures(c: _Context) -> str:
    """Every run that did not complete or had failed solves, with its message."""
    md = ["## Failures\n"]
    bad = c.df[[not succeeded(r) for _, r in c.df.iterrows()]] if len(c.df) else c.df
    if not len(bad):
        return "\n".join(md + ["None: every run completed and every solve succeeded.\n"])
    rows = [[r["run_id"], r["scenario"], r["controller"], r.get("backend") or "", r.get("settings"),
             r.get("status"), _int(r.get("n_failures")),
             r.get("failure_statuses") if not _is_nan(r.get("failure_statuses")) else "",
             (str(r.get("message")) if not _is_nan(r.get("message")) else "")[:160]]
            for _, r in bad.iterrows()]
    md.append(f"{len(bad)} of {len(c.df)} runs did not complete or had failed solves.\n")
    md.append(md_table(["run_id", "scenario", "controller", "backend", "profile", "status", "failed solves",
                        "solve statuses", "message"], rows))
    return "\n".join(md) + "\n"


DETAIL_SECTIONS = (section_environment, section_thesis, section_comparison, section_profiles, section_steps,
                   section_trajectories, section_failures)


def anchor(heading: str) -> str:
    """The anchor GitHub gives a Markdown heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lstrip("#").strip().lower())
    return text.replace(" ", "-")


def contents(sections: list[str]) -> str:
    """A table of contents of the sections' level-2 headings."""
    heads = [ln[3:].strip() for s in sections for ln in s.splitlines() if ln.startswith("## ")]
    return "## Contents\n\n" + "\n".join(f"- [{h}](#{anchor(h)})" for h in heads) + "\n"


# ---- the report -----------------------------------------------------------------------------
def write_report(run_dir: str | Path, out: str | Path | None = None, *, max_figures: int = 40,
                 workers: int | None = None) -> Path:
    """Write ``report.md`` and its figures (``fig/``) for the store at ``run_dir``: the
    summary first, a table of contents, then one detail section per function of
    ``DETAIL_SECTIONS``. Figures render in ``workers`` processes (default: up to 2, the
    cores there are; 1: in this process)."""
    store = Store(run_dir)
    df = store.table(reload=True)
    out = Path(out) if out else Path(run_dir) / "report"
    fig_dir = out / "fig"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for old in fig_dir.glob("*.png"):  # figures of an earlier report of this store
        old.unlink()
    thesis_md, orderings = thesis_tables(df, store) if len(df) else ("", [])
    n = min(2, os.cpu_count() or 1) if workers is None else int(workers)
    pool = _figure_pool(n)
    c = _Context(store, df, problems(df), fig_dir, max_figures, thesis_md, orderings, pool)
    try:
        text = _text(c, run_dir)
        c.finish()
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return atomic_write(out / "report.md", text + "\n")


def _figure_pool(n: int):
    """A process pool of ``n`` workers for the figures (forked: they inherit the imports), or
    None for n <= 1 or where processes cannot be forked."""
    if n <= 1:
        return None
    try:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork"))
    except (ValueError, OSError):
        return None


def _text(c: _Context, run_dir) -> str:
    df = c.df
    head = [f"# cablebench report: `{Path(run_dir).name}`\n",
            f"{len(df)} runs in `{run_dir}` (table `runs.csv`, per-step traces in `traces/`); generated "
            f"{time.strftime('%Y-%m-%d %H:%M:%S')}.\n"]
    summary = section_summary(c)
    details = [f(c) for f in DETAIL_SECTIONS]
    return "\n".join(head + [summary, contents([summary] + details)] + details)
