"""The summary, first in the report: the best backends per controller, the thesis
verdicts, and what failed."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from bench.report.cells import _is_nan, _ms, excerpt, md_table
from bench.report.comparison import _comparable, backend_kind, base_backend
from bench.report.drawing import _Context
from bench.report.runs import ACCURACY_FLOOR, _wall, accuracy, failure_fraction, succeeded
from bench.report.thesis import thesis_verdicts

if TYPE_CHECKING:
    import pandas as pd


def best_backends(groups: "list[pd.DataFrame]") -> dict[str, dict]:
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
            ranked.append({"backend": b, "kind": backend_kind(b), "runs": sum(_runs(r) for r in rows),
                           "failed": float(np.mean([failure_fraction(r) for r in rows])),
                           "median": _finite_stat(med, np.median), "worst": _finite_stat(worst, np.max),
                           "accuracy": _finite_stat(acc, np.max)})
        ranked.sort(key=lambda e: (e["failed"], *(v if np.isfinite(v) else math.inf
                                                  for v in (e["median"], e["worst"], e["accuracy"])), e["backend"]))
        out[ctrl] = {"ranked": ranked, "problems": len(use), "compared": bool(multi),
                     "runs": sum(_runs(r) for g in use for _, r in g.iterrows())}
    return out


def _runs(row) -> int:
    """The runs a problem's row stands for (its repeats, ``comparison.fold_repeats``)."""
    n = row.get("repeats")
    return 1 if _is_nan(n) else int(n)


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


def _failed_line(status: str, rows) -> str:
    """One status' failing runs: count, grouped by controller and backend, one message."""
    by_ctrl: dict[str, list[str]] = {}
    for r in rows:
        by_ctrl.setdefault(r["controller"], []).append(r.get("backend") or "default")
    parts = []
    for ctrl, bs in sorted(by_ctrl.items(), key=lambda kv: -len(kv[1])):
        names = ", ".join(dict.fromkeys(bs[:3])) + (f", +{len(bs) - 3}" if len(bs) > 3 else "")
        parts.append(f"{ctrl} {len(bs)} ({names})")
    who = "; ".join(parts)
    msg = next((str(r.get("message")) for r in rows if not _is_nan(r.get("message")) and r.get("message")), "")
    msg = f" (e.g. \"{excerpt(msg, 110)}\")" if msg else ""
    return f"- **{status}** ({len(rows)}): {who}{msg}"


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
            n_b = len({base_backend(e["backend"]) for e in b["ranked"]})
            setups = "" if n_b == len(b["ranked"]) else f" ({len(b['ranked'])} set-ups)"
            basis = (f"{n_b} backends{setups}, {b['runs']} runs on {b['problems']} problem"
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
