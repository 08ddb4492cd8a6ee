"""The thesis tables: the thesis' RMSE beside the suite's, and whether each table's
ordering (or Table 5.1's constraint claim) holds; the verdicts for the summary."""
from __future__ import annotations

import re
from typing import TYPE_CHECKING

import numpy as np

from bench.report.cells import _f, _is_nan, _num0, excerpt, md_table
from bench.report.drawing import _Context
from bench.report.runs import _default_backend, _scenario, _stand_in
from bench.store import Store

if TYPE_CHECKING:
    import pandas as pd

MIN_COMMON = 2.0  # s: the shortest common stretch on which thesis orderings are compared


def canonical(df: "pd.DataFrame", scenario: str, controller: str) -> "pd.Series | None":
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


def table_run(df: "pd.DataFrame", scenario: str, controller: str) -> "tuple[pd.Series | None, str | None]":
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


def run_label(r) -> str:
    """A thesis-table run's backend, and its profile, seed and repeat where they are not the
    defaults (a store of several profiles or seeds may hold no default run for a row: the
    table says which one stands there, as a row beside another profile's is no like pair)."""
    parts = [r.get("backend") or ""]
    settings = r.get("settings")
    if isinstance(settings, str) and settings and settings != "default":
        parts.append(f"profile {settings}")
    for k in ("seed", "repeat"):
        if not _is_nan(r.get(k)) and _num0(r.get(k)) != 0:
            parts.append(f"{k} {int(_num0(r.get(k)))}")
    return ", ".join(p for p in parts if p)


def _window_rmse(trace, n: int) -> float:
    """Mean over the axes of the payload RMSE over the first n samples of a trace."""
    err = trace["x"][:n, 0:6:2] - trace["x_ref"][:n, 0:6:2]
    return float(np.mean(np.sqrt(np.mean(err**2, axis=0))))


def thesis_tables(df: "pd.DataFrame", store: Store | None = None) -> tuple[str, list[dict]]:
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
                    cells += [run_label(r), length + ("" if full else ", shortened"), r.get("status")]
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
                         + (f" ({excerpt(msg, 160)})" if msg else ""))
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


def section_thesis(c: _Context) -> str:
    """Each thesis table: the thesis' RMSE beside the suite's, and whether its ordering holds."""
    return "## Thesis tables: the thesis' RMSE (m) beside the suite's\n\n" + (c.thesis_md or "No runs.\n")
