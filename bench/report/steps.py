"""Per-step solve-time figures: one per multi-backend problem, then the single-backend
problems gathered a few to a figure (section "Per-step solve times")."""
from __future__ import annotations

import math
import warnings

import numpy as np

from bench import plots
from bench.report.cells import _int, _is_nan, _num0, _slug
from bench.report.comparison import PROBLEM_KEYS, _comparable, _problem_title
from bench.report.drawing import _Context
from bench.report.runs import _wall, failure_fraction, rank_key
from bench.store import Store

SINGLES_PER_FIGURE = 8  # single-backend problems gathered into one per-step figure


def _run_series(store: Store, run_id: str) -> np.ndarray | None:
    """Per-step wall time of the solve calls of a run (solver time where no wall time is stored)."""
    tr = store.load_trace(run_id)
    for key in ("solve_wall_time", "solve_solve_time"):
        if tr is not None and key in tr and np.isfinite(tr[key]).any():
            return np.asarray(tr[key], float)
    return None


def _step_series(store: Store, row) -> np.ndarray | None:
    """A problem row's per-step times: a run's (``_run_series``), or for a row that folds
    repeats (``comparison.fold_repeats``) the step-by-step median over them where they ran
    the same steps (else the row's own run: the repeat that fared worst)."""
    ids = row.get("repeat_run_ids")
    if isinstance(ids, tuple) and len(ids) > 1:
        runs = [_run_series(store, i) for i in ids]
        if all(v is not None for v in runs) and len({v.size for v in runs}) == 1:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a step no repeat timed: NaN
                return np.nanmedian(np.vstack(runs), axis=0)
    return _run_series(store, row["run_id"])


def _short_title(r) -> str:
    """A run named in a few words: scenario / controller, horizon, profile and seed where
    not the defaults [backend]."""
    bits = [] if _is_nan(r.get("horizon")) else [f"N {_int(r.get('horizon'))}"]
    if not _is_nan(r.get("settings")) and r.get("settings") != "default":
        bits.append(str(r.get("settings")))
    if _num0(r.get("seed")):
        bits.append(f"seed {_int(r.get('seed'))}")
    return f"{r['scenario']} / {r['controller']}{''.join(', ' + b for b in bits)} [{r.get('backend') or 'default'}]"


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
                name = base = _short_title(r)
                while name in singles:  # problems that differ in their duration or steps only
                    name = f"{base} #{sum(k.startswith(base) for k in singles) + 1}"
                singles[name], failed[name] = v, failure_fraction(r)
    names = sorted(singles, key=lambda n: (failed[n], float(np.nanmedian(singles[n]))))
    n_figs = math.ceil(len(names) / SINGLES_PER_FIGURE)
    for i in range(0, len(names), SINGLES_PER_FIGURE):
        part = names[i:i + SINGLES_PER_FIGURE]
        n = i // SINGLES_PER_FIGURE + 1
        yield (f"Problems run by one backend ({n} of {n_figs})", {k: singles[k] for k in part}, part,
               {k: failed[k] for k in part}, f"single-backend-{n}")


def section_steps(c: _Context) -> str:
    """Per-step solve-time figures, one per multi-backend problem, then the single-backend ones."""
    md = ["## Per-step solve times\n",
          "Wall time of each control step's solve call (what the controller waits for). Left: the best-"
          "ranked series step by step (log scale), so spikes show; right: every series, ranked top to "
          "bottom by failed solves then median (box = quartiles, whiskers 5-95 %, red dot = worst step; a "
          "label in red gives the fraction of failed solves). The dashed line is the 20 ms control period. "
          f"The problems run by one backend only are gathered, {SINGLES_PER_FIGURE} to a figure. A "
          "repeated run shows the step-by-step median over its repeats.\n"]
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
