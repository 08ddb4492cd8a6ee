"""pytest-benchmark: LMPC controller steps on the two-quad t5.1-eight (N = 50) along one
recorded closed loop (steps 20-39 of a PIQP run: every backend sees the same states, in
order, each warm-started from its own previous step as in closed loop), through the
structure-exploiting LQ backends and the sparse QP backends, beside the peer a user would
pick instead: the numpy Riccati recursion of the same problems without their inequalities
(``solvers.lq.solve_riccati``). Group ``lmpc-peers/two``; quote each backend's median as a
ratio to the ``riccati-recursion`` row of the same run. A backend whose first step fails
verification is skipped with the reason (an unverified answer is no timing). ``name@profile``
runs a backend at that accuracy profile ("default" otherwise): OSQP and ProxQP fail
verification at their own tolerances on this QP and are timed at "low" as well."""
from __future__ import annotations

import pytest

N = 50
START, ROUNDS = 20, 20
CANDIDATES = ("riccati+piqp", "hpipm", "acados/hpipm", "piqp", "clarabel", "osqp", "proxqp", "osqp@low",
              "proxqp@low")


@pytest.fixture(scope="module")
def case():
    from bench.sim import simulate
    from problems.controllers import make_controller
    from problems.scenarios import get_scenario

    inst = get_scenario("t5.1-eight").build()
    ctl = make_controller("lmpc", inst, backend="piqp", N=N)
    try:
        trace = simulate(inst, ctl, n_steps=START + ROUNDS + 1)
    finally:
        ctl.close()
    return inst, trace.x[START - 1:START + ROUNDS + 1]  # the warm-up step, then the timed ones


def _installed() -> list[str]:
    import solvers

    have = set(solvers.available_backends())
    return [b for b in CANDIDATES if b.partition("@")[0] in have]


def _stepper(fn, inst_states):
    """A benchmark target that takes the next recorded state at each call."""
    state = {"i": 0}

    def step():
        i = state["i"] = state["i"] + 1
        return fn(START - 1 + i, inst_states[i])

    return step


@pytest.mark.parametrize("backend", ["riccati-recursion", *_installed()])
def test_lmpc_step(benchmark, case, backend):
    inst, X = case
    benchmark.group = "lmpc-peers/two"
    if backend == "riccati-recursion":
        from problems.lq_tracking import LQTracking
        from solvers.lq import solve_riccati

        ocp = LQTracking(inst, N)

        def riccati(k, x):
            lq = ocp.lq_at(k, x)._with(u_lb=None, u_ub=None, x_lb=None, x_ub=None, C=None, D=None, d=None,
                                       blocks=None)
            return solve_riccati(lq)

        riccati(START - 1, X[0])
        benchmark.pedantic(_stepper(riccati, X), rounds=ROUNDS, iterations=1)
        return
    from problems.controllers import make_controller

    name, _, profile = backend.partition("@")
    ctl = make_controller("lmpc", inst, backend=name, N=N, settings=profile or "default")
    try:
        out = ctl.control(START - 1, X[0])  # the warm-up step, and the verdict
        if out.info["fallback"]:
            pytest.skip(f"{backend}: the solve failed verification ({out.info['message'][:120]})")
        benchmark.extra_info.update(backend=name, settings=profile or "default", horizon=N)
        benchmark.pedantic(_stepper(ctl.control, X), rounds=ROUNDS, iterations=1)
        assert ctl.n_failures == 0, f"{backend}: {ctl.n_failures} of {ROUNDS} steps failed verification"
    finally:
        ctl.close()
