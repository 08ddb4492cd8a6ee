"""Chapter 4's scenarios: Tables 4.2, 4.3 and 4.4 (PD, LQR, ILQR on one and two quads)."""
from dataclasses import replace

from problems.scenarios.base import SCENARIOS, Scenario, register

# the thesis' weights (see the package docstring for how printed entries map to states)
Q_ONE = (0.039, 5, 0.039, 5, 10, 50, 1.44, 0.00001, 0.65, 0.035, 0.65, 0.035, 1, 1, 1, 1)  # sec. 4.4
R_ONE = (10, 10, 1, 1)
Q_TWO = (100, 1, 100, 1, 100, 1) + (1,) * 15  # sec. 5.4.1: 21 entries printed for 26 states
R_TWO = (0.01, 0.1, 0.1, 0.1) * 2  # sec. 5.4.1: 14 entries printed for 8 inputs: thrust 0.01, torques 0.1

register(Scenario(
    name="t4.2-three-doors",
    description="Table 4.2: one quad through the 3-doors square, LQR vs PD",
    system="one", reference="three_doors_square", duration=40.0, Q=Q_ONE, R=R_ONE,
    controllers=("lqr", "pd"), table="4.2",
    thesis={"lqr": (0.026, 0.0238, 0.0123), "pd": (0.093, 0.106, 0.086)},
))
register(Scenario(
    name="t4.3-eight",
    description="Table 4.3: one quad on the eight, ILQR vs LQR",
    system="one", reference="eight", duration=40.0, Q=Q_ONE, R=R_ONE,
    controllers=("ilqr", "lqr"), table="4.3",
    thesis={"ilqr": (0.0026, 0.0049, 0.005), "lqr": (0.0126, 0.057, 0.059)},
))
register(Scenario(
    name="t4.3-spiral",
    description="Table 4.3: one quad on the spiral, ILQR vs LQR",
    system="one", reference="spiral", duration=40.0, Q=Q_ONE, R=R_ONE,
    controllers=("ilqr", "lqr"), table="4.3",
    thesis={"ilqr": (0.013, 0.021, 0.004), "lqr": (0.083, 0.054, 0.046)},
))
register(Scenario(
    name="t4.4-spiral-two",
    description="Table 4.4: two quads on the spiral, ILQR vs LQR",
    system="two", reference="spiral", duration=40.0, Q=Q_TWO, R=R_TWO,
    controllers=("ilqr", "lqr"), table="4.4",
    thesis={"ilqr": (0.0027, 0.0041, 0.0055), "lqr": (0.035, 0.040, 0.017)},
))

# The same tables with the quasi-static full-state reference (problems/reference_state.py):
# the thesis' reading keeps the hover attitude and cable angles as the reference, so a
# linear controller has no thrust/attitude feed-forward for the path's accelerations;
# these variants give it one. Same thesis values: they reproduce the same tables.
for _name in ("t4.2-three-doors", "t4.3-eight", "t4.3-spiral", "t4.4-spiral-two"):
    _base = SCENARIOS[_name]
    register(replace(_base, name=f"{_name}-qs", reference_mode="quasi_static",
                     description=f"{_base.description} (quasi-static feed-forward reference)"))
