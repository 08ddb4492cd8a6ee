"""acados as NLP backends of the solver layer: ``acados/sqp_rti`` (one real-time iteration
per call) and ``acados/sqp`` (SQP to convergence), with HPIPM on the partially condensed
QP, and ``+qpoases`` variants (qpOASES on the fully condensed QP). They take the problem
class of the CasADi NLP backends, :class:`solvers.nlp.ocp.MultipleShootingOCP` with its
:class:`~solvers.nlp.ocp.OCPProblem` instances, and answer in its variables and
multipliers, so :class:`solvers.nlp.casadi_nlp.NLPSession` judges them with the OCP's own
KKT residuals, exactly as it judges IPOPT.

The acados OCP (generated once per structure, :mod:`solvers.acados.build`):

- model: the OCP's discrete map ``F`` and its Jacobian (``StageModel.F_jac``), integrator
  ``DISCRETE``; the time step is 1 (``tf = N``) so that acados' cost scaling by the time
  step is 1 and its costs are the OCP's, unscaled;
- cost ``LINEAR_LS`` (Gauss-Newton Hessian, exact for this cost): ``y = [x; u]``,
  ``W = blkdiag(Q, R)``, ``W_e = Qf``, ``yref_k = [xr_k; ur_k]`` set per solve (acados'
  1/2 is the OCP's);
- x0 as the bounds of stage 0 (``idxbx_0`` = every state, eliminated in the condensing);
  the input rows ``lo <= G u <= hi`` as polytopic rows (``D = G``, ``C = 0``); the state
  bounds as ``idxbx`` on stages 1..N, the soft ones in ``idxsbx`` with ``zl = zu = rho``,
  ``Zl = Zu = rho_quad`` (acados' slacks ``sl``, ``su`` per side; the OCP shares one slack
  between the two sides: at an optimum at most one side's slack is positive, so
  ``s = sl + su``); an absent side is at ``INF`` (:mod:`solvers.acados.build`); the OCP's
  nonlinear path rows ``h(x_k, u_k)`` (k < N) as acados' ``BGH`` constraints (``lh``,
  ``uh``), with our compiled h and its Jacobian as ``<name>_constr_h_fun`` and
  ``<name>_constr_h_fun_jac_uxt_zt``.

Multipliers (acados: ``pi_k`` of ``x_{k+1} = F(x_k, u_k)``, ``lam`` >= 0 per side, slack
bounds last), mapped to the OCP's rows in CasADi's convention (``grad f + J'lam_g + lam_x
= 0``, positive on an active upper bound): ``lam_g[gap_k] = -pi_k``, a two-sided row or
bound ``lam_up - lam_lo``, a soft upper row ``lam_ubx``, a soft lower row ``-lam_lbx``, and
the OCP's ``s >= 0`` gets ``-min(lam_ls, lam_us)`` (the inactive side's slack bound
carries ``rho + rho_quad * 0``, the larger one). Checked against IPOPT's multipliers on a
converged problem and by the OCP's dual residual (tests/solvers/test_acados_nlp.py).

Warm starts: every call sets the whole iterate (x, u, sl, su, pi, lam per stage) from the
given :class:`~solvers.nlp.casadi_nlp.NLPWarmStart` in the OCP's layout (the controller's
``MultipleShootingOCP.shift`` of the previous solution), so a call's answer depends on its
arguments, as with the CasADi backends, up to the QP tolerance (HPIPM's own start, below, is
the previous call's QP solution); a cold start is the OCP's rollout guess.

HPIPM's warm start: once a call's QP was solved (HPIPM status 0), the next call's QPs
start from the previous QP solution, primal and dual, which acados keeps in the QP solver's
memory (``qp_warm_start = 2``, ``warm_start_first_qp = 1``); after a failed QP, and on the
first call, they start cold. acados' own default is cold; set from the first call the warm
start fails every QP (measured: HPIPM status 3, NaN, from the zero QP solution of a new
solver, on every RTI step of t5.2-eight). ``solver_options`` naming either option take
precedence (``{"qp_warm_start": 0}``: acados' default).

Statuses: 0 success, 1 NaN (error), 2 iteration limit, 3 minimal step (inaccurate: the
line search stalled), 4 QP failure (error); a Gauss-Newton step (RTI, initial plan)
succeeds when its QP did (HPIPM status 0). ``stats["status"]`` carries the normalised
status; ``unified_return_status``, which NLPSession reads today, gives the same except
for the minimal step, which it reads as an error.
Accuracy profiles: the NLP tolerance of :func:`solvers.nlp.casadi_nlp.profile_tol` for
acados' tol_stat, tol_eq, tol_ineq, tol_comp; the QP at tol / 100 (at most 1e-8), as for
sqpmethod. Time limits: a verdict after the fact (acados has no time-limit option).

Modules: this one (the backend, its options, the Gauss-Newton step's verification),
:mod:`solvers.acados.nlp_layout` (the index maps above), :mod:`solvers.acados.nlp_codegen`
(the generated OCP and its model functions).
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..nlp.casadi_nlp import SQP_MAX_ITER, NLPWarmStart, profile_tol
from ..nlp.accuracy import kkt_measures
from ..nlp.ocp import MultipleShootingOCP, OCPProblem
from ..types import Profile, Status
from . import build
from .build import COMP_FLOOR, INF, Build, Handle, StageBuffers, column_major
from .nlp_codegen import QP_ITER_MAX, _acados_ocp, _model_functions
from .nlp_layout import _Layout, _Maps

__all__ = ["AcadosNLPBackend", "NLP_QP", "NLP_SOLVERS", "backend_names", "parse"]

#: backend name -> acados' nlp_solver_type
NLP_SOLVERS = {"sqp_rti": "SQP_RTI", "sqp": "SQP"}
#: QP suffix -> acados' qp_solver (none: HPIPM on the partially condensed QP)
NLP_QP = {"hpipm": "PARTIAL_CONDENSING_HPIPM", "qpoases": "FULL_CONDENSING_QPOASES"}
#: acados return codes (acados/utils/types.h) -> (name, normalised status)
_STATUS = {0: ("ACADOS_SUCCESS", Status.OPTIMAL), 1: ("ACADOS_NAN_DETECTED", Status.ERROR),
           2: ("ACADOS_MAXITER", Status.MAX_ITER), 3: ("ACADOS_MINSTEP", Status.INACCURATE),
           4: ("ACADOS_QP_FAILURE", Status.ERROR)}
_UNIFIED = {Status.OPTIMAL: "SOLVER_RET_SUCCESS", Status.MAX_ITER: "SOLVER_RET_LIMITED"}
_BOTH, _SQP = ("sqp", "sqp_rti"), ("sqp",)
#: acados run-time options a user may set through ``solver_options``: type and the solver
#: types that take them (acados ends the process on a field its solver type does not
#: know, so nothing else is passed on); tolerances and max_iter come from the profile and
#: the ``max_iter`` option
RUNTIME_OPTIONS: dict[str, tuple[type, tuple[str, ...]]] = {
    "globalization": (str, _SQP), "alpha_min": (float, _SQP), "alpha_reduction": (float, _SQP),
    "line_search_use_sufficient_descent": (int, _SQP), "eps_sufficient_descent": (float, _SQP),
    "globalization_use_SOC": (int, _SQP), "initialize_t_slacks": (int, _SQP),
    "step_length": (float, _BOTH), "full_step_dual": (int, _BOTH), "qp_warm_start": (int, _BOTH),
    "warm_start_first_qp": (int, _BOTH), "qp_iter_max": (int, _BOTH), "qp_mu0": (float, _BOTH),
    "qp_tau_min": (float, _BOTH),
}


def parse(name: str) -> tuple[str, str]:
    """("sqp_rti" | "sqp", "hpipm" | "qpoases") of a backend name."""
    rest = name[len("acados/"):] if isinstance(name, str) and name.startswith("acados/") else ""
    kind, _, qp = rest.partition("+")
    if kind in NLP_SOLVERS and (qp or "hpipm") in NLP_QP and qp != "hpipm":
        return kind, qp or "hpipm"
    raise ValueError(f"unknown acados NLP backend {name!r}: expected 'acados/sqp_rti' or 'acados/sqp', "
                     "optionally with '+qpoases' (qpOASES on the fully condensed QP instead of HPIPM)")


def backend_names() -> list[str]:
    """Every acados NLP backend name: each NLP solver with each QP solver."""
    return [f"acados/{k}{'' if qp == 'hpipm' else '+' + qp}" for k in NLP_SOLVERS for qp in NLP_QP]


class AcadosNLPBackend:
    """One generated acados OCP solver for the OCPs of one session (see the module docstring).

    Options: ``hessian`` (only "gauss-newton": acados' exact Hessian of the two-quad model
    generated an 8.3 MB C file that had not compiled after 7.5 minutes), ``max_iter``
    (SQP iterations, default ``SQP_MAX_ITER``), ``solver_options`` (acados run-time
    options, e.g. ``{"globalization": "MERIT_BACKTRACKING"}``, and ``cond_N``, the partial
    condensing horizon: part of the generated solver, default ``build.cond_N``, ceil(N / 3);
    ``cond_N = N`` is acados' own default, no condensing).
    """

    accepts = "nlp"

    @staticmethod
    def takes_rti_steps(name: str) -> bool:
        """Whether backend ``name`` takes real-time iterations (``rti_step``): acados/sqp_rti."""
        return parse(name)[0] == "sqp_rti"

    @staticmethod
    def solves_to_convergence(name: str) -> bool:
        """Whether backend ``name`` solves an OCP to convergence (``solve``): acados/sqp."""
        return parse(name)[0] == "sqp"

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None, *,
                 hessian: str | None = None, max_iter: int | None = None,
                 solver_options: dict | None = None) -> None:
        self.name, self.profile, self.time_limit = name, profile, time_limit
        self.kind, self.qp = parse(name)
        self.hessian = hessian or "gauss-newton"
        if self.hessian != "gauss-newton":
            raise ValueError(f"{name}: only the Gauss-Newton Hessian is available (hessian='gauss-newton'); "
                             "acados' exact Hessian of these models does not compile in reasonable time")
        if max_iter is not None and (isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 1):
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.max_iter = int(max_iter) if max_iter is not None else None
        opts = dict(solver_options or {})
        self.cond_N = opts.pop("cond_N", None)
        if self.cond_N is not None:
            build.check_cond_N(self.cond_N)  # (and against N in structure)
        self.extra = _check_options(self.kind, opts)
        # HPIPM's warm start managed here unless the user set it (module docstring)
        self._warm_managed = self.qp == "hpipm" and not {"qp_warm_start", "warm_start_first_qp"} & set(self.extra)
        self._qp_solved = False  # the last call's QP was solved: the next one may start from it
        self.tol = profile_tol(profile)
        self.build: Build | None = None
        self._ocp: MultipleShootingOCP | None = None
        self._h: Handle | None = None
        self._lin: _Linearisation | None = None

    @property
    def iteration_limit(self) -> int:
        """SQP iterations per solve: 1 for the real-time iteration, else ``max_iter`` or the default."""
        return 1 if self.kind == "sqp_rti" else (self.max_iter or SQP_MAX_ITER)

    @property
    def qp_tol(self) -> float:
        """Tolerance of the inner QP solver, tighter than the profile's NLP tolerance."""
        return min(1e-8, self.tol * 1e-2)

    # ------------------------------------------------------------------ setup
    def structure(self, ocp: MultipleShootingOCP) -> dict:
        """What the generated solver depends on (its cache key): no weights, bounds or references."""
        lay, N = _Layout.of(ocp), ocp.N
        return {"kind": "nlp", "model": ocp.model.key, "nx": ocp.nx, "nu": ocp.nu, "N": N, "ng": len(ocp.G),
                "nh": ocp.nh, "path": ocp.path.key if ocp.path else "",
                "idxbx": lay.ib, "idxsbx": lay.pos_soft, "nlp_solver": NLP_SOLVERS[self.kind],
                "qp_solver": NLP_QP[self.qp], "cond_N": build.cond_N(N, self.cond_N), "hessian": "GAUSS_NEWTON"}

    def setup(self, ocp: MultipleShootingOCP) -> None:
        """Load (or generate and build) the solver for ``ocp`` and set its weights and bounds."""
        if self._ocp is ocp:
            return
        st = self.structure(ocp)
        solver, self.build = build.solver(st, lambda name: _acados_ocp(name, ocp, st),
                                          lambda name: _model_functions(name, ocp))
        self._solver = solver
        self._h = h = Handle(solver)
        self._qp_solved = False  # a new solver: no QP solution yet
        self._ocp, self._lay = ocp, _Layout.of(ocp)
        self._set_data(ocp)
        floor = COMP_FLOOR if self._lay.absent else 0.0
        opts: dict[str, Any] = {}
        if self.kind == "sqp":  # before the QP's: acados' NLP tolerance setters set the QP's too
            opts.update(tol_stat=self.tol, tol_eq=self.tol, tol_ineq=self.tol, tol_comp=max(self.tol, floor),
                        max_iter=self.iteration_limit)
        opts.update(qp_tol_stat=self.qp_tol, qp_tol_eq=self.qp_tol, qp_tol_ineq=self.qp_tol,
                    qp_tol_comp=max(self.qp_tol, floor), qp_iter_max=QP_ITER_MAX)
        for field, value in opts.items():
            h.option(field, value)
        for field, value in self.extra.items():
            h.option(field, value)
        self._H = sp.csc_matrix(ocp.H_gn)
        self._yref = np.zeros(ocp.N * (ocp.nx + ocp.nu) + ocp.nx)
        self._maps = _Maps.of(ocp, self._lay)
        sizes = {f: [h.dim(k, f) for k in range(ocp.N + 1)] for f in ("x", "u", "pi", "lam", "sl")}
        if sizes["lam"] != self._maps.lam_sizes:
            raise RuntimeError(f"acados' multiplier sizes {sizes['lam']} differ from the layout's "
                               f"{self._maps.lam_sizes}: the generated solver does not match this OCP")
        sizes["pi"][ocp.N] = 0  # (acados reports a size for the terminal stage, which has no pi)
        sizes["su"] = sizes["sl"]
        self._bufs = StageBuffers(h, {f.encode(): v for f, v in sizes.items()})

    def _qp_setup(self, ocp: MultipleShootingOCP) -> None:
        """The Gauss-Newton steps (RTI, initial plan) use the same generated solver; their
        verification, the OCP's own linearisation, is built here (setup time)."""
        self.setup(ocp)
        if self._lin is None or self._lin.ocp is not ocp:
            self._lin = _Linearisation(ocp)

    def _set_data(self, ocp: MultipleShootingOCP) -> None:
        """Weights, input rows, state bounds and slack penalties (constant per OCP)."""
        h, lay, N = self._h, self._lay, ocp.N
        W = column_major(np.block([[ocp.Q, np.zeros((ocp.nx, ocp.nu))], [np.zeros((ocp.nu, ocp.nx)), ocp.R]]))
        D, lg, ug = column_major(ocp.G), np.ascontiguousarray(lay.lg), np.ascontiguousarray(lay.ug)
        lbx, ubx = np.ascontiguousarray(lay.lbx), np.ascontiguousarray(lay.ubx)
        ns = ocp.ns
        z, Z = np.full(ns, ocp.rho), np.full(ns, ocp.rho_quad)
        if ocp.nh:
            lh = np.ascontiguousarray(np.where(np.isfinite(ocp.path.lo), ocp.path.lo, -INF))
            uh = np.ascontiguousarray(np.where(np.isfinite(ocp.path.hi), ocp.path.hi, INF))
        for k in range(N + 1):
            h.cost(k, b"W", W if k < N else column_major(ocp.Qf))
            if k < N and len(ocp.G):
                h.constraint(k, b"D", D)
                h.constraint(k, b"lg", lg)
                h.constraint(k, b"ug", ug)
            if k < N and ocp.nh:
                h.constraint(k, b"lh", lh)
                h.constraint(k, b"uh", uh)
            if k >= 1 and len(lay.ib):
                h.constraint(k, b"lbx", lbx)
                h.constraint(k, b"ubx", ubx)
            if k >= 1 and ns:
                for f, v in ((b"zl", z), (b"zu", z), (b"Zl", Z), (b"Zu", Z)):
                    h.cost(k, f, v)

    # ------------------------------------------------------------------ iterate <-> OCP
    def _set_problem(self, problem: OCPProblem) -> None:
        """The parameters: yref_k = [xr_k; ur_k] (yref_N = xr_N) and x0 (stage 0's bounds)."""
        ocp, h = problem.ocp, self._h
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        x0, Xr, Ur = _x0_ref(problem)
        y = self._yref
        y[:N * (nx + nu)].reshape(N, nx + nu)[:, :nx] = Xr[:N]
        y[:N * (nx + nu)].reshape(N, nx + nu)[:, nx:] = Ur
        y[N * (nx + nu):] = Xr[N]
        h.cost_stages(b"yref", y, [nx + nu] * N + [nx])
        x0 = np.ascontiguousarray(x0, float)
        h.constraint(0, b"lbx", x0)
        h.constraint(0, b"ubx", x0)

    def _set_iterate(self, ocp: MultipleShootingOCP, w: np.ndarray, lam_g: np.ndarray | None,
                     lam_x: np.ndarray | None) -> None:
        """acados' iterate (x, u, sl, su, pi, lam of every stage) from the OCP's."""
        mp, bufs = self._maps, self._bufs
        w = np.asarray(w, float)
        lam_g = np.zeros(ocp.n_g) if lam_g is None else np.asarray(lam_g, float)
        lam_x = np.zeros(ocp.n_w) if lam_x is None else np.asarray(lam_x, float)
        bufs.write(b"x", w[mp.w_x])
        bufs.write(b"u", w[mp.w_u])
        if ocp.ns:
            S = w[mp.w_s]
            up = mp.slack_upper(w[mp.w_s_x])
            SL, SU = np.where(up, 0.0, S), np.where(up, S, 0.0)
            bufs.write(b"sl", SL)
            bufs.write(b"su", SU)
        bufs.write(b"pi", -lam_g[mp.gap])
        lam = np.zeros(mp.n_lam + 1)  # the extra entry takes the writes of absent sides (index -1)
        lam[mp.g_up], lam[mp.g_lo] = np.maximum(lam_g[mp.g_dst], 0.0), np.maximum(-lam_g[mp.g_dst], 0.0)
        lam[mp.x_up], lam[mp.x_lo] = np.maximum(lam_x[mp.x_dst], 0.0), np.maximum(-lam_x[mp.x_dst], 0.0)
        if ocp.ns:  # slack bounds: acados' stationarity in sl, su at these multipliers
            lam[mp.ls] = np.maximum(ocp.rho + ocp.rho_quad * SL - lam[mp.ls_bound], 0.0)
            lam[mp.us] = np.maximum(ocp.rho + ocp.rho_quad * SU - lam[mp.us_bound], 0.0)
        bufs.write(b"lam", lam[:-1])

    def _read(self, ocp: MultipleShootingOCP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(w, lam_g, lam_x) of acados' current iterate, in the OCP's layout and signs."""
        mp, bufs = self._maps, self._bufs
        w = np.zeros(ocp.n_w)
        w[mp.w_x] = bufs.read(b"x")[:-1]
        w[mp.w_u] = bufs.read(b"u")[:-1]
        if ocp.ns:
            w[mp.w_s] = bufs.read(b"sl")[:-1] + bufs.read(b"su")[:-1]
        if ocp.copy_stage:
            w[ocp.idx_copy] = w[ocp.idx_x[-1]]
        lam = bufs.read(b"lam")
        lam_g, lam_x = np.zeros(ocp.n_g), np.zeros(ocp.n_w)
        lam_g[mp.gap] = -bufs.read(b"pi")[:-1]
        lam_g[mp.g_dst] = lam[mp.g_up] - lam[mp.g_lo]
        lam_x[mp.x_dst] = lam[mp.x_up] - lam[mp.x_lo]
        if ocp.ns:
            lam_x[mp.w_s] = -np.minimum(lam[mp.ls], lam[mp.us])
        return w, lam_g, lam_x

    # ------------------------------------------------------------------ solves
    def _run(self, problem: OCPProblem, w0: np.ndarray, lg0, lx0) -> tuple[dict, dict]:
        ocp = problem.ocp
        self._set_problem(problem)
        self._set_iterate(ocp, w0, lg0, lx0)
        self._set_warm()
        t0 = time.perf_counter()
        code = self._h.solve()
        t1 = time.perf_counter()
        w, lam_g, lam_x = self._read(ocp)
        name, status = _STATUS.get(code, (f"acados status {code}", Status.ERROR))
        h = self._h
        n_it = h.stat_int("sqp_iter")
        table = h.statistics()  # SQP: QP status and iterations in rows 5, 6; RTI: 1, 2
        qrow = 5 if self.kind == "sqp" else 1
        qp_iters = table[qrow + 1, 1:] if self.kind == "sqp" else table[qrow + 1, :]
        stats = {"return_status": name, "status": status, "success": status is Status.OPTIMAL,
                 "unified_return_status": _UNIFIED.get(status, "SOLVER_RET_UNKNOWN"),
                 "iter_count": 1 if self.kind == "sqp_rti" else n_it, "t_wall_total": h.solve_time(t1 - t0),
                 "t_wall_QP": h.stat_float("time_qp"), "t_wall_jacobian": h.stat_float("time_lin"),
                 "acados_time_tot": h.stat_float("time_tot"), "acados_status": code,
                 "qp_iter_count": int(np.sum(qp_iters)),
                 "qp_status": int(table[qrow, -1]) if table.shape[1] > (self.kind == "sqp") else 0,
                 "qp_warm_start": h.warm if self._warm_managed else bool(self.extra.get("qp_warm_start"))}
        self._qp_solved = code != 1 and stats["qp_status"] == 0 and table.shape[1] > (self.kind == "sqp")
        return {"x": w, "lam_g": lam_g, "lam_x": lam_x}, stats

    def _set_warm(self) -> None:
        """HPIPM warm-started from the previous QP solution iff the last call's QP was solved
        (module docstring), unless the user set the warm start."""
        if self._warm_managed:
            self._h.warm_start(self._qp_solved)

    def solve(self, problem: OCPProblem, warm: NLPWarmStart | None) -> tuple[dict | None, dict, str | None]:
        """(solution, stats, error) of SQP to convergence from ``warm`` (None: the rollout
        guess); ``acados/sqp_rti`` takes one step per call (:meth:`rti_step`) and refuses."""
        if self.kind != "sqp":
            return None, {}, (f"{self.name} takes one real-time iteration per call (rti_step); "
                              "use acados/sqp to solve to convergence")
        ocp = problem.ocp
        self.setup(ocp)
        if warm is None:
            w0, lg0, lx0 = ocp.initial_guess(*_x0_ref(problem)), None, None
        else:
            w0, lg0, lx0 = warm.x, warm.lam_g, warm.lam_x
        try:
            sol, stats = self._run(problem, np.asarray(w0, float), lg0, lx0)
            return sol, stats, None
        except Exception as exc:  # recorded, never raised
            return None, {}, f"{type(exc).__name__}: {exc}"

    def rti_step(self, problem: OCPProblem, warm: NLPWarmStart) -> tuple[dict | None, dict, str | None]:
        """One real-time iteration (acados' SQP_RTI), see :meth:`gauss_newton_step`."""
        if self.kind != "sqp_rti":
            raise ValueError(f"the RTI step needs an 'acados/sqp_rti' backend, got {self.name!r}")
        return self.gauss_newton_step(problem, warm)

    def gauss_newton_step(self, problem: OCPProblem, warm: NLPWarmStart) -> tuple[dict | None, dict, str | None]:
        """One full Gauss-Newton step from ``warm.x`` (linearise, one QP, x += dx): acados'
        SQP_RTI, or for ``acados/sqp`` its SQP with one iteration (full step unless a
        globalization was set: then the verification below fails). The QP's residuals are
        recomputed from the OCP's own linearisation at ``warm.x`` (``stats["qp_residuals"]``),
        so the step is verified independently of acados."""
        ocp = problem.ocp
        self._qp_setup(ocp)
        w_lin = np.asarray(warm.x, float)
        try:
            if self.kind == "sqp":
                self._h.option("max_iter", 1)
            try:
                sol, stats = self._run(problem, w_lin, warm.lam_g, warm.lam_x)
            finally:
                if self.kind == "sqp":
                    self._h.option("max_iter", self.iteration_limit)
            t_judge = time.perf_counter()
            grad, g, J = self._lin(w_lin, problem.p)
        except Exception as exc:
            return None, {}, f"{type(exc).__name__}: {exc}"
        code, qp_status = stats["acados_status"], stats["qp_status"]
        ok = (code == 0 or (self.kind == "sqp" and code == 2)) and qp_status == 0
        stats.update(iter_count=1, success=ok, status=Status.OPTIMAL if ok else stats["status"])
        if not ok and qp_status:
            stats["return_status"] = f"{stats['return_status']} (HPIPM status {qp_status})"
        d, la, lx = sol["x"] - w_lin, sol["lam_g"], sol["lam_x"]
        Hd = self._H @ d
        grad_lag = Hd + grad + J.T @ la + lx
        stats["qp_residuals"] = kkt_measures(d, J @ d, grad_lag, la, lx, ocp.lbg - g, ocp.ubg - g,
                                             ocp.lbx - w_lin, ocp.ubx - w_lin)
        stats["qp_objective"] = float(0.5 * d @ Hd + grad @ d)
        stats["verify_time"] = time.perf_counter() - t_judge  # the suite's own linearisation and residuals
        return sol, stats, None

    def close(self) -> None:
        """Drop the generated solver and the OCP it holds."""
        self._ocp = self._h = self._lin = None
        self._solver = None


def _check_options(kind: str, opts: dict) -> dict:
    out = {}
    for key, value in opts.items():
        typ, kinds = RUNTIME_OPTIONS.get(key, (None, ()))
        if kind not in kinds:
            usable = sorted(k for k, (_, ks) in RUNTIME_OPTIONS.items() if kind in ks)
            raise ValueError(f"acados/{kind} has no run-time option {key!r}; choose from {', '.join(usable)} "
                             "(and cond_N, the partial condensing horizon)")
        if typ is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, typ) or isinstance(value, bool):
            raise ValueError(f"acados option {key!r} must be a {typ.__name__}, got {value!r}")
        out[key] = value.lower() if typ is str else value
    return out


class _Linearisation:
    """``ocp.jac_fg_fn`` evaluated into preallocated arrays (CasADi's FunctionBuffer):
    (grad f, g, J as CSC) at (w, p) without DM conversions, which cost more than the
    evaluation itself at N = 50 (tens of ms)."""

    def __init__(self, ocp: MultipleShootingOCP) -> None:
        fn = ocp.jac_fg_fn
        self.ocp = ocp
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._out = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, o in enumerate(self._out):
            self._buf.set_res(i, memoryview(o))
        self._rows = [np.asarray(fn.sparsity_out(i).row(), int) for i in range(fn.n_out())]
        self._dense = [fn.sparsity_out(i).is_dense() for i in range(fn.n_out())]
        spJ = fn.sparsity_out(3)
        self._Jshape, self._Jcol = spJ.shape, np.asarray(spJ.colind(), int)

    def _vector(self, i: int, n: int) -> np.ndarray:
        if self._dense[i]:
            return self._out[i].copy()
        v = np.zeros(n)
        v[self._rows[i]] = self._out[i]
        return v

    def __call__(self, w: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, sp.csc_matrix]:
        self._args[0][:] = w
        self._args[1][:] = p
        self._eval()
        J = sp.csc_matrix((self._out[3].copy(), self._rows[3], self._Jcol), shape=self._Jshape)
        return self._vector(1, self.ocp.n_w), self._vector(2, self.ocp.n_g), J


def _x0_ref(problem: OCPProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x0, X_ref, U_ref) back from a parameter vector."""
    ocp, p = problem.ocp, np.asarray(problem.p, float)
    nx, nu, N = ocp.nx, ocp.nu, ocp.N
    return p[:nx], p[nx:nx + (N + 1) * nx].reshape(N + 1, nx), p[nx + (N + 1) * nx:].reshape(N, nu)
