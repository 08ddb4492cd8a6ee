r"""A multiple-shooting optimal control problem (OCP) as ONE parametric CasADi NLP, for every
NLP backend of :mod:`solvers.nlp.casadi_nlp`. It knows nothing of quadrotors: a discrete
map ``x_{k+1} = F(x_k, u_k)`` (a :class:`StageModel`), weights and bounds.

The problem (the convention of :mod:`solvers.lq`: input penalised relative to its
reference, a factor 1/2, exact L1 penalty ``rho`` on the slacks of softened state bounds)::

    J = sum_{k<N} 1/2 (x_k - xr_k)'Q(x_k - xr_k) + 1/2 (u_k - ur_k)'R(u_k - ur_k)
        + 1/2 (x_N - xr_N)'Qf(x_N - xr_N)  +  sum_{k=1..N} rho 1's_k + 1/2 rho_quad s_k's_k

    s.t. x_0 = x0                          (a parameter)
         x_{k+1} - F(x_k, u_k) = 0         k = 0..N-1
         lo <= G u_k <= hi                  k = 0..N-1
         h_lo <= h(x_k, u_k) <= h_hi        k = 0..N-1  (nonlinear path constraints, hard)
         x_lo <= x_k <= x_hi                k = 1..N    (hard), or
         x_k - s_k <= x_hi, x_k + s_k >= x_lo, s_k >= 0   (soft: one slack per bounded
                                                            component, shared by its sides)

Parameters ``p = [x0, vec(X_ref) (N+1, nx) row-major, vec(U_ref) (N, nu) row-major]``
(:meth:`MultipleShootingOCP.params`): built once, re-solved with new values.

Layout (what fatrop's structure detection and HPIPM's OCP interface need; every backend
gets the same NLP): variables stage by stage, ``w = [x_0, u_0, x_1, u_1, s_1, ...,
x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N, x_c]``; rows stage by stage, each stage's
gap-closing rows first::

    [gap_0; path_0; gap_1; path_1; ...; gap_N; path_N]
    gap_k  = x_{k+1} - F(x_k, u_k)    (k < N; equalities)
    path_0 = [x_0 - x0 (equality), G u_0, h(x_0, u_0)]
    path_k = [G u_k, h(x_k, u_k), state-bound rows of x_k]   (k >= 1; path_N: state-bound rows)

With slacks the terminal stage has "controls" (s_N), which CasADi's HPIPM interface does
not admit, so a copy stage ``x_c = x_N`` (``gap_N = x_c - x_N``, no cost, no bounds) ends
the horizon: the same problem, nx more variables and rows. Without slacks there is none.

Derivatives: per-stage functions of the :class:`StageModel` (value and Jacobian; the
exact Hessian of ``lam'F`` only when a method asks for it), evaluated for all stages in
one mapped call and scattered into the NLP's sparsity (``jac_g_fn``, ``jac_fg_fn``,
``hess_lag``): the solvers that accept user derivatives (IPOPT, sqpmethod, the RTI step)
get them; fatrop, which accepts none, gets the NLP written with an external F that
carries the same compiled derivatives (``nlp_ad``). The stage functions are generated to
C and compiled once (:mod:`solvers.nlp.codegen`, ``compiled=True``, the default), with
CasADi's virtual machine as the fallback (``codegen`` lists what was built and why not).

Per-stage cost of the model functions, measured for the 26-state, 8-input two-quadrotor
payload model of the suite (one RK4 step of 20 ms; one mapped call over 50 stages divided
by 50; 2 cores shared with other jobs at load 3-7, so compare ratios; the compiled rows
are ``-O1 -march=native`` builds; ``tests/benchmarks/test_nmpc_stage.py`` re-measures the
Jacobian rows, ``solvers.nlp.model`` has the formulations):

===========================================  ========  =============  =======================
function, formulation                        SX nodes  VM per stage   compiled per stage
===========================================  ========  =============  =======================
Jacobian, AD of RK4(solve(M, r))              155,685  2.0-4.6 ms     170 us (49 s build)
Jacobian, variational RK4, AD of xdot          59,827  0.4-0.7 ms     66 us (14 s)
Jacobian, variational RK4, implicit LDL qdd    33,705  0.4-1.0 ms     20-50 us (19 s CPU)
Hessian of lam'F, AD with CasADi's QR solve   632,908  7.6 ms         --
Hessian of lam'F, AD with the LDL solve       344,924  5.2 ms         1.7 ms (376 s CPU)
===========================================  ========  =============  =======================

(``avoid_stack`` code: a work vector instead of one local variable per node, whose
register allocation took half of gcc's time; -O2/-O3 took 2-2.5x longer to build and ran
no faster within the noise; -O0 built the Hessian in 175 s CPU but ran it at 15 ms per
stage, slower than the VM.)
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from . import codegen

__all__ = ["MultipleShootingOCP", "OCPProblem", "PathConstraint", "StageModel"]


class StageModel:
    """The discrete map ``F(x, u) -> x+`` of an OCP with its Jacobian ``F_jac(x, u) ->
    (x+, dF/d(x, u))`` (default: CasADi's AD of F, expanded to SX) and, built on request,
    the Hessian ``F_hess(x, u, lam) -> d2(lam'F)/d(x, u)2`` (AD of F)."""

    def __init__(self, F: ca.Function, F_jac: ca.Function | None = None) -> None:
        if F.n_in() != 2 or F.n_out() != 1:
            raise ValueError(f"StageModel: F must map (x, u) to x+, got {F.n_in()} inputs, {F.n_out()} outputs")
        self.nx, self.nu = F.size1_in(0), F.size1_in(1)
        if F.size1_out(0) != self.nx:
            raise ValueError(f"StageModel: F maps {self.nx} states to {F.size1_out(0)}; it must return x+")
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        if not F.is_a("SXFunction"):
            F = F.expand()
        xn = F(x, u)
        self.F = ca.Function("F", [x, u], [xn], ["x", "u"], ["xnext"])
        if F_jac is None:
            F_jac = ca.Function("F_jac", [x, u], [xn, ca.jacobian(xn, ca.vertcat(x, u))])
        if F_jac.size_out(1) != (self.nx, self.nx + self.nu):
            raise ValueError(f"StageModel: F_jac must return (x+, dF/d(x, u)) of shape ({self.nx}, "
                             f"{self.nx + self.nu}), got {F_jac.size_out(1)}")
        if not F_jac.is_a("SXFunction"):
            F_jac = F_jac.expand()
        self.F_jac = ca.Function("F_jac", [x, u], F_jac(x, u), ["x", "u"], ["xnext", "jac"])
        self._hess: ca.Function | None = None

    @property
    def key(self) -> str:
        """A short hash of the model (its serialised map and Jacobian): library names."""
        return hashlib.sha256(self.F.serialize().encode() + self.F_jac.serialize().encode()).hexdigest()[:10]

    def hessian(self) -> ca.Function:
        """``(x, u, lam) -> d2(lam'F)/d(x, u)2`` by AD of F (built on first use: it is the
        largest of the stage functions)."""
        if self._hess is None:
            x, u, lam = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("lam", self.nx)
            H = ca.hessian(ca.dot(lam, self.F(x, u)), ca.vertcat(x, u))[0]
            self._hess = ca.Function("F_hess", [x, u, lam], [H], ["x", "u", "lam"], ["hess"])
        return self._hess


class PathConstraint:
    """Nonlinear path constraints ``lo <= h(x, u) <= hi`` of every stage k < N, with the
    Jacobian ``dh/d(x, u)`` and, built on request, the Hessian of ``lam'h`` (AD, SX)."""

    def __init__(self, h: ca.Function, lo, hi) -> None:
        if h.n_in() != 2 or h.n_out() != 1:
            raise ValueError(f"PathConstraint: h must map (x, u) to one vector, got {h.n_in()} inputs, "
                             f"{h.n_out()} outputs")
        self.nx, self.nu, self.nh = h.size1_in(0), h.size1_in(1), h.size1_out(0)
        lo, hi = (np.broadcast_to(np.asarray(a, float), (self.nh,)).copy() for a in (lo, hi))
        if np.any(lo > hi):
            raise ValueError(f"PathConstraint: lo > hi in rows {np.flatnonzero(lo > hi).tolist()}")
        self.lo, self.hi = lo, hi
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        if not h.is_a("SXFunction"):
            h = h.expand()
        hv = h(x, u)
        self.h = ca.Function("h", [x, u], [hv], ["x", "u"], ["h"])
        self.h_jac = ca.Function("h_jac", [x, u], [hv, ca.jacobian(hv, ca.vertcat(x, u))], ["x", "u"], ["h", "jac"])
        self._hess: ca.Function | None = None

    @property
    def key(self) -> str:
        return hashlib.sha256(self.h.serialize().encode()).hexdigest()[:10]

    def hessian(self) -> ca.Function:
        """``(x, u, lam) -> d2(lam'h)/d(x, u)2``."""
        if self._hess is None:
            x, u, lam = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("lam", self.nh)
            H = ca.hessian(ca.dot(lam, self.h(x, u)), ca.vertcat(x, u))[0]
            self._hess = ca.Function("h_hess", [x, u, lam], [H], ["x", "u", "lam"], ["hess"])
        return self._hess


@dataclass(frozen=True)
class _Stage:
    """Index sets of one stage inside w and g."""

    x: np.ndarray  # indices of x_k in w
    u: np.ndarray  # of u_k (empty at k = N and in the copy stage)
    s: np.ndarray  # of s_k
    gap: np.ndarray  # rows of x_{k+1} - F(x_k, u_k) (k < N; at k = N the copy row x_c - x_N)
    x0: np.ndarray  # rows of x_0 - x0 (k = 0)
    ug: np.ndarray  # rows of G u_k
    h: np.ndarray  # rows of h(x_k, u_k) (k < N)
    xb: np.ndarray  # rows of the state bounds of x_k (2 rows per component when soft)


@dataclass
class OCPProblem:
    """One instance of a parametric OCP: what an NLP session solves (``p`` from ``params``)."""

    ocp: "MultipleShootingOCP"
    p: np.ndarray


_EMPTY = np.zeros(0, int)
COMPILED = ("all", "first-order", "none")


class MultipleShootingOCP:
    """Multiple-shooting OCP transcription (see the module docstring).

    Parameters
    ----------
    model : StageModel (or a CasADi Function (x, u) -> x+, differentiated by AD)
    N : horizon (shooting intervals)
    Q, R, Qf : weights (nx, nx), (nu, nu), (nx, nx)
    u_con : (G, lo, hi) with lo <= G u <= hi, or None; rows with both bounds infinite dropped
    x_bounds : (lo, hi) over the state, +-inf where unbounded, or None
    path : a :class:`PathConstraint` (or (h, lo, hi) with h a CasADi Function (x, u) -> (nh,))
        imposed at stages 0..N-1, or None
    soft : soften the state bounds (bool, or a mask over the state)
    hard_bounds : "box" (hard state bounds as variable bounds, the default) or "rows"
    rho, rho_quad : linear (exact) and quadratic slack penalties (scalars)
    compiled : which stage functions are generated to C and compiled (cached on disk; the
        VM where no compiler works, the reason in ``codegen``): "all" (True; the default),
        "first-order" (the map and its Jacobian; the exact Hessian, whose -O1 build takes
        minutes, stays in the VM) or "none" (False)
    """

    def __init__(self, model: StageModel | ca.Function, N: int, Q, R, Qf, *, u_con=None, x_bounds=None,
                 path: PathConstraint | tuple | None = None, soft=False, rho: float = 1e4,
                 rho_quad: float = 0.0, hard_bounds: str = "box", compiled: bool | str = "all") -> None:
        if isinstance(N, bool) or int(N) != N or N < 1:
            raise ValueError(f"N must be a positive integer, got {N!r}")
        self.model = model if isinstance(model, StageModel) else StageModel(model)
        self.N = int(N)
        self.nx, self.nu = nx, nu = self.model.nx, self.model.nu
        self.Q, self.R, self.Qf = (np.asarray(M, float) for M in (Q, R, Qf))
        for name, M, n in (("Q", self.Q, nx), ("R", self.R, nu), ("Qf", self.Qf, nx)):
            if M.shape != (n, n):
                raise ValueError(f"{name} must be ({n}, {n}), got {M.shape}")
        if not (rho > 0 and rho_quad >= 0):
            raise ValueError("rho must be > 0 and rho_quad >= 0")
        self.rho, self.rho_quad = float(rho), float(rho_quad)
        if hard_bounds not in ("box", "rows"):
            raise ValueError(f"hard_bounds must be 'box' or 'rows', got {hard_bounds!r}")
        self.hard_bounds = hard_bounds
        self.compiled = {True: "all", False: "none"}.get(compiled, compiled)
        if self.compiled not in COMPILED:
            raise ValueError(f"compiled must be one of {COMPILED} (or True/False), got {compiled!r}")
        if u_con is None:
            self.G, self.g_lo, self.g_hi = np.zeros((0, nu)), np.zeros(0), np.zeros(0)
        else:
            G, lo, hi = (np.asarray(a, float) for a in u_con)
            if G.ndim != 2 or G.shape[1] != nu or lo.shape != (len(G),) or hi.shape != (len(G),):
                raise ValueError(f"u_con must be (G (m, {nu}), lo (m,), hi (m,)), got {G.shape}, {lo.shape}, {hi.shape}")
            keep = np.isfinite(lo) | np.isfinite(hi)
            self.G, self.g_lo, self.g_hi = G[keep], lo[keep], hi[keep]
        if x_bounds is None:
            x_lo, x_hi = np.full(nx, -np.inf), np.full(nx, np.inf)
        else:
            x_lo, x_hi = (np.asarray(a, float).copy() for a in x_bounds)
            if x_lo.shape != (nx,) or x_hi.shape != (nx,):
                raise ValueError(f"x_bounds must be two vectors of {nx} entries, got {x_lo.shape}, {x_hi.shape}")
        self.x_lo, self.x_hi = x_lo, x_hi
        self.ib = np.flatnonzero(np.isfinite(x_lo) | np.isfinite(x_hi))
        soft_mask = np.broadcast_to(np.asarray(soft, bool), (nx,))
        self.i_soft = np.array([i for i in self.ib if soft_mask[i]], dtype=int)
        self.i_hard = np.array([i for i in self.ib if not soft_mask[i]], dtype=int)
        self.ns = len(self.i_soft)
        if path is not None and not isinstance(path, PathConstraint):
            path = PathConstraint(*path)
        if path is not None and (path.nx, path.nu) != (nx, nu):
            raise ValueError(f"path: h takes (x ({path.nx}), u ({path.nu})); the model has nx = {nx}, nu = {nu}")
        self.path = path
        self.nh = 0 if path is None else path.nh
        self.codegen: list[codegen.Build] = []
        self._fns: dict[str, ca.Function] = {}
        self._build()

    # ------------------------------------------------------------------ stage functions
    def _library(self, what: str) -> dict[str, ca.Function]:
        """The stage functions, compiled (or the VM's where no compiler works):
        "jac": the map ``F`` with first derivatives (``F_jac``, and ``jac_F``/``adj1_F`` for
        CasADi's AD); "hess": the map with first and second derivatives (``F_hess``, and
        ``jac_adj1_F``), built only for the methods that use an exact Hessian. In either,
        ``F`` is the external that carries the library's derivatives."""
        if what in self._fns:
            return self._fns[what]
        m, h = self.model, self.path
        name, h_name = f"F_{m.key}", f"h_{h.key}" if h else ""
        if what == "jac":
            fns = [*_ad_functions(m, name, False), m.F_jac]
            fns += [*_ad_functions(h, h_name, False), h.h_jac] if h else []
        elif what == "hess":
            fns = [*_ad_functions(m, name, True), m.hessian()]
            fns += [*_ad_functions(h, h_name, True), h.hessian()] if h else []
        else:  # pragma: no cover - internal
            raise ValueError(what)
        if self.compiled == "all" or (self.compiled == "first-order" and what == "jac"):
            fns, build = codegen.compile_functions(f"ocp_{what}_{m.key}" + (f"_h{h.key}" if h else ""), fns)
            self.codegen.append(build)
        out = {f.name(): f for f in fns}
        out["F"] = out[name]
        if h:
            out["h"] = out[h_name]
        self._fns[what] = out
        return out

    @property
    def F(self) -> ca.Function:
        """The discrete map as evaluated (compiled where possible), with first derivatives."""
        return self._library("jac")["F"]

    # ------------------------------------------------------------------ transcription
    def _build(self) -> None:
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        copy = ns > 0  # a copy stage after x_N, so that the terminal stage has no controls
        sw, off = [], 0
        for k in range(N + 1 + copy):
            ix = np.arange(off, off + nx); off += nx
            iu = np.arange(off, off + nu) if k < N else _EMPTY; off += len(iu)
            is_ = np.arange(off, off + ns) if 1 <= k <= N else _EMPTY; off += len(is_)
            sw.append((ix, iu, is_))
        self.n_w = off
        self.n_p = nx + (N + 1) * nx + N * nu
        w, p = ca.MX.sym("w", self.n_w), ca.MX.sym("p", self.n_p)
        Xn = ca.MX.sym("Xn", nx, N)  # F(x_k, u_k), k < N: with Hn the only nonlinear part of g
        Hn = ca.MX.sym("Hn", self.nh, N)  # h(x_k, u_k), k < N
        x0 = p[:nx]
        Xr = ca.reshape(p[nx:nx + (N + 1) * nx], nx, N + 1)
        Ur = ca.reshape(p[nx + (N + 1) * nx:], nu, N)
        X = [w[ix] for ix, _, _ in sw]
        U = [w[iu] for _, iu, _ in sw[:N]]
        S = [w[is_] for _, _, is_ in sw]
        f = 0
        for k in range(N):
            dx, du = X[k] - Xr[:, k], U[k] - Ur[:, k]
            f += 0.5 * (ca.bilin(ca.DM(self.Q), dx, dx) + ca.bilin(ca.DM(self.R), du, du))
        dx = X[N] - Xr[:, N]
        f += 0.5 * ca.bilin(ca.DM(self.Qf), dx, dx)
        for k in range(1, N + 1):
            if ns:
                f += self.rho * ca.sum1(S[k]) + 0.5 * self.rho_quad * ca.sumsqr(S[k])
        g, lbg, ubg, eq, stages, row = [], [], [], [], [], 0

        def add(expr, lo, hi, equality):
            nonlocal row
            n = expr.size1()
            g.append(expr); lbg.append(np.broadcast_to(lo, (n,))); ubg.append(np.broadcast_to(hi, (n,)))
            eq.extend([equality] * n)
            rows = np.arange(row, row + n); row += n
            return rows

        G = ca.DM(self.G)
        up = np.flatnonzero(np.isfinite(self.x_hi[self.i_soft]))
        dn = np.flatnonzero(np.isfinite(self.x_lo[self.i_soft]))
        for k in range(N + 1 + copy):
            ix, iu, is_ = sw[k]
            if k < N:
                gap = add(X[k + 1] - Xn[:, k], 0.0, 0.0, True)
            elif k == N and copy:
                gap = add(X[N + 1] - X[N], 0.0, 0.0, True)
            else:
                gap = _EMPTY
            r_x0 = add(X[0] - x0, 0.0, 0.0, True) if k == 0 else _EMPTY
            r_ug = add(ca.mtimes(G, U[k]), self.g_lo, self.g_hi, False) if (k < N and len(self.G)) else _EMPTY
            r_h = add(Hn[:, k], self.path.lo, self.path.hi, False) if (k < N and self.nh) else _EMPTY
            xb = []
            if 1 <= k <= N:
                if len(self.i_hard) and self.hard_bounds == "rows":
                    xb.append(add(X[k][self.i_hard.tolist()], self.x_lo[self.i_hard], self.x_hi[self.i_hard], False))
                if ns and len(up):
                    xb.append(add(X[k][self.i_soft[up].tolist()] - S[k][up.tolist()], -np.inf,
                                  self.x_hi[self.i_soft[up]], False))
                if ns and len(dn):
                    xb.append(add(X[k][self.i_soft[dn].tolist()] + S[k][dn.tolist()],
                                  self.x_lo[self.i_soft[dn]], np.inf, False))
            stages.append(_Stage(ix, iu, is_, gap, r_x0, r_ug, r_h, np.concatenate(xb) if xb else _EMPTY))
        self.stages, self.n_g = stages, row
        self.copy_stage = copy
        self.w_sym, self.p_sym = w, p
        self.f_expr = f
        self.lbg = np.concatenate(lbg).astype(float)
        self.ubg = np.concatenate(ubg).astype(float)
        self.equality = list(eq)
        self.lbx, self.ubx = np.full(self.n_w, -np.inf), np.full(self.n_w, np.inf)
        for st in stages:
            self.lbx[st.s] = 0.0
        if len(self.i_hard) and self.hard_bounds == "box":
            for st in stages[1:N + 1]:
                self.lbx[st.x[self.i_hard]] = self.x_lo[self.i_hard]
                self.ubx[st.x[self.i_hard]] = self.x_hi[self.i_hard]
        self._g_of = ca.Function("g_of", [w, p, Xn, Hn], [ca.vertcat(*g)])  # linear in (w, p, Xn, Hn)
        self.idx_x = np.stack([st.x for st in stages[:N + 1]])
        self.idx_u = np.stack([st.u for st in stages[:N]])
        self.idx_s = np.stack([st.s for st in stages[1:N + 1]]) if ns else np.zeros((N, 0), int)
        self.idx_copy = stages[N + 1].x if copy else _EMPTY
        self.Xw = ca.horzcat(*X[:N])
        self.Uw = ca.horzcat(*U)
        self.H_gn = self._cost_hessian()
        self._cost = ca.Function("cost", [w, p], [f])
        self._grad_f = ca.Function("grad_f", [w, p], [f, ca.gradient(f, w)])

    def _cost_hessian(self) -> sp.csc_matrix:
        """The cost's Hessian (constant): blockdiag(Q, R, rho_quad I, ..., Qf), sparse."""
        rows, cols, vals = [], [], []

        def block(idx, M):
            r, c = np.meshgrid(idx, idx, indexing="ij")
            rows.append(r.ravel()); cols.append(c.ravel()); vals.append(np.asarray(M, float).ravel())

        for k, st in enumerate(self.stages[:self.N + 1]):
            block(st.x, self.Qf if k == self.N else self.Q)
            if k < self.N:
                block(st.u, self.R)
            if len(st.s):
                block(st.s, self.rho_quad * np.eye(len(st.s)))
        H = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(self.n_w, self.n_w)).tocsc()
        H.eliminate_zeros()
        return H

    def cost_hessian_dm(self) -> ca.DM:
        """The cost's Hessian as a CasADi DM with the whole diagonal in its pattern (so that
        a QP solver's pattern holds every variable)."""
        return ca.DM(ca.Sparsity.diag(self.n_w), 0.0) + ca.DM(self.H_gn)

    # ------------------------------------------------------------------ NLP functions
    def g_expr(self, F: ca.Function | None = None) -> ca.MX:
        """g(w, p) with the gaps from ``F`` (default: the compiled map), one mapped call."""
        F = F or self.F
        return self._g_of(self.w_sym, self.p_sym, F.map(self.N)(self.Xw, self.Uw), self._h_values())

    def _h_values(self, per_stage: bool = False) -> ca.MX:
        """h(x_k, u_k) of stages k < N as an (nh, N) MX: one mapped call of the compiled h,
        or (``per_stage``, for fatrop's structure detection) N calls of the SX function."""
        if not self.nh:
            return ca.MX(0, self.N)
        if per_stage:
            return ca.horzcat(*[self.path.h(self.Xw[:, k], self.Uw[:, k]) for k in range(self.N)])
        return self._library("jac")["h"].map(self.N)(self.Xw, self.Uw)

    @property
    def nlp(self) -> dict:
        """``{"x", "p", "f", "g"}`` for ``casadi.nlpsol``, F compiled without derivatives:
        for the solvers given ``jac_g``/``jac_fg`` and ``hess_lag`` (IPOPT, sqpmethod)."""
        return {"x": self.w_sym, "p": self.p_sym, "f": self.f_expr, "g": self.g_expr()}

    def nlp_ad(self) -> dict:
        """The same NLP with F an external that carries its compiled Jacobian and Hessian
        (``jac_F``, ``adj1_F``, ``jac_adj1_F``), for solvers that derive everything by
        CasADi's AD (fatrop): N separate calls, so that its structure detection sees
        stage-wise dependencies."""
        if "nlp_ad" not in self._fns:
            F = self._library("hess")["F"]
            gaps = ca.horzcat(*[F(self.Xw[:, k], self.Uw[:, k]) for k in range(self.N)])
            self._fns["nlp_ad"] = {"g": self._g_of(self.w_sym, self.p_sym, gaps, self._h_values(per_stage=True))}
        return {"x": self.w_sym, "p": self.p_sym, "f": self.f_expr, "g": self._fns["nlp_ad"]["g"]}

    def _jacobian(self) -> tuple[ca.MX, ca.MX]:
        """(g, jac_g) from one mapped call of the compiled F_jac, scattered into the NLP's
        pattern; the linear rows' entries are constants."""
        if "jac_g" in self._fns:
            d = self._fns["jac_g"]
            return d["g"], d["J"]
        N, nx = self.N, self.nx
        w, p = self.w_sym, self.p_sym
        F_jac = self._library("jac")["F_jac"]
        jsp = self.model.F_jac.sparsity_out(1)
        Xnext, Jall = F_jac.map(N)(self.Xw, self.Uw)  # (nx, N), (nx, N*(nx+nu))
        Xn, Hn = ca.MX.sym("Xn", nx, N), ca.MX.sym("Hn", self.nh, N)
        # constant part: d g / d w with the gaps' F values held (g is linear in w, p, Xn, Hn)
        Jc = ca.DM(ca.Function("Jc", [w, p, Xn, Hn], [ca.jacobian(self._g_of(w, p, Xn, Hn), w)])(
            np.zeros(self.n_w), np.zeros(self.n_p), np.zeros((nx, N)), np.zeros((self.nh, N))))
        r, c = (np.asarray(a, int) for a in Jc.sparsity().get_triplet())
        rows, cols, srcs = [r], [c], [np.arange(len(r))]
        n_c = len(r)
        jr, jc = (np.asarray(a, int) for a in jsp.get_triplet())
        for k in range(N):  # - dF/d(x_k, u_k): the nonzeros of Jall's block k
            st = self.stages[k]
            rows.append(st.gap[jr]); cols.append(np.concatenate([st.x, st.u])[jc])
            srcs.append(n_c + k * jsp.nnz() + np.arange(jsp.nnz()))
        parts = [ca.DM(Jc.nonzeros()), -Jall.nz[:]]
        if self.nh:  # + dh/d(x_k, u_k) into the path rows
            Hval, HJall = self._library("jac")["h_jac"].map(N)(self.Xw, self.Uw)
            hsp = self.path.h_jac.sparsity_out(1)
            hr, hc = (np.asarray(a, int) for a in hsp.get_triplet())
            n_f = n_c + N * jsp.nnz()
            for k in range(N):
                st = self.stages[k]
                rows.append(st.h[hr]); cols.append(np.concatenate([st.x, st.u])[hc])
                srcs.append(n_f + k * hsp.nnz() + np.arange(hsp.nnz()))
            parts.append(ca.vec(HJall.nz[:]))
        else:
            Hval = ca.MX(0, N)
        rows_all, cols_all, src_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(srcs)
        order = np.lexsort((rows_all, cols_all))  # CCS order: by column, then row
        rows_all, cols_all, src_all = rows_all[order], cols_all[order], src_all[order]
        sp = ca.Sparsity.triplet(self.n_g, self.n_w, rows_all.tolist(), cols_all.tolist())
        if sp.nnz() != len(rows_all):
            raise RuntimeError("MultipleShootingOCP: overlapping entries in the Jacobian assembly")
        nz = ca.vertcat(*parts)
        J = ca.MX(sp, nz[src_all.tolist()])
        g = self._g_of(w, p, Xnext, Hval)
        self._fns["jac_g"] = {"g": g, "J": J}
        return g, J

    @property
    def jac_g_fn(self) -> ca.Function:
        """``(x, p) -> (g, jac_g_x)``: IPOPT's ``jac_g`` option."""
        if "jac_g_fn" not in self._fns:
            g, J = self._jacobian()
            self._fns["jac_g_fn"] = {"f": ca.Function("nlp_jac_g", [self.w_sym, self.p_sym], [g, J],
                                                      ["x", "p"], ["g", "jac_g_x"])}
        return self._fns["jac_g_fn"]["f"]

    @property
    def jac_fg_fn(self) -> ca.Function:
        """``(x, p) -> (f, grad_f_x, g, jac_g_x)``: sqpmethod's ``jac_fg`` option, the RTI step."""
        if "jac_fg_fn" not in self._fns:
            g, J = self._jacobian()
            w, p, f = self.w_sym, self.p_sym, self.f_expr
            self._fns["jac_fg_fn"] = {"f": ca.Function("nlp_jac_fg", [w, p], [f, ca.gradient(f, w), g, J],
                                                       ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])}
        return self._fns["jac_fg_fn"]["f"]

    def hess_lag(self, kind: str = "gauss-newton", triu: bool = False) -> ca.Function:
        """The Hessian of the Lagrangian ``lam_f f + lam_g'g`` as an nlpsol ``hess_lag``
        Function: "gauss-newton" (constant: the cost's Hessian, the constraint curvature
        dropped; PSD) or "exact" (compiled per-stage Hessians of lam'F, built on first use);
        ``triu`` for IPOPT (upper triangle), full for sqpmethod."""
        if kind not in ("gauss-newton", "exact"):
            raise ValueError(f"unknown hessian {kind!r}; choose 'gauss-newton' or 'exact'")
        key = f"hess_{kind}_{bool(triu)}"
        if key in self._fns:
            return self._fns[key]["f"]
        w, p = self.w_sym, self.p_sym
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.n_g)
        Hc = self.cost_hessian_dm()
        H = lam_f * Hc
        if kind == "exact":
            N, stages = self.N, self.stages
            Lgap = ca.horzcat(*[lam_g[st.gap] for st in stages[:N]])
            # gap = x+ - F: the map's curvature enters with a minus
            terms = [self._stage_hessians(self._library("hess")["F_hess"], self.model.hessian(), Lgap, -1.0)]
            if self.nh:  # the path rows h(x_k, u_k): plus lam_h'h''
                Lh = ca.horzcat(*[lam_g[st.h] for st in stages[:N]])
                terms.append(self._stage_hessians(self._library("hess")["h_hess"], self.path.hessian(), Lh, 1.0))
            sp_h = Hc.sparsity()
            for T in terms:
                sp_h = sp_h + T.sparsity()
            H = ca.project(H, sp_h)
            for T in terms:
                H = H + ca.project(T, sp_h)
        if triu:
            H = ca.triu(H)
        fn = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        self._fns[key] = {"f": fn}
        return fn

    def _stage_hessians(self, fn: ca.Function, pattern: ca.Function, lam: ca.MX, sign: float) -> ca.MX:
        """``sign * sum_k d2(lam_k'f)/d(x_k, u_k)2`` scattered into the NLP's (w, w) pattern
        from one mapped call of the stage Hessian ``fn`` (per-stage sparsity that of
        ``pattern``'s output); the stage blocks are disjoint."""
        N, stages = self.N, self.stages
        hsp = pattern.sparsity_out(0)
        hr, hc = (np.asarray(a, int) for a in hsp.get_triplet())
        H_all = fn.map(N)(self.Xw, self.Uw, lam)  # N copies of hsp side by side
        rows, cols, srcs = [], [], []
        for k in range(N):
            idx = np.concatenate([stages[k].x, stages[k].u])
            rows.append(idx[hr]); cols.append(idx[hc]); srcs.append(k * hsp.nnz() + np.arange(hsp.nnz()))
        rows, cols, srcs = np.concatenate(rows), np.concatenate(cols), np.concatenate(srcs)
        o = np.lexsort((rows, cols))
        sp_ = ca.Sparsity.triplet(self.n_w, self.n_w, rows[o].tolist(), cols[o].tolist())
        return ca.MX(sp_, sign * ca.vec(H_all.nz[:])[srcs[o].tolist()])

    def hpipm_structure(self) -> dict:
        """The stage sizes CasADi's HPIPM interface needs (``N``, ``nx``, ``nu``, ``ng``)."""
        return {"N": len(self.stages) - 1, "nx": [len(st.x) for st in self.stages],
                "nu": [len(st.u) + len(st.s) for st in self.stages],
                "ng": [len(st.x0) + len(st.ug) + len(st.h) + len(st.xb) for st in self.stages]}

    # ------------------------------------------------------------------ parameters
    def params(self, x0, X_ref, U_ref) -> np.ndarray:
        """p from the initial state (nx,), reference states (N+1, nx) and inputs (N, nu)."""
        N, nx, nu = self.N, self.nx, self.nu
        x0, X_ref, U_ref = (np.asarray(a, float) for a in (x0, X_ref, U_ref))
        if x0.shape != (nx,) or X_ref.shape != (N + 1, nx) or U_ref.shape != (N, nu):
            raise ValueError(f"params: x0 ({nx},), X_ref ({N + 1}, {nx}), U_ref ({N}, {nu}) expected, "
                             f"got {x0.shape}, {X_ref.shape}, {U_ref.shape}")
        return np.concatenate([x0, X_ref.ravel(), U_ref.ravel()])

    def problem(self, x0, X_ref, U_ref) -> OCPProblem:
        """The instance to solve for these parameter values."""
        return OCPProblem(self, self.params(x0, X_ref, U_ref))

    # ------------------------------------------------------------------ (un)packing
    def pack(self, X, U, S=None) -> np.ndarray:
        w = np.zeros(self.n_w)
        w[self.idx_x] = X
        w[self.idx_u] = U
        if self.ns and S is not None:
            w[self.idx_s] = S
        if self.copy_stage:
            w[self.idx_copy] = w[self.idx_x[-1]]
        return w

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X (N+1, nx), U (N, nu), S (N, ns) slacks of stages 1..N)."""
        w = np.asarray(w, float).ravel()
        return w[self.idx_x], w[self.idx_u], w[self.idx_s]

    def rollout(self, x0, U) -> np.ndarray:
        """States (N+1, nx) from x0 under the inputs U (N, nu), open loop."""
        X = np.empty((self.N + 1, self.nx))
        X[0] = x0
        F = self.F
        for k in range(self.N):
            X[k + 1] = np.asarray(F(X[k], U[k])).ravel()
        return X

    def initial_guess(self, x0, X_ref, U_ref, mode: str = "rollout") -> np.ndarray:
        """A cold start: "rollout" (states rolled out from x0 under the reference inputs: no
        shooting gaps) or "reference" (the reference states, x_0 the initial state); a
        rollout that diverges falls back to the reference. The slacks are the states'
        bound violations (the soft rows feasible)."""
        if mode not in ("rollout", "reference"):
            raise ValueError(f"initial guess mode must be 'rollout' or 'reference', got {mode!r}")
        U = np.asarray(U_ref, float)
        if mode == "rollout":
            X = self.rollout(x0, U)
            if np.all(np.isfinite(X)):
                return self.pack(X, U, self._violations(X))
        X = np.array(X_ref, float)
        X[0] = x0
        return self.pack(X, np.asarray(U_ref, float), self._violations(X))

    def _violations(self, X: np.ndarray) -> np.ndarray:
        """The slacks that make the soft rows of states X feasible (0 inside the bounds)."""
        Xs = X[1:, self.i_soft]
        return np.maximum(0.0, np.maximum(Xs - self.x_hi[self.i_soft], self.x_lo[self.i_soft] - Xs))

    def shift(self, w, lam_g=None, lam_x=None):
        """A solution shifted one stage forward for the next solve: stage k takes stage k+1's
        values, the last input repeats, x_N is propagated by F; the multipliers of each row
        group move with their stage."""
        N = self.N
        X, U, S = self.unpack(w)
        Xs = np.vstack([X[1:], np.asarray(self.F(X[N], U[N - 1])).ravel()[None]])
        Us = np.vstack([U[1:], U[-1:]])
        Ss = np.vstack([S[1:], S[-1:]]) if self.ns else None
        out = [self.pack(Xs, Us, Ss)]
        st = self.stages
        if lam_g is not None:
            lam_g = np.asarray(lam_g, float).ravel()
            lg = lam_g.copy()  # rows without a successor keep their own multipliers
            for k in range(N - 1):
                for grp in ("gap", "ug", "h", "xb"):
                    dst, src = getattr(st[k], grp), getattr(st[k + 1], grp)
                    if len(dst) and len(src) == len(dst):
                        lg[dst] = lam_g[src]
            for grp in ("ug", "h", "xb"):  # stage N-1's path rows from stage N's where they match
                dst, src = getattr(st[N - 1], grp), getattr(st[N], grp)
                if len(dst) and len(src) == len(dst):
                    lg[dst] = lam_g[src]
            # x_0's row multiplier is the costate of x_0; the new x_0 is the old x_1, whose
            # costate is the old gap_0 multiplier
            lg[st[0].x0] = lam_g[st[0].gap]
            out.append(lg)
        if lam_x is not None:
            lam_x = np.asarray(lam_x, float).ravel()
            Lx, Lu, Ls = self.unpack(lam_x)
            lx = self.pack(np.vstack([Lx[1:], Lx[-1:]]), np.vstack([Lu[1:], Lu[-1:]]),
                           np.vstack([Ls[1:], Ls[-1:]]) if self.ns else None)
            lx[self.idx_copy] = 0.0  # the copy stage has no bounds
            out.append(lx)
        return out[0] if len(out) == 1 else tuple(out)

    # ------------------------------------------------------------------ accuracy
    def _kkt_fn(self) -> ca.Function:
        if "kkt" not in self._fns:
            w, p = self.w_sym, self.p_sym
            lam_g, lam_x = ca.MX.sym("lam_g", self.n_g), ca.MX.sym("lam_x", self.n_w)
            g, J = self._jacobian()
            grad = ca.gradient(self.f_expr, w) + ca.mtimes(J.T, lam_g) + lam_x
            self._fns["kkt"] = {"f": ca.Function("kkt", [w, p, lam_g, lam_x], [g, grad, self.f_expr])}
        return self._fns["kkt"]["f"]

    def kkt_residuals(self, w, p, lam_g, lam_x) -> tuple[float, float, float, float]:
        """(primal residual, dual residual, complementarity, objective) at (w, lam), unscaled:
        the max violation of the rows and bounds; the inf-norm of ``grad f + J'lam_g +
        lam_x`` (CasADi's signs) and of any multiplier pushing on an absent bound; the max
        of |lam| times the distance to the bound its sign says is active."""
        g, grad, f = (np.asarray(a, float).ravel() for a in self._kkt_fn()(w, p, lam_g, lam_x))
        pr, du, gap = kkt_measures(np.asarray(w, float).ravel(), g, grad, np.asarray(lam_g, float).ravel(),
                                   np.asarray(lam_x, float).ravel(), self.lbg, self.ubg, self.lbx, self.ubx)
        return pr, du, gap, float(f[0])

    def primal_residual(self, w, p) -> float:
        """Max violation of the rows and bounds at w (no derivatives: one mapped F call)."""
        if "g" not in self._fns:
            self._fns["g"] = {"f": ca.Function("g", [self.w_sym, self.p_sym], [self.g_expr()])}
        g = np.asarray(self._fns["g"]["f"](w, p), float).ravel()
        w = np.asarray(w, float).ravel()
        return float(max(np.max(np.maximum(self.lbg - g, g - self.ubg), initial=0.0),
                         np.max(np.maximum(self.lbx - w, w - self.ubx), initial=0.0), 0.0))

    def cost(self, w, p) -> float:
        return float(self._cost(w, p))

    def max_slack(self, w) -> float:
        _, _, S = self.unpack(w)
        return float(np.max(S, initial=0.0)) if S.size else 0.0


def kkt_measures(w, g, grad_lag, lam_g, lam_x, lbg, ubg, lbx, ubx) -> tuple[float, float, float]:
    """(primal residual, dual residual, complementarity) of ``min f s.t. lbg <= g <= ubg,
    lbx <= w <= ubx`` at a point, from the constraint values and the Lagrangian's gradient
    (CasADi's sign convention: lam > 0 pushes on the upper bound); the QP step of the RTI
    scheme is measured by the same function."""
    viol = max(np.max(np.maximum(lbg - g, g - ubg), initial=0.0),
               np.max(np.maximum(lbx - w, w - ubx), initial=0.0), 0.0)
    lam = np.concatenate([lam_g, lam_x])
    v = np.concatenate([g, w])
    lo, hi = np.concatenate([lbg, lbx]), np.concatenate([ubg, ubx])
    wrong_sign = np.where(lam > 0, lam * ~np.isfinite(hi), 0.0) + np.where(lam < 0, -lam * ~np.isfinite(lo), 0.0)
    dual = float(max(np.max(np.abs(grad_lag), initial=0.0), np.max(wrong_sign, initial=0.0)))
    d_hi = np.where(np.isfinite(hi), hi - v, 0.0)
    d_lo = np.where(np.isfinite(lo), v - lo, 0.0)
    comp = np.where(lam > 0, lam * d_hi, -lam * d_lo)
    comp[lo == hi] = 0.0
    return float(viol), dual, float(np.max(np.abs(comp), initial=0.0))


def _ad_functions(m: "StageModel | PathConstraint", name: str, second_order: bool) -> list[ca.Function]:
    """The stage function of ``m`` (the map F or the path function h) named ``name`` with
    the derivative functions CasADi's external looks up by name (``jac_<name>``,
    ``adj1_<name>`` and, with ``second_order``, ``jac_adj1_<name>``) on the model's fast
    Jacobian and Hessian, so that CasADi's AD of an NLP calling it runs compiled code. MX
    wrappers around the SX stage functions: each is generated once per library."""
    path = isinstance(m, PathConstraint)
    f, f_jac, o = (m.h, m.h_jac, "h") if path else (m.F, m.F_jac, "xnext")
    nx, nu, ny = m.nx, m.nu, f.size1_out(0)
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    out, lam = ca.MX.sym(f"out_{o}", ny), ca.MX.sym(f"adj_{o}", ny)
    _, J = f_jac(x, u)
    Jx, Ju = J[:, :nx], J[:, nx:]
    fns = [ca.Function(name, [x, u], [f(x, u)], ["x", "u"], [o]),
           ca.Function(f"jac_{name}", [x, u, out], [Jx, Ju], ["x", "u", f"out_{o}"],
                       [f"jac_{o}_x", f"jac_{o}_u"]),
           ca.Function(f"adj1_{name}", [x, u, out, lam], [ca.densify(ca.mtimes(Jx.T, lam)), ca.densify(ca.mtimes(Ju.T, lam))],
                       ["x", "u", f"out_{o}", f"adj_{o}"], ["adj_x", "adj_u"])]
    if second_order:
        H = m.hessian()(x, u, lam)
        oax, oau = ca.MX.sym("out_adj_x", nx), ca.MX.sym("out_adj_u", nu)
        fns.append(ca.Function(
            f"jac_adj1_{name}", [x, u, out, lam, oax, oau],
            [H[:nx, :nx], H[:nx, nx:], ca.MX(nx, ny), Jx.T, H[nx:, :nx], H[nx:, nx:], ca.MX(nu, ny), Ju.T],
            ["x", "u", f"out_{o}", f"adj_{o}", "out_adj_x", "out_adj_u"],
            ["jac_adj_x_x", "jac_adj_x_u", f"jac_adj_x_out_{o}", f"jac_adj_x_adj_{o}",
             "jac_adj_u_x", "jac_adj_u_u", f"jac_adj_u_out_{o}", f"jac_adj_u_adj_{o}"]))
    return fns
