"""Named scenarios: system, reference, duration, start, weights, constraints, disturbances,
and the thesis' printed result for the table they reproduce. Scenarios are data;
``Scenario.build()`` turns one into the matrices and trajectories a controller needs.

Readings of the thesis written down here (docs/thesis_scenarios.md has the extraction):
- Weights are diagonal in the thesis' interleaved state order, which is ours. Where the
  thesis prints fewer entries than states, the missing entries are 1 (every entry it prints
  after the payload's is 1 as well); where it prints more (the R of section 5.4.1 has 14
  entries for 8 inputs, alternating 0.01 and 0.1) we read thrust 0.01, torques 0.1.
- Table 4.4's weights for two quads are not printed (section 4.6's text is missing from
  the thesis): it uses chapter 5's two-quad weights.
- A scenario starts on its reference (the first full-state sample, with the reference's
  velocity: the thesis' chapter-4 paths start moving at t = 0 and it describes no
  start-up transient) unless it names a payload start, where it starts at rest in the
  hover formation (chapter 5: (0, 0, 0) and (-1, 1.5, 0)).
- Seeds: seed 0 is the scenario as the thesis states it; seed s > 0 perturbs its start
  reproducibly (``ScenarioInstance.perturbed_start``), so a sweep can repeat a run nearby.

Modules: ``base`` (the types, the built instance and the registry), and one module per
thesis chapter (``ch4``, ``ch5``, ``ch6``) that registers its scenarios on import.
"""
from __future__ import annotations

from problems.scenarios.base import (SCENARIOS, SEED_ANGLE_STD, SEED_POS_STD, Disturbance, Scenario,
                                     ScenarioInstance, get_scenario, register)

# the scenario sets register themselves on import: one module per thesis chapter
from problems.scenarios import ch4  # noqa: F401
from problems.scenarios import ch5  # noqa: F401
from problems.scenarios import ch6  # noqa: F401

__all__ = ["SCENARIOS", "SEED_ANGLE_STD", "SEED_POS_STD", "Disturbance", "Scenario", "ScenarioInstance",
           "get_scenario", "register"]
