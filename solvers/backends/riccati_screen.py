"""``riccati+<qp>``: constrained LQ problems solved on a cached Riccati factorisation, exactly,
with a QP backend as the fallback.

The backend takes the LQ problem itself (an ``LQData``; sessions pass ``ParametricQP.lq``)
and tries three paths, cheapest first, recording the one taken in ``extra["path"]``:

1. ``"screen"``: the unconstrained optimum (bounds and rows ignored) by one affine pass on
   the :class:`solvers.lq.RiccatiFactor` of A, B, Q, R, computed once and kept while they
   stay the same (time-invariant MPC: for the whole run). If it satisfies every inequality
   (input and state bounds, C/D rows; a softened row: slack 0 is feasible iff the row
   holds) it is the constrained optimum: KKT with zero inequality multipliers, slacks at 0
   with box multipliers equal to minus their linear penalty.
2. ``"active_set"``: otherwise the row multipliers by an active-set method on the dual
   (:mod:`solvers.backends.riccati_active_set`'s ``_DualActiveSet``, Goldfarb-Idnani
   style), on the same factorisation: a row's response (the equality-only LQ solution for
   its row as linear cost, one batched affine pass per new row, cached while the factor
   lasts) gives the dual Hessian entries ``S_ij = g_i' H^-1 g_j``; each iteration solves
   a |W| x |W| system on the working set.
   It starts from the previous solve's multipliers moved one stage earlier (the receding
   horizon). The answer is one more affine pass with the linear cost ``q + sum mu_i g_i``,
   exact up to round-off. A start with more rows violated (cold) or in play (warm, on a
   new horizon) than the QP backend's :class:`Limits` allow, more than its ``max_iter``
   iterations, more than ``MAX_ROWS`` rows in the working set, or an unbounded dual end
   the path.
3. ``"qp"``: the named QP backend in a sub-session opened once (``Session``; built in
   :meth:`~RiccatiScreenBackend.prepare` where it has a build), on the same LQ problem,
   warm-started from the start this backend is handed (by default its session's last
   answer); its answer is returned unchanged (status, point, multipliers, iterations)
   and judged once, by this backend's session (the sub-session converts and calls:
   ``Session.answer``); ``extra["reason"]`` says why the Riccati paths did not answer.
   ``riccati+acados/hpipm`` also hands over a warm start on a new horizon with more than
   2.56 rows in play per stage (128 at N = 50): HPIPM's interior point solves such a QP in
   a few milliseconds, where the active set takes about one iteration per row that enters
   or leaves.

Answers of paths 1 and 2 are returned in the sparse QP form's variables and multipliers
(qpsolvers' conventions, as ``riccati_backend`` and ``hpipm_ocp`` do), so the session
judges every path with the same residuals, on the sparse QP it compiles after the clock
has stopped. A row counts as satisfied within ``EPS`` (1e-9, or ``profile.tol / 100`` if
smaller); multipliers are nonnegative by construction.

Timing: ``solve_time`` is this backend's numerical work (factorisation when it is
recomputed, affine passes, the active-set iteration) plus, on the QP path, the QP
solver's own ``solve_time``; ``setup_time`` the structure build (row tables, layout) plus
the sub-session's setup time. Move blocking is handed to the QP backend (it couples
stages).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..types import Profile, Status
from . import Backend, RawSolution, Session, WarmStart, _lq_module
from .riccati_active_set import (CACHE_BYTES, MAX_ITER, MAX_ROWS, _DualActiveSet, _newton,  # noqa: F401
                                 _Responses, _Rows)

#: QP backends offered as ``riccati+<name>`` by :func:`backends` (any sparse-form or
#: LQ-native backend works through :func:`solvers.registry.register`).
QP_BACKENDS = ("piqp", "clarabel", "osqp", "acados/hpipm")


@dataclass(frozen=True)
class Limits:
    """When the active set hands a problem to the QP backend. The active set's cost grows
    with the rows that enter or leave its working set (about one iteration each, one
    response per new row); an interior-point QP's hardly does. So the limits depend on what
    the QP backend costs:

    - ``cold_rows``: a start without a previous answer with more rows violated by the
      screen's point (rows to bring in, whatever the horizon);
    - ``warm_rows_per_stage``: a warm start after the horizon moved (MPC, RTI: a new
      initial state) with more rows in play (the starting working set and the rows the
      screen's point violates) per stage of the horizon (None: no limit). How much of the
      plan is constrained tells a plan that is being remade from one that moves on. Within
      one horizon (an SQP method's iterations) the last working set is the start and no
      limit applies: consecutive QPs differ little, and the active set answers them
      exactly (with the limit, sqp/riccati+acados/hpipm left 11 of the first 200 steps of
      t5.2-spiral unverified, at the SQP's iteration limit; without it within a horizon, 4,
      as sqp/riccati+piqp). Measured with riccati+piqp (no warm limit): over the first 600
      steps of t5.2-spiral's LMPC (N = 50), 117 warm starts had more than 2.56 rows in play
      per stage and took a median of 42 iterations (18 stopped at 150), 43 had at most 0.3
      and took 2; on t5.1-eight at N = 900, 0.3-1 per stage and 11 iterations;
    - ``max_iter``: iterations."""

    cold_rows: int = 64
    warm_rows_per_stage: float | None = None
    max_iter: int = MAX_ITER


#: Limits per QP backend ("" for the others). PIQP, Clarabel, OSQP: the spiral's far start
#: (N = 50, 200 rows violated) took the active set more than 200 iterations cold, so such
#: starts go to the QP, whose answer seeds the next step; warm starts have no row limit
#: (64 rows at N = 50 made riccati+piqp's mean step 1.66 / 1.36 times longer over 600 steps
#: of the t5.2-spiral / -eight LMPC loops). acados/hpipm answers those QPs in
#: milliseconds: with warm starts limited to 64 rows at N = 50 the LMPC's mean step was
#: 0.46 / 0.43 of the unlimited one's, the p95 0.28 / 0.19; over 1500 steps 64 and 128
#: rows gave the same LMPC step, and the RTI's p95 was lower with 128 to 250
#: (docs/performance.md, "riccati+acados/hpipm"). 128 rows at N = 50 are 2.56 per stage.
LIMITS = {"": Limits(), "acados/hpipm": Limits(warm_rows_per_stage=2.56)}
NEAR = 1e-4  # a QP answer's row within this of its bound seeds the next active set
#: Rows count as satisfied up to this (or profile.tol / 100 if smaller). Not the profile's
#: tolerance: a point within a loose tolerance of every row passes verification yet can
#: lie far from the optimum (measured: 0.1 in x on the spiral LMPC QP at 1e-5).
EPS = 1e-9


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    return a is b or (np.shape(a) == np.shape(b) and np.array_equal(a, b))


# the C/D rows' values, which may change within a layout (``LQData.same_layout``):
# ``_Rows.set_rows`` takes them (the factor depends on A, B, Q, R)
_ROW_VALUES = ("C", "D", "d")


@dataclass
class _Structure:
    """What is built once per LQ structure: the row table and the sparse QP layout."""

    lq: Any
    rows: _Rows
    u_index: np.ndarray
    x_index: np.ndarray
    slack_index: np.ndarray
    n_vars: int
    n_ineq: int
    has_g: bool
    has_box: bool

    @classmethod
    def of(cls, lq: Any) -> "_Structure":
        qp = _lq_module().ParametricQP(lq, "sparse")
        return cls(lq, _Rows(lq, qp), qp.u_index, qp.x_index, qp.slack_index, qp.n_vars,
                   qp.n_ineq, qp.G is not None, qp._lb is not None or qp._ub is not None)

    def fits(self, lq: Any) -> bool:
        """The same layout (the C/D rows' values may differ: :meth:`same_rows`)."""
        return self.lq is lq or self.lq.same_layout(lq)

    def same_rows(self, lq: Any) -> bool:
        return all(_same(getattr(self.lq, f), getattr(lq, f)) for f in _ROW_VALUES)



class RiccatiScreenBackend(Backend):
    """Cached Riccati factorisation, screened and active-set paths, QP fallback (module doc)."""

    accepts = "lq"

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None) -> None:
        super().__init__(name, profile, time_limit)
        prefix, _, sub = name.partition("+")
        if prefix != "riccati" or not sub:
            raise ValueError(f"backend name {name!r}: expected 'riccati+<qp backend>', e.g. "
                             "'riccati+piqp'")
        from ..registry import factory  # lazy: the registry imports this package

        self.qp_name = sub
        self.sub = Session(sub, factory(sub), profile, time_limit)
        if self.sub.accepts not in ("qp", "lq") or (self.sub.accepts == "qp"
                                                    and self.sub.lq_form != "sparse"):
            raise ValueError(f"{name!r}: {sub!r} solves LQ problems in the {self.sub.lq_form!r} "
                             "form; the fallback must answer in the sparse form's variables "
                             "(pick a sparse QP backend, e.g. riccati+piqp)")
        self.warm_starts = self.sub.warm_starts
        self.eps = min(profile.tol / 100, EPS)
        self.limits = LIMITS.get(sub, LIMITS[""])
        self._factor: Any = None
        self._structure: _Structure | None = None
        self._responses: _Responses | None = None
        self._mu: np.ndarray | None = None  # the last answer's row multipliers
        self._x0: np.ndarray | None = None  # and its initial state

    def prepare(self, problem: Any) -> None:
        """The QP backend's build (acados' generated solver) before the first solve, so that
        it falls in the caller's setup, not in the first step that takes the QP path."""
        self.sub.prepare(problem)

    def close(self) -> None:
        """Close the QP backend's sub-session."""
        self.sub.close()

    # ---------------------------------------------------------------- structure
    def _prepare(self, lq: Any) -> tuple[str, float]:
        """Bring the factor, row table and response cache up to ``lq``; returns the
        reason the Riccati paths cannot run ("" if they can) and the factorisation time."""
        t_factor = 0.0
        if lq.blocks is not None:
            self._structure = self._responses = self._mu = None
            return "move blocking couples the stages' inputs", 0.0
        if self._structure is None or not self._structure.fits(lq):
            self._structure = _Structure.of(lq)
            self._responses = None
            self._mu = None
        elif not self._structure.same_rows(lq):  # relinearised rows: the last multipliers stay a guess
            self._structure.rows.set_rows(lq)
            self._structure.lq = lq
            self._responses = None
        if self._factor is None or not self._factor.matches(lq):
            self._factor, self._responses = None, None
            t0 = time.perf_counter()
            try:
                self._factor = _lq_module().riccati_factor(lq)
            except ValueError as exc:
                return f"no Riccati factorisation: {exc}", time.perf_counter() - t0
            t_factor = time.perf_counter() - t0
        if self._responses is None:
            self._responses = _Responses(self._structure.rows.n)
        return "", t_factor

    # ---------------------------------------------------------------- one solve
    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """One LQ problem by the cheapest path that answers: screen, active set, then the QP
        backend (warm-started from ``warm``); ``extra["path"]`` says which (module docstring)."""
        t0 = time.perf_counter()
        built = self._structure
        reason, t_factor = self._prepare(problem)
        t1 = time.perf_counter()
        setup = (t1 - t0 - t_factor) if self._structure is not built else 0.0
        st = self._structure
        extra: dict[str, Any] = {"factorised": t_factor > 0}
        if not reason:
            lq = problem
            c = lq.c if lq.c.any() else None
            X, U, lam = self._factor.solve(lq.x0, lq.q, lq.r, c)
            v0 = st.rows.values(X[:, None], U[:, None])[:, 0] - st.rows.rhs
            mu = np.zeros(st.rows.n)
            if not v0.size or v0.max() <= self.eps:
                path, iters = "screen", 0
            else:
                path = "active_set"
                found = self._active_set(v0, lq.x0, lq.N)
                if isinstance(found, str):
                    reason = found
                else:
                    mu, iters = found
                    q, r = st.rows.inject(np.flatnonzero(mu), mu[mu != 0])
                    X, U, lam = self._factor.solve(lq.x0, lq.q + q[:, 0], lq.r + r[:, 0], c)
                    v = st.rows.values(X[:, None], U[:, None])[:, 0] - st.rows.rhs
                    hard = ~st.rows.soft
                    if hard.any() and v[hard].max() > self.eps:
                        reason = f"active set: final point violates a hard row by {v[hard].max():.2e}"
            if not reason:
                if path == "screen":
                    v = v0
                    self._mu = mu
                self._x0 = np.array(lq.x0, float)
                extra.update(path=path, X=X, U=U, n_active=int(np.count_nonzero(mu)))
                out = self._assemble(X, U, lam, v, mu)
                out.iterations, out.setup_time = iters, setup
                out.solve_time = time.perf_counter() - t1 + t_factor
                out.extra = extra
                return out
        # ---- the QP backend
        work = time.perf_counter() - t1 + t_factor
        usable = warm is not None and st is not None and warm.x.shape == (st.n_vars,)
        raw = self.sub.answer(problem, warm_start=warm if usable else False)  # judged once, by this backend's session
        self._mu, self._x0 = self._multipliers(raw, problem.x0), np.array(problem.x0, float)
        extra.update(raw.extra)
        extra.update(path="qp", reason=reason)
        raw.setup_time += setup
        raw.solve_time += work
        raw.extra = extra
        return raw

    # ---------------------------------------------------------------- active set
    def _active_set(self, v0: np.ndarray, x0: np.ndarray, N: int) -> tuple[np.ndarray, int] | str:
        """Row multipliers and iteration count of the dual active-set method from the
        previous solve's multipliers, or why it stopped. The start: moved one stage earlier
        when the initial state changed (the receding horizon moved: MPC, RTI), as they were
        when it did not (iterations on one horizon: an SQP method's steps; measured on
        t5.2-spiral, N = 50, shifted starts there failed the path on most steps)."""
        rows = self._structure.rows
        start = np.zeros(rows.n)
        prev = self._mu
        limits = self.limits
        if prev is None or prev.shape != start.shape:  # cold
            n = int(np.count_nonzero(v0 > self.eps))
            if n > limits.cold_rows:
                return f"active set: cold start with {n} rows violated (> {limits.cold_rows})"
        elif self._x0 is not None and np.array_equal(self._x0, x0):  # the same horizon
            start[:] = prev
        else:  # the horizon moved: the warm limit applies
            e = rows.earlier
            start[e[e >= 0]] = prev[e >= 0]
            if limits.warm_rows_per_stage is not None:
                n, limit = int(np.count_nonzero((start > 0) | (v0 > self.eps))), limits.warm_rows_per_stage * N
                if n > limit:
                    return f"active set: start with {n} rows in play over {N} stages (> {limit:g})"
        found = _DualActiveSet(rows, self._responses, self._factor, self.eps, limits.max_iter).solve(v0, start)
        if not isinstance(found, str):
            self._mu = found[0]
        return found

    def _multipliers(self, res: RawSolution, x0: np.ndarray) -> np.ndarray | None:
        """The row multipliers of a sparse-form QP answer (>= 0; the warm start of the
        next active-set solve), None without one."""
        st = self._structure
        if st is None or res.x is None or res.x.shape != (st.n_vars,):
            return None
        rows = st.rows
        mu = np.zeros(rows.n)
        if res.z is not None and res.z.shape == (st.n_ineq,):
            mu[rows.in_g] = res.z[rows.dest_g[rows.in_g]]
        if res.z_box is not None and res.z_box.shape == (st.n_vars,):
            mu[rows.in_box] = rows.sign[rows.in_box] * res.z_box[rows.dest_box[rows.in_box]]
        mu = np.maximum(np.nan_to_num(mu), 0.0)
        # an interior-point answer leaves small positive multipliers on every row: keep
        # those of rows at their bound (or beyond) only
        X = np.vstack([x0, res.x[st.x_index]])
        U = res.x[st.u_index]
        v = rows.values(X[:, None], U[:, None])[:, 0] - rows.rhs
        mu[(v < -NEAR) | (mu < 1e-6 * max(1.0, float(mu.max(initial=0.0))))] = 0.0
        return mu

    # ---------------------------------------------------------------- the answer
    def _assemble(self, X, U, lam, v, mu) -> RawSolution:
        """(x, y, z, z_box) of the sparse QP from a trajectory, its costates, the row
        values v = g'w - h and the row multipliers mu."""
        st = self._structure
        rows = st.rows
        z = np.zeros(st.n_vars)
        z[st.u_index] = U
        z[st.x_index] = X[1:]
        ns = st.slack_index.size
        sl = rows.slack >= 0
        s = np.zeros(ns)
        if ns:  # slacks of the penalised rows (mu >= rho); 0 for rows at or within bound
            pen = sl & (mu >= rows.rho) & (v > 0)
            np.maximum.at(s, rows.slack[pen], v[pen])
            z[st.slack_index] = s
        zg = None
        if st.has_g:
            zg = np.zeros(st.n_ineq)
            zg[rows.dest_g[rows.in_g]] = mu[rows.in_g]
        zb = None
        if st.has_box:
            zb = np.zeros(st.n_vars)
            np.add.at(zb, rows.dest_box[rows.in_box], rows.sign[rows.in_box] * mu[rows.in_box])
            if ns:  # slack stationarity: rho + rho_quad s - sum(mu of its rows) + z_box = 0
                srho = np.zeros(ns)
                srq = np.zeros(ns)
                srho[rows.slack[sl]] = rows.rho[sl]
                srq[rows.slack[sl]] = rows.rho_quad[sl]
                zb[st.slack_index] = np.bincount(rows.slack[sl], weights=mu[sl], minlength=ns) \
                    - srho - srq * s
        return RawSolution(Status.OPTIMAL, x=z, y=-lam.ravel(), z=zg, z_box=zb)


def backends() -> dict[str, type[Backend]]:
    """``riccati+<qp>`` for each QP backend of ``QP_BACKENDS`` that is installed here."""
    from ..registry import provides

    return {f"riccati+{b}": RiccatiScreenBackend for b in QP_BACKENDS if provides(b)}
