"""Planner mode (thesis chapter 7): an optimal controller plans a dynamically feasible
trajectory offline, and the PD controller tracks it on the plant.

``pd_planner`` is :class:`problems.controllers.pd.PDController` whose reference is
replaced (``set_plan``) by the offline ILQR plan of the scenario
(:func:`problems.controllers.ilqr.plan_scenario`, same options and backend as ``ilqr``):
the PD tracks the planned quad positions and velocities, with the planned thrust vectors
as feed-forward. Planning time is ``setup_time``; the planning solves are reported at
step 0 as for ``ilqr``. Options: the PD's (``PD_SCHEMA``: ``wn``, ``zeta``, ``wn_att``,
``zeta_att``) and the offline ILQR's (``ILQR_SCHEMA``, ``plan_steps`` for a shorter plan).
"""
from __future__ import annotations

import numpy as np

from problems.controllers.base import ControlOutput
from problems.controllers.ilqr import ILQR_SCHEMA, _check_backend, _fallback, plan_info, plan_scenario
from problems.controllers.pd import PD_SCHEMA, PDController


class PDPlannerController(PDController):
    """The PD controller tracking the scenario's offline ILQR plan (planner mode)."""

    name = "pd_planner"
    description = "cascaded PD tracking an offline ILQR plan (thesis chapter 7's planner mode)"
    uses_backend = True
    default_backend = "riccati"
    uses_horizon = False  # tracks an ILQR plan over the whole scenario: no prediction horizon
    sweep_in_default = False  # its plan is ilqr's, whose LQ subproblems ilqr's sweep covers
    options_schema = {**PD_SCHEMA, **ILQR_SCHEMA}

    def setup(self) -> None:
        """Plan the scenario offline with ILQR (timed as setup) and hand the plan to the PD."""
        _check_backend(self.backend)
        super().setup()
        ilqr_opts = {k: v for k, v in self.options.items() if k in ILQR_SCHEMA}
        self.plan = plan_scenario(self.inst, self.backend, self.settings, **ilqr_opts)
        X, U = self.plan.X, self.plan.U
        # the PD wants one input per state sample: hold the last planned input at x_N
        self.set_plan((X, np.concatenate([U, U[-1:]])))

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """The PD on the plan; a plan that ended at a failed solve is the fallback at every step."""
        out = super().control(k, x)
        if k == 0:
            out.results = self.plan.results
            out.info = plan_info(self.plan)
        else:
            out.info = {"fallback": _fallback(self.plan)}
        return out
