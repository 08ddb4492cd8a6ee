"""acados/hpipm's HPIPM warm-started from its previous QP solution against cold solves, paired.

    python docs/scripts/acados_warm_start.py CONTROLLER BACKEND SCENARIO STEPS [N]
    python docs/scripts/acados_warm_start.py lmpc acados/hpipm t5.1-eight 150
    python docs/scripts/acados_warm_start.py nmpc_rti rti/acados/hpipm t5.2-spiral 300
    python docs/scripts/acados_warm_start.py nmpc sqp/acados/hpipm t5.2-spiral 100

Two controllers on the same closed-loop states, the order alternating step by step, the
first one's input applied: one as the suite makes it (``AcadosLQBackend`` warm-starts), one
whose every ``AcadosLQBackend`` is made with ``warm_start=False``. BACKEND is
``acados/hpipm`` or a backend whose QPs it solves (``rti/acados/hpipm``,
``sqp/acados/hpipm``); N the horizon (default the scenario's). Prints medians over steps
10.. (warm / cold): the controller step and its paired ratio, p95 and max, the solve time
(summed over a step's QPs) and its paired ratio, HPIPM's iterations per QP, unverified steps,
the largest input difference, how many QPs were warm-started and how many fell back. One
BLAS thread.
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

_SIDE = ["warm"]  # the controller whose backends are being made or called
_QPS: dict[str, list] = {"warm": [], "cold": []}  # per side: (iterations, warm-started, fell back)


def _instrument() -> None:
    """Tag each AcadosLQBackend with the side that made it (cold: ``warm_start=False``) and
    record each of its primary solves' iterations, warm start and fallback."""
    init, solve = AcadosLQBackend.__init__, AcadosLQBackend.solve

    def tagged(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.side = _SIDE[0]
        if self.side == "cold":
            self.warm_start = False

    def counted(self, problem, warm):
        out = solve(self, problem, warm)
        if self.has_fallback:  # the primary solver (its fallback's solves are inside this one)
            _QPS[self.side].append((out.iterations or 0, bool(out.extra.get("warm_start")),
                                    bool(out.extra.get("fallback"))))
        return out

    AcadosLQBackend.__init__, AcadosLQBackend.solve = tagged, counted


def main() -> None:
    controller, backend, scenario, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    spec = get_scenario(scenario)
    if len(sys.argv) > 5:
        spec = dataclasses.replace(spec, horizon=int(sys.argv[5]))
    inst = spec.build()
    _instrument()
    ctls = {}
    for side in ("warm", "cold"):
        _SIDE[0] = side
        ctls[side] = make_controller(controller, inst, backend=backend)
    step, x, rows = inst.plant.stepper(4), inst.x0, []
    for k in range(steps):
        outs = {}
        for side in (("warm", "cold") if k % 2 == 0 else ("cold", "warm")):
            _SIDE[0] = side
            t0 = time.perf_counter()
            out = ctls[side](k, x)
            outs[side] = (out, time.perf_counter() - t0)
        w, c = outs["warm"][0], outs["cold"][0]
        rows.append((outs["warm"][1], outs["cold"][1], sum(r.solve_time for r in w.results),
                     sum(r.solve_time for r in c.results), all(r.success() for r in w.results),
                     all(r.success() for r in c.results), float(np.abs(w.u - c.u).max())))
        x = np.asarray(step(x, w.u, np.zeros(inst.plant.nw), inst.dt)).ravel()
    for ctl in ctls.values():
        ctl.close()
    R = np.array(rows[10:], float)
    ms = lambda v: f"{1e3 * v:.2f}"  # noqa: E731
    its = {s: np.median([q[0] for q in _QPS[s]]) for s in _QPS}
    print(f"{controller} {backend} {scenario} N = {spec.horizon} "
          f"{steps} steps, medians over 10.. (warm / cold): step {ms(np.median(R[:, 0]))} / "
          f"{ms(np.median(R[:, 1]))} ms, "
          f"paired ratio {np.median(R[:, 0] / R[:, 1]):.2f}; p95 {ms(np.percentile(R[:, 0], 95))} / "
          f"{ms(np.percentile(R[:, 1], 95))}; max {ms(R[:, 0].max())} / {ms(R[:, 1].max())}; solve "
          f"{ms(np.median(R[:, 2]))} / {ms(np.median(R[:, 3]))} (paired ratio {np.median(R[:, 2] / R[:, 3]):.2f}); "
          f"HPIPM iterations per QP {its['warm']:.0f} / {its['cold']:.0f}; unverified steps "
          f"{int((R[:, 4] == 0).sum())} / {int((R[:, 5] == 0).sum())}; max |du| {R[:, 6].max():.1e} N; "
          f"QPs warm-started {sum(q[1] for q in _QPS['warm'])} of {len(_QPS['warm'])}; fallbacks "
          f"{sum(q[2] for q in _QPS['warm'])} / {sum(q[2] for q in _QPS['cold'])}", flush=True)


if __name__ == "__main__":
    main()
