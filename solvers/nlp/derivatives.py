r"""The derivatives of a :class:`solvers.nlp.ocp.MultipleShootingOCP`'s NLP, assembled from its
stage functions (:class:`OCPDerivatives`, a base class of the OCP): the cost's constant
Hessian, the constraint Jacobian and the Hessian of the Lagrangian.

Per-stage functions of the :class:`~solvers.nlp.stage.StageModel` (value and Jacobian; the
exact Hessian of ``lam'F`` only when a method asks for it), evaluated for all stages in
one mapped call and scattered into the NLP's sparsity (``jac_g_fn``, ``jac_fg_fn``,
``hess_lag``): the solvers that accept user derivatives (IPOPT, sqpmethod, the RTI step)
get them; fatrop, which accepts none, gets the NLP written with an external F that
carries the same compiled derivatives (``nlp_ad``). The stage functions are generated to
C and compiled once (:mod:`solvers.nlp.codegen`, ``compiled=True``, the default), with
CasADi's virtual machine as the fallback (the OCP's ``codegen`` lists what was built and
why not).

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

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .buffered import BufferedCall

__all__ = ["OCPDerivatives"]


class OCPDerivatives:
    """The NLP's derivative functions, for :class:`solvers.nlp.ocp.MultipleShootingOCP` (its
    base class): they read the transcription's attributes (``stages``, ``w_sym``, ``p_sym``,
    ``Xw``/``Uw``, ``_g_of``, ``_fns``, ``_library`` ...): methods of the OCP, kept in their
    own module."""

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

    def stage_jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray | None, ...]:
        """(F values (nx, N), their Jacobian (nx, N (nx + nu)), h values, h Jacobian; the
        last two None without path rows) of stages k < N at states X (N+1, nx) and inputs
        U (N, nu): one mapped call each of the compiled functions, into reused arrays
        (views, overwritten by the next call: copy what must outlive it)."""
        if "stage_jac" not in self._fns:
            lib, N = self._library("jac"), self.N
            self._fns["stage_jac"] = (BufferedCall(lib["F_jac"].map(N)),
                                      BufferedCall(lib["h_jac"].map(N)) if self.nh else None)
        fjac, hjac = self._fns["stage_jac"]
        Xn, Jac = fjac(X[:-1].T, U.T)
        Hv, HJ = hjac(X[:-1].T, U.T) if hjac is not None else (None, None)
        return Xn, Jac, Hv, HJ

    def constant_jacobian(self) -> ca.DM:
        """d g / d w with the stage values F(x_k, u_k) and h(x_k, u_k) held: the linear rows'
        entries (g is linear in w, p and the stage values), a constant."""
        if "jac_const" not in self._fns:
            N, nx, w, p = self.N, self.nx, self.w_sym, self.p_sym
            Xn, Hn = ca.MX.sym("Xn", nx, N), ca.MX.sym("Hn", self.nh, N)
            fn = ca.Function("Jc", [w, p, Xn, Hn], [ca.jacobian(self._g_of(w, p, Xn, Hn), w)])
            self._fns["jac_const"] = ca.DM(fn(np.zeros(self.n_w), np.zeros(self.n_p), np.zeros((nx, N)),
                                              np.zeros((self.nh, N))))
        return self._fns["jac_const"]

    def _jacobian(self) -> tuple[ca.MX, ca.MX]:
        """(g, jac_g) from one mapped call of the compiled F_jac, scattered into the NLP's
        pattern; the linear rows' entries are constants."""
        if "jac_g" in self._fns:
            d = self._fns["jac_g"]
            return d["g"], d["J"]
        N = self.N
        w, p = self.w_sym, self.p_sym
        F_jac = self._library("jac")["F_jac"]
        jsp = self.model.F_jac.sparsity_out(1)
        Xnext, Jall = F_jac.map(N)(self.Xw, self.Uw)  # (nx, N), (nx, N*(nx+nu))
        Jc = self.constant_jacobian()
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
