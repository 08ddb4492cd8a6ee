"""The named QP problem classes (``problem_classes``) that the micro-benchmarks time on every
backend and that ``cablebench export`` adds to a qpbenchmark test set, with their builders."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from bench.suites.builders import MPC_LMPC_SCENARIO
from bench.suites.contract import controllers, n_quads, representative, scenarios, supports

if TYPE_CHECKING:
    from problems.scenarios import ScenarioInstance
    from solvers.lq import LQData


def lq_tracking(inst: "ScenarioInstance", *, horizon: int = 20, k: int = 0, x0: "np.ndarray | None" = None,
                rotor_limits: bool = True, state_bounds: bool = True, soft: bool = True) -> "LQData":
    """The constrained LQ tracking problem of a built scenario at step k from state x0, as an
    LQData: ``problems.lq_tracking.LQTracking``, the LMPC's problem (exact ZOH linearisation
    about the trim, the scenario's Q, R, Qf, the reference window from step k, rotor rows
    lo <= G u <= hi, the scenario's state bounds with exact-penalty slacks when ``soft``)."""
    from problems.lq_tracking import LQTracking

    x0 = inst.x0 if x0 is None else np.asarray(x0, float)
    return LQTracking(inst, N=horizon, input_limits=rotor_limits, state_bounds=state_bounds,
                      soft=soft).lq_at(k, x0)


def _game_controller(inst, horizon: int | None):
    from problems.controllers import make_controller

    return make_controller("game", inst, horizon=horizon)  # its own recursions: no session


def game_team(inst: "ScenarioInstance", *, horizon: int | None = None, k: int = 0,
              x0: "np.ndarray | None" = None) -> "LQData":
    """The game's team QP at step k (``solvers.lq.game.team_lq``): both players minimise the
    leader's cost J1 over the stacked input [u1; u2], unconstrained, in deviation coordinates
    about the trim (what the "game" controller solves first every step), over ``horizon``
    steps (None: the scenario's)."""
    from solvers.lq import game as G

    ctl = _game_controller(inst, horizon)
    return G.team_lq(ctl.game_at(k, inst.x0 if x0 is None else np.asarray(x0, float)))


def game_follower(inst: "ScenarioInstance", *, horizon: int | None = None, k: int = 0,
                  x0: "np.ndarray | None" = None) -> "LQData":
    """The follower's QP at step k (``solvers.lq.game.follower_lq``): minimise J2 over u2 with the
    leader's incentive strategy (designed on the team optimum) substituted into the dynamics and
    into J2 (what the "game" controller solves second every step)."""
    from solvers.lq import game as G

    ctl = _game_controller(inst, horizon)
    g = ctl.game_at(k, inst.x0 if x0 is None else np.asarray(x0, float))
    return G.follower_lq(g, G.design_incentive(g, G.solve_team(g), last_stage=ctl.last_stage))


def problem_classes() -> dict[str, dict]:
    """Problem class name -> {scenario, horizon, builder(inst, horizon=, k=, x0=) -> LQData}:
    the QPs the micro-benchmarks (tests/benchmarks) time on every backend and that
    ``cablebench export`` adds to a qpbenchmark test set (at step 0, the scenario's start).

    - ``lq-tracking-one`` / ``-two``: the LQ tracking QP with rotor rows of the one- and the
      two-quad representative scenario, N = 20 (no state bounds there);
    - ``lmpc-soft-two``: the LMPC's QP on ``MPC_LMPC_SCENARIO`` at its horizon: rotor rows, the
      section-5.4 state bounds softened by exact-penalty slacks (the plant starts 1 m from the
      reference, so bounds and rotor rows are active);
    - ``game-team-two`` / ``game-follower-two``: the two QPs of the incentive game on the game's
      representative scenario at its horizon (equality-constrained: the game has no bounds)."""
    classes: dict[str, dict] = {}
    for quads, tag in ((1, "one"), (2, "two")):
        sc = representative(quads)
        if sc is not None:
            classes[f"lq-tracking-{tag}"] = {"scenario": sc.name, "horizon": 20, "builder": lq_tracking}
    scs, ctrls = scenarios(), controllers()
    if MPC_LMPC_SCENARIO in scs:
        sc = scs[MPC_LMPC_SCENARIO]
        classes[f"lmpc-soft-{_tag(sc)}"] = {"scenario": sc.name, "horizon": sc.horizon, "builder": lq_tracking}
    if "game" in ctrls:
        sc = representative(2, "game", prefer_duration_free=True)
        if sc is not None and supports(ctrls["game"], sc):
            classes[f"game-team-{_tag(sc)}"] = {"scenario": sc.name, "horizon": sc.horizon, "builder": game_team}
            classes[f"game-follower-{_tag(sc)}"] = {"scenario": sc.name, "horizon": sc.horizon,
                                                    "builder": game_follower}
    return classes


def _tag(sc) -> str:
    return {1: "one", 2: "two", 3: "three"}.get(n_quads(sc.system), f"{n_quads(sc.system)}quads")
