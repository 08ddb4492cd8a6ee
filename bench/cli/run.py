"""`cablebench run`: the sweep of a suite or a selection, and what it prints (a single run's
view, or the sweep's summary).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from .common import RUNS_DIR, UsageError, _check_writable

if TYPE_CHECKING:
    import pandas as pd


def _options(pairs: list[tuple[str, object]] | None) -> dict:
    out: dict = {}
    for key, value in pairs or []:
        if key in out:
            raise UsageError(f"--option {key}={value!r}: {key!r} is given twice ({key}={out[key]!r} before); "
                             "give it once")
        out[key] = value
    return out


def _flat(lists) -> list | None:
    return [v for part in lists for v in part] if lists else None


def _specs(args):
    from bench.runner import load_plugins
    from bench.suites import build_specs

    try:  # plugins register backends: load them before --backend is validated
        load_plugins()
    except RuntimeError as exc:
        raise UsageError(f"{exc}; fix or unset the variable") from exc

    return build_specs(args.suite, scenario=args.scenario, controller=args.controller, backend=args.backend,
                       settings=args.settings, horizon=_flat(args.horizon), seeds=_flat(args.seed),
                       repeats=args.repeats, n_steps=args.steps, duration=args.duration, substeps=args.substeps,
                       options=_options(args.option))


def _default_out(args) -> Path:
    if args.suite or not (args.scenario or args.controller):
        return RUNS_DIR / (args.suite or "default")
    return RUNS_DIR / "adhoc"


def _cell(v, fmt: str = "7.4f") -> str:
    """A number formatted, or "n/a" (an error row has no RMSE)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return "n/a".rjust(7)
    return format(f, fmt) if math.isfinite(f) else "n/a".rjust(7)


SINGLE_SKIP = ("message_full", "spec", "run_id", "pid", "backend_requested")


def _human(key: str, v) -> str | None:
    """A row's value in a human unit (ms per step, s per run, m, deg, a date), or None when
    it means nothing (NaN, empty)."""
    import time

    if v is None or (isinstance(v, str) and not v.strip()) or type(v).__name__ == "NAType":
        return None
    if isinstance(v, str):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not math.isfinite(f):
        return None
    if key == "started_at":
        return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(f))
    if key in ("wall_time", "cpu_time", "time_limit", "duration"):
        return f"{f:.3g} s"
    if "time" in key or key.startswith(("solve_wall", "overhead")):
        return f"{1e3 * f:.3g} ms"
    if key.startswith(("rmse", "max_tracking")):
        return f"{f:.4f} m"
    if key.endswith("_deg"):
        return f"{f:.2f} deg"
    if "residual" in key or "gap" in key or "error" in key or "violation" in key or "slack" in key:
        return f"{f:.2e}"
    if float(f).is_integer() and abs(f) < 1e12:
        return str(int(f))
    return f"{f:.4g}"


def _print_single(row: dict) -> None:
    """A single run's view: the fields that mean something for it, in human units (each
    quad's angle ranges on one line), and the thesis' numbers beside the RMSE."""
    import re

    from bench.suites import controllers, scenarios

    angles: dict[str, list[str]] = {}
    lines = []
    for k, v in row.items():
        text = _human(k, v)
        if k in SINGLE_SKIP or text is None or k.endswith("_max_deg"):
            continue
        m = re.fullmatch(r"([a-z]+)(\d+)_min_deg", k)
        if m:
            hi = _human(k.replace("_min_", "_max_"), row.get(k.replace("_min_", "_max_")))
            angles.setdefault(m.group(2), []).append(f"{m.group(1)} {float(v):.2f}..{hi or '?'}")
            continue
        lines.append((k, text))
    lines += [(f"quad {q} angles", ", ".join(parts)) for q, parts in angles.items()]
    width = max(len(k) for k, _ in lines)
    for k, text in lines:
        print(f"  {k:<{width}}  {text}")
    sc = scenarios().get(row.get("scenario"))
    ctrl = row.get("controller")
    # the thesis' row this run fills: its controller's, or the one it stands in for
    # (Controller.table_stand_in: nmpc_rti in Table 5.2's nmpc row), as the report's tables
    row_of = next((c for c, ctl in controllers().items() if getattr(ctl, "table_stand_in", None) == ctrl
                   and c in (sc.thesis or {})), ctrl) if sc else ctrl
    thesis = (sc.thesis or {}).get(row_of) if sc else None
    if thesis:
        ours = [row.get(f"rmse_{a}") for a in "xyz"]
        print(f"\n  Table {sc.table} RMSE (m)      x        y        z")
        print(f"  thesis{'' if row_of == ctrl else f' ({row_of})':<10}" + "  ".join(_cell(v) for v in thesis))
        print("  cablebench      " + "  ".join(_cell(v) for v in ours)
              + f"   ({row.get('n_steps')} of {row.get('n_steps_planned')} steps)")
    if row.get("message_full") and row.get("status") != "completed":
        print("\n" + str(row["message_full"]))


def _axis(v) -> str:
    """A sweep axis' value as the command line spells it (3, not 3.0)."""
    try:
        f = float(v)
        return str(int(f)) if f.is_integer() else str(v)
    except (TypeError, ValueError):
        return str(v)


def _failed_solves(r) -> bool:
    try:
        return r.get("status") == "completed" and float(r.get("n_failures") or 0) > 0
    except (TypeError, ValueError):
        return False


def sweep_summary(df: "pd.DataFrame", store: Path, *, n_slowest: int = 5, n_failing: int = 10) -> str:
    """The end of a sweep in a few lines: runs by status, the slowest runs, the failing runs
    with their message, and where the store is (the full table: ``--verbose``)."""
    from bench.report.cells import excerpt
    from bench.runner.terminal import _duration

    if not len(df):
        return "(no runs)"
    counts = df["status"].value_counts().to_dict()
    n_fs = sum(_failed_solves(r) for _, r in df.iterrows())
    out = ["statuses: " + ", ".join(f"{s} {n}" + (f" ({n_fs} with failed solves)" if s == "completed" and n_fs else "")
                                    for s, n in sorted(counts.items(), key=lambda kv: (kv[0] != "completed", -kv[1])))]
    # what tells runs apart: the three names, and any of the sweep's other axes that vary in it
    varying = [k for k in ("settings", "horizon", "seed", "repeat") if k in df and df[k].nunique(dropna=False) > 1]
    name = lambda r: " ".join([str(r.get(k)) for k in ("scenario", "controller", "backend") if r.get(k)]  # noqa: E731
                              + [f"{k}={_axis(r.get(k))}" for k in varying])
    if "wall_time" in df and len(df) > 1:
        out.append("slowest runs:")
        for _, r in df.sort_values("wall_time", ascending=False, na_position="last").head(n_slowest).iterrows():
            wall = r.get("wall_time")
            if _human("wall_time", wall) is not None:
                out.append(f"  {_duration(float(wall)):>10}  {name(r)} ({r.get('status')})")
    # runs that did not complete first (errors, timeouts, divergences), then completed runs
    # with failed solves; the sweep's order within each
    bad = [r for _, r in df.iterrows() if r.get("status") != "completed"] + \
        [r for _, r in df.iterrows() if _failed_solves(r)]
    if bad:
        out.append(f"failing runs ({len(bad)}" + (f"; the first {n_failing}" if len(bad) > n_failing else "") + "):")
        for r in bad[:n_failing]:
            what = (f"{int(float(r.get('n_failures')))} failed solves ({r.get('failure_statuses')})"
                    if r.get("status") == "completed" else excerpt(r.get("message") or "", 100))
            out.append(f"  {r.get('status'):<9} {name(r)}: {what}")
    out.append(f"full table: --verbose; report: cablebench report {store}")
    return "\n".join(out)


def cmd_run(args: argparse.Namespace) -> int:
    """``cablebench run``: run the selected sweep into a store and print its summary."""
    import dataclasses

    specs = _specs(args)  # SpecError (main prints it) for any bad selection, before anything runs
    if not specs:
        raise UsageError("the selection is empty: nothing registered matches --suite/--scenario/--controller")
    out = Path(args.out) if args.out else _default_out(args)
    _check_writable("--out", out)
    from bench.runner import run_sweep, summary_table
    from bench.runner.terminal import _duration
    from bench.suites import skip_after_timeouts

    if args.time_limit is not None:  # overrides the suites' per-run limits; 0: none
        specs = [dataclasses.replace(s, time_limit=args.time_limit or None) for s in specs]
    limits = sorted({s.time_limit for s in specs if s.time_limit is not None})
    # every run in a worker process unless asked not to: a crashing backend never ends a sweep
    isolate = args.isolate if args.isolate is not None else True
    named = args.suite or (None if (args.scenario or args.controller) else "default")
    skip_after = args.skip_after_timeouts if args.skip_after_timeouts is not None else skip_after_timeouts(named)
    note = (lambda *a, **k: None) if args.quiet else print
    note(f"cablebench run: {len(specs)} runs -> {out} (executor {args.executor}"
          + (" in an isolated worker process" if isolate and args.executor == "serial" else "")
          + (" in this process: a crash ends the sweep" if not isolate and args.executor == "serial" else "")
          + (f", time limit {' / '.join(f'{v:g}' for v in limits)} s per run" if limits else "") + ")",
          file=sys.stderr)
    res = run_sweep(specs, out, executor=args.executor, workers=args.workers, scheduler=args.scheduler,
                    time_limit=None, progress=not args.quiet, rerun=args.rerun, rerun_failed=args.rerun_failed,
                    keep_traces=not args.no_traces, isolate=isolate, skip_after_timeouts=skip_after or None)
    df = res.table()
    if args.quiet:  # only the errors, then the final line
        for _, r in df.iterrows():
            if r.get("status") in ("error", "crashed"):
                print(f"{r.get('status')}: {r.get('scenario')} {r.get('controller')} {r.get('backend') or ''}: "
                      f"{r.get('message')}", file=sys.stderr)
    elif len(specs) == 1 and len(df):
        _print_single(df.iloc[0].to_dict())
    else:
        if args.verbose:
            print(summary_table(df) + "\n")
        print(sweep_summary(df, out))
    counts = df["status"].value_counts().to_dict() if len(df) else {}
    print(f"{'' if args.quiet else chr(10)}{res.n_run} runs made, {res.n_skipped} already in the store; statuses "
          + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))
          + f"; wall time {_duration(res.wall_time)}; store {out}/{res.store.TABLE}")
    if args.report:
        from bench.report import write_report

        path = write_report(out)
        print(f"report: {path}")
    return 0
