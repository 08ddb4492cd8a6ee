"""The report as a document: the summary, a table of contents, then one detail section
per function of ``DETAIL_SECTIONS``, written with its figures (``write_report``)."""
from __future__ import annotations

import os
import re
import time
from pathlib import Path

from bench.report.comparison import problems, section_comparison
from bench.report.drawing import _Context, _figure_pool
from bench.report.environment import section_environment
from bench.report.failures import section_failures
from bench.report.profiles import section_profiles
from bench.report.steps import section_steps
from bench.report.summary import section_summary
from bench.report.thesis import section_thesis, thesis_tables
from bench.report.trajectories import section_trajectories
from bench.store import Store, atomic_write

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


def _text(c: _Context, run_dir) -> str:
    df = c.df
    head = [f"# cablebench report: `{Path(run_dir).name}`\n",
            f"{len(df)} runs in `{run_dir}` (table `runs.csv`, per-step traces in `traces/`); generated "
            f"{time.strftime('%Y-%m-%d %H:%M:%S')}.\n"]
    summary = section_summary(c)
    details = [f(c) for f in DETAIL_SECTIONS]
    return "\n".join(head + [summary, contents([summary] + details)] + details)
