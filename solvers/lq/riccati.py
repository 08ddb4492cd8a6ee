"""Riccati recursions of equality-only LQ problems: :func:`solve_riccati` (one backward
pass and rollout), :class:`RiccatiFactor` / :func:`riccati_factor` (the quadratic part
cached, an affine pass per solve) and the infinite-horizon :func:`dlqr`.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dpotrf, dpotrs, dtbtrs

from .assembly import _param, _param_q
from .data import LQData
from .validation import _check_finite, _check_sym_psd, _float_array


# --------------------------------------------------------------------------------------
# Riccati recursion and infinite-horizon LQR
# --------------------------------------------------------------------------------------
_WS = threading.local()


def _riccati_arrays(N: int, nx: int, nu: int) -> tuple[np.ndarray, ...]:
    """Fresh arrays of the homogeneous recursion on [x; 1; u]: F (N, nx+1, nx+1+nu) with its
    structural 1, H (N, nx+1+nu, nx+1+nu), Pt (N+1, nx+1, nx+1), the gains G (N, nu, nx+1)
    (what :func:`riccati_backward` fills), and a closed-loop stack (N, nx+1, nx+1)."""
    n1, nt = nx + 1, nx + 1 + nu
    F = np.zeros((N, n1, nt))
    F[:, nx, nx] = 1.0
    return F, np.zeros((N, nt, nt)), np.zeros((N + 1, n1, n1)), np.zeros((N, nu, n1)), np.zeros((N, n1, n1))


def _riccati_workspace(N: int, nx: int, nu: int):
    """Per-thread reusable arrays for solve_riccati (allocating and first-touching ~1 MB
    per call cost more than the whole backward pass at N = 50). Only the last size is kept."""
    key = (N, nx, nu)
    ws = getattr(_WS, "riccati", None)
    if ws is None or ws[0] != key:
        ws = (key, *_riccati_arrays(N, nx, nu))
        _WS.riccati = ws
    return ws[1:]


def riccati_backward(A: np.ndarray, B: np.ndarray, c: np.ndarray, Q: np.ndarray, q: np.ndarray,
                     R: np.ndarray, r: np.ndarray, *, out: tuple[np.ndarray, ...] | None = None,
                     first_value: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The backward pass of the affine Riccati recursion, shared by :func:`solve_riccati` and
    the LQ game (:mod:`solvers.lq.game`): stacks A (N,nx,nx), B (N,nx,nu), c (N,nx),
    Q (N+1,nx,nx), q (N+1,nx), R (N,nu,nu), r (N,nu).

    The affine terms are folded into a homogeneous recursion on ``[x; 1]``: per stage one
    product F'Pt F with ``F_k = [[A c B], [0 1 0]]`` plus ``H_k = [[Q q 0], [q' 0 r'], [0 r R]]``,
    one Cholesky factorisation of the input block ``R_k + B_k'P_{k+1}B_k`` (LAPACK potrf)
    and one triangular solve (potrs) for the gains ``u_k = -G_k [x_k; 1]``. Returns
    (F, Pt, G) with ``Pt_k = [[P_k, p_k], [p_k', .]]`` the value matrices for k = 1..N (and
    k = 0 when ``first_value``). ``out``: arrays as :func:`_riccati_arrays` makes them
    (F's structural zeros and one kept) to write into; fresh ones when None. Raises
    ValueError naming the stage where the input block is not positive definite.
    """
    N, nx, nu = A.shape[0], A.shape[-1], B.shape[-1]
    n1 = nx + 1
    F, H, Pt, G = (out if out is not None else _riccati_arrays(N, nx, nu))[:4]
    # (the arrays keep the structural zeros and ones; only these blocks are written)
    F[:, :nx, :nx] = A
    F[:, :nx, nx] = c
    F[:, :nx, n1:] = B
    H[:, :nx, :nx] = Q[:N]
    H[:, :nx, nx] = q[:N]
    H[:, nx, :nx] = q[:N]
    H[:, n1:, n1:] = R
    H[:, n1:, nx] = r
    H[:, nx, n1:] = r
    Pt[N, :nx, :nx] = Q[N]
    Pt[N, :nx, nx] = q[N]
    Pt[N, nx, :nx] = q[N]
    Pt[N, nx, nx] = 0.0
    for k in range(N - 1, -1, -1):
        Fk = F[k]
        M = Fk.T @ (Pt[k + 1] @ Fk)
        M += H[k]
        Mux = M[n1:, :n1]
        L, info = dpotrf(M[n1:, n1:], lower=1, clean=0)
        if info != 0:
            if not np.isfinite(M).all():
                raise ValueError(f"lq: the Riccati recursion overflowed at stage k={k}")
            raise ValueError(f"lq: R_k + B_k'P_(k+1) B_k is not positive definite at stage k={k}")
        sol, info = dpotrs(L, Mux, lower=1)
        G[k] = sol  # u_k = -G_k [x_k; 1]
        if k or first_value:  # P_k = Mxx - Mux' Muu^-1 Mux, re-symmetrised: without it the round-off
            # asymmetry grows like A'(.)A and ruins long horizons of open-loop unstable systems
            Pk = Pt[k]
            np.subtract(M[:n1, :n1], Mux.T @ sol, out=Pk)
            np.add(Pk, Pk.T, out=Pk)
            Pk *= 0.5
    return F, Pt, G


def solve_riccati(lq: LQData, x0: ArrayLike | None = None, *, q: ArrayLike | None = None,
                  r: ArrayLike | None = None, c: ArrayLike | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact solution of an equality-only LQ problem by a backward Riccati recursion.

    Returns ``X`` (N+1, nx) incl. x0, ``U`` (N, nu), ``lam`` (N, nx): the costates
    ``lambda_k = P_k x_k + p_k`` for k = 1..N (see docs/lq.md for the sign;
    the sparse QP's equality multipliers are ``y = -lam.ravel()``).

    ``x0``, ``q``, ``r``, ``c`` optionally override the stored values (shape-checked
    only, for the per-step hot path). Raises ValueError if the problem has inequalities
    or move blocking, or if ``R_k + B_k'P_{k+1}B_k`` is not positive definite.

    Implementation: affine terms are folded into a homogeneous recursion on
    ``[x; 1]`` (one (nx+1)-by-(nx+1) value matrix per stage), the stage Hessian in u is
    factorised by LAPACK ``potrf``/``potrs`` (what scipy.linalg.cho_factor/cho_solve
    wrap, called directly to avoid their per-call input validation), and the closed-loop
    rollout is a single mat-vec per stage.
    """
    if not isinstance(lq, LQData):
        raise ValueError(f"lq: expected an LQData, got {type(lq).__name__}")
    if lq.has_inequalities():
        raise ValueError("lq: solve_riccati handles equality-constrained LQ problems only "
                         "(this one has bounds or general rows); use a QP backend")
    if lq.blocks is not None:
        raise ValueError("lq: move blocking is not supported by solve_riccati")
    N, nx, nu = lq.N, lq.nx, lq.nu
    x0 = lq.x0 if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (nx,):
        raise ValueError(f"x0: expected shape ({nx},), got {x0.shape}")
    q = lq.q if q is None else _param_q(lq, q)
    r = lq.r if r is None else _param("r", r, (nu,), N)
    c = lq.c if c is None else _param("c", c, (nx,), N)
    n1 = nx + 1
    F, H, Pt, S, Acl = _riccati_workspace(N, nx, nu)
    riccati_backward(lq.A, lq.B, c, lq.Q, q, lq.R, r, out=(F, H, Pt, S))
    Kt = -S
    # closed loop [x;1]_{k+1} = (F_x + F_u K_k) [x;1]_k
    np.matmul(F[:, :, n1:], Kt, out=Acl)
    Acl += F[:, :, :n1]
    Xt = np.empty((N + 1, n1))
    Xt[0, :nx] = x0
    Xt[0, nx] = 1.0
    xt = Xt[0]
    for k in range(N):
        xt = Acl[k] @ xt
        Xt[k + 1] = xt
    U = np.einsum("kij,kj->ki", Kt, Xt[:N])
    lam = np.einsum("kij,kj->ki", Pt[1:, :nx, :], Xt[1:])
    X = Xt[:, :nx].copy()
    X[0] = x0
    return X, U, lam


def dlqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: ``K = (R + B'PB)^-1 B'PA`` with P from the DARE.

    Cost ``sum x'Qx + u'Ru`` (the 1/2 does not matter), control law ``u = -K x``.
    Returns (K (nu, nx), P (nx, nx)). Raises ValueError on bad shapes / values or when
    the DARE has no stabilising solution.
    """
    A = _float_array("A", A)
    B = _float_array("B", B)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    nx = A.shape[0]
    if B.ndim != 2 or B.shape[0] != nx:
        raise ValueError(f"B: expected shape ({nx}, nu), got {B.shape}")
    nu = B.shape[1]
    Q = _float_array("Q", Q)
    R = _float_array("R", R)
    if Q.shape != (nx, nx):
        raise ValueError(f"Q: expected shape {(nx, nx)}, got {Q.shape}")
    if R.shape != (nu, nu):
        raise ValueError(f"R: expected shape {(nu, nu)}, got {R.shape}")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        _check_finite(name, M)
    Q = _check_sym_psd("Q", Q)
    R = _check_sym_psd("R", R)
    try:
        P = sla.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"A, B: the DARE has no stabilising solution ({exc})") from None
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


# --------------------------------------------------------------------------------------
# cached Riccati factorisation: the quadratic part once, an affine pass per solve
# --------------------------------------------------------------------------------------
@dataclass(eq=False)
class RiccatiFactor:
    """The part of the Riccati recursion of an equality-only LQ problem that depends on
    A, B, Q, R alone, kept so that new ``x0``, ``q``, ``r``, ``c`` cost one affine pass
    (two banded triangular solves and a few stage-wise products, O(N nx^2)) instead of a
    factorisation per stage (O(N nx^3)).

    Per stage k: ``P[k]`` (N+1, nx, nx) the cost-to-go Hessians (``P[0]`` unused, zero),
    ``K[k]`` the feedback gains (``u_k = K_k x_k + kff_k``), ``Acl[k] = A_k + B_k K_k``,
    ``Kg[k] = -(R_k + B_k'P_{k+1}B_k)^-1 B_k'`` and ``Kr[k] = -(R_k + B_k'P_{k+1}B_k)^-1``.
    The affine pass (``solve``) runs ``p_N = q_N``,
    ``p_k = q_k + K_k'r_k + Acl_k'(P_{k+1}c_k + p_{k+1})`` and
    ``kff_k = Kr_k r_k + Kg_k (P_{k+1}c_k + p_{k+1})``, then the closed-loop rollout; the
    costates are ``lambda_k = P_k x_k + p_k`` as in :func:`solve_riccati`, whose answer
    it reproduces to round-off.

    ``A, B, Q, R`` are the arrays it was computed from: :meth:`matches` tells whether an
    LQData has the same ones (same objects, or equal values), i.e. whether the factor is
    still valid for it. Arrays are treated as immutable, as everywhere in the suite.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K: np.ndarray
    Acl: np.ndarray
    Kg: np.ndarray
    Kr: np.ndarray

    def __post_init__(self) -> None:
        # row-vector forms for the batched pass (stage-major (stage, column, component))
        self._AclT = np.ascontiguousarray(np.swapaxes(self.Acl, 1, 2))
        self._KgT = np.ascontiguousarray(np.swapaxes(self.Kg, 1, 2))
        self._KT = np.ascontiguousarray(np.swapaxes(self.K, 1, 2))
        self._BT = np.ascontiguousarray(np.swapaxes(self.B, 1, 2))
        # The one-column pass solves its two recurrences as banded triangular systems
        # (LAPACK dtbtrs, one call each, 7x faster than a Python loop of mat-vecs at
        # N = 50): the rollout x_{k+1} - Acl_k x_k = e_k is L X = e with L unit lower
        # block-bidiagonal (block (k, k-1) = -Acl_k), and the backward pass
        # p_k - Acl_k' p_{k+1} = w_k is L' p = w with the same L. Band storage of L:
        # ab[i - j, j] = L[i, j], bandwidth 2 nx - 1.
        # Written through its C-ordered transpose: column (k-1) nx + j of ab holds -Acl_k[:, j]
        # in rows nx - j .. 2 nx - 1 - j, one slice per j for all k (0.07 ms at N = 50,
        # nx = 26; a fancy-index scatter per stage took 0.30 ms).
        N, nx = self.N, self.A.shape[-1]
        abT = np.zeros((N * nx, 2 * nx))
        cols = abT.reshape(N, nx, 2 * nx)  # [block, j, band row]
        for j in range(nx):  # self._AclT: [k, j, i]
            np.negative(self._AclT[1:, j, :], out=cols[:N - 1, j, nx - j:2 * nx - j])
        self._band = abT.T  # F-ordered (2 nx, N nx), as LAPACK takes it

    @property
    def N(self) -> int:
        """The horizon length (number of stages) the factor was computed for."""
        return self.K.shape[0]

    def matches(self, lq: "LQData") -> bool:
        """Whether ``lq`` has this factor's A, B, Q, R (so the factor solves it)."""
        for mine, theirs in ((self.A, lq.A), (self.B, lq.B), (self.Q, lq.Q), (self.R, lq.R)):
            if mine is not theirs and not (mine.shape == theirs.shape and np.array_equal(mine, theirs)):
                return False
        return True

    def solve(self, x0: ArrayLike, q: ArrayLike, r: ArrayLike, c: ArrayLike | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(X (N+1, nx), U (N, nu), lam (N, nx))`` as :func:`solve_riccati` returns them,
        for ``x0`` (nx,), ``q`` (N+1, nx), ``r`` (N, nu), ``c`` (N, nx) or None (zero)."""
        N, nx = self.N, self.A.shape[-1]
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (nx,):
            raise ValueError(f"x0: expected shape ({nx},), got {x0.shape}")
        q = np.asarray(q, dtype=float)
        r = np.asarray(r, dtype=float)
        if q.shape != (N + 1, nx):
            raise ValueError(f"q: expected shape {(N + 1, nx)}, got {q.shape}")
        if r.shape != (N, self.B.shape[-1]):
            raise ValueError(f"r: expected shape {(N, self.B.shape[-1])}, got {r.shape}")
        if c is not None:
            c = np.asarray(c, dtype=float)
            if c.shape != (N, nx):
                raise ValueError(f"c: expected shape {(N, nx)}, got {c.shape}")
        P1 = self.P[1:]
        # w_k = q_k + K_k'r_k + Acl_k'P_{k+1}c_k, f_k = Kr_k r_k + Kg_k P_{k+1}c_k
        rr = r[:, None, :]
        w = q[:N] + np.matmul(rr, self.K)[:, 0]
        f = np.matmul(rr, self.Kr)[:, 0]
        if c is not None:
            Pc = np.matmul(c[:, None, :], P1)
            w += np.matmul(Pc, self.Acl)[:, 0]
            f += np.matmul(Pc, self._KgT)[:, 0]
        rhs = np.empty((N, nx))
        rhs[:-1] = w[1:]
        rhs[-1] = q[N]
        p1, _ = dtbtrs(self._band, rhs.reshape(N * nx, 1), uplo="L", trans="T", diag="U")
        p1 = p1.reshape(N, nx)  # p_1..p_N
        kff = f + np.matmul(p1[:, None, :], self._KgT)[:, 0]
        e = np.matmul(kff[:, None, :], self._BT)[:, 0]
        if c is not None:
            e += c
        e[0] += self.Acl[0] @ x0
        xs, _ = dtbtrs(self._band, e.reshape(N * nx, 1), uplo="L", diag="U")
        X = np.empty((N + 1, nx))
        X[0] = x0
        X[1:] = xs.reshape(N, nx)
        U = np.matmul(X[:N, None, :], self._KT)[:, 0] + kff
        lam = np.matmul(X[1:, None, :], P1)[:, 0] + p1
        return X, U, lam

    def solve_batch(self, q: np.ndarray, r: np.ndarray, x0: np.ndarray | None = None,
                    c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """m problems at once, stage-major: ``q`` (N+1, m, nx), ``r`` (N, m, nu), ``x0``
        (m, nx) or None (zero), ``c`` (N, m, nx) or None (zero) -> ``X`` (N+1, m, nx),
        ``U`` (N, m, nu), ``lam`` (N, m, nx) (costates of x_1..x_N). No shape checks (the
        hot path of sensitivity computations); the recurrences are Python loops of
        (m, nx) x (nx, nx) products, cheaper than banded solves for many columns."""
        N = self.N
        P1, Acl, AclT = self.P[1:], self.Acl, self._AclT
        m, nx = q.shape[1], q.shape[2]
        # w_k = q_k + K_k'r_k + Acl_k'P_{k+1}c_k and f_k = Kr_k r_k + Kg_k P_{k+1}c_k, all k
        w = q[:N] + np.matmul(r, self.K)
        f = np.matmul(r, self.Kr)
        if c is not None:
            Pc = np.matmul(c, P1)
            w += np.matmul(Pc, Acl)
            f += np.matmul(Pc, self._KgT)
        p = np.empty((N + 1, m, nx))
        p[N] = q[N]
        pk = p[N]
        for k in range(N - 1, 0, -1):  # p_k = w_k + Acl_k' p_{k+1} (row form: p Acl)
            pk = np.matmul(pk, Acl[k], out=p[k])
            pk += w[k]
        kff = f + np.matmul(p[1:], self._KgT)
        e = np.matmul(kff, self._BT)
        if c is not None:
            e += c
        X = np.empty((N + 1, m, nx))
        if x0 is None:
            X[0] = 0.0
        else:
            X[0] = x0
        xk = X[0]
        for k in range(N):  # x_{k+1} = Acl_k x_k + B_k kff_k + c_k
            xk = np.matmul(xk, AclT[k], out=X[k + 1])
            xk += e[k]
        U = np.matmul(X[:N], self._KT)
        U += kff
        lam = np.matmul(X[1:], P1)
        lam += p[1:]
        return X, U, lam


def riccati_factor(lq: LQData) -> RiccatiFactor:
    """The :class:`RiccatiFactor` of ``lq``'s A, B, Q, R (its bounds, rows and linear
    terms play no part). Raises ValueError with the stage where ``R_k + B_k'P_{k+1}B_k``
    is not positive definite, or for move blocking (which couples the stages' inputs)."""
    if not isinstance(lq, LQData):
        raise ValueError(f"lq: expected an LQData, got {type(lq).__name__}")
    if lq.blocks is not None:
        raise ValueError("lq: move blocking is not supported by the Riccati factorisation")
    N, nx, nu = lq.N, lq.nx, lq.nu
    A, B, Q, R = lq.A, lq.B, lq.Q, lq.R
    P = np.zeros((N + 1, nx, nx))
    sols = np.empty((N, nu, 2 * nx + nu))  # -[K_k, Kg_k, Kr_k], negated after the loop
    P[N] = Q[N]
    rhs = np.zeros((nu, nx + nx + nu))
    rhs[:, 2 * nx:] = np.eye(nu)
    Pk = np.empty((nx, nx))
    AB = np.concatenate([A, B], axis=2)  # [A_k B_k]: A'PA, A'PB, B'PB from two products
    for k in range(N - 1, -1, -1):  # what the next stage needs; the rest after the loop
        H = AB[k].T @ (P[k + 1] @ AB[k])  # [[A'PA, A'PB], [B'PA, B'PB]] (five products took 1.6x)
        Quu = R[k] + H[nx:, nx:]
        Qux = H[nx:, :nx]
        L, info = dpotrf(Quu, lower=1, clean=0)
        if info != 0:
            if not np.isfinite(Quu).all():
                raise ValueError(f"lq: the Riccati recursion overflowed at stage k={k}")
            raise ValueError(f"lq: R_k + B_k'P_(k+1) B_k is not positive definite at stage k={k}")
        rhs[:, :nx] = Qux
        rhs[:, nx:2 * nx] = B[k].T
        sols[k], info = dpotrs(L, rhs, lower=1)
        if k:  # P_k = Q_k + A_k'P_{k+1}A_k + Qux'K_k, re-symmetrised (see solve_riccati)
            np.add(Q[k], H[:nx, :nx], out=Pk)
            Pk -= Qux.T @ sols[k, :, :nx]  # + Qux'K_k, K_k = -sol: the same bits
            np.add(Pk, Pk.T, out=P[k])
            P[k] *= 0.5
    K, Kg, Kr = -sols[:, :, :nx], -sols[:, :, nx:2 * nx], -sols[:, :, 2 * nx:]
    Kr = 0.5 * (Kr + np.swapaxes(Kr, 1, 2))
    Acl = A + np.matmul(B, K)
    return RiccatiFactor(A=A, B=B, Q=Q, R=R, P=P, K=K, Acl=Acl, Kg=Kg, Kr=Kr)
