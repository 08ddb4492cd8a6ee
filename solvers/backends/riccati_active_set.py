"""The dual active-set machinery of ``riccati+<qp>`` (:mod:`solvers.backends.riccati_screen`):
the inequality rows of an LQ problem in one flat table (:class:`_Rows`), their responses
through a cached Riccati factorisation (:class:`_Responses`), and the active-set method on
the dual (:class:`_DualActiveSet`, :func:`_newton`) that finds the row multipliers.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs, dpstrf

MAX_ITER = 150  # active-set iterations before the QP backend takes over
MAX_ROWS = 600  # working-set rows beyond which the dense dual system is not attempted
CACHE_BYTES = 256 * 2**20  # row responses kept per factorisation
GATHER_MAX = 2**20  # entries of cached responses combined by a gemv; beyond: one solve
#: Bytes of one (N + 1, columns, nx) array of a batched response pass; more columns go in
#: several passes. A pass allocates about ten such arrays, and memory a process has not
#: used before is slow to touch here: one pass of 327 columns at N = 900 (61 MB per
#: array) took 1.38 s the first time, 0.2 s the next. In passes of this size the memory
#: is reused: step 1 of t5.1-eight's LMPC at N = 900 (riccati+piqp, the responses of the
#: 334 rows of PIQP's cold answer) took 282-479 ms in three fresh processes, 719-930 ms
#: in one pass (8 MB: 267-417, 4 MB: 329-518).
BATCH_BYTES = 16 * 2**20


class _Rows:
    """Every inequality row of an LQ problem in one flat order, ``g_i' w <= h_i`` on the
    trajectory w = (X, U), with where its multiplier goes in the sparse QP form.

    Order: C/D rows (stage-major, finite d), input upper bounds, input lower bounds
    (``-u <= -lb``), state upper bounds, state lower bounds (on x_1..x_N). Per row: the
    stage and coefficients it injects into the linear cost (``xk``/``ax`` on x, ``uk``/``au``
    on u; -1 for none), its softness, penalty weights and slack, and its destination
    (``dest_g``: row of G, or ``dest_box``: entry of z_box, with ``sign``).
    """

    KINDS = ("cd", "u_ub", "u_lb", "x_ub", "x_lb")

    def __init__(self, lq: Any, qp: Any) -> None:
        N, nx, nu, nc = lq.N, lq.nx, lq.nu, lq.nc
        self.N, self.nx, self.nu = N, nx, nu
        bounds = {"cd": (lq.d, 1.0), "u_ub": (lq.u_ub, 1.0), "u_lb": (lq.u_lb, -1.0),
                  "x_ub": (lq.x_ub, 1.0), "x_lb": (lq.x_lb, -1.0)}
        self.blocks: list[tuple[str, np.ndarray, np.ndarray]] = []  # (kind, k, i) per block
        parts: dict[str, list] = {"kind": [], "k": [], "i": [], "sign": [], "rhs": []}
        for kind_id, kind in enumerate(self.KINDS):
            bnd, sign = bounds[kind]
            if bnd is None:
                continue
            k, i = np.nonzero(np.isfinite(bnd))
            self.blocks.append((kind, k, i))
            for key, val in (("kind", np.full(k.size, kind_id)), ("k", k), ("i", i),
                             ("sign", np.full(k.size, sign)), ("rhs", sign * bnd[k, i])):
                parts[key].append(val)
        cat = {key: (np.concatenate(v) if v else np.zeros(0)) for key, v in parts.items()}
        kind, k, i = (cat[key].astype(np.int64) for key in ("kind", "k", "i"))
        self.n, self.k, self.i, self.sign, self.rhs = k.size, k, i, cat["sign"], cat["rhs"]
        cd = kind == 0
        urow = (kind == 1) | (kind == 2)
        xrow = (kind == 3) | (kind == 4)
        # the linear-cost term g_i: x part at stage xk (x_1..x_N for state rows), u part at uk
        self.xk = np.where(cd, k, np.where(xrow, k + 1, -1))
        self.uk = np.where(cd | urow, k, -1)
        self.ax = np.zeros((self.n, nx))
        self.au = np.zeros((self.n, nu))
        self.cd = cd
        self.ax[xrow, i[xrow]] = self.sign[xrow]
        self.au[urow, i[urow]] = self.sign[urow]
        self.set_rows(lq)
        # softness, penalty weights (lq.rho: [0:nx] state rows, [nx:] C/D rows), slacks
        soft_layout = qp._soft
        self.soft = np.zeros(self.n, dtype=bool)
        self.slack = np.full(self.n, -1)
        self.soft[cd] = lq.soft_cd[i[cd]] if cd.any() else False
        self.soft[xrow] = lq.soft_x[i[xrow]] if xrow.any() else False
        if cd.any():
            self.slack[cd] = soft_layout.cd_map[k[cd], i[cd]]
        if xrow.any():
            self.slack[xrow] = soft_layout.x_map[k[xrow], i[xrow]]
        self.slack[~self.soft] = -1
        widx = np.where(cd, nx + i, i)
        self.rho = np.where(self.soft, lq.rho[widx], 0.0) if self.n else np.zeros(0)
        self.rho_quad = np.where(self.soft, lq.rho_quad[widx], 0.0) if self.n else np.zeros(0)
        # destinations in the sparse QP: C/D rows and soft state rows are rows of G (the
        # C/D block first, then all soft upper rows, then all soft lower rows, each
        # stage-major), input and hard state rows entries of z_box
        self.dest_g = np.full(self.n, -1)
        self.dest_box = np.full(self.n, -1)
        off = 0
        for sel in (cd, (kind == 3) & self.soft, (kind == 4) & self.soft):
            self.dest_g[sel] = off + np.arange(int(sel.sum()))
            off += int(sel.sum())
        if off != qp.n_ineq:
            raise ValueError(f"internal: {off} rows mapped to G, the sparse QP has {qp.n_ineq}")
        self.dest_box[urow] = qp.u_index[k[urow], i[urow]]
        hard_x = xrow & ~self.soft
        self.dest_box[hard_x] = qp.x_index[k[hard_x], i[hard_x]]
        self.in_g, self.in_box = self.dest_g >= 0, self.dest_box >= 0
        # the same row one stage earlier (the receding-horizon warm start), -1 at stage 0
        table = np.full((len(self.KINDS), N, max(nx, nu, nc)), -1)
        table[kind, k, i] = np.arange(self.n)
        self.earlier = np.where(k > 0, table[kind, np.maximum(k - 1, 0), i], -1)

    def set_rows(self, lq: Any) -> None:
        """Take the C/D rows' coefficients and bounds of ``lq`` (same rows: the finite
        pattern of d unchanged), e.g. rows relinearised at every step."""
        cd, k, i = self.cd, self.k, self.i
        if cd.any():
            self.ax[cd] = lq.C[k[cd], i[cd]]
            self.au[cd] = lq.D[k[cd], i[cd]]
            self.rhs[cd] = lq.d[k[cd], i[cd]]
        self.has_C = lq.d is not None and bool(np.any(lq.C))
        if lq.d is not None:
            self._CT = np.ascontiguousarray(np.swapaxes(lq.C, 1, 2))
            self._DT = np.ascontiguousarray(np.swapaxes(lq.D, 1, 2))

    def values(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``g_i' w`` of every row for stage-major trajectories X (N+1, m, nx), U (N, m, nu):
        (n, m)."""
        parts = []
        for name, k, i in self.blocks:
            if name == "cd":
                G = np.matmul(U, self._DT)
                if self.has_C:
                    G += np.matmul(X[:-1], self._CT)
                parts.append(G[k, :, i])
            elif name == "u_ub":
                parts.append(U[k, :, i])
            elif name == "u_lb":
                parts.append(-U[k, :, i])
            elif name == "x_ub":
                parts.append(X[k + 1, :, i])
            else:
                parts.append(-X[k + 1, :, i])
        return np.concatenate(parts) if parts else np.zeros((0, X.shape[1]))

    def inject(self, ids: np.ndarray, weights: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Linear-cost terms (q (N+1, m, nx), r (N, m, nu)): column j holds row ids[j]'s g
        (``weights`` None), or one column holding ``sum_j weights_j g_ids[j]``."""
        N, nx, nu = self.N, self.nx, self.nu
        m = ids.size if weights is None else 1
        q = np.zeros((N + 1, m, nx))
        r = np.zeros((N, m, nu))
        xk, uk = self.xk[ids], self.uk[ids]
        hx, hu = xk >= 0, uk >= 0
        if weights is None:
            cols = np.arange(m)
            q[xk[hx], cols[hx]] = self.ax[ids[hx]]
            r[uk[hu], cols[hu]] = self.au[ids[hu]]
        else:
            np.add.at(q[:, 0], xk[hx], weights[hx, None] * self.ax[ids[hx]])
            np.add.at(r[:, 0], uk[hu], weights[hu, None] * self.au[ids[hu]])
        return q, r


class _Responses:
    """Row responses through one factorisation: for row j, ``g_i' T_j`` for every row i,
    T_j the solution of the equality-only LQ with x0 = 0, c = 0 and linear cost g_j
    (``T_j = -H^-1 g_j``). Computed in batches, kept while the factor and rows stay."""

    def __init__(self, n_rows: int) -> None:
        self.slot = np.full(n_rows, -1)
        self.images = np.zeros((0, n_rows))
        self.used = 0
        self.capacity = max(16, CACHE_BYTES // max(8 * n_rows, 1))

    def ensure(self, ids: np.ndarray, factor: Any, rows: _Rows) -> None:
        """Compute the responses of the rows ``ids`` that are not cached yet."""
        missing = ids[self.slot[ids] < 0]
        if not missing.size:
            return
        if self.used + missing.size > self.capacity:  # full: start over
            self.slot[:] = -1
            self.used = 0
            missing = ids
        if self.used + missing.size > self.images.shape[0]:
            size = min(max(2 * self.images.shape[0], self.used + missing.size, 64),
                       max(self.capacity, self.used + missing.size))
            images = np.zeros((size, self.images.shape[1]))
            images[: self.used] = self.images[: self.used]
            self.images = images
        per_column = 8 * (factor.N + 1) * rows.nx
        step = max(1, BATCH_BYTES // per_column)
        for at in range(0, missing.size, step):
            part = missing[at:at + step]
            q, r = rows.inject(part)
            X, U, _ = factor.solve_batch(q, r)
            self.images[self.used:self.used + part.size] = rows.values(X, U).T
            self.slot[part] = np.arange(self.used, self.used + part.size)
            self.used += part.size

    def block(self, cols: np.ndarray, at: np.ndarray) -> np.ndarray:
        """(len(cols), len(at)): g_i' T_j for j in ``cols`` (cached), i in ``at``."""
        return self.images[self.slot[cols][:, None], at]

    def combine(self, weights: np.ndarray, cols: np.ndarray, factor: Any, rows: "_Rows") -> np.ndarray:
        """sum_j weights_j g_i' T_j for every row i (cols cached). Few cached responses: a
        gemv over them, gathered first (a gemv over all cached ones is larger than
        OpenBLAS' threading threshold and, measured on 2 loaded cores, 100x slower: 22 ms
        against 0.14 ms for 41 of 400 cached rows, N = 50). Many: T(weights) = sum_j
        weights_j T_j is itself the response to the combined linear cost, one solve with
        the factor, whose cost does not grow with the working set (measured at N = 900,
        330 working rows of 15,000: the gather and gemv 9.2 ms, the solve 2.5 ms)."""
        if not cols.size:
            return 0.0
        if cols.size * self.images.shape[1] <= GATHER_MAX:
            return weights @ self.images[self.slot[cols]]
        q, r = rows.inject(cols, weights)
        X, U, _ = factor.solve(np.zeros(rows.nx), q[:, 0], r[:, 0])
        return rows.values(X[:, None], U[:, None])[:, 0]


class _DualActiveSet:
    """The row multipliers of a constrained LQ problem by an active-set method on its dual.

    With w(mu) = w0 + sum_j mu_j T_j (``_Responses``) and v(mu) = g'w(mu) - h the row
    values, the softened rows' slacks eliminated (an exact penalty rho v + rho_quad v^2 / 2
    on v > 0), the dual is the bound-constrained convex problem

        min_{mu >= 0}  Phi(mu) = 1/2 mu'S mu - v0'mu + sum_soft (mu_i - rho_i)_+^2 / (2 rho_quad_i)

    (rho_quad = 0: mu_i <= rho_i instead), S_ij = g_i' H^-1 g_j, grad Phi = -v(mu) +
    (mu - rho)_+ / rho_quad. Its KKT conditions are the primal's: mu = 0 where v <= 0,
    v = 0 where 0 < mu <= rho (hard rows: mu > 0), mu = rho + rho_quad v where v > 0.

    The method keeps mu feasible and lowers Phi: each iteration minimises the quadratic
    model of Phi over the free rows (the others at 0 or at their cap rho), steps towards
    that minimiser up to the first row that reaches 0, its kink rho or its cap, and when the
    model's minimiser is reached frees the rows with v > eps (all at once, or the most
    violated one alone after a step blocked at once by a row just freed: then the step is
    a descent step, Goldfarb and Idnani's lemma) and releases capped rows with v < -eps.
    Dependent rows (a singular model, pivoted Cholesky) are handled by a step along the
    model's null direction, which lowers Phi linearly until a row reaches 0 (the dual
    simplex step); without such a row the dual is unbounded and the hard rows infeasible.
    """

    def __init__(self, rows: _Rows, responses: _Responses, factor: Any, eps: float,
                 max_iter: int = MAX_ITER) -> None:
        self.rows, self.responses, self.factor, self.eps = rows, responses, factor, eps
        self.max_iter = max_iter

    def solve(self, v0: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, int] | str:
        """(mu, iterations) from the dual-feasible start ``mu`` (>= 0), or why it stopped."""
        rows, eps, resp = self.rows, self.eps, self.responses
        soft, rho, rq = rows.soft, rows.rho, rows.rho_quad
        capped_kind = soft & (rq == 0)  # soft rows whose mu is capped at rho
        mu = np.clip(mu, 0.0, np.where(capped_kind, rho, np.inf))
        cap = capped_kind & (mu >= rho)
        free = (mu > 0) & ~cap
        over = soft & ~capped_kind & (mu > rho)
        fresh = np.zeros(rows.n, bool)  # rows freed by the last full step
        v = v0
        single = False
        for it in range(1, self.max_iter + 1):
            F, C = np.flatnonzero(free), np.flatnonzero(cap)
            if F.size + C.size > MAX_ROWS:
                return f"active set: {F.size + C.size} rows in the working set (> {MAX_ROWS})"
            resp.ensure(np.concatenate([F, C]), self.factor, rows)
            if F.size:
                S = -resp.block(F, F)
                M = 0.5 * (S + S.T)
                pen = over[F]
                rqF = np.where(pen, rq[F], 1.0)
                if pen.any():
                    M.flat[:: F.size + 1] += np.where(pen, 1.0 / rqF, 0.0)
                b = v0[F] + np.where(pen, rho[F] / rqF, 0.0)
                if C.size:
                    b += resp.block(C, F).T @ rho[C]  # -S_FC rho_C
                step = _newton(M, b, mu[F], fresh[F])
                if step is None:
                    return "active set: the dual model is not positive semidefinite"
                d, null = step
                if d is None:  # dependent rows among several just freed
                    single = self._one_fresh(free, fresh, v)
                    continue
                t, blk, kind = self._ratio(F, mu[F], d, over[F], unbounded=null)
                if blk < 0 and null:
                    return "active set: the dual is unbounded (the hard rows are infeasible)"
                if blk >= 0 and t == 0.0 and fresh[F[blk]] and fresh.sum() > 1:
                    single = self._one_fresh(free, fresh, v)  # freeing them together failed
                    continue
                mu[F] += t * d
                if blk >= 0:
                    i = F[blk]
                    if kind == "zero":
                        mu[i] = 0.0
                        free[i] = over[i] = False
                    elif kind == "kink":
                        mu[i] = rho[i]
                        over[i] = not over[i]
                    else:  # cap
                        mu[i] = rho[i]
                        free[i], cap[i] = False, True
                    fresh[:] = False
                    continue
            fresh[:] = False
            W = np.concatenate([F, C])
            v = v0 + resp.combine(mu[W], W, self.factor, rows)
            viol = ~free & ~cap & (v > eps)
            release = cap & (v < -eps)
            if not viol.any() and not release.any():
                mu[over & (mu < rho)] = rho[over & (mu < rho)]  # round-off at the kink
                return mu, it
            if single and viol.any():
                # their responses in one batched pass (the cost of a pass is its loop
                # over the stages, whatever the number of rows), then the most violated
                resp.ensure(np.flatnonzero(viol), self.factor, rows)
                j = int(np.argmax(np.where(viol, v, -np.inf)))
                viol[:] = False
                viol[j] = True
            fresh = viol
            free |= viol | release
            cap &= ~release
        return f"active set: no convergence in {self.max_iter} iterations"

    @staticmethod
    def _one_fresh(free: np.ndarray, fresh: np.ndarray, v: np.ndarray) -> bool:
        """Keep only the most violated of the rows just freed (the others back at mu = 0,
        out of the free set): from now on rows are freed one at a time. Returns True."""
        cand = np.flatnonzero(fresh)
        keep = cand[np.argmax(v[cand])]
        free[cand] = False
        fresh[cand] = False
        free[keep] = fresh[keep] = True
        return True

    def _ratio(self, F: np.ndarray, muF: np.ndarray, d: np.ndarray, over: np.ndarray,
               unbounded: bool) -> tuple[float, int, str]:
        """The longest step t (<= 1 unless ``unbounded``) along d that keeps mu >= 0 and
        stops where a soft row's mu reaches rho: (t, index in F of the blocking row or -1,
        "zero", "kink" or "cap")."""
        rows = self.rows
        rho = rows.rho[F]
        t_zero = np.full(F.size, np.inf)
        neg = d < 0
        t_zero[neg] = muF[neg] / -d[neg]
        i = int(np.argmin(t_zero))
        t, kind = float(t_zero[i]), "zero"
        sF = rows.soft[F]
        if sF.any():
            t_rho = np.full(F.size, np.inf)
            up = sF & ~over & ~neg & (d > 0) & (muF < rho)
            down = over & neg & (muF > rho)
            t_rho[up] = (rho[up] - muF[up]) / d[up]
            t_rho[down] = (muF[down] - rho[down]) / -d[down]
            j = int(np.argmin(t_rho))
            if t_rho[j] < t:
                i, t = j, float(t_rho[j])
                kind = "cap" if rows.rho_quad[F[j]] == 0 else "kink"
        if not t < (np.inf if unbounded else 1.0):
            return 1.0, -1, ""
        return max(t, 0.0), i, kind


def _newton(M: np.ndarray, b: np.ndarray, muF: np.ndarray, fresh: np.ndarray
            ) -> tuple[np.ndarray | None, bool] | None:
    """The step from muF to the minimiser of 1/2 mu'M mu - b'mu (M symmetric PSD), and
    False. For a singular M, a null direction along which the model decreases, and True:
    with one just-freed row j (``fresh``) the one with z_j = 1 over the rest (the rows
    before the freeing, Goldfarb and Idnani's drop step), else from the pivoted Cholesky
    factor; (None, False) when several just-freed rows make M singular. None if M is not
    PSD. Pivoted Cholesky (LAPACK dpstrf) decides the rank."""
    L, info = dpotrf(M, lower=1, clean=0)  # the usual, nonsingular case: 2-3x cheaper than dpstrf
    if info == 0:
        x, _ = dpotrs(L, b, lower=1)
        return x - muF, False
    c, piv, rank, info = dpstrf(M, lower=1)
    if info < 0:
        return None
    piv = piv - 1
    n = b.size
    if rank == n:  # P'MP = LL' with P the pivoting
        x = np.empty(n)
        x[piv], _ = dpotrs(c, b[piv], lower=1)
        return x - muF, False
    fr = np.flatnonzero(fresh)
    if fr.size > 1:
        return None, False
    z = np.zeros(n)
    if fr.size == 1:
        j = int(fr[0])
        rest = np.flatnonzero(np.arange(n) != j)
        L, info = dpotrf(M[np.ix_(rest, rest)], lower=1, clean=0)
        if info == 0:
            z[j] = 1.0
            z[rest], _ = dpotrs(L, -M[rest, j], lower=1)
    if not z.any():  # M_BB z_B = -M_Bj, M_BB = L_11 L_11' in the pivoted order of B
        B, j = piv[:rank], piv[rank]
        z[j] = 1.0
        if rank:
            z[B], _ = dpotrs(c[:rank, :rank], -M[B, j], lower=1)
    slope = float((M @ muF - b) @ z)  # d/dt of the model along +z
    return (-z if slope > 0 else z), True
