"""The plant's parameters: Table 4.1's values, one quad's :class:`QuadParams`, the hover
equilibrium :class:`Trim`, the cable conventions, and the parameter checks.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

CONVENTIONS = ("single", "azel")

# Table 4.1 of the thesis.
TABLE_4_1 = dict(
    quad_mass=0.5,
    inertia=(4.4e-3, 4.4e-3, 8.8e-3),
    cable_length=1.0,
    payload_mass=0.2,
    g=9.81,
    arm=0.17,
)


@dataclass(frozen=True)
class QuadParams:
    """One quadrotor: mass (kg), principal inertia (kg m^2), cable length (m), arm (m)."""

    mass: float = TABLE_4_1["quad_mass"]
    inertia: tuple[float, float, float] = TABLE_4_1["inertia"]
    cable_length: float = TABLE_4_1["cable_length"]
    arm: float = TABLE_4_1["arm"]

    def __post_init__(self) -> None:
        _require_positive("quad_mass", self.mass)
        _require_positive("cable_length", self.cable_length)
        _require_positive("arm", self.arm)
        if len(self.inertia) != 3:
            raise ValueError(f"inertia must have 3 entries (Ix, Iy, Iz), got {self.inertia!r}")
        for name, v in zip(("Ix", "Iy", "Iz"), self.inertia):
            _require_positive(f"inertia {name}", v)


@dataclass
class Trim:
    """A hover equilibrium; unpacks as ``x_eq, u_eq = system.trim()``."""

    x: np.ndarray
    u: np.ndarray
    tensions: np.ndarray  # (N,) cable tensions (N)
    cable_angles: np.ndarray  # (N, 2) alpha, beta in the system's convention
    residual: float  # max |xdot(x, u)|

    def __iter__(self) -> Iterator[np.ndarray]:
        yield self.x
        yield self.u


def _require_positive(name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _per_quad(name: str, value, n: int) -> list:
    """Broadcast a scalar (or a tuple for inertia) to n quads, or check a per-quad sequence."""
    if name == "inertia":
        arr = np.asarray(value, dtype=float)
        if arr.shape == (3,):
            return [tuple(arr)] * n
        if arr.shape == (n, 3):
            return [tuple(row) for row in arr]
        raise ValueError(f"inertia must be (3,) or ({n}, 3), got shape {arr.shape}")
    if np.ndim(value) == 0:
        return [float(value)] * n
    if len(value) != n:
        raise ValueError(f"{name} must be a scalar or have one entry per quad ({n}), got {len(value)}")
    return [float(v) for v in value]
