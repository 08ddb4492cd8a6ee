"""Solution accuracy, computed the same way for every backend.

Residuals and duality gap are qpsolvers' own definitions (``qpsolvers.Solution``), always
evaluated on the problem the caller posed, never on a backend's internal reformulation, so
that two backends are compared on the same numbers.
"""
from __future__ import annotations

import math
import weakref

import numpy as np
import qpsolvers
import scipy.sparse as sp

from .types import QPResult, all_finite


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


class _Stacked:
    """The products fill_accuracy needs from one problem's matrices, as two sparse
    products: ``K = [P; A; G]`` (P x, A x, G x at once) and ``L = [P, A', G']`` (the dual
    residual's P x + A'y + G'z at once). A closed loop hands over the same matrix objects
    every step, so they are cached per object (``_stacked``); building them costs far more
    than the products save (2 ms for the LMPC QP, N = 50), so only matrices seen twice with
    the same values are stacked: rows relinearised every step (t5.2's tension rows, the
    time-varying MPC) keep the separate products. Measured (LMPC QP, N = 50, 1800
    variables): 175 -> 85 us per call. The values are copied (to compare at the next
    sighting) only for a caller that does not vouch for its objects."""

    def __init__(self, P: sp.spmatrix, A: sp.spmatrix | None, G: sp.spmatrix | None,
                 keep_values: bool = True) -> None:
        self.refs = tuple(None if M is None else weakref.ref(M) for M in (P, A, G))
        self.data = tuple(None if M is None else M.data.copy() for M in (P, A, G)) if keep_values else None
        self.K: sp.spmatrix | None = None
        self.L: sp.spmatrix | None = None
        self.n_a = 0 if A is None else A.shape[0]

    def stack(self, P: sp.spmatrix, A: sp.spmatrix | None, G: sp.spmatrix | None) -> None:
        """Build K and L (on the second sighting of the same values)."""
        mats = [M for M in (P, A, G) if M is not None]
        self.K = sp.vstack(mats, format="csr")
        self.L = sp.hstack([P] + [M.T for M in (A, G) if M is not None], format="csr")

    def holds(self, P: sp.spmatrix, A: sp.spmatrix | None, G: sp.spmatrix | None,
              same_objects_same_values: bool = False) -> bool:
        """Whether these are the same objects with the same values (in-place writes show;
        the values are not compared if the caller vouches that its objects never change,
        and cannot be if they were not kept)."""
        if not same_objects_same_values and self.data is None:
            return False
        for i, (ref, M) in enumerate(zip(self.refs, (P, A, G))):
            if (ref is None) != (M is None):
                return False
            if M is not None and (ref() is not M or not (same_objects_same_values
                                                         or np.array_equal(self.data[i], M.data))):
                return False
        return True


_CACHE: dict = {}


def _stacked(P, A, G, same_objects_same_values: bool = False, values_changed: bool = False) -> _Stacked | None:
    """The stacked operators of sparse (P, A, G) if they were seen before with the same
    values, else None (dense matrices, a first sighting, or values changed since)."""
    if not sp.issparse(P) or any(M is not None and not sp.issparse(M) for M in (A, G)):
        return None
    key = (id(P), id(A), id(G))
    if values_changed:  # the caller knows: nothing to compare, nothing worth keeping
        _CACHE.pop(key, None)
        return None
    hit = _CACHE.get(key)
    if hit is None or not hit.holds(P, A, G, same_objects_same_values):
        if len(_CACHE) > 32:
            _CACHE.clear()
        _CACHE[key] = _Stacked(P, A, G, keep_values=not same_objects_same_values)
        return None
    if hit.K is None:
        hit.stack(P, A, G)
    return hit


_TRANSPOSED: dict = {}


def _transposed(M):
    """``M.T`` for a dual residual, kept per matrix object while M keeps its arrays: the
    transpose of a CSC or CSR matrix is a view of them (checked when it is made), so values
    written into ``M.data`` in place show in it. Saves rebuilding the view per call (about
    16 us for the NMPC QP)."""
    if not sp.issparse(M) or M.format not in ("csc", "csr"):
        return M.T
    hit = _TRANSPOSED.get(id(M))
    if hit is not None:
        ref, arrays, T = hit
        if ref() is M and all(a is b for a, b in zip(arrays, (M.data, M.indices, M.indptr))):
            return T
    T = M.T
    if np.shares_memory(T.data, M.data) and np.shares_memory(T.indices, M.indices):
        if len(_TRANSPOSED) > 64:
            _TRANSPOSED.clear()
        _TRANSPOSED[id(M)] = (weakref.ref(M), (M.data, M.indices, M.indptr), T)
    return T


def _bound_dot(bound: np.ndarray, mult: np.ndarray, active: np.ndarray) -> float:
    """sum_i bound_i mult_i over the ``active`` entries whose bound is finite (an infinite
    bound is no constraint: qpsolvers leaves infinite lb and ub out of the gap). One
    product where no active entry's bound is infinite (the usual case); else it is not
    finite, and is recomputed over the finite bounds. 4 against 8 us (N = 50)."""
    d = float(np.where(active, bound, 0.0) @ mult)
    if math.isfinite(d):
        return d
    fin = active & np.isfinite(bound)
    return float(bound[fin] @ mult[fin])


def fill_accuracy(
    res: QPResult,
    problem: qpsolvers.Problem,
    reference: QPResult | float | None = None,
    offset: float = 0.0,
    same_objects_same_values: bool = False,
    values_changed: bool = False,
) -> QPResult:
    """Set ``objective``, residuals, duality gap and ``cost_error`` of ``res`` in place.

    qpsolvers' definitions (``qpsolvers.Solution.primal_residual``, ``dual_residual``,
    ``duality_gap``; rows G_i x <= inf are left out of the gap as qpsolvers leaves out
    infinite lb and ub: they are no constraint), evaluated here directly: for sparse
    matrices that recur unchanged two products with stacked operators cached per matrix
    object (:class:`_Stacked`), else one product per matrix (the transpose of a CSC or CSR
    matrix is a view), so a closed loop pays a fraction of what qpsolvers' Solution costs
    per solve. ``objective`` is 1/2 x'Px + q'x + ``offset``. Without a finite ``x``
    everything stays NaN; without complete duals (:func:`_duals_complete`) the dual
    residual and duality gap stay NaN, which ``QPResult.success`` treats as "certify by
    cost error instead". ``same_objects_same_values``: the caller vouches that a matrix
    object it passed before holds the same values now (``Session._check`` hands a new
    object whenever values change), so the cache is checked by identity alone.
    ``values_changed``: the caller knows these objects' values changed since it last passed
    them (``ParametricQP.revision`` moved), so they are neither compared nor cached.
    """
    x = res.x
    if x is None or x.shape != problem.q.shape or not all_finite(x):
        return res
    P, q, G, h, A, b, lb, ub = problem.P, problem.q, problem.G, problem.h, problem.A, problem.b, problem.lb, problem.ub
    ops = _stacked(P, A, G, same_objects_same_values, values_changed)
    n = x.size
    if ops is not None:
        Kx = ops.K @ x
        Px, Ax, Gx = Kx[:n], Kx[n:n + ops.n_a], Kx[n + ops.n_a:]
    else:
        Px = P @ x
        Ax = None if A is None else A @ x
        Gx = None if G is None else G @ x
    qx, xPx = float(q @ x), float(x @ Px)
    res.objective = 0.5 * xPx + qx + offset
    primal = 0.0  # (ndarray.max, not np.max: this runs every step of every closed loop)
    if G is not None and Gx.size:
        primal = max(primal, float((Gx - h).max()))
    if A is not None and Ax.size:
        primal = max(primal, float(np.abs(Ax - b).max()))
    if lb is not None:
        primal = max(primal, float((lb - x).max()))
    if ub is not None:
        primal = max(primal, float((x - ub).max()))
    res.primal_residual = primal
    if _duals_complete(problem, res):
        if ops is not None:
            r = ops.L @ np.concatenate([x] + [v for M, v in ((A, res.y), (G, res.z)) if M is not None])
        else:
            r = Px.copy()
            if A is not None:
                r += _transposed(A) @ res.y
            if G is not None:
                r += _transposed(G) @ res.z
        r += q
        boxed = res.z_box is not None and (lb is not None or ub is not None)
        if boxed:
            r += res.z_box
        res.dual_residual = float(np.abs(r).max()) if r.size else 0.0
        gap = xPx + qx
        if A is not None:
            gap += float(b @ res.y)
        if G is not None:
            gap += _bound_dot(h, res.z, res.z != 0.0)
        if boxed:
            zb = res.z_box
            if lb is not None:
                gap += _bound_dot(lb, zb, zb < 0.0)
            if ub is not None:
                gap += _bound_dot(ub, zb, zb > 0.0)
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
