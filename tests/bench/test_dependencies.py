"""pyproject.toml declares what the code imports: every third-party import of solvers/,
problems/ and bench/ is a runtime dependency, every runtime dependency is used, test-only
packages are in the test extra, and the CLI's modules import no test package."""
from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FIRST_PARTY = {"solvers", "problems", "bench"}
OPTIONAL = {  # imported under a guard, deliberately not declared
    "pyarrow": "bench/store.py writes runs.parquet when it is installed",
    "acados_template": "`cablebench setup acados` installs it outside the environment",
}
# solvers the suite benchmarks through qpsolvers and cvxpy (qpsolvers' names), never imported by name
VIA_QPSOLVERS = {"daqp": "daqp", "highspy": "highs", "quadprog": "quadprog", "ecos": "ecos", "scs": "scs",
                 "qpalm": "qpalm"}
MODULE_OF = {"py-cpuinfo2": "cpuinfo", "proxsuite": "proxsuite"}  # distribution -> module, where they differ


def _project() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["project"]


def _name(requirement: str) -> str:
    return re.match(r"[A-Za-z0-9_.-]+", requirement)[0].lower()


def _imports(*dirs: str) -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for d in dirs:
        for p in (REPO / d).rglob("*.py"):
            for node in ast.walk(ast.parse(p.read_text())):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else []
                for n in names:
                    found.setdefault(n.split(".")[0], set()).add(str(p.relative_to(REPO)))
    return {m: f for m, f in found.items() if m not in sys.stdlib_module_names and m not in FIRST_PARTY}


def _module(dist: str) -> str:
    return MODULE_OF.get(dist, dist.replace("-", "_"))


def test_every_import_is_a_declared_runtime_dependency():
    declared = {_module(_name(r)) for r in _project()["dependencies"]}
    declared |= {"distributed"}  # dask[distributed]
    missing = {m: sorted(f) for m, f in _imports("solvers", "problems", "bench").items()
               if m not in declared and m not in OPTIONAL}
    assert not missing, f"imported but not declared in pyproject's dependencies: {missing}"


def test_every_runtime_dependency_is_used():
    import qpsolvers

    used = set(_imports("solvers", "problems", "bench"))
    for r in _project()["dependencies"]:
        dist = _name(r)
        if dist in VIA_QPSOLVERS:
            assert VIA_QPSOLVERS[dist] in qpsolvers.available_solvers, dist
        else:
            assert _module(dist) in used, f"{dist} is declared but solvers/, problems/, bench/ never import it"
    assert not {"pytest", "pytest-benchmark", "hypothesis", "control"} & {_name(r) for r in _project()["dependencies"]}


def test_test_extra_holds_the_test_only_packages_and_each_is_used():
    extra = {_name(r) for r in _project()["optional-dependencies"]["test"]}
    assert extra == {"pytest", "pytest-benchmark", "control"}
    tests = "\n".join(p.read_text() for p in (REPO / "tests").rglob("*.py"))
    assert "import pytest" in tests
    assert re.search(r"def test_\w+\([^)]*\bbenchmark\b", tests)  # pytest-benchmark's fixture
    assert 'importorskip("control")' in tests
    for dist in extra:  # installed here, so the lower bound is a version the suite passed with
        assert metadata.version(dist)


def test_lower_bounds_are_the_installed_versions_or_older():
    def key(v: str) -> tuple:
        return tuple(int(x) for x in re.findall(r"\d+", v)[:3])

    for r in _project()["dependencies"] + _project()["optional-dependencies"]["test"]:
        m = re.search(r">=\s*([\d.]+)", r)
        assert m, f"{r}: no lower bound"
        assert key(m[1]) <= key(metadata.version(_name(r))), f"{r}: newer than the installed, tested version"


def test_the_python_version_is_stated_once_and_the_readme_agrees():
    assert _project()["requires-python"] == ">=3.11"
    readme = (REPO / "README.md").read_text()
    assert set(re.findall(r"(?<!C)Python \d\.\d+", readme)) == {"Python 3.11"}
    assert "Python 3.11 or newer" in readme


def test_the_cli_modules_import_no_test_package():
    code = ("import sys, bench.cli, bench.runner, bench.report, bench.check, bench.export, bench.environment;"
            "from solvers import available_backends; available_backends('all');"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('pytest', '_pytest', 'pytest_benchmark',"
            " 'hypothesis', 'control')); print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr[-2000:]
