"""The plant's geometry: cable directions in the two conventions and back, the Z-Y-X
rotation and the Euler-rate Jacobian (numeric, or CasADi with ``lib=ca``).
"""
from __future__ import annotations

from types import ModuleType

import casadi as ca
import numpy as np

from .params import CONVENTIONS


def cable_direction(convention: str, alpha: float | ca.SX | ca.MX, beta: float | ca.SX | ca.MX,
                    lib: ModuleType = np) -> np.ndarray | ca.SX | ca.MX:
    """Unit vector from payload to quad for cable angles in the given convention."""
    sa, ca_, sb, cb = lib.sin(alpha), lib.cos(alpha), lib.sin(beta), lib.cos(beta)
    if convention == "single":
        comps = [-sb, -ca_ * cb, sa * cb]
    elif convention == "azel":
        comps = [ca_ * cb, sa * cb, sb]
    else:
        raise ValueError(f"unknown cable convention {convention!r}; choose one of {CONVENTIONS}")
    return ca.vertcat(*comps) if lib is ca else np.array(comps)


def cable_angles_of(convention: str, rho: np.ndarray) -> tuple[float, float]:
    """Inverse of cable_direction: (alpha, beta) for a unit direction rho."""
    rho = np.asarray(rho, dtype=float) / np.linalg.norm(rho)
    if convention == "single":
        return float(np.arctan2(rho[2], -rho[1])), float(-np.arcsin(np.clip(rho[0], -1, 1)))
    if convention == "azel":
        return float(np.arctan2(rho[1], rho[0])), float(np.arcsin(np.clip(rho[2], -1, 1)))
    raise ValueError(f"unknown cable convention {convention!r}; choose one of {CONVENTIONS}")


def rotation(phi: float | ca.SX | ca.MX, theta: float | ca.SX | ca.MX, psi: float | ca.SX | ca.MX,
             lib: ModuleType = np) -> np.ndarray | ca.SX | ca.MX:
    """Z-Y-X rotation body -> world, R = Rz(psi) Ry(theta) Rx(phi)."""
    cf, sf, ct, st, cp, sp = (lib.cos(phi), lib.sin(phi), lib.cos(theta), lib.sin(theta),
                              lib.cos(psi), lib.sin(psi))
    rows = [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]
    if lib is ca:
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    return np.array(rows)


def euler_rate_jacobian(phi: float | ca.SX | ca.MX, theta: float | ca.SX | ca.MX,
                        lib: ModuleType = np) -> np.ndarray | ca.SX | ca.MX:
    """J(eta) of eq. 3.3: body rates Omega = J etadot."""
    cf, sf, ct, st = lib.cos(phi), lib.sin(phi), lib.cos(theta), lib.sin(theta)
    rows = [[1, 0, -st], [0, cf, sf * ct], [0, -sf, cf * ct]]
    if lib is ca:
        return ca.vertcat(*[ca.horzcat(*r) for r in rows])
    return np.array(rows, dtype=float)
