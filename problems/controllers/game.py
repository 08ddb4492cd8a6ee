"""Receding-horizon incentive Stackelberg game (thesis chapter 6): "game".

Every control step, on the model linearised about the trim (the thesis' "linearised
nonlinear model", default) or along the reference (option ``linearization="reference"``),
in deviation coordinates dx = x - x_trim, du = u - u_trim over the next N samples:

1. the leader (quad 1, u1 = inputs 0-3) computes the team optimum (x^t, u1^t, u2^t) of its
   cost J1 from the current state (``problems.game.solve_team``, or the team QP through
   ``solvers`` when a ``backend`` is given);
2. it designs and announces the incentive u1_k = u1^t_k + P_k (x_k - x^t_k) + L_k (u2_k - u2^t_k)
   (``problems.game.design_incentive``; module docstring there for the derivation);
3. the follower (quad 2, u2 = inputs 4-7) minimises its own cost J2 given that strategy
   (``problems.game.best_response``, or the follower's QP through ``solvers``) and applies
   the first move of its reply; the leader applies its strategy's first move. When the
   incentive works the follower's reply is u2^t, so the applied pair is the team optimum's
   first move: the closed loop is then the receding-horizon LQ tracker of J1 with preview of
   the reference window. J2 shapes the loop only where the incentive is switched off
   (``incentive=False``: the leader announces u1^t open loop and the follower plays its own
   optimum against it) or fails (reported in ``info``).

Weights: J1 is the scenario's (Q = Qf = Q1, R = blkdiag(R11, R12), split by player), J2 is
chapter 6's (``problems.scenarios.ch6``: Q2 from the 28 printed entries less two spurious
ones, R21, R22 as printed; ch6's docstring has the mapping) unless the options give Q2
(diagonal entries, 26 values, or a matrix), Q2f, R21, R22 (4 values or matrices). The
thesis prints no terminal weights although its boundary conditions (6.10), (6.29) carry
them: Q1_N = Qf, Q2_N = Q2.

The comparison LQR is the "lqr" controller with the same scenario (the infinite-horizon
regulator of J1's weights, no preview).

Options: N (or horizon; default the scenario's), linearization ("trim" | "reference"),
model_substeps (RK4 substeps of the reference linearisation, default 1), follower
("best_response" | "team": play u2^t without solving the follower's problem),
incentive (True), last_stage ("reaction" | "offset", see problems.game), Q2, Q2f, R21, R22,
time_limit, isolate (for the backend sessions).

Reported solves (``ControlOutput.results``): the team solve, then the follower's solve. A
recursion is reported as a QPResult with backend "game/recursion" and the residuals
qpsolvers would compute on its sparse QP (``problems.game.kkt_residuals``). ``info``:
incentive residual, follower deviation |u2_0 - u2^t_0|, max |P|, max |L|.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from problems import game as G
from problems.controllers.base import ControlOutput, Controller
from problems.discrete import DiscreteModel
from problems.scenarios import ch6
from solvers import open_session
from solvers.types import QPResult, Status

RECURSION = "game/recursion"
_USABLE = (Status.OPTIMAL, Status.INACCURATE)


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


def recursion_result(lq_data: tuple, X, U, lam, objective: float, solve_time: float, wall: float) -> QPResult:
    """A recursion's answer as a QPResult in the sparse QP form's variables."""
    A, B, c, Q, q, R, r, x0 = lq_data
    pr, dr, gap = G.kkt_residuals(A, B, c, Q, q, R, r, x0, X, U, lam)
    return QPResult(backend=RECURSION, status=Status.OPTIMAL, found=True,
                    x=np.hstack([U, X[1:]]).ravel(), y=-lam[1:].ravel(), objective=objective,
                    iterations=0, setup_time=0.0, solve_time=solve_time, wall_time=wall,
                    primal_residual=pr, dual_residual=dr, duality_gap=gap, settings="high",
                    extra={"X": X, "U": U})


class GameController(Controller):
    name = "game"
    description = ("receding-horizon incentive Stackelberg game: leader quad 1 computes the team "
                   "optimum and an incentive, follower quad 2 best-responds (recursion or any QP backend)")
    uses_backend = True
    default_backend = None  # None: the recursions
    supported_systems = (2,)  # a leader and a follower

    def setup(self) -> None:
        o = dict(self.options)
        inst, s = self.inst, self.system
        if s.n_quads != 2:
            raise ValueError(f"the game needs two quads (leader, follower); system "
                             f"{inst.scenario.system!r} has {s.n_quads}")
        self.N = int(o.pop("N", o.pop("horizon", inst.scenario.horizon)))
        if self.N < 1:
            raise ValueError(f"N must be >= 1, got {self.N}")
        self.linearization = o.pop("linearization", "trim")
        if self.linearization not in ("trim", "reference"):
            raise ValueError(f"linearization must be 'trim' or 'reference', got {self.linearization!r}")
        substeps = int(o.pop("model_substeps", 1))
        self.follower = o.pop("follower", "best_response")
        if self.follower not in ("best_response", "team"):
            raise ValueError(f"follower must be 'best_response' or 'team', got {self.follower!r}")
        self.incentive = bool(o.pop("incentive", True))
        self.last_stage = o.pop("last_stage", "reaction")
        Q2 = _weight(o.pop("Q2", ch6.Q2), s.nx, "Q2")
        Q2f = _weight(o.pop("Q2f", np.diag(Q2)), s.nx, "Q2f")
        R21 = _weight(o.pop("R21", ch6.R21), 4, "R21")
        R22 = _weight(o.pop("R22", ch6.R22), 4, "R22")
        time_limit = o.pop("time_limit", None)
        isolate = bool(o.pop("isolate", False))
        if o:
            raise ValueError(f"controller 'game': unknown options {sorted(o)}; known: N, linearization, "
                             "model_substeps, follower, incentive, last_stage, Q2, Q2f, R21, R22, "
                             "time_limit, isolate")
        self.x_eq, self.u_eq = (np.asarray(v, float) for v in inst.trim)
        N, nx = self.N, s.nx
        R = inst.R
        if np.any(R[:4, 4:]) or np.any(R[4:, :4]):
            raise ValueError("the scenario's R couples the players' inputs; J1 needs blkdiag(R11, R12)")
        # the full-state reference in deviation coordinates, one horizon past the end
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

    def _solve_team(self, g: G.LQGame) -> tuple[G.TeamSolution, QPResult]:
        t0 = time.perf_counter()
        if self.session is None:
            team = G.solve_team(g)
            t1 = time.perf_counter()
            data = G.team_arrays(g)
            res = recursion_result(data[:7] + (g.x0,), team.X, team.lq.U, team.lam1, team.cost1,
                                   t1 - t0, t1 - t0)
            return team, res
        if self._team_qp is None:  # an LQ-native backend takes the LQData
            problem = G.team_lq(g)
        else:
            qp = self._team_qp
            if self._A is not None:
                qp.update_matrices(A=g.A, B=np.concatenate([g.B1, g.B2], axis=2), c=g.c)
            ub = np.concatenate([g.ub1, g.ub2], axis=1)
            problem = qp.problem(x0=g.x0, q=-np.einsum("kij,kj->ki", g.Q1, g.r1),
                                 r=-np.einsum("kij,kj->ki", self._Rt, ub))
        res = self.session.solve(problem)
        X = U = None
        if res.status in _USABLE and res.x is not None and np.all(np.isfinite(res.x)):
            if self._team_qp is None:
                X, U = res.extra["X"], res.extra["U"]
            elif res.x.shape == (self._team_qp.n_vars,):
                X, U = self._team_qp.unpack(res.x)
        if U is None:
            raise RuntimeError(f"team solve by {self.backend!r} failed: {res.status}: {res.message}")
        team = G.TeamSolution(g, X, U[:, :4], U[:, 4:], None)
        res.objective = team.cost1  # the LQ cost J1, as sessions report it for LQ problems
        return team, res

    def _solve_follower(self, g: G.LQGame, strategy) -> tuple[np.ndarray, QPResult]:
        t0 = time.perf_counter()
        if self.follower_session is None:
            data = G.follower_arrays(g, strategy)
            sol = G.lq_recursion(*data[:7], g.x0)
            t1 = time.perf_counter()
            res = recursion_result(data[:7] + (g.x0,), sol.X, sol.U, sol.lam,
                                   g.cost2(sol.X, G.leader_actions(strategy, sol.X, sol.U), sol.U),
                                   t1 - t0, t1 - t0)
            return sol.U, res
        res = self.follower_session.solve(G.follower_lq(g, strategy))
        if (res.status not in _USABLE or "U" not in res.extra
                or not np.all(np.isfinite(res.extra["U"]))):
            raise RuntimeError(f"follower solve by {self.backend!r} failed: {res.status}: {res.message}")
        return res.extra["U"], res

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        g = self.game_at(k, x)
        team, team_res = self._solve_team(g)
        results = [team_res]
        info: dict[str, Any] = {"k": k}
        if self.follower == "team":
            u1, u2 = team.U1[0], team.U2[0]
        else:
            inc = (G.design_incentive(g, team, last_stage=self.last_stage) if self.incentive
                   else G.no_incentive(g, team))
            U2, fres = self._solve_follower(g, inc)
            results.append(fres)
            u2 = U2[0]
            u1 = inc(0, g.x0, u2)
            info.update(incentive_residual=inc.residual, infeasible_stages=len(inc.infeasible_stages),
                        follower_deviation=float(np.max(np.abs(u2 - team.U2[0]))),
                        max_P=float(np.max(np.abs(inc.P))), max_L=float(np.max(np.abs(inc.L))))
        self.log.append(info)
        return ControlOutput(u=self.u_eq + np.concatenate([u1, u2]), results=results, info=info)

    def close(self) -> None:
        for name in ("session", "follower_session"):
            sess = getattr(self, name, None)
            if sess is not None:
                sess.close()
                setattr(self, name, None)
