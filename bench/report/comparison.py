"""Problems (runs comparable across backends), backend kinds and families, and the
per-problem solver comparison tables (section "Solver comparison per scenario")."""
from __future__ import annotations

import json
from typing import TYPE_CHECKING

import numpy as np

from bench.report.cells import _e, _f, _int, _is_nan, _ms, _num0, md_table
from bench.report.drawing import _Context
from bench.report.runs import _uses_backend, _wall, failure_fraction, rank_key

if TYPE_CHECKING:
    import pandas as pd

#: what makes runs one problem: the repeats of a run are one problem, not several (``fold_repeats``)
PROBLEM_KEYS = ("scenario", "controller", "settings", "horizon", "duration", "n_steps_requested", "seed")
#: the per-run times that a backend's repeats are folded into by their median
TIME_COLUMNS = ("solve_time_median", "solve_time_p95", "solve_time_max", "solve_wall_median", "solve_wall_p95",
                "solve_wall_max", "controller_time_median", "controller_time_max", "verify_time_median",
                "controller_net_median", "setup_time", "overhead_median", "wall_time", "cpu_time")


def problems(df: "pd.DataFrame") -> "list[pd.DataFrame]":
    """Groups of runs of optimisation-based controllers comparable across backends, one row
    per backend (its repeats folded: ``fold_repeats``)."""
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
        groups.append(_name_variants(fold_repeats(g.drop(columns="_key").reset_index(drop=True))))
    return [g for g in groups if len(g) and isinstance(g, pd.DataFrame)]


def fold_repeats(g: "pd.DataFrame") -> "pd.DataFrame":
    """One problem's runs with each backend's repeats (``--repeats``: the same task run again
    for timing statistics) folded into one row, so that a repeat is neither a problem of
    its own in the profiles and means nor a table of its own. The row is the repeat that
    fared worst (the largest ``failure_fraction``; the first such repeat), so that a failure
    in any repeat shows, with each of ``TIME_COLUMNS`` the median over all repeats of that
    repeat's figure. Added: ``repeats`` (how many), ``repeat_run_ids`` (theirs, in repeat
    order), ``repeat_wall_min`` / ``repeat_wall_max`` (the spread of the median per-step
    wall time over the completed repeats) and ``repeat_statuses`` (e.g. "completed 2,
    timeout 1"; empty when they agree)."""
    import pandas as pd

    rows = []
    for _, runs in g.groupby([_spec_but_repeat(r) for _, r in g.iterrows()], sort=False):
        runs = runs.sort_values("repeat", kind="stable") if "repeat" in runs else runs
        worst = max(range(len(runs)), key=lambda i: (failure_fraction(runs.iloc[i]), -i))
        row = runs.iloc[worst].copy()
        if len(runs) > 1:
            for col in TIME_COLUMNS:
                if col in runs:
                    v = pd.to_numeric(runs[col], errors="coerce").dropna()
                    row[col] = float(np.median(v)) if len(v) else np.nan
        walls = [_wall(r, "median") for _, r in runs.iterrows() if r.get("status") == "completed"]
        walls = [w for w in walls if np.isfinite(w)]
        counts = runs["status"].value_counts(sort=False)
        row["repeats"] = len(runs)
        row["repeat_run_ids"] = tuple(runs["run_id"]) if "run_id" in runs else ()
        row["repeat_wall_min"] = min(walls) if walls else np.nan
        row["repeat_wall_max"] = max(walls) if walls else np.nan
        row["repeat_statuses"] = "" if len(counts) == 1 else ", ".join(f"{s} {n}" for s, n in counts.items())
        rows.append(row)
    return pd.DataFrame(rows).reset_index(drop=True)


def _spec_fields(r) -> dict:
    """What a run was asked for (its ``spec``), its controller options among the fields,
    without its repeat number (stores without a spec: backend, options, substeps)."""
    try:
        d = json.loads(r.get("spec"))
    except (TypeError, ValueError):
        d = {k: (None if _is_nan(r.get(k)) else str(r.get(k))) for k in ("backend", "options", "substeps")}
    d.pop("repeat", None)
    opts = d.pop("options", None)
    if isinstance(opts, dict):
        d.update(opts)
    elif opts is not None:
        d["options"] = opts
    return d


def _spec_but_repeat(r) -> str:
    """The runs with the same one of these are repeats of each other (runs of one backend
    with other options are not)."""
    return json.dumps(_spec_fields(r), sort_keys=True, default=str)


def _name_variants(g: "pd.DataFrame") -> "pd.DataFrame":
    """Rows of one backend in one problem that are not repeats of each other (other options,
    substeps or time limit; a store that two sweeps wrote into) named apart by what differs,
    "piqp [warm_start=\"none\"]", so that no table, profile or ranking merges or overwrites them
    (``base_backend`` gives the backend back)."""
    names = g["backend"].fillna("")
    if not names.duplicated().any():
        return g
    g = g.copy()
    for name, idx in g.groupby(names, sort=False).groups.items():
        if len(idx) < 2:
            continue
        specs = [_spec_fields(g.loc[i]) for i in idx]
        keys = sorted({k for d in specs for k in d if any(d.get(k) != e.get(k) for e in specs)})
        for i, d in zip(idx, specs):
            what = ", ".join(f"{k}={json.dumps(d[k], default=str) if k in d else 'default'}" for k in keys)
            g.at[i, "backend"] = f"{name or '(default)'} [{what}]"
    return g


def base_backend(name: str) -> str:
    """A backend's registry name from a report label (``_name_variants``: "piqp [warm_start=\"none\"]")."""
    return name.split(" [", 1)[0]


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
    n = int(g["repeats"].max()) if "repeats" in g else 1
    if n > 1:
        bits.append(f"{n} repeats")
    return ", ".join(bits)


HEADERS = ["backend", "status", "steps", "failed solves (suite)", "solver statuses", "rmse x", "rmse y", "rmse z",
           "state viol", "input viol", "slack max", "solve med (ms)", "p95 (ms)", "max (ms)", "wall med (ms)",
           "wall max (ms)", "setup (ms)", "overhead med (ms)", "verify med (ms)", "iters med", "primal res",
           "dual res", "gap", "cost err"]


def _repeated(groups) -> bool:
    return any("repeats" in g and g["repeats"].max() > 1 for g in groups)


def _cells(r, repeated: bool) -> list:
    """One row's cells under ``HEADERS`` (and *repeats*, ``_repeats_cell``, if ``repeated``)."""
    failed = _int(r.get("n_failures"))
    if failed and not _is_nan(r.get("n_solve_steps")):
        failed += f" of {_int(r.get('n_solve_steps'))}"
    if not _is_nan(r.get("failure_statuses")) and r.get("failure_statuses"):
        failed += f" ({r.get('failure_statuses')})"
    claims = "" if _is_nan(r.get("solve_statuses")) else str(r.get("solve_statuses"))
    return ([r.get("backend") or "(default)", r.get("status"), _steps(r), failed, claims,
             _f(r.get("rmse_x")), _f(r.get("rmse_y")), _f(r.get("rmse_z")),
             _e(r.get("max_state_violation")), _e(r.get("max_input_violation")), _e(r.get("slack_max")),
             _ms(r.get("solve_time_median")), _ms(r.get("solve_time_p95")), _ms(r.get("solve_time_max")),
             _ms(_wall(r, "median")), _ms(_wall(r, "max")),
             _ms(r.get("setup_time")), _ms(r.get("overhead_median")), _ms(r.get("verify_time_median")),
             _f(r.get("iterations_median"), ".0f"),
             _e(r.get("primal_residual_max")), _e(r.get("dual_residual_max")),
             _e(r.get("duality_gap_max")), _e(r.get("cost_error_max"))]
            + ([_repeats_cell(r)] if repeated else []))


def comparison_table(g: "pd.DataFrame") -> str:
    """One problem's runs, a row per backend: outcome, plant-level constraint satisfaction and
    slack, per-step solve times, setup, overhead, the suite's own verification, iterations,
    worst residuals."""
    order = sorted(g.iterrows(), key=lambda ir: rank_key(ir[1], _wall(ir[1], "median")))
    repeated = _repeated([g])
    return md_table(HEADERS + (["repeats"] if repeated else []), [_cells(r, repeated) for _, r in order])


def singles_table(groups: "list[pd.DataFrame]") -> str:
    """The problems run by one backend, a row each (a table of one row per problem would
    bury the comparisons): the problem, then ``comparison_table``'s columns."""
    repeated = _repeated(groups)
    rows = [[_problem_title(g)] + _cells(r, repeated) for g in groups for _, r in g.iterrows()]
    return md_table(["problem"] + HEADERS + (["repeats"] if repeated else []), rows)


def _repeats_cell(r) -> str:
    """How many repeats a folded row stands for, the spread of their median wall time, and
    their statuses where they differ: "3; wall med 1.47-1.62 ms" (``fold_repeats``)."""
    n = int(_num0(r.get("repeats")) or 1)
    cell = str(n)
    lo, hi = r.get("repeat_wall_min"), r.get("repeat_wall_max")
    if n > 1 and not _is_nan(lo):
        cell += f"; wall med {_ms(lo)}-{_ms(hi)} ms"
    if not _is_nan(r.get("repeat_statuses")):
        cell += f"; {r.get('repeat_statuses')}"
    return cell


def _steps(r) -> str:
    """Steps run, and of how many planned when the run stopped early."""
    n, planned = _int(r.get("n_steps")), r.get("n_steps_planned")
    req = r.get("n_steps_requested")
    target = req if not _is_nan(req) else planned
    return n if _is_nan(target) or _int(target) == n else f"{n} of {_int(target)}"


def refused(row: "pd.Series | dict") -> bool:
    """A run that failed before its first control step: the controller refused the backend
    or could not be set up with it (listed under Failures, left out of the aggregates)."""
    return row.get("status") in ("error", "crashed") and _num0(row.get("n_steps")) == 0


def backend_kind(name: str) -> str:
    """"qp", "lq" or "nlp" (``solvers.registry.accepts``); a backend not installed here is
    judged by its name."""
    from solvers.registry import accepts

    name = base_backend(name)
    try:
        return accepts(name)
    except Exception:
        nlp = ("casadi/ipopt", "casadi/fatrop", "casadi/sqpmethod", "acados/sqp", "rti/", "sqp/")
        lq = ("riccati", "hpipm", "acados/hpipm")
        return "nlp" if name.startswith(nlp) else "lq" if name.startswith(lq) else "qp"


KIND_GROUPS = (("QP and LQ", frozenset({"qp", "lq"}), "qp"), ("NLP", frozenset({"nlp"}), "nlp"))
NATIVE_QP = ("osqp", "piqp", "proxqp", "clarabel")


def family(name: str) -> str:
    """The family a backend is plotted with: its interface (cvxpy, qpsolvers, casadi conic,
    native QP), the structure-exploiting LQ solvers, or the NLP interfaces."""
    kind = backend_kind(name)
    name = base_backend(name)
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


def section_comparison(c: _Context) -> str:
    """One table per problem run by several backends: every backend's outcome, times and
    residuals; then the problems run by one backend, in one table."""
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
          "*overhead* the median of wall minus solver time, *verify* the median time the suite spent "
          "checking a step's answers (residuals, and the derivatives an NLP answer's need: a deployed "
          "controller would not run it; it is part of the controller's step, not of *solve*). "
          "Residuals and cost error are the worst over "
          "the run's steps. Times are summed over a step's solves (ILQR iterates several). A run "
          "repeated (`--repeats`) is one row: the repeat that fared worst, with every time the median "
          "over the repeats of each repeat's figure; *repeats* gives how many, the spread of their "
          "median wall times, and their statuses where they differ. Runs of one backend that differ in "
          "something else (a controller option, the substeps, the time limit: two sweeps into one store) "
          "are rows apart, named by what differs: *piqp [warm_start=\"none\"]*. The problems run by one "
          "backend only share one table, a row each.\n"]
    if not c.groups:
        md.append("No optimisation-based controller in this store.\n")
    singles = [g for g in c.groups if g["backend"].nunique() < 2]
    for g in c.groups:
        if g["backend"].nunique() >= 2:
            md.append(f"### {_problem_title(g)}\n")
            md.append(comparison_table(g) + "\n")
    if singles:
        md.append("### Problems run by one backend\n")
        md.append(singles_table(singles) + "\n")
    return "\n".join(md)
