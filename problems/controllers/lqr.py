"""LQR about the computed trim (thesis section 4.2), discrete-time with the scenario's Q, R.

The thesis designs a continuous LQR (eq. 4.4) and runs it sampled at 0.02 s; we solve the
discrete algebraic Riccati equation of the exact zero-order-hold model instead, which is
the optimal sampled-data regulator for the same weights (the difference is O(dt)).
Tracking: u = u_ref_k - K (x - x_ref_k), with the full-state reference of the scenario.
"""
from __future__ import annotations

import numpy as np

from problems.controllers.base import ControlOutput, Controller
from solvers.lq import dlqr


class LQRController(Controller):
    """Discrete infinite-horizon LQR about the trim, tracking the full-state reference."""

    name = "lqr"
    description = "infinite-horizon discrete LQR about the trim (DARE), full-state reference tracking"
    options_schema: dict = {}  # the scenario's Q and R are its design: no options

    def setup(self) -> None:
        """Linearize and discretize at the trim, and solve the DARE for the gain K."""
        inst = self.inst
        x_eq, u_eq = inst.trim
        self.A, self.B = self.system.linearize(x_eq, u_eq, dt=inst.dt)
        self.K, self.P = dlqr(self.A, self.B, inst.Q, inst.R)

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """u = u_ref_k - K (x - x_ref_k)."""
        x_ref, u_ref = self.inst.ref_window(k, 1)
        return ControlOutput(u=u_ref[0] - self.K @ (x - x_ref[0]))
