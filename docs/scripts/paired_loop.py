"""Several backends' controllers on the same closed-loop states, paired step by step.

    python docs/scripts/paired_loop.py CONTROLLER SCENARIO STEPS BACKEND[@WARM_ROWS_PER_STAGE:MAX_ITER],...

e.g. ``python docs/scripts/paired_loop.py lmpc t5.2-spiral 600 riccati+acados/hpipm,riccati+acados/hpipm@none:150,acados/hpipm``.
The first backend's input drives the plant (4 RK4 substeps, no disturbance); each step
calls every controller on the same state, the order alternating step by step, one BLAS
thread. ``@WARM_ROWS_PER_STAGE:MAX_ITER`` sets a ``riccati+<qp>`` backend's active-set
:class:`~solvers.backends.riccati_screen.Limits` (``none``: no limit on a warm start; the
cold limit stays 64 rows). Prints, per backend, the controller step's median, p95, max and mean
over steps 1.. (ms), its unverified answers and, for ``riccati+<qp>`` (also inside ``rti/``,
``sqp/``), how often each path answered (an SQP step: its last QP's); then the largest difference of the last inputs from the first backend's.
"""
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402
from solvers.backends.riccati_screen import Limits  # noqa: E402


def _controller(controller: str, inst, spec: str):
    backend, _, limits = spec.partition("@")
    ctl = make_controller(controller, inst, backend=backend)
    if limits:
        warm, max_iter = limits.split(":")
        session = ctl.session
        if hasattr(session, "backend"):  # an NLP session: rti/ and sqp/ hold the LQ step's session
            session = session.backend.session
        be = session._backend
        if not hasattr(be, "limits"):
            raise SystemExit(f"{spec}: only riccati+<qp> backends have active-set limits")
        be.limits = Limits(warm_rows_per_stage=None if warm == "none" else float(warm), max_iter=int(max_iter))
    return ctl


def main() -> None:
    controller, scenario, steps, specs = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4].split(",")
    inst = get_scenario(scenario).build()
    ctls = {s: _controller(controller, inst, s) for s in specs}
    stepper, x = inst.plant.stepper(4), inst.x0
    times = {s: [] for s in specs}
    unverified = dict.fromkeys(specs, 0)
    paths: dict[str, dict] = {s: {} for s in specs}
    for k in range(steps):
        outs = {}
        for s in specs if k % 2 == 0 else specs[::-1]:
            t0 = time.perf_counter()
            outs[s] = ctls[s](k, x)
            times[s].append(time.perf_counter() - t0)
            res = outs[s].result
            unverified[s] += not res.success()
            path = res.extra.get("path") or res.extra.get("qp_path")  # rti/ and sqp/: the LQ step's
            if path:
                paths[s][path] = paths[s].get(path, 0) + 1
        x = np.asarray(stepper(x, outs[specs[0]].u, np.zeros(inst.plant.nw), inst.dt)).ravel()
    print("| backend | median | p95 | max | mean (ms) | unverified | paths |")
    print("|---|---|---|---|---|---|---|")
    for s in specs:
        t = np.array(times[s][1:]) * 1e3
        print(f"| {s} | {np.median(t):.2f} | {np.percentile(t, 95):.2f} | {t.max():.1f} | {t.mean():.2f} "
              f"| {unverified[s]} | {paths[s] or ''} |")
    spread = max(float(np.abs(np.asarray(outs[s].u) - np.asarray(outs[specs[0]].u)).max()) for s in specs)
    print(f"\nlast inputs: largest difference from {specs[0]}'s {spread:.1e}")
    for c in ctls.values():
        c.close()


if __name__ == "__main__":
    main()
