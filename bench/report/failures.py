"""The "Failures" section: every run that did not complete or had failed solves."""
from __future__ import annotations

from bench.report.cells import _int, _is_nan, excerpt, md_table
from bench.report.drawing import _Context
from bench.report.runs import succeeded


def section_failures(c: _Context) -> str:
    """Every run that did not complete or had failed solves, with its message."""
    md = ["## Failures\n"]
    bad = c.df[[not succeeded(r) for _, r in c.df.iterrows()]] if len(c.df) else c.df
    if not len(bad):
        return "\n".join(md + ["None: every run completed and every solve succeeded.\n"])
    # seed and repeat where the store varies them, so that no two rows read alike
    axes = [k for k in ("seed", "repeat") if k in c.df and c.df[k].nunique(dropna=False) > 1]
    rows = [[r["run_id"], r["scenario"], r["controller"], r.get("backend") or "", r.get("settings"),
             *[_int(r.get(k)) for k in axes], r.get("status"), _int(r.get("n_failures")),
             r.get("failure_statuses") if not _is_nan(r.get("failure_statuses")) else "",
             excerpt(r.get("message") if not _is_nan(r.get("message")) else "", 160)]
            for _, r in bad.iterrows()]
    md.append(f"{len(bad)} of {len(c.df)} runs did not complete or had failed solves.\n")
    md.append(md_table(["run_id", "scenario", "controller", "backend", "profile", *axes, "status", "failed solves",
                        "solve statuses", "message"], rows))
    return "\n".join(md) + "\n"
