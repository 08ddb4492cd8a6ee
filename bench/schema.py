"""The schema of a results store's tables and traces: every column with its dtype and unit.

One table per file: ``RUNS`` (runs.csv, one row per run), ``QUADS`` (quads.csv, one row per
run and quadrotor: the per-quad metrics in long form, so that runs.csv has the same columns
for every system) and ``TRACE`` (the arrays of traces/<run_id>.npz). ``bench.store`` writes
and reads the tables through ``runs_frame``/``quads_frame``/``read_table``, so a store reads
back with these dtypes whatever its rows hold; docs/outputs.md is ``markdown()`` (a test
keeps the two equal). Times are seconds everywhere (the terminal shows milliseconds).
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable

if TYPE_CHECKING:
    from pathlib import Path

    import pandas as pd

# kinds: "str" (pandas dtype str, never missing: "" where a row has no value), "float" (float64,
# NaN where missing), "int" (integer values, written as integers; read as float64 so that a
# missing value is NaN, as in every other numeric column, never a nullable pd.NA)
KINDS = {"str": "str", "float": "float64", "int": "float64"}


@dataclass(frozen=True)
class Column:
    """One column: its name, kind (a key of ``KINDS``), unit ("" for none) and meaning."""

    name: str
    kind: str
    unit: str
    doc: str

    @property
    def dtype(self) -> str:
        """The pandas dtype of the column once read."""
        return KINDS[self.kind]


def _c(name: str, kind: str, unit: str, doc: str) -> Column:
    assert kind in KINDS, kind
    return Column(name, kind, unit, doc)


S, I, F = "str", "int", "float"
# the named RMSE windows of the registered scenarios (Table 5.2: converged 10-20 s, disturbed
# 20-30 s); a test keeps this equal to the scenario registry's window names
WINDOWS = ("converged", "disturbed")
ANGLES = ("alpha", "beta", "phi", "theta", "psi")

RUNS: tuple[Column, ...] = (
    _c("run_id", S, "", "stable hash of the run spec (the file names under rows/ and traces/)"),
    _c("scenario", S, "", "scenario name (`cablebench list scenarios`)"),
    _c("system", S, "", "plant: one, two, two-single, three (`cablebench list systems`)"),
    _c("controller", S, "", "controller name"),
    _c("backend", S, "", "solver backend the controller used (\"\": none, e.g. PD, LQR)"),
    _c("backend_requested", S, "", "backend asked for in the spec (\"\": the controller's default)"),
    _c("settings", S, "", "accuracy profile: default, low, mid, high"),
    _c("horizon", I, "steps", "prediction horizon the controller used (missing: it has none)"),
    _c("seed", I, "", "0 = the thesis' start; s > 0 perturbs the start"),
    _c("repeat", I, "", "repeat index of the same spec"),
    _c("n_steps_requested", I, "steps", "truncation asked for (missing: the whole scenario)"),
    _c("duration", F, "s", "re-sampled scenario duration (missing: the scenario's)"),
    _c("substeps", I, "", "RK4 substeps of the plant per control step"),
    _c("options", S, "", "controller options as JSON (\"\": none)"),
    _c("spec", S, "", "the whole run spec as JSON"),
    _c("host", S, "", "machine the run ran on"),
    _c("pid", I, "", "process id of the run's worker"),
    _c("started_at", F, "s since 1970-01-01 UTC", "when the run started (Unix time)"),
    _c("time_limit", F, "s (CPU)", "the run's CPU-time limit (missing: none, the default watchdog)"),
    _c("status", S, "", "completed, diverged, error, timeout, crashed, skipped"),
    _c("message", S, "", "first line of the reason for a status other than completed"),
    _c("message_full", S, "", "the full message or traceback (at most 2000 characters)"),
    _c("n_steps", I, "steps", "control steps run"),
    _c("n_steps_planned", I, "steps", "control steps of the (re-sampled) scenario"),
    _c("rmse_x", F, "m", "RMSE of the payload's x position against the reference"),
    _c("rmse_y", F, "m", "RMSE of the payload's y position"),
    _c("rmse_z", F, "m", "RMSE of the payload's z position"),
    *(_c(f"rmse_{a}_{w}", F, "m", f"RMSE of {a} over the scenario's {w!r} window (missing: no such "
         "window, or the run did not reach its end)") for w in WINDOWS for a in "xyz"),
    _c("max_tracking_error", F, "m", "largest payload position error (Euclidean norm)"),
    _c("control_effort", F, "N^2 s", "integral of |u - u_ref|^2 dt (torques in N m)"),
    _c("max_state_violation", F, "SI (m, rad, m/s, rad/s)", "largest violation of the scenario's "
       "state bounds on the plant"),
    _c("max_input_violation", F, "N", "largest rotor-thrust violation of the applied input"),
    _c("max_input_violation_cmd", F, "N", "largest rotor-thrust violation of the commanded input"),
    _c("n_saturated_steps", I, "steps", "steps whose command lay beyond a rotor limit"),
    _c("max_rotor_speed", F, "rad/s", "largest rotor speed of the applied input"),
    _c("n_solves", I, "", "solver calls of the run (ILQR: several per step)"),
    _c("n_solve_steps", I, "steps", "steps that solved something"),
    _c("n_failures", I, "steps", "steps whose solve failed the suite's verification"),
    _c("failure_rate", F, "1", "n_failures / n_solve_steps"),
    _c("failure_statuses", S, "", "failed steps by category, \"status:count,...\""),
    _c("solve_statuses", S, "", "the solver's own statuses over the solving steps, \"status:count,...\""),
    _c("solve_time_median", F, "s", "median per-step solver time (as the solver reports it)"),
    _c("solve_time_p95", F, "s", "95th percentile of the per-step solver time"),
    _c("solve_time_max", F, "s", "largest per-step solver time"),
    _c("solve_wall_median", F, "s", "median per-step wall time of the solve calls (solver + modelling layer)"),
    _c("solve_wall_p95", F, "s", "95th percentile of the solve calls' wall time"),
    _c("solve_wall_max", F, "s", "largest wall time of a step's solve calls"),
    _c("controller_time_median", F, "s", "median wall time of a control() call"),
    _c("controller_time_max", F, "s", "largest wall time of a control() call"),
    _c("verify_time_median", F, "s", "median per-step time of the suite's own verification of the step's "
       "answers (residuals, and the derivatives an NLP answer's need): inside the controller's time"),
    _c("controller_net_median", F, "s", "median of (control() wall time - that verification): the "
       "controller's own step, as it would run without the suite's check"),
    _c("setup_time", F, "s", "controller setup (problem build, code generation) before the first step"),
    _c("overhead_median", F, "s", "median of (solve wall time - solver time): the modelling layer"),
    _c("iterations_median", F, "", "median solver iterations per step"),
    _c("primal_residual_max", F, "problem units", "largest primal residual of a step's solve"),
    _c("dual_residual_max", F, "problem units", "largest dual residual"),
    _c("duality_gap_max", F, "problem units", "largest duality gap"),
    _c("cost_error_max", F, "1 (relative)", "largest cost error against a high-accuracy reference solve"),
    _c("slack_max", F, "state units", "largest soft-constraint slack of any plan (MPC)"),
    _c("plan_violation_max", F, "state units", "largest bound violation of a planned state"),
    _c("nlp_violation_max", F, "OCP row units", "largest NLP constraint violation of an RTI iterate (nmpc_rti; its QP certifies the step)"),
    _c("n_active_median", F, "", "median number of active constraints of the plan"),
    _c("n_active_max", I, "", "largest number of active constraints of the plan"),
    _c("n_fallbacks", I, "steps", "steps that applied a fallback input"),
    _c("wall_time", F, "s", "wall time of the whole run (setup included)"),
    _c("cpu_time", F, "s (CPU)", "CPU time of the run's process, all threads"),
)

QUADS: tuple[Column, ...] = (
    _c("run_id", S, "", "the run (a row of runs.csv)"),
    _c("quad", I, "", "quadrotor index K, 1-based (the K of alpha_K ... psi_K)"),
    *(_c(f"{a}_{m}_deg", F, "deg", f"{'smallest' if m == 'min' else 'largest'} {a}_K of the run "
         f"({'cable angle' if a in ('alpha', 'beta') else 'Euler angle'})")
      for a in ANGLES for m in ("min", "max")),
)

# traces/<run_id>.npz (K control steps; K + 1 samples of the state)
TRACE: tuple[tuple[str, str, str, str], ...] = (
    ("t", "(K+1,) float64", "s", "time of each state sample"),
    ("x", "(K+1, nx) float64", "x_units", "plant state, columns named by x_names"),
    ("x_ref", "(K+1, nx) float64", "x_units", "reference state"),
    ("x_names", "(nx,) str", "", "state names: xP, dxP, yP, ..., alpha1, dalpha1, ... (problems.models)"),
    ("x_units", "(nx,) str", "", "unit of each state: m, m/s, rad, rad/s"),
    ("u_cmd", "(K, nu) float64", "u_units", "input the controller asked for, columns named by u_names"),
    ("u_applied", "(K, nu) float64", "u_units", "input the rotors delivered (after saturation, disturbances)"),
    ("u_names", "(nu,) str", "", "input names: Fz1, Mx1, My1, Mz1, Fz2, ..."),
    ("u_units", "(nu,) str", "", "unit of each input: N (thrust), N m (torques)"),
    ("controller_time", "(K,) float64", "s", "wall time of each control() call"),
    ("solve_status", "(K,) str", "", "the solver's own status of each step (\"none\": no solve)"),
    ("n_solves", "(K,) int64", "", "solver calls per step"),
    ("solve_<field>", "(K,) float64", "see field", "per-step solve statistics: solve_time, setup_time, "
     "wall_time, verify_time (s), iterations, primal_residual, dual_residual, duality_gap, cost_error, "
     "objective, verified (1/0); NaN without a solve"),
    ("info_<key>", "(K,) float64", "", "numeric per-step controller info (max_slack, n_active, fallback, ...)"),
)

QUAD_KEY = re.compile(r"^(alpha|beta|phi|theta|psi)(\d+)_(min|max)_deg$")
RUN_NAMES = tuple(c.name for c in RUNS)


def state_units(names: Iterable[str]) -> list[str]:
    """Units of the plant's state names (positions m, angles rad, their rates per second)."""
    out = []
    for n in names:  # a rate is "d" + its coordinate; no coordinate name starts with "d"
        base = n[1:] if n.startswith("d") else n
        out.append(("m" if base in ("xP", "yP", "zP") else "rad") + ("/s" if base != n else ""))
    return out


def input_units(names: Iterable[str]) -> list[str]:
    """Units of the input names: body thrust Fz in N, body torques Mx, My, Mz in N m."""
    return ["N" if n.startswith("Fz") else "N m" for n in names]


def _cell(v: Any, kind: str) -> Any:
    """One value as its kind's Python value ("" or NaN where missing)."""
    if kind == "str":
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return json.dumps(v, sort_keys=True) if isinstance(v, (dict, list, tuple)) else str(v)
    try:
        return float(v)
    except (TypeError, ValueError):  # missing, or not a number (the row file keeps what it was)
        return math.nan


def _typed(records: list[dict], columns: tuple[Column, ...], extra: Iterable[str] = ()):
    import numpy as np
    import pandas as pd

    text = pd.StringDtype("python", na_value=np.nan)  # pandas' "str", one storage on every machine
    data = {c.name: pd.Series([_cell(r.get(c.name), c.kind) for r in records],
                              dtype=text if c.kind == "str" else "float64") for c in columns}
    for k in extra:  # not in the schema: kept, with whatever dtype pandas infers
        data[k] = pd.Series([r.get(k) for r in records])
    return pd.DataFrame(data, columns=[c.name for c in columns] + list(extra))


def to_csv(df: pd.DataFrame, columns: tuple[Column, ...] = RUNS) -> bytes:
    """A typed frame as CSV text, integer columns without a decimal point."""
    ints = {c.name: "Int64" for c in columns if c.kind == "int" and c.name in df
            and (df[c.name].dropna() % 1 == 0).all()}  # (a fraction, which is a bug, stays visible)
    return df.astype(ints).to_csv(index=False).encode()


def runs_frame(rows: Iterable[dict]) -> pd.DataFrame:
    """runs.csv as a DataFrame: the ``RUNS`` columns in order with their dtypes, then any key
    the schema does not know (sorted; the suite's own rows have none, a test checks it).
    The per-quad keys (``alpha1_min_deg`` ...) go to ``quads_frame`` instead."""
    rows = list(rows)
    known = set(RUN_NAMES)
    extra = sorted({k for r in rows for k in r if k not in known and not QUAD_KEY.match(k)})
    return _typed(rows, RUNS, extra)


def quads_frame(rows: Iterable[dict]) -> pd.DataFrame:
    """quads.csv as a DataFrame: one row per (run, quad) with the ``QUADS`` columns."""
    out: dict[tuple[str, int], dict] = {}
    for r in rows:
        for k, v in r.items():
            m = QUAD_KEY.match(k)
            if m:
                rec = out.setdefault((str(r["run_id"]), int(m[2])), {"run_id": r["run_id"], "quad": int(m[2])})
                rec[f"{m[1]}_{m[3]}_deg"] = v
    return _typed([out[k] for k in sorted(out)], QUADS)


def read_table(path: str | Path, columns: tuple[Column, ...] = RUNS) -> pd.DataFrame:
    """Read runs.csv (or quads.csv with ``QUADS``) back with the schema's dtypes: an empty
    string cell is "" in a str column and missing in the others; unknown columns as pandas
    infers them."""
    import pandas as pd

    schema = {c.name: c for c in columns}
    raw = pd.read_csv(path, dtype=str, keep_default_na=False)
    records = raw.to_dict("records")
    extra = [k for k in raw.columns if k not in schema]
    df = _typed(records, columns)
    for k in extra:  # numbers where every non-empty cell is one, else the text
        num = pd.to_numeric(raw[k].where(raw[k] != ""), errors="coerce")
        df[k] = num if num.notna().sum() == (raw[k] != "").sum() else raw[k]
    return df


def markdown() -> str:
    """The schema as the Markdown of docs/outputs.md's tables (generated, never edited by hand)."""
    def table(cols) -> str:
        lines = ["| column | dtype | unit | meaning |", "| --- | --- | --- | --- |"]
        lines += [f"| `{c.name}` | {c.dtype}{' (integer)' if c.kind == 'int' else ''} | {c.unit} | {c.doc} |"
                  for c in cols]
        return "\n".join(lines)

    trace = ["| array | shape, dtype | unit | meaning |", "| --- | --- | --- | --- |"]
    trace += [f"| `{n}` | {s} | {u} | {d} |" for n, s, u, d in TRACE]
    return ("### runs.csv\n\n" + table(RUNS) + "\n\n### quads.csv\n\n" + table(QUADS)
            + "\n\n### traces/<run_id>.npz\n\n" + "\n".join(trace) + "\n")


BEGIN, END = "<!-- schema: generated by bench/schema.py -->", "<!-- end of schema -->"


def update_docs(path: str | Path) -> bool:
    """Rewrite the generated part of ``path`` (docs/outputs.md) from ``markdown()``; True if it changed."""
    from pathlib import Path

    p = Path(path)
    text = p.read_text()
    head, rest = text.split(BEGIN, 1)
    new = head + BEGIN + "\n\n" + markdown() + "\n" + END + rest.split(END, 1)[1]
    if new != text:
        p.write_text(new)
    return new != text


if __name__ == "__main__":  # python -m bench.schema docs/outputs.md
    import sys

    print("updated" if update_docs(sys.argv[1]) else "up to date", sys.argv[1])
