"""The store's schema (bench/schema.py): the same columns and dtypes for every system, read
back as written, documented in docs/outputs.md; traces name their states and inputs;
environment.json records the commit and the CPU."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench import schema
from bench.runner import execute_run, failed_row, run_sweep
from bench.store import Store
from bench.suites import RunSpec, scenarios

REPO = Path(__file__).resolve().parents[2]
ONE = RunSpec("t4.2-three-doors", "lqr", n_steps=4)  # one quad, no backend, no horizon
TWO = RunSpec("t5.2-spiral", "lmpc", backend="piqp", horizon=5, n_steps=3, options=(("N", 5),))  # windows


@pytest.fixture(scope="module")
def results():
    return {s.run_id: execute_run(s) for s in (ONE, TWO)}


def _store(path, results, specs) -> Store:
    st = Store(path, table_interval=0.0)
    for s in specs:
        st.add(results[s.run_id]["row"], results[s.run_id]["trace"])
    st.add(failed_row(RunSpec("t4.3-eight", "lmpc", backend="osqp", seed=7), "crashed", "killed"))
    st.write_table()
    return st


def test_one_and_two_quad_stores_have_the_same_columns_and_dtypes(tmp_path, results):
    one = _store(tmp_path / "one", results, [ONE])
    two = _store(tmp_path / "two", results, [TWO])
    both = _store(tmp_path / "both", results, [ONE, TWO])
    frames = [schema.read_table(st.root / "runs.csv") for st in (one, two, both)]
    for st, df in zip((one, two, both), frames):
        assert list(df.columns) == list(schema.RUN_NAMES)  # the suite's rows carry no unknown key
        assert df.dtypes.equals(st.table().dtypes)  # read back as written
        assert df.dtypes.equals(frames[0].dtypes)  # whatever the system
        assert (pd.read_csv(st.root / "runs.csv").columns == df.columns).all()
    df = frames[2].set_index("run_id")
    assert df["horizon"].dtype == np.float64 and df.loc[TWO.run_id, "horizon"] == 5
    assert np.isnan(df.loc[ONE.run_id, "horizon"])
    assert df["options"].dtype == "str" and df.loc[ONE.run_id, "options"] == ""
    assert df.loc[TWO.run_id, "options"] == '{"N": 5}'
    assert df.loc[ONE.run_id, "rmse_x_converged"] != df.loc[ONE.run_id, "rmse_x_converged"]  # NaN: no window
    text = (both.root / "runs.csv").read_text()
    assert ",5,0,0," in text  # integer columns are written as integers (horizon, seed, repeat)


def test_per_quad_metrics_are_long_form_and_come_back(tmp_path, results):
    st = _store(tmp_path, results, [ONE, TWO])
    quads = schema.read_table(tmp_path / "quads.csv", schema.QUADS)
    assert list(quads.columns) == [c.name for c in schema.QUADS]
    assert quads.groupby("run_id").size().to_dict() == {ONE.run_id: 1, TWO.run_id: 2}
    two = quads[quads["run_id"] == TWO.run_id].set_index("quad")
    assert two.loc[2, "beta_min_deg"] == pytest.approx(-45.0)  # chapter 5's second cable
    shutil.rmtree(tmp_path / "rows")  # a store shipped as its tables alone
    row = Store(tmp_path).rows()[TWO.run_id]
    assert row["beta2_min_deg"] == pytest.approx(results[TWO.run_id]["row"]["beta2_min_deg"])
    assert row["horizon"] == 5 and row["status"] == "completed"


def test_every_key_the_suite_writes_is_in_the_schema(results):
    rows = [r["row"] for r in results.values()]
    rows.append(failed_row(ONE, "timeout", "x", time_limit=1.0, wall_time=2.0))
    unknown = {k for r in rows for k in r if k not in schema.RUN_NAMES and not schema.QUAD_KEY.match(k)}
    assert not unknown, f"add these row keys to bench/schema.py RUNS (and docs/outputs.md): {sorted(unknown)}"


def test_the_window_columns_are_the_registered_scenarios_windows():
    names = {w[0] for sc in scenarios().values() for w in sc.rmse_windows}
    assert names == set(schema.WINDOWS)


def test_docs_table_is_the_schema(tmp_path):
    doc = (REPO / "docs" / "outputs.md").read_text()
    part = doc.split(schema.BEGIN, 1)[1].split(schema.END, 1)[0]
    assert part.strip() == schema.markdown().strip(), "run: python -m bench.schema docs/outputs.md"
    for c in schema.RUNS + schema.QUADS:
        assert c.unit or c.kind == "str" or c.name in {"seed", "repeat", "substeps", "pid", "iterations_median",
                                                       "n_solves", "n_active_median", "n_active_max", "quad"}, c


def test_traces_name_their_states_and_inputs(results):
    tr = results[TWO.run_id]["trace"]
    assert tr["x"].shape[1] == len(tr["x_names"]) == len(tr["x_units"]) == 26
    assert tr["u_cmd"].shape[1] == len(tr["u_names"]) == len(tr["u_units"]) == 8
    units = dict(zip(tr["x_names"], tr["x_units"]))
    assert units["zP"] == "m" and units["dzP"] == "m/s" and units["beta2"] == "rad" and units["dpsi1"] == "rad/s"
    assert dict(zip(tr["u_names"], tr["u_units"])) == {f"{n}{k}": ("N" if n == "Fz" else "N m")
                                                       for k in (1, 2) for n in ("Fz", "Mx", "My", "Mz")}


def test_environment_records_the_commit_cpu_and_blas_threads(tmp_path):
    def lqr(spec, **kw):
        return {"row": failed_row(spec, "completed", ""), "trace": None}

    run_sweep([ONE], tmp_path, run_fn=lqr, isolate=False, progress=False)
    env = Store(tmp_path).environment()["client"]
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert env["git"]["commit"] == head.stdout.strip() and isinstance(env["git"]["dirty"], bool)
    else:
        assert env["git"]["commit"] is None and env["git"]["reason"]
    assert env["cpu"]["brand_raw"] and isinstance(env["cpu"]["flags"], list)
    pools = env["blas"]["threadpools"]
    assert pools and all(isinstance(p["num_threads"], int) for p in pools)
