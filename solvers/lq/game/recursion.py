"""The affine LQ recursion that solves the team and the follower's problems
(:func:`lq_recursion`, :class:`LQSolution`) and the sparse-QP residuals of its answer
(:func:`kkt_residuals`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..riccati import riccati_backward


@dataclass
class LQSolution:
    """Solution of ``min sum 1/2 x'Qx + q'x + 1/2 u'Ru + r'u + 1/2 x_N'Q_N x_N + q_N'x_N``
    s.t. ``x+ = A x + B u + c``: trajectory, value ``1/2 x'S x + s'x`` (costate
    ``lam_k = S_k x_k + s_k``), policy ``u_k = -K_k x_k - kff_k``; ``B`` and ``R`` kept for
    :meth:`HinvBt`."""

    X: np.ndarray
    U: np.ndarray
    lam: np.ndarray  # (N+1, nx)
    S: np.ndarray  # (N+1, nx, nx)
    s: np.ndarray  # (N+1, nx)
    K: np.ndarray  # (N, nu, nx)
    kff: np.ndarray  # (N, nu)
    B: np.ndarray  # (N, nx, nu)
    R: np.ndarray | None = None  # (N, nu, nu)

    def HinvBt(self) -> np.ndarray:
        """(R + B'S_{k+1}B)^{-1} B' per stage (N, nu, nx): the thesis' F12, F22 blocks."""
        H = self.R + np.einsum("kji,kjl,klm->kim", self.B, self.S[1:], self.B)
        return np.linalg.solve(H, np.swapaxes(self.B, 1, 2))


def lq_recursion(A: np.ndarray, B: np.ndarray, c: np.ndarray, Q: np.ndarray, q: np.ndarray, R: np.ndarray,
                 r: np.ndarray, x0: np.ndarray) -> LQSolution:
    """Backward Riccati recursion with affine terms, then the forward rollout (stacks only:
    A (N,nx,nx), B (N,nx,nu), c (N,nx), Q (N+1,nx,nx), q (N+1,nx), R (N,nu,nu), r (N,nu)).
    Raises ValueError when R + B'S B is not positive definite.

    The backward pass is :func:`solvers.lq.riccati.riccati_backward` (the homogeneous
    recursion on [x; 1] of ``solve_riccati``, value matrix Pt = [[S, s], [s', .]], here
    down to k = 0); the rollout applies ``u_k = -K_k x_k - kff_k`` stage by stage."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    N, nx = A.shape[0], A.shape[-1]
    nu = B.shape[-1]
    _, Pt, G = riccati_backward(A, B, c, Q, q, R, r, first_value=True)  # u_k = -G_k [x_k; 1]
    X = np.empty((N + 1, nx))
    U = np.empty((N, nu))
    X[0] = x0
    for k in range(N):
        U[k] = -G[k, :, :nx] @ X[k] - G[k, :, nx]
        X[k + 1] = A[k] @ X[k] + B[k] @ U[k] + c[k]
    S, s = Pt[:, :nx, :nx], Pt[:, :nx, nx]
    lam = np.einsum("kij,kj->ki", S, X) + s
    return LQSolution(X, U, lam, S, s, G[:, :, :nx], G[:, :, nx], B, np.asarray(R, float))


def kkt_residuals(A: np.ndarray, B: np.ndarray, c: np.ndarray, Q: np.ndarray, q: np.ndarray, R: np.ndarray,
                  r: np.ndarray, x0: np.ndarray, X: np.ndarray, U: np.ndarray,
                  lam: np.ndarray) -> tuple[float, float, float]:
    """qpsolvers' primal residual, dual residual and duality gap of (X, U, lam) on the
    sparse QP form of :mod:`solvers.lq` (z = [u0, x1, u1, ..., xN], y = -lam_{1..N}),
    without assembling it. Same numbers as ``solvers.metrics.fill_accuracy`` on that QP."""
    N = A.shape[0]
    Xn = X[1:]
    pred = np.einsum("kij,kj->ki", A, X[:-1]) + np.einsum("kij,kj->ki", B, U) + c
    primal = float(np.max(np.abs(Xn - pred)))
    L = lam[1:]  # lambda_{k+1}, k = 0..N-1
    gu = np.einsum("kij,kj->ki", R, U) + r + np.einsum("kji,kj->ki", B, L)
    gx = np.einsum("kij,kj->ki", Q[1:], Xn) + q[1:] - L
    gx[:-1] += np.einsum("kji,kj->ki", A[1:], L[1:])
    dual = float(max(np.max(np.abs(gu)), np.max(np.abs(gx))))
    # |z'Pz + q'z + b'y| with b_0 = c_0 + A_0 x0, b_k = c_k, y = -lam
    zPz = np.einsum("ki,kij,kj->", Xn, Q[1:], Xn) + np.einsum("ki,kij,kj->", U, R, U)
    qz = np.einsum("ki,ki->", q[1:], Xn) + np.einsum("ki,ki->", r, U)
    by = -np.einsum("ki,ki->", c, L) - (A[0] @ x0) @ L[0]
    return primal, dual, float(abs(zPz + qz + by))
