"""Dolan-More performance profiles and shifted geometric means per backend, QP/LQ and NLP
backends apart (section "Performance profiles and shifted geometric means")."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable, Iterable

import numpy as np

from bench import plots
from bench.report.cells import _ms, md_table
from bench.report.comparison import KIND_GROUPS, _comparable, _of_kinds, family
from bench.report.drawing import _Context
from bench.report.runs import ACCURACY_FLOOR, _wall, accuracy, failure_fraction, succeeded

if TYPE_CHECKING:
    import pandas as pd

SHIFT = 1e-3  # s, shift of the shifted geometric means of times (see ``bench.report``)
FAIL_FACTOR = 10.0


def shifted_geomean(values: Iterable[float], shift: float = SHIFT) -> float:
    """exp(mean(log(v + shift))) - shift over the finite values (NaN if there are none)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not len(v):
        return float("nan")
    return float(np.exp(np.mean(np.log(np.maximum(v, 0.0) + shift))) - shift)


def profile_ratios(groups: "list[pd.DataFrame]", metric: Callable[["pd.Series"], float], kinds: set[str] | None = None) -> dict[str, np.ndarray]:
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


def sgm_data(groups: "list[pd.DataFrame]", dt: float = 0.02, kinds: set[str] | None = None) -> list[dict]:
    """Per backend (of ``kinds``), ranked like every ranking: the shifted geometric mean of
    each of ``SGM_METRICS`` over the problems it ran with another backend of those kinds
    (a failed run counts at the penalty of ``bench.report``'s docstring), its success rate, mean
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


def sgm_table(groups: "list[pd.DataFrame]", dt: float = 0.02, kinds: set[str] | None = None) -> tuple[str, dict[str, float]]:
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


PROFILE_METRICS = (("wall", lambda r: _wall(r, "median"), "median per-step wall time of the solve call"),
                   ("worst", lambda r: _wall(r, "max"), "worst-step wall time of the solve call"),
                   ("accuracy", accuracy, f"worst KKT residual (max of primal, dual, gap; floor {ACCURACY_FLOOR:g})"))


def section_profiles(c: _Context) -> str:
    """Dolan-More profiles and shifted geometric means, QP/LQ and NLP backends apart."""
    md = ["## Performance profiles and shifted geometric means\n",
          "A *problem* is one closed-loop task (scenario, controller, profile, horizon, duration, steps, "
          "seed) run by two or more backends of one kind; a repeated run counts once, with its times the "
          "medians over its repeats. QP and LQ backends (which solve the same "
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
                           title=f"{label} backends: performance profile of the {what} "
                                 f"({len(gs)} problem{'s' if len(gs) > 1 else ''})",
                           xlabel=f"within this factor of the best {name}")
                md.append(f"![profile {name} {tag}](fig/{p.name})\n")
    if not any_kind:
        md.append("No problem was run by two or more backends of one kind.\n")
    return "\n".join(md)
