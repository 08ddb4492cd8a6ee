"""Every registered backend is wired into the suite's tables.

For each backend the registry lists here (``available_backends("all")``), and for every
family of its table (``solvers.registry.FAMILIES``, installed or not), this checks:

1. accuracy profiles: the solver it ends in has an entry in the profile-to-options table
   (``solvers.backends.options.EPS_ABS``, keyed by the solver library's lowercase name), or
   maps profiles in its own function, named in ``PROFILE_ELSEWHERE`` below (checked to exist);
2. timing: a row of the ``solve_time`` source table in ``solvers/types.py``'s docstring
   (first column: backend names or patterns, ``<plugin>`` = a CasADi conic plugin of
   ``casadi_backend.CANDIDATES``, ``<qp>`` / ``<backend>`` = any backend name);
3. environment: its distributions are in ``bench.environment.PACKAGES`` (the package
   versions every run records; solvers must not import bench, this test may import both);
4. installation: its distributions are in pyproject.toml's ``dependencies``, except the
   documented ``OPTIONAL`` ones.

A new backend fails here with a message naming it and what is missing.
"""
from __future__ import annotations

import importlib
import re
import tomllib
from pathlib import Path

import pytest

from bench.environment import PACKAGES
from solvers import available_backends, types
from solvers.backends import options as profile_options
from solvers.backends.casadi_backend import CANDIDATES as CASADI_PLUGINS
from solvers.registry import FAMILIES

ROOT = Path(__file__).resolve().parents[2]

#: solver key (as ``solver_keys`` derives it) -> the distribution that provides it
DISTRIBUTIONS = {
    "clarabel": "clarabel", "daqp": "daqp", "ecos": "ecos", "highs": "highspy", "osqp": "osqp",
    "piqp": "piqp", "proxqp": "proxsuite", "qpalm": "qpalm", "scs": "scs", "quadprog": "quadprog",
    "riccati": "scipy",  # solvers.lq's recursion: LAPACK through scipy
}
#: family prefix -> distributions of its layer (the solver's own come from DISTRIBUTIONS)
LAYERS = {
    "cvxpy": ("cvxpy",), "qpsolvers": ("qpsolvers",), "casadi": ("casadi",), "hpipm": ("casadi",),
    "acados": ("acados_template",), "rti": ("casadi",), "sqp": ("casadi",), "riccati": ("scipy",),
    "osqp": (), "piqp": (), "proxqp": (), "clarabel": (),
}
#: distributions a backend may need that pyproject.toml does not install, and why
OPTIONAL = {
    "acados_template": "acados is built from source by `cablebench setup acados` "
                       "(solvers/acados/install.py); its Python interface comes with that build",
}
#: solver keys whose accuracy profile is mapped outside options.EPS_ABS: (module, attribute)
#: of the mapping, or None for exact methods that take no tolerance
PROFILE_ELSEWHERE = {
    "quadprog": None,  # Goldfarb-Idnani, exact in floating point (options.options docstring)
    "riccati": None,  # exact recursion; riccati+<qp> also checks its QP
    "hpipm": ("solvers.backends.hpipm_ocp", "hpipm_options"),
    "qpoases": ("solvers.backends.casadi_backend", "_plugin_options"),
    "qrqp": ("solvers.backends.casadi_backend", "_plugin_options"),
    "ipqp": ("solvers.backends.casadi_backend", "_plugin_options"),
    "superscs": ("solvers.backends.casadi_backend", "_plugin_options"),
    "acados": ("solvers.acados.lq_backend", "AcadosLQBackend"),  # its _set_options
    "ipopt": ("solvers.nlp.casadi_nlp", "profile_tol"),
    "fatrop": ("solvers.nlp.casadi_nlp", "profile_tol"),
    "sqpmethod": ("solvers.nlp.casadi_nlp", "profile_tol"),
}


def _prefix(name: str) -> str:
    return name.split("/", 1)[0].split("+", 1)[0]


def solver_keys(name: str) -> list[str]:
    """The solver libraries backend ``name`` ends in, by the registry's naming rules."""
    for wrapper in ("rti/", "sqp/"):  # the LQ step of an OCP through another backend
        if name.startswith(wrapper):
            return solver_keys(name[len(wrapper):])
    if name.startswith("acados/"):
        return ["acados"]
    if name.startswith("riccati+"):
        return ["riccati", *solver_keys(name[len("riccati+"):])]
    if name.startswith("casadi/sqpmethod+"):
        return ["sqpmethod", name[len("casadi/sqpmethod+"):]]
    if "/" in name:
        return [name.split("/", 1)[1].lower()]
    return [name]


def distributions(name: str) -> list[str]:
    """The distributions backend ``name`` needs (its layers', then its solver's)."""
    out: list[str] = []
    layer = name
    while True:
        out += LAYERS.get(_prefix(layer), ())
        if layer.startswith(("rti/", "sqp/")):
            layer = layer.split("/", 1)[1]
        elif layer.startswith("riccati+"):
            layer = layer[len("riccati+"):]
        else:
            break
    if "/" not in layer and layer in DISTRIBUTIONS:  # a native backend
        out.append(DISTRIBUTIONS[layer])
    elif layer.startswith(("cvxpy/", "qpsolvers/")):
        out.append(DISTRIBUTIONS.get(solver_keys(layer)[0], f"<no distribution known for {layer}>"))
    return list(dict.fromkeys(out))


def _timing_patterns() -> list[str]:
    """First-column entries of the solve_time table in solvers/types.py's docstring."""
    lines = types.__doc__.splitlines()
    rules = [i for i, line in enumerate(lines) if re.fullmatch(r"=+( +=+)+", line.strip())]
    assert len(rules) >= 3, "solvers/types.py: the solve_time source table is missing"
    width = len(lines[rules[0]].split()[0])
    names: list[str] = []
    for line in lines[rules[1] + 1:rules[2]]:
        cell = line[:width].strip()
        names += [n.strip() for n in cell.split(",") if n.strip()]
    return names


def _matches(pattern: str, name: str) -> bool:
    plugins = "|".join(map(re.escape, CASADI_PLUGINS))
    parts = re.split(r"(<[a-z]+>)", pattern)
    rx = "".join({"<plugin>": f"(?:{plugins})", "<qp>": ".+", "<backend>": ".+"}.get(p, re.escape(p))
                 for p in parts)
    return re.fullmatch(rx, name) is not None


def _pyproject_dependencies() -> set[str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return {re.split(r"[\[<>=!~; ]", d, maxsplit=1)[0].lower().replace("_", "-") for d in deps}


BACKENDS = available_backends("all")


def test_the_registry_lists_backends():
    assert BACKENDS and FAMILIES


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_has_an_accuracy_profile_mapping(name):
    for key in solver_keys(name):
        if key in profile_options.EPS_ABS:
            continue
        assert key in PROFILE_ELSEWHERE, (
            f"backend {name!r}: solver {key!r} has no accuracy-profile entry in "
            "solvers/backends/options.py (EPS_ABS), and no mapping of its own is named in "
            "PROFILE_ELSEWHERE of this test")
        where = PROFILE_ELSEWHERE[key]
        if where is not None:
            module, attr = where
            assert hasattr(importlib.import_module(module), attr), (
                f"backend {name!r}: solver {key!r} maps profiles in {module}.{attr}, which is gone")


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_has_a_timing_source(name):
    patterns = _timing_patterns()
    assert any(_matches(p, name) for p in patterns), (
        f"backend {name!r} has no row in the solve_time source table of solvers/types.py "
        f"(rows: {', '.join(patterns)})")


@pytest.mark.parametrize("name", BACKENDS)
def test_backend_packages_are_recorded_and_installed(name):
    dists = distributions(name)
    assert dists, f"backend {name!r}: no distribution known (add its family to LAYERS / DISTRIBUTIONS)"
    unknown = [d for d in dists if d.startswith("<")]
    assert not unknown, f"backend {name!r}: {unknown[0]} (add it to DISTRIBUTIONS of this test)"
    missing = [d for d in dists if d not in PACKAGES]
    assert not missing, (f"backend {name!r}: package(s) {missing} missing from the environment's "
                         "package-version list (bench/environment.py PACKAGES)")
    deps = _pyproject_dependencies()
    absent = [d for d in dists if d.lower().replace("_", "-") not in deps and d not in OPTIONAL]
    assert not absent, (f"backend {name!r}: distribution(s) {absent} not in pyproject.toml's "
                        "dependencies (nor a documented OPTIONAL exception of this test)")


@pytest.mark.parametrize("prefix", list(FAMILIES))
def test_every_family_of_the_table_is_known_installed_or_not(prefix):
    """Families whose packages are missing list no backend: check them by prefix."""
    assert prefix in LAYERS, f"backend family {prefix!r}: no distributions known (add it to LAYERS)"
    dists = [*LAYERS[prefix], *([DISTRIBUTIONS[prefix]] if prefix in DISTRIBUTIONS else [])]
    assert dists, f"backend family {prefix!r}: no distribution known"
    missing = [d for d in dists if d not in PACKAGES]
    assert not missing, (f"backend family {prefix!r}: package(s) {missing} missing from "
                         "bench/environment.py PACKAGES")
    deps = _pyproject_dependencies()
    absent = [d for d in dists if d.lower().replace("_", "-") not in deps and d not in OPTIONAL]
    assert not absent, f"backend family {prefix!r}: {absent} not in pyproject.toml's dependencies"
    assert any(_matches(p, f"{prefix}/x") or _matches(p, prefix) or p.startswith(prefix)
               for p in _timing_patterns()), (
        f"backend family {prefix!r} has no row in the solve_time table of solvers/types.py")


def test_backends_built_on_a_family_that_is_not_set_up_are_not_listed(tmp_path):
    """With acados not set up (an empty cache), the registry lists every other backend and
    no ``riccati+acados/hpipm``, and asking for it is the usual "unknown backend" error.
    (A family's listing asks whether the backends it builds on exist; asking through
    ``factory``, whose error lists every family, recursed without end.) A fresh process:
    the registry caches its listings."""
    import os
    import subprocess
    import sys

    code = ("from solvers.registry import available_backends, factory\n"
            "names = available_backends('all')\n"
            "assert 'riccati+piqp' in names and not [n for n in names if 'acados' in n], names\n"
            "try:\n    factory('riccati+acados/hpipm')\nexcept ValueError as exc:\n"
            "    assert 'unknown backend' in str(exc), exc\nelse:\n    raise SystemExit('listed')\n")
    root = Path(__file__).resolve().parent.parent.parent
    env = dict(os.environ, CABLEBENCH_CACHE=str(tmp_path), PYTHONPATH=str(root))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
