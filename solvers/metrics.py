"""Solution accuracy, computed the same way for every backend.

Residuals and duality gap are qpsolvers' own definitions (``qpsolvers.Solution``), always
evaluated on the problem the caller posed, never on a backend's internal reformulation, so
that two backends are compared on the same numbers.
"""
from __future__ import annotations

import copy
import math
import weakref

import numpy as np
import qpsolvers
import scipy.sparse as sp

from .types import QPResult


def objective(problem: qpsolvers.Problem, x: np.ndarray) -> float:
    """Cost 1/2 x'Px + q'x of ``x``."""
    return float(0.5 * x @ (problem.P @ x) + problem.q @ x)


def _duals_complete(problem: qpsolvers.Problem, res: QPResult) -> bool:
    """Whether the result carries a multiplier for every constraint block the problem has."""
    return not (
        (problem.A is not None and res.y is None)
        or (problem.G is not None and res.z is None)
        or ((problem.lb is not None or problem.ub is not None) and res.z_box is None)
    )


def _gap_solution(sol: qpsolvers.Solution) -> qpsolvers.Solution:
    """The solution with rows of infinite h left out of the duality gap.

    qpsolvers skips infinite entries of lb and ub in the gap but not of h, where
    inf * 0 makes it NaN; a row G_i x <= inf is no constraint, so it is skipped the same
    way (a nonzero multiplier on it still shows in the dual residual).
    """
    h = sol.problem.h
    if h is None or np.isfinite(h).all():
        return sol
    finite = np.isfinite(h)
    out = copy.copy(sol)
    out.problem = copy.copy(sol.problem)
    out.problem.h = np.where(finite, h, 0.0)
    out.z = np.where(finite, sol.z, 0.0)
    return out


_T: dict = {}


def _transpose(M):
    """M.T as CSR, cached per matrix object (by id, with a weak reference to tell a reused id)
    while its values stay (checked against a copy: in-place writes invalidate it)."""
    hit = _T.get(id(M))
    if hit is None or hit[0]() is not M or not np.array_equal(hit[1], M.data):
        if len(_T) > 64:
            _T.clear()
        hit = (weakref.ref(M), M.data.copy(), M.T.tocsr())
        _T[id(M)] = hit
    return hit[2]


def fill_accuracy(
    res: QPResult,
    problem: qpsolvers.Problem,
    reference: QPResult | float | None = None,
    offset: float = 0.0,
) -> QPResult:
    """Set ``objective``, residuals, duality gap and ``cost_error`` of ``res`` in place.

    qpsolvers' definitions (``qpsolvers.Solution.primal_residual``, ``dual_residual``,
    ``duality_gap``; rows with an infinite h left out of the gap as ``_gap_solution``
    does), evaluated here directly: one product with each matrix, the transposes of A and G
    cached per matrix object (``_transpose``), so a closed loop pays about half of what
    building them and qpsolvers' Solution cost per solve. ``objective`` is 1/2 x'Px + q'x +
    ``offset``. Without a finite ``x`` everything stays NaN; without complete duals the
    dual residual and duality gap stay NaN, which ``QPResult.success`` treats as "certify
    by cost error instead".
    """
    x = res.x
    if x is None or x.shape != problem.q.shape or not np.all(np.isfinite(x)):
        return res
    P, q, G, h, A, b, lb, ub = problem.P, problem.q, problem.G, problem.h, problem.A, problem.b, problem.lb, problem.ub
    Px = P @ x
    res.objective = float(0.5 * x @ Px + q @ x) + offset
    parts = [0.0]
    if G is not None:
        parts.append(float(np.max(G @ x - h)))
    if A is not None:
        parts.append(float(np.max(np.abs(A @ x - b))))
    if lb is not None:
        parts.append(float(np.max(lb - x)))
    if ub is not None:
        parts.append(float(np.max(x - ub)))
    res.primal_residual = max(parts)
    complete = not ((A is not None and res.y is None) or (G is not None and res.z is None)
                    or ((lb is not None or ub is not None) and res.z_box is None))
    if complete:
        r = Px + q
        if A is not None:
            r += (_transpose(A) if sp.issparse(A) else A.T) @ res.y
        if G is not None:
            r += (_transpose(G) if sp.issparse(G) else G.T) @ res.z
        if res.z_box is not None and (lb is not None or ub is not None):
            r += res.z_box
        res.dual_residual = float(np.max(np.abs(r))) if r.size else 0.0
        gap = float(x @ Px + q @ x)
        if A is not None:
            gap += float(b @ res.y)
        if G is not None:
            fin = np.isfinite(h)
            gap += float(h[fin] @ res.z[fin])
        if res.z_box is not None and (lb is not None or ub is not None):
            zb = res.z_box
            if lb is not None:
                m = (zb < 0) & np.isfinite(lb)
                gap += float(lb[m] @ zb[m])
            if ub is not None:
                m = (zb > 0) & np.isfinite(ub)
                gap += float(ub[m] @ zb[m])
        res.duality_gap = abs(gap)
    ref = reference.objective if hasattr(reference, "objective") else reference
    if ref is not None and math.isfinite(ref):
        res.cost_error = abs(res.objective - ref) / max(1.0, abs(ref))
    return res


def kkt_qp(
    n: int = 6, m: int = 4, p: int = 2, *, seed: int = 0, dense: bool = False, density: float = 0.5
) -> tuple[qpsolvers.Problem, qpsolvers.Solution]:
    """A strictly convex QP whose solution and multipliers are known by construction.

    x*, y*, the active sets and their multipliers are drawn first and q follows from
    stationarity, so (x*, y*, z*, z_box*) satisfies the KKT conditions exactly with strict
    complementarity: half of the G rows are active, a quarter of the variables sit on a
    lower and a quarter on an upper bound, and some bounds are infinite. The yardstick of
    the CasADi plugin probe and of the backend tests.
    """
    rng = np.random.default_rng(seed)

    def mat(rows: int) -> sp.csc_matrix:
        M = sp.random(rows, n, density=density, random_state=rng, format="csc")
        return (M + sp.csc_matrix((np.ones(rows), (np.arange(rows), rng.permutation(n)[:rows])),
                                  shape=(rows, n))).tocsc()

    L = sp.random(n, n, density=density, random_state=rng)
    P = (L @ L.T + sp.identity(n)).tocsc()
    G, A = mat(m), mat(p)
    x = rng.standard_normal(n)
    y = rng.standard_normal(p)
    active = np.arange(m) < (m + 1) // 2
    z = np.where(active, rng.uniform(0.5, 1.5, m), 0.0)
    h = G @ x + np.where(active, 0.0, rng.uniform(0.5, 1.5, m))
    if m and not active[-1]:
        h[-1] = np.inf  # a vacuous row
    kind = np.arange(n) % 4  # 0: on lb, 1: on ub, 2: inactive, 3: unbounded below
    z_box = np.where(kind == 0, -rng.uniform(0.5, 1.5, n), 0.0)
    z_box = np.where(kind == 1, rng.uniform(0.5, 1.5, n), z_box)
    lb = np.where(kind == 0, x, x - rng.uniform(0.5, 1.5, n))
    ub = np.where(kind == 1, x, x + rng.uniform(0.5, 1.5, n))
    lb[kind == 3] = -np.inf
    ub[kind == 2] = np.inf
    q = -(P @ x + A.T @ y + G.T @ z + z_box)
    if dense:
        P, G, A = P.toarray(), G.toarray(), A.toarray()
    problem = qpsolvers.Problem(P, q, G, h, A, A @ x, lb, ub)
    solution = qpsolvers.Solution(problem, found=True, x=x, y=y, z=z, z_box=z_box)
    solution.obj = objective(problem, x)
    return problem, solution
