"""Receding-horizon incentive Stackelberg game (thesis chapter 6): "game".

Every control step, on the model linearised about the trim (the thesis' "linearised
nonlinear model", default) or along the reference (option ``linearization="reference"``),
in deviation coordinates dx = x - x_trim, du = u - u_trim over the next N samples:

1. the leader (quad 1, u1 = inputs 0-3) computes the team optimum (x^t, u1^t, u2^t) of its
   cost J1 from the current state (``solvers.lq.game.solve_team``, or the team QP through
   ``solvers`` when a ``backend`` is given);
2. it designs and announces the incentive u1_k = u1^t_k + P_k (x_k - x^t_k) + L_k (u2_k - u2^t_k)
   (``solvers.lq.game.design_incentive``; docs/game.md for the derivation);
3. the follower (quad 2, u2 = inputs 4-7) minimises its own cost J2 given that strategy
   (``solvers.lq.game.best_response``, or the follower's QP through ``solvers``) and applies
   the first move of its reply; the leader applies its strategy's first move. When the
   incentive works the follower's reply is u2^t, so the applied pair is the team optimum's
   first move: the closed loop is then the receding-horizon LQ tracker of J1 with preview of
   the reference window. J2 shapes the loop only where the incentive is switched off
   (``incentive=False``: the leader announces u1^t open loop and the follower plays its own
   optimum against it) or fails (reported in ``info``).

Weights: J1 is the scenario's (Q = Qf = Q1, R = blkdiag(R11, R12), split by player), J2 is
chapter 6's on every scenario (``CH6_Q2``, ``CH6_R21``, ``CH6_R22`` below: the thesis'
only game, so its follower's weights are this controller's defaults; chapter 6's scenarios
also carry them in ``Scenario.controller_options["game"]``) unless the options give Q2
(diagonal entries, 26 values, or a matrix), Q2f, R21, R22 (4 values or matrices). The
thesis prints no terminal weights although its boundary conditions (6.10), (6.29) carry
them: Q1_N = Qf, Q2_N = Q2 (Q2f defaults to Q2's diagonal).

The comparison LQR is the "lqr" controller with the same scenario (the infinite-horizon
regulator of J1's weights, no preview).

Horizon: ``self.horizon`` (the constructor's ``horizon`` or option ``N``; default the
scenario's). Options (``GAME_SCHEMA``): linearization ("trim" | "reference"),
model_substeps (RK4 substeps of the reference linearisation, default 1), follower
("best_response" | "team": play u2^t without solving the follower's problem),
incentive (True), last_stage ("reaction" | "offset", see solvers.lq.game), Q2, Q2f, R21, R22,
time_limit, isolate (for the backend sessions).

Reported solves (``ControlOutput.results``): the team solve, then the follower's solve. A
recursion is reported as a QPResult with backend "game/recursion" and the residuals
qpsolvers would compute on its sparse QP (``solvers.lq.game.kkt_residuals``). A solve is
applied only if the suite's verification accepts it (``Controller.accept``); otherwise
(or if the backend raises) the step falls back: a failed team solve applies the last
accepted team plan shifted to this step ("plan"), or the trim before any ("trim"); a
failed follower solve lets the follower play the team's move u2^t, which the incentive
makes its best reply ("team"). ``info``: status (the failed solve's, else the last
solve's), fallback ("" when the solves were applied), message, incentive residual,
follower deviation |u2_0 - u2^t_0|, max |P|, max |L|.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from problems.controllers.base import ControlOutput, Controller, failed_solve
from problems.controllers.options import Option
from problems.discrete import DiscreteModel
from solvers import open_session
from solvers.lq import game as G
from solvers.types import QPResult, Status

RECURSION = "game/recursion"
_NX, _NU_PLAYER = 2 * (3 + 5 * 2), 4  # the game is two-quad only: 26 states, 4 inputs per player

# The follower's cost J2 (eq. 6.26) of chapter 6, the thesis' only game: the defaults of
# options Q2, R21, R22 on every scenario. Diagonals in the state order of the two-quad
# system and the input order [Fz, Mx, My, Mz]; the reading of the printed entries (Q2: 28
# printed for 26 states, two spurious 1e-4 dropped) is in problems/scenarios/ch6.py's
# docstring, whose Q2, R21, R22 are the same values (tests/problems/test_game.py checks).
#: Q2 (L1599): the follower's state weight, 26 diagonal entries
CH6_Q2 = (1000, 143, 33, 0.0001, 100, 0.1,
          573, 6, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001,  # quad 1
          573, 6, 115, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001)  # quad 2
#: R21 (L1607): the follower's weight on the leader's input
CH6_R21 = (0.1, 0.001, 0.001, 0.001)
#: R22 (L1609): the follower's weight on its own input
CH6_R22 = (1.0, 0.01, 0.01, 0.01)


def _weight_check(n: int):
    def check(value) -> None:
        try:
            a = np.asarray(value, float)
        except (TypeError, ValueError):
            raise ValueError(f"not numbers: {n} diagonal entries or a {n} x {n} matrix") from None
        if a.shape not in ((n,), (n, n)) or not np.all(np.isfinite(a)):
            raise ValueError(f"{n} finite diagonal entries or a {n} x {n} matrix, got shape {a.shape}")
    return check


def _weight_option(n: int, help: str) -> Option:
    return Option(object, None, help, check=_weight_check(n),
                  accepts=f"{n} diagonal entries or a {n} x {n} matrix (JSON lists)")


GAME_SCHEMA = {
    "linearization": Option(str, "trim", "model: linearised about the trim, or along the reference",
                            choices=("trim", "reference"), nullable=False),
    "model_substeps": Option(int, 1, "RK4 substeps of the reference linearisation", low=1, nullable=False),
    "follower": Option(str, "best_response", "the follower solves its problem, or plays u2^t",
                       choices=("best_response", "team"), nullable=False),
    "incentive": Option(bool, True, "the leader announces the incentive (False: u1^t open loop)",
                        nullable=False),
    "last_stage": Option(str, "reaction", "the incentive's last stage (solvers.lq.game.design_incentive)",
                         choices=("reaction", "offset"), nullable=False),
    "Q2": _weight_option(_NX, "the follower's state weight (default chapter 6's)"),
    "Q2f": _weight_option(_NX, "the follower's terminal weight (default Q2's diagonal)"),
    "R21": _weight_option(_NU_PLAYER, "the follower's weight on the leader's input (default chapter 6's)"),
    "R22": _weight_option(_NU_PLAYER, "the follower's weight on its own input (default chapter 6's)"),
    "time_limit": Option(float, None, "s per backend solve", low=0.0, low_open=True),
    "isolate": Option(bool, False, "backend solves in a worker process (hard time limit, crash isolation)",
                      nullable=False),
}


def _jacobians_chunked(model: DiscreteModel, X: np.ndarray, U: np.ndarray, chunk: int = 100):
    """``model.jacobians`` along a long trajectory in chunks of one size (one mapped CasADi
    function compiled, instead of one of the trajectory's length)."""
    T = len(U)
    F, A, B = (np.empty((T,) + shape) for shape in ((X.shape[1],), (X.shape[1], X.shape[1]),
                                                      (X.shape[1], U.shape[1])))
    for start in range(0, T, chunk):
        idx = np.minimum(np.arange(start, start + chunk), T - 1)
        f, a, b = model.jacobians(X[idx], U[idx])
        n = min(chunk, T - start)
        F[start:start + n], A[start:start + n], B[start:start + n] = f[:n], a[:n], b[:n]
    return F, A, B


def _weight(value, n: int, name: str) -> np.ndarray:
    a = np.asarray(value, float)
    if a.shape == (n,):
        return np.diag(a)
    if a.shape == (n, n):
        return a
    raise ValueError(f"{name}: expected {n} diagonal entries or an ({n}, {n}) matrix, got shape {a.shape}")


def recursion_result(lq_data: tuple, X: np.ndarray, U: np.ndarray, lam: np.ndarray, objective: float,
                     solve_time: float, wall: float) -> QPResult:
    """A recursion's answer as a QPResult in the sparse QP form's variables."""
    A, B, c, Q, q, R, r, x0 = lq_data
    pr, dr, gap = G.kkt_residuals(A, B, c, Q, q, R, r, x0, X, U, lam)
    return QPResult(backend=RECURSION, status=Status.OPTIMAL, found=True,
                    x=np.hstack([U, X[1:]]).ravel(), y=-lam[1:].ravel(), objective=objective,
                    iterations=0, setup_time=0.0, solve_time=solve_time, wall_time=wall,
                    primal_residual=pr, dual_residual=dr, duality_gap=gap, settings="high",
                    extra={"X": X, "U": U})


class GameController(Controller):
    """Receding-horizon incentive Stackelberg game between quad 1 (leader) and quad 2 (follower)."""

    name = "game"
    description = ("receding-horizon incentive Stackelberg game: leader quad 1 computes the team "
                   "optimum and an incentive, follower quad 2 best-responds (recursion or any QP backend)")
    uses_backend = True
    default_backend = None  # None: the recursions
    supported_systems = (2,)  # a leader and a follower
    options_schema = GAME_SCHEMA

    def setup(self) -> None:
        """Build the game from the scenario (linearisation, both costs) and open the sessions."""
        o = self.options
        inst, s = self.inst, self.system
        if s.n_quads != 2:
            raise ValueError(f"the game needs two quads (leader, follower); system "
                             f"{inst.scenario.system!r} has {s.n_quads}")
        self.N = self.horizon
        self.linearization = o["linearization"]
        substeps = o["model_substeps"]
        self.follower = o["follower"]
        self.incentive = o["incentive"]
        self.last_stage = o["last_stage"]
        Q2 = _weight(CH6_Q2 if o["Q2"] is None else o["Q2"], s.nx, "Q2")
        Q2f = _weight(np.diag(Q2) if o["Q2f"] is None else o["Q2f"], s.nx, "Q2f")
        R21 = _weight(CH6_R21 if o["R21"] is None else o["R21"], 4, "R21")
        R22 = _weight(CH6_R22 if o["R22"] is None else o["R22"], 4, "R22")
        time_limit, isolate = o["time_limit"], o["isolate"]
        self.x_eq, self.u_eq = (np.asarray(v, float) for v in inst.trim)
        N, nx = self.N, s.nx
        R = inst.R
        if np.any(R[:4, 4:]) or np.any(R[4:, :4]):
            raise ValueError("the scenario's R couples the players' inputs; J1 needs blkdiag(R11, R12)")
        # the full-state reference in deviation coordinates (game_at holds its last sample)
        X_ref, U_ref = inst.state_ref
        self._T = len(X_ref)
        self._dX = X_ref - self.x_eq
        self._dU = U_ref - self.u_eq
        if self.linearization == "trim":
            A, B = s.linearize(self.x_eq, self.u_eq, dt=inst.dt)
            self._A = self._B = self._c = None
        else:
            model = DiscreteModel(s, inst.dt, substeps=substeps)
            F, self._A, self._B = _jacobians_chunked(model, X_ref, U_ref)
            self._c = (F - self.x_eq - np.einsum("kij,kj->ki", self._A, self._dX)
                       - np.einsum("kij,kj->ki", self._B, self._dU))
            A, B = self._A[0], self._B[0]
        self.game = G.LQGame.make(A, B[:, :4], B[:, 4:], inst.Q, Q2, R[:4, :4], R[4:, 4:], R21, R22,
                                  np.zeros(nx), N=N, Q1N=inst.Qf, Q2N=Q2f)
        self._Rt = np.zeros((N, 8, 8))  # blkdiag(R11, R12) per stage, for the team's linear term
        self._Rt[:, :4, :4], self._Rt[:, 4:, 4:] = self.game.R11, self.game.R12
        self.session = self.follower_session = None
        self._team_qp = None
        if self.backend is not None:
            kw = dict(time_limit=time_limit, isolate=isolate)
            self.session = open_session(self.backend, self.settings, **kw)
            if self.follower == "best_response":
                self.follower_session = open_session(self.backend, self.settings, **kw)
            if getattr(self.session, "accepts", "qp") != "lq":
                form = getattr(self.session, "lq_form", "sparse")
                # compiled once (timed setup); time-varying models keep every block's pattern
                self._team_qp = G.team_lq(self.game).compile(form, dense_blocks=self._A is not None)
        self._plan: tuple[np.ndarray, np.ndarray, int] | None = None  # last accepted team (U1, U2, k)
        self.log: list[dict] = []

    # ---------------------------------------------------------------- per step
    def game_at(self, k: int, x: np.ndarray) -> G.LQGame:
        """The game posed at step k from state x (deviation coordinates)."""
        N = self.N
        idx = np.minimum(np.arange(k, k + N + 1), self._T - 1)
        r = self._dX[idx]
        ub = self._dU[idx[:-1]]
        fields = dict(x0=np.asarray(x, float) - self.x_eq, r1=r, r2=r, ub1=ub[:, :4], ub2=ub[:, 4:])
        if self._A is not None:
            j = idx[:-1]
            fields.update(A=self._A[j], B1=self._B[j][:, :, :4], B2=self._B[j][:, :, 4:], c=self._c[j])
        return self.game.replace(**fields)

    def _solve_team(self, g: G.LQGame) -> tuple[G.TeamSolution | None, QPResult]:
        """The team optimum and its solve; None when the solve is not accepted."""
        t0 = time.perf_counter()
        if self.session is None:
            team = G.solve_team(g)
            t1 = time.perf_counter()
            data = G.team_arrays(g)
            res = recursion_result(data[:7] + (g.x0,), team.X, team.lq.U, team.lam1, team.cost1,
                                   t1 - t0, t1 - t0)
            return (team if self.accept(res) else None), res
        if self._team_qp is None:  # an LQ-native backend takes the LQData
            problem = G.team_lq(g)
        else:
            qp = self._team_qp
            if self._A is not None:
                qp.update_matrices(A=g.A, B=np.concatenate([g.B1, g.B2], axis=2), c=g.c)
            ub = np.concatenate([g.ub1, g.ub2], axis=1)
            problem = qp.problem(x0=g.x0, q=-np.einsum("kij,kj->ki", g.Q1, g.r1),
                                 r=-np.einsum("kij,kj->ki", self._Rt, ub))
        try:
            res = self.session.solve(problem)
        except Exception as exc:  # a backend that raises has failed this solve
            return None, failed_solve(self.backend, self.settings, exc)
        if not self.accept(res):
            return None, res
        if self._team_qp is None:
            X, U = res.extra.get("X"), res.extra.get("U")
        elif res.x.shape == (self._team_qp.n_vars,):
            X, U = self._team_qp.unpack(res.x)
        else:
            X = U = None
        if U is None or not np.all(np.isfinite(U)):
            return None, res
        team = G.TeamSolution(g, X, U[:, :4], U[:, 4:], None)
        res.objective = team.cost1  # the LQ cost J1, as sessions report it for LQ problems
        return team, res

    def _solve_follower(self, g: G.LQGame, strategy) -> tuple[np.ndarray | None, QPResult]:
        """The follower's reply U2 and its solve; None when the solve is not accepted."""
        t0 = time.perf_counter()
        if self.follower_session is None:
            data = G.follower_arrays(g, strategy)
            sol = G.lq_recursion(*data[:7], g.x0)
            t1 = time.perf_counter()
            res = recursion_result(data[:7] + (g.x0,), sol.X, sol.U, sol.lam,
                                   g.cost2(sol.X, G.leader_actions(strategy, sol.X, sol.U), sol.U),
                                   t1 - t0, t1 - t0)
            return (sol.U if self.accept(res) else None), res
        try:
            res = self.follower_session.solve(G.follower_lq(g, strategy))
        except Exception as exc:
            return None, failed_solve(self.backend, self.settings, exc)
        U2 = res.extra.get("U") if self.accept(res) else None
        if U2 is None or not np.all(np.isfinite(U2)):
            return None, res
        return U2, res

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """The team optimum, the incentive and the follower's reply; both players' first moves."""
        g = self.game_at(k, x)
        team, team_res = self._solve_team(g)
        results = [team_res]
        info: dict[str, Any] = {"k": k, "status": str(team_res.status), "fallback": "", "message": ""}
        if team is None:  # the shifted last accepted team plan, or the trim before any
            info["message"] = f"team solve: {team_res.status}: {team_res.message}"[:300]
            if self._plan is not None:
                U1, U2, k0 = self._plan
                j = min(k - k0, self.N - 1)
                du, info["fallback"] = np.concatenate([U1[j], U2[j]]), "plan"
            else:
                du, info["fallback"] = np.zeros(self.system.nu), "trim"
            self.log.append(info)
            return ControlOutput(u=self.u_eq + du, results=results, info=info)
        self._plan = (team.U1, team.U2, k)
        if self.follower == "team":
            u1, u2 = team.U1[0], team.U2[0]
        else:
            inc = (G.design_incentive(g, team, last_stage=self.last_stage) if self.incentive
                   else G.no_incentive(g, team))
            U2, fres = self._solve_follower(g, inc)
            results.append(fres)
            info["status"] = str(fres.status)
            if U2 is None:  # the follower plays the team's move, its best reply under the incentive
                info["message"] = f"follower solve: {fres.status}: {fres.message}"[:300]
                info["fallback"] = "team"
                u2 = team.U2[0]
            else:
                u2 = U2[0]
            u1 = inc(0, g.x0, u2)
            info.update(incentive_residual=inc.residual, infeasible_stages=len(inc.infeasible_stages),
                        follower_deviation=float(np.max(np.abs(u2 - team.U2[0]))),
                        max_P=float(np.max(np.abs(inc.P))), max_L=float(np.max(np.abs(inc.L))))
        self.log.append(info)
        return ControlOutput(u=self.u_eq + np.concatenate([u1, u2]), results=results, info=info)

    def close(self) -> None:
        """Close the team and follower sessions."""
        for name in ("session", "follower_session"):
            sess = getattr(self, name, None)
            if sess is not None:
                sess.close()
                setattr(self, name, None)
