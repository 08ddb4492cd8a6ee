"""The team optimum: both players minimise the leader's cost J1 (:func:`solve_team`,
:class:`TeamSolution`; the team problem as an LQ problem, :func:`team_lq`; thesis eqs.
6.11-6.24).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data import LQData
from .problem import LQGame
from .recursion import LQSolution, kkt_residuals, lq_recursion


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
        """State gain of u1^t = -F11 x - F12 V_{k+1} (eq. 6.21), (N, m1, nx)."""
        return self.lq.K[:, : self.game.m1]

    @property
    def F21(self) -> np.ndarray:
        """State gain of u2^t = -F21 x - F22 V_{k+1} (eq. 6.22), (N, m2, nx)."""
        return self.lq.K[:, self.game.m1:]

    @property
    def F12(self) -> np.ndarray:
        """Gain of u1^t on V_{k+1} (eq. 6.21), (N, m1, nx)."""
        return -self.lq.HinvBt()[:, : self.game.m1]

    @property
    def F22(self) -> np.ndarray:
        """Gain of u2^t on V_{k+1} (eq. 6.22), (N, m2, nx)."""
        return -self.lq.HinvBt()[:, self.game.m1:]

    @property
    def cost1(self) -> float:
        """The leader's cost J1 of the team path."""
        return self.game.cost1(self.X, self.U1, self.U2)


def team_arrays(g: LQGame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                     np.ndarray, np.ndarray, np.ndarray, float]:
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
