"""The plant: N >= 1 quadrotors carrying one point-mass payload on taut massless cables.

Built from first principles (thesis chapter 3): positions of every body as functions of the
generalised coordinates, kinetic and potential energy (eqs. 3.4, 3.21), generalised forces
from the input power (eqs. 3.8-3.9, 3.24), and the Euler-Lagrange equations obtained by
CasADi automatic differentiation. No printed equation of motion is typed in here.

Known typos of the printed model (the tests check the printed entries that are right):
- single quad, eq. 3.18: f4 prints the Coriolis term as 2 L mQ sin(b) da db where the
  model has 2 L^2 mQ cos(b) sin(b) da db (tests/problems/test_models_thesis.py);
- two quads, eq. 3.20: rho^K printed as [ca cb, ca sb, sb] must read [ca cb, sa cb, sb];
- two quads: Q4 (a missing cos(beta1)), f1 (mQ2 where mQ1 belongs), f5, f7, f10, f12, f13
  (misplaced brackets, a missing dot on psi1/alpha2);
- the printed hover A, B after eq. 3.18 do not follow from Table 4.1's parameters.

Conventions (DESIGN.md):
- q = [xP, yP, zP, then per quad K: alpha_K, beta_K, phi_K, theta_K, psi_K]; the state is
  interleaved [q1, q1dot, q2, q2dot, ...] as in eqs. 3.11 and 3.26.
- Z-Y-X Euler angles, R = Rz(psi) Ry(theta) Rx(phi); body rates Omega = J(eta) etadot
  (eq. 3.3); thrust Fz along body z; body torques enter as J^T M (eq. 3.8).
- "single" cable convention (eq. 3.2): rho = [-sin b, -cos a cos b, sin a cos b], straight
  up at alpha = 90 deg, beta = 0. "azel" (eq. 3.20 corrected): rho = [cos a cos b,
  sin a cos b, sin b], azimuth a and elevation b; singular for a vertical cable.
- rho points from the payload to the quad: xi_Q = xi_P + L rho.
- An optional disturbance w = [force on payload (3), force on quad 1 (3), ...] (world
  frame, N) enters through its power like the inputs.

Modules: :mod:`.params` (Table 4.1, :class:`QuadParams`, :class:`Trim`), :mod:`.geometry`
(cable directions, rotations), :mod:`.system` (:class:`PayloadSystem`, :func:`zoh`).
"""
from __future__ import annotations

from .geometry import cable_angles_of, cable_direction, euler_rate_jacobian, rotation
from .params import CONVENTIONS, TABLE_4_1, QuadParams, Trim, _per_quad, _require_positive
from .system import PayloadSystem, zoh

__all__ = [
    "CONVENTIONS",
    "TABLE_4_1",
    "QuadParams",
    "Trim",
    "cable_direction",
    "cable_angles_of",
    "rotation",
    "euler_rate_jacobian",
    "PayloadSystem",
    "zoh",
]
