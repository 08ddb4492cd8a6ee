"""Rotor-level actuator model: the mixer between body thrust/torques and the four rotors.

The thesis limits every rotor to 700 rad/s (section 5.4.1). Rotor thrust f = kF w^2 and
drag torque tau = kM w^2 with the Hummingbird constants of DESIGN.md: the printed
kF = 6.11e-10 N/rpm^2 is off by 100, the right value is 6.11e-8 N/rpm^2 (so 700 rad/s,
i.e. 6684.5 rpm, gives 2.73 N per rotor and 10.9 N per quad, against 5.97 N needed in
two-quad hover); kM = 1.5e-9 N m/rpm^2.

Rotor layout (our reading; the thesis gives none): "+" configuration, rotor 1 on +x_b,
2 on +y_b, 3 on -x_b, 4 on -y_b, each at the 0.17 m arm; rotors 1 and 3 spin so that their
drag torque is +z_b, rotors 2 and 4 -z_b:
    Fz = f1 + f2 + f3 + f4
    Mx = l (f2 - f4)
    My = l (f3 - f1)
    Mz = c (f1 - f2 + f3 - f4),   c = kM / kF
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .models import PayloadSystem

RPM_PER_RAD_S = 60.0 / (2.0 * np.pi)
KF_N_PER_RPM2 = 6.11e-8  # Hummingbird, DESIGN.md (thesis prints 6.11e-10: off by 100)
KM_NM_PER_RPM2 = 1.5e-9
OMEGA_MAX_RAD_S = 700.0  # thesis section 5.4.1


@dataclass(frozen=True)
class Mixer:
    """Body thrust/torques <-> rotor thrusts for one quad, with the rotors' thrust range."""

    arm: float = 0.17
    kf: float = KF_N_PER_RPM2
    km: float = KM_NM_PER_RPM2
    omega_max: float = OMEGA_MAX_RAD_S  # rad/s
    omega_min: float = 0.0

    def __post_init__(self) -> None:
        for name in ("arm", "kf", "km", "omega_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not 0 <= self.omega_min < self.omega_max:
            raise ValueError("omega_min must lie in [0, omega_max)")

    @property
    def yaw_ratio(self) -> float:
        """c = kM / kF (m): drag torque per newton of rotor thrust."""
        return self.km / self.kf

    @property
    def thrust_max(self) -> float:
        """Largest thrust of one rotor (N)."""
        return self.kf * (self.omega_max * RPM_PER_RAD_S) ** 2

    @property
    def thrust_min(self) -> float:
        """Smallest thrust of one rotor (N), at ``omega_min``."""
        return self.kf * (self.omega_min * RPM_PER_RAD_S) ** 2

    @property
    def matrix(self) -> np.ndarray:
        """M with [Fz, Mx, My, Mz] = M f for rotor thrusts f."""
        l, c = self.arm, self.yaw_ratio
        return np.array([[1, 1, 1, 1], [0, l, 0, -l], [-l, 0, l, 0], [c, -c, c, -c]], dtype=float)

    @property
    def inverse(self) -> np.ndarray:
        """M^-1: rotor thrusts f = M^-1 [Fz, Mx, My, Mz]."""
        return np.linalg.inv(self.matrix)

    def rotor_thrusts(self, u_quad: np.ndarray) -> np.ndarray:
        """Rotor thrusts (..., 4) for body inputs (..., 4)."""
        return np.asarray(u_quad, float) @ self.inverse.T

    def rotor_speeds(self, u_quad: np.ndarray) -> np.ndarray:
        """Rotor speeds (rad/s) for body inputs; negative thrust maps to negative speed."""
        f = self.rotor_thrusts(u_quad)
        return np.sign(f) * np.sqrt(np.abs(f) / self.kf) / RPM_PER_RAD_S

    def saturate(self, u_quad: np.ndarray) -> np.ndarray:
        """What the rotors can deliver: rotor thrusts clipped to their range, then re-mixed."""
        f = np.clip(self.rotor_thrusts(u_quad), self.thrust_min, self.thrust_max)
        return f @ self.matrix.T


@dataclass(frozen=True)
class Actuators:
    """The mixers of all quads of a system; acts on the stacked input [u_1, ..., u_N]."""

    mixers: tuple[Mixer, ...]

    @classmethod
    def for_system(cls, system: PayloadSystem, **mixer_kwargs: float) -> "Actuators":
        """One mixer per quad of ``system`` (its arm length), the other constants as given."""
        return cls(tuple(Mixer(arm=q.arm, **mixer_kwargs) for q in system.quads))

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """The stacked input (..., 4N) the rotors can deliver (each quad saturated by its mixer)."""
        u = np.asarray(u, float)
        return np.concatenate([m.saturate(u[..., 4 * k:4 * k + 4]) for k, m in enumerate(self.mixers)], axis=-1)

    def rotor_thrusts(self, u: np.ndarray) -> np.ndarray:
        """(..., 4N) rotor thrusts."""
        u = np.asarray(u, float)
        return np.concatenate([m.rotor_thrusts(u[..., 4 * k:4 * k + 4]) for k, m in enumerate(self.mixers)], axis=-1)

    def rotor_speeds(self, u: np.ndarray) -> np.ndarray:
        """(..., 4N) rotor speeds (rad/s); negative thrust maps to negative speed."""
        u = np.asarray(u, float)
        return np.concatenate([m.rotor_speeds(u[..., 4 * k:4 * k + 4]) for k, m in enumerate(self.mixers)], axis=-1)

    def input_constraints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear form of the rotor limits: lo <= G u <= hi with G block-diagonal (4N x 4N)."""
        n = len(self.mixers)
        G = np.zeros((4 * n, 4 * n))
        lo, hi = np.empty(4 * n), np.empty(4 * n)
        for k, m in enumerate(self.mixers):
            G[4 * k:4 * k + 4, 4 * k:4 * k + 4] = m.inverse
            lo[4 * k:4 * k + 4], hi[4 * k:4 * k + 4] = m.thrust_min, m.thrust_max
        return G, lo, hi

    def violation(self, u: np.ndarray) -> np.ndarray:
        """How far (N) each rotor thrust lies outside its range (0 inside); shape (..., 4N)."""
        G, lo, hi = self.input_constraints()
        f = np.asarray(u, float) @ G.T
        return np.maximum(0.0, np.maximum(lo - f, f - hi))
