"""The results store: atomic writes, rows as the durable record, the table as a view."""
from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from bench import store as store_mod
from bench.store import Store, atomic_write


def _leftovers(d):
    return [p for p in os.listdir(d) if p.endswith(".tmp")]


def test_atomic_write_replaces_whole_file(tmp_path):
    p = tmp_path / "f.txt"
    atomic_write(p, "old")
    atomic_write(p, b"new contents")
    assert p.read_bytes() == b"new contents"
    assert not _leftovers(tmp_path)


def test_failing_writer_leaves_target_untouched(tmp_path):
    p = tmp_path / "f.txt"
    atomic_write(p, "intact")

    def half(f):
        f.write(b"half a fi")
        raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError):
        atomic_write(p, half)
    assert p.read_text() == "intact"
    assert not _leftovers(tmp_path)


def test_failing_replace_leaves_target_untouched(tmp_path, monkeypatch):
    p = tmp_path / "runs.csv"
    atomic_write(p, "a,b\n1,2\n")

    def boom(src, dst):
        raise OSError("disk gone")

    monkeypatch.setattr(store_mod.os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write(p, "a,b\n3,4\n")
    monkeypatch.undo()
    assert pd.read_csv(p).to_dict("records") == [{"a": 1, "b": 2}]
    assert not _leftovers(tmp_path)


def _row(rid, **kw):
    return {"run_id": rid, "scenario": "s", "controller": "c", "status": "completed", "rmse_x": 0.1,
            "started_at": float(len(rid)), **kw}


def test_rows_are_the_record_and_the_table_a_view(tmp_path):
    st = Store(tmp_path, table_interval=0.0)
    st.add(_row("a1"), {"x": np.arange(6.0).reshape(3, 2), "solve_status": np.array(["optimal"] * 3)})
    st.add(_row("b22", extra_metric=3.0))
    df = pd.read_csv(tmp_path / "runs.csv")
    assert list(df["run_id"]) == ["a1", "b22"]
    assert "extra_metric" in df.columns  # a key the schema does not know follows its columns, kept
    # a reader in another process sees the same rows; the table can be rebuilt from them
    (tmp_path / "runs.csv").write_text("run_id,scen")  # even a damaged table is only a view
    again = Store(tmp_path)
    assert again.done_ids() == {"a1", "b22"}
    again.write_table()
    assert len(pd.read_csv(tmp_path / "runs.csv")) == 2
    tr = again.load_trace("a1")
    assert tr["x"].shape == (3, 2) and list(tr["solve_status"]) == ["optimal"] * 3
    assert json.loads((tmp_path / "rows" / "a1.json").read_text())["rmse_x"] == 0.1


def test_two_writers_into_one_store_keep_every_row(tmp_path):
    """Two sweeps (two processes) writing into one --out: each one's table holds both's rows."""
    first, second = Store(tmp_path, table_interval=0.0), Store(tmp_path, table_interval=0.0)
    first.rows(), second.rows()  # both loaded the (empty) store before either wrote
    first.add(_row("a1"))
    second.add(_row("b22"))
    assert sorted(pd.read_csv(tmp_path / "runs.csv")["run_id"]) == ["a1", "b22"]
    first.add(_row("c333"))
    assert sorted(pd.read_csv(tmp_path / "runs.csv")["run_id"]) == ["a1", "b22", "c333"]


def test_nan_and_numpy_values_survive(tmp_path):
    st = Store(tmp_path)
    st.add(_row("n1", rmse_y=float("nan"), n=np.int64(3), v=np.float32(0.5)))
    r = Store(tmp_path).rows()["n1"]
    assert np.isnan(r["rmse_y"]) and r["n"] == 3 and r["v"] == 0.5
