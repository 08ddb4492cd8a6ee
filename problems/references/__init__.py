"""Payload reference trajectories of the thesis (chapters 4, 5, 6), made feasible.

Pure numpy: this module knows nothing of solvers or plants. Every reference is a
sampled payload trajectory ``pos/vel/acc`` on ``t = k * dt`` (``dt = 0.02 s``, the
thesis' sample time, lines 970, 1150, 1591 of ``shared/thesis/000_c8bdb83aa30415df.txt``;
line numbers below refer to that file, the extraction is in ``docs/thesis_scenarios.md``).

The printed formulas cannot be used as printed (``x* = sin(2 pi / t)`` is undefined at
t = 0 and oscillates without bound near it; ``x* = y*`` makes the "eight" a straight
line, lines 970, 972, 1150, 1595), and the piecewise paths (3-doors square, star,
circle-square) are only described in words. The shapes below keep the thesis' intent
and are feasible for a 0.5 kg quadrotor with a 0.2 kg payload (per-rotor thrust limit
about 2.7 N, i.e. 700 rad/s, line 1158): with their defaults every reference stays
below ``FEASIBLE_SPEED`` = 1 m/s and ``FEASIBLE_ACC`` = 1 m/s^2 (the measured peaks are
listed in each docstring), and all are at least C1 (continuous velocity).

How the derivatives are obtained
--------------------------------
Every reference is a geometric path ``p(s)`` with analytic ``p'(s), p''(s)`` composed
with an analytic timing law ``s(t), s'(t), s''(t)``::

    pos = p(s),   vel = p'(s) s',   acc = p''(s) s'^2 + p'(s) s''

so ``vel`` and ``acc`` are the exact derivatives of ``pos`` (no finite differences, no
numerically defined segment anywhere in this module). Piecewise paths come to rest at
their corners with a smoothstep timing law (``order`` = number of derivatives of s that
vanish at each end: 2 = quintic minimum-jerk, 3 = septic, the default, which also zeroes
the jerk so that the payload jerk, which drives the quadrotor attitude rate through the
cable, stays continuous across corners).

API
---
``Reference`` (frozen) with ``window(k, n)`` and ``at(t)``; builders ``three_doors_square``,
``eight``, ``spiral``, ``star``, ``circle_square``, ``hover``; ``REFERENCES`` registry and
``make_reference(name, **params)`` which raises ``ValueError`` naming the bad parameter.
Modules: ``container`` (Reference, DT, the feasibility bounds), ``validation``, ``timing``
(timing laws, path-timing composition), ``paths`` (the six references), ``registry``.
"""

from __future__ import annotations

# Re-exports: every name (public and private) the former single module defined.
from .container import DT, FEASIBLE_ACC, FEASIBLE_SPEED, Evaluator, Reference, _readonly
from .paths import _rounded_square_pieces, circle_square, eight, hover, spiral, star, three_doors_square
from .registry import REFERENCES, make_reference
from .timing import (
    _POLY_CACHE,
    _build,
    _compose,
    _cruise_timing,
    _polyline_evaluator,
    _polys,
    _ramp_warp,
    _rest_to_rest,
    _smoothstep_poly,
    smoothstep,
)
from .validation import _nonneg, _order, _positive, _real, _time_grid, _vec

__all__ = [
    "DT",
    "FEASIBLE_SPEED",
    "FEASIBLE_ACC",
    "Reference",
    "smoothstep",
    "three_doors_square",
    "eight",
    "spiral",
    "star",
    "circle_square",
    "hover",
    "REFERENCES",
    "make_reference",
]
