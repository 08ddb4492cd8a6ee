"""Compiled CasADi functions (solvers/nlp/codegen.py): the same values as the virtual
machine, built once and cached, atomic under concurrent builders, and the VM with a
recorded reason where no compiler works. Small functions only: each build takes a second."""
from __future__ import annotations

import multiprocessing as mp

import casadi as ca
import numpy as np
import pytest

from solvers.nlp import codegen


def _fn(name: str = "tiny") -> ca.Function:
    x = ca.SX.sym("x", 3)
    y = ca.sin(x) * x[0] + ca.exp(-x[1] * x[2])
    return ca.Function(name, [x], [y, ca.jacobian(y, x)])


def test_compiled_equals_vm_and_is_cached(tmp_path):
    f = _fn()
    (g,), build = codegen.compile_functions("t_tiny", [f], cache=tmp_path)
    assert build.path and build.compiled and not build.reason
    assert g.is_a("External") and g.name() == "tiny"
    for v in (np.array([0.3, -1.2, 2.0]), np.array([5.0, 0.1, -3.0])):
        for a, b in zip(f(v), g(v)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12)
    (g2,), again = codegen.compile_functions("t_tiny", [f], cache=tmp_path)
    assert again.path == build.path and not again.compiled  # loaded, not rebuilt
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".lock", ".so"]  # no temporary left over
    assert any(b["path"] == build.path for b in codegen.status()["builds"])


def test_changed_function_or_flags_build_a_new_library(tmp_path):
    _, a = codegen.compile_functions("t_tiny", [_fn()], cache=tmp_path)
    x = ca.SX.sym("x", 3)
    other = ca.Function("tiny", [x], [ca.cos(x), ca.jacobian(ca.cos(x), x)])
    _, b = codegen.compile_functions("t_tiny", [other], cache=tmp_path)
    _, c = codegen.compile_functions("t_tiny", [_fn()], cache=tmp_path, flags=("-O0", "-fPIC", "-shared"))
    assert len({a.path, b.path, c.path}) == 3


def test_missing_compiler_falls_back_to_the_vm_with_a_reason(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    f = _fn()
    (g,), build = codegen.compile_functions("t_tiny", [f], cache=tmp_path)
    assert g is f and build.path is None and "not found" in build.reason
    st = codegen.status()
    assert st["available"] is False and "no-such-cc" in st["reason"]
    monkeypatch.setenv("CC", "gcc")
    monkeypatch.setenv("CABLEBENCH_CODEGEN", "0")
    (g,), build = codegen.compile_functions("t_tiny", [f], cache=tmp_path)
    assert g is f and "CABLEBENCH_CODEGEN=0" in build.reason


def test_failing_build_falls_back_with_the_compiler_message(tmp_path):
    (g,), build = codegen.compile_functions("t_tiny", [_fn()], cache=tmp_path, flags=("--no-such-flag",))
    assert build.path is None and "failed" in build.reason and g.is_a("SXFunction")


def _build_in_child(cache: str, q) -> None:
    (g,), build = codegen.compile_functions("t_race", [_fn("race")], cache=cache)
    q.put((build.path, build.compiled, float(np.asarray(g(np.array([0.3, -1.2, 2.0]))[0]).ravel()[0])))


def test_concurrent_builders_build_once_and_load_whole_libraries(tmp_path):
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    procs = [ctx.Process(target=_build_in_child, args=(str(tmp_path), q)) for _ in range(2)]
    for p in procs:
        p.start()
    out = [q.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert out[0][0] == out[1][0] and sorted(o[1] for o in out) == [False, True]  # one built, one loaded
    assert out[0][2] == pytest.approx(float(np.asarray(_fn()(np.array([0.3, -1.2, 2.0]))[0]).ravel()[0]), rel=1e-12)
    assert len(list(tmp_path.glob("*.so"))) == 1 and not list(tmp_path.glob(".*.tmp"))
