"""The results store of a sweep: one directory, every file in it written atomically.

Layout of a store directory::

    runs.csv            the tidy table, one row per run (runs.parquet too if pyarrow is there)
    quads.csv           per-quad metrics in long form, one row per (run, quadrotor)
    rows/<run_id>.json  the same rows, one file per run: the durable record (see below)
    traces/<run_id>.npz per-step traces of each run (compressed numpy archive)
    environment.json    machine and software of the sweep (and of each Dask worker)
    sweep.json          every run spec ever asked of this directory, by run_id

Atomicity: every file is written to a temporary file in the same directory, flushed,
fsync'ed and moved over its target with ``os.replace`` (atomic on POSIX), so a reader, or a
sweep killed at any instant, sees either the old file or the new one, never half of one.
A run counts as finished once its row file exists; its trace is written before it. The
table is a view rebuilt from the row files after every run (at most every
``table_interval`` seconds, and always at the end of a sweep) and on every resume, so a kill
between two rebuilds loses nothing. The tables' columns, dtypes and units are
``bench.schema`` (documented in docs/outputs.md): the same for every system, and read back
with the same dtypes.
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from bench import schema

if TYPE_CHECKING:
    import pandas as pd

# columns that differ between two runs of the same spec (timings and where/when it ran)
TIMING_COLUMNS = ("solve_time_median", "solve_time_p95", "solve_time_max", "setup_time", "overhead_median",
                  "solve_wall_median", "solve_wall_p95", "solve_wall_max",
                  "controller_time_median", "controller_time_max", "verify_time_median", "controller_net_median",
                  "wall_time", "cpu_time", "started_at",
                  "host", "pid")


def atomic_write(path: str | os.PathLike, data: bytes | str | Callable[[Any], None]) -> Path:
    """Write ``data`` (bytes, text, or a callable given the open binary file) to ``path``
    through a temporary file and ``os.replace``; on any failure the target is untouched and
    the temporary file removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(data):
                data(f)
            else:
                f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON atomically (numpy values as plain numbers and lists)."""
    return atomic_write(path, json.dumps(_jsonable(obj), indent=1, sort_keys=False, allow_nan=True) + "\n")


def read_json(path: str | os.PathLike, default: Any = None) -> Any:
    """The JSON document in ``path``, or ``default`` if there is no such file."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return default


class Store:
    """A results directory (created on first write)."""

    TABLE = "runs.csv"
    QUADS = "quads.csv"

    def __init__(self, root: str | os.PathLike, *, table_interval: float = 2.0) -> None:
        self.root = Path(root)
        self.rows_dir = self.root / "rows"
        self.traces_dir = self.root / "traces"
        self.table_interval = table_interval
        self._rows: dict[str, dict] | None = None
        self._last_table = 0.0
        self.breaker = None  # set by bench.runner.run_sweep

    # ---- reading -------------------------------------------------------------------------
    def rows(self, reload: bool = False) -> dict[str, dict]:
        """run_id -> row of every finished run (re-read from disk on first use / reload)."""
        if self._rows is None or reload:
            rows: dict[str, dict] = {}
            if self.rows_dir.is_dir():
                for p in sorted(self.rows_dir.glob("*.json")):
                    try:
                        row = read_json(p)
                    except (json.JSONDecodeError, OSError):  # cannot happen with atomic writes; be safe
                        continue
                    if isinstance(row, dict) and "run_id" in row:
                        rows[row["run_id"]] = row
            elif (self.root / self.TABLE).is_file():  # a store shipped as its tables alone
                rows = {str(r["run_id"]): r for r in schema.read_table(self.root / self.TABLE).to_dict("records")}
                if (self.root / self.QUADS).is_file():  # back to the rows' per-quad keys
                    for q in schema.read_table(self.root / self.QUADS, schema.QUADS).to_dict("records"):
                        row = rows.get(str(q.pop("run_id")), {})
                        k = int(q.pop("quad"))
                        row.update({n.replace("_", f"{k}_", 1): v for n, v in q.items()})
            self._rows = rows
        return self._rows

    def done_ids(self, statuses: set[str] | None = None) -> set[str]:
        """The run_ids of the finished runs (with one of ``statuses``, if given)."""
        return {rid for rid, r in self.rows().items() if statuses is None or r.get("status") in statuses}

    def table(self, reload: bool = False) -> pd.DataFrame:
        """The tidy table (runs.csv) as a DataFrame, one row per run in the order the runs
        started, with ``bench.schema.RUNS``' columns and dtypes."""
        df = schema.runs_frame(self.rows(reload).values())
        return df.sort_values("started_at", kind="stable").reset_index(drop=True)

    def quads(self, reload: bool = False) -> pd.DataFrame:
        """The per-quad metrics (quads.csv): one row per (run, quad), ``bench.schema.QUADS``."""
        return schema.quads_frame(self.rows(reload).values())

    def load_trace(self, run_id: str) -> dict[str, np.ndarray] | None:
        """The arrays of one run's trace (traces/<run_id>.npz), or None if it has none."""
        p = self.traces_dir / f"{run_id}.npz"
        if not p.is_file():
            return None
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    def environment(self) -> dict:
        """environment.json ({} if missing): the machine and packages the sweep ran on."""
        return read_json(self.root / "environment.json", {}) or {}

    def specs(self) -> dict[str, dict]:
        """run_id -> run spec (as a dict) of every run asked for, from sweep.json."""
        return (read_json(self.root / "sweep.json", {}) or {}).get("specs", {})

    # ---- writing -------------------------------------------------------------------------
    def add(self, row: dict, trace: dict[str, np.ndarray] | None = None) -> None:
        """Record one finished run: trace first, then its row (the commit point)."""
        rid = row["run_id"]
        if trace is not None:
            arrays = {k: np.asarray(v) for k, v in trace.items()}
            atomic_write(self.traces_dir / f"{rid}.npz", lambda f: np.savez_compressed(f, **arrays))
        row = _jsonable(row)
        write_json(self.rows_dir / f"{rid}.json", row)
        self.rows()[rid] = row
        if time.monotonic() - self._last_table >= self.table_interval:
            self.write_table()

    def write_table(self) -> Path:
        """Rewrite runs.csv from rows/*.json, the source of truth: re-read from disk, so that
        several processes sweeping into one store each write the union of all their rows."""
        df = self.table(reload=True)
        quads = self.quads()
        atomic_write(self.root / self.QUADS, lambda f: f.write(schema.to_csv(quads, schema.QUADS)))
        path = atomic_write(self.root / self.TABLE, lambda f: f.write(schema.to_csv(df)))
        try:
            import pyarrow  # noqa: F401  (optional: no heavy dependency is added for this)
        except ImportError:
            pass
        else:
            atomic_write(self.root / "runs.parquet", lambda f: df.astype({c: str for c in df.columns
                                                                          if df[c].dtype == object}).to_parquet(f))
        self._last_table = time.monotonic()
        return path

    def add_specs(self, specs: list[dict]) -> None:
        """Merge run specs into sweep.json (keyed by run_id, first-asked order kept)."""
        doc = read_json(self.root / "sweep.json", {}) or {}
        known = doc.get("specs", {})
        for s in specs:
            known.setdefault(s["run_id"], s)
        doc["specs"] = known
        write_json(self.root / "sweep.json", doc)

    def write_environment(self, env: dict, *, executor: str, workers: dict | None = None) -> None:
        """Write environment.json: this sweep's client and workers, the earlier clients kept
        as a short history (so a store filled on several machines says so)."""
        doc = self.environment()
        history = doc.get("history", [])
        if doc.get("client"):
            c = doc["client"]
            history.append({k: c.get(k) for k in ("captured_at", "host", "cpu_model", "cpu_count")}
                           | {"executor": doc.get("executor")})
        write_json(self.root / "environment.json",
                   {"client": env, "executor": executor, "workers": workers or {}, "history": history[-20:]})

