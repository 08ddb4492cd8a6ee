"""Full-state references for a payload trajectory, built from the formation's trim.

Two modes, both documented choices (the thesis gives only the payload path and, in
section 4.4, "phi* = theta* = psi* = 0, alpha* = 90 deg, beta* = 0"):

- "hover" (the thesis' reading): every sample is the hover trim moved to the reference's
  payload position and velocity; the input reference is the hover input.
- "quasi_static": every sample is the relative equilibrium of the whole formation
  accelerating rigidly with the payload's reference acceleration a: in that frame gravity
  is g e3 + a, so the formation is the hover formation rotated to align its vertical with
  g e3 + a, each quad tilted and thrusting to balance it. It is an exact solution of the
  equations of motion for constant a (tests check xdot = [v, a, 0...]) and gives the
  thrust/attitude feed-forward a tracking controller needs. Angle rates are the time
  derivatives of the sampled angles (central differences), velocities those of the path.
"""
from __future__ import annotations

import numpy as np

from problems.models import PayloadSystem, cable_angles_of, cable_direction

MODES = ("hover", "quasi_static")


def _rotation_aligning(unit_from: np.ndarray, unit_to: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector `unit_from` to `unit_to` (Rodrigues), batched."""
    v = np.cross(unit_from, unit_to)
    c = unit_to @ unit_from
    vx = np.zeros(v.shape[:-1] + (3, 3))
    vx[..., 0, 1], vx[..., 0, 2], vx[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    vx[..., 1, 0], vx[..., 2, 0], vx[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return np.eye(3) + vx + vx @ vx / (1.0 + c)[..., None, None]


def state_reference(
    system: PayloadSystem,
    pos: np.ndarray,
    vel: np.ndarray,
    acc: np.ndarray,
    *,
    dt: float,
    mode: str = "hover",
    cable_angles: np.ndarray | None = None,
    yaw: float | np.ndarray = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(X_ref (T, nx), U_ref (T, nu)) for payload samples pos, vel, acc (T, 3)."""
    if mode not in MODES:
        raise ValueError(f"unknown reference mode {mode!r}; choose one of {MODES}")
    pos, vel, acc = (np.atleast_2d(np.asarray(a, float)) for a in (pos, vel, acc))
    T = pos.shape[0]
    if not (pos.shape == vel.shape == acc.shape == (T, 3)):
        raise ValueError("pos, vel and acc must all be (T, 3) arrays")
    trim = system.trim(cable_angles, yaw=yaw)
    n = system.n_quads
    if mode == "hover":
        X = np.tile(trim.x, (T, 1))
        X[:, 0:6:2], X[:, 1:6:2] = pos, vel
        return X, np.tile(trim.u, (T, 1))

    g_eff = acc + np.array([0.0, 0.0, system.g])  # (T, 3)
    g_norm = np.linalg.norm(g_eff, axis=1)
    if np.any(g_norm < 1e-6):
        raise ValueError("reference acceleration cancels gravity (free fall): no quasi-static trim")
    rot = _rotation_aligning(np.array([0.0, 0.0, 1.0]), g_eff / g_norm[:, None])  # (T, 3, 3)
    rho0 = np.array([cable_direction(system.convention, a, b) for a, b in trim.cable_angles])  # (n, 3)
    rho = np.einsum("tij,kj->tki", rot, rho0)  # (T, n, 3)
    # the hover tensions scale with |g_eff| since the formation is the hover one rotated
    tensions = trim.tensions[None, :] * (g_norm / system.g)[:, None]  # (T, n)
    yaw = np.broadcast_to(np.asarray(yaw, float), (n,))
    q = np.zeros((T, system.nq))
    U = np.zeros((T, system.nu))
    q[:, :3] = pos
    for k, quad in enumerate(system.quads):
        force = quad.mass * g_eff + tensions[:, k, None] * rho[:, k]
        thrust = np.linalg.norm(force, axis=1)
        d = force / thrust[:, None]
        c, s = np.cos(yaw[k]), np.sin(yaw[k])
        d = d @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]).T
        angles = np.array([cable_angles_of(system.convention, r) for r in rho[:, k]])
        q[:, 3 + 5 * k] = np.unwrap(angles[:, 0])
        q[:, 4 + 5 * k] = angles[:, 1]
        q[:, 5 + 5 * k] = -np.arcsin(np.clip(d[:, 1], -1, 1))
        q[:, 6 + 5 * k] = np.arctan2(d[:, 0], d[:, 2])
        q[:, 7 + 5 * k] = yaw[k]
        U[:, 4 * k] = thrust
    qd = np.gradient(q, dt, axis=0) if T > 1 else np.zeros_like(q)
    qd[:, :3] = vel
    return system.join_state(q, qd), U
