"""pytest-benchmark: one closed-loop step (controller call + plant step) of every controller
on both thesis systems, with its default backend. Group ``closed-loop-step/<system>``."""
from __future__ import annotations

import dataclasses

import pytest

import bench_cases as cases

WARMUP_STEPS = 3
MAX_ROUNDS = 40


def _controller_names():
    from bench.suites import controllers

    return list(controllers())


@pytest.mark.parametrize("quads", sorted(cases.systems()), ids=[cases.systems()[q] for q in sorted(cases.systems())])
@pytest.mark.parametrize("controller", _controller_names())
def test_closed_loop_step(benchmark, controller, quads):
    from bench.suites import SHORT_HORIZON, controllers, supports, uses_horizon
    from problems.controllers import make_controller

    cls = controllers()[controller]
    sc = cases.short_scenario(quads, controller)
    if sc is None or not supports(cls, sc):
        pytest.skip(f"{controller} does not run on a {quads}-quad scenario")
    if uses_horizon(cls):
        sc = dataclasses.replace(sc, horizon=SHORT_HORIZON)
    inst = sc.build()
    try:
        ctl = make_controller(controller, inst)
    except Exception as exc:
        pytest.skip(f"{controller} could not be built on {sc.name}: {type(exc).__name__}: {exc}")
    stepper = inst.system.stepper(4)
    import numpy as np

    w = np.zeros(inst.system.nw)
    state = {"k": 0, "x": inst.x0}

    def step():
        k, x = state["k"], state["x"]
        out = ctl(k, x)
        state["x"] = np.asarray(stepper(x, inst.actuators.saturate(out.u), w, inst.dt)).ravel()
        state["k"] = k + 1
        return out

    try:
        for _ in range(WARMUP_STEPS):
            step()
        rounds = max(1, min(MAX_ROUNDS, inst.n_steps - WARMUP_STEPS - 1))
        benchmark.group = f"closed-loop-step/{cases.systems()[quads]}"
        benchmark.extra_info.update(scenario=sc.name, backend=ctl.backend or "", horizon=sc.horizon)
        benchmark.pedantic(step, rounds=rounds, iterations=1, warmup_rounds=0)
    finally:
        ctl.close()
