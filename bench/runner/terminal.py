"""What a sweep shows on the terminal: the progress bar with the running step, and the
plain-text table of its rows (``--verbose``)."""
from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

import numpy as np

from bench.runner.steps import STEP_REPORT_INTERVAL

if TYPE_CHECKING:
    import pandas as pd


def _progress(total: int, done: int, enabled: bool):
    """The sweep's progress bar (runs done of all, on stderr), or None."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="run", file=sys.stderr, dynamic_ncols=True,
                desc="cablebench", leave=True, mininterval=STEP_REPORT_INTERVAL)


def _run_name(spec_or_row) -> str:
    get = spec_or_row.get if isinstance(spec_or_row, dict) else lambda k: getattr(spec_or_row, k, None)
    backend = get("backend") or get("backend_requested") or ""
    return " ".join(str(v) for v in (get("scenario"), get("controller"), backend) if v)


def _show_steps(bar, running: list) -> None:
    """Postfix of the bar while runs are busy: each one's name and step k/K (``running``:
    (spec, (k, K) or None) pairs; K = 0: unknown)."""
    if bar is None or not running:
        return
    parts = []
    for spec, step in running:
        where = "" if step is None else f" step {step[0]}/{step[1]}" if step[1] else f" step {step[0]}"
        parts.append(_run_name(spec) + where)
    text = "; ".join(parts)[:90]
    if text != getattr(bar, "_cablebench_postfix", None):
        bar._cablebench_postfix = text
        bar.set_postfix_str(text)  # callers update at most a few times a second


def _tick(bar, row: dict) -> None:
    """One run done: the bar counts it and shows how it ended."""
    if bar is None:
        return
    wall = row.get("wall_time")
    took = f" in {_duration(wall)}" if isinstance(wall, (int, float)) and math.isfinite(wall) else ""
    bar._cablebench_postfix = None
    bar.set_postfix_str(f"{_run_name(row)} -> {row.get('status')}{took}"[:90], refresh=False)
    bar.update(1)


def _duration(seconds: float) -> str:
    """Seconds in a human unit: 850 ms, 12.3 s, 4 min 5 s."""
    if seconds < 1:
        return f"{1e3 * seconds:.0f} ms"
    if seconds < 60:
        return f"{seconds:.1f} s"
    return f"{int(seconds // 60)} min {seconds % 60:.0f} s"


def summary_table(df: "pd.DataFrame | None", max_rows: int = 400) -> str:
    """A plain-text table of a sweep's rows for the terminal (``--verbose``): times in ms
    (per step) and s (per run), blanks for what a run does not have, and only the columns
    some row fills."""
    if df is None or not len(df):
        return "(no runs)"
    cols = [("scenario", "scenario"), ("controller", "ctrl"), ("backend", "backend"), ("settings", "prof"),
            ("horizon", "N"), ("seed", "seed"), ("status", "status"), ("n_steps", "steps"),
            ("rmse_x", "rmse_x m"), ("rmse_y", "rmse_y m"), ("rmse_z", "rmse_z m"), ("n_failures", "failed"),
            ("solve_time_median", "solve med ms"), ("solve_time_max", "solve max ms"), ("wall_time", "run s")]
    lines = []
    for _, r in df.head(max_rows).iterrows():
        cells = []
        for c, _h in cols:
            v = r.get(c, "")
            if v is None or _nan(v):
                v = ""
            elif c.startswith("solve_time"):
                v = f"{1e3 * float(v):.3g}"
            elif c.startswith("rmse"):
                v = f"{float(v):.4f}"
            elif c == "wall_time":
                v = f"{float(v):.1f}"
            elif c in ("horizon", "seed", "n_steps", "n_failures"):
                v = str(int(float(v)))
            cells.append(str(v))
        lines.append(cells)
    keep = [i for i in range(len(cols)) if any(c[i] for c in lines)]
    heads = [cols[i][1] for i in keep]
    lines = [[c[i] for i in keep] for c in lines]
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(heads)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*heads), fmt.format(*("-" * w for w in widths))] + [fmt.format(*c).rstrip() for c in lines]
    if len(df) > max_rows:
        out.append(f"... {len(df) - max_rows} more rows in the store")
    return "\n".join(out)


def _nan(v) -> bool:
    """NaN or pandas' NA (nullable columns)."""
    if type(v).__name__ == "NAType":
        return True
    try:
        return bool(np.isnan(float(v)))
    except (TypeError, ValueError):
        return False
