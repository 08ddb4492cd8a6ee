"""CasADi's HPIPM against acados' on the same LMPC LQ problems, per iteration.

    python docs/scripts/hpipm_builds.py [scenario] [N]

Records the LQ problems of a PIQP-run LMPC closed loop (default t5.1-eight, N = 50, steps
5-39), then solves each cold, in alternation, with the ``hpipm`` LQ backend (CasADi's HPIPM,
robust mode), with ``acados/hpipm`` generated in ROBUST mode on the uncondensed QP (its
``FALLBACK`` solver) and with ``acados/hpipm`` as the suite runs it (SPEED, blocks of 3
stages), one BLAS thread. Prints each one's median solve time, iterations, time per
iteration, how many answers the suite verified and the largest difference from ``hpipm``'s
answer. The two builds' BLASFEO kernels alone: ``docs/scripts/blasfeo_builds.py``.
"""
import dataclasses
import functools
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.lq_tracking import LQTracking  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402
from solvers import get_profile  # noqa: E402
from solvers.acados.lq_backend import AcadosLQBackend  # noqa: E402
from solvers.backends.session import Session  # noqa: E402
from solvers.registry import factory  # noqa: E402

COLD = {"warm_start": False, "fallback": False}
#: label -> (backend name, its factory)
SOLVERS = {"hpipm (CasADi, robust)": ("hpipm", factory("hpipm")),
           "acados/hpipm ROBUST, uncondensed": ("acados/hpipm", functools.partial(
               AcadosLQBackend, hpipm_mode="ROBUST", condense=False, **COLD)),
           "acados/hpipm SPEED, blocks of 3": ("acados/hpipm", functools.partial(AcadosLQBackend, **COLD))}


def recorded(scenario: str, N: int, steps: int = 40) -> list:
    """The LQ problems of steps 5..steps-1 of a PIQP LMPC loop."""
    inst = dataclasses.replace(get_scenario(scenario), horizon=N).build()
    ctl = make_controller("lmpc", inst, backend="piqp")
    ocp = LQTracking(inst, N)
    step, x, out = inst.plant.stepper(4), inst.x0, []
    for k in range(steps):
        out.append(ocp.lq_at(k, x))
        u = ctl(k, x).u
        x = np.asarray(step(x, u, np.zeros(inst.plant.nw), inst.dt)).ravel()
    ctl.close()
    return out[5:]


def main() -> None:
    scenario = sys.argv[1] if len(sys.argv) > 1 else "t5.1-eight"
    N = int(sys.argv[2]) if len(sys.argv) > 2 else 50
    lqs = recorded(scenario, N)
    name0 = next(iter(SOLVERS))
    sessions = {label: Session(name, make, get_profile("default"), None) for label, (name, make) in SOLVERS.items()}
    res = {name: [] for name in SOLVERS}
    for lq in lqs:
        for name, s in sessions.items():
            r = s.solve(lq, warm_start=False)
            res[name].append((r.solve_time, r.iterations or 0, r.success(), r.x))
    for name, rows in res.items():
        t = np.array([r[0] for r in rows])
        it = np.array([r[1] for r in rows], float)
        dx = max(np.abs(a[3] - b[3]).max() for a, b in zip(rows, res[name0]))
        print(f"{name}: solve {np.median(t) * 1e3:.2f} ms, iterations {np.median(it):.0f} "
              f"({it.min():.0f}-{it.max():.0f}), per iteration {np.median(t / it) * 1e3:.3f} ms, verified "
              f"{sum(r[2] for r in rows)}/{len(rows)}, max |x - {name0.split()[0]}'s| {dx:.1e}", flush=True)
    for s in sessions.values():
        s.close()


if __name__ == "__main__":
    main()
