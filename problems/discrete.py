"""The plant's discrete-time map x_{k+1} = F(x_k, u_k) (RK4 over one sample, zero-order
hold) and its exact Jacobians by AD, evaluated over a whole horizon in one call.

ILQR, the time-varying MPC and the game along a reference linearise this map rather than
the continuous dynamics: its Jacobians are the exact derivatives of what the model
predicts, so the LQ subproblems are consistent with the rollouts.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from problems.models import PayloadSystem


class DiscreteModel:
    """F(x, u) over dt with `substeps` RK4 steps; batched evaluation and Jacobians.

    The controllers' prediction model defaults to one RK4 step per 0.02 s sample (the
    plant integrates with 4): its Jacobian costs 0.7 ms per sample for two quads (SX,
    expanded), against 1.8 ms with two substeps, and its one-step error is O((w dt)^5)
    for the fastest mode w ~ 10 rad/s. The mismatch is model error the closed loop sees,
    like any real controller does.
    """

    def __init__(self, system: PayloadSystem, dt: float, substeps: int = 1) -> None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        self.system, self.dt, self.substeps = system, float(dt), int(substeps)
        x, u = ca.MX.sym("x", system.nx), ca.MX.sym("u", system.nu)
        step = system.stepper(substeps)
        xn = step(x, u, ca.DM.zeros(system.nw), self.dt)
        self.F = ca.Function("F", [x, u], [xn], ["x", "u"], ["xnext"]).expand()
        self.F_jac = ca.Function("F_jac", [x, u], [xn, ca.jacobian(xn, x), ca.jacobian(xn, u)],
                                 ["x", "u"], ["xnext", "A", "B"]).expand()
        self._maps: dict[tuple[str, int], ca.Function] = {}

    def _mapped(self, which: str, n: int) -> ca.Function:
        key = (which, n)
        if key not in self._maps:
            self._maps[key] = (self.F if which == "F" else self.F_jac).map(n)
        return self._maps[key]

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One sampling interval from x under u held constant: F(x, u), shape (nx,)."""
        return np.asarray(self.F(x, u)).ravel()

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (N+1, nx) from x0 under inputs U (N, nu), open loop."""
        X = np.empty((len(U) + 1, self.system.nx))
        X[0] = x0
        for k, u in enumerate(U):
            X[k + 1] = np.asarray(self.F(X[k], u)).ravel()
        return X

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For samples X (N, nx), U (N, nu): F(X_k, U_k) (N, nx), A_k (N, nx, nx), B_k (N, nx, nu)."""
        n = len(U)
        nx, nu = self.system.nx, self.system.nu
        xn, A, B = self._mapped("J", n)(np.asarray(X[:n]).T, np.asarray(U).T)
        # mapped outputs are horizontally stacked: (nx, n*nx) -> (n, nx, nx)
        A = np.asarray(A).reshape(nx, n, nx).transpose(1, 0, 2)
        B = np.asarray(B).reshape(nx, n, nu).transpose(1, 0, 2)
        return np.asarray(xn).T, A, B
