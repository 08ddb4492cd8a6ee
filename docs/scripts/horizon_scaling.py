"""LMPC solve time against the horizon: cold, warm, iterations and time per iteration.

    python docs/scripts/horizon_scaling.py riccati+piqp,piqp [steps] [N1,N2,...] [cold repeats] [profile]

For each backend and horizon (default 50,900) runs ``steps`` (default 12) closed-loop LMPC
steps of t5.1-eight from its start with one BLAS thread and prints: the cold solve (step 0:
the median over ``cold repeats`` fresh controllers, default 3, since one sample of a few ms
moved by 10-35 % between runs), the median warm solve (steps 1..), median iterations, the
median of solve time / iterations, how many solves the suite verified, and the ratios
between the last and the first horizon, at the accuracy profile ``profile`` (default
"default"; "low" for the first-order solvers, whose answers the suite does not verify at
the default).

The cold solves are paired: repeat r solves step 0 at every horizon, one after the other,
before repeat r + 1 starts, so each repeat's ratio t(last) / t(first) compares two solves
made seconds apart. The machine's load drifts over minutes (an N = 900 solve moved by
30-40 % within 4 minutes here), so the median of the paired ratios, printed with their
range, is the figure to quote; the ratio of the two cold medians is printed beside it.
"""
import dataclasses
import os
import sys

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from problems.controllers import make_controller  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402


def measure(backend: str, horizons: list[int], steps: int, cold_repeats: int,
            profile: str = "default") -> dict[int, dict]:
    """One backend at each horizon: cold solve times (s) of every repeat, each repeat's
    horizons solved one after the other (module docstring), and the first repeat's warm
    solve times, iterations and verified count."""
    insts = {N: dataclasses.replace(get_scenario("t5.1-eight"), horizon=N).build() for N in horizons}
    colds: dict[int, list[float]] = {N: [] for N in horizons}
    runs: dict[int, list[tuple]] = {N: [] for N in horizons}
    for rep in range(cold_repeats):
        for N, inst in insts.items():
            ctl = make_controller("lmpc", inst, backend=backend, settings=profile)
            step, x = inst.plant.stepper(4), inst.x0
            for k in range(steps if rep == 0 else 1):
                out = ctl(k, x)
                r = out.result
                if rep == 0:
                    runs[N].append((r.solve_time, r.iterations or 0, r.success()))
                if k == 0:
                    colds[N].append(r.solve_time)
                x = np.asarray(step(x, out.u, np.zeros(inst.plant.nw), inst.dt)).ravel()
            ctl.close()
    rows = {}
    for N in horizons:
        warm = np.array([t for t, _, _ in runs[N][1:]])
        it = np.array([i for _, i, _ in runs[N][1:]], float)
        per = float(np.median(warm[it > 0] / it[it > 0])) if (it > 0).any() else float("nan")
        rows[N] = {"colds": colds[N], "cold": float(np.median(colds[N])), "cold_it": runs[N][0][1],
                   "warm": float(np.median(warm)), "it": float(np.median(it)), "per_it": per,
                   "verified": sum(ok for _, _, ok in runs[N])}
    return rows


def main() -> None:
    backends = sys.argv[1].split(",")
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 12
    horizons = [int(n) for n in (sys.argv[3] if len(sys.argv) > 3 else "50,900").split(",")]
    cold_repeats = int(sys.argv[4]) if len(sys.argv) > 4 else 3
    profile = sys.argv[5] if len(sys.argv) > 5 else "default"
    for backend in backends:
        label = backend if profile == "default" else f"{backend} at {profile}"
        rows = measure(backend, horizons, steps, cold_repeats, profile)
        for N, d in rows.items():
            print(f"{label} N={N}: cold (median of {cold_repeats}) {d['cold'] * 1e3:.2f} ms ({d['cold_it']} it), warm median "
                  f"{d['warm'] * 1e3:.2f} ms, iterations {d['it']:.0f}, per iteration {d['per_it'] * 1e3:.3f} ms, "
                  f"verified {d['verified']}/{steps}", flush=True)
        a, z = rows[horizons[0]], rows[horizons[-1]]
        paired = np.array(z["colds"]) / np.array(a["colds"])
        print(f"  {label} ratio N={horizons[-1]}/N={horizons[0]}: cold paired median {np.median(paired):.1f} "
              f"(range {paired.min():.1f}-{paired.max():.1f} over {paired.size}), of the medians "
              f"{z['cold'] / a['cold']:.1f}; warm {z['warm'] / a['warm']:.1f}, "
              f"per iteration {z['per_it'] / a['per_it']:.1f}", flush=True)


if __name__ == "__main__":
    main()
