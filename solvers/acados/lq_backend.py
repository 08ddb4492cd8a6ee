"""``acados/hpipm``: the linear MPC through acados, an LQ backend (``accepts = "lq"``) beside
``hpipm`` (CasADi's plugin) and ``riccati``.

It takes the LQ problem itself (an :class:`solvers.lq.LQData`; sessions pass
``ParametricQP.lq``) and solves it as an acados OCP generated once per structure
(:mod:`solvers.acados.build`): one real-time iteration (``SQP_RTI``) of an OCP with linear
dynamics and a linear least-squares cost is exactly one QP, the LQ problem, solved by
HPIPM's Riccati-based IPM on the partially condensed QP (horizon ``cond_N``, default
``build.cond_N``: ceil(N / 3) stages, measured there).

- dynamics ``x+ = A_k x + B_k u + c_k``, with ``[vec(A_k), vec(B_k), c_k]`` the stage's
  parameters (set when they change), so one build serves every linearisation;
- cost ``LINEAR_LS`` with ``W_k = blkdiag(Q_k, R_k)`` and ``yref_k`` solving
  ``W_k yref_k = -[q_k; r_k]`` (the LQ cost up to a constant; this needs ``[q_k; r_k]`` in
  the range of ``W_k``, always so for positive definite weights; otherwise the solve is
  refused with that reason), time step 1 (acados scales stage costs by it);
- x0 as the bounds of stage 0; input bounds as ``idxbu``; hard state bounds as ``idxbx``,
  soft ones in ``idxsbx`` (one slack per side in acados, one shared slack in the LQ
  problem: ``s = sl + su``); C/D rows as polytopic rows. A pair of rows that are each
  other's negation (``D = [G; -G]``, the rotor limits of the LMPC) becomes one two-sided
  row, whose lower side is the second row (its multiplier is the lower side's, its slack
  ``sl``): an absent side would be a bound at ``INF`` (see :mod:`solvers.acados.build`).

The answer is returned in the sparse QP form's variables and multipliers (qpsolvers'
conventions; ``ParametricQP`` documents the layout: dynamics multipliers ``y_k = -pi_k``,
G rows ``z >= 0``, box multipliers ``z_box`` positive on an upper bound), so the session
judges it with the same residuals as every QP backend on the sparse QP it compiles after
the clock has stopped. Move blocking is refused (it couples stages). Tolerances as for
``hpipm`` (``solvers.backends.hpipm_ocp.hpipm_options``): the residuals a decade and the
complementarity low enough for the session's summed duality gap (``_set_options``).
HPIPM runs in its SPEED mode on the partially condensed QP; a QP it stops on at "minimum
step length" or NaN is solved again by a second solver generated as ``FALLBACK`` says
(ROBUST mode, no condensing), both attempts counted (``AcadosLQBackend._solve_again``).

Warm starts (``warm_starts = True``: a session hands each solve the previous answer): when
the warm start is this solver's own last answer, and HPIPM solved that QP, HPIPM starts
from its previous QP solution, primal and dual, which acados keeps in the QP solver's
memory (``qp_warm_start = 2``, and ``warm_start_first_qp`` since the one QP of a real-time
iteration is its first); else it starts cold: the first solve, a new structure, after a
failed QP, a warm start from elsewhere (acados 0.2.2 cannot be handed a QP solution), or
none asked for. ``extra["warm_start"]`` says which.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..backends import Backend, RawSolution, WarmStart
from ..backends.options import gap_tolerances
from ..types import Profile, Status, all_finite
from . import build
from .build import COMP_FLOOR, INF, Build, Handle, StageBuffers, column_major
from .lq_layout import _acados_ocp, _Form, _model_functions, _same, _same_structure, _sided

__all__ = ["AcadosLQBackend"]

#: HPIPM's return codes (hpipm_common.h)
_QP_STATUS = {0: ("success", Status.OPTIMAL), 1: ("maximum iterations reached", Status.MAX_ITER),
              2: ("minimum step length", Status.INACCURATE), 3: ("NaN in the computations", Status.ERROR)}
#: HPIPM's failures that are solved again by the ``FALLBACK`` solver
_RETRY = (2, 3)
#: the second solver's generation: ROBUST mode (not BALANCE: on ``tests``' large-cost LQ at
#: the "high" profile BALANCE fails too) on the uncondensed QP (condensed, ROBUST failed 36
#: of the step QPs of ``sqp/acados/hpipm`` on the first 60 steps of t5.2-spiral, which SPEED
#: had failed too; uncondensed, none)
FALLBACK = {"hpipm_mode": "ROBUST", "condense": False}
# LQData fields whose values are set once per structure (the rest change every solve)
_DATA = ("Q", "R", "u_lb", "u_ub", "x_lb", "x_ub", "C", "D", "d", "rho", "rho_quad")


class AcadosLQBackend(Backend):
    """acados (SQP_RTI on a linear model: one HPIPM QP) for LQ problems (module docstring).

    ``hpipm_mode`` (SPEED, SPEED_ABS, BALANCE, ROBUST) and the condensing (``condense``:
    HPIPM on ``cond_N`` stages, default ``build.cond_N``; else on all N) are part of the
    generated solver. The default mode is SPEED: on the LMPC (t5.1-eight, N = 50, 140
    steps) it took 7 iterations a step (median) against 16 in BALANCE or ROBUST, every
    answer verified at the default, "mid" and "high" profiles. SPEED_ABS (HPIPM's absolute
    formulation) took 17 iterations and 1.55x SPEED's solve time, paired on the same 150
    states, and the suite verified none of its answers (BALANCE: 2.2x, all verified). With
    ``fallback``, a QP it fails is solved again by a solver generated as ``FALLBACK`` says
    (:meth:`_solve_again`). ``warm_start=False`` keeps every solve cold (module docstring:
    when a solve is warm-started)."""

    accepts = "lq"
    warm_starts = True

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None, *,
                 hpipm_mode: str = "SPEED", cond_N: int | None = None, condense: bool = True,
                 fallback: bool = True, warm_start: bool = True) -> None:
        super().__init__(name, profile, time_limit)
        if cond_N is not None:
            build.check_cond_N(cond_N)  # (and against N when the structure is known)
        self.hpipm_mode, self.cond_N = hpipm_mode.upper(), cond_N
        self.condense, self.has_fallback = condense, fallback
        self._stages = 0  # the stages of the QP HPIPM solves (cond_N of the built solver)
        self.build: Build | None = None
        self._lq: Any = None
        self._form: _Form | None = None
        self._h: Handle | None = None
        self._dyn: tuple | None = None
        self._built_unreported = False
        self._fallback: AcadosLQBackend | None = None  # the FALLBACK solver (prepare or first use)
        self.warm_start = warm_start
        self._answer: np.ndarray | None = None  # x of the last answer HPIPM solved (identity)

    # ------------------------------------------------------------------ structure and data
    def _prepare(self, lq: Any) -> str:
        """Make the solver current for ``lq``: "vectors" (x0, q, r, c, or A, B: run-time
        values), "values" (new weights, bounds or rows of the same structure), "setup"."""
        old = self._lq
        same_struct = old is not None and old.N == lq.N and old.nx == lq.nx and old.nu == lq.nu and \
            old.nc == lq.nc and _same_structure(old, lq, self._form.rows)
        if same_struct and all(_same(getattr(old, f), getattr(lq, f)) for f in _DATA):
            self._lq = lq
            return "vectors"
        if not same_struct:
            form = _Form(lq)
            st = form.structure(self.hpipm_mode, self.cond_N if self.condense else lq.N)
            self._stages = st["cond_N"]
            solver, self.build = build.solver(st, lambda name: _acados_ocp(name, form, st),
                                              lambda name: _model_functions(name, form))
            self._solver, self._h, self._form, self._dyn = solver, Handle(solver), form, None
            self._answer = None  # a new solver: no QP solution yet
            self._set_options(form)
            lam = [self._h.dim(k, "lam") for k in range(lq.N + 1)]
            if lam != [form.lam_size(k) for k in range(lq.N + 1)]:
                raise RuntimeError(f"acados' multiplier sizes {lam} differ from the layout's: the generated "
                                   "solver does not match this LQ problem")
            N, nx, nu = lq.N, lq.nx, lq.nu
            ns = [form.ns(k) for k in range(N + 1)]
            self._bufs = StageBuffers(self._h, {b"lam": lam, b"u": [nu] * N + [0], b"x": [0] + [nx] * N,
                                                b"pi": [nx] * N + [0], b"sl": ns, b"su": ns})
        self._set_data(lq, old if same_struct else None)  # (the form's layout depends on the structure only)
        self._lq = lq
        return "values" if same_struct else "setup"

    def _set_options(self, form: _Form) -> None:
        """HPIPM's tolerances at the profile (module docstring). The complementarity: HPIPM
        bounds each pair, the session's duality gap sums them (qpsolvers' definition), so
        each pair gets tol / (10 m), m the pairs (sides and slack bounds) of the horizon,
        and at most tol / 100 (measured on t5.2-spiral's LMPC, N = 50, 1500 steps, default
        profile: 32 steps' gaps over its 1e-3 with tol / 100 alone, 10 with tol / 1000, 2
        with this; median HPIPM iterations 6 and solver time the same for all three). The
        stationarity is at most tol / 100, since the gap also sums x'r (2 steps to 0 there).
        Both bounds are ``options.gap_tolerances``, shared with ``hpipm``."""
        p = self.profile
        tol = p.tol if p.eps_abs is None else p.eps_abs
        stat, comp = gap_tolerances(p, sum(form.lam_size(k) for k in range(form.N + 1)) // 2)
        comp = max(comp, COMP_FLOOR if form.absent else 0.0)
        for field, value in (("qp_tol_stat", stat), ("qp_tol_eq", tol / 10), ("qp_tol_ineq", tol / 10),
                             ("qp_tol_comp", comp), ("qp_iter_max", p.max_iter or 100)):
            self._h.option(field, value)

    def _set_data(self, lq: Any, old: Any = None) -> None:
        """Weights, bounds, rows and slack penalties: the groups whose fields differ from
        ``old``'s (all without ``old``). The tension rows of Table 5.2 change at every step
        while the weights and bounds stay: setting only the rows keeps the weights'
        pseudo-inverses and 300 per-stage calls out of the step."""
        changed = lambda *fields: old is None or not all(_same(getattr(old, f), getattr(lq, f)) for f in fields)
        if changed("Q", "R"):
            self._set_weights(lq)
        if changed("u_lb", "u_ub", "x_lb", "x_ub"):
            self._set_bounds(lq)
        if self._form.ng and changed("C", "D", "d"):
            self._set_rows(lq)
        if changed("rho", "rho_quad"):
            self._set_penalties(lq)

    def _set_weights(self, lq: Any) -> None:
        h, N, nx, nu = self._h, lq.N, lq.nx, lq.nu
        Z = np.zeros((nx, nu))
        W = np.stack([np.block([[lq.Q[k], Z], [Z.T, lq.R[k]]]) for k in range(N)])
        WN = lq.Q[N]
        Wp, WNp = np.linalg.pinv(W), np.linalg.pinv(WN)
        # _set_vectors' one product per step: [y; off] = [-W^+; I - W W^+] g, where g is in
        # the range of W iff off = (I - W W^+) g = 0; off is left out where every W_k is
        # nonsingular (the usual case: every g is in the range); the same W at every stage
        # (also usual): one (N, n) x (n, m) product, else one per stage
        Z, ZN = np.eye(nx + nu) - np.matmul(W, Wp), np.eye(nx) - WN @ WNp
        M = -Wp if max(np.abs(Z).max(), np.abs(ZN).max()) < 1e-12 else np.concatenate([-Wp, Z], axis=1)
        same = bool(np.all(M == M[0]))
        self._Wmap = (np.ascontiguousarray(M[0].T) if same else M, same, -WNp, ZN if M.shape[1] > nx + nu else None)
        for k in range(N + 1):
            h.cost(k, b"W", column_major(W[k] if k < N else WN))

    def _set_bounds(self, lq: Any) -> None:
        h, f, N, nx, nu = self._h, self._form, lq.N, lq.nx, lq.nu
        ulb, uub = _sided(lq.u_lb, -1, (N, nu)), _sided(lq.u_ub, 1, (N, nu))
        xlb, xub = _sided(lq.x_lb, -1, (N, nx)), _sided(lq.x_ub, 1, (N, nx))
        for k in range(N + 1):
            if k < N and len(f.ibu):
                h.constraint(k, b"lbu", np.ascontiguousarray(ulb[k, f.ibu]))
                h.constraint(k, b"ubu", np.ascontiguousarray(uub[k, f.ibu]))
            if k >= 1 and len(f.ibx):
                h.constraint(k, b"lbx", np.ascontiguousarray(xlb[k - 1, f.ibx]))
                h.constraint(k, b"ubx", np.ascontiguousarray(xub[k - 1, f.ibx]))

    def _set_rows(self, lq: Any) -> None:
        """C, D (column-major per stage), lg, ug of stages 0..N-1, one call per field."""
        h, r, N, ng = self._h, self._form.rows, lq.N, self._form.ng
        h.constraint_stages(b"C", np.swapaxes(lq.C[:, r.up], 1, 2).ravel(), [ng * lq.nx] * N)
        h.constraint_stages(b"D", np.swapaxes(lq.D[:, r.up], 1, 2).ravel(), [ng * lq.nu] * N)
        d_up = lq.d[:, r.up]
        ug = np.where(np.isfinite(d_up), d_up, INF)
        lo = np.where(r.lo >= 0, -lq.d[:, np.maximum(r.lo, 0)], -np.inf)
        lg = np.where(np.isfinite(lo), lo, -INF)
        h.constraint_stages(b"lg", lg.ravel(), [ng] * N)
        h.constraint_stages(b"ug", ug.ravel(), [ng] * N)

    def _set_penalties(self, lq: Any) -> None:
        h, f, N, nx = self._h, self._form, lq.N, lq.nx
        r, rho, rq = f.rows, lq.rho, lq.rho_quad
        for k in range(N + 1):
            zl, zu, Zl, Zu = [], [], [], []
            if k >= 1 and f.nsbx:
                i = f.ibx[f.soft_x]
                zl.append(rho[i]); zu.append(rho[i]); Zl.append(rq[i]); Zu.append(rq[i])
            if k < N and f.nsg:
                up, lo = r.up[f.soft_g], r.lo[f.soft_g]
                lo_ = np.where(lo >= 0, lo, up)  # an absent lower side: any positive weight (its slack stays 0)
                zu.append(rho[nx + up]); zl.append(rho[nx + lo_]); Zu.append(rq[nx + up]); Zl.append(rq[nx + lo_])
            if zl:
                for fld, v in ((b"zl", zl), (b"zu", zu), (b"Zl", Zl), (b"Zu", Zu)):
                    h.cost(k, fld, np.ascontiguousarray(np.concatenate(v), float))

    def _set_vectors(self, lq: Any) -> None:
        """x0, the references for q, r, and the dynamics' parameters (when they changed)."""
        h, N, nx = self._h, lq.N, lq.nx
        M, same, WNp, ZN = self._Wmap
        g = np.concatenate([lq.q[:N], lq.r], axis=1)
        yo = g @ M if same else np.matmul(M, g[:, :, None])[:, :, 0]
        n, qN = g.shape[1], lq.q[N]
        y, yN = yo[:, :n], WNp @ qN
        if ZN is not None:  # some W_k singular: is every g_k in its range?
            off = np.abs(yo[:, n:])  # the part of g outside W's range
            off[0, :nx] = 0.0  # x_0 is fixed: its cost term is a constant
            res = max(off.max(), np.abs(ZN @ qN).max())
            if res > 1e-9 * max(1.0, np.abs(g).max(), np.abs(qN).max()):
                k = int(np.argmax(off[1:].max(axis=1))) + 1
                raise ValueError(f"acados/hpipm: a linear cost term [q_k; r_k] (e.g. k = {k}) is not in the "
                                 "range of blkdiag(Q_k, R_k), which acados' least-squares cost needs; use hpipm "
                                 "or a QP backend for this problem")
        h.cost_stages(b"yref", np.concatenate([y.ravel(), yN]), [nx + lq.nu] * N + [nx])
        x0 = np.ascontiguousarray(lq.x0, float)
        h.constraint(0, b"lbx", x0)
        h.constraint(0, b"ubx", x0)
        dyn = self._dyn
        if dyn is None or not (_same(dyn[0], lq.A) and _same(dyn[1], lq.B) and _same(dyn[2], lq.c)):
            for k in range(N):
                h.params(k, np.concatenate([lq.A[k].ravel(order="F"), lq.B[k].ravel(order="F"), lq.c[k]]))
            self._dyn = (lq.A, lq.B, lq.c)

    # ------------------------------------------------------------------ solve
    def prepare(self, problem: Any) -> None:
        """Generate and build (or load from the cache) the solver for this LQData's layout
        now, and the ``FALLBACK`` one, so that no build falls in a solve."""
        if problem.blocks is None:  # (a session hands LQ backends LQData only)
            self._built_unreported = self._prepare(problem) == "setup"
            if self.has_fallback:
                self._fallback_solver().prepare(problem)

    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """Solve an LQData with the generated acados solver, rebuilt only when the layout changes."""
        if problem.blocks is not None:
            return RawSolution(Status.ERROR, message="acados/hpipm: move blocking couples stages; use a QP backend")
        t0 = time.perf_counter()
        try:
            how = self._prepare(problem)
            self._set_vectors(problem)
        except ValueError as exc:
            return RawSolution(Status.ERROR, message=str(exc))
        warm_started = self._set_warm(warm)
        setup_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        code = self._h.solve()
        solve_time = self._h.solve_time(time.perf_counter() - t1)
        stat = self._h.statistics()
        qp_status, qp_iter = int(stat[1, -1]), int(stat[2, -1])
        text, status = _QP_STATUS.get(qp_status, (f"HPIPM status {qp_status}", Status.ERROR))
        if code not in (0, 2) and status is Status.OPTIMAL:
            text, status = f"acados status {code}", Status.ERROR
        extra: dict[str, Any] = {"update": how, "acados_status": code, "warm_start": warm_started}
        self._answer = None
        if (how == "setup" or self._built_unreported) and self.build is not None:
            extra["build"] = dict(self.build.__dict__)  # the first solve reports a build done in prepare
        self._built_unreported = False
        if qp_status in _RETRY and self.has_fallback:
            failed = f"{self.hpipm_mode} on {self._stages} of {problem.N} stages: {text} after {qp_iter} iterations"
            return self._solve_again(problem, warm, failed, qp_iter, setup_time, solve_time, extra)
        out = RawSolution(status, iterations=qp_iter, setup_time=setup_time, solve_time=solve_time,
                          message=text, extra=extra)
        if status not in (Status.ERROR, Status.INFEASIBLE):
            x, y, z, z_box = self._unpack(problem)
            if all_finite(x):
                out.x, out.y, out.z, out.z_box = x, y, z, z_box
                if qp_status == 0:
                    self._answer = x
        return out

    def _set_warm(self, warm: WarmStart | None) -> bool:
        """HPIPM warm-started from its previous QP solution iff ``warm`` is this solver's last
        answer (module docstring). Returns whether."""
        on = self.warm_start and warm is not None and self._answer is not None and warm.x is self._answer
        self._h.warm_start(on)
        return on

    def _solve_again(self, problem: Any, warm: WarmStart | None, failed: str, iters: int,
                     setup_time: float, solve_time: float, extra: dict) -> RawSolution:
        """The answer of a second solver, generated as ``FALLBACK`` says (in :meth:`prepare`,
        else on first use; cached on disk like any other), to a QP this one failed. Both
        attempts' iterations and times are counted, and ``extra["fallback"]`` says what
        failed. Measured on the step QPs of ``sqp/acados/hpipm`` from t5.2-spiral's far start
        (N = 50, asked for 1e-7), first 60 steps: SPEED alone failed a step QP in 39 of them,
        ending their SQP solves; with the fallback, ROBUST solved all 197 QPs SPEED failed
        and 9 steps stayed unverified, all at the SQP's iteration limit; both solvers
        uncondensed then. With SPEED condensed (session 17): 10, against 5 for ``sqp/hpipm``
        and ``sqp/clarabel``, all at the SQP's iteration limit. Switching the built solver's
        mode at run time (``qp_hpipm_mode``) is not the same: after a failed SPEED solve it
        failed again on a QP that a generated BALANCE or ROBUST solver solves."""
        out = self._fallback_solver().solve(problem, warm)
        out.iterations = (out.iterations or 0) + iters
        out.setup_time += setup_time
        out.solve_time += solve_time
        built = out.extra.pop("build", None)
        out.extra = {**extra, **out.extra, "fallback": failed, **({"fallback_build": built} if built else {})}
        return out

    def _fallback_solver(self) -> AcadosLQBackend:
        """The ``FALLBACK`` backend beside this one (made on first use)."""
        if self._fallback is None:
            self._fallback = AcadosLQBackend(self.name, self.profile, self.time_limit, fallback=False, **FALLBACK)
        return self._fallback

    def _unpack(self, lq: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """(x, y, z, z_box) of the sparse QP form from acados' iterate (module docstring)."""
        f, m, bufs = self._form, self._form.maps, self._bufs
        qp = f.qp
        lam = bufs.read(b"lam")
        x = np.zeros(qp.n_vars)
        x[m.x_u] = bufs.read(b"u")[:-1]
        x[m.x_x] = bufs.read(b"x")[:-1]
        if len(m.s_dst):
            x[m.s_dst] = bufs.read(b"sl")[m.s_l] + bufs.read(b"su")[m.s_u]
        y = -bufs.read(b"pi")[:-1]
        z = None
        if qp.G is not None:
            z = np.zeros(qp.n_ineq)
            z[m.z_dst] = lam[m.z_src]
        z_box = None
        if qp._lb is not None or qp._ub is not None:
            z_box = np.zeros(qp.n_vars)
            z_box[m.b_dst] = lam[m.b_up] - lam[m.b_lo]
            z_box[m.m_dst] = -np.minimum(lam[m.m_a], lam[m.m_b])
        return x, y, z, z_box

    def close(self) -> None:
        """Drop the acados solvers and their handles (the built libraries stay on disk)."""
        if self._fallback is not None:
            self._fallback.close()
            self._fallback = None
        self._solver = self._h = None
        self._lq = self._form = None
