"""Where ``acados/hpipm``'s LMPC solve goes, by acados' own timers, against the horizon.

    python docs/scripts/acados_split.py [N1,N2,...] [steps]

For each horizon (default 50,100,200,300,450,600,900) runs ``steps`` (default 3) closed-loop
LMPC steps of t5.1-eight from its start through ``acados/hpipm`` (the suite's default:
HPIPM on blocks of 3 stages) with one BLAS thread and prints, per step, HPIPM's iterations
and acados' timers of the solve (ms): the whole solve (``time_tot``), the linear model's
evaluation (``time_lin``), the partial condensing and its expansion (``time_qp_xcond``)
and HPIPM's run (``time_qp_solver_call``), and HPIPM's time per iteration and stage (us).
A cost per stage and iteration that stays flat means linear growth with the horizon.
"""
import dataclasses
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402

TIMERS = ("time_tot", "time_lin", "time_qp_xcond", "time_qp_solver_call")


def main() -> None:
    horizons = [int(n) for n in (sys.argv[1] if len(sys.argv) > 1 else "50,100,200,300,450,600,900").split(",")]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    print("| N | step | iterations | solve | model | condensing | HPIPM | HPIPM per iteration and stage (us) |")
    print("|---|---|---|---|---|---|---|---|")
    for N in horizons:
        inst = dataclasses.replace(get_scenario("t5.1-eight"), horizon=N).build()
        ctl = make_controller("lmpc", inst, backend="acados/hpipm")
        step, x = inst.plant.stepper(4), inst.x0
        for k in range(steps):
            out = ctl(k, x)
            r = out.result
            if "fallback" in r.extra:
                print(f"| {N} | {k} | {r.iterations} | (fell back: {r.extra['fallback']}) | | | | |")
            else:
                h = ctl.session._backend._h  # the solver that answered: its timers are of this solve
                t = [h.stat_float(name) * 1e3 for name in TIMERS]
                print(f"| {N} | {k} | {r.iterations} | " + " | ".join(f"{v:.2f}" for v in t)
                      + f" | {t[3] / r.iterations / N * 1e3:.2f} |", flush=True)
            x = np.asarray(step(x, out.u, np.zeros(inst.plant.nw), inst.dt)).ravel()
        ctl.close()


if __name__ == "__main__":
    main()
