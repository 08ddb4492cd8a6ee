"""The suite's verification of each answer is timed apart from the solver's work
(``QPResult.verify_time``): for a QP backend, an LQ-native one and the suite's composite NLP
backends it is positive, lies inside the controller's step and outside the solve call's wall
time, is recorded per step (``solve_verify_time``) and gives the run's
``verify_time_median`` and ``controller_net_median`` (the step without it)."""
from __future__ import annotations

import numpy as np
import pytest

from bench import sim
from bench.metrics import run_metrics
from problems.controllers import make_controller
from problems.scenarios import get_scenario
from problems.scenarios.base import Scenario


def _nmpc_scenario() -> Scenario:
    """One quad on the eight from 0.3 m below it, N = 10 (a cheap NMPC)."""
    return Scenario(name="test-verify", description="verify_time tests", system="one", reference="eight",
                    duration=1.0, Q=(100, 1, 100, 1, 100, 1) + (1,) * 10, R=(0.01, 0.1, 0.1, 0.1),
                    start=(-0.5, 0.2, -0.3), horizon=10)


@pytest.mark.parametrize("controller,backend", [("lmpc", "piqp"), ("lmpc", "riccati+piqp"),
                                                ("nmpc_rti", "rti/riccati+piqp"),
                                                ("nmpc", "sqp/riccati+piqp")])
def test_verification_is_timed_inside_the_step_and_apart_from_the_solver(controller, backend):
    inst = (get_scenario("t4.3-eight") if controller == "lmpc" else _nmpc_scenario()).build()
    ctl = make_controller(controller, inst, backend=backend)
    trace = sim.simulate(inst, ctl, n_steps=4)
    ctl.close()
    assert trace.status == "completed"
    judged, step = trace.solves["verify_time"], trace.controller_time
    assert np.all(judged > 0) and np.all(judged <= step)  # a sub-interval of every step
    # and outside the solve call's wall time, which still holds the solver's own time
    assert np.all(trace.solves["wall_time"] >= trace.solves["solve_time"])
    assert np.all(trace.solves["wall_time"] + judged <= step)
    row = run_metrics(inst, trace)
    assert row["verify_time_median"] == pytest.approx(np.median(judged))
    assert row["controller_net_median"] == pytest.approx(np.median(step - judged))
    assert 0 < row["controller_net_median"] < row["controller_time_median"]


def test_the_composite_backends_count_their_inner_qps_judging():
    """``rti/riccati+piqp``'s step is judged by its inner QP session: the step's
    verify_time is that session's, carried out through the NLP layer's stats."""
    inst = _nmpc_scenario().build()
    ctl = make_controller("nmpc_rti", inst, backend="rti/riccati+piqp")
    inner = ctl.session.backend.session
    seen = []
    solve = inner.solve

    def recording(*args, **kwargs):
        res = solve(*args, **kwargs)
        seen.append(res.verify_time)
        return res

    inner.solve = recording
    out = ctl(1, inst.x0)
    ctl.close()
    assert seen and all(v > 0 for v in seen)
    assert out.result.verify_time >= seen[-1]
