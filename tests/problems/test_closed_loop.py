"""The closed loop: LQR against its analytic linear response, saturation, failure recording,
and the quasi-static reference as an exact solution of the equations of motion."""
import numpy as np
import pytest

from bench.metrics import run_metrics
from bench.sim import simulate
from problems.actuators import Actuators, Mixer
from problems.controllers import make_controller
from problems.controllers.base import ControlOutput, Controller
from problems.reference_state import state_reference
from problems.scenarios import Scenario, get_scenario
from problems.systems import make_system


def hover_scenario(system="one", **kw):
    base = dict(name="test-hover", description="hover", system=system, reference="hover",
                duration=2.0, Q=(1.0,) * 36, R=(1.0,) * 12, rotor_limits=False)
    base.update(kw)
    return Scenario(**base)


@pytest.mark.parametrize("system", ["one", "two"])
def test_lqr_nonlinear_loop_matches_linear_closed_loop(system):
    """From a tiny offset about hover the plant under LQR follows x_{k+1} = (A - B K) x_k."""
    inst = hover_scenario(system).build()
    ctl = make_controller("lqr", inst)
    eps = 1e-4
    rng = np.random.default_rng(0)
    dx0 = eps * rng.standard_normal(inst.system.nx)
    inst.__dict__["x0"] = inst.trim.x + dx0  # override the cached initial state
    trace = simulate(inst, ctl, n_steps=100, substeps=8)
    Acl = ctl.A - ctl.B @ ctl.K
    dx = dx0.copy()
    for k in range(101):
        np.testing.assert_allclose(trace.x[k] - inst.trim.x, dx, atol=50 * eps**2 + 1e-9,
                                   err_msg=f"step {k}")
        dx = Acl @ dx
    assert np.max(np.abs(trace.x[50] - inst.trim.x)) > 1e-6  # not trivially at rest


def test_mixer_roundtrip_and_limits():
    m = Mixer()
    assert m.thrust_max == pytest.approx(6.11e-8 * (700 * 60 / (2 * np.pi)) ** 2)
    assert m.thrust_max == pytest.approx(2.73, abs=0.01)
    u = np.array([6.0, 0.05, -0.03, 0.01])
    np.testing.assert_allclose(m.matrix @ m.rotor_thrusts(u), u, atol=1e-12)
    np.testing.assert_allclose(m.saturate(u), u, atol=1e-12)  # inside the limits: unchanged
    big = np.array([20.0, 1.0, -1.0, 0.5])
    f = m.rotor_thrusts(m.saturate(big))
    assert np.all(f <= m.thrust_max + 1e-12) and np.all(f >= -1e-12)
    np.testing.assert_allclose(np.abs(m.rotor_speeds(m.saturate(big))).max(), 700.0, rtol=1e-9)


def test_plant_never_exceeds_rotor_limits():
    """A controller commanding far too much is saturated at the rotors, every step."""

    class Wild(Controller):
        name, description = "wild", "random huge inputs"

        def setup(self):
            self.rng = np.random.default_rng(1)

        def control(self, k, x):
            return ControlOutput(u=self.inst.trim.u + self.rng.normal(0, [8, 0.5, 0.5, 0.2] * self.system.n_quads))

    inst = hover_scenario("two", rotor_limits=True).build()
    trace = simulate(inst, Wild(inst), n_steps=30)
    acts = inst.actuators
    assert np.max(acts.violation(trace.u_cmd)) > 1.0  # it did ask for too much
    assert np.max(acts.violation(trace.u_applied)) < 1e-9
    assert np.max(np.abs(acts.rotor_speeds(trace.u_applied))) <= 700 + 1e-6
    assert run_metrics(inst, trace)["max_input_violation"] < 1e-9


def test_nan_state_raises_clear_error_and_run_records_it():
    inst = get_scenario("t4.2-three-doors").build()
    ctl = make_controller("lqr", inst)
    bad = inst.x0.copy()
    bad[inst.system.x_index("beta1")] = np.nan
    with pytest.raises(ValueError, match="non-finite state at step 3.*beta1"):
        ctl(3, bad)

    class Poisoned(Controller):
        name, description = "poisoned", "returns NaN inputs at step 5"

        def control(self, k, x):
            return ControlOutput(u=np.full(self.system.nu, np.nan) if k == 5 else self.inst.trim.u)

    trace = simulate(inst, Poisoned(inst), n_steps=20)
    assert trace.status == "error" and "step 5" in trace.message and trace.n_steps == 5
    row = run_metrics(inst, trace)
    assert row["status"] == "error" and row["n_steps"] == 5


@pytest.mark.parametrize("system", ["one", "two", "two-single", "three"])
def test_quasi_static_reference_is_a_relative_equilibrium(system):
    """For a constant payload acceleration a, the quasi-static state and input satisfy the
    equations of motion exactly: the payload accelerates at a, every angle stays put."""
    s = make_system(system)
    rng = np.random.default_rng(2)
    for _ in range(3):
        a = rng.uniform(-2, 2, 3)
        pos, vel = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
        X, U = state_reference(s, pos, vel, a[None], dt=0.02, mode="quasi_static")
        x, u = X[0], U[0]
        np.testing.assert_allclose(x[7::2], 0.0)  # a single sample has no angle rates
        xd = s.xdot(x, u)
        np.testing.assert_allclose(xd[1:6:2], a, atol=1e-9)  # payload acceleration
        np.testing.assert_allclose(xd[7::2], 0.0, atol=1e-9)  # no angular acceleration
        assert np.all(s.tensions(x, u) > 0)


def test_reference_state_hover_mode_is_the_trim_moved():
    inst = get_scenario("t4.3-spiral").build()
    X, U = inst.state_ref
    r = inst.reference
    np.testing.assert_allclose(X[:, 0:6:2], r.pos)
    np.testing.assert_allclose(X[:, 1:6:2], r.vel)
    np.testing.assert_allclose(X[:, 6:], np.tile(inst.trim.x[6:], (len(X), 1)))
    np.testing.assert_allclose(U, np.tile(inst.trim.u, (len(X), 1)))


def test_actuators_constraints_are_the_mixer_inverse():
    s = make_system("two")
    acts = Actuators.for_system(s)
    G, lo, hi = acts.input_constraints()
    u = s.trim().u
    np.testing.assert_allclose(G @ u, acts.rotor_thrusts(u))
    assert np.all(lo <= G @ u) and np.all(G @ u <= hi)  # hover is inside the limits
