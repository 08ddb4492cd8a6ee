"""The follower's problem given the leader's affine law: its LQ form
(:func:`follower_arrays`, :func:`follower_lq`), its best reply (:func:`best_response`) and
the leader's realised actions (:func:`leader_actions`).
"""
from __future__ import annotations

import numpy as np

from ..data import LQData
from .incentive import Incentive
from .problem import LQGame
from .recursion import lq_recursion


def _strategy(strategy):
    if isinstance(strategy, Incentive):
        return strategy.P, strategy.L, strategy.g
    P, L, g = strategy
    return np.asarray(P, float), np.asarray(L, float), np.asarray(g, float)


def follower_arrays(game: LQGame, strategy: Incentive | tuple[np.ndarray, np.ndarray, np.ndarray]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                               np.ndarray, np.ndarray, np.ndarray, float]:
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


def follower_lq(game: LQGame, strategy: Incentive | tuple[np.ndarray, np.ndarray, np.ndarray]) -> LQData:
    """The follower's problem as an LQ problem in u2: minimise J2 with the leader's affine
    law u1_k = P_k x_k + L_k u2_k + g_k (an :class:`Incentive` or a tuple (P, L, g))
    substituted into the dynamics (A_k + B1_k P_k, B2_k + B1_k L_k, c_k + B1_k g_k) and into
    J2 (Q2 + P'R21 P, R22 + L'R21 L, linear terms from g). ``lq.cost(X, U2)`` equals
    ``game.cost2(X, U1, U2)`` with U1 the leader's law; ``compile("sparse").problem()`` is
    its QP, and the ``riccati`` backend takes the LQData itself."""
    A, B, c, Q, q, R, r, const = follower_arrays(game, strategy)
    return LQData(A=A, B=B, c=c, Q=Q, q=q, R=R, r=r, x0=game.x0, const=const)


def leader_actions(strategy: Incentive | tuple[np.ndarray, np.ndarray, np.ndarray], X: np.ndarray,
                   U2: np.ndarray) -> np.ndarray:
    """The leader's actions (N, m1) of its affine law along (X, U2)."""
    P, L, g = _strategy(strategy)
    return np.einsum("kij,kj->ki", P, np.asarray(X)[:-1]) + np.einsum("kij,kj->ki", L, U2) + g


def best_response(game: LQGame, strategy: Incentive | tuple[np.ndarray, np.ndarray, np.ndarray]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The follower's best reply to the leader's law, by the recursion: (X, U1, U2)."""
    A, B, c, Q, q, R, r, _ = follower_arrays(game, strategy)
    sol = lq_recursion(A, B, c, Q, q, R, r, game.x0)
    return sol.X, leader_actions(strategy, sol.X, sol.U), sol.U
