"""Chapter 5's findings beyond the controller itself: why the saturated LQR fails on the
5.4.1 spiral, and the three-quad scenario's cable bands (problems/scenarios/ch5.py)."""
import dataclasses

import numpy as np
import pytest

from bench.metrics import run_metrics
from bench.sim import simulate
from problems.controllers import make_controller
from problems.domain import Domain
from problems.scenarios import get_scenario
from problems.scenarios.ch5 import THREE_AZIMUTHS, THREE_ELEVATION

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _lqr(scenario, n_steps, domain=Domain(), **changes):
    inst = dataclasses.replace(get_scenario(scenario), **changes).build()
    trace = simulate(inst, make_controller("lqr", inst), n_steps=n_steps, domain=domain)
    return inst, trace


#: The taut-cable domain without its tension check: the thesis' rigid-link plant, on which
#: the geometric story (the cable swinging out of its band) plays out to the end.
RIGID_LINKS = Domain(min_tension=-np.inf)


@pytest.mark.parametrize("saturated", [True, False])
def test_lqr_on_the_541_spiral_diverges_from_the_start_error_not_from_saturation(saturated):
    """1 m from the reference, the LQR swings cable 1 out of the +-5 deg band and the plant
    diverges whether or not the rotors saturate; 0.1 m off, the same LQR tracks. Without
    the rotor limits its first input already slackens cable 1 (negative thrust)."""
    inst, trace = _lqr("t5.1-spiral", 60, domain=RIGID_LINKS, rotor_limits=saturated)
    assert trace.status == "diverged" and trace.n_steps < 30
    assert "horizontal plane" in trace.message
    beta1 = np.degrees(trace.x[:trace.n_steps + 1, inst.system.x_index("beta1")])
    assert beta1.max() > 60.0  # the band is [40, 50] deg
    _, taut = _lqr("t5.1-spiral", 60, rotor_limits=saturated)
    assert taut.status == "diverged" and taut.n_steps <= trace.n_steps
    if not saturated:
        assert taut.n_steps == 1 and "cable 1 slack" in taut.message
    near = dataclasses.replace(get_scenario("t5.1-spiral"), start=(0.9, 0.0, 0.0), rotor_limits=saturated)
    inst = near.build()
    trace = simulate(inst, make_controller("lqr", inst), n_steps=300)
    assert trace.status == "completed"
    assert run_metrics(inst, trace)["max_tracking_error"] < 0.2


def test_saturated_lqr_crosses_the_eights_wall():
    """The LQR knows no state constraint: it follows the eight through the wall x >= -0.4."""
    inst, trace = _lqr("t5.1-eight", None)
    assert trace.status == "completed"
    assert run_metrics(inst, trace)["max_state_violation"] > 0.5


def test_three_quad_cable_bands_are_centred_on_the_computed_trim():
    inst = get_scenario("x5-three-spiral").build()
    s, xt = inst.system, inst.trim.x
    lo, hi = (np.degrees(b) for b in inst.state_bounds)
    for k, az in THREE_AZIMUTHS.items():
        for name, centre, half in (("alpha", az, 2.0), ("beta", THREE_ELEVATION, 5.0)):
            i = s.x_index(f"{name}{k}")
            assert np.degrees(xt[i]) == pytest.approx(centre, abs=1e-6)
            assert (lo[i], hi[i]) == pytest.approx((centre - half, centre + half))
    np.testing.assert_allclose(inst.x0[0:6:2], 0.0)


def _three_quad_lmpc(with_bands: bool, n_steps: int, domain: Domain = RIGID_LINKS, **options):
    sc = get_scenario("x5-three-spiral")
    if not with_bands:
        sc = dataclasses.replace(sc, state_bounds={k: v for k, v in sc.state_bounds.items()
                                                   if not k.startswith(("alpha", "beta"))})
    inst = sc.build()
    ctl = make_controller("lmpc", inst, backend="piqp", N=30, **options)
    try:
        trace = simulate(inst, ctl, n_steps=n_steps, domain=domain)
    finally:
        ctl.close()
    ocp = ctl.ocp  # the one-step error of the LMPC's own model on the plant's path
    dx, du = trace.x[:-1] - ocp.x_trim, trace.u_applied - ocp.u_trim
    pred = ocp.x_trim + dx @ ocp.A.T + du @ ocp.B.T
    err = np.abs(pred - trace.x[1:])[:, 0::2]  # positions and angles
    return inst, ctl, trace, float(np.nanmax(err))


def test_three_quad_lmpc_from_the_origin_stays_where_its_model_holds():
    """With the cable bands the LMPC's one-step prediction stays accurate on the approach
    from (0, 0, 0); without them cable 1 swings down to the payload's horizontal plane within
    the same 40 steps, where the model itself ends.
    Judged on the rigid-link plant. The thesis' LMPC (``cable_tension=False``) knows no cable
    tension, and on the taut-cable domain its plan slackens cable 1 at step 2 (measured: 8 of
    40 steps below zero, down to -0.65 N), which ends the run there; with
    Table 5.2's taut-cable rows (relinearised along the plan), the scenario's LMPC since
    session 17, every tension stays positive and the same run completes on the taut-cable
    domain."""
    thesis = {"cable_tension": False}
    inst, ctl, trace, err = _three_quad_lmpc(True, 40, **thesis)
    m = run_metrics(inst, trace)
    assert trace.status == "completed" and m["n_failures"] == 0
    assert m["max_input_violation"] < 1e-9
    assert max(i["n_active_state"] for i in ctl.log) > 0  # the bands are in play
    assert err < 1e-2
    slack = max(i["max_slack"] for i in ctl.log)
    assert m["max_state_violation"] <= slack + err + 1e-6
    _, _, trace_free, _ = _three_quad_lmpc(False, 40, **thesis)
    # without the bands cable 1 swings down to the payload's plane (measured: step 16)
    assert trace_free.status == "diverged" and "quad 1 within 5 deg" in trace_free.message
    tensions = np.array([inst.system.tensions(x, u) for x, u in zip(trace.x, trace.u_applied)])
    assert tensions[:, 0].min() < 0  # the reason the taut-cable domain ends it
    *_, taut, _ = _three_quad_lmpc(True, 40, domain=Domain(), **thesis)
    assert taut.status == "diverged" and "cable 1 slack" in taut.message
    *_, kept, _ = _three_quad_lmpc(True, 40, domain=Domain())  # the scenario's: Table 5.2's rows
    assert kept.status == "completed", kept.message
    tensions = np.array([inst.system.tensions(x, u) for x, u in zip(kept.x, kept.u_applied)])
    assert tensions.min() > 0


def test_table_52_scenarios_give_the_lmpc_its_taut_cable_rows():
    """Scenario.controller_options: Table 5.2 (and its -nominal variants) and the three-quad
    scenario set the LMPC's taut-cable rows; an option given to the controller overrides it;
    elsewhere the LMPC is the thesis' (no rows)."""
    for name in ("t5.2-spiral", "t5.2-eight-nominal", "x5-three-spiral"):
        inst = get_scenario(name).build()
        ctl = make_controller("lmpc", inst, N=10)
        assert ctl.options["cable_tension"] and ctl.options["tension_rows"] == "plan"
        assert ctl.ocp.tension_floor == 0.3
        assert make_controller("lmpc", inst, N=10, cable_tension=False).ocp.tension_floor is None
    assert make_controller("lmpc", get_scenario("t5.1-spiral").build(), N=10).ocp.tension_floor is None
