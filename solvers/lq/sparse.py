"""The sparse QP form of :class:`~solvers.lq.ParametricQP` (``z = [v_0, x_1, ..., x_N, slacks]``,
dynamics as equality rows; layout in docs/lq.md), as a mixin of ParametricQP.
"""
from __future__ import annotations

import numpy as np

from .assembly import _Assembly


class _SparseForm:
    """Build and vector refresh of the sparse form (mixed into ParametricQP, which owns
    the attributes these methods read: ``lq``, ``u_index``, ``x_index``, ``_soft`` ...)."""

    # ---------------------------------------------------------------- sparse build
    def _build_sparse(self) -> None:
        lq, N, nx, nu = self.lq, self.lq.N, self.lq.nx, self.lq.nu
        nz, soft = self.n_vars, self._soft
        ks = np.arange(N)
        ublk = self.u_index[self.block_of_stage]  # (N, nu) positions of u_k
        self._patterns: dict[str, tuple[np.ndarray, int]] = {}  # name -> (pattern, first k used)

        # ---- P
        Pa = _Assembly((nz, nz))
        pat = self._pattern("Q", lq.Q[1:])
        self._patterns["Q"] = (pat, 1)
        ii, jj = np.nonzero(pat)
        kk = ks[:, None] + 1  # Q_1..Q_N at x_index[0..N-1]
        Pa.add(self.x_index[:, ii], self.x_index[:, jj], "Q", kk * nx * nx + ii * nx + jj)
        pat = self._pattern("R", lq.R)
        self._patterns["R"] = (pat, 0)
        ii, jj = np.nonzero(pat)
        Pa.add(ublk[:, ii], ublk[:, jj], "R", ks[:, None] * nu * nu + ii * nu + jj)
        qd = soft.rho_quad > 0
        Pa.add(self.slack_index[qd], self.slack_index[qd], None, None, soft.rho_quad[qd])
        self._Pa = Pa
        arrays = self._arrays(lq)
        self.P = Pa.build(arrays)

        # ---- equality constraints (dynamics)
        Aa = _Assembly((N * nx, nz))
        rows = np.arange(N * nx).reshape(N, nx)
        Aa.add(rows, self.x_index, None, None, 1.0)
        pat = self._pattern("A", lq.A, skip_first=True)
        self._patterns["A"] = (pat, 1)
        ii, jj = np.nonzero(pat)
        k1 = ks[1:, None]
        Aa.add(rows[1:][:, ii], self.x_index[:-1][:, jj], "A", k1 * nx * nx + ii * nx + jj, -1.0)
        pat = self._pattern("B", lq.B)
        self._patterns["B"] = (pat, 0)
        ii, jj = np.nonzero(pat)
        Aa.add(rows[:, ii], ublk[:, jj], "B", ks[:, None] * nx * nu + ii * nu + jj, -1.0)
        self._Aa = Aa
        self.A = Aa.build(arrays)
        self.n_eq = N * nx

        # ---- inequality rows: C/D rows (stage-major), then soft state rows
        Ga_rows = 0
        parts = []
        h_base = []
        g_stage: list[np.ndarray] = []
        self._h0_rows = np.zeros(0, dtype=np.int64)
        self._h0_sel = np.zeros(0, dtype=np.int64)
        if lq.d is not None:
            nc = lq.nc
            fin = np.isfinite(lq.d)
            rowmap = np.full((N, nc), -1)
            rowmap[fin] = np.arange(int(fin.sum()))
            Ga_rows = int(fin.sum())
            h_base.append(lq.d[fin])
            patC = self._pattern("C", lq.C, skip_first=True)
            patD = self._pattern("D", lq.D)
            self._patterns["C"] = (patC, 1)
            self._patterns["D"] = (patD, 0)
            ci, cj = np.nonzero(patC)
            kk = np.broadcast_to(ks[1:, None], (N - 1, ci.size))
            r = rowmap[1:][:, ci]
            ok = r >= 0
            parts.append((r[ok], self.x_index[:-1][:, cj][ok], "C",
                          (kk * nc * nx + ci * nx + cj)[ok], 1.0))
            di, dj = np.nonzero(patD)
            kk = np.broadcast_to(ks[:, None], (N, di.size))
            r = rowmap[:, di]
            ok = r >= 0
            parts.append((r[ok], ublk[:, dj][ok], "D", (kk * nc * nu + di * nu + dj)[ok], 1.0))
            sm = soft.cd_map[fin]  # slack per row (in row order) or -1
            rr = np.arange(Ga_rows)[sm >= 0]
            parts.append((rr, self.slack_index[sm[sm >= 0]], None, None, -1.0))
            self._h0_rows = rowmap[0][fin[0]]
            self._h0_sel = np.nonzero(fin[0])[0]
            g_stage.append(np.nonzero(fin)[0])
        self.g_blocks = [Ga_rows]  # row counts: C/D rows, soft upper rows, soft lower rows
        n_cd = Ga_rows
        # soft state rows
        hard_lb = np.full((N, nx), -np.inf) if lq.x_lb is None else lq.x_lb.copy()
        hard_ub = np.full((N, nx), np.inf) if lq.x_ub is None else lq.x_ub.copy()
        for sign, bnd in ((1.0, lq.x_ub), (-1.0, lq.x_lb)):
            if bnd is None or soft.nsx == 0:
                self.g_blocks.append(0)
                continue
            b = bnd[soft.x_k, soft.x_i]
            ok = np.isfinite(b)
            n = int(ok.sum())
            rr = Ga_rows + np.arange(n)
            parts.append((rr, self.x_index[soft.x_k[ok], soft.x_i[ok]], None, None, sign))
            parts.append((rr, self.slack_index[np.nonzero(ok)[0]], None, None, -1.0))
            h_base.append(sign * b[ok])
            Ga_rows += n
            self.g_blocks.append(n)
            g_stage.append(soft.x_k[ok])
        if soft.nsx:
            hard_lb[soft.x_k, soft.x_i] = -np.inf
            hard_ub[soft.x_k, soft.x_i] = np.inf
        self.n_ineq = Ga_rows
        self.g_stage = np.concatenate(g_stage).astype(np.int64) if g_stage else np.zeros(0, np.int64)
        self.g_state_row = np.arange(Ga_rows) >= n_cd
        if Ga_rows:
            Ga = _Assembly((Ga_rows, nz))
            for p in parts:
                Ga.add(*p)
            self._Ga = Ga
            self.G = Ga.build(arrays)
            self._h_base = np.concatenate(h_base)
        else:
            self._Ga = None
            self.G = None
            self._h_base = None

        # ---- simple bounds
        lb = np.full(nz, -np.inf)
        ub = np.full(nz, np.inf)
        lo, hi = self._blocked_bounds()
        lb[self.u_index] = lo
        ub[self.u_index] = hi
        lb[self.x_index] = hard_lb
        ub[self.x_index] = hard_ub
        lb[self.slack_index] = 0.0
        if np.all(np.isinf(lb)) and np.all(np.isinf(ub)):
            self._lb = self._ub = None
        else:
            self._lb, self._ub = lb, ub
        self._refresh_sparse_vectors()

    def _refresh_sparse_vectors(self) -> None:
        lq = self.lq
        self._qvec = self._sparse_q(lq.q, lq.r)
        self._A0 = lq.A[0]
        self._C0 = lq.C[0][self._h0_sel] if self._h0_sel.size else None

    def _sparse_q(self, q, r) -> np.ndarray:
        out = np.zeros(self.n_vars)
        out[self.x_index] = q[1:]
        out[self.u_index] = self._block_sum(r)
        out[self.slack_index] = self._soft.rho
        return out
