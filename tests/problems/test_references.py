"""Tests of problems/references.py: exact derivatives, continuity, waypoints, the
thesis' starting points, feasibility bounds, window/at, and parameter validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from problems import references as R
from problems.references import (
    DT,
    FEASIBLE_ACC,
    FEASIBLE_SPEED,
    REFERENCES,
    Reference,
    make_reference,
    smoothstep,
)

# (id, name, params, acc_smooth): acc_smooth=False where the acceleration (or, for
# order 2, the jerk) is allowed to jump at ``breaks`` so the central differences that
# straddle a break are excluded from the O(dt^2) checks.
CASES = [
    ("square", "three_doors_square", {}, True),
    ("square-o2", "three_doors_square", {"order": 2}, "jerk"),
    ("eight", "eight", {}, True),
    ("eight-ramp", "eight", {"ramp_time": 4.0}, True),
    ("eight-ch6", "eight", {"size": 0.0, "amplitude_rate": 0.1, "period": 2 * math.pi / 0.3,
                            "duration": 30.0, "aspect": 0.5}, True),
    ("spiral", "spiral", {}, True),
    ("spiral-ramp-cw", "spiral", {"ramp_time": 5.0, "clockwise": True}, True),
    ("star", "star", {}, True),
    ("star-o2", "star", {"order": 2}, "jerk"),
    ("circle_square", "circle_square", {}, False),
    ("circle_square-rest", "circle_square", {"timing": "rest"}, True),
    ("hover", "hover", {"point": (0.5, -0.2, 1.0), "duration": 5.0}, True),
]
IDS = [c[0] for c in CASES]


@pytest.fixture(scope="module", params=CASES, ids=IDS)
def case(request):
    cid, name, params, smooth = request.param
    return cid, make_reference(name, **params), smooth, (name, params)


def _near_break(ref: Reference, width: float) -> np.ndarray:
    """Mask of samples within ``width`` of a break."""
    mask = np.zeros(len(ref), dtype=bool)
    if ref.breaks is not None:
        for b in ref.breaks:
            mask |= np.abs(ref.t - b) < width
    return mask


def _fd_errors(ref: Reference, smooth):
    """Max central-difference errors (pos -> vel, vel -> acc) at interior samples."""
    dt = ref.dt
    fd_v = (ref.pos[2:] - ref.pos[:-2]) / (2 * dt)
    fd_a = (ref.vel[2:] - ref.vel[:-2]) / (2 * dt)
    near = _near_break(ref, 1.01 * dt)[1:-1]
    keep_v = ~near if smooth is False else np.ones_like(near)
    keep_a = ~near if smooth is not True else np.ones_like(near)
    ev = np.max(np.abs(fd_v - ref.vel[1:-1])[keep_v]) if keep_v.any() else 0.0
    ea = np.max(np.abs(fd_a - ref.acc[1:-1])[keep_a]) if keep_a.any() else 0.0
    return ev, ea


# --------------------------------------------------------------------------------------
# generic properties, every case
# --------------------------------------------------------------------------------------
def test_registry_names():
    assert set(REFERENCES) == {"three_doors_square", "eight", "spiral", "star", "circle_square", "hover"}


def test_sampling_grid(case):
    _, ref, _, _ = case
    n = len(ref)
    assert ref.t.shape == (n,) and ref.pos.shape == ref.vel.shape == ref.acc.shape == (n, 3)
    assert ref.dt == pytest.approx(DT)
    np.testing.assert_allclose(ref.t, np.arange(n) * DT, atol=1e-12)
    assert ref.t[0] == 0.0
    assert ref.duration == pytest.approx(ref.params["duration"], abs=DT)
    assert not ref.pos.flags.writeable


def test_derivatives_match_central_differences(case):
    """vel = d pos/dt and acc = d vel/dt: central differences of the samples agree to
    O(dt^2), and halving dt divides the error by ~4 (it would not if vel/acc were
    themselves finite differences or off by a constant factor)."""
    cid, ref, smooth, (name, params) = case
    ev, ea = _fd_errors(ref, smooth)
    # |FD - f'| <= dt^2/6 max|f'''|; jerk and snap of these slow references are < 1
    # and < 2 (units m/s^3, m/s^4): 2.0 * dt^2 leaves a margin of 10.
    assert ev <= 2.0 * ref.dt**2, (cid, ev)
    assert ea <= 2.0 * ref.dt**2, (cid, ea)
    fine = make_reference(name, **dict(params, dt=ref.dt / 2))
    ev2, ea2 = _fd_errors(fine, smooth)
    for e, e2 in ((ev, ev2), (ea, ea2)):
        if e > 1e-9:  # not already exact (straight lines with constant speed, hover)
            assert e / max(e2, 1e-300) > 3.0, (cid, e, e2)


def test_derivatives_match_exact_evaluator(case):
    """at() is the exact analytic evaluator: a fine central difference of at() agrees
    with the sampled vel/acc to 1e-6 (away from breaks where acc may jump)."""
    _, ref, smooth, _ = case
    h = 1e-4
    k = np.arange(1, len(ref) - 1, 7)
    if smooth is not True:
        k = k[~_near_break(ref, 2 * h)[k]]
    t = ref.t[k]
    p_hi, v_hi, _ = ref.at(t + h)
    p_lo, v_lo, _ = ref.at(t - h)
    np.testing.assert_allclose((p_hi - p_lo) / (2 * h), ref.vel[k], atol=1e-6)
    np.testing.assert_allclose((v_hi - v_lo) / (2 * h), ref.acc[k], atol=1e-6)
    p, v, a = ref.at(t)
    np.testing.assert_allclose(p, ref.pos[k], atol=1e-12)
    np.testing.assert_allclose(v, ref.vel[k], atol=1e-12)
    np.testing.assert_allclose(a, ref.acc[k], atol=1e-12)


def _max_acc_step(ref: Reference, skip_breaks: bool) -> float:
    da = np.linalg.norm(np.diff(ref.acc, axis=0), axis=1)
    if skip_breaks:
        da = da[~_near_break(ref, 1.01 * ref.dt)[1:]]
    return float(da.max())


def test_continuity(case):
    """No position jumps beyond vmax*dt, velocity steps within amax*dt, and the
    acceleration continuous: its largest step halves when dt halves (a jump would
    not shrink). circle_square cruise: acc may jump at the joints only, by v^2/r."""
    cid, ref, smooth, (name, params) = case
    dt = ref.dt
    dp = np.linalg.norm(np.diff(ref.pos, axis=0), axis=1)
    dv = np.linalg.norm(np.diff(ref.vel, axis=0), axis=1)
    assert dp.max() <= ref.max_speed * dt * 1.01 + 1e-12, cid  # no position jumps
    assert dv.max() <= ref.max_acc * dt * 1.05 + 1e-12, cid  # velocity continuous
    skip = smooth is False
    da = _max_acc_step(ref, skip)
    if da > 1e-9:
        fine = make_reference(name, **dict(params, dt=dt / 2))
        assert da / _max_acc_step(fine, skip) > 1.6, cid
    if skip:
        jumps = np.linalg.norm(np.diff(ref.acc, axis=0), axis=1).max()
        v = ref.params["cruise_speed"]
        assert jumps <= v**2 / ref.params["corner_radius"] + 0.01, cid


def test_within_feasibility_bounds(case):
    cid, ref, _, _ = case
    assert ref.max_speed <= FEASIBLE_SPEED, (cid, ref.max_speed)
    assert ref.max_acc <= FEASIBLE_ACC, (cid, ref.max_acc)


def test_passes_through_waypoints(case):
    cid, ref, _, _ = case
    assert ref.waypoints is not None and len(ref.waypoints) >= 1
    d = np.linalg.norm(ref.pos[None, :, :] - ref.waypoints[:, None, :], axis=2).min(axis=1)
    assert d.max() <= ref.max_speed * ref.dt / 2 + 1e-9, (cid, d.max())


# --------------------------------------------------------------------------------------
# shape-specific checks against independent geometry / the thesis' numbers
# --------------------------------------------------------------------------------------
def test_spiral_starts_at_1_0_0_and_climbs_0p1():
    ref = make_reference("spiral")
    np.testing.assert_allclose(ref.pos[0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.vel[:, 2], 0.1, atol=1e-12)
    np.testing.assert_allclose(ref.pos[:, 2], 0.1 * ref.t, atol=1e-12)
    np.testing.assert_allclose(np.hypot(ref.pos[:, 0], ref.pos[:, 1]), 1.0, atol=1e-12)
    assert ref.duration == pytest.approx(30.0)
    # three counter-clockwise turns in 30 s
    ang = np.unwrap(np.arctan2(ref.pos[:, 1], ref.pos[:, 0]))
    assert ang[-1] - ang[0] == pytest.approx(3 * 2 * math.pi, abs=1e-9)
    np.testing.assert_allclose(ref.waypoints[:5, :2], [[1, 0], [0, 1], [-1, 0], [0, -1], [1, 0]], atol=1e-12)


def test_spiral_ramp_starts_at_rest_then_climbs_0p1():
    ref = make_reference("spiral", ramp_time=5.0)
    np.testing.assert_allclose(ref.pos[0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ref.vel[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.vel[ref.t >= 5.0, 2], 0.1, atol=1e-12)


def test_eight_shape():
    ref = make_reference("eight")
    np.testing.assert_allclose(ref.pos[0], [0.0, 0.0, 0.0], atol=1e-12)
    assert ref.duration == pytest.approx(40.0)
    np.testing.assert_allclose(ref.pos[:, 2], 0.1 * ref.t, atol=1e-12)
    assert ref.pos[:, 0].max() == pytest.approx(1.0, abs=1e-6)
    assert ref.pos[:, 0].min() == pytest.approx(-1.0, abs=1e-6)
    assert ref.pos[:, 1].max() == pytest.approx(1.0, abs=1e-4)
    assert ref.pos[:, 1].min() == pytest.approx(-1.0, abs=1e-4)
    # crosses the centre every half period (10 s), in opposite x directions
    for tc in (0.0, 10.0, 20.0, 30.0, 40.0):
        p, v, _ = ref.at(tc)
        np.testing.assert_allclose(p[:2], 0.0, atol=1e-12)
    assert ref.at(0.0)[1][0] > 0 and ref.at(10.0)[1][0] < 0
    # it is an eight, not the printed straight line x = y
    assert np.max(np.abs(ref.pos[:, 0] - ref.pos[:, 1])) > 0.5


def test_eight_ch6_variant_grows():
    ref = make_reference("eight", size=0.0, amplitude_rate=0.1, period=2 * math.pi / 0.3, duration=30.0)
    np.testing.assert_allclose(ref.pos[0], 0.0, atol=1e-12)
    amp = np.abs(ref.pos[:, 0]) / np.maximum(0.1 * ref.t, 1e-12)
    assert np.all(amp <= 1 + 1e-9)
    # documented: with aspect 1 this chapter-6 variant exceeds the bounds
    assert ref.max_speed > FEASIBLE_SPEED


def test_three_doors_square_geometry():
    ref = make_reference("three_doors_square")
    c = np.array([[0, 0, 0.2], [2, 0, 0.7], [2, 2, 1.2], [0, 2, 0.7], [0, 0, 0.2]])
    doors = (c[:3] + c[1:4]) / 2
    np.testing.assert_allclose(ref.pos[0], [0.0, 0.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(ref.pos[-1], [0.0, 0.0, 0.2], atol=1e-12)
    assert ref.pos[:, 2].min() == pytest.approx(0.2) and ref.pos[:, 2].max() == pytest.approx(1.2)
    np.testing.assert_allclose(ref.params["doors"], doors, atol=1e-12)
    # corners at 10 s intervals, at rest; doors at mid-side
    for k, tc in enumerate((0.0, 10.0, 20.0, 30.0, 40.0)):
        p, v, a = ref.at(tc)
        np.testing.assert_allclose(p, c[k], atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    for k, tc in enumerate((5.0, 15.0, 25.0)):
        np.testing.assert_allclose(ref.at(tc)[0], doors[k], atol=1e-12)
    # straight sides: every sample lies on the segment of its side
    for k in range(4):
        m = (ref.t >= 10 * k) & (ref.t <= 10 * (k + 1))
        d = c[k + 1] - c[k]
        rel = ref.pos[m] - c[k]
        cross = np.cross(rel, d)
        np.testing.assert_allclose(cross, 0.0, atol=1e-12)


def test_star_geometry():
    ref = make_reference("star")
    ang = np.deg2rad([90, 150, 210, 270, 330, 30, 90])
    rad = np.array([1, 0.25, 1, 0.25, 1, 0.25, 1])
    verts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    np.testing.assert_allclose(ref.pos[:, 2], 0.1 * ref.t, atol=1e-12)
    for k, tc in enumerate(np.arange(7) * 5.0):
        p, v, a = ref.at(tc)
        np.testing.assert_allclose(p[:2], verts[k], atol=1e-12)
        np.testing.assert_allclose(v, [0.0, 0.0, 0.1], atol=1e-12)  # rest in x-y, climbing
        np.testing.assert_allclose(a, 0.0, atol=1e-12)
    assert len(ref.breaks) == 5  # six straight segments
    # three outward tips
    r_xy = np.hypot(ref.pos[:, 0], ref.pos[:, 1])
    assert r_xy.max() == pytest.approx(1.0) and r_xy.min() == pytest.approx(0.25)


def _rounded_square_distance(xy, h=1.0, r=0.5):
    """Signed distance to the boundary of a square of half-side h with corner radius r."""
    q = np.abs(xy) - (h - r)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0.0)
    return outside + inside - r


@pytest.mark.parametrize("timing", ["cruise", "rest"])
def test_circle_square_geometry(timing):
    ref = make_reference("circle_square", timing=timing)
    np.testing.assert_allclose(_rounded_square_distance(ref.pos[:, :2]), 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.pos[:, 2], 0.1 * ref.t, atol=1e-12)
    np.testing.assert_allclose(ref.pos[0, :2], ref.pos[-1, :2], atol=1e-12)  # closed loop
    np.testing.assert_allclose(ref.vel[0], [0, 0, 0.1], atol=1e-12)  # starts at rest in x-y
    np.testing.assert_allclose(ref.vel[-1], [0, 0, 0.1], atol=1e-12)
    assert len(ref.breaks) == 7  # 8 segments: 4 lines + 4 arcs
    assert ref.params["path_length"] == pytest.approx(4 * 1.0 + 2 * math.pi * 0.5)
    assert len(ref.waypoints) == 9


def test_circle_square_cruise_speed_constant():
    ref = make_reference("circle_square")
    m = (ref.t > 3.0 + 1e-9) & (ref.t < 27.0 - 1e-9)
    speed_xy = np.linalg.norm(ref.vel[m, :2], axis=1)
    np.testing.assert_allclose(speed_xy, ref.params["cruise_speed"], rtol=1e-12)
    assert ref.params["cruise_speed"] == pytest.approx((4 + math.pi) / 27.0)


def test_hover_is_constant():
    ref = make_reference("hover", point=(1.0, 2.0, 3.0), duration=2.0)
    assert len(ref) == 101
    np.testing.assert_allclose(ref.pos, np.tile([1.0, 2.0, 3.0], (101, 1)))
    assert np.all(ref.vel == 0) and np.all(ref.acc == 0)


def test_smoothstep_end_conditions():
    for order in range(1, 6):
        poly = R._smoothstep_poly(order)
        assert poly(0.0) == pytest.approx(0.0) and poly(1.0) == pytest.approx(1.0)
        for d in range(1, order + 1):
            assert poly.deriv(d)(0.0) == pytest.approx(0.0, abs=1e-9)
            assert poly.deriv(d)(1.0) == pytest.approx(0.0, abs=1e-9)
        assert poly(0.5) == pytest.approx(0.5)
    S, dS, ddS = smoothstep(np.array([-1.0, 0.5, 2.0]), order=2)
    np.testing.assert_allclose(S, [0.0, 0.5, 1.0])
    assert dS[1] == pytest.approx(1.875)  # minimum-jerk peak speed factor


# --------------------------------------------------------------------------------------
# window / at / interleaved
# --------------------------------------------------------------------------------------
def test_window_inside_is_a_slice():
    ref = make_reference("eight")
    w = ref.window(100, 50)
    assert len(w) == 50
    np.testing.assert_array_equal(w.t, ref.t[100:150])
    np.testing.assert_array_equal(w.pos, ref.pos[100:150])
    np.testing.assert_array_equal(w.vel, ref.vel[100:150])
    np.testing.assert_array_equal(w.acc, ref.acc[100:150])
    p, v, a = w.at(w.t[10] + 0.005)
    pe, ve, ae = ref.at(w.t[10] + 0.005)
    np.testing.assert_allclose(p, pe), np.testing.assert_allclose(v, ve), np.testing.assert_allclose(a, ae)


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_window_past_end_holds_last_sample(name):
    ref = make_reference(name)
    n_in = 5
    k = len(ref) - n_in
    w = ref.window(k, 20)
    assert len(w) == 20
    np.testing.assert_array_equal(w.pos[:n_in], ref.pos[k:])
    for arr, src in ((w.pos, ref.pos), (w.vel, ref.vel), (w.acc, ref.acc)):
        np.testing.assert_array_equal(arr[n_in:], np.tile(src[-1], (15, 1)))
    np.testing.assert_allclose(np.diff(w.t), ref.dt, atol=1e-12)  # times keep advancing
    # a window that starts beyond the end is the last sample, held
    w2 = ref.window(len(ref) + 10, 3)
    np.testing.assert_array_equal(w2.pos, np.tile(ref.pos[-1], (3, 1)))
    # at() past the end of the window and past the end of the reference hold too
    p, v, a = w.at(w.t[-1] + 1.0)
    np.testing.assert_array_equal(p, ref.pos[-1])
    p, v, a = w.at(w.t[n_in] + 0.5 * ref.dt)
    np.testing.assert_array_equal(p, ref.pos[-1])
    np.testing.assert_array_equal(v, ref.vel[-1])


def test_window_rest_zeroes_velocity_past_end():
    ref = make_reference("spiral")
    w = ref.window(len(ref) - 2, 6, rest=True)
    np.testing.assert_array_equal(w.vel[:2], ref.vel[-2:])
    assert np.all(w.vel[2:] == 0) and np.all(w.acc[2:] == 0)
    np.testing.assert_array_equal(w.pos[2:], np.tile(ref.pos[-1], (4, 1)))


@pytest.mark.parametrize("k,n,param", [(-1, 5, "k"), (0, 0, "n"), (1.5, 5, "k"), (0, 2.0, "n")])
def test_window_bad_arguments(k, n, param):
    with pytest.raises(ValueError, match=rf"^{param} "):
        make_reference("hover").window(k, n)


def test_at_clamps_and_interpolates_without_evaluator():
    ref = make_reference("spiral")
    bare = Reference(name="spiral", t=ref.t, pos=ref.pos, vel=ref.vel, acc=ref.acc, dt=ref.dt)
    tq = np.linspace(0.0, 30.0, 777)
    p, v, a = bare.at(tq)
    pe, ve, ae = ref.at(tq)
    np.testing.assert_allclose(p, pe, atol=1e-7)  # cubic Hermite: O(dt^4)
    np.testing.assert_allclose(v, ve, atol=1e-5)
    np.testing.assert_allclose(a, ae, atol=1e-3)
    np.testing.assert_array_equal(bare.at(-5.0)[0], ref.pos[0])
    np.testing.assert_array_equal(bare.at(99.0)[0], ref.pos[-1])
    assert bare.at(1.0)[0].shape == (3,)


def test_interleaved_matches_state_order():
    ref = make_reference("eight")
    x = ref.interleaved()
    assert x.shape == (len(ref), 6)
    np.testing.assert_array_equal(x[:, 0], ref.pos[:, 0])
    np.testing.assert_array_equal(x[:, 1], ref.vel[:, 0])
    np.testing.assert_array_equal(x[:, 4], ref.pos[:, 2])
    np.testing.assert_array_equal(x[:, 5], ref.vel[:, 2])


def test_reference_constructor_validates_shapes():
    t = np.arange(3) * DT
    with pytest.raises(ValueError, match="pos"):
        Reference(name="x", t=t, pos=np.zeros((2, 3)), vel=np.zeros((3, 3)), acc=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="dt"):
        Reference(name="x", t=t, pos=np.zeros((3, 3)), vel=np.zeros((3, 3)), acc=np.zeros((3, 3)), dt=0.0)


# --------------------------------------------------------------------------------------
# parameter validation
# --------------------------------------------------------------------------------------
def test_unknown_name():
    with pytest.raises(ValueError, match="unknown reference 'circle'"):
        make_reference("circle")


def test_unknown_parameter_is_named():
    with pytest.raises(ValueError, match="radius"):
        make_reference("eight", radius=2.0)


BAD = [
    (name, param, value)
    for name in ("three_doors_square", "eight", "spiral", "star", "circle_square", "hover")
    for param, value in (("duration", 0.0), ("duration", -3.0), ("duration", float("nan")),
                         ("dt", 0.0), ("dt", -0.02), ("dt", "0.02"))
] + [
    ("three_doors_square", "size", 0.0),
    ("three_doors_square", "size", -2.0),
    ("three_doors_square", "start", (0.0, 0.0)),
    ("three_doors_square", "z_high", float("inf")),
    ("three_doors_square", "order", 0),
    ("eight", "size", -1.0),
    ("eight", "period", 0.0),
    ("eight", "aspect", 0.0),
    ("eight", "center", (0.0, 0.0, float("nan"))),
    ("eight", "ramp_time", -1.0),
    ("eight", "ramp_time", 100.0),
    ("eight", "amplitude_rate", -0.1),
    ("spiral", "radius", 0.0),
    ("spiral", "period", -10.0),
    ("spiral", "start", "origin"),
    ("spiral", "clockwise", "yes"),
    ("spiral", "z_rate", None),
    ("star", "size", 0.0),
    ("star", "inner_ratio", 1.0),
    ("star", "inner_ratio", 0.0),
    ("star", "order", 2.5),
    ("circle_square", "size", -2.0),
    ("circle_square", "corner_radius", 0.0),
    ("circle_square", "corner_radius", 1.5),
    ("circle_square", "timing", "fast"),
    ("circle_square", "ramp_time", 20.0),
    ("hover", "point", (1.0, 2.0)),
]


@pytest.mark.parametrize("name,param,value", BAD)
def test_bad_parameter_raises_value_error_naming_it(name, param, value):
    with pytest.raises(ValueError, match=param):
        make_reference(name, **{param: value})


def test_dt_larger_than_duration_rejected():
    with pytest.raises(ValueError, match="dt"):
        make_reference("hover", duration=0.01, dt=0.02)


def test_eight_zero_size_needs_growth():
    with pytest.raises(ValueError, match="size"):
        make_reference("eight", size=0.0)
