"""The acados layout of an LQ structure for :mod:`solvers.acados.lq_backend` (its docstring
has the conventions): :class:`_Rows` (C/D rows paired into two-sided acados rows),
:class:`_Form` (bounded and soft components, sizes per stage) and :class:`_Maps` (the
gathers from acados' buffers to the sparse QP form), and the generated OCP and model.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..backends import _lq_module
from ..lq.validation import check_twin_values
from . import build
from .build import INF


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    return a is b or (np.shape(a) == np.shape(b) and np.array_equal(a, b))


@dataclass
class _Rows:
    """The C/D rows as acados rows: ``up[j]`` the LQ row giving row j's upper side (d),
    ``lo[j]`` the LQ row giving its lower side (-d of the negated twin), -1 where absent.
    The twins are ``LQData.cd_twins`` where declared (the first of a pair is the upper
    side), else found from the values: a linearisation at zero (a solver built before the
    first step) has no values to tell the pairs by."""

    up: np.ndarray
    lo: np.ndarray

    @classmethod
    def of(cls, lq: Any) -> "_Rows":
        if lq.d is None:
            return cls(np.zeros(0, int), np.zeros(0, int))
        fin = np.isfinite(lq.d).any(axis=0)
        rows = [i for i in range(lq.nc) if fin[i]]
        if lq.cd_twins is not None:  # declared: the pairs need no values to be found
            check_twin_values(lq.cd_twins, lq.C, lq.D)  # (update_matrices does not check them)
            up = [i for i in rows if not (0 <= lq.cd_twins[i] < i and fin[lq.cd_twins[i]])]
            return cls(np.array(up, int), np.array([lq.cd_twins[i] if lq.cd_twins[i] >= 0 and fin[lq.cd_twins[i]]
                                                    else -1 for i in up], int))
        # row i's coefficients over the horizon, as bytes (+ 0.0 makes -0.0 equal to 0.0, as
        # array_equal has it): the twin of i is the first free row whose bytes are -i's
        V = np.concatenate([lq.C.transpose(1, 0, 2).reshape(lq.nc, -1),
                            lq.D.transpose(1, 0, 2).reshape(lq.nc, -1)], axis=1)
        key = lambda v: (np.ascontiguousarray(v) + 0.0).tobytes()  # noqa: E731
        by_key: dict[bytes, list[int]] = {}
        for i in rows:
            by_key.setdefault(key(V[i]), []).append(i)
        used: set[int] = set()
        up, lo = [], []
        for i in rows:
            if i in used:
                continue
            used.add(i)
            twin = next((j for j in by_key.get(key(-V[i]), ())
                         if j not in used and lq.soft_cd[j] == lq.soft_cd[i]), -1)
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
                "hpipm_mode": hpipm_mode, "cond_N": build.cond_N(self.N, cond_N)}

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


def _same_structure(a: Any, b: Any, rows_a: "_Rows | None" = None) -> bool:
    """Whether two LQData of equal sizes give the same acados structure (at once when they
    share the arrays, as the LQData of one problem's steps do); ``rows_a``: a's rows if
    known (``_Rows.of`` compares every pair of rows)."""
    fields = ("u_lb", "u_ub", "x_lb", "x_ub", "C", "D", "d", "soft_x", "soft_cd")
    if all(getattr(a, f) is getattr(b, f) for f in fields) and a.blocks == b.blocks:
        return True
    fin = lambda v: None if v is None else np.isfinite(v).any(axis=0)  # noqa: E731
    if not (_same(a.soft_x, b.soft_x) and _same(a.soft_cd, b.soft_cd) and (a.blocks == b.blocks)):
        return False
    for f in ("u_lb", "u_ub", "x_lb", "x_ub", "d"):
        if not _same(fin(getattr(a, f)), fin(getattr(b, f))):
            return False
    if a.d is None:
        return True
    ra, rb = rows_a or _Rows.of(a), _Rows.of(b)
    return ra.up.tolist() == rb.up.tolist() and ra.lo.tolist() == rb.lo.tolist()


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
