"""Data types shared by every backend: statuses, accuracy profiles and the solve result.

This module is the bottom of the suite: it knows nothing of quadrotors, only of QPs.

Timings of a :class:`QPResult`, in seconds. ``solve_time`` is everything the solver library
did in this call, its own setup or update (factorisation) included whenever it happens in
the call, so that one solver gives one number whatever layer calls it and no solver wins a
solver-time profile by doing its work in a "setup" phase. ``setup_time`` is the preparation
outside the solver library (our conversions; cvxpy's model build and parameter
application; qpsolvers' conversions; CasADi's conic build). ``wall_time`` is the whole call
through our layer, so ``wall_time - solve_time`` is the modelling layers' cost. Where
``solve_time`` comes from (audited against our clock and direct library calls: 0 <
solve_time <= wall_time on every backend, tests/solvers/test_timing.py):

==================================  ===================================================  =====
backend                             solve_time source                                    unit
==================================  ===================================================  =====
osqp, qpsolvers/osqp, cvxpy/OSQP    OSQP ``info.run_time`` (setup or update, solve,      s
                                    polish)
piqp, qpsolvers/piqp, cvxpy/PIQP    PIQP ``info.run_time``, ``compute_timings`` on       s
                                    (setup or update + solve)
proxqp, qpsolvers/proxqp            proxsuite ``info.run_time``, ``compute_timings`` on  us
                                    (init or update + solve)
clarabel                            our clock around the constructor or ``update`` and   s
                                    ``solve``: Clarabel's own ``solve_time`` adds the
                                    constructor's setup timer to every later solve
qpsolvers/clarabel                  Clarabel ``solve_time`` (a fresh solver per call:    s
                                    its setup + solve)
qpsolvers/ecos, cvxpy/ECOS          ECOS ``tsetup + tsolve``                             s
qpsolvers/scs, cvxpy/SCS            SCS ``setup_time + solve_time``                      ms
qpsolvers/qpalm, cvxpy/QPALM        QPALM ``info.run_time`` (setup + solve)              s
cvxpy/DAQP                          DAQP ``setup_time + solve_time``: on an equality-    s
                                    only QP all its work is in its setup (its solve
                                    phase alone, once reported here, is ~40 ns)
cvxpy/HIGHS                         ``Highs.getRunTime()``                               s
qpsolvers/daqp, qpsolvers/quadprog  none reported: qpsolvers' clock around the           s
                                    library's one call (setup included)
qpsolvers/highs                     none reported: qpsolvers' clock around ``run()``     s
                                    (``passModel``, a data copy, is setup_time)
cvxpy/CLARABEL, cvxpy/PROXQP        our clock around cvxpy's ``solve_via_data`` (cvxpy   s
                                    converts to the solver's format, then calls it):
                                    Clarabel's solve_time is stale on cvxpy's warm
                                    re-solves, and cvxpy reads ProxQP's run_time
                                    without ``compute_timings`` (always 0)
casadi/<plugin>                     CasADi's ``t_wall_solver`` where it is nonzero, else s
                                    our clock around the conic call (osqp and superscs
                                    report 0, qrqp reports no stats)
riccati                             our clock around ``solve_riccati`` (no setup)        s
riccati+<qp>                        our clock around this backend's numerical work       s
                                    (factorisation when recomputed, affine passes,
                                    active set) plus, on the QP path, the QP backend's
                                    own solve_time (solvers/backends/riccati_screen.py)
hpipm                               CasADi's ``t_wall_solver`` of its hpipm OCP conic,   s
                                    else our clock around the call
acados/hpipm                        our clock around acados' HPIPM OCP QP ``solve()``    s
casadi/ipopt, casadi/fatrop         NLP: CasADi's ``t_wall_total`` of the nlpsol call;   s
                                    in RTI mode our clock around the step (Jacobians
                                    and the one QP)
casadi/sqpmethod+<qp>               NLP: as casadi/ipopt (the sqpmethod's QP plugin      s
                                    inside)
acados/sqp_rti, acados/sqp          NLP: our clock around acados' ``solve()``            s
acados/sqp_rti+<qp>                 NLP: as acados/sqp_rti                               s
acados/sqp+<qp>                     NLP: as acados/sqp                                   s
rti/<backend>                       NLP: our clock around the Gauss-Newton step          s
                                    (evaluation, LQ data, the QP session's solve)
sqp/<backend>                       NLP: our clock around the SQP loop (every step as    s
                                    rti/<backend>)
==================================  ===================================================  =====
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, NoReturn

import numpy as np
import scipy.sparse as sp


class Status(str, enum.Enum):
    """Normalised solve status, the same vocabulary for every backend."""

    OPTIMAL = "optimal"
    INACCURATE = "inaccurate"  # the solver returned a point but flagged low accuracy
    INFEASIBLE = "infeasible"  # primal (or dual) infeasibility certificate
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    ERROR = "error"  # exception, crash, unsupported problem, unknown solver status

    def __str__(self) -> str:  # so f-strings and tables print "optimal", not "Status.OPTIMAL"
        return self.value


@dataclass(frozen=True)
class Profile:
    """An accuracy profile as in qpbenchmark: what the solver is asked for, what success means.

    ``tol`` is the bound every residual (primal, dual, duality gap) must meet for a solve to
    count as a success; ``eps_abs``/``eps_rel`` are what each backend's own options are set
    to (None: leave the solver's defaults, the "default" profile).
    """

    name: str
    tol: float
    eps_abs: float | None
    eps_rel: float | None
    max_iter: int | None = None


PROFILES: dict[str, Profile] = {
    # The solver options of each profile are qpbenchmark's (backends/options.py). Success
    # thresholds are too, except "default": qpbenchmark 2.7.1 keeps each solver's defaults
    # and counts any residual below 1.0 as solved (test_set.define_tolerances); the suite
    # keeps the defaults but judges them at the low-accuracy 1e-3, since a residual of 0.5
    # certifies nothing for control. (Exported test sets carry these tolerances, so
    # qpbenchmark judges the exported QPs at 1e-3 as well: cablebench export.)
    "default": Profile("default", tol=1e-3, eps_abs=None, eps_rel=None),
    "low": Profile("low", tol=1e-3, eps_abs=1e-3, eps_rel=0.0),
    "mid": Profile("mid", tol=1e-6, eps_abs=1e-6, eps_rel=0.0),
    "high": Profile("high", tol=1e-9, eps_abs=1e-9, eps_rel=0.0),
}


def get_profile(settings: str | Profile) -> Profile:
    """Return the profile named ``settings``; a clear error for an unknown name."""
    if isinstance(settings, Profile):
        return settings
    try:
        return PROFILES[settings]
    except KeyError:
        raise ValueError(
            f"unknown accuracy profile {settings!r}; choose one of {sorted(PROFILES)}"
        ) from None


@dataclass
class QPResult:
    """Everything one solve reports, computed the same way for every backend.

    Times are in seconds (the module docstring says where each backend's come from):
    ``solve_time`` is the solver library's own work in this call, setup or update included;
    ``setup_time`` the preparation outside the library (conversions, cvxpy compilation);
    ``wall_time`` the whole call including the modelling layer and our bookkeeping;
    ``verify_time`` the suite's judging of the answer (its residuals, and the derivatives an
    NLP answer's residuals need; for the suite's composite NLP backends, ``rti/<qp>`` and
    ``sqp/<qp>``, also their inner QPs' judging), which a deployed controller would not run:
    part of the caller's step (a controller's ``controller_time``), never of ``solve_time``
    or ``wall_time``, so that wall minus solver time is the modelling layer for every backend.
    Residuals follow qpsolvers' definitions (``qpsolvers.Solution``) and are NaN when no
    primal point was found; duals are None where a backend does not return them.
    ``objective`` is 1/2 x'Px + q'x, for LQ problems the LQ cost (the same whichever QP
    form was solved); ``extra`` holds backend details (e.g. which update path was taken).
    """

    backend: str
    status: Status
    found: bool  # the solver claimed an optimum (before any time-limit verdict)
    x: np.ndarray | None = None
    y: np.ndarray | None = None  # equality multipliers (A x = b)
    z: np.ndarray | None = None  # inequality multipliers (G x <= h)
    z_box: np.ndarray | None = None  # box multipliers (lb <= x <= ub)
    objective: float = float("nan")
    iterations: int | None = None
    setup_time: float = float("nan")
    solve_time: float = float("nan")
    wall_time: float = float("nan")
    verify_time: float = 0.0
    primal_residual: float = float("nan")
    dual_residual: float = float("nan")
    duality_gap: float = float("nan")
    cost_error: float = float("nan")  # |f(x) - f(x_ref)| / max(1, |f(x_ref)|) vs a high-accuracy reference
    settings: str = "default"
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def success(self, profile: str | Profile | None = None) -> bool:
        """Whether this solve counts as solved to ``profile`` (default: the one it ran with).

        The rule, the same for every backend: the solver claimed an optimum
        (``status`` optimal, which also excludes an overrun time limit), ``x`` is finite, and
        the primal residual is within the profile's tolerance. Optimality must then be
        certified one of two ways: with duals, by the dual residual and the duality gap
        both within tolerance; without duals (they are NaN here), by ``cost_error``
        against a reference within tolerance. With neither, nothing certifies optimality
        and the answer is False.
        """
        tol = get_profile(profile or self.settings).tol
        if self.status is not Status.OPTIMAL or not self.found or self.x is None:
            return False
        if not (self.primal_residual <= tol and all_finite(self.x)):
            return False
        if not (np.isnan(self.dual_residual) and np.isnan(self.duality_gap)):
            return bool(self.dual_residual <= tol and self.duality_gap <= tol)
        return bool(self.cost_error <= tol)  # False when NaN: no reference given


def all_finite(v: np.ndarray) -> bool:
    """Whether every entry of ``v`` is finite: the method, not ``np.all(np.isfinite(v))``,
    whose dispatch costs more than the test on a plan of N = 50 (2.5 against 3.9 us), on
    every step's hot path."""
    return bool(np.isfinite(v).all())


def _check_finite(name: str, v: np.ndarray, allow: str = "") -> None:
    """Raise if ``v`` holds NaN, or an infinity other than the sign ``allow`` permits.

    One comparison on the hot path (NaN fails every comparison); details only on failure.
    """
    ok = np.isfinite(v) if not allow else (v > -np.inf if allow == "+" else v < np.inf)
    if ok.all():
        return
    i = int(np.flatnonzero(~ok)[0])
    raise ValueError(
        f"{name}[{i}] = {v[i]}: {name} must be finite"
        + (f" (or {allow}inf for an absent bound)" if allow else "")
        + "; remove the entry or replace it by a number"
    )


def _absmax(M: Any) -> float:
    """Largest absolute entry of a dense or sparse matrix (0 for an empty one)."""
    data = M.data if sp.issparse(M) else np.asarray(M)
    return float(np.abs(data).max()) if data.size else 0.0


def check_matrices(problem: Any, *, convexity: bool = True) -> None:
    """Validate the matrices of a qpsolvers.Problem: shapes, finiteness, symmetric and
    positive semidefinite P (:func:`check_convex`; ``convexity=False`` skips it, for a
    session whose P has not changed since it was last checked).

    Raises ValueError naming the faulty entry and the fix. Split from the vector checks so
    a session validates matrices only when they change, and vectors on every solve.
    """
    P = problem.P
    if P is None or P.ndim != 2 or P.shape[0] != P.shape[1]:
        raise ValueError(f"P must be a square matrix, got shape {getattr(P, 'shape', None)}")
    n = P.shape[0]
    for name in ("P", "G", "A"):
        M = getattr(problem, name)
        if M is None:
            continue
        if M.ndim != 2 or M.shape[1] != n:
            raise ValueError(f"{name} has shape {M.shape}; it needs {n} columns (the size of P)")
        data = M.data if sp.issparse(M) else np.asarray(M)
        if not np.issubdtype(data.dtype, np.number):
            raise ValueError(f"{name} must hold numbers, got dtype {data.dtype}")
        if not np.all(np.isfinite(data)):
            raise ValueError(f"{name} holds NaN or inf entries; all matrix entries must be finite")
    asym = _absmax(P - P.T)
    if asym > 1e-10 * max(1.0, _absmax(P)):
        raise ValueError(
            f"P is not symmetric (max |P - P^T| = {asym:.3g}); pass the symmetric part "
            "(P + P.T) / 2, which defines the same quadratic cost"
        )
    if convexity:
        check_convex(P)


# ---- convexity ----------------------------------------------------------------------------
#: P passes when P + tol I is positive semidefinite, tol = PSD_RTOL x the scale (largest
#: absolute row sum, which bounds the spectral norm) of the connected block of P the
#: variable belongs to, but at least PSD_NOISE x the scale of the whole P (rounding noise in
#: an otherwise empty block is no curvature). 1e-9 is far above the rounding error of an
#: eigenvalue of P as the suite builds it (about n eps ||P|| = 3e-12 ||P|| for the condensed
#: N = 900 MPC Hessian), and far below any curvature a cost weight means.
PSD_RTOL = 1e-9
PSD_NOISE = 1e-13
EIG_MAX = 64  # blocks up to this size: dense eigenvalues (batched by size)
DENSE_MAX = 3000  # larger blocks: dense Cholesky up to this size (or when dense), sparse LDL^T beyond
_ROWS = 1024  # dense P: rows per chunk of the row sums (bounds the temporary's size)


class NonConvexError(ValueError):
    """P is not positive semidefinite: the QP is non-convex and is refused before any solve."""


def check_convex(P: Any) -> None:
    """Raise :class:`NonConvexError` unless P (symmetric) is PSD within the tolerance above.

    Scales to the suite's sizes: a Gershgorin (diagonal-dominance) certificate first, O(nnz),
    which settles the diagonal Hessians of the sparse MPC forms at once; for sparse P the
    rest is split into connected blocks (the variables coupled through P), each decided
    alone: small ones by their eigenvalues (batched per size), larger ones by a Cholesky
    factorisation of P_B + tol I (dense), or beyond ``DENSE_MAX`` an LDL^T without pivoting
    (SuperLU, symmetric ordering: the signs of its pivots are the inertia). Dense P is one
    block. Cost: once per matrix change (sessions validate matrices only then).
    """
    n = P.shape[0]
    if n == 0:
        return
    if sp.issparse(P):
        _check_convex_sparse(sp.csr_matrix(P))
        return
    P = np.asarray(P, dtype=float)
    d = np.diagonal(P)
    rows = np.concatenate([np.abs(P[i:i + _ROWS]).sum(axis=1) for i in range(0, n, _ROWS)])
    scale = float(rows.max())
    if np.all(d - (rows - np.abs(d)) >= -PSD_RTOL * scale):  # Gershgorin: every disc in [-tol, inf)
        return
    _check_block(P, np.arange(n), PSD_RTOL * scale, scale)


def _check_convex_sparse(S: sp.csr_matrix) -> None:
    from scipy.sparse.csgraph import connected_components

    if not S.has_canonical_format:  # duplicates summed on a copy: the caller's matrix stays as given
        S = S.copy()
        S.sum_duplicates()
    n = S.shape[0]
    d = S.diagonal()
    rows = np.bincount(np.repeat(np.arange(n), np.diff(S.indptr)), weights=np.abs(S.data), minlength=n)
    margin = d - (rows - np.abs(d))
    if np.all(margin >= 0):  # Gershgorin
        return
    n_blocks, label = connected_components(S, directed=False)
    scale = np.zeros(n_blocks)
    np.maximum.at(scale, label, rows)
    tol = np.maximum(PSD_RTOL * scale, PSD_NOISE * float(rows.max()))
    uncertain = np.zeros(n_blocks, dtype=bool)
    np.logical_or.at(uncertain, label, margin < -tol[label])
    neg = np.flatnonzero(d < -tol[label])
    if neg.size:  # e_i'Pe_i = P_ii < 0: a direction of negative curvature, no factorisation needed
        i = int(neg[np.argmin(d[neg])])
        _refuse(d[i], np.array([i]), tol[label[i]], scale[label[i]], exact=False)
    blocks = np.flatnonzero(uncertain)
    if not blocks.size:
        return
    order = np.argsort(label, kind="stable")  # variables grouped by block, ascending within each
    sizes = np.bincount(label, minlength=n_blocks)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    pos = np.empty(n, dtype=np.intp)
    pos[order] = np.arange(n) - start[label[order]]
    small = blocks[sizes[blocks] <= EIG_MAX]
    if small.size:
        _check_small_blocks(S, small, sizes, label, pos, order, start, tol, scale)
    for b in blocks[sizes[blocks] > EIG_MAX]:
        idx = order[start[b]:start[b] + sizes[b]]
        _check_block(S[idx][:, idx], idx, tol[b], scale[b])


def _check_small_blocks(S, blocks, sizes, label, pos, order, start, tol, scale) -> None:
    """Eigenvalues of the blocks ``blocks`` (at most EIG_MAX variables), batched by size."""
    coo = S.tocoo()
    for size in np.unique(sizes[blocks]):
        group = blocks[sizes[blocks] == size]
        slot = np.full(len(sizes), -1)
        slot[group] = np.arange(group.size)
        keep = slot[label[coo.row]] >= 0
        r, c = coo.row[keep], coo.col[keep]
        stack = np.zeros((group.size, size, size))
        stack[slot[label[r]], pos[r], pos[c]] = coo.data[keep]
        shifted = stack + tol[group, None, None] * np.eye(size)
        try:
            np.linalg.cholesky(shifted)  # all positive definite: every block passes (the usual case)
            continue
        except np.linalg.LinAlgError:
            pass
        lam, vec = np.linalg.eigh(stack)
        bad = lam[:, 0] < -tol[group]
        if bad.any():
            k = int(np.flatnonzero(bad)[np.argmin(lam[bad, 0])])
            b = group[k]
            idx = order[start[b]:start[b] + size]
            _refuse(lam[k, 0], _support(idx, vec[k, :, 0]), tol[b], scale[b], exact=True)


def _check_block(B: Any, idx: np.ndarray, tol: float, scale: float) -> None:
    """One block of P (dense array or sparse, variables ``idx`` of P): refuse it unless
    B + tol I is positive definite (positive semidefinite B passes)."""
    from scipy.linalg import lapack

    m = B.shape[0]
    if m <= EIG_MAX:
        lam, vec = np.linalg.eigh(B.toarray() if sp.issparse(B) else B)
        if lam[0] < -tol:
            _refuse(lam[0], _support(idx, vec[:, 0]), tol, scale, exact=True)
        return
    if sp.issparse(B) and (m <= DENSE_MAX or B.nnz > 0.1 * m * m):
        B = B.toarray()
    if not sp.issparse(B):
        F = np.array(B, dtype=float, order="F")
        F.flat[:: m + 1] += tol
        _, info = lapack.dpotrf(F, lower=1, clean=0, overwrite_a=1)
        if info > 0:  # the leading minor of order info is not positive definite
            _refuse_minor(B, idx, info, tol, scale)
        return
    from scipy.sparse.linalg import splu

    shifted = (B + tol * sp.identity(m)).tocsc()
    try:
        lu = splu(shifted, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options=dict(SymmetricMode=True))
    except RuntimeError:  # an exactly zero pivot: B + tol I is singular, so B has an eigenvalue <= -tol
        _refuse(-tol, idx, tol, scale, exact=False)
    pivots = lu.U.diagonal()
    if not np.array_equal(lu.perm_r, lu.perm_c):  # pivoting happened: inertia unknown, decide densely
        _check_block(B.toarray(), idx, tol, scale)
    elif np.any(pivots <= 0):  # LDL^T of the symmetric permutation: a pivot <= 0 is an eigenvalue < -tol
        k = int(np.argmax(pivots <= 0)) + 1
        order = np.argsort(lu.perm_c)  # the factorised matrix is B[order][:, order]
        _refuse_minor(B[order][:, order], idx[order], k, tol, scale)


def _refuse_minor(B: Any, idx: np.ndarray, k: int, tol: float, scale: float) -> None:
    """Refuse a block whose leading k x k minor (+ tol I) is not positive definite: by
    interlacing, that minor's smallest eigenvalue bounds P's from above (a witness)."""
    if k > DENSE_MAX:  # too large to take apart: the failed factorisation is the witness
        _refuse(-tol, idx[:k], tol, scale, exact=False)
    M = B[:k, :k]
    lam, vec = np.linalg.eigh(M.toarray() if sp.issparse(M) else np.asarray(M))
    _refuse(lam[0], _support(idx[:k], vec[:, 0]), tol, scale, exact=False)


def _support(idx: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The variables where the eigenvector ``v`` (over ``idx``) is large, in index order."""
    w = np.abs(v)
    return np.sort(idx[w >= 0.25 * w.max()])


def _refuse(lam: float, where: np.ndarray, tol: float, scale: float, *, exact: bool) -> NoReturn:
    """Raise the error naming a negative eigenvalue of P (or a bound on one) and where it is."""
    shown = ", ".join(str(int(i)) for i in where[:8]) + (", ..." if where.size > 8 else "")
    value = f"{'' if exact else 'at most '}{lam:.3g}"
    raise NonConvexError(
        f"P is not positive semidefinite, so the QP is not convex: P has an eigenvalue of {value}, "
        f"below the tolerance -{tol:.2g} ({PSD_RTOL:g} x the scale {scale:.3g} of that block of P), "
        f"along variables [{shown}]. QP solvers may report a saddle point of a non-convex QP as "
        "optimal; fix the cost (the signs of its weights, or how its Hessian is assembled) or "
        "solve a non-convex problem with an NLP solver"
    )


def check_vectors(problem: Any) -> None:
    """Validate the vectors of a qpsolvers.Problem against its matrices (see check_matrices):
    shapes, finiteness, and lb <= ub (O(n), run on every solve)."""
    n = problem.P.shape[0]
    pairs = (("q", None, n, ""), ("h", "G", None, "+"), ("b", "A", None, ""),
             ("lb", None, n, "-"), ("ub", None, n, "+"))
    for name, mat, size, allow in pairs:
        v = getattr(problem, name)
        M = getattr(problem, mat) if mat else None
        if mat and (v is None) != (M is None):
            given, missing = (mat, name) if v is None else (name, mat)
            raise ValueError(f"{given} is given without {missing}: pass both or neither")
        if v is None:
            if name == "q":
                raise ValueError("q is missing: pass a cost vector of size n (zeros for none)")
            continue
        expected = M.shape[0] if M is not None else size
        if v.ndim != 1 or v.shape[0] != expected:
            what = f"the rows of {mat}" if mat else "the size of P"
            raise ValueError(f"{name} has shape {v.shape}; it must be a vector of length "
                             f"{expected} ({what})")
        _check_finite(name, v, allow)
    lb, ub = problem.lb, problem.ub
    if lb is not None and ub is not None and not np.all(lb <= ub):
        i = int(np.flatnonzero(~(lb <= ub))[0])
        raise ValueError(
            f"lb[{i}] = {lb[i]:.6g} > ub[{i}] = {ub[i]:.6g}: the bounds of variable {i} contradict "
            "each other, so the QP is infeasible; swap them or correct the data"
        )

