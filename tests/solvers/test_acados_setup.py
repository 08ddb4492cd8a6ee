"""acados' set-up leaves the suite's environment alone, and generated solvers are cached:
built once (also by concurrent processes), then loaded by later processes without being
regenerated or recompiled."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from acados_cases import INST, SKIP_REASON

pytestmark = pytest.mark.skipif(INST is None, reason=SKIP_REASON)
HERE = Path(__file__).parent
ROOT = HERE.parent.parent


def _python(code: str, *args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE)]))
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env,
                          timeout=timeout)


def test_activate_keeps_the_suites_casadi():
    """After activate(), ``import acados_template`` works and imports the suite's casadi
    (the wheel's own slim casadi never reaches sys.path nor site-packages)."""
    code = ("import json, sys; from solvers.acados.install import activate, locate; activate();"
            "import acados_template, casadi; inst, _ = locate();"
            "print(json.dumps({'version': casadi.__version__, 'file': casadi.__file__,"
            " 'template': acados_template.__file__, 'path': sys.path, 'root': str(inst.root)}))")
    r = _python(code)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    suite = metadata.distribution("casadi")
    assert got["version"] == suite.version
    assert Path(got["file"]).resolve() == Path(suite.locate_file("casadi/__init__.py")).resolve()
    assert Path(got["template"]).is_relative_to(Path(got["root"]) / "acados")
    assert got["root"] not in got["path"]  # only its acados folder is on the path
    assert not (Path(got["root"]) / "casadi").exists()
    names = [d.metadata["Name"].lower() for d in metadata.distributions()]
    assert names.count("casadi") == 1 and "comma-deps-acados" not in names


def test_concurrent_builds_build_once_and_later_processes_only_load(tmp_path):
    """Two processes asking for the same new solver at once: one builds, the other waits
    and loads it; a third process loads it without touching a file."""
    code = "import sys, acados_cases; acados_cases.child_build(sys.argv[1])"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True,
                              env=dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE)])))
             for _ in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-2000:] for o in outs]
    builds = [json.loads(o[0].strip().splitlines()[-1]) for o in outs]
    assert sorted(b["built"] for b in builds) == [False, True]
    assert builds[0]["path"] == builds[1]["path"]
    solver_dir = Path(builds[0]["path"])
    assert [p.name for p in tmp_path.iterdir() if p.is_dir()] == [solver_dir.name]  # no temporary left
    before = {p: p.stat().st_mtime_ns for p in solver_dir.rglob("*")}
    (lib,) = solver_dir.glob("libacados_ocp_solver_*.so")
    r = _python(code, str(tmp_path))
    assert r.returncode == 0, r.stderr
    again = json.loads(r.stdout.strip().splitlines()[-1])
    assert again["built"] is False and again["path"] == str(solver_dir)
    assert {p: p.stat().st_mtime_ns for p in solver_dir.rglob("*")} == before  # nothing regenerated
    assert lib in before


#: one process, both HPIPMs: an acados solve (the wheel's HPIPM) and a casadi/hpipm solve
#: (casadi's own HPIPM, same soname upstream) of the same LQ problem, in the order given
_BOTH_HPIPMS = """
import sys, solvers
from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario
inst = get_scenario("t5.1-eight").build()
lq = LQTracking(inst, 10).lq_at(0, inst.x0)  # the LMPC's problem: rotor rows, soft bounds
f = []
for backend in sys.argv[1].split(","):
    res = solvers.solve(lq, backend, "mid")
    assert res.success("mid"), (backend, res.status, res.message)
    f.append(res.objective)
print(abs(f[0] - f[1]) / max(1.0, abs(f[0])))
"""


@pytest.mark.parametrize("order", ["acados/hpipm,casadi/hpipm", "casadi/hpipm,acados/hpipm"])
def test_casadis_hpipm_and_acados_share_a_process(order):
    """Before the set-up renamed the wheel's HPIPM and loaded it locally, casadi/hpipm died
    with SIGSEGV after an acados solve in the same process (measured in the full test run):
    casadi's plugin resolved its HPIPM calls to the wheel's build. Both orders, in fresh
    processes; both optima agree."""
    r = _python(_BOTH_HPIPMS, order)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-1500:]}"
    assert float(r.stdout.strip().splitlines()[-1]) < 1e-5
