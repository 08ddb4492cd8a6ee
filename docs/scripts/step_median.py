"""The median controller step of one closed loop's window of steps, in ms.

    python docs/scripts/step_median.py nmpc_rti rti/riccati+piqp t5.2-eight 300 600

Runs ``controller`` through ``backend`` on ``scenario`` for the first K1 steps (one BLAS
thread) and prints the median of steps K0..K1-1. For comparing two versions of the code:
check the other out beside this one (``git worktree add /tmp/before <rev>``), run this
script in each checkout in alternation (``cd /tmp/before && PYTHONPATH=. python
/path/to/this/checkout/docs/scripts/step_median.py ...``, then the same from this checkout),
several times, and quote the median of the paired ratios: on a shared machine
the speed drifts by up to 2x over minutes, which a single run of each cannot tell apart
from the change.
"""
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402


def main() -> None:
    if len(sys.argv) != 6:
        sys.exit("usage: step_median.py CONTROLLER BACKEND SCENARIO K0 K1")
    controller, backend, scenario = sys.argv[1:4]
    k0, k1 = int(sys.argv[4]), int(sys.argv[5])
    if not 0 <= k0 < k1:
        sys.exit(f"K0 = {k0}, K1 = {k1}: need 0 <= K0 < K1")
    inst = get_scenario(scenario).build()
    ctl = make_controller(controller, inst, backend=backend)
    step, x, times = inst.plant.stepper(4), inst.x0, []
    try:
        for k in range(k1):
            t0 = time.perf_counter()
            out = ctl(k, x)
            if k >= k0:
                times.append(time.perf_counter() - t0)
            x = np.asarray(step(x, out.u, np.zeros(inst.plant.nw), inst.dt)).ravel()
    finally:
        ctl.close()
    print(f"{np.median(times) * 1e3:.3f}")


if __name__ == "__main__":
    main()
