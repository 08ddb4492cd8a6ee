r"""The nonlinear MPC problem of thesis section 5.3 as ONE parametric CasADi NLP.

Multiple shooting on a discrete model ``x_{k+1} = F(x_k, u_k)`` (RK4 of the nonlinear
plant by default, any CasADi Function in general), with the cost of eq. (5.2) in the
convention of the suite's LQ problems (``solvers.lq``, the LMPC's ``problems.lq_tracking``):
the input penalised relative to its reference, and a factor 1/2, which leaves the
minimiser of the printed cost unchanged and gives the slack penalty ``rho`` the same
meaning as in the LMPC::

    J = sum_{k<N} 1/2 (x_k - xr_k)'Q(x_k - xr_k) + 1/2 (u_k - ur_k)'R(u_k - ur_k)
        + 1/2 (x_N - xr_N)'Qf(x_N - xr_N)  +  sum_{k=1..N} rho 1's_k + 1/2 rho_quad s_k's_k

    s.t. x_0 = x0                          (the measured state, a parameter)
         x_{k+1} - F(x_k, u_k) = 0         k = 0..N-1
         lo <= G u_k <= hi                  k = 0..N-1  (per-rotor thrust limits)
         x_lo <= x_k <= x_hi                k = 1..N    (hard), or
         x_k - s_k <= x_hi, x_k + s_k >= x_lo, s_k >= 0   (soft: one slack per bounded
                                                            component, exact L1 penalty)

Parameters ``p = [x0, vec(X_ref) (N+1, nx) row-major, vec(U_ref) (N, nu) row-major]``:
the NLP is built once and re-solved with new values; nothing is rebuilt per step.

Layout (what fatrop's structure detection needs, and what every other backend is given
too, so all backends solve the same problem): decision variables stage by stage,
``w = [x_0, u_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N]`` (the slacks
of stage k are "controls" of stage k for fatrop, the terminal stage has them as its only
controls); constraint rows stage by stage, each stage's gap-closing rows first::

    [gap_0; path_0; gap_1; path_1; ...; gap_{N-1}; path_{N-1}; path_N]
    gap_k  = x_{k+1} - F(x_k, u_k)                   (equality, tagged True)
    path_0 = [x_0 - x0 (equality), G u_0]
    path_k = [G u_k, state-bound rows of x_k]        (k >= 1; path_N: state-bound rows only)

The variable bounds are ``s >= 0`` and, by default, the hard state bounds on x_1..x_N
(``hard_bounds="box"``; "rows" makes them rows of g like the soft ones).

Derivatives: CasADi's own AD of this MX graph costs 1.3-2.5 ms per stage for the Jacobian
and ~6 ms per stage for the exact Hessian (two quads); ``jac_g_fn``/``jac_fg_fn`` and
``hess_lag()`` give the same matrices from per-stage SX functions evaluated in one mapped
call (0.6 ms and 2.6 ms per stage), for the solvers that accept them (IPOPT, sqpmethod;
not fatrop). ``hess_lag("gauss-newton")`` is the constant blockdiag(Q, R, rho_quad I,
..., Qf) of the least-squares cost (constraint curvature dropped), PSD.
"""
from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["NMPCProblem", "compile_function", "linear_model", "nonlinear_model"]

COMPILE_FLAGS = ("-O1", "-march=native")  # measured: -O1 32 s, 3x the VM; -O2/-O3 minutes


def compile_function(fn: ca.Function, *, flags=COMPILE_FLAGS, cache_dir=None) -> ca.Function:
    """`fn` as compiled C (CasADi codegen + gcc), loaded with ``ca.external``.

    The shared library is cached under ``$CABLEBENCH_CACHE`` (default
    ``~/.cache/cablebench``)/casadi, keyed by a hash of the generated source, the flags and
    the machine, so each model is compiled once (the two-quad RK4 Jacobian: ~30 s with
    -O1; its evaluation is about 3x faster than CasADi's virtual machine). The result
    has no derivatives: use it where only values are needed."""
    root = Path(cache_dir or os.environ.get("CABLEBENCH_CACHE", Path.home() / ".cache" / "cablebench"))
    cache = root / "casadi"
    cache.mkdir(parents=True, exist_ok=True)
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            fn.generate(f"{name}.c")
        finally:
            os.chdir(cwd)
        src = Path(tmp, f"{name}.c").read_text()
        key = hashlib.sha256("\n".join([src, " ".join(flags), platform.machine(), platform.node(),
                                         ca.__version__]).encode()).hexdigest()[:16]
        so = cache / f"{name}_{key}.so"
        if not so.exists():
            out = Path(tmp, "lib.so")
            subprocess.run(["gcc", "-fPIC", "-shared", *flags, str(Path(tmp, f"{name}.c")), "-o", str(out), "-lm"],
                           check=True, capture_output=True)
            staged = so.with_suffix(f".{os.getpid()}.tmp")
            shutil.copyfile(out, staged)
            os.replace(staged, so)  # atomic: concurrent builders never load a partial file
    return ca.external(name, str(so))


def nonlinear_model(system, dt: float, substeps: int = 1) -> ca.Function:
    """F(x, u) -> x+ : `substeps` RK4 steps of the nonlinear plant over dt (expanded SX)."""
    from problems.discrete import DiscreteModel

    return DiscreteModel(system, dt, substeps).F


def linear_model(system, x_eq: np.ndarray, u_eq: np.ndarray, dt: float) -> ca.Function:
    """F(x, u) = x_eq + Ad (x - x_eq) + Bd (u - u_eq): the exact ZOH discretisation of the
    linearisation about (x_eq, u_eq) (the trim: then the linearised plant xdot = A dx + B du)."""
    Ad, Bd = system.linearize(x_eq, u_eq, dt=dt)
    x, u = ca.SX.sym("x", system.nx), ca.SX.sym("u", system.nu)
    xn = ca.DM(x_eq) + ca.mtimes(ca.DM(Ad), x - ca.DM(x_eq)) + ca.mtimes(ca.DM(Bd), u - ca.DM(u_eq))
    return ca.Function("F_lin", [x, u], [xn], ["x", "u"], ["xnext"])


@dataclass(frozen=True)
class _Stage:
    """Index sets of one stage inside w and g."""

    x: np.ndarray  # indices of x_k in w
    u: np.ndarray  # indices of u_k in w (empty at k = N)
    s: np.ndarray  # indices of s_k in w
    gap: np.ndarray  # rows of x_{k+1} - F(x_k, u_k) (k < N)
    x0: np.ndarray  # rows of x_0 - x0 (k = 0)
    ug: np.ndarray  # rows of G u_k
    xb: np.ndarray  # rows of the state bounds of x_k (2 rows per component when soft)


class NMPCProblem:
    """Multiple-shooting NMPC transcription (see the module docstring).

    Parameters
    ----------
    F : CasADi Function (x, u) -> x+ (nx, nu inferred)
    N : horizon (number of shooting intervals)
    Q, R, Qf : weights (nx, nx), (nu, nu), (nx, nx)
    u_con : (G, lo, hi) with lo <= G u <= hi, or None; rows with both bounds infinite dropped
    x_bounds : (lo, hi) over the state, +-inf where unbounded, or None
    soft : soften the state bounds (bool, or a mask over the state)
    hard_bounds : "box" (hard state bounds as variable bounds lbx/ubx, the default) or
        "rows" (as rows of g, like the soft ones)
    compiled : evaluate the per-stage Jacobian of F (the solvers' main cost) as compiled C
        (:func:`compile_function`, cached on disk; the first build of a model takes ~30 s)
    rho, rho_quad : linear (exact) and quadratic slack penalties (scalars)
    """

    def __init__(self, F: ca.Function, N: int, Q, R, Qf, *, u_con=None, x_bounds=None,
                 soft=False, rho: float = 1e4, rho_quad: float = 0.0, hard_bounds: str = "box",
                 compiled: bool = False) -> None:
        if int(N) != N or N < 1:
            raise ValueError(f"N must be a positive integer, got {N!r}")
        self.F, self.N = F, int(N)
        self.nx, self.nu = nx, nu = F.size1_in(0), F.size1_in(1)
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
        self.compiled = bool(compiled)
        # ---- input rows
        if u_con is None:
            self.G, self.g_lo, self.g_hi = np.zeros((0, nu)), np.zeros(0), np.zeros(0)
        else:
            G, lo, hi = (np.asarray(a, float) for a in u_con)
            keep = np.isfinite(lo) | np.isfinite(hi)
            self.G, self.g_lo, self.g_hi = G[keep], lo[keep], hi[keep]
        # ---- state bounds
        if x_bounds is None:
            x_lo, x_hi = np.full(nx, -np.inf), np.full(nx, np.inf)
        else:
            x_lo, x_hi = (np.asarray(a, float).copy() for a in x_bounds)
        self.x_lo, self.x_hi = x_lo, x_hi
        self.ib = np.flatnonzero(np.isfinite(x_lo) | np.isfinite(x_hi))  # bounded components
        soft_mask = np.broadcast_to(np.asarray(soft, bool), (nx,))
        self.i_soft = np.array([i for i in self.ib if soft_mask[i]], dtype=int)
        self.i_hard = np.array([i for i in self.ib if not soft_mask[i]], dtype=int)
        self.ns = len(self.i_soft)
        self._build()

    # ------------------------------------------------------------------ transcription
    def _build(self) -> None:
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        ng_u, nh = len(self.G), len(self.i_hard)
        # variable offsets
        stages_w = []
        off = 0
        for k in range(N + 1):
            ix = np.arange(off, off + nx); off += nx
            iu = np.arange(off, off + nu) if k < N else np.zeros(0, int); off += len(iu)
            is_ = np.arange(off, off + ns) if k >= 1 else np.zeros(0, int); off += len(is_)
            stages_w.append((ix, iu, is_))
        self.n_w = off
        self.n_p = nx + (N + 1) * nx + N * nu
        w = ca.MX.sym("w", self.n_w)
        p = ca.MX.sym("p", self.n_p)
        x0 = p[:nx]
        Xr = ca.reshape(p[nx:nx + (N + 1) * nx], nx, N + 1)
        Ur = ca.reshape(p[nx + (N + 1) * nx:], nu, N)
        X = [w[ix] for ix, _, _ in stages_w]
        U = [w[iu] for _, iu, _ in stages_w[:N]]
        S = [w[is_] for _, _, is_ in stages_w]
        Xnext = ca.horzcat(*[self.F(X[k], U[k]) for k in range(N)])
        Q, R, Qf = ca.DM(self.Q), ca.DM(self.R), ca.DM(self.Qf)
        f = 0
        for k in range(N):
            dx, du = X[k] - Xr[:, k], U[k] - Ur[:, k]
            f += 0.5 * (ca.bilin(Q, dx, dx) + ca.bilin(R, du, du))
        dx = X[N] - Xr[:, N]
        f += 0.5 * ca.bilin(Qf, dx, dx)
        if ns:
            for k in range(1, N + 1):
                f += self.rho * ca.sum1(S[k]) + 0.5 * self.rho_quad * ca.sumsqr(S[k])
        g, lbg, ubg, eq = [], [], [], []
        stages = []
        row = 0

        def add(expr, lo, hi, equality):
            nonlocal row
            n = expr.size1()
            g.append(expr); lbg.append(np.broadcast_to(lo, (n,))); ubg.append(np.broadcast_to(hi, (n,)))
            eq.extend([equality] * n)
            rows = np.arange(row, row + n); row += n
            return rows

        G = ca.DM(self.G)
        empty = np.zeros(0, int)
        for k in range(N + 1):
            ix, iu, is_ = stages_w[k]
            gap = add(X[k + 1] - Xnext[:, k], 0.0, 0.0, True) if k < N else empty
            r_x0 = add(X[0] - x0, 0.0, 0.0, True) if k == 0 else empty
            r_ug = add(ca.mtimes(G, U[k]), self.g_lo, self.g_hi, False) if (k < N and ng_u) else empty
            xb = []
            if k >= 1:
                if nh and self.hard_bounds == "rows":
                    xb.append(add(X[k][self.i_hard], self.x_lo[self.i_hard], self.x_hi[self.i_hard], False))
                if ns:
                    # one slack per component, shared by its two bounds (only one can be active);
                    # a row only for each finite side
                    up = np.flatnonzero(np.isfinite(self.x_hi[self.i_soft]))
                    dn = np.flatnonzero(np.isfinite(self.x_lo[self.i_soft]))
                    if len(up):
                        xb.append(add(X[k][self.i_soft[up].tolist()] - S[k][up.tolist()], -np.inf,
                                      self.x_hi[self.i_soft[up]], False))
                    if len(dn):
                        xb.append(add(X[k][self.i_soft[dn].tolist()] + S[k][dn.tolist()],
                                      self.x_lo[self.i_soft[dn]], np.inf, False))
            xb = np.concatenate(xb) if xb else empty
            stages.append(_Stage(ix, iu, is_, gap, r_x0, r_ug, xb))
        self.stages = stages
        self.n_g = row
        self.w_sym, self.p_sym = w, p
        self.f_expr = f
        self.g_expr = ca.vertcat(*g)
        self.lbg = np.concatenate(lbg).astype(float)
        self.ubg = np.concatenate(ubg).astype(float)
        self.equality = list(eq)
        self.lbx = np.full(self.n_w, -np.inf)
        self.ubx = np.full(self.n_w, np.inf)
        for st in stages:
            self.lbx[st.s] = 0.0
        if nh and self.hard_bounds == "box":  # hard state bounds as variable bounds on x_1..x_N
            for st in stages[1:]:
                self.lbx[st.x[self.i_hard]] = self.x_lo[self.i_hard]
                self.ubx[st.x[self.i_hard]] = self.x_hi[self.i_hard]
        self.nlp = {"x": w, "p": p, "f": f, "g": self.g_expr}
        # index arrays for (un)packing
        self.idx_x = np.stack([st.x for st in stages])  # (N+1, nx)
        self.idx_u = np.stack([st.u for st in stages[:N]])  # (N, nu)
        self.idx_s = np.stack([st.s for st in stages[1:]]) if ns else np.zeros((N, 0), int)
        self._build_derivatives()
        # KKT diagnostics: constraint values, gradient of the Lagrangian (one reverse sweep)
        lam_g, lam_x = ca.MX.sym("lam_g", self.n_g), ca.MX.sym("lam_x", self.n_w)
        lag = f + ca.dot(lam_g, self.g_expr)
        self._kkt = ca.Function("kkt", [w, p, lam_g, lam_x],
                                [self.g_expr, ca.gradient(lag, w) + lam_x, f])
        self._cost = ca.Function("cost", [w, p], [f])

    def _build_derivatives(self) -> None:
        """Structure-exploiting first and second derivatives for the solvers that accept
        them (IPOPT: jac_g, hess_lag; sqpmethod: jac_fg, hess_lag).

        CasADi's automatic NLP Jacobian differentiates the whole MX graph (1.3-2.5 ms per
        stage for two quads); here the per-stage AD Jacobian of F (an expanded SX function,
        ~0.6 ms per stage) is evaluated for all stages in one mapped call and scattered
        into the NLP's sparsity pattern, the linear rows (x0, G u, state bounds) being
        constants. Likewise the exact Hessian: the cost part is constant, the dynamics part
        is -sum_k Hess_(x_k,u_k)(lam_k' F(x_k, u_k)) from one mapped per-stage Hessian.
        """
        N, nx, nu = self.N, self.nx, self.nu
        nxu = nx + nu
        w, p = self.w_sym, self.p_sym
        stages = self.stages
        sym = ca.SX if self.F.is_a("SXFunction") else ca.MX
        xs, us = sym.sym("x", nx), sym.sym("u", nu)
        xn = self.F(xs, us)
        xu = ca.vertcat(xs, us)
        Jk = ca.Function("F_jac_stage", [xs, us], [xn, ca.jacobian(xn, xu)])
        jsp = Jk.sparsity_out(1)  # structural pattern of dF/d(x, u), the same for every stage
        if self.compiled:
            Jk = compile_function(Jk)
        jr, jc = (np.asarray(a, int) for a in jsp.get_triplet())
        Xw = ca.horzcat(*[w[st.x] for st in stages[:N]])
        Uw = ca.horzcat(*[w[st.u] for st in stages[:N]])
        Xnext, Jall = Jk.map(N)(Xw, Uw)  # (nx, N), (nx, N*nxu): N copies of jsp side by side
        # ---- triplets (row, col, source); a source indexes [constants; -vec(Jall)]
        gap_rows = np.concatenate([st.gap for st in stages[:N]])
        lin_rows = np.setdiff1d(np.arange(self.n_g), gap_rows)
        rows, cols, srcs, consts = [], [], [], []
        n_c = 0

        def add_const(r, c, v):
            nonlocal n_c
            rows.append(np.asarray(r, int)); cols.append(np.asarray(c, int))
            srcs.append(n_c + np.arange(len(v))); consts.append(np.asarray(v, float)); n_c += len(v)

        if len(lin_rows):  # linear rows: their Jacobian is constant, evaluate it once
            Jlin = ca.Function("Jlin", [w, p], [ca.jacobian(self.g_expr[lin_rows.tolist()], w)])
            Jl = ca.DM(Jlin(np.zeros(self.n_w), np.zeros(self.n_p)))
            r, c = Jl.sparsity().get_triplet()
            add_const(lin_rows[np.asarray(r, int)], c, Jl.nonzeros())
        dyn = []
        for k in range(N):
            st, nxt = stages[k], stages[k + 1]
            add_const(st.gap, nxt.x, np.ones(nx))  # + x_{k+1}
            dyn.append((st.gap[jr], np.concatenate([st.x, st.u])[jc], k * jsp.nnz() + np.arange(jsp.nnz())))
        for r, c, s_ in dyn:  # - dF/d(x_k, u_k): the nonzeros of Jall's block k
            rows.append(r); cols.append(c); srcs.append(n_c + s_)
        rows_all, cols_all, src_all = np.concatenate(rows), np.concatenate(cols), np.concatenate(srcs)
        order = np.lexsort((rows_all, cols_all))  # CCS order: by column, then row
        rows_all, cols_all, src_all = rows_all[order], cols_all[order], src_all[order]
        sp = ca.Sparsity.triplet(self.n_g, self.n_w, rows_all.tolist(), cols_all.tolist())
        if sp.nnz() != len(rows_all):
            raise RuntimeError("NMPCProblem: duplicate entries in the Jacobian assembly")
        nz_all = ca.vertcat(ca.DM(np.concatenate(consts)), -Jall.nz[:])
        jac_g = ca.MX(sp, nz_all[src_all.tolist()])
        g_fast = self._g_from(Xnext)
        self.jac_g_fn = ca.Function("nlp_jac_g", [w, p], [g_fast, jac_g], ["x", "p"], ["g", "jac_g_x"])
        self.jac_fg_fn = ca.Function("nlp_jac_fg", [w, p],
                                     [self.f_expr, ca.gradient(self.f_expr, w), g_fast, jac_g],
                                     ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"])
        # ---- Hessians: the cost's (constant: the Gauss-Newton Hessian) + the dynamics'
        H = np.zeros((self.n_w, self.n_w))
        for k, st in enumerate(stages):
            H[np.ix_(st.x, st.x)] = self.Qf if k == N else self.Q
            if k < N:
                H[np.ix_(st.u, st.u)] = self.R
            if len(st.s):
                H[st.s, st.s] = self.rho_quad
        self.H_gn = H
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.n_g)
        args, names = [w, p, lam_f, lam_g], (["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        Hgn = ca.DM(ca.Sparsity.diag(self.n_w), 0.0) + ca.sparsify(ca.DM(H))  # keep the diagonal
        ls = sym.sym("lam", nx)
        Hk = ca.Function("F_hess_stage", [xs, us, ls], [ca.hessian(ca.dot(ls, xn), xu)[0]])
        hsp = Hk.sparsity_out(0)
        if self.compiled:
            Hk = compile_function(Hk)
        hr, hc = (np.asarray(a, int) for a in hsp.get_triplet())
        Lgap = ca.horzcat(*[lam_g[st.gap] for st in stages[:N]])
        Hall = Hk.map(N)(Xw, Uw, Lgap)  # (nxu, N*nxu): N copies of hsp side by side
        r_d, c_d, s_d = [], [], []
        for k in range(N):
            idx = np.concatenate([stages[k].x, stages[k].u])
            r_d.append(idx[hr]); c_d.append(idx[hc]); s_d.append(k * hsp.nnz() + np.arange(hsp.nnz()))
        r_d, c_d, s_d = np.concatenate(r_d), np.concatenate(c_d), np.concatenate(s_d)
        o = np.lexsort((r_d, c_d))
        dyn_sp = ca.Sparsity.triplet(self.n_w, self.n_w, r_d[o].tolist(), c_d[o].tolist())
        Hdyn = ca.MX(dyn_sp, -Hall.nz[:][s_d[o].tolist()])  # the stage blocks do not overlap
        sp_h = dyn_sp + Hgn.sparsity()
        Hex = ca.project(lam_f * Hgn, sp_h) + ca.project(Hdyn, sp_h)
        Hgn_mx = lam_f * Hgn
        self._hess = {
            ("gauss-newton", False): ca.Function("nlp_hess_l", args, [Hgn_mx], *names),
            ("gauss-newton", True): ca.Function("nlp_hess_l", args, [ca.triu(Hgn_mx)], *names),
            ("exact", False): ca.Function("nlp_hess_l", args, [Hex], *names),
            ("exact", True): ca.Function("nlp_hess_l", args, [ca.triu(Hex)], *names),
        }

    def _g_from(self, Xnext: ca.MX) -> ca.MX:
        """g with the gap rows from precomputed F values (the same rows, in g's order)."""
        w, N = self.w_sym, self.N
        gap_rows = np.concatenate([st.gap for st in self.stages[:N]])
        lin_rows = np.setdiff1d(np.arange(self.n_g), gap_rows)
        gaps = ca.vertcat(*[w[self.stages[k + 1].x] - Xnext[:, k] for k in range(N)])
        g_lin = self.g_expr[lin_rows.tolist()] if len(lin_rows) else ca.MX(0, 1)
        pos = np.empty(self.n_g, int)
        pos[gap_rows] = np.arange(len(gap_rows))
        pos[lin_rows] = len(gap_rows) + np.arange(len(lin_rows))
        return ca.vertcat(gaps, g_lin)[pos.tolist()]

    def hess_lag(self, kind: str = "gauss-newton", triu: bool = False) -> ca.Function:
        """The Hessian of the Lagrangian as an nlpsol ``hess_lag`` Function: "gauss-newton"
        (constant, PSD) or "exact"; ``triu`` for IPOPT (upper triangle), full for sqpmethod."""
        try:
            return self._hess[(kind, bool(triu))]
        except KeyError:
            raise ValueError(f"unknown hessian {kind!r}; choose 'gauss-newton' or 'exact'") from None

    # ------------------------------------------------------------------ parameters
    def params(self, x0, X_ref, U_ref) -> np.ndarray:
        """p from the measured state (nx,), reference states (N+1, nx) and inputs (N, nu)."""
        N, nx, nu = self.N, self.nx, self.nu
        x0, X_ref, U_ref = (np.asarray(a, float) for a in (x0, X_ref, U_ref))
        if x0.shape != (nx,) or X_ref.shape != (N + 1, nx) or U_ref.shape != (N, nu):
            raise ValueError(f"params: x0 ({nx},), X_ref ({N + 1}, {nx}), U_ref ({N}, {nu}) expected, "
                             f"got {x0.shape}, {X_ref.shape}, {U_ref.shape}")
        return np.concatenate([x0, X_ref.ravel(), U_ref.ravel()])

    # ------------------------------------------------------------------ (un)packing
    def pack(self, X, U, S=None) -> np.ndarray:
        w = np.zeros(self.n_w)
        w[self.idx_x] = X
        w[self.idx_u] = U
        if self.ns and S is not None:
            w[self.idx_s] = S
        return w

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X (N+1, nx), U (N, nu), S (N, ns) slacks of stages 1..N)."""
        w = np.asarray(w, float).ravel()
        return w[self.idx_x], w[self.idx_u], w[self.idx_s]

    def initial_guess(self, x0, X_ref, U_ref, mode: str = "rollout") -> np.ndarray:
        """Cold start with the reference inputs and zero slacks; the states either rolled out
        from x0 under those inputs ("rollout": no shooting gaps; from a hover trim input the
        formation simply hovers where it is) or the reference states ("reference", x_0 the
        measured state: gaps as large as the initial tracking error)."""
        U = np.asarray(U_ref, float)
        if mode == "rollout":
            X = np.empty((self.N + 1, self.nx))
            X[0] = x0
            for k in range(self.N):
                X[k + 1] = np.asarray(self.F(X[k], U[k])).ravel()
            if not np.all(np.isfinite(X)):
                mode = "reference"
        if mode == "reference":
            X = np.array(X_ref, float)
            X[0] = x0
        elif mode != "rollout":
            raise ValueError(f"initial guess mode must be 'rollout' or 'reference', got {mode!r}")
        return self.pack(X, U)

    def shift(self, w, lam_g=None, lam_x=None, x0=None):
        """Shift a solution one stage forward for the next solve: stage k takes stage k+1's
        values, the last stage repeats itself (x_N is also propagated by F with the last
        input); the multipliers of each row group move with their stage."""
        N = self.N
        X, U, S = self.unpack(w)
        Xs = np.vstack([X[1:], np.asarray(self.F(X[N], U[N - 1])).ravel()[None]])
        Us = np.vstack([U[1:], U[-1:]])
        Ss = np.vstack([S[1:], S[-1:]]) if self.ns else None
        if x0 is not None:
            Xs[0] = x0
        w_new = self.pack(Xs, Us, Ss)
        out = [w_new]
        if lam_g is not None:
            lam_g = np.asarray(lam_g, float).ravel()
            lg = lam_g.copy()  # rows without a successor keep their own multipliers
            st = self.stages
            for k in range(N):
                for grp in ("gap", "ug", "xb"):
                    dst, src = getattr(st[k], grp), getattr(st[k + 1], grp)
                    if len(dst) and len(src) == len(dst):
                        lg[dst] = lam_g[src]
            # the x0 row's multiplier is the costate of x_0; the new x_0 is the old x_1, whose
            # costate is the old gap_0 multiplier (stationarity in x_1: ... + lam_gap0 - ... = 0)
            lg[st[0].x0] = lam_g[st[0].gap]
            out.append(lg)
        if lam_x is not None:
            lam_x = np.asarray(lam_x, float).ravel()
            Lx, Lu, Ls = self.unpack(lam_x)
            out.append(self.pack(np.vstack([Lx[1:], Lx[-1:]]), np.vstack([Lu[1:], Lu[-1:]]),
                                 np.vstack([Ls[1:], Ls[-1:]]) if self.ns else None))
        return out[0] if len(out) == 1 else tuple(out)

    # ------------------------------------------------------------------ accuracy
    def kkt_residuals(self, w, p, lam_g, lam_x) -> tuple[float, float, float, float]:
        """(primal residual, dual residual, complementarity, objective) at (w, lam), unscaled.

        primal: max violation of lbg <= g <= ubg and lbx <= w <= ubx;
        dual: inf-norm of grad f + J_g' lam_g + lam_x (CasADi's sign convention);
        complementarity: max over inequality rows of |lam| times the distance to the bound
        its sign says is active (0 for equalities) -- the NLP analogue of a duality gap.
        """
        g, grad, f = (np.asarray(a, float).ravel() for a in self._kkt(w, p, lam_g, lam_x))
        w = np.asarray(w, float).ravel()
        viol = max(np.max(np.maximum(self.lbg - g, g - self.ubg), initial=0.0),
                   np.max(np.maximum(self.lbx - w, w - self.ubx), initial=0.0), 0.0)
        lam_g, lam_x = np.asarray(lam_g, float).ravel(), np.asarray(lam_x, float).ravel()
        lam = np.concatenate([lam_g, lam_x])
        v = np.concatenate([g, w])
        lo, hi = np.concatenate([self.lbg, self.lbx]), np.concatenate([self.ubg, self.ubx])
        # a multiplier pushing against an absent bound is dual infeasibility too
        wrong_sign = np.where(lam > 0, lam * ~np.isfinite(hi), 0.0) + np.where(lam < 0, -lam * ~np.isfinite(lo), 0.0)
        dual = float(max(np.max(np.abs(grad), initial=0.0), np.max(wrong_sign, initial=0.0)))
        d_hi = np.where(np.isfinite(hi), hi - v, 0.0)
        d_lo = np.where(np.isfinite(lo), v - lo, 0.0)
        comp = np.where(lam > 0, lam * d_hi, -lam * d_lo)
        comp[lo == hi] = 0.0
        gap = float(np.max(np.abs(comp), initial=0.0))
        return float(viol), dual, gap, float(f[0])

    def cost(self, w, p) -> float:
        return float(self._cost(w, p))

    def max_slack(self, w) -> float:
        _, _, S = self.unpack(w)
        return float(np.max(S, initial=0.0)) if S.size else 0.0
