"""One LMPC step split into solver, backend I/O, verification and controller time.

    python docs/scripts/step_breakdown.py riccati+piqp,acados/hpipm,osqp [steps] [scenario] [profile] [N]

Runs each backend's LMPC closed loop (default 150 steps of t5.1-eight, N = the scenario's unless given,
the "default" accuracy profile) with one BLAS thread and prints a markdown table of medians
over steps 10.. (ms): the step (the controller call), the solver (``solve_time``), backend
I/O (the session's backend call minus ``solve_time``), verification (``Session._finish``)
and the controller's rest, and how many of the measured steps' answers failed the suite's
verification. An unverified answer is not applied (the controller holds its last plan or
the trim input), so a loop with many is not the same closed loop as the others: its times
are not comparable; measure it at a profile it meets instead.
"""
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402
from solvers.backends.session import Session  # noqa: E402

_clock: dict[str, float] = {}


def _timed(name: str) -> None:
    """Wrap Session.<name> so that its last duration is in _clock[name]."""
    inner = getattr(Session, name)

    def wrapper(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return inner(self, *args, **kwargs)
        finally:
            _clock[name] = time.perf_counter() - t0

    setattr(Session, name, wrapper)


def main() -> None:
    backends = sys.argv[1].split(",")
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 150
    scenario = sys.argv[3] if len(sys.argv) > 3 else "t5.1-eight"
    profile = sys.argv[4] if len(sys.argv) > 4 else "default"
    horizon = {"horizon": int(sys.argv[5])} if len(sys.argv) > 5 else {}
    _timed("_call")
    _timed("_finish")
    print("| backend | profile | step | solver | backend I/O | verification | controller | step / solver | unverified |")
    print("|---|---|---|---|---|---|---|---|---|")
    for backend in backends:
        inst = get_scenario(scenario).build()
        ctl = make_controller("lmpc", inst, backend=backend, settings=profile, **horizon)
        step, x, rows, unverified = inst.plant.stepper(4), inst.x0, [], 0
        for k in range(steps):
            t0 = time.perf_counter()
            out = ctl(k, x)
            t = time.perf_counter() - t0
            solver = out.result.solve_time
            unverified += k >= 10 and not out.result.success()
            rows.append((t, solver, _clock["_call"] - solver, _clock["_finish"],
                         t - _clock["_call"] - _clock["_finish"]))
            x = np.asarray(step(x, out.u, np.zeros(inst.plant.nw), inst.dt)).ravel()
        ctl.close()
        m = np.median(np.array(rows[10:]), axis=0) * 1e3
        print(f"| {backend} | {profile} | " + " | ".join(f"{v:.3f}" for v in m)
              + f" | {m[0] / m[1]:.2f} | {unverified} / {steps - 10} |", flush=True)


if __name__ == "__main__":
    main()
