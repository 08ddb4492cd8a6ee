"""`cablebench export`: QP instances as qpsolvers .npz files plus qpbenchmark test sets."""
from __future__ import annotations

import ast

import pandas as pd
import pytest

from bench.export import compare_success, export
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
