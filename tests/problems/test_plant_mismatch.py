"""Table 5.2's model-parameter change: the plant differs from the controllers' model."""
from __future__ import annotations

import numpy as np

from bench.sim import simulate
from problems.controllers import make_controller
from problems.scenarios import ScenarioInstance, get_scenario


def test_mismatch_changes_the_plant_not_the_model():
    inst = ScenarioInstance(get_scenario("t5.2-spiral"))
    nominal = ScenarioInstance(get_scenario("t5.2-spiral-nominal"))
    assert inst.plant.payload_mass == 0.24 and inst.system.payload_mass == 0.2
    assert nominal.plant is nominal.system
    ctl = make_controller("lqr", inst)
    assert ctl.system is inst.system  # the controller designs on Table 4.1's model
    # the same controller gains (same model) on both plants: the trajectories part
    K_nominal = make_controller("lqr", nominal).K
    np.testing.assert_array_equal(ctl.K, K_nominal)
    a = simulate(inst, ctl, n_steps=25)
    b = simulate(nominal, make_controller("lqr", nominal), n_steps=25)
    np.testing.assert_array_equal(a.u_cmd[0], b.u_cmd[0])  # same state, same model: same input
    # the heavier payload sags: after 0.5 s the payload is lower on the mismatched plant
    assert a.x[-1, 4] < b.x[-1, 4] - 1e-4
    # and the plant really is the heavier one: one step from the same state differs
    x, u = inst.trim
    assert not np.allclose(inst.plant.step(x, u, 0.02), inst.system.step(x, u, 0.02))
