"""The subcommands on a results directory: `cablebench report` (Markdown with figures),
`check` (against the stored baselines) and `export` (its QP instances as a test set).
"""
from __future__ import annotations

import argparse
import shlex
import shutil
from pathlib import Path

from .common import RUNS_DIR, UsageError, _check_store, _check_writable, repo_results


def _latest_run_dir() -> Path | None:
    if not RUNS_DIR.is_dir():
        return None
    dirs = [d for d in RUNS_DIR.iterdir() if d.is_dir() and ((d / "rows").is_dir() or (d / "runs.csv").is_file())]
    return max(dirs, key=lambda d: d.stat().st_mtime) if dirs else None


def cmd_report(args: argparse.Namespace) -> int:
    """``cablebench report``: write the Markdown report of a store (default: the latest run)."""
    run_dir = Path(args.dir) if args.dir else _latest_run_dir()
    if run_dir is None:
        raise UsageError(f"DIR (none given): no results directory under {RUNS_DIR}; run `cablebench run` first "
                         "or pass DIR")
    _check_store("DIR", run_dir)
    out = Path(args.out) if args.out else run_dir / "report"
    _check_writable("--out", out)
    from bench.report import write_report

    path = write_report(run_dir, out=out, max_figures=args.max_figures)
    print(f"report: {path}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """``cablebench check``: compare a run with the baseline (exit code 0 when it matches),
    or replace the baseline with it (``--update``)."""
    from bench.check import DEFAULT_BASELINE, CheckUsageError, check_run, update_baseline

    run_dir = Path(args.dir) if args.dir else RUNS_DIR / "baseline"
    baseline = Path(args.baseline) if args.baseline else repo_results() / "baselines" / DEFAULT_BASELINE
    _check_store("DIR", run_dir, f"; make one with `cablebench run --suite baseline --out {run_dir}`")
    if args.update:
        _check_writable("--baseline", baseline, file=True)
        n = update_baseline(run_dir, baseline)
        print(f"baseline updated: {baseline} ({n} runs)")
        return 0
    if not baseline.is_file():
        raise UsageError(f"--baseline {baseline}: no such file; accepted: a baseline CSV (create one with "
                         f"`cablebench check {run_dir} --update --baseline {baseline}`)")
    try:
        report = check_run(run_dir, baseline)
    except CheckUsageError as exc:
        raise UsageError(str(exc)) from exc
    print(report.text())
    return report.exit_code


def cmd_export(args: argparse.Namespace) -> int:
    """``cablebench export``: write the QPs of a run directory, or of replayed scenarios, to OUT."""
    from solvers.types import PROFILES

    if args.out is None:  # `export OUT --scenario ...`: the one positional is the output
        if args.source is None:
            raise UsageError("OUT (none given): give RUN_DIR OUT, or OUT --scenario NAME")
        if not args.scenario:
            raise UsageError(f"RUN_DIR {args.source}: a run directory needs an output directory too; "
                             "accepted: RUN_DIR OUT, or OUT --scenario NAME")
        source, out = None, Path(args.source)
    else:
        source, out = Path(args.source), Path(args.out)
        for flag, given in (("--scenario", args.scenario), ("--controller", args.controller),
                            ("--backend", args.backend)):
            if given:
                raise UsageError(f"{flag} {','.join(given)}: replays scenarios instead of a run directory; "
                                 f"accepted: RUN_DIR OUT, or OUT {flag} ... (not both)")
    if args.settings not in PROFILES:
        raise UsageError(f"--settings {args.settings}: unknown accuracy profile; accepted: {', '.join(PROFILES)}")
    if args.qpbenchmark is not None:
        words = shlex.split(args.qpbenchmark)
        if not words or shutil.which(words[0]) is None:
            raise UsageError(f"--qpbenchmark {args.qpbenchmark}: no such executable on PATH; accepted: the "
                             "qpbenchmark command (pip install qpbenchmark)")
    if source is not None:
        _check_store("RUN_DIR", source)
    else:
        from bench.suites import build_specs

        build_specs(None, scenario=args.scenario, controller=args.controller, backend=args.backend,
                    n_steps=args.steps)  # SpecError for a bad name, before anything is written
    _check_writable("OUT", out)
    from bench.export import export

    summary = export(out, run_dir=source, scenario=args.scenario, controller=args.controller,
                     backend=args.backend, n_steps=args.steps, every=args.every, per_run=args.per_run,
                     max_runs=args.max_runs, compare=args.compare, profile=args.settings,
                     qpbenchmark=args.qpbenchmark, classes=not args.no_classes)
    print(summary)
    return 0
