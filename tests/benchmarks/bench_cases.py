"""Shared pieces of the pytest-benchmark files beside it: problem classes, backends, rounds.

Run with ``pytest tests/benchmarks --benchmark-only`` (the normal test run skips these,
pyproject's ``addopts`` has ``--benchmark-skip``). Useful options::

    --benchmark-autosave / --benchmark-save=NAME      keep the run under .benchmarks/
    --benchmark-compare[=NUM]                         compare with a saved run, per group
    --benchmark-histogram=results/tmp/bench           one SVG histogram per group
    -k "lq-tracking-two"                              one problem class only

Problem classes (one benchmark group each, ``solve/<class>``):

- ``lq-tracking-one`` / ``lq-tracking-two``: the constrained LQ tracking QP of the one- and
  the two-quad system (``bench.suites.lq_tracking``: ``problems.lq_tracking.LQTracking``,
  N = 20), compiled outside the timer to the form each backend prefers;
- ``<controller>-one`` / ``<controller>-two`` for every registered optimisation-based
  controller: the QP it actually poses in closed loop at its second step, captured at the
  solver-session layer (``bench.export.capture_solves``) with a QP backend; a controller
  whose problems are not QPs (NMPC's NLPs) is skipped with the reason.

A solve is timed cold: a fresh session (backend setup included) and one solve, the way
qpbenchmark times its problems. Closed-loop steps (group ``closed-loop-step/<system>``) time
one controller call plus one plant step, the loop advancing every round.
"""
from __future__ import annotations

import dataclasses
import functools
import time

import pytest

CAPTURE_BACKENDS = ("clarabel", "piqp", "osqp", "qpsolvers/clarabel")  # first installed one poses the QP
SOLVE_BUDGET = 0.5  # s of timed solves per benchmark (rounds = budget / first solve, 1..20)


def systems() -> dict[int, str]:
    return {1: "one", 2: "two"}


@functools.lru_cache(maxsize=None)
def backends() -> tuple[str, ...]:
    from bench.suites import installed_backends

    return tuple(installed_backends())


def optimisation_controllers() -> list[str]:
    from bench.suites import controllers

    return [n for n, c in controllers().items() if c.uses_backend]


def problem_class_names() -> list[str]:
    from bench.suites import problem_classes

    return list(problem_classes()) + [f"{c}-{tag}" for c in optimisation_controllers()
                                      for tag in systems().values()]


def short_scenario(quads: int, controller: str | None = None):
    """A cheap scenario of the system: 2 s of a duration-free reference (offline plans stay short)."""
    from bench.suites import SHORT_DURATION, duration_free, representative

    sc = representative(quads, controller, prefer_duration_free=True)
    if sc is None:
        return None
    return dataclasses.replace(sc, duration=SHORT_DURATION) if duration_free(sc) else sc


@functools.lru_cache(maxsize=None)
def problem_instance(name: str):
    """(problem, origin) of a problem class: an LQData or a qpsolvers.Problem; skip if none."""
    from bench.suites import problem_classes

    classes = problem_classes()
    if name in classes:
        from problems.scenarios import get_scenario

        c = classes[name]
        inst = get_scenario(c["scenario"]).build()
        return c["builder"](inst, horizon=c["horizon"]), f"{c['scenario']} N={c['horizon']}"
    controller, tag = name.rsplit("-", 1)
    quads = {v: k for k, v in systems().items()}[tag]
    return captured_qp(controller, quads)


def captured_qp(controller: str, quads: int):
    from bench.export import capture_solves
    from bench.runner import _Deadline  # noqa: F401  (same package: keeps imports warm)
    from bench.suites import SHORT_HORIZON, controllers, supports
    from problems.controllers import make_controller

    sc = short_scenario(quads, controller)
    cls = controllers()[controller]
    if sc is None or not supports(cls, sc):
        pytest.skip(f"{controller} does not run on a {quads}-quad scenario")
    sc = dataclasses.replace(sc, horizon=SHORT_HORIZON)
    backend = next((b for b in CAPTURE_BACKENDS if b in backends()), None)
    inst = sc.build()
    sink: list = []
    try:
        with capture_solves(sink):
            ctl = make_controller(controller, inst, backend=backend)
            x = inst.x0
            for k in range(2):
                out = ctl(k, x)
                x = inst.system.step(x, out.u, inst.dt)
            ctl.close()
    except Exception as exc:
        pytest.skip(f"{controller} with backend {backend} did not pose a QP: {type(exc).__name__}: {exc}")
    if not sink:
        pytest.skip(f"{controller} posed no QP through a solver session (NLP or own recursion)")
    return sink[-1]["qp"], f"{sc.name} N={SHORT_HORIZON}, step 1, posed for {backend}"


def rounds_for(first_time: float) -> int:
    return int(max(1, min(20, SOLVE_BUDGET / max(first_time, 1e-6))))


def run_timed(benchmark, fn, *, group: str, **info):
    """Calibrate with one call, then time ``rounds_for`` rounds of ``fn`` (1 iteration each)."""
    t0 = time.perf_counter()
    result = fn()
    first = time.perf_counter() - t0
    benchmark.group = group
    benchmark.extra_info.update(info)
    benchmark.pedantic(fn, rounds=rounds_for(first), iterations=1, warmup_rounds=0)
    return result
