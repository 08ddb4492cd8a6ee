"""The plant checked by independent means: conservation laws, Newton-Euler, closed forms,
finite differences. None of these re-runs the Lagrangian derivation."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from problems.models import PayloadSystem, rotation, euler_rate_jacobian

SYSTEMS = {
    "one-single": lambda: PayloadSystem.single(),
    "two-azel": lambda: PayloadSystem.two(convention="azel"),
    "two-single": lambda: PayloadSystem.two(convention="single"),
    "three-azel": lambda: PayloadSystem(n_quads=3, quad_mass=[0.5, 0.6, 0.45], cable_length=[1.0, 0.8, 1.2]),
}


@pytest.fixture(scope="module", params=list(SYSTEMS))
def system(request):
    return SYSTEMS[request.param]()


def swinging_state(system, rng, scale=0.3):
    """A random state near the trim with swinging cables and rotating quads."""
    x = system.trim().x.copy()
    x += scale * rng.standard_normal(system.nx)
    return x


def test_energy_conserved_in_free_fall(system):
    """Zero input: T + U constant over 2 s (tight-tolerance DOP853), relative drift < 1e-8."""
    rng = np.random.default_rng(1)
    x0 = swinging_state(system, rng)
    u0 = np.zeros(system.nu)
    sol = solve_ivp(lambda t, x: system.xdot(x, u0), (0, 2.0), x0, method="DOP853",
                    rtol=1e-13, atol=1e-13, dense_output=False, t_eval=np.linspace(0, 2, 21))
    assert sol.success
    energies = np.array([sum(system.energy(x)) for x in sol.y.T])
    scale = max(abs(energies[0]), system.energy(x0)[0])
    assert np.max(np.abs(energies - energies[0])) / scale < 1e-8
    # and the motion is not trivial: the kinetic energy changes
    kinetic = np.array([system.energy(x)[0] for x in sol.y.T])
    assert np.ptp(kinetic) > 1e-2


def test_energy_rate_equals_input_power(system):
    """dE/dt along xdot equals the power of thrusts, torques and disturbance forces."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = swinging_state(system, rng)
        u = system.trim().u + rng.standard_normal(system.nu)
        w = rng.standard_normal(system.nw)
        xd = system.xdot(x, u, w)
        h = 1e-6
        dE = (sum(system.energy(x + h * xd)) - sum(system.energy(x - h * xd))) / (2 * h)
        np.testing.assert_allclose(dE, system.input_power(x, u, w), rtol=1e-6, atol=1e-8)


def _body_accelerations_fd(system, x, u, w, h=1e-4):
    """World-frame accelerations of payload and quads by differencing positions along the flow."""
    def pos_at(dt):
        y = system.step(x, u, dt, substeps=20, w=w) if dt > 0 else x
        return y

    xm = solve_ivp(lambda t, y: system.xdot(y, u, w), (0, -h), x, rtol=1e-12, atol=1e-12, method="DOP853").y[:, -1]
    xp = solve_ivp(lambda t, y: system.xdot(y, u, w), (0, h), x, rtol=1e-12, atol=1e-12, method="DOP853").y[:, -1]
    (p0, q0), (pm, qm), (pp, qp) = (system.positions(y) for y in (x, xm, xp))
    return (pp - 2 * p0 + pm) / h**2, (qp - 2 * q0 + qm) / h**2


def test_newton_second_law_for_each_body(system):
    """Payload: mP a = sum T_K rho_K + w_P - mP g e3. Quad K: mK a = F_K - T_K rho_K + w_K - mK g e3.

    Accelerations by finite differences of the integrated positions (independent of the
    Lagrangian's mass matrix); tensions from the model's own per-quad Newton law along the
    cable only, so the payload equation and the quads' perpendicular components are checks.
    """
    rng = np.random.default_rng(3)
    e3 = np.array([0, 0, 1.0])
    for _ in range(3):
        x = swinging_state(system, rng, 0.2)
        u = system.trim().u + 0.5 * rng.standard_normal(system.nu)
        w = 0.3 * rng.standard_normal(system.nw)
        a_p, a_q = _body_accelerations_fd(system, x, u, w)
        tension = system.tensions(x, u, w)
        rho, dirs = system.cable_directions(x), system.thrust_directions(x)
        lhs = system.payload_mass * a_p
        rhs = (tension[:, None] * rho).sum(0) + w[:3] - system.payload_mass * system.g * e3
        np.testing.assert_allclose(lhs, rhs, atol=2e-5)
        for k, quad in enumerate(system.quads):
            force = u[4 * k] * dirs[k] - tension[k] * rho[k] + w[3 + 3 * k: 6 + 3 * k] - quad.mass * system.g * e3
            np.testing.assert_allclose(quad.mass * a_q[k], force, atol=2e-5)


def test_euler_rotation_equations(system):
    """Each quad's attitude obeys I dOmega/dt + Omega x I Omega = M (body frame)."""
    rng = np.random.default_rng(4)
    for _ in range(3):
        x = swinging_state(system, rng)
        u = system.trim().u + rng.standard_normal(system.nu)
        xd = system.xdot(x, u)
        q, qd = system.split_state(x)
        _, qdd = system.split_state(xd)
        for k, quad in enumerate(system.quads):
            phi, theta, _ = q[5 + 5 * k: 8 + 5 * k]
            eta_d = qd[5 + 5 * k: 8 + 5 * k]
            eta_dd = qdd[5 + 5 * k: 8 + 5 * k]
            J = euler_rate_jacobian(phi, theta)
            h = 1e-6
            Jdot = (euler_rate_jacobian(phi + h * eta_d[0], theta + h * eta_d[1])
                    - euler_rate_jacobian(phi - h * eta_d[0], theta - h * eta_d[1])) / (2 * h)
            omega = J @ eta_d
            omega_dot = J @ eta_dd + Jdot @ eta_d
            I = np.diag(quad.inertia)
            np.testing.assert_allclose(I @ omega_dot + np.cross(omega, I @ omega), u[4 * k + 1: 4 * k + 4],
                                       atol=1e-6)


def test_trim_single_quad_closed_form():
    s = PayloadSystem.single()
    x, u = s.trim()
    assert s.trim().residual < 1e-10
    np.testing.assert_allclose(u, [(0.2 + 0.5) * 9.81, 0, 0, 0], atol=1e-12)
    _, quads = s.positions(x)
    np.testing.assert_allclose(quads[0], [0, 0, 1.0], atol=1e-12)


@pytest.mark.parametrize("convention", ["azel", "single"])
def test_trim_two_quads_45deg_closed_form(convention):
    """Two symmetric quads on 45 deg cables (Table 4.1): 5.967 N each, tilted 9.46 deg."""
    s = PayloadSystem.two(convention=convention)
    trim = s.trim()
    assert trim.residual < 1e-10
    tension = 0.2 * 9.81 / (2 * np.sin(np.pi / 4))
    horizontal, vertical = tension * np.cos(np.pi / 4), 0.5 * 9.81 + tension * np.sin(np.pi / 4)
    np.testing.assert_allclose(trim.u[[0, 4]], np.hypot(horizontal, vertical), rtol=1e-12)
    np.testing.assert_allclose(trim.u[[0, 4]], 5.967, atol=5e-4)
    tilt = np.degrees(np.arccos(s.thrust_directions(trim.x)[:, 2]))
    np.testing.assert_allclose(tilt, 9.46, atol=5e-3)
    np.testing.assert_allclose(trim.tensions, tension, rtol=1e-12)
    np.testing.assert_allclose(s.tensions(trim.x, trim.u), tension, rtol=1e-9)


def test_trim_chapter6_point_and_three_quads():
    s = PayloadSystem.two(convention="single")
    trim = s.trim(np.radians([[45, 0], [135, 0]]), yaw=0.3)
    assert trim.residual < 1e-10
    s3 = PayloadSystem(n_quads=3)
    t3 = s3.trim(payload_position=(1, 2, 3))
    assert t3.residual < 1e-10 and np.all(t3.tensions > 0)


def test_trim_infeasible_formations_raise():
    with pytest.raises(ValueError, match="no taut-cable equilibrium"):
        PayloadSystem.single().trim([[np.radians(80), 0.0]])
    with pytest.raises(ValueError, match="no taut-cable equilibrium"):  # both quads on the same side
        PayloadSystem.two().trim(np.radians([[0, 45], [10, 45]]))
    with pytest.raises(ValueError, match="no taut-cable equilibrium"):  # cables pointing down
        PayloadSystem.two().trim(np.radians([[0, -45], [180, -45]]))
    with pytest.raises(ValueError, match="singular"):
        PayloadSystem(1, convention="azel").trim()


def test_linearization_matches_finite_differences(system):
    rng = np.random.default_rng(5)
    x = swinging_state(system, rng)
    u = system.trim().u + 0.3 * rng.standard_normal(system.nu)
    A, B = system.linearize(x, u)
    h = 1e-6
    A_fd = np.column_stack([(system.xdot(x + h * e, u) - system.xdot(x - h * e, u)) / (2 * h)
                            for e in np.eye(system.nx)])
    B_fd = np.column_stack([(system.xdot(x, u + h * e) - system.xdot(x, u - h * e)) / (2 * h)
                            for e in np.eye(system.nu)])
    np.testing.assert_allclose(A, A_fd, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(B, B_fd, atol=1e-6, rtol=1e-6)


def test_zoh_pair_matches_integrated_linear_system(system):
    """The discrete pair propagates the continuous linear system exactly."""
    x, u = system.trim()
    A, B = system.linearize(x, u)
    dt = 0.02
    Ad, Bd = system.linearize(x, u, dt=dt)
    rng = np.random.default_rng(6)
    dx, du = 0.1 * rng.standard_normal(system.nx), rng.standard_normal(system.nu)
    sol = solve_ivp(lambda t, z: A @ z + B @ du, (0, dt), dx, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Ad @ dx + Bd @ du, sol.y[:, -1], atol=1e-10)
    # affine discretisation away from trim reduces to the same pair at the trim
    Ad2, Bd2, cd = system.affine_discretize(x, u, dt)
    np.testing.assert_allclose(Ad2, Ad, atol=1e-12)
    np.testing.assert_allclose(Ad2 @ x + Bd2 @ u + cd, x, atol=1e-10)


def test_rk4_step_converges_to_tight_integration(system):
    rng = np.random.default_rng(8)
    x = swinging_state(system, rng, 0.2)
    u = system.trim().u + 0.2 * rng.standard_normal(system.nu)
    ref = solve_ivp(lambda t, z: system.xdot(z, u), (0, 0.02), x, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    err4 = np.max(np.abs(system.step(x, u, 0.02, substeps=1) - ref))
    err16 = np.max(np.abs(system.step(x, u, 0.02, substeps=4) - ref))
    assert err16 < 1e-6 and err16 < err4 / 100  # fourth order: 4x smaller step, ~256x smaller error


def test_batched_xdot_equals_loop(system):
    rng = np.random.default_rng(9)
    X = np.array([swinging_state(system, rng) for _ in range(4)])
    U = system.trim().u + rng.standard_normal((4, system.nu))
    np.testing.assert_allclose(system.xdot(X, U), np.array([system.xdot(x, u) for x, u in zip(X, U)]), atol=1e-12)


def test_rotation_and_names():
    R = rotation(0.1, -0.2, 0.3)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
    s = PayloadSystem.two()
    assert (s.nx, s.nu) == (26, 8) and len(s.state_names) == 26 and len(s.input_names) == 8
    assert s.state_names[:4] == ["xP", "dxP", "yP", "dyP"] and s.state_names[6:8] == ["alpha1", "dalpha1"]
    assert s.input_names[4:] == ["Fz2", "Mx2", "My2", "Mz2"]
    s1 = PayloadSystem.single()
    assert (s1.nx, s1.nu) == (16, 4)


@pytest.mark.parametrize("bad, match", [
    (dict(quad_mass=0.0), "quad_mass"),
    (dict(quad_mass=-1.0), "quad_mass"),
    (dict(cable_length=0.0), "cable_length"),
    (dict(payload_mass=float("nan")), "payload_mass"),
    (dict(convention="polar"), "convention"),
    (dict(n_quads=0), "n_quads"),
    (dict(n_quads=2, quad_mass=[0.5, 0.5, 0.5]), "quad_mass"),
    (dict(inertia=(1e-3, -1e-3, 1e-3)), "inertia"),
])
def test_bad_parameters_raise(bad, match):
    kw = dict(n_quads=1)
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        PayloadSystem(**kw)


def test_bad_state_and_input_raise():
    s = PayloadSystem.single()
    x, u = s.trim()
    with pytest.raises(ValueError, match="x must have 16"):
        s.xdot(x[:-1], u)
    with pytest.raises(ValueError, match="u must have 4"):
        s.xdot(x, np.zeros(8))
    bad = x.copy(); bad[3] = np.nan
    with pytest.raises(ValueError, match="x contains NaN"):
        s.step(bad, u, 0.02)
    with pytest.raises(ValueError, match="dt"):
        s.linearize(x, u, dt=-0.1)
