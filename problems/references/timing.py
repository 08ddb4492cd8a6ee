"""Timing laws (smoothstep, ramp-cruise, rest-to-rest) and their composition with a
geometric path into a :class:`~problems.references.container.Reference` (exact
derivatives: ``vel = p'(s) s'``, ``acc = p''(s) s'^2 + p'(s) s''``).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .container import Reference
from .validation import _order, _time_grid


# --------------------------------------------------------------------------------------
# Timing laws
# --------------------------------------------------------------------------------------
def _smoothstep_poly(order: int) -> np.polynomial.Polynomial:
    """S_k(u) of degree 2k+1 with S(0) = 0, S(1) = 1 and derivatives 1..k zero at both
    ends (k = 2: 10u^3 - 15u^4 + 6u^5, the minimum-jerk quintic)."""
    k = order
    c = np.zeros(2 * k + 2)
    for j in range(k + 1):
        c[k + 1 + j] = math.comb(k + j, j) * math.comb(2 * k + 1, k - j) * (-1) ** j
    return np.polynomial.Polynomial(c)


_POLY_CACHE: dict[int, tuple] = {}


def _polys(order: int):
    if order not in _POLY_CACHE:
        s = _smoothstep_poly(order)
        _POLY_CACHE[order] = (s, s.deriv(1), s.deriv(2), s.integ(1))
    return _POLY_CACHE[order]


def smoothstep(u: ArrayLike, order: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S, S', S'') of the order-``order`` smoothstep at ``u`` (clipped to [0, 1])."""
    s, ds, dds, _ = _polys(_order(order))
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return s(u), ds(u), dds(u)


def _ramp_warp(t: np.ndarray, tau: float, order: int):
    """Phase s(t) whose rate s' rises smoothly from 0 to 1 over ``tau`` seconds:
    s' = S(t/tau), s = tau * int_0^{t/tau} S, s'' = S'(t/tau)/tau; s = t - tau/2 after.
    ``tau = 0`` is the identity (s = t)."""
    t = np.asarray(t, dtype=float)
    if tau <= 0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    S, dS, _, IS = _polys(order)
    u = np.clip(t / tau, 0.0, 1.0)
    inside = t < tau
    s = np.where(inside, tau * IS(u), t - tau * IS(1.0))
    sd = np.where(inside, S(u), 1.0)
    sdd = np.where(inside, dS(u) / tau, 0.0)
    return s, sd, sdd


def _cruise_timing(t: np.ndarray, length: float, duration: float, tau: float, order: int):
    """Arc length s(t) from 0 (at rest) to ``length`` (at rest) in ``duration``: speed
    v * S(t/tau) up, cruise at v, v * S((T-t)/tau) down, v = length / (T - tau)
    (a trapezoidal speed profile whose corners are smoothstep blends)."""
    t = np.asarray(t, dtype=float)
    S, dS, _, IS = _polys(order)
    T = duration
    v = length / (T - tau)
    s = v * (t - tau * IS(1.0))
    sd = np.full_like(t, v)
    sdd = np.zeros_like(t)
    up = t < tau
    down = t > T - tau
    if np.any(up):
        u = t[up] / tau
        s[up], sd[up], sdd[up] = v * tau * IS(u), v * S(u), v * dS(u) / tau
    if np.any(down):
        u = np.clip((T - t[down]) / tau, 0.0, 1.0)
        s[down], sd[down], sdd[down] = length - v * tau * IS(u), v * S(u), -v * dS(u) / tau
    return s, sd, sdd, v


def _rest_to_rest(t: np.ndarray, knots: np.ndarray, order: int):
    """Piece index i and local smoothstep (S, S'/T_i, S''/T_i^2) for pieces that start
    and end at rest between consecutive ``knots`` (times)."""
    t = np.asarray(t, dtype=float)
    i = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    T = knots[i + 1] - knots[i]
    S, dS, ddS, _ = _polys(order)
    u = np.clip((t - knots[i]) / T, 0.0, 1.0)
    return i, S(u), dS(u) / T, ddS(u) / T**2


def _compose(p, dp, ddp, sd, sdd):
    sd = np.asarray(sd)[:, None]
    sdd = np.asarray(sdd)[:, None]
    return p, dp * sd, ddp * sd**2 + dp * sdd


def _build(name, ev, duration, dt, waypoints=None, breaks=None, params=None) -> Reference:
    t = _time_grid(duration, dt)
    pos, vel, acc = ev(t)
    return Reference(
        name=name,
        t=t,
        pos=pos,
        vel=vel,
        acc=acc,
        dt=dt,
        waypoints=waypoints,
        breaks=breaks,
        params=params or {},
        _eval=ev,
    )


def _polyline_evaluator(points: np.ndarray, knots: np.ndarray, order: int, z_rate: float = 0.0):
    """Straight segments between ``points`` (m+1, 3), rest-to-rest at every point, the
    segment i occupying [knots[i], knots[i+1]]. ``z_rate`` adds a steady climb
    z += z_rate * t on top (the star's z* = 0.1 t, line 1591)."""

    def ev(t):
        t = np.asarray(t, dtype=float)
        i, S, dS, ddS = _rest_to_rest(t, knots, order)
        a, d = points[i], points[i + 1] - points[i]
        pos = a + d * S[:, None]
        vel = d * dS[:, None]
        acc = d * ddS[:, None]
        if z_rate:
            pos = pos.copy()
            pos[:, 2] += z_rate * t
            vel[:, 2] += z_rate
        return pos, vel, acc

    return ev
