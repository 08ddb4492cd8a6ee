"""`cablebench export`: QP instances as qpsolvers .npz files plus qpbenchmark test sets."""
from __future__ import annotations

import ast
import os
import subprocess

import pandas as pd
import pytest

from bench.export import DENSE_MAX, compare_success, export
from bench.runner import run_sweep
from bench.suites import build_specs, problem_classes
from solvers import load_problem, solve


def test_export_writes_loadable_qps_and_test_sets(tmp_path):
    specs = build_specs(scenario="t4.2-three-doors", controller="lqr", n_steps=30)
    specs += build_specs(scenario="t4.3-eight", controller="lmpc", backend="osqp", horizon=6, duration=0.4)
    run_sweep(specs, tmp_path / "run", progress=False)
    summary = export(tmp_path / "out", run_dir=tmp_path / "run", every=5, per_run=2, classes=False)
    assert "exported" in summary
    man = pd.read_csv(tmp_path / "out" / "manifest.csv")
    # lqr poses no QP online: its scenario's LQ tracking QP at states of its trace; lmpc's own QPs
    assert set(man["problem_class"]) == {"lq-tracking-N20", "lmpc"}
    assert (man.groupby("run_id").size() == 2).all()
    assert set(man.loc[man["problem_class"] == "lmpc", "backend"]) == {"osqp"}
    for name in man["name"]:
        qp = load_problem(tmp_path / "out" / "data" / f"{name}.npz")
        assert solve(qp, "clarabel", "mid").success("mid")
    for fname, cls in (("cablebench_qp.py", "CablebenchQp"), ("cablebench_qp_dense.py", "CablebenchQpDense")):
        tree = ast.parse((tmp_path / "out" / fname).read_text())
        # qpbenchmark's loader derives the class from the file name: "cablebench_qp" -> "CablebenchQp"
        assert fname[:-3].title().replace("_", "") == cls
        assert cls in [n.name for n in tree.body if isinstance(n, ast.ClassDef)]
    text = compare_success(tmp_path / "out", profile="low", backends=["qpsolvers/clarabel", "qpsolvers/osqp"])
    assert "| clarabel | 100 %" in text and (tmp_path / "out" / "comparison.md").is_file()


def test_export_by_scenario_replays_the_controller(tmp_path):
    summary = export(tmp_path / "out", scenario=["t4.3-eight"], controller=["lmpc"], backend=["piqp"],
                     n_steps=6, every=3, per_run=2, classes=False)
    assert "exported 2 QPs" in summary
    man = pd.read_csv(tmp_path / "out" / "manifest.csv")
    assert list(man["backend"]) == ["piqp", "piqp"] and list(man["solve_index"]) == [0, 3]


def test_export_adds_one_instance_of_every_problem_class(tmp_path):
    summary = export(tmp_path / "out", scenario=["t4.3-eight"], controller=["lmpc"], backend=["qpsolvers/osqp"],
                     n_steps=2, every=1, per_run=1)
    man = pd.read_csv(tmp_path / "out" / "manifest.csv")
    classes = problem_classes()
    assert {"lmpc-soft-two", "game-team-two", "game-follower-two"} <= set(classes)
    by_class = man.set_index("problem_class")
    assert set(classes) <= set(by_class.index) and f"{len(classes)} problem classes" in summary
    # the LMPC class keeps its soft bounds and rotor rows as inequalities; the game's QPs have none
    assert by_class.loc["lmpc-soft-two", "m_ineq"] > 0 and by_class.loc["game-team-two", "m_ineq"] == 0
    for cname in classes:
        qp = load_problem(tmp_path / "out" / "data" / f"{by_class.loc[cname, 'name']}.npz")
        assert solve(qp, "qpsolvers/clarabel", "mid").success("mid")


# qpbenchmark 2.7's TestSet contract, reduced to what the exported test sets rely on: the base
# class defines four settings from the tolerances and refuses settings without a tolerance
FAKE_QPBENCHMARK = {
    "__init__.py": "",
    "problem.py": '''import qpsolvers
class Problem(qpsolvers.Problem):
    def __init__(self, *args, name):
        super().__init__(*args)
        self.name = name
    def to_dense(self):
        import scipy.sparse as spa
        return Problem(*(m.toarray() if spa.issparse(m) else m for m in
                         (self.P, self.q, self.G, self.h, self.A, self.b, self.lb, self.ub)), name=self.name)
''',
    "tolerance.py": '''class Tolerance:
    def __init__(self, primal, dual, gap, runtime):
        self.primal, self.dual, self.gap, self.runtime = primal, dual, gap, runtime
''',
    "test_set.py": '''class TestSet:
    def define_solver_settings(self):
        self.solver_settings = {name: {"time_limit": self.tolerances[name].runtime}
                                for name in ("default", "high_accuracy", "low_accuracy", "mid_accuracy")}
    def __init__(self):
        self.tolerances, self.solver_settings = {}, {}
        self.define_tolerances()
        self.define_solver_settings()
        if set(self.tolerances) != set(self.solver_settings):
            raise ValueError("Settings are not consistent with tolerances")
''',
}


def _load_test_set(out, fname, monkeypatch, tmp_path):
    import importlib
    import sys

    fake = tmp_path / "fake" / "qpbenchmark"
    fake.mkdir(parents=True)
    for name, text in FAKE_QPBENCHMARK.items():
        (fake / name).write_text(text)
    monkeypatch.syspath_prepend(str(fake.parent))
    monkeypatch.syspath_prepend(str(out))
    for m in [m for m in sys.modules if m.startswith("qpbenchmark") or m.startswith("cablebench_qp")]:
        monkeypatch.delitem(sys.modules, m)
    module = importlib.import_module(fname[:-3])
    return getattr(module, fname[:-3].title().replace("_", ""))()


def test_test_sets_define_the_one_exported_settings_and_a_results_dir(tmp_path, monkeypatch):
    out = tmp_path / "out"
    (out / "data").mkdir(parents=True)
    (out / "data" / "stale.npz").write_bytes(b"an earlier export's")
    summary = export(out, scenario=["t4.3-eight"], controller=["lmpc"], backend=["piqp"], n_steps=2, every=1,
                     per_run=1, profile="mid")
    assert not (out / "data" / "stale.npz").exists() and (out / "results").is_dir()
    assert "--results-path results/cablebench_qp_dense.csv run --author you" in summary
    sizes = pd.read_csv(out / "manifest.csv").set_index("name")["n"]
    for fname, dense in (("cablebench_qp.py", False), ("cablebench_qp_dense.py", True)):
        ts = _load_test_set(out, fname, monkeypatch, tmp_path / fname)
        # qpbenchmark's report covers every settings a test set defines: only the exported one
        assert set(ts.solver_settings) == set(ts.tolerances) == {"mid_accuracy"}
        assert ts.tolerances["mid_accuracy"].primal == 1e-6 and ts.sparse_only is not dense
        names = [p.name for p in ts]
        expected = sizes[sizes <= DENSE_MAX] if dense else sizes
        assert sorted(names) == sorted(expected.index)
        assert f"--results-path results/{fname[:-3]}.csv run --author you" in (out / fname).read_text()


@pytest.mark.skipif(not os.environ.get("CABLEBENCH_QPBENCHMARK"),
                    reason="set CABLEBENCH_QPBENCHMARK to a qpbenchmark executable (README: the round trip)")
def test_qpbenchmark_runs_the_exported_set_and_reports(tmp_path):
    out = tmp_path / "out"
    export(out, scenario=["t4.2-three-doors"], controller=["lqr"], n_steps=2, every=1, per_run=1,
           classes=False)
    cmd = [os.environ["CABLEBENCH_QPBENCHMARK"], "cablebench_qp.py", "--results-path",
           "results/cablebench_qp.csv", "run", "--author", "test"]
    r = subprocess.run(cmd, cwd=out, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "results" / "cablebench_qp.md").is_file() and (out / "results" / "cablebench_qp.csv").is_file()
