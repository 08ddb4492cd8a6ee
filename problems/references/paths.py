"""The thesis' six reference paths (chapters 4, 5, 6), made feasible: ``three_doors_square``,
``eight``, ``spiral``, ``star``, ``circle_square``, ``hover`` (each docstring lists its
measured peaks).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .container import DT, Reference
from .timing import _build, _compose, _cruise_timing, _polyline_evaluator, _ramp_warp, _rest_to_rest
from .validation import _nonneg, _order, _positive, _real, _vec


# --------------------------------------------------------------------------------------
# The references
# --------------------------------------------------------------------------------------
def three_doors_square(
    size: float = 2.0,
    duration: float = 40.0,
    start: ArrayLike = (0.0, 0.0, 0.2),
    z_high: float = 1.2,
    order: int = 3,
    dt: float = DT,
) -> Reference:
    """Section 4.4: a 3-D square through three doors, payload height 0.2 m .. 1.2 m.

    Thesis: "track a 3D square trajectory ... with a payload height between 0.2m and
    1.2m" (line 892); "the load path to pass through the three doors placed in different
    locations" (line 902). Neither door positions, side length nor duration are printed
    (the figures are not in the text), so:

    * shape: horizontal square of side ``size`` (default 2 m, a lab-sized square) with
      corners ``start``, ``start + (size, 0)``, ``start + (size, size)``, ``start + (0, size)``
      at heights 0.2, 0.7, 1.2, 0.7 m (climbing from ``start[2]`` to ``z_high`` on the way
      out, descending on the way back: a square that is really 3-D and spans exactly
      the printed height range), closed back to ``start``;
    * doors: centred on the midpoints of the first three sides (heights 0.45, 0.95,
      0.95 m); the fourth side brings the payload home;
    * timing: each side takes ``duration / 4`` (default 10 s, so the whole square takes
      the 40 s of the section 4.5 runs, line 970) and comes to rest at every corner with
      the order-3 (septic) smoothstep: no blending, the corners are passed exactly, and
      velocity, acceleration and jerk are continuous (all zero at the corners);
    * defaults: peak speed 0.451 m/s, peak acceleration 0.155 m/s^2 (``order=2``,
      minimum-jerk: 0.387 m/s, 0.119 m/s^2).

    ``waypoints`` holds the five corners (start repeated at the end) then the three door
    centres; ``params['doors']`` the door centres alone.
    """
    size = _positive("size", size)
    duration = _positive("duration", duration)
    dt = _positive("dt", dt)
    start = _vec("start", start)
    z_high = _real("z_high", z_high)
    order = _order(order)
    dz = z_high - start[2]
    corners = np.array(
        [
            start,
            start + [size, 0.0, dz / 2],
            start + [size, size, dz],
            start + [0.0, size, dz / 2],
            start,
        ]
    )
    doors = 0.5 * (corners[:3] + corners[1:4])
    knots = np.linspace(0.0, duration, 5)
    ev = _polyline_evaluator(corners, knots, order)
    params = dict(size=size, duration=duration, start=tuple(start), z_high=z_high,
                  order=order, dt=dt, doors=doors.tolist(), corners=corners.tolist())
    return _build("three_doors_square", ev, duration, dt,
                  waypoints=np.vstack([corners, doors]), breaks=knots[1:-1], params=params)


def eight(
    size: float = 1.0,
    aspect: float = 1.0,
    period: float = 20.0,
    duration: float = 40.0,
    z_rate: float = 0.1,
    center: ArrayLike = (0.0, 0.0, 0.0),
    amplitude_rate: float = 0.0,
    ramp_time: float = 0.0,
    order: int = 3,
    dt: float = DT,
) -> Reference:
    """Section 4.5 (and 5.4, 6.4) figure-eight, climbing.

    Printed: ``x* = sin(2 pi / t), y* = sin(2 pi / t), z* = 0.1 t``, t from 0 to 40 s at
    0.02 s (line 970); chapter 6: ``x* = 0.1 t sin(0.3 t), y* = 0.1 t sin(0.3 t),
    z* = 0.1 t`` (line 1595). Both make x* = y*, a straight line, and 2 pi / t is
    undefined at t = 0. Kept: the unit amplitude, the climb z = 0.1 t, the 40 s, and the
    start at the origin (chapter 5: "the desired initial position is (0,0,0)", line 1217).
    Chosen, a lemniscate of Gerono (lobes along x, crossing at ``center``)::

        x = cx + A(s) sin(w s),  y = cy + aspect * A(s) sin(2 w s),  z = cz + z_rate * s
        A(s) = size + amplitude_rate * s,   w = 2 pi / period

    with s = t (or a smooth ramp-in, below). ``period`` = 20 s gives two full loops in
    the 40 s of line 970; chapter 6's 0.3 rad/s is a 20.9 s period, practically the
    same. Amplitude 1 in both axes matches the printed unit amplitude and chapter 5's
    eight constraint ``-1.0 <= y <= 1.0`` (line 1219). ``amplitude_rate`` reproduces
    chapter 6's growing amplitude: ``size=0, amplitude_rate=0.1, period=2*pi/0.3,
    duration=30`` reaches a 3 m amplitude and, with ``aspect=1``, 1.59 m/s and
    1.07 m/s^2 at t = 30 s, beyond ``FEASIBLE_SPEED``/``FEASIBLE_ACC``; with
    ``aspect=0.5`` it peaks at 0.96 m/s and 0.57 m/s^2 (within bounds).

    ``ramp_time`` > 0 starts the motion from rest: the phase rate s' rises from 0 to 1
    with a smoothstep over ``ramp_time`` seconds (the thesis starts at full speed; 0, the
    default, honours it). Defaults: peak speed 0.710 m/s (at the crossing, where
    x' = A w = 0.314, y' = 2 A w = 0.628 and z' = 0.1), peak acceleration 0.401 m/s^2
    (near the lobe tips of y, 4 A w^2 = 0.395).

    ``waypoints``: the path at phases 0, T/4, T/2, 3T/4, ... (crossings at the centre
    and the lobe tips) inside the duration.
    """
    size = _nonneg("size", size)
    aspect = _positive("aspect", aspect)
    period = _positive("period", period)
    duration = _positive("duration", duration)
    z_rate = _real("z_rate", z_rate)
    center = _vec("center", center)
    amplitude_rate = _nonneg("amplitude_rate", amplitude_rate)
    ramp_time = _nonneg("ramp_time", ramp_time)
    order = _order(order)
    dt = _positive("dt", dt)
    if size == 0 and amplitude_rate == 0:
        raise ValueError("size must be positive unless amplitude_rate is positive")
    if ramp_time > duration:
        raise ValueError(f"ramp_time must not exceed duration, got {ramp_time!r}")
    w = 2 * math.pi / period
    r = amplitude_rate

    def path(s):
        A = size + r * s
        th = w * s
        sx, cx_ = np.sin(th), np.cos(th)
        s2, c2 = np.sin(2 * th), np.cos(2 * th)
        p = np.stack([A * sx, aspect * A * s2, z_rate * s], axis=1) + center
        dp = np.stack(
            [r * sx + A * w * cx_, aspect * (r * s2 + 2 * A * w * c2), np.full_like(s, z_rate)], axis=1
        )
        ddp = np.stack(
            [2 * r * w * cx_ - A * w**2 * sx, aspect * (4 * r * w * c2 - 4 * A * w**2 * s2), np.zeros_like(s)],
            axis=1,
        )
        return p, dp, ddp

    def ev(t):
        s, sd, sdd = _ramp_warp(np.asarray(t, dtype=float), ramp_time, order)
        return _compose(*path(s), sd, sdd)

    s_end = float(_ramp_warp(np.array([duration]), ramp_time, order)[0][0])
    phases = np.arange(0.0, s_end + 1e-9, period / 4)
    waypoints = path(phases)[0]
    params = dict(size=size, aspect=aspect, period=period, duration=duration, z_rate=z_rate,
                  center=tuple(center), amplitude_rate=amplitude_rate, ramp_time=ramp_time,
                  order=order, dt=dt)
    breaks = np.array([ramp_time]) if 0 < ramp_time < duration else None
    return _build("eight", ev, duration, dt, waypoints=waypoints, breaks=breaks, params=params)


def spiral(
    radius: float = 1.0,
    period: float = 10.0,
    duration: float = 30.0,
    z_rate: float = 0.1,
    start: ArrayLike = (1.0, 0.0, 0.0),
    clockwise: bool = False,
    ramp_time: float = 0.0,
    order: int = 3,
    dt: float = DT,
) -> Reference:
    """Section 4.5 / 5.4.1 spiral (helix): starts at (1, 0, 0), climbs 0.1 m/s.

    Printed: ``x* = sin(2 pi / t), y* = cos(2 pi / t), z* = 0.1 t`` (line 972) and
    ``x* = cos(2 pi / t), y* = sin(2 pi / t), z* = 0.1t``, "tracking time is up to 30s"
    (line 1150), "the red trajectory starting from (1, 0, 0)" (line 1160). The chapter-5
    form (cos, sin) is the one consistent with the printed start, so::

        x = cx + R cos(w s),  y = cy +/- R sin(w s),  z = z0 + z_rate * s,  w = 2 pi / period

    with the centre placed so that s = 0 is ``start`` (centre = start - (R, 0, 0)),
    counter-clockwise unless ``clockwise``. The period is not printed (2 pi / t is a
    typo for 2 pi t / T); ``period`` = 10 s (three turns in the 30 s of line 1150) keeps
    the centripetal acceleration R w^2 = 0.395 m/s^2 modest. Defaults: peak speed
    0.636 m/s (0.628 around, 0.1 up), peak acceleration 0.395 m/s^2. At t = 0 the
    reference already moves at (0, 0.628, 0.1) m/s, as printed; ``ramp_time`` > 0 starts
    it from rest instead (see ``eight``).

    ``waypoints``: the quarter-turn points inside the duration (start first).
    """
    radius = _positive("radius", radius)
    period = _positive("period", period)
    duration = _positive("duration", duration)
    z_rate = _real("z_rate", z_rate)
    start = _vec("start", start)
    if not isinstance(clockwise, (bool, np.bool_)):
        raise ValueError(f"clockwise must be a bool, got {clockwise!r}")
    ramp_time = _nonneg("ramp_time", ramp_time)
    order = _order(order)
    dt = _positive("dt", dt)
    if ramp_time > duration:
        raise ValueError(f"ramp_time must not exceed duration, got {ramp_time!r}")
    w = 2 * math.pi / period
    sgn = -1.0 if clockwise else 1.0
    center = start - np.array([radius, 0.0, 0.0])

    def path(s):
        th = w * s
        c, sn = np.cos(th), np.sin(th)
        p = np.stack([radius * c, sgn * radius * sn, z_rate * s], axis=1) + center
        dp = np.stack([-radius * w * sn, sgn * radius * w * c, np.full_like(s, z_rate)], axis=1)
        ddp = np.stack([-radius * w**2 * c, -sgn * radius * w**2 * sn, np.zeros_like(s)], axis=1)
        return p, dp, ddp

    def ev(t):
        s, sd, sdd = _ramp_warp(np.asarray(t, dtype=float), ramp_time, order)
        return _compose(*path(s), sd, sdd)

    s_end = float(_ramp_warp(np.array([duration]), ramp_time, order)[0][0])
    waypoints = path(np.arange(0.0, s_end + 1e-9, period / 4))[0]
    params = dict(radius=radius, period=period, duration=duration, z_rate=z_rate,
                  start=tuple(start), clockwise=bool(clockwise), ramp_time=ramp_time,
                  order=order, dt=dt, center=tuple(center))
    breaks = np.array([ramp_time]) if 0 < ramp_time < duration else None
    return _build("spiral", ev, duration, dt, waypoints=waypoints, breaks=breaks, params=params)


def star(
    size: float = 1.0,
    inner_ratio: float = 0.25,
    duration: float = 30.0,
    z_rate: float = 0.1,
    center: ArrayLike = (0.0, 0.0, 0.0),
    order: int = 3,
    dt: float = DT,
) -> Reference:
    """Section 6.4 star: six straight segments, climbing z = 0.1 t, 30 s.

    Printed: "desired three-star coordinates ... six steps for x* = [xs1; ...; xs6],
    y* = [ys1; ...; ys6] and z desired height z* = 0.1 * t. Each step consists of a step
    function ... [xs] = step(xs_start, xs_end, time, traj.T)", "time = (0 : 0.02 : 30)'"
    (line 1591); "The multi-sharp edges (star) trajectory". No coordinates are printed.
    A three-pointed star has exactly six edges, so: a closed three-pointed star centred
    at ``center``, outer vertices at radius ``size`` (1 m) at 90, 210, 330 deg, inner
    (concave) vertices at radius ``inner_ratio * size`` (0.25 m, half the 0.5 m of a plain
    triangle's edge midpoints, so the three tips are sharp) at 150, 270, 30 deg,
    visited outer, inner, outer, ... starting at the top outer vertex and closing there.

    Timing: each of the six "steps" takes ``duration / 6`` (5 s) and, in x-y, comes to rest
    at every vertex with the order-3 smoothstep (the thesis' step() is a linear ramp
    whose velocity jumps at every vertex; resting keeps the sharp corners exact and the
    motion C3). z climbs steadily, z = cz + z_rate * t, as printed, so the full velocity
    at a vertex is (0, 0, 0.1). Defaults: peak speed 0.407 m/s, peak acceleration
    0.271 m/s^2 (``order=2``, minimum-jerk: 0.353 m/s, 0.208 m/s^2).

    ``waypoints``: the seven vertex visits (first vertex repeated at the end).
    """
    size = _positive("size", size)
    inner_ratio = _real("inner_ratio", inner_ratio)
    if not 0 < inner_ratio < 1:
        raise ValueError(f"inner_ratio must be in (0, 1), got {inner_ratio!r}")
    duration = _positive("duration", duration)
    z_rate = _real("z_rate", z_rate)
    center = _vec("center", center)
    order = _order(order)
    dt = _positive("dt", dt)
    ang = np.deg2rad(90.0 + 60.0 * np.arange(7))
    rad = np.where(np.arange(7) % 2 == 0, size, inner_ratio * size)
    pts = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(7)], axis=1) + center
    pts = np.where(np.abs(pts - center) < 1e-12, center, pts)  # cos(90 deg) = 6e-17 -> exact
    pts[-1] = pts[0]
    knots = np.linspace(0.0, duration, 7)
    ev = _polyline_evaluator(pts, knots, order, z_rate=z_rate)
    waypoints = pts + np.outer(z_rate * knots, [0.0, 0.0, 1.0])
    params = dict(size=size, inner_ratio=inner_ratio, duration=duration, z_rate=z_rate,
                  center=tuple(center), order=order, dt=dt)
    return _build("star", ev, duration, dt, waypoints=waypoints, breaks=knots[1:-1], params=params)


def _rounded_square_pieces(size: float, r: float, center: np.ndarray):
    """The 8 pieces (4 lines, 4 quarter arcs) of a rounded square, counter-clockwise,
    starting at the beginning of the bottom side. Each piece is (kind, length, data).
    Lines of zero length (r = size/2, a circle) are dropped."""
    h = size / 2
    c = center[:2]
    pieces = []
    # bottom side start, then corners SE, NE, NW, SW
    corners = [np.array([h - r, -h + r]), np.array([h - r, h - r]),
               np.array([-h + r, h - r]), np.array([-h + r, -h + r])]
    line_dirs = [np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), np.array([0.0, -1.0])]
    line_starts = [np.array([-h + r, -h]), np.array([h, -h + r]), np.array([h - r, h]), np.array([-h, h - r])]
    arc_start_angle = [-math.pi / 2, 0.0, math.pi / 2, math.pi]
    L = size - 2 * r
    for k in range(4):
        if L > 1e-12:
            pieces.append(("line", L, (c + line_starts[k], line_dirs[k])))
        pieces.append(("arc", r * math.pi / 2, (c + corners[k], arc_start_angle[k])))
    return pieces, r


def circle_square(
    size: float = 2.0,
    corner_radius: float = 0.5,
    duration: float = 30.0,
    z_rate: float = 0.1,
    center: ArrayLike = (0.0, 0.0, 0.0),
    timing: str = "cruise",
    ramp_time: float = 3.0,
    order: int = 3,
    dt: float = DT,
) -> Reference:
    """Section 6.4 combined circle-square: eight segments of arcs and lines.

    Printed: "the circle-square path ... presented in 8-steps of each vector considering
    all curves and lines in the combined reference path" (line 1595), over the 30 s
    ``time = (0 : 0.02 : 30)'`` shared by the three chapter-6 trajectories (line 1591).
    No coordinates, no z law (the star and the eight climb z* = 0.1 t; the same climb is
    used here, ``z_rate``). Chosen: a square of side ``size`` (2 m) centred at
    ``center`` whose corners are quarter circles of radius ``corner_radius`` (0.5 m):
    4 lines + 4 arcs = 8 segments, tangent-continuous, traversed counter-clockwise from
    the start of the bottom side, once, closing where it began.

    Timing (``timing``):

    * ``"cruise"`` (default): one arc-length law over the whole loop: from rest, speed up
      over ``ramp_time`` (3 s) with a smoothstep blend, cruise, slow down to rest at the
      end (trapezoidal speed with smooth blends). Velocity is continuous everywhere (the
      path is tangent-continuous); the acceleration jumps by v^2/r (0.14 m/s^2 with the
      defaults) where a line meets an arc, because the curvature does: it stays bounded,
      and ``breaks`` lists those joints. Defaults: cruise 0.264 m/s, peak speed 0.283 m/s
      (with the climb), peak acceleration 0.196 m/s^2.
    * ``"rest"``: like the star, come to rest at each of the eight joints, each piece
      taking a time proportional to its length: C3 everywhere, but faster at mid-piece
      (defaults: peak speed 0.530 m/s, peak acceleration 0.568 m/s^2).

    ``waypoints``: the eight joints (line/arc tangency points) at their times, the first
    repeated at the end.
    """
    size = _positive("size", size)
    corner_radius = _positive("corner_radius", corner_radius)
    if corner_radius > size / 2:
        raise ValueError(f"corner_radius must not exceed size / 2, got {corner_radius!r}")
    duration = _positive("duration", duration)
    z_rate = _real("z_rate", z_rate)
    center = _vec("center", center)
    if timing not in ("cruise", "rest"):
        raise ValueError(f"timing must be 'cruise' or 'rest', got {timing!r}")
    ramp_time = _nonneg("ramp_time", ramp_time)
    order = _order(order)
    dt = _positive("dt", dt)
    if timing == "cruise" and not 0 < ramp_time <= duration / 2:
        raise ValueError(f"ramp_time must be in (0, duration / 2] for timing='cruise', got {ramp_time!r}")

    pieces, r = _rounded_square_pieces(size, corner_radius, center)
    lengths = np.array([p[1] for p in pieces])
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    total = float(cum[-1])

    def piece_eval(i: np.ndarray, sig: np.ndarray):
        """xy position and derivatives w.r.t. arc length on piece i at local arc length sig."""
        p = np.zeros((sig.size, 2))
        dp = np.zeros_like(p)
        ddp = np.zeros_like(p)
        for k, (kind, _, data) in enumerate(pieces):
            m = i == k
            if not np.any(m):
                continue
            sk = sig[m]
            if kind == "line":
                a, d = data
                p[m] = a + np.outer(sk, d)
                dp[m] = d
            else:
                c, phi0 = data
                phi = phi0 + sk / r
                cs, sn = np.cos(phi), np.sin(phi)
                p[m] = c + r * np.stack([cs, sn], axis=1)
                dp[m] = np.stack([-sn, cs], axis=1)
                ddp[m] = np.stack([-cs, -sn], axis=1) / r
        return p, dp, ddp

    if timing == "cruise":
        def arc_timing(t):
            s, sd, sdd, _ = _cruise_timing(t, total, duration, ramp_time, order)
            i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(pieces) - 1)
            return i, s - cum[i], sd, sdd

        v_cruise = total / (duration - ramp_time)
        # times at which the joints are reached (invert the monotone arc-length law)
        tt = np.linspace(0.0, duration, 200001)
        s_tt = _cruise_timing(tt, total, duration, ramp_time, order)[0]
        joint_times = np.interp(cum, s_tt, tt)
        joint_times[0], joint_times[-1] = 0.0, duration
    else:
        knots = np.concatenate([[0.0], np.cumsum(lengths) / total * duration])

        def arc_timing(t):
            i, S, dS, ddS = _rest_to_rest(t, knots, order)
            return i, lengths[i] * S, lengths[i] * dS, lengths[i] * ddS

        v_cruise = None
        joint_times = knots

    def ev(t):
        t = np.asarray(t, dtype=float)
        i, sig, sd, sdd = arc_timing(t)
        p2, dp2, ddp2 = piece_eval(i, sig)
        n = t.size
        p = np.column_stack([p2, np.full(n, center[2]) + z_rate * t])
        dp = np.column_stack([dp2, np.zeros(n)])
        ddp = np.column_stack([ddp2, np.zeros(n)])
        pos, vel, acc = _compose(p, dp, ddp, sd, sdd)
        vel[:, 2] += z_rate
        return pos, vel, acc

    joint_xy = np.array([piece_eval(np.array([k]), np.array([0.0]))[0][0] for k in range(len(pieces))])
    joint_xy = np.vstack([joint_xy, joint_xy[:1]])
    waypoints = np.column_stack([joint_xy, center[2] + z_rate * joint_times])
    params = dict(size=size, corner_radius=corner_radius, duration=duration, z_rate=z_rate,
                  center=tuple(center), timing=timing, ramp_time=ramp_time, order=order, dt=dt,
                  path_length=total, cruise_speed=v_cruise)
    return _build("circle_square", ev, duration, dt, waypoints=waypoints,
                  breaks=joint_times[1:-1], params=params)


def hover(point: ArrayLike = (0.0, 0.0, 0.0), duration: float = 10.0, dt: float = DT) -> Reference:
    """Constant reference: hold ``point`` for ``duration`` (regulation, trim tests)."""
    point = _vec("point", point)
    duration = _positive("duration", duration)
    dt = _positive("dt", dt)

    def ev(t):
        n = np.asarray(t).size
        return np.tile(point, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))

    return _build("hover", ev, duration, dt, waypoints=point[None, :],
                  params=dict(point=tuple(point), duration=duration, dt=dt))
