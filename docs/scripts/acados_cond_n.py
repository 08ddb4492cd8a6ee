"""acados' HPIPM against its partial-condensing horizon ``cond_N``, paired step by step.

    python docs/scripts/acados_cond_n.py CONTROLLER BACKEND N STEPS COND_N,... [SCENARIO]
    python docs/scripts/acados_cond_n.py lmpc acados/hpipm 50 300 none,default,25 t5.1-eight
    python docs/scripts/acados_cond_n.py nmpc_rti acados/sqp_rti 50 300 none,17,25 t5.2-eight

One controller per ``cond_N`` value ("none": N stages, no condensing, acados' own default;
"default": the suite's, ``solvers.acados.build.cond_N``; a number: that many stages), each
with a solver generated for it, all called on the same closed-loop states: the first one's
input is applied, and the order alternates from step to step, so that every value meets the
same machine load. ``acados/sqp*`` take ``cond_N`` as a solver option; ``acados/hpipm`` (the
LMPC's backend, or the QP of ``rti/`` and ``sqp/acados/hpipm``) as its constructor's keyword.
Prints per value (steps 10..): the median solve time and controller step, and the median
of the per-step ratio of the solve time to the first value's (paired), with its quartiles,
and how many answers the suite verified. One BLAS thread.
"""
import dataclasses
import os
import sys
import time

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402
from solvers.acados.lq_backend import AcadosLQBackend  # noqa: E402


def controller(name: str, backend: str, inst, N: int, value: str):
    """The controller with HPIPM on ``value``'s stages."""
    cond_N = N if value == "none" else None if value == "default" else int(value)
    if backend.startswith("acados/sqp"):
        options = {} if cond_N is None else {"solver_options": {"cond_N": cond_N}}
        return make_controller(name, inst, backend=backend, horizon=N, **options)
    AcadosLQBackend.__init__.__kwdefaults__["cond_N"] = cond_N  # the session makes the backend
    try:
        return make_controller(name, inst, backend=backend, horizon=N)
    finally:
        AcadosLQBackend.__init__.__kwdefaults__["cond_N"] = None


def main() -> None:
    name, backend, N, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    values = sys.argv[5].split(",")
    scenario = sys.argv[6] if len(sys.argv) > 6 else "t5.1-eight"
    inst = dataclasses.replace(get_scenario(scenario), horizon=N).build()
    ctls = [controller(name, backend, inst, N, v) for v in values]
    step, x = inst.plant.stepper(4), inst.x0
    solve, wall = np.zeros((steps, len(values))), np.zeros((steps, len(values)))
    verified = np.zeros(len(values), int)
    for k in range(steps):
        outs = {}
        for j in (range(len(values)) if k % 2 == 0 else reversed(range(len(values)))):
            t0 = time.perf_counter()
            outs[j] = ctls[j](k, x)
            wall[k, j] = time.perf_counter() - t0
            solve[k, j] = outs[j].result.solve_time
            verified[j] += outs[j].result.success()
        x = np.asarray(step(x, outs[0].u, np.zeros(inst.plant.nw), inst.dt)).ravel()
    for c in ctls:
        c.close()
    print(f"{name} {backend}, {scenario}, N = {N}, {steps} steps (medians over steps 10..)")
    print("| cond_N | solve (ms) | step (ms) | solve / first, paired (q25-q75) | verified |")
    print("|---|---|---|---|---|")
    for j, v in enumerate(values):
        r = solve[10:, j] / solve[10:, 0]
        print(f"| {v} | {np.median(solve[10:, j]) * 1e3:.3f} | {np.median(wall[10:, j]) * 1e3:.3f} | "
              f"{np.median(r):.3f} ({np.percentile(r, 25):.3f}-{np.percentile(r, 75):.3f}) | "
              f"{verified[j]} / {steps} |")


if __name__ == "__main__":
    main()
