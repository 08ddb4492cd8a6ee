"""``hpipm``: HPIPM on the stage structure of an LQ problem (Riccati recursion inside its IPM),
through CasADi's conic plugin given the OCP structure: N, and nx, nu, ng per stage.

The backend takes the LQ problem itself (an ``LQData``; sessions pass ``ParametricQP.lq``)
and builds, once per structure, the sparse QP of ``solvers.lq`` rearranged into the order
CasADi's hpipm interface requires (``casadi.doc_conic('hpipm')``): variables
``[x_0, u_0, x_1, u_1, ..., x_N]`` with ``x_0`` eliminated (nx_0 = 0, as in the sparse
form), constraint rows ``[gap_0, lincon_0, gap_1, lincon_1, ...]`` with the gap rows
``A_k x_k + B_k u_k - x_{k+1} = -c_k``. Two rearrangements make the suite's LQ problem fit
the interface, which has no controls at the terminal stage and does not expose HPIPM's
own slack variables:

- the slacks of the softened state bounds of ``x_{k+1}`` become controls of stage k
  (beside ``u_k``), those of softened C/D rows controls of their own stage;
- a softened state-bound row on ``x_{k+1}`` is written on stage k by substituting the
  dynamics, ``G_s <- G_s - E A_dyn`` and ``h <- h - E b`` (E picks the row's state
  component), which changes neither the feasible set nor the solution; its multiplier is
  the same, and the dynamics multipliers of the sparse form are recovered as
  ``y = y_tilde - E' z``.

The answer is returned in the sparse form's variables and multipliers (qpsolvers'
conventions), so a session judges it with the same residuals as every QP backend, on the
sparse QP it compiles after the clock has stopped. Move blocking is not supported (it
couples stages). :func:`structure` is the N/nx/nu/ng option set for other callers of the
plugin (e.g. SQP subproblems).

Speed: CasADi's wheels ship HPIPM on BLASFEO's generic target (reference C kernels, 4x4;
measured here about 4x slower per IPM iteration than the AVX2 build of the same HPIPM in
acados' wheel), and the plugin allocates its workspace and boxes every variable (infinite
bounds become +-1e8) on every call.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..types import Profile, Status, all_finite
from . import Backend, RawSolution, WarmStart, _lq_module, classify
from .casadi_backend import _sparsity
from .options import gap_tolerances

# LQData fields whose values (not only shapes) the compiled form holds; the rest are the
# parameters x0, q, r, c that change every solve.
# (the rest of the layout: ``LQData.same_layout``, the finite pattern of d included)
_MATRICES = ("A", "B", "Q", "R", "C", "D", "d")
_IN_H, _IN_A = {"Q", "R"}, {"A", "B", "C", "D"}  # which of them the structured H and A hold


@dataclass
class OcpForm:
    """The sparse QP of an LQ problem in CasADi's hpipm order (see the module docstring).

    ``perm``: sparse-form variable of each structured variable (w = z[perm]); ``rows``:
    for each structured constraint row, its sparse-form row in [dynamics; G]; ``n_eq``
    the number of dynamics rows; ``E`` (rows of G x dynamics rows) the substitution;
    ``H``, ``A`` the structured matrices (scipy CSC) and ``dims`` the plugin's structure.

    The patterns of H and A are fixed when the form is made: every entry the compiled QP
    stores (its blocks whole, zeros included), not the entries that happen to be nonzero.
    The conic function is built on these patterns, and CasADi silently drops an input's
    entries outside them, so a pattern taken from values (a linearisation with exact zeros
    at its first point) lost the entries later linearisations fill (measured: t5.1-eight's
    SQP QP, N = 10, 630 of 6,679 entries of A dropped, the dynamics violated by 6e-5 and
    ``sqp/hpipm`` stalled at its iteration limit on every step). ``refresh`` writes the
    current values into the fixed patterns: H gathers P's values (``_h_src``), A is one
    sparse product ``_a_map @ [A.data; G.data]`` (the substitution G - E A is linear in
    them).
    """

    qp: Any
    perm: np.ndarray
    rows: np.ndarray
    n_eq: int
    E: sp.csr_matrix | None
    H: sp.csc_matrix
    A: sp.csc_matrix
    dims: dict
    _h_src: np.ndarray
    _a_map: sp.csr_matrix

    @classmethod
    def of(cls, qp: Any) -> "OcpForm":
        """The structured form of a sparse ParametricQP; move blocking is refused (ValueError)."""
        lq = qp.lq
        if lq.blocks is not None:
            raise ValueError("hpipm: move blocking couples stages; use a QP backend for it")
        N, nx = lq.N, lq.nx
        soft = qp._soft
        slack = qp.slack_index
        # ---- variables, stage by stage: x_k, then [u_k, slacks of x_{k+1}, slacks of C/D rows at k]
        cols, nxs, nus = [], [0], []
        for k in range(N):
            if k:
                cols.append(qp.x_index[k - 1])
                nxs.append(nx)
            u = [qp.u_index[k], slack[: soft.nsx][soft.x_k == k], slack[soft.nsx:][soft.cd_k == k]]
            cols += u
            nus.append(sum(len(c) for c in u))
        cols.append(qp.x_index[N - 1])
        nxs.append(nx)
        nus.append(0)  # no controls at the terminal stage
        perm = np.concatenate(cols).astype(np.int64)
        # ---- rows: stage of every G row (C/D rows: their stage; soft state rows on x_{k+1}: k)
        n_eq, n_g = qp.n_eq, qp.n_ineq
        g_stage, g_state = qp.g_stage, qp.g_state_row
        E = None
        G = qp.G
        if n_g and g_state.any():
            # E[r, dynamics row of x_{k+1,i}] = G[r, x_{k+1,i}] for the soft state rows
            Gs = sp.csr_matrix(G).multiply(g_state[:, None]).tocsc()
            E = sp.csr_matrix(Gs[:, qp.x_index.ravel()])
            E.eliminate_zeros()
        rows, ngs, row_stage, row_dyn = [], [], [], []
        for k in range(N):
            lin = np.flatnonzero(g_stage == k) if n_g else np.zeros(0, dtype=np.int64)
            rows += [np.arange(k * nx, (k + 1) * nx), n_eq + lin]
            ngs.append(lin.size)
            row_stage.append(np.full(nx + lin.size, k))
            row_dyn.append(np.arange(nx + lin.size) < nx)
        ngs.append(0)
        rows = np.concatenate(rows).astype(np.int64)
        if rows.size != n_eq + n_g:
            raise ValueError(f"internal: {rows.size} of {n_eq + n_g} constraint rows placed on a stage")
        dims = {"N": N, "nx": nxs, "nu": nus, "ng": ngs}
        h_src, H = _permuted_pattern(qp.P, perm)
        a_map, A = _constraint_map(qp, E, perm, rows, np.concatenate(row_stage),
                                   np.concatenate(row_dyn), dims)
        form = cls(qp, perm, rows, n_eq, E, H, A, dims, h_src, a_map)
        form.refresh()
        return form

    def refresh(self) -> None:
        """Write the compiled QP's current matrix values into H and A (fixed patterns)."""
        qp = self.qp
        self.H.data[:] = qp.P.data[self._h_src]
        self.A.data[:] = self._a_map @ _values(qp)

    def pairs(self) -> int:
        """The complementarity pairs of the sparse QP: its rows and its finite bounds."""
        qp = self.qp
        return qp.n_ineq + sum(int(np.isfinite(b).sum()) for b in (qp._lb, qp._ub) if b is not None)

    def vectors(self, prob: Any) -> dict[str, np.ndarray]:
        """g, lbx, ubx, lba, uba of the conic call for the sparse QP ``prob``."""
        p, n = self.perm, prob.q.shape[0]
        lb = prob.lb if prob.lb is not None else np.full(n, -np.inf)
        ub = prob.ub if prob.ub is not None else np.full(n, np.inf)
        lo = [-prob.b]
        hi = [-prob.b]
        if prob.G is not None:
            h = prob.h if self.E is None else prob.h - self.E @ prob.b
            lo.append(np.full(h.shape, -np.inf))
            hi.append(h)
        lo, hi = np.concatenate(lo)[self.rows], np.concatenate(hi)[self.rows]
        return dict(g=prob.q[p], lbx=lb[p], ubx=ub[p], lba=lo, uba=hi)

    def unpack(self, w: np.ndarray, lam_a: np.ndarray, lam_x: np.ndarray, prob: Any
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
        """(x, y, z, z_box) of the sparse QP from the structured primal and multipliers."""
        n = w.shape[0]
        x = np.empty(n)
        x[self.perm] = w
        lam = np.empty(lam_a.shape[0])
        lam[self.rows] = lam_a
        y = -lam[: self.n_eq]
        z = None
        if prob.G is not None:
            z = lam[self.n_eq:]
            if self.E is not None:
                y = y - self.E.T @ z
        z_box = None
        if prob.lb is not None or prob.ub is not None:
            z_box = np.empty(n)
            z_box[self.perm] = lam_x
        return x, y, z, z_box


def _values(qp: Any) -> np.ndarray:
    """[A.data; G.data] of a compiled sparse QP: what its structured constraint matrix is
    linear in."""
    return qp.A.data if qp.G is None else np.concatenate([qp.A.data, qp.G.data])


def _inverse(perm: np.ndarray) -> np.ndarray:
    """The inverse of a permutation: ``_inverse(p)[p[i]] == i``."""
    inv = np.empty(perm.size, dtype=np.int64)
    inv[perm] = np.arange(perm.size)
    return inv


def _permuted_pattern(P: Any, perm: np.ndarray) -> tuple[np.ndarray, sp.csc_matrix]:
    """(index into P.data of each entry, the CSC matrix) of P[perm][:, perm] on P's whole
    stored pattern."""
    c = P.tocoo()
    inv = _inverse(perm)
    r, col = inv[c.row], inv[c.col]
    order = np.lexsort((r, col))
    n = perm.size
    indptr = np.concatenate([[0], np.cumsum(np.bincount(col, minlength=n))])
    return order, sp.csc_matrix((np.zeros(order.size), r[order], indptr), shape=(n, n))


def _constraint_map(qp: Any, E: sp.csr_matrix | None, perm: np.ndarray, rows: np.ndarray,
                    row_stage: np.ndarray, row_dyn: np.ndarray, dims: dict
                    ) -> tuple[sp.csr_matrix, sp.csc_matrix]:
    """The structured constraint matrix [-A; G - E A][rows][:, perm] as a linear map of
    s = [A.data; G.data] on the stored patterns: (map to its entries, the CSC matrix, its
    values zero). The entries outside a stage's block are those the substitution cancels
    (a soft state row's x_{k+1} coefficient against the dynamics' identity, both fixed by
    the compiled form): left out of the pattern, and checked to be zero here."""
    a = qp.A.tocoo()
    n_a = a.nnz
    parts = [(a.row, a.col, np.arange(n_a), -np.ones(n_a))]
    if qp.G is not None:
        g = qp.G.tocoo()
        parts.append((qp.n_eq + g.row, g.col, n_a + np.arange(g.nnz), np.ones(g.nnz)))
        if E is not None:  # - E A: row r of E picks dynamics row d, times each entry of row d
            e = E.tocoo()
            by_row = np.argsort(a.row, kind="stable")
            count = np.bincount(a.row, minlength=qp.n_eq)
            start = np.concatenate([[0], np.cumsum(count)])
            cnt = count[e.col]
            which = np.repeat(np.arange(e.nnz), cnt)
            offset = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            src = by_row[start[e.col][which] + offset]
            parts.append((qp.n_eq + e.row[which], a.col[src], src, -e.data[which]))
    row, col, src, coef = (np.concatenate(v) for v in zip(*parts))
    r, c = _inverse(rows)[row], _inverse(perm)[col]  # rows: every constraint row once (OcpForm.of)
    # stage k's columns: x_k, u_k (its block); a dynamics row also reaches x_{k+1}
    width = np.add(dims["nx"], dims["nu"])
    first = np.concatenate([[0], np.cumsum(width)])
    k = row_stage[r]
    last = np.where(row_dyn[r], first[k + 1] + np.asarray(dims["nx"])[k + 1], first[k + 1])
    inside = (c >= first[k]) & (c < last)
    s_len = n_a + (0 if qp.G is None else qp.G.nnz)
    n_rows, n = rows.size, perm.size

    def mapping(sel: np.ndarray) -> tuple[np.ndarray, sp.csr_matrix]:
        key = c[sel] * n_rows + r[sel]
        pos, slot = np.unique(key, return_inverse=True)
        return pos, sp.csr_matrix((coef[sel], (slot, src[sel])), shape=(pos.size, s_len))

    pos, a_map = mapping(inside)
    left = mapping(~inside)[1] @ _values(qp)
    if np.any(left != 0.0):
        raise ValueError(f"internal: the substitution of the soft state rows left {np.abs(left).max():.3g} "
                         "outside a stage's block")
    pc, pr = pos // n_rows, pos % n_rows
    indptr = np.concatenate([[0], np.cumsum(np.bincount(pc, minlength=n))])
    return a_map, sp.csc_matrix((np.zeros(pos.size), pr, indptr), shape=(n_rows, n))


def hpipm_options(p: Profile, pairs: int = 0) -> dict:
    """HPIPM's options at profile ``p``: "robust" mode, its residual tolerances a decade
    (stationarity, equality, inequality) and two decades (complementarity) below the
    tolerance asked for (``eps_abs``, else ``tol``), stationarity and complementarity
    also low enough for the duality gap the session judges at ``tol`` (below; the SQP's
    step QPs are asked for 1e-7 and judged at 1e-3), the floors
    of its slacks and multipliers (t_min, lam_min) at 1e-30; the "default" profile is
    judged at 1e-3 and gets the options of "low".

    Why (measured on the LMPC QPs of t5.1-spiral and t5.2-eight from their starts, N = 10
    and 50): HPIPM tests each residual entry, the suite (qpsolvers) sums the
    complementarity into one duality gap, which came out at 2e-3..2e-2 with res_m_max =
    1e-3 (fails the low profile) and at 1e-6..8e-4 with 1e-5. The plugin boxes every
    variable, infinite bounds at +-1e8, and with HPIPM's default floor lam_min = 1e-16 those
    rows keep t * lam >= 1e-8: any res_m_max below that ran to the iteration limit (100)
    while the gap was already 1e-13 (the "high accuracy" failure ``casadi_backend`` notes).
    With the floors at 1e-30 the mid profile converges in 15-21 iterations.

    ``pairs``: the complementarity pairs the session's gap sums (finite bounds and rows).
    Stationarity and complementarity are ``options.gap_tolerances``, shared with
    ``acados/hpipm``: each pair at most tol / (10 pairs), where tol / 100 alone left the RTI
    QPs of t5.2-eight's far start (N = 50, 2,700 pairs) gaps of 3e-3 and 8e-3, over the
    profile's 1e-3, on steps 1 and 3 of the first five.

    Stationarity: the gap (qpsolvers' primal minus dual objective) also holds x'r, r the
    stationarity residual, summed over every variable: at most tol / 100. At tol / 10 the
    Table 5.2 RTI loops (N = 50, 1500 steps) had 8 (spiral) and 1 (eight) steps with
    gaps of 1.1e-3..2.9e-3 at dual residuals of 5e-5..1.7e-4; at tol / 100, none (median
    step 59.8 / 61.0 ms against 57.6 / 60.4 ms, the same sitting).

    Mode: "robust" takes fewer iterations than "speed" at the same cost per iteration
    (two quads, N = 50, median / mean iterations, speed then robust: LMPC t5.1-eight 11 /
    11.8 and 9 / 9.2, LMPC t5.2-spiral 19 / 18.6 and 17 / 15.2 with one "minimum step
    length" failure in 200 steps for speed, none for robust, the RTI QPs of t5.2-spiral
    32 / 32.2 and 24 / 23.4). The SQP's tight step QPs need it: in "speed" HPIPM stopped
    at its minimum step length on every far-start step of t5.2-spiral (``sqp/hpipm``
    took 42-50 SQP iterations there in "robust", as ``sqp/clarabel`` does).
    """
    tol = p.tol if p.eps_abs is None else p.eps_abs
    stat, comp = gap_tolerances(p, pairs)
    return {"mode": "robust", "iter_max": p.max_iter or 100, "res_g_max": stat,
            "res_b_max": tol / 10, "res_d_max": tol / 10, "res_m_max": comp,
            "lam_min": 1e-30, "t_min": 1e-30}


def structure(lq: Any) -> dict:
    """The ``N``, ``nx``, ``nu``, ``ng`` options of CasADi's hpipm plugin for ``lq``'s
    structured form (the one :class:`HpipmOcpBackend` solves)."""
    return OcpForm.of(_lq_module().ParametricQP(lq, "sparse", dense_blocks=True)).dims


#: HPIPM's return codes (hpipm_common.h), in words ``classify`` reads.
_HPIPM_STATUS = {0: "success", 1: "maximum iterations reached", 2: "minimum step length",
                 3: "NaN in the computations"}


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    return a is b or (np.shape(a) == np.shape(b) and np.array_equal(a, b))


class HpipmOcpBackend(Backend):
    """HPIPM with the stage structure of an LQData (see the module docstring)."""

    accepts = "lq"

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        self._lq: Any = None  # the LQData the current form was built or updated for
        self._form: OcpForm | None = None
        self._fn: ca.Function | None = None
        self._dm: list[ca.DM | None] = [None, None]  # H, A as the conic function takes them
        self._patterns: tuple[ca.Sparsity, ca.Sparsity] | None = None

    def _prepare(self, lq: Any) -> str:
        """Make the structured form and conic function current for ``lq``; returns the path
        taken, as native backends report it: "vectors" (only x0, q, r, c changed), "values"
        (new stage matrices, same structure: values updated in place) or "setup"."""
        old = self._lq
        if old is not None and (old is lq or old.same_layout(lq)):
            changed = {f: getattr(lq, f) for f in _MATRICES if not _same(getattr(old, f), getattr(lq, f))}
            if not changed:
                self._lq = lq
                return "vectors"
            self._form.qp.update_matrices(**changed)
            self._form.refresh()
            for i, fields in enumerate((_IN_H, _IN_A)):
                if fields & changed.keys():
                    self._dm[i] = None
            self._lq = lq
            return "values"
        self._lq = self._form = self._fn = None
        self._dm = [None, None]
        qp = _lq_module().ParametricQP(lq, "sparse", dense_blocks=True)
        form = OcpForm.of(qp)
        opts = {"error_on_fail": False, "hpipm": hpipm_options(self.profile, form.pairs()), **form.dims}
        self._patterns = (_sparsity(form.H), _sparsity(form.A))  # fixed: OcpForm
        self._fn = ca.conic("qp", "hpipm", {"h": self._patterns[0], "a": self._patterns[1]}, opts)
        self._form, self._lq = form, lq
        return "setup"

    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """Solve an LQData as an OCP, updating the stage data in place when its layout holds."""
        t0 = time.perf_counter()
        try:
            how = self._prepare(problem)
        except ValueError as exc:  # move blocking, or a structure the plugin refuses
            return RawSolution(Status.ERROR, message=str(exc))
        form = self._form
        prob = form.qp.problem(x0=problem.x0, q=problem.q, r=problem.r, c=problem.c)
        for i, M in enumerate((form.H, form.A)):
            if self._dm[i] is None:  # values from a list: a numpy array goes in entry by entry
                self._dm[i] = ca.DM(self._patterns[i], M.data.tolist())
        args = form.vectors(prob)
        setup_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        res = self._fn(h=self._dm[0], a=self._dm[1], **args)
        measured = time.perf_counter() - t1
        stats = self._fn.stats()
        code = stats.get("return_status")
        text = f"{stats.get('unified_return_status', '')} {_HPIPM_STATUS.get(code, code)}".strip()
        w = np.asarray(res["x"], dtype=float).ravel()
        finite = all_finite(w)
        status = classify(bool(stats.get("success")), w if finite else None, text)
        iters = stats.get("iter_count", -1)
        out = RawSolution(status, iterations=int(iters) if iters is not None and iters >= 0 else None,
                          setup_time=setup_time, solve_time=stats.get("t_wall_solver") or measured,
                          message=text, extra={"update": how})
        if status not in (Status.INFEASIBLE, Status.ERROR) and finite:
            out.x, out.y, out.z, out.z_box = form.unpack(
                w, np.asarray(res["lam_a"], dtype=float).ravel(),
                np.asarray(res["lam_x"], dtype=float).ravel(), prob)
        return out


def backends() -> dict[str, Callable]:
    """The one backend name this module provides, with its factory."""
    return {"hpipm": HpipmOcpBackend}
