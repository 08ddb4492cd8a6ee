"""CasADi's conic (QP) plugins: one ``casadi.conic`` function per sparsity structure.

A conic function is built for the sparsity of H and of the stacked constraint matrix
[A; G] and then called with new numbers, so new values of the same sparsity cost nothing
extra. Some plugins crash the whole process on some inputs (hpipm without its structure
options segfaults), so which plugins work here is probed once per process in a
subprocess, on a small QP with a known solution, and only those that solve it are listed.
hpipm gets the single-stage structure (N = 0) a generic QP needs. ``solve_time`` is
CasADi's ``t_wall_solver`` where it is nonzero, else our clock around the conic call
(osqp and superscs report 0, qrqp no stats); ``setup_time`` the conversions and, for a new
sparsity, the conic function's construction. Why superscs and hpipm are slow here: see
``DENSE`` and ``_plugin_options``.
"""
from __future__ import annotations

import functools
import os
import subprocess
import sys
import time
from typing import Any, Callable

import casadi as ca
import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..exitcodes import describe_exit
from ..metrics import kkt_qp
from ..types import PROFILES, Profile, Status, all_finite
from . import Backend, Conversions, RawSolution, WarmStart, as_csc, bounds, classify, has_box
from .options import options


def _plugin_options(plugin: str, p: Profile, time_limit: float | None, n: int, m: int) -> dict:
    """Options of one plugin at profile ``p``; CasADi forwards a dict to most solvers."""
    tol = p.eps_abs
    if plugin == "osqp":  # CasADi's OSQP has no time_limit option
        return {"osqp": {**options("osqp", p), "verbose": False}}
    if plugin == "proxqp":  # CasADi forwards no duality-gap options
        o = options("proxqp", p)
        return {"proxqp": {k: o[k] for k in ("eps_abs", "eps_rel", "max_iter")}}
    if plugin == "highs":
        return {"highs": {**options("highs", p, time_limit), "output_flag": False}}
    if plugin == "daqp":
        return {"daqp": options("daqp", p)}
    if plugin == "qpoases":  # active set: exact; CPUtime bounds its initial homotopy
        opts: dict = {"printLevel": "none"}
        if time_limit is not None:
            opts["CPUtime"] = time_limit
        return opts
    if plugin in ("qrqp", "ipqp"):  # CasADi's own active-set and interior-point QP solvers
        opts = {"print_iter": False, "print_header": False, "print_info": False}
        if tol is not None:
            opts.update(constr_viol_tol=tol, dual_inf_tol=tol)
        if p.max_iter:
            opts["max_iter"] = p.max_iter
        return opts
    # hpipm, generic QP: one stage holding every variable and constraint, so HPIPM runs as a
    # dense IPM on that stage (its Riccati recursion over stages, its speed on OCPs, is not
    # used; the condensed form keeps that stage small). "robust" is the only mode that met
    # mid on the one-quad N = 20 LQ tracking QP with input limits (speed and balance stopped
    # at gap 1e-6..2e-4); at high, HPIPM runs to iter_max (gap 3e-16, yet its complementarity
    # test is not met), so high costs 100 iterations: 0.1-0.3 s there against 0.02 s at mid.
    if plugin == "hpipm":
        opts = {"N": 0, "nx": [n], "nu": [0], "ng": [m]}
        if tol is not None:
            opts["hpipm"] = {"mode": "robust", "iter_max": p.max_iter or 100, "res_g_max": tol,
                             "res_b_max": tol, "res_d_max": tol, "res_m_max": tol}
        return opts
    if plugin == "superscs":  # eps: SuperSCS's (relative) tolerance; no iteration count comes back
        return {"superscs": {"verbose": 0, **({"eps": tol} if tol is not None else {})}}
    raise ValueError(f"no options known for CasADi plugin {plugin!r}")


CANDIDATES = ("daqp", "highs", "hpipm", "ipqp", "osqp", "proxqp", "qpoases", "qrqp", "superscs")
# Plugins given the condensed form of LQ problems: the dense solvers, and superscs. CasADi's
# superscs plugin is a first-order conic method on an SOCP reformulation; on the condensed
# form it was 3-13x faster than on the sparse one on LQ tracking QPs at N = 20, mid profile
# (measured here: one quad free 0.76 s vs 5.4 s, one quad with input limits 0.61 s vs 6.9 s,
# two quads with input limits 4.4 s vs 12 s; cost errors 1e-8..1e-12 condensed vs 2e-6..4e-5
# sparse). One case went the other way: one quad, free, started 0.05 from the reference:
# condensed stopped at a point with dual residual 3.7 and cost error 0.28 that it called
# optimal (success() rejects it), sparse reached 3e-5 in 6.8 s.
DENSE = {"daqp", "hpipm", "qpoases", "superscs"}


def _sparsity(M: sp.csc_matrix) -> ca.Sparsity:
    """The CasADi pattern of a CSC matrix. Its index arrays go in as lists: CasADi's
    wrapper converts a numpy index array entry by entry (measured: 45 ms for 32,000
    entries, 1.2 ms from lists)."""
    return ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())


def _dm(M: Any) -> ca.DM:
    """A CasADi DM with the sparsity of a scipy or numpy matrix."""
    if sp.issparse(M):
        M = as_csc(M)
        return ca.DM(_sparsity(M), M.data)
    return ca.DM(np.asarray(M, dtype=float))


class CasadiBackend(Backend):
    """``casadi/<plugin>``: a conic function per sparsity, warm-started with x, lam_x, lam_a."""

    warm_starts = True

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self.plugin = name.split("/", 1)[1]
        self.lq_form = "condensed" if self.plugin in DENSE else "sparse"
        self._conv = Conversions()
        self._fn: ca.Function | None = None
        self._sparsity: tuple | None = None

    def _data(self, problem: qpsolvers.Problem) -> tuple[ca.DM, ca.DM]:
        c = self._conv
        H = c.get("P", problem.P, _dm)
        blocks = tuple(B for B in (problem.A, problem.G) if B is not None)
        n = problem.q.shape[0]

        def stack(_: Any) -> ca.DM:
            if not blocks:
                return ca.DM(0, n)
            return _dm(sp.vstack([as_csc(B) for B in blocks], format="csc"))

        return H, c.get("stack", (*blocks, n), stack)

    def _function(self, H: ca.DM, A: ca.DM) -> float:
        """Make the conic function current; returns the build time (0 if reused)."""
        if self._fn is not None and all(
            s.is_equal(s0) for s, s0 in zip((H.sparsity(), A.sparsity()), self._sparsity)
        ):
            return 0.0
        t0 = time.perf_counter()
        opts = {"error_on_fail": False, **_plugin_options(
            self.plugin, self.profile, self.time_limit, H.shape[0], A.shape[0])}
        self._fn = ca.conic("qp", self.plugin, {"h": H.sparsity(), "a": A.sparsity()}, opts)
        self._sparsity = (H.sparsity(), A.sparsity())
        return time.perf_counter() - t0

    def solve(self, problem: qpsolvers.Problem, warm: WarmStart | None) -> RawSolution:
        """Solve with the plugin's conic function, rebuilt only when a sparsity changes."""
        t0 = time.perf_counter()
        H, A = self._data(problem)
        build_time = self._function(H, A)
        p = problem.A.shape[0] if problem.A is not None else 0
        lo, hi = [np.zeros(0)], [np.zeros(0)]  # rows [A; G]: lba <= a x <= uba
        if problem.A is not None:
            lo.append(problem.b)
            hi.append(problem.b)
        if problem.G is not None:
            lo.append(np.full(problem.h.shape, -np.inf))
            hi.append(problem.h)
        lbx, ubx = bounds(problem)
        args = dict(h=H, g=problem.q, a=A, lbx=lbx, ubx=ubx, lba=np.concatenate(lo),
                    uba=np.concatenate(hi))
        if warm is not None:
            args["x0"] = warm.x
            if warm.z_box is not None:
                args["lam_x0"] = warm.z_box
            lam = [v for v in (warm.y, warm.z) if v is not None]
            if len(lam) == (problem.A is not None) + (problem.G is not None):
                args["lam_a0"] = np.concatenate(lam) if lam else np.zeros(0)
        setup_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        res = self._fn(**args)
        measured = time.perf_counter() - t1
        stats = self._fn.stats()
        text = f"{stats.get('unified_return_status', '')} {stats.get('return_status', '')}"
        x = np.asarray(res["x"], dtype=float).ravel()
        status = classify(bool(stats.get("success")), x if all_finite(x) else None,
                          text.replace("SOLVER_RET_LIMITED", "iteration limit"))
        iters = stats.get("iter_count", -1)
        out = RawSolution(status, iterations=int(iters) if iters >= 0 else None,
                          setup_time=setup_time,
                          solve_time=stats.get("t_wall_solver") or measured, message=text.strip(),
                          extra={"rebuilt": build_time > 0})
        if status not in (Status.INFEASIBLE, Status.ERROR):
            lam_a = np.asarray(res["lam_a"], dtype=float).ravel()
            out.x = x
            out.y = lam_a[:p] if problem.A is not None else None
            out.z = lam_a[p:] if problem.G is not None else None
            out.z_box = np.asarray(res["lam_x"], dtype=float).ravel() if has_box(problem) else None
        return out


# -- which plugins work here ---------------------------------------------------------------
def _probe_main(plugins: list[str]) -> None:
    """Subprocess entry point: try each plugin, one verdict line per plugin on stdout."""
    problem, known = kkt_qp(8, 4, 2, seed=7)
    x_star = known.x
    for plugin in plugins:
        print(f"start {plugin}", flush=True)
        try:
            backend = CasadiBackend(f"casadi/{plugin}", PROFILES["mid"])
            raw = backend.solve(problem, None)
            if raw.x is None or raw.status is not Status.OPTIMAL:
                verdict = f"no solution on the probe QP ({raw.status}: {raw.message})"
            elif np.abs(raw.x - x_star).max() > 1e-4:
                verdict = f"wrong solution on the probe QP (error {np.abs(raw.x - x_star).max():.1e})"
            else:
                verdict = ""
        except Exception as exc:  # Python-level failures; crashes end the process
            verdict = f"{type(exc).__name__}: {str(exc).strip().splitlines()[-1]}"
        print(f"done {plugin} {verdict}".rstrip(), flush=True)


def _run_probe(plugins: list[str]) -> dict[str, str]:
    """Verdicts (plugin -> "" if it works, else why not), restarting after crashes."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    code = f"from {__name__} import _probe_main; import sys; _probe_main(sys.argv[1:])"
    verdicts: dict[str, str] = {}
    todo = list(plugins)
    while todo:
        try:
            proc = subprocess.run([sys.executable, "-c", code, *todo], env=env, text=True,
                                  capture_output=True, timeout=120)
            out, died = proc.stdout, describe_exit(proc.returncode)
        except subprocess.TimeoutExpired as exc:
            out, died = _text(exc.stdout), "hung for 120 s"
        current = None
        for line in out.splitlines():
            word, _, rest = line.partition(" ")
            if word == "start":
                current = rest
            elif word == "done":
                plugin, _, verdict = rest.partition(" ")
                verdicts[plugin] = verdict
                current = None
        if current is None:
            current = next((p for p in todo if p not in verdicts), None)
            if current is None:
                break
        if current not in verdicts:
            verdicts[current] = f"crashed the probe process ({died})"
        todo = [p for p in todo if p not in verdicts]
    return verdicts


def _text(out: bytes | str | None) -> str:
    return out.decode() if isinstance(out, bytes) else (out or "")


@functools.cache
def probe() -> dict[str, str]:
    """Which candidate plugins load and solve correctly here, probed once per process."""
    loadable = []
    verdicts = {}
    for plugin in CANDIDATES:
        if ca.has_conic(plugin):
            loadable.append(plugin)
        else:
            verdicts[plugin] = "plugin not available in this CasADi build"
    return {**verdicts, **_run_probe(loadable)}


def backends() -> dict[str, Callable]:
    """``casadi/<plugin>`` -> factory, for the plugins the probe found loadable here."""
    return {f"casadi/{p}": CasadiBackend for p, why in probe().items() if not why}
