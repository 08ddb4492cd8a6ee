"""The structured HPIPM backend (``solvers.backends.hpipm_ocp``): the LQ problem solved stage
by stage equals Clarabel on the sparse QP of the same problem (primal, LQ cost), and its
multipliers mapped back to the sparse form pass the suite's KKT verification."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario
from solvers.backends import Session
from solvers.backends.clarabel_native import ClarabelBackend
from solvers.backends.hpipm_ocp import HpipmOcpBackend, structure
from solvers.lq import LQData
from solvers.types import Status, get_profile

from lq_cases import constrained_lq


def session(factory, name, profile):
    return Session(name, factory, get_profile(profile), None)


def reference(lq: LQData):
    """Clarabel at the high profile on the sparse QP of ``lq`` (the session compiles it)."""
    with session(ClarabelBackend, "clarabel", "high") as s:
        res = s.solve(lq.compile("sparse"))
    assert res.success("high")
    return res


def assert_same(res, ref, *, atol):
    assert res.status is Status.OPTIMAL and res.success("mid"), res.message
    scale = max(1.0, float(np.abs(ref.x).max()))
    np.testing.assert_allclose(res.x, ref.x, atol=atol * scale)
    assert abs(res.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))


@pytest.fixture(scope="module")
def lmpc_lq():
    """The LMPC QP of section 5.4.1's spiral from (0, 0, 0), N = 10: rotor limits hard,
    the wall and angle bounds soft; 1 m from the reference the rotor rows are active."""
    inst = get_scenario("t5.1-spiral").build()
    ocp = LQTracking(inst, 10)
    return ocp, ocp.lq_at(0, inst.x0)


def test_structured_hpipm_equals_clarabel_on_the_lmpc_qp(lmpc_lq):
    ocp, lq = lmpc_lq
    ref = reference(lq)
    X, U = ref.extra["X"], ref.extra["U"]
    assert ocp.active_constraints(X + ocp.x_trim, U + ocp.u_trim)["input"] > 0  # not vacuous
    assert lq.has_soft()
    with session(HpipmOcpBackend, "hpipm", "mid") as s:
        res = s.solve(lq)
    assert_same(res, ref, atol=1e-4)
    np.testing.assert_allclose(res.extra["U"], U, atol=1e-3)


@pytest.mark.parametrize("seed", [0, 1])
def test_structured_hpipm_equals_clarabel_on_a_generic_lq(seed):
    lq = constrained_lq(seed)
    ref = reference(lq)
    lq2 = dataclasses.replace(lq, Q=2.0 * lq.Q, R=0.5 * lq.R)  # new stage matrices, same structure
    lq3 = dataclasses.replace(lq2, q=-lq2.q)  # new parameters only
    with session(HpipmOcpBackend, "hpipm", "mid") as s:
        results = [s.solve(p) for p in (lq, lq2, lq3)]
    assert [r.extra["update"] for r in results] == ["setup", "values", "vectors"]
    for p, res in zip((lq, lq2, lq3), results):
        assert_same(res, ref if p is lq else reference(p), atol=1e-4)


def test_new_values_where_the_first_problem_had_exact_zeros_are_solved_not_dropped():
    """A relinearised problem fills stage-matrix entries that were exactly zero at the first
    linearisation (an SQP's or RTI's second step). The conic function's patterns are fixed
    at setup; they must hold every stored entry, or the update path solves another QP."""
    lq = constrained_lq(2)
    soft_x = np.zeros(lq.nx, bool)
    soft_x[0] = True  # a softened state row: the substitution path of the form
    lq = dataclasses.replace(lq, soft_x=soft_x)
    A0, B0, C0 = lq.A.copy(), lq.B.copy(), np.broadcast_to(lq.C, (lq.N, 3, lq.nx)).copy()
    A0[:, 1:, 0] = 0.0
    B0[:, :, 1] = 0.0
    C0[:, :, 2] = 0.0
    first = dataclasses.replace(lq, A=A0, B=B0, C=C0)
    with session(HpipmOcpBackend, "hpipm", "mid") as s:
        results = [s.solve(p) for p in (first, lq)]
    assert [r.extra["update"] for r in results] == ["setup", "values"]
    for p, res in zip((first, lq), results):
        assert_same(res, reference(p), atol=1e-4)


def test_structure_matches_the_variable_and_row_counts(lmpc_lq):
    _, lq = lmpc_lq
    dims = structure(lq)
    qp = lq.compile("sparse")
    N = lq.N
    assert dims["N"] == N and len(dims["nx"]) == len(dims["nu"]) == len(dims["ng"]) == N + 1
    assert dims["nx"][0] == 0 and dims["nu"][N] == 0 and dims["ng"][N] == 0
    assert sum(dims["nx"]) + sum(dims["nu"]) == qp.n_vars
    assert sum(dims["nx"][1:]) + sum(dims["ng"]) == qp.n_eq + qp.n_ineq


def test_move_blocking_is_refused_with_a_reason():
    lq = dataclasses.replace(constrained_lq(0), blocks=[4, 4])
    with session(HpipmOcpBackend, "hpipm", "mid") as s:
        res = s.solve(lq)
    assert res.status is Status.ERROR and "blocking" in res.message
