"""Two-player linear-quadratic leader-follower game: team optimum and incentive strategy.

Pure matrix mathematics (thesis chapter 6, sections 6.3-6.4, eqs. 6.2-6.44) on the LQ
machinery of :mod:`solvers.lq`: no quadrotor code here. The controller that plays this game
on the payload system is ``problems/controllers/game.py``.

The game, the team recursion, the incentive's derivation (conditions I1-I3 that
:func:`design_incentive` imposes) and where the thesis' printed equations differ are in the
design note ``docs/game.md``. The team and the follower's problems are ordinary LQ problems
(:func:`team_lq`, :func:`follower_lq`); :func:`lq_recursion` solves them with the backward
pass of :func:`solvers.lq.riccati.riccati_backward` (the one of ``solve_riccati``).

Modules: :mod:`.problem` (:class:`LQGame`), :mod:`.recursion` (:func:`lq_recursion`,
:func:`kkt_residuals`), :mod:`.team` (the team optimum), :mod:`.incentive` (the leader's
incentive and its design), :mod:`.follower` (the follower's problem and best reply).
"""
from __future__ import annotations

from .follower import _strategy, best_response, follower_arrays, follower_lq, leader_actions
from .incentive import (
    Incentive,
    _finish,
    _follower_lam,
    _last_stage_gains,
    design_incentive,
    follower_stationarity,
    no_incentive,
)
from .problem import LQGame, _stack, _sym
from .recursion import LQSolution, kkt_residuals, lq_recursion
from .team import TeamSolution, solve_team, team_arrays, team_kkt, team_lq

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

