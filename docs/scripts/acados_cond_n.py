"""acados/hpipm's LMPC solve time against HPIPM's partial-condensing horizon ``cond_N``.

    python docs/scripts/acados_cond_n.py N [steps] [cond_N,...] [scenario]

Runs ``steps`` (default 12) closed-loop LMPC steps of t5.1-eight at horizon N with one BLAS
thread, once per ``cond_N`` ("none": N stages, no condensing, the suite's default; default
list none,N/2,N/5,N/10), each a solver generated for it (built once, then cached), and
prints per value: the cold solve (step 0), the median warm solve (steps 1..), the median
HPIPM iterations and time per iteration, how many answers the suite verified, and the sum
of the final state (equal sums: the same closed loop). acados' solve time includes the
condensing.
"""
import dataclasses
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402
from solvers.acados.lq_backend import AcadosLQBackend  # noqa: E402


def main() -> None:
    N = int(sys.argv[1])
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 12
    conds = sys.argv[3].split(",") if len(sys.argv) > 3 else ["none", str(N // 2), str(N // 5), str(N // 10)]
    scenario = sys.argv[4] if len(sys.argv) > 4 else "t5.1-eight"
    print("| N | cond_N | cold (ms) | warm (ms) | iterations | per iteration (ms) | verified | final state sum |")
    print("|---|---|---|---|---|---|---|---|")
    for c in conds:
        # the default of the backend the LMPC's session makes (its constructor's keyword)
        AcadosLQBackend.__init__.__kwdefaults__["cond_N"] = None if c == "none" else int(c)
        inst = dataclasses.replace(get_scenario(scenario), horizon=N).build()
        ctl = make_controller("lmpc", inst, backend="acados/hpipm")
        step, x, rows = inst.plant.stepper(4), inst.x0, []
        for k in range(steps):
            out = ctl(k, x)
            r = out.result
            rows.append((r.solve_time, r.iterations or 0, r.success()))
            x = np.asarray(step(x, out.u, np.zeros(inst.plant.nw), inst.dt)).ravel()
        ctl.close()
        warm = np.array(rows[1:], float)
        per = np.median(warm[:, 0] / np.maximum(warm[:, 1], 1))
        print(f"| {N} | {c} | {rows[0][0] * 1e3:.2f} | {np.median(warm[:, 0]) * 1e3:.2f} | "
              f"{np.median(warm[:, 1]):.0f} | {per * 1e3:.3f} | {sum(ok for _, _, ok in rows)} / {steps} | "
              f"{x.sum():.8f} |", flush=True)


if __name__ == "__main__":
    main()
