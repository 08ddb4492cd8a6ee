"""Fast batched evaluation of the controllers' discrete model for ILQR: the Jacobians along
a trajectory (CasADi map on threads) and closed-loop rollouts (mapaccum), cached per system.
"""
from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from problems.discrete import DiscreteModel
from problems.models import PayloadSystem


class _Evaluator:
    """Batched Jacobians (CasADi map on threads) and closed-loop rollouts (mapaccum) of F.

    The closed-loop step g(x, a, K) = F(x, a + K x) covers every rollout ILQR makes:
    the LQR nominal (a = ur + K_lqr xr, K = -K_lqr) and the line search
    (a = ū + α δu - K (x̄ + α δx)). Functions are cached per horizon length.
    """

    def __init__(self, model: DiscreteModel, threads: int = 2) -> None:
        self.model = model
        self.threads = max(1, int(threads))
        s = model.system
        self.nx, self.nu = s.nx, s.nu
        x, a = ca.SX.sym("x", s.nx), ca.SX.sym("a", s.nu)
        K = ca.SX.sym("K", s.nu, s.nx)
        u = a + K @ x
        self._g = ca.Function("cl_step", [x, a, K], [model.F(x, u), u])
        self._jac: dict[int, ca.Function] = {}
        self._roll: dict[int, ca.Function] = {}

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, nx, nu = len(U), self.nx, self.nu
        f = self._jac.get(n)
        if f is None:
            F = self.model.F_jac
            f = self._jac[n] = F.map(n, "thread", self.threads) if self.threads > 1 and n > 1 else F.map(n)
        _, A, B = f(np.asarray(X[:n]).T, np.asarray(U).T)
        A = np.asarray(A).reshape(nx, n, nx).transpose(1, 0, 2)
        B = np.asarray(B).reshape(nx, n, nu).transpose(1, 0, 2)
        return A, B

    def rollout(self, x0: np.ndarray, a: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x_{k+1} = F(x_k, a_k + K_k x_k): X (N+1, nx), U (N, nu)."""
        n = len(a)
        f = self._roll.get(n)
        if f is None:
            f = self._roll[n] = self._g.mapaccum("cl_roll", n, [0], [0])
        # K_k horizontally stacked: (nu, n*nx)
        Xs, Us = f(x0, np.asarray(a).T, np.asarray(K).transpose(1, 0, 2).reshape(self.nu, n * self.nx))
        X = np.empty((n + 1, self.nx))
        X[0] = x0
        X[1:] = np.asarray(Xs).T
        return X, np.asarray(Us).T


_EVALUATORS: dict[tuple, tuple[Any, _Evaluator]] = {}


def evaluator(system: PayloadSystem, dt: float, substeps: int = 1, threads: int = 2) -> _Evaluator:
    """A cached evaluator per (system object, dt, substeps, threads) (systems are cached too)."""
    key = (id(system), float(dt), int(substeps), int(threads))
    hit = _EVALUATORS.get(key)
    if hit is None or hit[0] is not system:
        hit = _EVALUATORS[key] = (system, _Evaluator(DiscreteModel(system, dt, substeps), threads))
    return hit[1]
