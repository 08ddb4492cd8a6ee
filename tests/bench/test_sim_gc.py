"""The closed loop freezes the objects alive at its start (``bench.sim._SetupFrozen``), so
that the cyclic garbage collector never traverses the setup's heap inside a timed control
call, and leaves the collector as it found it."""
from __future__ import annotations

import gc

import pytest

from bench import sim
from problems.controllers import make_controller
from problems.scenarios import get_scenario


@pytest.fixture
def probe():
    """A PD controller that records, per call, the frozen count and whether collection is on."""
    ctl = make_controller("pd", get_scenario("t4.3-eight").build())
    seen: list[tuple[int, bool]] = []
    control = ctl.control

    def recording(k, x):
        seen.append((gc.get_freeze_count(), gc.isenabled()))
        return control(k, x)

    ctl.control = recording
    return ctl, seen


@pytest.mark.parametrize("enabled", [True, False])
def test_the_setup_is_frozen_during_the_calls_and_the_collector_restored(probe, enabled):
    ctl, seen = probe
    was = gc.isenabled()
    (gc.enable if enabled else gc.disable)()
    try:
        alive = len(gc.get_objects())  # what the loop finds (the controller, the scenario, ...)
        trace = sim.simulate(get_scenario("t4.3-eight").build(), ctl, n_steps=20)
        assert gc.isenabled() is enabled and gc.get_freeze_count() == 0
    finally:
        (gc.enable if was else gc.disable)()
    assert trace.status == "completed" and len(seen) == 20
    assert all(frozen >= alive and on is enabled for frozen, on in seen)


def test_a_controller_that_raises_leaves_nothing_frozen(probe):
    ctl, _ = probe
    ctl.control = lambda k, x: 1 / 0
    trace = sim.simulate(get_scenario("t4.3-eight").build(), ctl, n_steps=3)
    assert trace.status == "error" and "ZeroDivisionError" in trace.message
    assert gc.isenabled() and gc.get_freeze_count() == 0
