"""The model's domain: what ends a closed loop as physically diverged (problems.domain)."""
from __future__ import annotations

import numpy as np
import pytest

from bench.sim import simulate
from problems.controllers import make_controller
from problems.domain import Domain, domain_violation
from problems.models import PayloadSystem
from problems.scenarios import ScenarioInstance, get_scenario


@pytest.fixture(scope="module", params=["one", "two"])
def system(request):
    return PayloadSystem.single() if request.param == "one" else PayloadSystem.two(convention="single")


def test_trim_is_inside(system):
    x, u = system.trim()
    assert domain_violation(system, x, u, ref_position=x[0:6:2]) is None


@pytest.mark.parametrize("angle, name", [(1.7, "phi1"), (-1.7, "theta1"), (np.pi, "phi1")])
def test_flipped_quad_is_flagged(system, angle, name):
    x, u = system.trim()
    x[system.x_index(name)] = angle
    why = domain_violation(system, x, u)
    assert why is not None and "tilted beyond 90 deg" in why


def test_quad_level_with_the_payload_is_flagged(system):
    x, u = system.trim()
    x[system.x_index("beta1")] = np.radians(87.0)  # "single": rho_z = sin(a) cos(b) = 0.052
    why = domain_violation(system, x, u)
    assert why is not None and "horizontal plane" in why
    x[system.x_index("beta1")] = np.radians(80.0)  # rho_z = 0.17: still a taut, lifting cable
    assert domain_violation(system, x, u) is None


def test_slack_cable_is_flagged(system):
    """An upward push on the payload larger than its weight makes the cables push (negative
    tension from each quad's Newton law, computed independently of the flag)."""
    x, u = system.trim()
    w = np.zeros(system.nw)
    w[2] = 3 * system.payload_mass * system.g
    assert np.min(system.tensions(x, u, w)) < 0
    why = domain_violation(system, x, u, w)
    assert why is not None and "slack" in why
    w[2] = 0.5 * system.payload_mass * system.g  # lighter push: the cables stay taut
    assert np.min(system.tensions(x, u, w)) > 0 and domain_violation(system, x, u, w) is None


def test_far_from_reference_and_non_finite(system):
    x, u = system.trim()
    ref = x[0:6:2] + [10.5, 0.0, 0.0]
    assert "from its reference" in domain_violation(system, x, u, ref_position=ref)
    assert domain_violation(system, x, u, ref_position=ref, domain=Domain(max_tracking_error=11.0)) is None
    x[1] = np.nan
    assert domain_violation(system, x, u) == "non-finite state"


def test_saturated_lqr_on_t51_spiral_is_diverged_with_its_reason():
    """Table 5.1's saturated LQR leaves the domain (quad 1 sinks to the payload's level) and
    the run says so, before the plant's integrator blows up."""
    inst = ScenarioInstance(get_scenario("t5.1-spiral"))
    tr = simulate(inst, make_controller("lqr", inst))
    assert tr.status == "diverged" and "horizontal plane" in tr.message
    assert np.all(np.abs(tr.x[:, 0:6:2]) < 10)  # stopped before the blow-up


@pytest.mark.parametrize("scenario, controller", [("t4.4-spiral-two", "lqr"), ("t6.1-star", "lqr"),
                                                  ("t4.2-three-doors", "pd")])
def test_completed_thesis_runs_are_not_flagged(scenario, controller):
    """Whole thesis runs that track well stay inside the domain for every step."""
    inst = ScenarioInstance(get_scenario(scenario))
    tr = simulate(inst, make_controller(controller, inst))
    assert tr.status == "completed", tr.message
    assert tr.n_steps == inst.n_steps


def test_tensions_hold_the_payload_at_the_trim(system):
    """Statics, independent of the Newton-law formula: at the trim the cable forces T_k rho_k
    on the payload balance its weight."""
    x, u = system.trim()
    T, rho = system.tensions(x, u), system.cable_directions(x)
    np.testing.assert_allclose(T @ rho, [0.0, 0.0, system.payload_mass * system.g], atol=1e-9)
    assert np.all(T > 0)
