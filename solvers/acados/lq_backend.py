"""``acados/hpipm``: the linear MPC through acados, an LQ backend (``accepts = "lq"``) beside
``hpipm`` (CasADi's plugin) and ``riccati``.

It takes the LQ problem itself (an :class:`solvers.lq.LQData`; sessions pass
``ParametricQP.lq``) and solves it as an acados OCP generated once per structure
(:mod:`solvers.acados.build`): one real-time iteration (``SQP_RTI``) of an OCP with linear
dynamics and a linear least-squares cost is exactly one QP, the LQ problem, solved by
HPIPM's Riccati-based IPM (partial condensing, horizon ``cond_N``, default N: none).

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
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..backends import Backend, RawSolution, WarmStart, _lq_module
from ..types import Profile, Status
from . import build
from .build import COMP_FLOOR, INF, Build, Handle, StageBuffers, column_major

__all__ = ["AcadosLQBackend"]

#: HPIPM's return codes (hpipm_common.h)
_QP_STATUS = {0: ("success", Status.OPTIMAL), 1: ("maximum iterations reached", Status.MAX_ITER),
              2: ("minimum step length", Status.INACCURATE), 3: ("NaN in the computations", Status.ERROR)}
# LQData fields whose values are set once per structure (the rest change every solve)
_DATA = ("Q", "R", "u_lb", "u_ub", "x_lb", "x_ub", "C", "D", "d", "rho", "rho_quad")


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    return a is b or (np.shape(a) == np.shape(b) and np.array_equal(a, b))


@dataclass
class _Rows:
    """The C/D rows as acados rows: ``up[j]`` the LQ row giving row j's upper side (d),
    ``lo[j]`` the LQ row giving its lower side (-d of the negated twin), -1 where absent."""

    up: np.ndarray
    lo: np.ndarray

    @classmethod
    def of(cls, lq: Any) -> "_Rows":
        if lq.d is None:
            return cls(np.zeros(0, int), np.zeros(0, int))
        fin = np.isfinite(lq.d).any(axis=0)
        rows = [i for i in range(lq.nc) if fin[i]]
        used: set[int] = set()
        up, lo = [], []
        for i in rows:
            if i in used:
                continue
            used.add(i)
            twin = next((j for j in rows if j not in used and lq.soft_cd[j] == lq.soft_cd[i]
                         and np.array_equal(lq.C[:, j], -lq.C[:, i]) and np.array_equal(lq.D[:, j], -lq.D[:, i])),
                        -1)
            if twin >= 0:
                used.add(twin)
            up.append(i)
            lo.append(twin)
        return cls(np.array(up, int), np.array(lo, int))


class _Form:
    """The acados layout of one LQ structure and the maps to the sparse QP form."""

    def __init__(self, lq: Any) -> None:
        N, nx, nu = lq.N, lq.nx, lq.nu
        self.qp = _lq_module().ParametricQP(lq, "sparse")  # for its variable and row layout
        fin = lambda b, n: np.zeros(n, bool) if b is None else np.isfinite(b).any(axis=0)  # noqa: E731
        self.ibu = np.flatnonzero(fin(lq.u_lb, nu) | fin(lq.u_ub, nu))
        bx = fin(lq.x_lb, nx) | fin(lq.x_ub, nx)
        self.ibx = np.flatnonzero(bx)
        self.soft_x = np.array([bool(lq.soft_x[i]) for i in self.ibx], bool)
        self.rows = _Rows.of(lq)
        ng = len(self.rows.up)
        self.soft_g = np.array([bool(lq.soft_cd[i]) for i in self.rows.up], bool)
        self.nsbx, self.nsg = int(self.soft_x.sum()), int(self.soft_g.sum())
        self.N, self.nx, self.nu, self.ng = N, nx, nu, ng
        self.np = nx * nx + nx * nu + nx
        self.cd_rows = _cd_rows(lq)
        self.up_rows, self.lo_rows = _state_rows(self.qp)
        sides = [(lq.u_lb, self.ibu), (lq.u_ub, self.ibu), (lq.x_lb, self.ibx), (lq.x_ub, self.ibx)]
        self.maps = self._maps()
        self.absent = (any(len(i) and (b is None or not np.isfinite(b[:, i]).all()) for b, i in sides)
                       or bool(np.any(self.rows.lo < 0))
                       or (ng > 0 and not np.isfinite(lq.d[:, self.rows.up]).all()))

    def structure(self, hpipm_mode: str, cond_N: int | None) -> dict:
        return {"kind": "lq", "nx": self.nx, "nu": self.nu, "N": self.N, "ng": self.ng, "idxbu": self.ibu,
                "idxbx": self.ibx, "idxsbx": np.flatnonzero(self.soft_x), "idxsg": np.flatnonzero(self.soft_g),
                "hpipm_mode": hpipm_mode, "cond_N": int(cond_N or self.N)}

    def ns(self, k: int) -> int:
        """Slacks of acados stage k: soft bx (not at stage 0), then soft g (not at N)."""
        return (self.nsbx if k >= 1 else 0) + (self.nsg if k < self.N else 0)

    def lam_size(self, k: int) -> int:
        N = self.N
        nb = (len(self.ibu) if k < N else 0) + (self.nx if k == 0 else len(self.ibx))
        return 2 * (nb + (self.ng if k < N else 0)) + 2 * self.ns(k)

    def _maps(self) -> "_Maps":
        """The gathers of :meth:`AcadosLQBackend._unpack` (acados' lam per stage:
        [lbu, lbx, lg, ubu, ubx, ug, ls, us]; slacks: soft bx, then soft g)."""
        qp, soft, r = self.qp, self.qp._soft, self.rows
        N, nbu, ng, nsbx = self.N, len(self.ibu), self.ng, self.nsbx
        parts: dict[str, list] = {k: [] for k in _Maps.__dataclass_fields__ if k not in ("x_u", "x_x")}
        add = lambda **kw: [parts[k].append(np.asarray(v, int).ravel()) for k, v in kw.items()]  # noqa: E731
        hard = np.flatnonzero(~self.soft_x)
        spos = np.flatnonzero(self.soft_x)
        comps = self.ibx[spos]
        off = soff = 0
        for k in range(N + 1):
            nbu_k = nbu if k < N else 0
            nbx_k = self.nx if k == 0 else len(self.ibx)
            ng_k = ng if k < N else 0
            nb = nbu_k + nbx_k
            half = nb + ng_k
            ns_k = self.ns(k)
            ls0, us0 = off + 2 * half, off + 2 * half + ns_k
            if nbu_k:
                add(b_dst=qp.u_index[k, self.ibu], b_up=off + half + np.arange(nbu), b_lo=off + np.arange(nbu))
            if k >= 1:
                if len(hard):
                    add(b_dst=qp.x_index[k - 1, self.ibx[hard]], b_up=off + half + nbu_k + hard,
                        b_lo=off + nbu_k + hard)
                if nsbx:
                    j = np.arange(nsbx)
                    idx = soft.x_map[k - 1, comps]
                    ok = idx >= 0
                    add(s_dst=qp.slack_index[idx[ok]], s_l=soff + j[ok], s_u=soff + j[ok],
                        m_dst=qp.slack_index[idx[ok]], m_a=ls0 + j[ok], m_b=us0 + j[ok])
                    for rows, base in ((self.up_rows, off + half + nbu_k), (self.lo_rows, off + nbu_k)):
                        rr = rows[k - 1, comps]
                        add(z_dst=rr[rr >= 0], z_src=(base + spos)[rr >= 0])
            if ng_k:
                jg = np.arange(ng)
                rr = self.cd_rows[k, r.up]
                add(z_dst=rr[rr >= 0], z_src=(off + half + nb + jg)[rr >= 0])
                rr = np.where(r.lo >= 0, self.cd_rows[k, np.maximum(r.lo, 0)], -1)
                add(z_dst=rr[rr >= 0], z_src=(off + nb + jg)[rr >= 0])
                if self.nsg:
                    o = nsbx if k >= 1 else 0
                    j = o + np.arange(self.nsg)
                    up, lo = r.up[self.soft_g], r.lo[self.soft_g]
                    iu = soft.cd_map[k, up]
                    m = iu >= 0
                    add(s_dst=qp.slack_index[iu[m]], s_l=np.full(m.sum(), -1), s_u=soff + j[m],
                        m_dst=qp.slack_index[iu[m]], m_a=us0 + j[m], m_b=us0 + j[m])
                    il = np.where(lo >= 0, soft.cd_map[k, np.maximum(lo, 0)], -1)
                    m = il >= 0
                    add(s_dst=qp.slack_index[il[m]], s_l=soff + j[m], s_u=np.full(m.sum(), -1),
                        m_dst=qp.slack_index[il[m]], m_a=ls0 + j[m], m_b=ls0 + j[m])
            off += self.lam_size(k)
            soff += ns_k
        cat = {k: np.concatenate(v).astype(int) if v else np.zeros(0, int) for k, v in parts.items()}
        return _Maps(x_u=qp.u_index.ravel(), x_x=qp.x_index.ravel(), **cat)


def _sided(v: np.ndarray | None, sign: float, shape) -> np.ndarray:
    return np.full(shape, sign * INF) if v is None else np.where(np.isfinite(v), v, sign * INF)


@dataclass(frozen=True)
class _Maps:
    """Gathers from acados' stage-major buffers (index -1: an absent entry, read as 0):
    ``x[x_u] = u``, ``x[x_x] = x`` (stages 1..N), ``x[s_dst] = sl[s_l] + su[s_u]``,
    ``z[z_dst] = lam[z_src]``, ``z_box[b_dst] = lam[b_up] - lam[b_lo]``,
    ``z_box[m_dst] = -min(lam[m_a], lam[m_b])`` (the slacks' bounds), ``y = -pi``."""

    x_u: np.ndarray
    x_x: np.ndarray
    s_dst: np.ndarray
    s_l: np.ndarray
    s_u: np.ndarray
    z_dst: np.ndarray
    z_src: np.ndarray
    b_dst: np.ndarray
    b_up: np.ndarray
    b_lo: np.ndarray
    m_dst: np.ndarray
    m_a: np.ndarray
    m_b: np.ndarray


class AcadosLQBackend(Backend):
    """acados (SQP_RTI on a linear model: one HPIPM QP) for LQ problems (module docstring).

    ``hpipm_mode`` (SPEED, BALANCE, ROBUST; default SPEED, as ``hpipm``) and ``cond_N``
    are part of the generated solver."""

    accepts = "lq"

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None, *,
                 hpipm_mode: str = "SPEED", cond_N: int | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self.hpipm_mode, self.cond_N = hpipm_mode.upper(), cond_N
        self.build: Build | None = None
        self._lq: Any = None
        self._form: _Form | None = None
        self._h: Handle | None = None
        self._dyn: tuple | None = None

    # ------------------------------------------------------------------ structure and data
    def _prepare(self, lq: Any) -> str:
        """Make the solver current for ``lq``: "vectors" (x0, q, r, c, or A, B: run-time
        values), "values" (new weights, bounds or rows of the same structure), "setup"."""
        old = self._lq
        same_struct = old is not None and old.N == lq.N and old.nx == lq.nx and old.nu == lq.nu and \
            old.nc == lq.nc and _same_structure(old, lq)
        if same_struct and all(_same(getattr(old, f), getattr(lq, f)) for f in _DATA):
            self._lq = lq
            return "vectors"
        if not same_struct:
            form = _Form(lq)
            st = form.structure(self.hpipm_mode, self.cond_N)
            solver, self.build = build.solver(st, lambda name: _acados_ocp(name, form, st),
                                              lambda name: _model_functions(name, form))
            self._solver, self._h, self._form, self._dyn = solver, Handle(solver), form, None
            self._set_options(form)
            lam = [self._h.dim(k, "lam") for k in range(lq.N + 1)]
            if lam != [form.lam_size(k) for k in range(lq.N + 1)]:
                raise RuntimeError(f"acados' multiplier sizes {lam} differ from the layout's: the generated "
                                   "solver does not match this LQ problem")
            N, nx, nu = lq.N, lq.nx, lq.nu
            ns = [form.ns(k) for k in range(N + 1)]
            self._bufs = StageBuffers(self._h, {b"lam": lam, b"u": [nu] * N + [0], b"x": [0] + [nx] * N,
                                                b"pi": [nx] * N + [0], b"sl": ns, b"su": ns})
        self._set_data(lq)  # (the form's layout depends on the structure only)
        self._lq = lq
        return "values" if same_struct else "setup"

    def _set_options(self, form: _Form) -> None:
        """HPIPM's tolerances at the profile (module docstring). The complementarity: HPIPM
        bounds each pair, the session's duality gap sums them (qpsolvers' definition), so
        each pair gets tol / (10 m), m the pairs (sides and slack bounds) of the horizon,
        and at most tol / 100 (measured on t5.2-spiral's LMPC, N = 50, 1500 steps, default
        profile: 32 steps' gaps over its 1e-3 with tol / 100 alone, 10 with tol / 1000, 2
        with this; median HPIPM iterations 6 and solver time the same for all three)."""
        p = self.profile
        tol = p.tol if p.eps_abs is None else p.eps_abs
        pairs = sum(form.lam_size(k) for k in range(form.N + 1)) // 2
        comp = max(min(tol / 100, tol / (10 * pairs)), COMP_FLOOR if form.absent else 0.0)
        for field, value in (("qp_tol_stat", tol / 10), ("qp_tol_eq", tol / 10), ("qp_tol_ineq", tol / 10),
                             ("qp_tol_comp", comp), ("qp_iter_max", p.max_iter or 100)):
            self._h.option(field, value)

    def _set_data(self, lq: Any) -> None:
        """Weights, bounds, rows and slack penalties (per structure and value change)."""
        h, f, N, nx, nu = self._h, self._form, lq.N, lq.nx, lq.nu
        Z = np.zeros((nx, nu))
        W = np.stack([np.block([[lq.Q[k], Z], [Z.T, lq.R[k]]]) for k in range(N)])
        WN = lq.Q[N]
        Wp, WNp = np.linalg.pinv(W), np.linalg.pinv(WN)
        self._Wpinv = (Wp, WNp)
        # g is in the range of W iff (I - W W^+) g = 0: the check of _set_vectors, one product
        self._Wnull = (np.eye(nx + nu) - np.matmul(W, Wp), np.eye(nx) - WN @ WNp)
        for k in range(N + 1):
            h.cost(k, b"W", column_major(W[k] if k < N else WN))
        ulb, uub = _sided(lq.u_lb, -1, (N, nu)), _sided(lq.u_ub, 1, (N, nu))
        xlb, xub = _sided(lq.x_lb, -1, (N, nx)), _sided(lq.x_ub, 1, (N, nx))
        r = f.rows
        rho, rq = lq.rho, lq.rho_quad
        for k in range(N + 1):
            if k < N and len(f.ibu):
                h.constraint(k, b"lbu", np.ascontiguousarray(ulb[k, f.ibu]))
                h.constraint(k, b"ubu", np.ascontiguousarray(uub[k, f.ibu]))
            if k >= 1 and len(f.ibx):
                h.constraint(k, b"lbx", np.ascontiguousarray(xlb[k - 1, f.ibx]))
                h.constraint(k, b"ubx", np.ascontiguousarray(xub[k - 1, f.ibx]))
            if k < N and f.ng:
                h.constraint(k, b"C", column_major(lq.C[k][r.up]))
                h.constraint(k, b"D", column_major(lq.D[k][r.up]))
                ug = np.where(np.isfinite(lq.d[k, r.up]), lq.d[k, r.up], INF)
                lo = np.where(r.lo >= 0, -lq.d[k, np.maximum(r.lo, 0)], -np.inf)
                lg = np.where(np.isfinite(lo), lo, -INF)
                h.constraint(k, b"lg", np.ascontiguousarray(lg))
                h.constraint(k, b"ug", np.ascontiguousarray(ug))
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
        (Wp, WNp), (Z, ZN) = self._Wpinv, self._Wnull
        g = np.concatenate([lq.q[:N], lq.r], axis=1)
        y, yN = -np.matmul(Wp, g[:, :, None])[:, :, 0], -WNp @ lq.q[N]
        off = np.abs(np.matmul(Z, g[:, :, None])[:, :, 0])  # the part of g outside W's range
        off[0, :nx] = 0.0  # x_0 is fixed: its cost term is a constant
        res = max(float(off.max()), float(np.max(np.abs(ZN @ lq.q[N]))))
        if res > 1e-9 * max(1.0, float(np.max(np.abs(g))), float(np.max(np.abs(lq.q[N])))):
            k = int(np.argmax(off[1:].max(axis=1))) + 1
            raise ValueError(f"acados/hpipm: a linear cost term [q_k; r_k] (e.g. k = {k}) is not in the range "
                             "of blkdiag(Q_k, R_k), which acados' least-squares cost needs; use hpipm or a QP "
                             "backend for this problem")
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
    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """Solve an LQData with the generated acados solver, rebuilt only when the layout changes."""
        lq_mod = _lq_module()
        if not isinstance(problem, lq_mod.LQData):
            return RawSolution(Status.ERROR, message=(
                f"acados/hpipm solves LQ optimal control problems (solvers.lq.LQData or ParametricQP), "
                f"not a {type(problem).__name__}; pick a QP backend"))
        if problem.blocks is not None:
            return RawSolution(Status.ERROR, message="acados/hpipm: move blocking couples stages; use a QP backend")
        t0 = time.perf_counter()
        try:
            how = self._prepare(problem)
            self._set_vectors(problem)
        except ValueError as exc:
            return RawSolution(Status.ERROR, message=str(exc))
        setup_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        code = self._h.solve()
        solve_time = time.perf_counter() - t1
        stat = self._h.statistics()
        qp_status, qp_iter = int(stat[1, -1]), int(stat[2, -1])
        text, status = _QP_STATUS.get(qp_status, (f"HPIPM status {qp_status}", Status.ERROR))
        if code not in (0, 2) and status is Status.OPTIMAL:
            text, status = f"acados status {code}", Status.ERROR
        extra: dict[str, Any] = {"update": how, "acados_status": code}
        if how == "setup" and self.build is not None:
            extra["build"] = dict(self.build.__dict__)
        out = RawSolution(status, iterations=qp_iter, setup_time=setup_time, solve_time=solve_time,
                          message=text, extra=extra)
        if status not in (Status.ERROR, Status.INFEASIBLE):
            x, y, z, z_box = self._unpack(problem)
            if np.all(np.isfinite(x)):
                out.x, out.y, out.z, out.z_box = x, y, z, z_box
        return out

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
        """Drop the acados solver and its handle (the built library stays on disk)."""
        self._solver = self._h = None
        self._lq = self._form = None


def _same_structure(a: Any, b: Any) -> bool:
    """Whether two LQData of equal sizes give the same acados structure (at once when they
    share the arrays, as the LQData of one problem's steps do)."""
    fields = ("u_lb", "u_ub", "x_lb", "x_ub", "C", "D", "d", "soft_x", "soft_cd")
    if all(getattr(a, f) is getattr(b, f) for f in fields) and a.blocks == b.blocks:
        return True
    fin = lambda v: None if v is None else np.isfinite(v).any(axis=0)  # noqa: E731
    if not (_same(a.soft_x, b.soft_x) and _same(a.soft_cd, b.soft_cd) and (a.blocks == b.blocks)):
        return False
    for f in ("u_lb", "u_ub", "x_lb", "x_ub", "d"):
        if not _same(fin(getattr(a, f)), fin(getattr(b, f))):
            return False
    return a.d is None or (_Rows.of(a).up.tolist() == _Rows.of(b).up.tolist()
                           and _Rows.of(a).lo.tolist() == _Rows.of(b).lo.tolist())


def _cd_rows(lq: Any) -> np.ndarray:
    """G row of each finite C/D row (k, i) of the sparse form, -1 where d is infinite."""
    if lq.d is None:
        return np.zeros((lq.N, 0), int)
    fin = np.isfinite(lq.d)
    out = np.full(fin.shape, -1)
    out[fin] = np.arange(int(fin.sum()))
    return out


def _state_rows(qp: Any) -> tuple[np.ndarray, np.ndarray]:
    """G rows of the soft upper and lower state rows of x_{k+1} (k, i), -1 where absent."""
    lq, soft = qp.lq, qp._soft
    N, nx = lq.N, lq.nx
    up, lo = np.full((N, nx), -1), np.full((N, nx), -1)
    row = qp.g_blocks[0]
    for out, bnd in ((up, lq.x_ub), (lo, lq.x_lb)):
        if bnd is None or soft.nsx == 0:
            continue
        ok = np.isfinite(bnd[soft.x_k, soft.x_i])
        n = int(ok.sum())
        out[soft.x_k[ok], soft.x_i[ok]] = row + np.arange(n)
        row += n
    return up, lo


def _model_functions(name: str, form: _Form) -> list[ca.Function]:
    """``x+ = A(p) x + B(p) u + c(p)`` and its Jacobian, p = [vec(A), vec(B), c] (column-major)."""
    nx, nu = form.nx, form.nu
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", form.np)
    A = ca.reshape(p[:nx * nx], nx, nx)
    B = ca.reshape(p[nx * nx:nx * nx + nx * nu], nx, nu)
    c = p[nx * nx + nx * nu:]
    xn = ca.mtimes(A, x) + ca.mtimes(B, u) + c
    return [ca.Function(f"{name}_dyn_disc_phi_fun", [x, u, p], [xn]),
            ca.Function(f"{name}_dyn_disc_phi_fun_jac", [x, u, p], [xn, ca.vertcat(B.T, A.T)])]


def _acados_ocp(name: str, form: _Form, st: dict) -> Any:
    """The AcadosOcp of an LQ structure (placeholder values: set at run time)."""
    nx, nu, N, ng = st["nx"], st["nu"], st["N"], st["ng"]
    o = build.ls_ocp(name, nx, nu, N, form.np)
    m, c, k = o.model, o.cost, o.constraints
    m.disc_dyn_expr = m.x  # for the record only: the functions are generated by _model_functions
    ibu, ibx = np.asarray(st["idxbu"], int), np.asarray(st["idxbx"], int)
    isbx, isg = np.asarray(st["idxsbx"], int), np.asarray(st["idxsg"], int)
    if len(ibu):
        k.idxbu, k.lbu, k.ubu = ibu, -np.ones(len(ibu)), np.ones(len(ibu))
    if len(ibx):
        k.idxbx, k.lbx, k.ubx = ibx, -np.ones(len(ibx)), np.ones(len(ibx))
        k.idxbx_e, k.lbx_e, k.ubx_e = ibx, -np.ones(len(ibx)), np.ones(len(ibx))
    if ng:
        k.C, k.D, k.lg, k.ug = np.zeros((ng, nx)), np.zeros((ng, nu)), -np.ones(ng), np.ones(ng)
    ns = len(isbx) + len(isg)
    if len(isbx):
        k.idxsbx, k.idxsbx_e = isbx, isbx
        c.zl_e = c.zu_e = c.Zl_e = c.Zu_e = np.ones(len(isbx))
    if len(isg):
        k.idxsg = isg
    if ns:
        c.zl = c.zu = c.Zl = c.Zu = np.ones(ns)
    so = o.solver_options
    so.integrator_type = "DISCRETE"
    so.nlp_solver_type = "SQP_RTI"
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    so.qp_solver_cond_N = st["cond_N"]
    so.hpipm_mode = st["hpipm_mode"]
    so.hessian_approx = "GAUSS_NEWTON"
    so.tf = float(N)  # time step 1: acados scales stage costs by it
    so.print_level = 0
    so.ext_fun_compile_flags = build.CFLAGS
    return o
