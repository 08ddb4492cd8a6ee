"""The leader's incentive strategy :class:`Incentive` and its design
(:func:`design_incentive`, conditions I1-I3 of docs/game.md; :func:`no_incentive`), with the
follower's first-order conditions it imposes (:func:`follower_stationarity`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .problem import LQGame
from .team import TeamSolution, solve_team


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


def follower_stationarity(game: LQGame, P: np.ndarray, L: np.ndarray, U1: np.ndarray, X: np.ndarray,
                          U2: np.ndarray) -> np.ndarray:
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
    (conditions I1-I3 of docs/game.md). ``last_stage``: "reaction" (I2, default:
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
