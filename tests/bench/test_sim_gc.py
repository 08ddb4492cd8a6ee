"""The closed loop keeps Python's cyclic garbage collector out of the timed control calls
(``bench.sim._CollectorOutsideTheClock``): no automatic collection during a call, the
garbage collected between steps, and the collector left as it was found."""
from __future__ import annotations

import gc
import weakref

import pytest

from bench import sim
from problems.controllers import make_controller
from problems.scenarios import get_scenario


class _Cycle:
    """An object in a reference cycle: only the cyclic collector frees it."""

    def __init__(self) -> None:
        self.me = self


@pytest.fixture
def probe():
    """A PD controller that records, per call, whether automatic collection was on and a
    weak reference to a cycle it leaves behind."""
    ctl = make_controller("pd", get_scenario("t4.3-eight").build())
    seen: list[tuple[bool, weakref.ref]] = []
    control = ctl.control

    def recording(k, x):
        seen.append((gc.isenabled(), weakref.ref(_Cycle())))
        return control(k, x)

    ctl.control = recording
    return ctl, seen


@pytest.mark.parametrize("enabled", [True, False])
def test_no_automatic_collection_inside_a_control_call_and_the_collector_restored(probe, enabled):
    ctl, seen = probe
    was = gc.isenabled()
    (gc.enable if enabled else gc.disable)()
    try:
        trace = sim.simulate(get_scenario("t4.3-eight").build(), ctl, n_steps=2 * sim.GC_EVERY + 5)
        assert gc.isenabled() is enabled and gc.get_freeze_count() == 0
    finally:
        (gc.enable if was else gc.disable)()
    assert trace.status == "completed" and len(seen) == 2 * sim.GC_EVERY + 5
    assert not any(on for on, _ in seen)
    # the cycles of the first 2 * GC_EVERY steps were collected between steps, inside the loop
    # (after it, nothing else has collected them when automatic collection is off)
    assert all(ref() is None for _, ref in seen[:2 * sim.GC_EVERY])
    if not enabled:
        assert any(ref() is not None for _, ref in seen[2 * sim.GC_EVERY:])


def test_a_controller_that_raises_leaves_the_collector_as_it_was(probe):
    ctl, _ = probe
    ctl.control = lambda k, x: 1 / 0
    trace = sim.simulate(get_scenario("t4.3-eight").build(), ctl, n_steps=3)
    assert trace.status == "error" and "ZeroDivisionError" in trace.message
    assert gc.isenabled() and gc.get_freeze_count() == 0
