r"""Two-player linear-quadratic leader-follower game: team optimum and incentive strategy.

Pure matrix mathematics (thesis chapter 6, sections 6.3-6.4, eqs. 6.2-6.44): no quadrotor
code here. The controller that plays this game on the payload system is
``problems/controllers/game.py``.

The game
--------
Dynamics, k = 0..N-1, x_0 given (A_k, B1_k, B2_k, c_k time-invariant or time-varying)::

    x_{k+1} = A_k x_k + B1_k u1_k + B2_k u2_k + c_k

Leader (player 1, u1) and follower (player 2, u2) costs (eqs. 6.5 and 6.26, with the terminal
weights the thesis' boundary conditions 6.10, 6.20, 6.29 carry, and optional input
references, zero in the thesis)::

    J_i = 1/2 sum_{k<N} [ |x_k - r^i_k|^2_{Q_i,k} + |u1_k - ub1_k|^2_{R_i1,k} + |u2_k - ub2_k|^2_{R_i2,k} ]
          + 1/2 |x_N - r^i_N|^2_{Q_i,N}

(the thesis writes R11, R12 for J1 and R21, R22 for J2: R_ij weighs player j's input in
player i's cost). Q_i PSD, R_ii and R12 positive definite, R21 PSD.

Team optimum (eqs. 6.11-6.24)
-----------------------------
Both players minimise J1: an LQ problem in the stacked input u = [u1; u2] with
B = [B1 B2], R = blkdiag(R11, R12). With the costate lambda1_k = S_k x_k - V_k (eq. 6.14)
the backward recursion is, in the numerically sound form (Cholesky of an (m1+m2) matrix
instead of the thesis' nx-by-nx inverse K_k^{-1} of eq. 6.16, equal by the
matrix-inversion lemma)::

    S_N = Q1_N,  V_N = Q1_N r1_N
    H_k = R + B'S_{k+1}B,   K_k = H_k^{-1} B'S_{k+1}A_k,
    u_k = -K_k x_k - H_k^{-1}[B'(S_{k+1}c_k - V_{k+1}) - R ub_k]
    S_k = Q1_k + A_k'S_{k+1}(A_k - B K_k)
    V_k = Q1_k r1_k + A_k'[V_{k+1} - S_{k+1}(c_k - B kff_k)]      (kff_k: the affine part of u_k)

and the thesis' gains are the row blocks (c = 0, ub = 0): F11 = K[u1 rows], F21 = K[u2 rows],
F12 = -(H^{-1}B')[u1 rows], F22 = -(H^{-1}B')[u2 rows], so that u1^t = -F11 x - F12 V_{k+1}
(eq. 6.21) and u2^t = -F21 x - F22 V_{k+1} (eq. 6.22). The forward pass gives x^t, u1^t, u2^t.

Incentive (eqs. 6.25-6.44), derived
-----------------------------------
The leader announces the affine strategy (eq. 6.25, plus a reaction term L_k used at the
last stage only, see I2)::

    u1_k = gamma_k(x_k, u2_k) = u1^t_k + P_k (x_k - x^t_k) + L_k (u2_k - u2^t_k) + U_k

(P_k: m1 x nx, our P_k is the thesis' P_k^T). The follower then solves an ordinary LQ problem
(:func:`follower_lq`): minimise J2 over u2 subject to
x_{k+1} = (A_k + B1_k P_k) x_k + (B2_k + B1_k L_k) u2_k + c_k + B1_k g_k, with
g_k = u1^t_k + U_k - P_k x^t_k - L_k u2^t_k, and u1 = gamma substituted into J2. It is convex
(Q2 + P'R21 P, R22 + L'R21 L) and strictly convex in u2 (R22 > 0), so u2 = u2^t is its unique
best reply if and only if the first-order conditions hold along the path x* that
(gamma, u2^t) produce. With mu_k = R21_k (u1*_k - ub1_k) + B1_k' lambda2_{k+1}, the
follower's marginal cost of the leader's action (the "gradient at the team point" of
Zheng, Basar & Cruz 1984)::

    lambda2_N = Q2_N (x*_N - r2_N)
    lambda2_k = Q2_k (x*_k - r2_k) + A_k' lambda2_{k+1} + P_k' mu_k                   k = 1..N-1
    (C_k)   0 = R22_k (u2^t_k - ub2_k) + B2_k' lambda2_{k+1} + L_k' mu_k              k = 0..N-1

Conditions imposed (the design; :func:`design_incentive`):

(I1) The path is the team path: x*_k = x^t_k, u1*_k = u1^t_k, so U_k = 0 (B1 has full column
     rank: B1 U_k = 0 forces U_k = 0) and the leader's realised cost is exactly the team
     optimum. P_0 = 0: x_0 is given, x_0 - x^t_0 = 0, P_0 never acts.
(I2) C_{N-1} by the reaction L_{N-1}. The follower's last move u2_{N-1} only moves x_N and no
     leader action depends on x_N, so no state feedback can reward or punish it: with
     L = 0, C_{N-1} reads B2'Q2_N (x_N - r2_N) = -R22 (u2^t - ub2), which holds only by
     accident. The leader's last action must see the follower's (Ho, Luh & Olsder 1982's
     incentive u1 = u1^t + L (u2 - u2^t)): L_{N-1}' mu_{N-1} = rho_N := -[R22 (u2^t - ub2) +
     B2' lambda2_N]_{N-1}, solvable whenever mu_{N-1} != 0. Among the solutions we take
     one with P_{N-1}' R21 L_{N-1} = 0 (with a'R21 L = 0 where P_{N-1}' = eta a', see I3), so
     the follower's problem has no state-input cross term and stays an LQData; it exists
     unless R21 is rank one along mu.
(I2') Alternatively (``last_stage="offset"``, the thesis' strategy class without L): an offset
     U_{N-1} with B2'Q2_N B1 U_{N-1} = rho_N (x*_N = x^t_N + B1 U_{N-1}: the leader departs
     from the team optimum at its last move). Exact only if B2'Q2_N B1 covers rho_N. For
     the payload system with chapter 6's weights it does not: in one step the leader's
     inputs cannot change the follower's marginal cost of its own yaw torque (that row of
     B2'Q2_N B1 is ~0), and the stage is reported infeasible (tested).
(I3) C_{k-1} by P_k, k = N-1 down to 1. P_k enters lambda2_k only through eta_k = P_k' mu_k,
     an arbitrary vector of R^nx when mu_k != 0. C_{k-1} is m2 linear equations on eta_k:
     B2_{k-1}' eta_k = rho_k := -R22 (u2^t_{k-1} - ub2) - B2_{k-1}'[Q2_k (x^t_k - r2_k) + A_k' lambda2_{k+1}].
     We take the minimum-norm eta_k = pinv(B2_{k-1}') rho_k and the minimum-Frobenius-norm
     P_k with P_k' mu_k = eta_k, the rank-one P_k = mu_k eta_k' / |mu_k|^2 (at k = N-1,
     P' = eta a' with a'mu = 1 chosen for I2). A stage with mu_k = 0 and rho_k != 0 has
     no incentive and is listed in ``Incentive.infeasible_stages``.

Then every C_k holds, so u2^t is the follower's unique best reply: the incentive works
(tests/problems/test_game.py solves the follower's QP with every backend). With P = L = U = 0
the follower's reply is its own optimum for the leader's open-loop u1^t, which differs from
u2^t whenever J2 differs from J1 (also tested).

The design depends on x_0 and the references (through the team path): it is a
representation of the team solution along that path (Basar & Olsder ch. 7; Zheng, Basar &
Cruz, IEEE SMC 1984: causal affine incentives from the gradients of the costs at the team
point). In receding horizon this costs nothing: the team solution is recomputed from the
current state at every step anyway, and only the first move is applied, where
u1_0 = u1^t_0 (P_0 never acts and L_0 = 0 for N >= 2): the leader commits first, the
follower replies.

Where the thesis' printed equations differ
------------------------------------------
Beyond the typos listed in docs/thesis_scenarios.md section 3.4 (K_k^{-1} of eq. 6.16 defined
as what is its inverse; F21 with B1' for B2' in eq. 6.23; B_{2k+1}; V/Y mix-ups in 6.37, ...):

* The sums of eqs. 6.3, 6.5, 6.26 stop at N-1 while eqs. 6.10, 6.20, 6.29 carry terminal
  weights; we keep terminal weights (default Q_N = Q) and both readings are covered (pass a
  zero terminal weight for the printed sums).
* The thesis asks the costate ansatz lambda2* = M_k x^t + Y_k (x* - x^t) - D_k (eq. 6.32) to
  hold *for all* x^t, which gives the matrix condition (6.35, first line)
  F21_k = R22^{-1} B2' M_{k+1} (A_k - B1 F11_k - B2 F21_k). It cannot be met in general:
  at k = N-1, M_N = Q2_N is fixed and the condition has no free variable (it holds only if
  R22^{-1}B2'Q2_N = R12^{-1}B2'Q1_N on the range of the closed loop; with chapter 6's weights
  it is violated, test ``test_thesis_condition_infeasible``); for k < N-1, M_{k+1} = Z + P'W
  makes it B2' P' W Phi = E, a linear map of rank <= m1 m2 (16) into a space of dimension
  m2 nx (104): generically unsolvable. Hence the state-independent P_k of eq. 6.44 do not
  exist; ours are path-dependent (above). Eq. 6.44 itself (M_k = Q2 - P R21 F11 +
  [A + B1 P^T]^T M_{k+1} Phi_k) is right: it is the linear part of the costate recursion
  above on the team path (lambda2_k = M_k x^t_k - D_k), which (I3) evaluates as a vector.
* U_k: with the leader's realised action required to be u1^t (x* = x^t), eq. 6.25 forces
  U_k = 0 (B1 has full column rank); the thesis' eq. 6.43 for U_k mixes a state term
  (x*_k - x^r_k) into an equation of constants. Ours: U_k = 0 (I1), and the last stage,
  which the thesis' class cannot reach (I2'), gets the reaction L_{N-1} (I2).
* The follower's reply (eqs. 6.31, 6.36) is not needed: it is whatever the follower's own
  LQ problem returns, which is what the tests and the controller compute.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from solvers.lq import LQData

__all__ = [
    "LQGame",
    "TeamSolution",
    "Incentive",
    "solve_team",
    "design_incentive",
    "no_incentive",
    "team_lq",
    "follower_lq",
    "best_response",
    "leader_actions",
    "team_kkt",
    "team_arrays",
    "follower_arrays",
    "follower_stationarity",
    "lq_recursion",
    "kkt_residuals",
]


# --------------------------------------------------------------------------------------
# data
# --------------------------------------------------------------------------------------
def _stack(name: str, val: Any, tail: tuple, n: int) -> np.ndarray:
    a = np.array(val, dtype=float)
    if a.shape == tail:
        a = np.ascontiguousarray(np.broadcast_to(a, (n,) + tail))
    elif a.shape != (n,) + tail:
        raise ValueError(f"{name}: expected shape {tail} or {(n,) + tail}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _sym(name: str, M: np.ndarray, definite: bool = False) -> np.ndarray:
    if np.max(np.abs(M - np.swapaxes(M, -1, -2)), initial=0.0) > 1e-9 * max(1.0, np.max(np.abs(M))):
        raise ValueError(f"{name}: not symmetric")
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    uniq = M[:1] if np.array_equal(M, np.broadcast_to(M[:1], M.shape)) else M
    lam = np.linalg.eigvalsh(uniq)
    if definite and lam.min() <= 0:
        raise ValueError(f"{name}: must be positive definite (smallest eigenvalue {lam.min():.3g})")
    if lam.min() < -1e-9 * max(1.0, np.abs(lam).max()):
        raise ValueError(f"{name}: must be positive semidefinite (smallest eigenvalue {lam.min():.3g})")
    return M


@dataclass(eq=False)
class LQGame:
    """A finite-horizon two-player LQ game (see the module docstring); build with :meth:`make`.

    Stored shapes: A (N, nx, nx), B1 (N, nx, m1), B2 (N, nx, m2), c (N, nx), Q1, Q2
    (N+1, nx, nx) (index N: terminal), R11 (N, m1, m1), R12 (N, m2, m2), R21 (N, m1, m1),
    R22 (N, m2, m2), r1, r2 (N+1, nx) state references of J1 and J2, ub1 (N, m1), ub2 (N, m2)
    input references (shared by both costs), x0 (nx,).
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    c: np.ndarray
    Q1: np.ndarray
    Q2: np.ndarray
    R11: np.ndarray
    R12: np.ndarray
    R21: np.ndarray
    R22: np.ndarray
    r1: np.ndarray
    r2: np.ndarray
    ub1: np.ndarray
    ub2: np.ndarray
    x0: np.ndarray

    @classmethod
    def make(cls, A, B1, B2, Q1, Q2, R11, R12, R21, R22, x0, *, N: int | None = None, c=None,
             Q1N=None, Q2N=None, x_ref=None, x_ref2=None, u1_ref=None, u2_ref=None) -> "LQGame":
        """Normalise: every argument time-invariant or one per stage (Q1, Q2 may have N+1
        stages, or N with Q1N/Q2N, or be constant with Q1N/Q2N defaulting to them).
        ``x_ref`` (nx,) / (N+1, nx) is J1's state reference and J2's unless ``x_ref2`` is
        given; ``u1_ref``, ``u2_ref`` are the input references of both costs (default 0)."""
        A = np.asarray(A, float)
        if N is None:
            for v in (A, B1, B2, R11):
                if np.ndim(v) == 3:
                    N = np.shape(v)[0]
                    break
            else:
                if x_ref is not None and np.ndim(x_ref) == 2:
                    N = np.shape(x_ref)[0] - 1
                else:
                    raise ValueError("N: cannot infer the horizon from time-invariant data; pass N=")
        N = int(N)
        if N < 1:
            raise ValueError(f"N: must be >= 1, got {N}")
        nx = A.shape[-1]
        m1, m2 = np.shape(B1)[-1], np.shape(B2)[-1]
        A = _stack("A", A, (nx, nx), N)
        B1 = _stack("B1", B1, (nx, m1), N)
        B2 = _stack("B2", B2, (nx, m2), N)
        c = np.zeros((N, nx)) if c is None else _stack("c", c, (nx,), N)

        def qstack(name, Q, QN):
            Q = np.asarray(Q, float)
            if Q.shape == (N + 1, nx, nx):
                out = Q.copy()
            elif Q.shape == (N, nx, nx):
                if QN is None:
                    raise ValueError(f"{name}: given for k < N only: pass {name}N=")
                out = np.concatenate([Q, np.zeros((1, nx, nx))])
            else:
                out = _stack(name, Q, (nx, nx), N + 1)
            if QN is not None:
                out[N] = np.asarray(QN, float)
            return _sym(name, _stack(name, out, (nx, nx), N + 1))

        Q1 = qstack("Q1", Q1, Q1N)
        Q2 = qstack("Q2", Q2, Q2N)
        R11 = _sym("R11", _stack("R11", R11, (m1, m1), N), definite=True)
        R12 = _sym("R12", _stack("R12", R12, (m2, m2), N), definite=True)
        R21 = _sym("R21", _stack("R21", R21, (m1, m1), N))
        R22 = _sym("R22", _stack("R22", R22, (m2, m2), N), definite=True)
        r1 = np.zeros((N + 1, nx)) if x_ref is None else _stack("x_ref", x_ref, (nx,), N + 1)
        r2 = r1.copy() if x_ref2 is None else _stack("x_ref2", x_ref2, (nx,), N + 1)
        ub1 = np.zeros((N, m1)) if u1_ref is None else _stack("u1_ref", u1_ref, (m1,), N)
        ub2 = np.zeros((N, m2)) if u2_ref is None else _stack("u2_ref", u2_ref, (m2,), N)
        x0 = np.array(x0, float)
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0: expected a finite vector of shape ({nx},), got {x0.shape}")
        return cls(A, B1, B2, c, Q1, Q2, R11, R12, R21, R22, r1, r2, ub1, ub2, x0)

    @property
    def N(self) -> int:
        return self.A.shape[0]

    @property
    def nx(self) -> int:
        return self.A.shape[-1]

    @property
    def m1(self) -> int:
        return self.B1.shape[-1]

    @property
    def m2(self) -> int:
        return self.B2.shape[-1]

    def replace(self, **fields) -> "LQGame":
        """A copy with some (already normalised) fields replaced, e.g. ``x0=`` or ``r1=``."""
        new = object.__new__(LQGame)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(fields)
        return new

    def rollout(self, U1, U2, x0=None) -> np.ndarray:
        X = np.empty((self.N + 1, self.nx))
        X[0] = self.x0 if x0 is None else x0
        for k in range(self.N):
            X[k + 1] = self.A[k] @ X[k] + self.B1[k] @ U1[k] + self.B2[k] @ U2[k] + self.c[k]
        return X

    def _cost(self, X, U1, U2, Q, r, Ra, Rb) -> float:
        e = np.asarray(X) - r
        d1, d2 = np.asarray(U1) - self.ub1, np.asarray(U2) - self.ub2
        return 0.5 * float(np.einsum("ki,kij,kj->", e, Q, e) + np.einsum("ki,kij,kj->", d1, Ra, d1)
                           + np.einsum("ki,kij,kj->", d2, Rb, d2))

    def cost1(self, X, U1, U2) -> float:
        """J1 (eq. 6.5, with the terminal term)."""
        return self._cost(X, U1, U2, self.Q1, self.r1, self.R11, self.R12)

    def cost2(self, X, U1, U2) -> float:
        """J2 (eq. 6.26, with the terminal term)."""
        return self._cost(X, U1, U2, self.Q2, self.r2, self.R21, self.R22)


# --------------------------------------------------------------------------------------
# the LQ recursion (team problem, follower's problem)
# --------------------------------------------------------------------------------------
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


def lq_recursion(A, B, c, Q, q, R, r, x0) -> LQSolution:
    """Backward Riccati recursion with affine terms, then the forward rollout (stacks only:
    A (N,nx,nx), B (N,nx,nu), c (N,nx), Q (N+1,nx,nx), q (N+1,nx), R (N,nu,nu), r (N,nu)).
    Raises ValueError when R + B'S B is not positive definite.

    The affine terms are folded into a homogeneous recursion on [x; 1] (value matrix
    Pt = [[S, s], [s', .]]), as in ``solvers.lq.solve_riccati``: per stage one product
    F'Pt F with F = [[A, c, B], [0, 1, 0]], one Cholesky factorisation of the input block
    R + B'S B (LAPACK potrf) and one triangular solve (potrs) for the gains [K, kff]."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    N, nx = A.shape[0], A.shape[-1]
    nu = B.shape[-1]
    n1 = nx + 1
    F = np.zeros((N, n1, n1 + nu))
    F[:, :nx, :nx], F[:, :nx, nx], F[:, :nx, n1:], F[:, nx, nx] = A, c, B, 1.0
    H = np.zeros((N, n1 + nu, n1 + nu))
    H[:, :nx, :nx], H[:, :nx, nx], H[:, nx, :nx] = Q[:N], q[:N], q[:N]
    H[:, n1:, n1:], H[:, n1:, nx], H[:, nx, n1:] = R, r, r
    Pt = np.zeros((N + 1, n1, n1))
    Pt[N, :nx, :nx], Pt[N, :nx, nx], Pt[N, nx, :nx] = Q[N], q[N], q[N]
    G = np.empty((N, nu, n1))  # u_k = -G_k [x_k; 1]
    for k in range(N - 1, -1, -1):
        Fk = F[k]
        M = Fk.T @ (Pt[k + 1] @ Fk)
        M += H[k]
        Mux = M[n1:, :n1]
        L, info = dpotrf(M[n1:, n1:], lower=1, clean=0)
        if info != 0:
            raise ValueError(f"R + B'S B is not positive definite at stage k={k}")
        G[k], info = dpotrs(L, Mux, lower=1)
        Pk = M[:n1, :n1] - Mux.T @ G[k]
        Pt[k] = 0.5 * (Pk + Pk.T)
    X = np.empty((N + 1, nx))
    U = np.empty((N, nu))
    X[0] = x0
    for k in range(N):
        U[k] = -G[k, :, :nx] @ X[k] - G[k, :, nx]
        X[k + 1] = A[k] @ X[k] + B[k] @ U[k] + c[k]
    S, s = Pt[:, :nx, :nx], Pt[:, :nx, nx]
    lam = np.einsum("kij,kj->ki", S, X) + s
    return LQSolution(X, U, lam, S, s, G[:, :, :nx], G[:, :, nx], B, np.asarray(R, float))


def kkt_residuals(A, B, c, Q, q, R, r, x0, X, U, lam) -> tuple[float, float, float]:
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


# --------------------------------------------------------------------------------------
# team optimum
# --------------------------------------------------------------------------------------
@dataclass
class TeamSolution:
    """Team-optimal trajectory and the recursion behind it (thesis notation as properties)."""

    game: LQGame
    X: np.ndarray  # x^t (N+1, nx)
    U1: np.ndarray  # u1^t (N, m1)
    U2: np.ndarray  # u2^t (N, m2)
    lq: LQSolution | None  # stacked-input recursion: S, s = -V, K, ... (None: from a QP)

    @property
    def S(self) -> np.ndarray:
        """S_k of eq. 6.14 (N+1, nx, nx)."""
        return self.lq.S

    @property
    def V(self) -> np.ndarray:
        """V_k of eq. 6.14 (N+1, nx): lambda1_k = S_k x_k - V_k."""
        return -self.lq.s

    @property
    def lam1(self) -> np.ndarray:
        """The leader's costate along the team path (N+1, nx)."""
        return self.lq.lam

    @property
    def F11(self) -> np.ndarray:
        return self.lq.K[:, : self.game.m1]

    @property
    def F21(self) -> np.ndarray:
        return self.lq.K[:, self.game.m1:]

    @property
    def F12(self) -> np.ndarray:
        return -self.lq.HinvBt()[:, : self.game.m1]

    @property
    def F22(self) -> np.ndarray:
        return -self.lq.HinvBt()[:, self.game.m1:]

    @property
    def cost1(self) -> float:
        return self.game.cost1(self.X, self.U1, self.U2)


def team_arrays(g: LQGame):
    """(A, B, c, Q, q, R, r, const) of the team problem in the stacked input [u1; u2]."""
    B = np.concatenate([g.B1, g.B2], axis=2)
    R = np.zeros((g.N, g.m1 + g.m2, g.m1 + g.m2))
    R[:, : g.m1, : g.m1], R[:, g.m1:, g.m1:] = g.R11, g.R12
    ub = np.concatenate([g.ub1, g.ub2], axis=1)
    q = -np.einsum("kij,kj->ki", g.Q1, g.r1)
    r = -np.einsum("kij,kj->ki", R, ub)
    const = 0.5 * float(np.einsum("ki,kij,kj->", g.r1, g.Q1, g.r1) + np.einsum("ki,kij,kj->", ub, R, ub))
    return g.A, B, g.c, g.Q1, q, R, r, const


def solve_team(game: LQGame) -> TeamSolution:
    """Team optimum (both inputs minimise J1) by the backward recursion and a forward pass."""
    A, B, c, Q, q, R, r, _ = team_arrays(game)
    sol = lq_recursion(A, B, c, Q, q, R, r, game.x0)
    return TeamSolution(game, sol.X, sol.U[:, : game.m1], sol.U[:, game.m1:], sol)


def team_kkt(team: TeamSolution) -> tuple[float, float, float]:
    """(primal residual, dual residual, duality gap) of the team solution on its sparse QP."""
    g = team.game
    A, B, c, Q, q, R, r, _ = team_arrays(g)
    return kkt_residuals(A, B, c, Q, q, R, r, g.x0, team.X, team.lq.U, team.lq.lam)


def team_lq(game: LQGame) -> LQData:
    """The team problem as an LQ problem in the stacked input [u1; u2] (``lq.cost`` = J1).

    ``team_lq(g).compile("sparse").problem()`` is the team QP any QP backend takes; the
    ``riccati`` backend takes the LQData itself."""
    A, B, c, Q, q, R, r, const = team_arrays(game)
    return LQData(A=A, B=B, c=c, Q=Q, q=q, R=R, r=r, x0=game.x0, const=const)


# --------------------------------------------------------------------------------------
# incentive
# --------------------------------------------------------------------------------------
@dataclass
class Incentive:
    """The leader's incentive strategy, in the thesis' form (eq. 6.25 plus the last-stage
    reaction L)::

        u1_k = u1^t_k + P_k (x_k - x^t_k) + L_k (u2_k - u2^t_k) + U_k

    and as the affine law ``u1_k = P_k x_k + L_k u2_k + g_k`` (``__call__``), with the path
    it induces when the follower replies u2^t."""

    P: np.ndarray  # (N, m1, nx) state feedback (P_0 = 0)
    L: np.ndarray  # (N, m1, m2) reaction to the follower's current action (nonzero at most at N-1)
    U: np.ndarray  # (N, m1) offsets (nonzero at most at N-1, last_stage="offset")
    g: np.ndarray  # (N, m1) affine part: u1^t + U - P x^t - L u2^t
    X: np.ndarray  # x* (N+1, nx): the team path (x*_N = x^t_N + B1 U_{N-1})
    U1: np.ndarray  # u1* (N, m1): the leader's realised actions
    lam2: np.ndarray  # the follower's costate along x* (N+1, nx; row 0 unused)
    residual: float  # max_k |C_k| relative to the size of its terms: ~1e-16 when it works
    leader_cost_loss: float  # J1(x*, u1*, u2^t) - J1(team): 0 unless last_stage="offset"
    last_stage: str = "reaction"
    infeasible_stages: list[int] = field(default_factory=list)

    def __call__(self, k: int, x: np.ndarray, u2: np.ndarray) -> np.ndarray:
        """The leader's action at stage k for state x and follower action u2."""
        return self.P[k] @ x + self.L[k] @ u2 + self.g[k]


def _follower_lam(game: LQGame, P, U1, X) -> np.ndarray:
    """The follower's costate along the path X with the leader's realised actions U1 and
    state gain P (row 0 is NaN: x_0 is given, there is no condition at k = 0)."""
    g, N = game, game.N
    a = np.einsum("kij,kj->ki", g.R21, np.asarray(U1) - g.ub1)  # R21 (u1 - ub1)
    e = np.einsum("kij,kj->ki", g.Q2, np.asarray(X) - g.r2)  # Q2 (x - r2)
    lam = np.empty((N + 1, g.nx))
    lam[N] = e[N]
    for k in range(N - 1, 0, -1):
        mu = a[k] + lam[k + 1] @ g.B1[k]
        lam[k] = e[k] + lam[k + 1] @ g.A[k] + mu @ P[k]
    lam[0] = np.nan
    return lam


def follower_stationarity(game: LQGame, P, L, U1, X, U2) -> np.ndarray:
    """C_k, (N, m2): the gradient of the follower's cost in u2_k at (X, U2) when the leader
    plays the affine law with gains P, L and realised actions U1 (zero: U2 is the best reply)."""
    lam = _follower_lam(game, P, U1, X)
    mu = (np.einsum("kij,kj->ki", game.R21, np.asarray(U1) - game.ub1)
          + np.einsum("kji,kj->ki", game.B1, lam[1:]))
    return (np.einsum("kij,kj->ki", game.R22, np.asarray(U2) - game.ub2)
            + np.einsum("kji,kj->ki", game.B2, lam[1:]) + np.einsum("kji,kj->ki", L, mu))


def _finish(game, team, P, L, U, X, U1, infeasible, last_stage) -> Incentive:
    gvec = U1 - np.einsum("kij,kj->ki", P, X[:-1]) - np.einsum("kij,kj->ki", L, team.U2)
    lam = _follower_lam(game, P, U1, X)
    C = follower_stationarity(game, P, L, U1, X, team.U2)
    scale = max(float(np.max(np.abs(np.einsum("kij,kj->ki", game.R22, team.U2 - game.ub2)))),
                float(np.max(np.abs(np.einsum("kji,kj->ki", game.B2, lam[1:])))), 1e-300)
    res = float(np.max(np.abs(C))) / scale
    loss = game.cost1(X, U1, team.U2) - team.cost1
    return Incentive(P, L, U, gvec, X, U1, lam, res, loss, last_stage, infeasible)


def _last_stage_gains(mu, eta, rho, R21):
    """Direction a (P_{N-1} = a eta', a'mu = 1) and reaction L (L'mu = rho) with a'R21 L = 0,
    so that the follower's last stage has no state-input cross term P'R21 L (condition I2)."""
    mm = float(mu @ mu)
    a = mu / mm  # the minimum-norm direction
    if not np.any(eta) or not np.any(rho):
        return a, np.outer(mu, rho) / mm
    # L' [mu, R21 a] = [rho, 0]; if R21 a is parallel to mu, tilt a within {a : a'mu = 1}
    complement = np.linalg.svd(mu[None, :])[2][1:]  # orthonormal basis of mu's complement
    for v in [None, *complement]:
        aa = a if v is None else a + v / np.sqrt(mm)
        w = R21 @ aa
        if not np.any(w):  # no cross term whatever L is
            return aa, np.outer(mu, rho) / mm
        W = np.stack([mu, w], axis=1)  # (m1, 2)
        if np.linalg.svd(W / np.linalg.norm(W, axis=0), compute_uv=False)[-1] < 1e-6:
            continue  # R21 a (nearly) parallel to mu
        Lt = np.stack([rho, np.zeros_like(rho)], axis=1) @ np.linalg.pinv(W)  # (m2, m1)
        return aa, Lt.T
    raise ValueError("no cross-term-free last stage: R21 is rank one along mu")


def design_incentive(game: LQGame, team: TeamSolution | None = None, *,
                     last_stage: str = "reaction") -> Incentive:
    """P_k, L_k, U_k such that the follower's best reply to the leader's strategy is u2^t
    (conditions I1-I3 of the module docstring). ``last_stage``: "reaction" (I2, default:
    the leader's last action reacts to the follower's last action, exact whenever mu_{N-1} != 0)
    or "offset" (I2', the thesis' strategy class: an offset U_{N-1}, exact only when
    B2'Q2_N B1 covers the last-stage condition; stages where it cannot are listed in
    ``infeasible_stages``). ``residual`` is the largest first-order condition of the follower
    left violated, relative to the size of its terms."""
    if last_stage not in ("reaction", "offset"):
        raise ValueError(f"last_stage must be 'reaction' or 'offset', got {last_stage!r}")
    g = game
    team = solve_team(g) if team is None else team
    N, nx, m1, m2 = g.N, g.nx, g.m1, g.m2
    X = team.X.copy()
    U1 = team.U1.copy()
    P = np.zeros((N, m1, nx))
    L = np.zeros((N, m1, m2))
    U = np.zeros((N, m1))
    infeasible: list[int] = []
    u2t = team.U2
    k = N - 1
    rho_last = -(g.R22[k] @ (u2t[k] - g.ub2[k]) + g.B2[k].T @ g.Q2[N] @ (X[N] - g.r2[N]))
    if last_stage == "offset":  # (I2') B2'Q2_N B1 U = rho
        M = g.B2[k].T @ g.Q2[N] @ g.B1[k]
        U[k] = np.linalg.lstsq(M, rho_last, rcond=None)[0]
        if np.max(np.abs(M @ U[k] - rho_last)) > 1e-9 * max(1e-300, np.max(np.abs(rho_last))):
            infeasible.append(k)
        U1[k] += U[k]
        X[N] += g.B1[k] @ U[k]
    lam = g.Q2[N] @ (X[N] - g.r2[N])
    mu_last = g.R21[k] @ (U1[k] - g.ub1[k]) + g.B1[k].T @ lam
    if last_stage == "reaction" and N == 1:
        if mu_last @ mu_last > 0:
            L[0] = np.outer(mu_last, rho_last) / (mu_last @ mu_last)
        elif np.any(rho_last):
            infeasible.append(0)
    # (I3) P_k fixes C_{k-1}, k = N-1 .. 1; the stage terms vectorised first
    a = np.einsum("kij,kj->ki", g.R21, U1 - g.ub1)  # R21 (u1* - ub1)
    e = np.einsum("kij,kj->ki", g.Q2, X - g.r2)  # Q2 (x* - r2)
    d = np.einsum("kij,kj->ki", g.R22, u2t - g.ub2)  # R22 (u2^t - ub2)
    Wp = g.B2 @ np.linalg.inv(np.swapaxes(g.B2, 1, 2) @ g.B2)  # B2 (B2'B2)^-1: pinv(B2')
    for k in range(N - 1, 0, -1):
        mu = a[k] + lam @ g.B1[k]
        lam_bar = e[k] + lam @ g.A[k]
        rho = -(d[k - 1] + lam_bar @ g.B2[k - 1])
        eta = Wp[k - 1] @ rho  # the minimum-norm solution of B2' eta = rho
        mm = float(mu @ mu)
        if not mm > 0:
            if np.any(eta):
                infeasible.append(k - 1)
            if k == N - 1 and last_stage == "reaction" and np.any(rho_last):
                infeasible.append(k)
            lam = lam_bar
            continue
        if k == N - 1 and last_stage == "reaction":
            adir, L[k] = _last_stage_gains(mu, eta, rho_last, g.R21[k])
            P[k] = np.outer(adir, eta)  # P' = eta a', a'mu = 1
        else:
            P[k] = np.outer(mu, eta) / mm  # minimum-Frobenius-norm P with P' mu = eta
        lam = lam_bar + eta  # P' mu = eta
    return _finish(g, team, P, L, U, X, U1, sorted(set(infeasible)), last_stage)


def no_incentive(game: LQGame, team: TeamSolution | None = None) -> Incentive:
    """P = 0, L = 0, U = 0: the leader announces its team actions open loop."""
    team = solve_team(game) if team is None else team
    N, m1 = game.N, game.m1
    return _finish(game, team, np.zeros((N, m1, game.nx)), np.zeros((N, m1, game.m2)),
                   np.zeros((N, m1)), team.X.copy(), team.U1.copy(), [], "none")


# --------------------------------------------------------------------------------------
# the follower's problem
# --------------------------------------------------------------------------------------
def _strategy(strategy):
    if isinstance(strategy, Incentive):
        return strategy.P, strategy.L, strategy.g
    P, L, g = strategy
    return np.asarray(P, float), np.asarray(L, float), np.asarray(g, float)


def follower_arrays(game: LQGame, strategy):
    """(A, B, c, Q, q, R, r, const) of the follower's problem given the leader's law."""
    g = game
    P, L, gv = _strategy(strategy)
    N = g.N
    PtR = np.einsum("kji,kjl->kil", P, g.R21)  # P'R21 (N, nx, m1)
    cross = PtR @ L  # (N, nx, m2)
    # relative to the size of the terms summed (round-off): measured on t6.1-eight at step 58
    # with single-threaded BLAS, |P'R21 L| = 1.2e-9 for terms of 7.9e4 (1.6e-14 relative)
    size = np.einsum("kji,kjl->kil", np.abs(P), np.abs(g.R21)) @ np.abs(L)
    if np.any(np.abs(cross) > 1e-9 * np.maximum(size, max(1.0, np.max(np.abs(g.R22))))):
        raise ValueError("the leader's law has a state-input cross term P'R21 L in J2, "
                         "which LQData cannot hold; design_incentive never produces one")
    A = g.A + g.B1 @ P
    B = g.B2 + g.B1 @ L
    c = g.c + np.einsum("kij,kj->ki", g.B1, gv)
    Q = g.Q2.copy()
    Q[:N] += PtR @ P
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    LtR = np.einsum("kji,kjl->kil", L, g.R21)  # L'R21 (N, m2, m1)
    R = g.R22 + LtR @ L
    R = 0.5 * (R + np.swapaxes(R, -1, -2))
    d = gv - g.ub1
    q = -np.einsum("kij,kj->ki", g.Q2, g.r2)
    q[:N] += np.einsum("kij,kj->ki", PtR, d)
    r = -np.einsum("kij,kj->ki", g.R22, g.ub2) + np.einsum("kij,kj->ki", LtR, d)
    const = 0.5 * float(np.einsum("ki,kij,kj->", g.r2, g.Q2, g.r2) + np.einsum("ki,kij,kj->", d, g.R21, d)
                        + np.einsum("ki,kij,kj->", g.ub2, g.R22, g.ub2))
    return A, B, c, Q, q, R, r, const


def follower_lq(game: LQGame, strategy) -> LQData:
    """The follower's problem as an LQ problem in u2: minimise J2 with the leader's affine
    law u1_k = P_k x_k + L_k u2_k + g_k (an :class:`Incentive` or a tuple (P, L, g))
    substituted into the dynamics (A_k + B1_k P_k, B2_k + B1_k L_k, c_k + B1_k g_k) and into
    J2 (Q2 + P'R21 P, R22 + L'R21 L, linear terms from g). ``lq.cost(X, U2)`` equals
    ``game.cost2(X, U1, U2)`` with U1 the leader's law; ``compile("sparse").problem()`` is
    its QP, and the ``riccati`` backend takes the LQData itself."""
    A, B, c, Q, q, R, r, const = follower_arrays(game, strategy)
    return LQData(A=A, B=B, c=c, Q=Q, q=q, R=R, r=r, x0=game.x0, const=const)


def leader_actions(strategy, X, U2) -> np.ndarray:
    """The leader's actions (N, m1) of its affine law along (X, U2)."""
    P, L, g = _strategy(strategy)
    return np.einsum("kij,kj->ki", P, np.asarray(X)[:-1]) + np.einsum("kij,kj->ki", L, U2) + g


def best_response(game: LQGame, strategy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The follower's best reply to the leader's law, by the recursion: (X, U1, U2)."""
    A, B, c, Q, q, R, r, _ = follower_arrays(game, strategy)
    sol = lq_recursion(A, B, c, Q, q, R, r, game.x0)
    return sol.X, leader_actions(strategy, sol.X, sol.U), sol.U
