"""The condensed QP form of :class:`~solvers.lq.ParametricQP` (states eliminated,
``z = [v, slacks]``, dense P and G; layout in docs/lq.md), as a mixin of ParametricQP.
"""
from __future__ import annotations

import numpy as np


class _CondensedForm:
    """Build and vector refresh of the condensed form (mixed into ParametricQP, which
    owns the attributes these methods read: ``lq``, ``n_blocks``, ``_soft`` ...)."""

    # ---------------------------------------------------------------- condensed build
    def _build_condensed(self, first: bool) -> None:
        lq, N, nx, nu = self.lq, self.lq.N, self.lq.nx, self.lq.nu
        nb, ns, soft = self.n_blocks, self.n_slack, self._soft
        nv = nb * nu
        A, B = lq.A, lq.B
        # Phi[k] = d x_k / d x0,  Gv[k] = d x_k / d v   (k = 0..N)
        Phi = np.empty((N + 1, nx, nx))
        Phi[0] = np.eye(nx)
        Gv = np.zeros((N + 1, nx, nv))
        for k in range(N):
            Phi[k + 1] = A[k] @ Phi[k]
            m = (self.block_of_stage[k] + 1) * nu  # columns that can be nonzero
            Gv[k + 1, :, :m] = A[k] @ Gv[k, :, :m]
            j = self.block_of_stage[k]
            Gv[k + 1, :, j * nu:(j + 1) * nu] += B[k]
        self._Phi, self._Gv = Phi, Gv
        Gv2 = Gv[1:].reshape(N * nx, nv)
        QG = np.einsum("kij,kjm->kim", lq.Q[1:], Gv[1:]).reshape(N * nx, nv)
        QPhi = np.einsum("kij,kjm->kim", lq.Q[1:], Phi[1:]).reshape(N * nx, nx)
        Pvv = Gv2.T @ QG
        Rb = self._block_sum(lq.R)
        for j in range(nb):
            Pvv[j * nu:(j + 1) * nu, j * nu:(j + 1) * nu] += Rb[j]
        Pvv = 0.5 * (Pvv + Pvv.T)
        P = np.zeros((self.n_vars, self.n_vars))
        P[:nv, :nv] = Pvv
        P[nv:, nv:] = np.diag(soft.rho_quad)
        self._Gv2T = np.ascontiguousarray(Gv2.T)
        self._Fx0 = Gv2.T @ QPhi  # d q_v / d x0

        # ---- inequality rows: C/D rows, then all state-bound rows; h = h_base - Hx0 @ x0
        # each row: a'x_k + e'v - s <= e_r, stored as (k, a, direct v-row, slack, rhs)
        rowsG, rowsH, rhs, rowk, rowa = [], [], [], [], []
        if lq.d is not None:
            for k in range(N):
                fin = np.nonzero(np.isfinite(lq.d[k]))[0]
                if not fin.size:
                    continue
                Ck = lq.C[k][fin]
                g = Ck @ Gv[k]
                j = self.block_of_stage[k]
                g[:, j * nu:(j + 1) * nu] += lq.D[k][fin]
                gs = np.zeros((fin.size, ns))
                sm = soft.cd_map[k, fin]
                gs[np.nonzero(sm >= 0)[0], sm[sm >= 0]] = -1.0
                rowsG.append(np.hstack([g, gs]))
                rowsH.append(Ck @ Phi[k])
                rhs.append(lq.d[k][fin])
                rowk.append(np.full(fin.size, k))
                rowa.append(Ck)
        for k in range(1, N + 1):
            for sign, bnd in ((1.0, lq.x_ub), (-1.0, lq.x_lb)):
                if bnd is None:
                    continue
                fin = np.nonzero(np.isfinite(bnd[k - 1]))[0]
                if not fin.size:
                    continue
                gs = np.zeros((fin.size, ns))
                sm = soft.x_map[k - 1, fin]
                gs[np.nonzero(sm >= 0)[0], sm[sm >= 0]] = -1.0
                rowsG.append(np.hstack([sign * Gv[k][fin], gs]))
                rowsH.append(sign * Phi[k][fin])
                rhs.append(sign * bnd[k - 1][fin])
                rowk.append(np.full(fin.size, k))
                a = np.zeros((fin.size, nx))
                a[np.arange(fin.size), fin] = sign
                rowa.append(a)
        if rowsG:
            G = np.vstack(rowsG)
            self._Hx0 = np.vstack(rowsH)
            self._h_rhs = np.concatenate(rhs)
            self._h_k = np.concatenate(rowk)
            self._h_a = np.vstack(rowa)
        else:
            G = None
            self._Hx0 = self._h_rhs = self._h_k = self._h_a = None
        self.n_eq = 0
        self.n_ineq = 0 if G is None else G.shape[0]

        lo, hi = self._blocked_bounds()
        lb = np.concatenate([lo.ravel(), np.zeros(ns)])
        ub = np.concatenate([hi.ravel(), np.full(ns, np.inf)])
        if first:
            self.P, self.G, self.A = P, G, None
            if np.all(np.isinf(lb)) and np.all(np.isinf(ub)):
                self._lb = self._ub = None
            else:
                self._lb, self._ub = lb, ub
        else:  # same objects, new values
            self.P[...] = P
            if G is not None:
                self.G[...] = G
        self._refresh_condensed_vectors()

    def _free_traj(self, c) -> np.ndarray:
        """States (N+1, nx) from x0 = 0 and v = 0 driven by c alone."""
        lq = self.lq
        s = np.zeros((lq.N + 1, lq.nx))
        A = lq.A
        for k in range(lq.N):
            s[k + 1] = A[k] @ s[k] + c[k]
        return s

    def _cond_q_base(self, q, r, sc) -> np.ndarray:
        lq = self.lq
        w = np.einsum("kij,kj->ki", lq.Q[1:], sc[1:]) + q[1:]
        qv = self._Gv2T @ w.ravel() + self._block_sum(r).ravel()
        return np.concatenate([qv, self._soft.rho])

    def _cond_h_base(self, sc):
        if self._h_rhs is None:
            return None
        return self._h_rhs - np.einsum("ij,ij->i", self._h_a, sc[self._h_k])

    def _refresh_condensed_vectors(self) -> None:
        lq = self.lq
        self._sc = self._free_traj(lq.c)
        self._qbase = self._cond_q_base(lq.q, lq.r, self._sc)
        self._hbase = self._cond_h_base(self._sc)
        nv = self.n_blocks * lq.nu
        self._Fx0_full = np.vstack([self._Fx0, np.zeros((self.n_slack, lq.nx))]) \
            if self.n_slack else self._Fx0
        assert self._Fx0_full.shape == (nv + self.n_slack, lq.nx)
