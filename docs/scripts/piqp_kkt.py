"""PIQP's KKT solvers on the LMPC QP of step 0 (t5.1-eight), in three variable orders.

    python docs/scripts/piqp_kkt.py [N] [scenario]

Takes the sparse QP the LMPC poses at step 0 with horizon N (default 50), as the ``piqp``
backend hands it to PIQP (rows with an infinite bound dropped), then solves it
alone with PIQP (tolerances 1e-8, one BLAS thread) with ``sparse_ldlt`` and
``sparse_multistage``, in the suite's order (the slack variables after the trajectory),
reordered by reverse Cuthill-McKee and reordered by stage, and prints status, iterations,
setup and solve time (ms) and the largest difference from the first answer.
"""
import dataclasses
import os
import sys
import time

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402
import piqp  # noqa: E402
import scipy.sparse as sp  # noqa: E402
from scipy.sparse.csgraph import reverse_cuthill_mckee  # noqa: E402

from problems.lq_tracking import LQTracking  # noqa: E402
from problems.scenarios import get_scenario  # noqa: E402
from solvers.backends import as_csc, finite_form  # noqa: E402
from solvers.backends.conversions import Conversions  # noqa: E402


def solve(qp, kkt: str, perm: np.ndarray) -> tuple:
    """(status, iterations, setup ms, solve ms, x in the original order)."""
    P, A, G = (sp.csc_matrix(M) for M in (qp.P, qp.A, qp.G))
    s = piqp.SparseSolver()
    s.settings.verbose = False
    s.settings.kkt_solver = getattr(piqp.KKTSolver, kkt)
    s.settings.eps_abs = s.settings.eps_duality_gap_abs = 1e-8
    s.settings.check_duality_gap = True
    box = [None if v is None else v[perm] for v in (qp.lb, qp.ub)]
    t0 = time.perf_counter()
    s.setup(sp.triu(P[perm][:, perm], format="csc"), qp.q[perm], A[:, perm], qp.b, G[:, perm], None, qp.h, *box)
    t1 = time.perf_counter()
    status = s.solve()
    t2 = time.perf_counter()
    x = np.empty(perm.size)
    x[perm] = s.result.x
    return str(status).split(".")[-1], s.result.info.iter, (t1 - t0) * 1e3, (t2 - t1) * 1e3, x


def main() -> None:
    N = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    inst = dataclasses.replace(get_scenario(sys.argv[2] if len(sys.argv) > 2 else "t5.1-eight"), horizon=N).build()
    ocp = LQTracking(inst, N)
    qp = finite_form(ocp.lq_at(0, inst.x0).compile("sparse").problem(), Conversions(), as_csc, move_box=False).problem
    n, n_traj = qp.q.size, N * (ocp.lq.nx + ocp.lq.nu)
    G = sp.csr_matrix(qp.G)
    pattern = (abs(sp.csc_matrix(qp.P)) + abs(qp.A).T @ abs(qp.A) + abs(G).T @ abs(G)).tocsr()
    key = np.arange(n, dtype=float)
    Gc = G.tocsc()
    for j in range(n_traj, n):  # each slack just after the last trajectory variable its rows touch
        cols = G[Gc.indices[Gc.indptr[j]:Gc.indptr[j + 1]]].indices
        cols = cols[cols < n_traj]
        key[j] = cols.max() + 0.5 if cols.size else j
    orders = {"suite": np.arange(n), "rcm": reverse_cuthill_mckee(pattern, symmetric_mode=True)[::-1].copy(),
              "stage": np.argsort(key, kind="stable")}
    print(f"N={N}: {n} variables, {n_traj} of the trajectory, {qp.A.shape[0]} equalities, {G.shape[0]} rows",
          flush=True)
    first = None
    for name, perm in orders.items():
        for kkt in ("sparse_ldlt", "sparse_multistage"):
            status, it, t_setup, t_solve, x = solve(qp, kkt, perm)
            first = x if first is None else first
            print(f"N={N} order {name:5s} {kkt:17s}: {status}, {it} iterations, setup {t_setup:.1f} ms, "
                  f"solve {t_solve:.1f} ms, max |x - x_first| {np.abs(x - first).max():.1e}", flush=True)


if __name__ == "__main__":
    main()
