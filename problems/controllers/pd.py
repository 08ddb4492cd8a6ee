"""Cascaded PD baseline (thesis section 4.4's comparison controller; the thesis gives no gains).

Outer loop, position -> force, on each quad's own position: quad K tracks the point its
reference puts it at (the payload reference plus its reference cable offset L rho_ref),
a_cmd = a_ref + kp (pK_ref - pK) + kd (vK_ref - vK), and asks for the force
F_K = F_ff,K + (m_total / N) a_cmd, where F_ff,K is its reference thrust vector (hover
trim, or in planner mode the planned trajectory's). Feeding back the payload's own
position instead closes the loop through the cable pendulum and is unstable at any useful
gain (measured: the swing diverges within 8 s on the 3-doors square), which is why
classic baselines, and this one, leave the swing open-loop. Its thrust is F_K projected on the current body z axis, its attitude set point
the Z-Y-X angles that point body z along F_K at the reference yaw.
Inner loop, attitude -> torques: M = I (kp_att (eta_d - eta) - kd_att etadot) per axis.

Tuning (documented choice): the outer loop at wn = 1 rad/s, zeta = 1, a third of the
cable pendulum's sqrt(g/L) = 3.1 rad/s so it does not excite the swing; the inner loop at
wn = 10 rad/s, zeta = 0.8, ten times faster than the outer loop. Swing is not fed back:
that is what separates this baseline from the model-based controllers. Options
(``PD_SCHEMA``): ``wn``, ``zeta`` (outer loop), ``wn_att``, ``zeta_att`` (inner loop),
``feedforward``.

Reference information (fair tables, Table 4.2): the acceleration feed-forward a_ref is
what the scenario's full-state reference gives every controller. With the "hover"
reference (the thesis' reading: hover attitude and cable angles along the whole path,
``problems.reference_state``) the LQR gets no thrust or attitude feed-forward for the
path's accelerations, so the PD gets none either (``feedforward="auto"`` -> "none"); with
the "quasi_static" reference (the ``-qs`` scenarios) both get it (-> "acceleration").
Measured on t4.2-three-doors before this rule (PD with, LQR without): PD 0.0126 / 0.0125 /
0.0001 m beat LQR 0.102 / 0.079 / 0.011 m, against the thesis' LQR-first ordering.
"""
from __future__ import annotations

import numpy as np

from problems.controllers.base import ControlOutput, Controller
from problems.controllers.options import Option
from problems.models import rotation

PD_SCHEMA = {
    "wn": Option(float, 1.0, "outer (position) loop natural frequency, rad/s", low=0.0, low_open=True,
                 nullable=False),
    "zeta": Option(float, 1.0, "outer loop damping ratio", low=0.0, nullable=False),
    "wn_att": Option(float, 10.0, "inner (attitude) loop natural frequency, rad/s", low=0.0, low_open=True,
                     nullable=False),
    "zeta_att": Option(float, 0.8, "inner loop damping ratio", low=0.0, nullable=False),
    "feedforward": Option(str, "auto", "reference acceleration feed-forward: 'auto' follows the "
                          "scenario's reference mode (hover: none, quasi_static: acceleration)",
                          choices=("auto", "acceleration", "none"), nullable=False),
}


class PDController(Controller):
    """Cascaded PD baseline: quad position -> force, attitude -> torques; swing left open-loop."""

    name = "pd"
    description = "cascaded PD: payload position -> thrust and attitude, attitude -> torques"
    options_schema = PD_SCHEMA

    def setup(self) -> None:
        """The gains from the options' natural frequencies and damping, and the reference to track."""
        o = self.options
        wn, zeta, wa, za = o["wn"], o["zeta"], o["wn_att"], o["zeta_att"]
        self.kp, self.kd = wn**2, 2 * zeta * wn
        self.kp_att, self.kd_att = wa**2, 2 * za * wa
        ff = o["feedforward"]
        if ff == "auto":
            ff = "none" if self.inst.scenario.reference_mode == "hover" else "acceleration"
        self.feedforward = ff
        s = self.system
        self.m_total = s.payload_mass + sum(q.mass for q in s.quads)
        self.set_plan(None)

    def set_plan(self, plan: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Track a planned trajectory (X (T, nx), U (T, nu)) instead of the scenario's
        reference: payload path and per-quad thrust vectors come from the plan."""
        s, inst = self.system, self.inst
        if plan is None:
            X, U = inst.state_ref
        else:
            X, U = plan
        self._X = np.asarray(X)
        # each quad's reference position and velocity (T, N, 3)
        pv = [(s.positions(xr)[1], s.velocities(xr)[1]) for xr in self._X]
        self._pos = np.array([p for p, _ in pv])
        self._vel = np.array([v for _, v in pv])
        # the acceleration feed-forward: a plan's thrust vectors already carry it (its
        # F_ff is the planned force), the hover trim's do not
        use_acc = plan is None and self.feedforward == "acceleration"
        self._acc = np.gradient(self._vel, inst.dt, axis=0) if use_acc else np.zeros_like(self._vel)
        if plan is None:  # hover-trim feed-forward
            dirs = s.thrust_directions(inst.trim.x)
            self._ff = np.tile((inst.trim.u[0::4, None] * dirs)[None], (len(X), 1, 1))
        else:
            self._ff = np.array([U[k, 0::4, None] * s.thrust_directions(X[k]) for k in range(len(X))])

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """Per quad: thrust along body z and the torques that turn it toward the commanded force."""
        s = self.system
        i = min(k, len(self._pos) - 1)
        _, p = s.positions(x)
        _, v = s.velocities(x)
        a_cmd = self._acc[i] + self.kp * (self._pos[i] - p) + self.kd * (self._vel[i] - v)  # (N, 3)
        q, qd = x[0::2], x[1::2]
        u = np.zeros(s.nu)
        for K, quad in enumerate(s.quads):
            phi, theta, psi = q[5 + 5 * K: 8 + 5 * K]
            force = self._ff[i, K] + self.m_total / s.n_quads * a_cmd[K]
            body_z = rotation(phi, theta, psi)[:, 2]
            psi_ref = self._X[i, s.x_index(f"psi{K + 1}")]
            c, sn = np.cos(psi_ref), np.sin(psi_ref)
            d = np.array([[c, sn, 0], [-sn, c, 0], [0, 0, 1]]) @ (force / np.linalg.norm(force))
            eta_d = np.array([-np.arcsin(np.clip(d[1], -1, 1)), np.arctan2(d[0], d[2]), psi_ref])
            torque = np.asarray(quad.inertia) * (self.kp_att * (eta_d - q[5 + 5 * K: 8 + 5 * K])
                                                 - self.kd_att * qd[5 + 5 * K: 8 + 5 * K])
            u[4 * K] = max(force @ body_z, 0.0)
            u[4 * K + 1: 4 * K + 4] = torque
        return ControlOutput(u=u)
