"""``riccati+<qp>`` (``solvers.backends.riccati_screen``) and the cached Riccati factorisation
(``solvers.lq.riccati_factor``): the factor re-solves equal a fresh ``solve_riccati``; the
backend equals Clarabel (primal, LQ cost) on the LMPC QP and on generic constrained LQ
problems, whichever path answers (screened unconstrained optimum, dual active set, the QP
backend), and its answers pass the suite's verification with the same residuals as any
backend; a change of A, B, Q or R refactorises."""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario
from solvers import registry
from solvers.backends import Session
from solvers.backends import riccati_active_set as active_set
from solvers.backends.clarabel_native import ClarabelBackend
from solvers.backends.piqp_native import PiqpBackend
from solvers.backends.riccati_screen import LIMITS, Limits, RiccatiScreenBackend
from solvers.lq import LQData, riccati_factor, solve_riccati
from solvers.types import Status, get_profile

from lq_cases import random_lq

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def session(factory, name, profile):
    return Session(name, factory, get_profile(profile), None)


def reference(lq: LQData):
    """Clarabel with the high profile's options on the sparse QP of ``lq`` (judged at mid:
    its dual residual ends near 1e-9, on either side of the high profile's threshold)."""
    with session(ClarabelBackend, "clarabel", "high") as s:
        res = s.solve(lq.compile("sparse"))
    assert res.success("mid")
    return res


def unconstrained(lq: LQData) -> LQData:
    return lq._with(u_lb=None, u_ub=None, x_lb=None, x_ub=None, C=None, D=None, d=None)


def screenable(lq: LQData) -> bool:
    """Whether the unconstrained optimum satisfies every row (an independent check of the
    screen's decision: ``LQData.violation``)."""
    X, U, _ = solve_riccati(unconstrained(lq))
    v = lq.violation(X, U)
    return max(v["u"], v["x"], v["rows"]) <= 0.0


def assert_same(res, ref, *, atol=1e-4):
    assert res.status is Status.OPTIMAL and res.success(), (res.message, res.extra.get("reason"))
    scale = max(1.0, float(np.abs(ref.x).max()))
    np.testing.assert_allclose(res.x, ref.x, atol=atol * scale)
    assert abs(res.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))


def constrained_lq(seed: int, *, factor: float = 0.5, rho_quad: float = 0.5) -> LQData:
    """A random time-varying LQ problem with input bounds, hard state bounds on x[0], soft
    state bounds on x[1] and general rows (one soft, one missing at one stage), all just
    (1 %) outside the trajectory driven by ``factor`` times the unconstrained optimum's
    inputs: factor < 1 cuts the optimum, factor = 1 leaves it feasible."""
    lq = random_lq(seed)
    N, nx = lq.N, lq.nx
    _, U0, _ = solve_riccati(lq)
    Uf = factor * U0
    Xf = lq.rollout(Uf)
    ub = 1.01 * np.abs(Uf).max()
    xb = np.full(nx, np.inf)
    xb[:2] = 1.01 * np.abs(Xf[1:, :2]).max(axis=0)
    rng = np.random.default_rng(seed + 100)
    C, D = rng.standard_normal((3, nx)), rng.standard_normal((3, lq.nu))
    d = np.einsum("ij,kj->ki", C, Xf[:-1]) + np.einsum("ij,kj->ki", D, Uf)
    d = np.vstack([d.max(axis=0) + 0.01] * N)
    d[3, 1] = np.inf
    soft_x = np.zeros(nx, bool)
    soft_x[1] = True
    return dataclasses.replace(lq, u_lb=-ub, u_ub=ub, x_lb=-xb, x_ub=xb, C=C, D=D, d=d,
                               soft_x=soft_x, soft_cd=np.array([False, True, False]), rho=50.0,
                               rho_quad=rho_quad)


# ------------------------------------------------------------------------ the factor
def test_cached_factor_equals_a_fresh_riccati_solve():
    lq = random_lq(0, N=12, nx=6, nu=3)
    F = riccati_factor(lq)
    assert F.matches(lq) and F.matches(dataclasses.replace(lq, q=-lq.q))  # parameters only
    assert not F.matches(dataclasses.replace(lq, Q=2 * lq.Q))
    rng = np.random.default_rng(1)
    for _ in range(3):  # new x0, q, r, c: one affine pass each, no refactorisation
        x0, q = rng.standard_normal(lq.nx), rng.standard_normal((lq.N + 1, lq.nx))
        r, c = rng.standard_normal((lq.N, lq.nu)), rng.standard_normal((lq.N, lq.nx))
        for got, want in zip(F.solve(x0, q, r, c), solve_riccati(lq, x0, q=q, r=r, c=c)):
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * np.abs(want).max())
    # batched solves (columns of the stage-major arrays) equal one-column solves
    m = 4
    q, r = rng.standard_normal((lq.N + 1, m, lq.nx)), rng.standard_normal((lq.N, m, lq.nu))
    X, U, lam = F.solve_batch(q, r)
    for j in range(m):
        for got, want in zip((X[:, j], U[:, j], lam[:, j]), F.solve(np.zeros(lq.nx), q[:, j], r[:, j])):
            np.testing.assert_allclose(got, want, atol=1e-10 * max(1.0, np.abs(want).max()))


def test_factor_refuses_blocking_and_names_an_indefinite_stage():
    lq = random_lq(0)
    with pytest.raises(ValueError, match="blocking"):
        riccati_factor(dataclasses.replace(lq, blocks=[4, 4]))
    bad = dataclasses.replace(lq, R=np.zeros((lq.N, lq.nu, lq.nu)), Q=np.zeros((lq.N + 1, lq.nx, lq.nx)))
    with pytest.raises(ValueError, match="not positive definite at stage k=7"):
        riccati_factor(bad)


# ------------------------------------------------------------------------ the LMPC QP
@pytest.fixture(scope="module")
def instances():
    return {name: get_scenario(name).build() for name in ("t5.1-spiral", "t5.1-eight")}


@pytest.mark.parametrize("name", ["t5.1-spiral", "t5.1-eight"])
@pytest.mark.parametrize("N", [10, 50])
def test_lmpc_qp_equals_clarabel_on_and_off_the_reference(instances, name, N):
    inst = instances[name]
    ocp = LQTracking(inst, N)
    on_ref = ocp.inst.ref_window(0, N + 1)[0][0]
    paths, factorised = [], []
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        for x in (on_ref, inst.x0, on_ref):  # the cache carries over between the solves
            lq = ocp.lq_at(0, x)
            res = s.solve(lq)
            assert_same(res, reference(lq))
            assert (res.extra["path"] == "screen") == screenable(lq)
            paths.append(res.extra["path"])
            factorised.append(res.extra["factorised"])
    assert factorised == [True, False, False]  # one factorisation for the three solves
    assert paths[0] == paths[2] == "screen"  # on the reference nothing is active
    if name == "t5.1-spiral" or N == 50:  # the far start cuts the optimum (independently checked)
        assert paths[1] in ("active_set", "qp")


@pytest.mark.parametrize("gather_max", [active_set.GATHER_MAX, 0])
def test_lmpc_active_set_path_on_the_eight(monkeypatch, gather_max):
    """From the eight's far start (N = 50) the rotor limits bind: the dual active set
    answers, with nonzero multipliers on the rotor rows, equal to Clarabel; whether the
    row values are combined from the cached responses or by one solve with the factor
    (``GATHER_MAX`` = 0, the path of long horizons). Every combine is checked against the
    other path's on the same inputs."""
    monkeypatch.setattr(active_set, "GATHER_MAX", gather_max)
    combine, calls = active_set._Responses.combine, []

    def both_paths(self, weights, cols, factor, rows):
        got = combine(self, weights, cols, factor, rows)
        with monkeypatch.context() as m:
            m.setattr(active_set, "GATHER_MAX", 0 if gather_max else 2**62)
            other = combine(self, weights, cols, factor, rows)
        np.testing.assert_allclose(got, other, rtol=1e-9, atol=1e-9)
        calls.append(cols.size)
        return got

    monkeypatch.setattr(active_set._Responses, "combine", both_paths)
    inst = get_scenario("t5.1-eight").build()
    lq = LQTracking(inst, 50).lq_at(0, inst.x0)
    with session(RiccatiScreenBackend, "riccati+piqp", "high") as s:
        res = s.solve(lq)
    assert res.extra["path"] == "active_set" and res.extra["n_active"] > 0
    assert res.success("high")
    assert_same(res, reference(lq), atol=1e-6)
    assert np.abs(res.z).max() > 0  # the constraint multipliers carry the rows' forces
    assert any(calls), "the active set combined no working rows"


def test_responses_in_several_passes_equal_one_pass(monkeypatch):
    """``BATCH_BYTES`` splits the row responses an active-set iteration needs into several
    batched passes (here one column each): the same responses, so the same answer."""
    cut = constrained_lq(1, factor=0.5)
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        one = s.solve(cut)
    monkeypatch.setattr(active_set, "BATCH_BYTES", 1)
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        split = s.solve(cut)
    assert one.extra["path"] == split.extra["path"] == "active_set"
    assert split.extra["n_active"] == one.extra["n_active"] > 1
    np.testing.assert_allclose(split.x, one.x, rtol=0, atol=1e-12 * max(1.0, float(np.abs(one.x).max())))
    assert_same(split, reference(cut), atol=1e-6)


# ------------------------------------------------------------------------ generic LQ
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("rho_quad", [0.5, 0.0])
def test_generic_constrained_lq_equals_clarabel(seed, rho_quad):
    """Input bounds, hard and soft state bounds, hard and soft general rows (rho_quad = 0:
    the soft rows' multipliers are capped at rho): the optimum cut by the rows (active set)
    and left feasible (screen) both equal Clarabel."""
    cut = constrained_lq(seed, factor=0.5, rho_quad=rho_quad)
    free = constrained_lq(seed, factor=1.0, rho_quad=rho_quad)
    assert not screenable(cut) and screenable(free)
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        for lq, path in ((free, "screen"), (cut, "active_set"), (free, "screen")):
            res = s.solve(lq)
            assert res.extra["path"] == path, res.extra.get("reason")
            assert_same(res, reference(lq), atol=1e-6)


def test_soft_rows_beyond_their_bound():
    """A start beyond a soft state bound: the slack is positive, the row's multiplier is
    rho + rho_quad * slack, and the answer equals Clarabel."""
    lq = constrained_lq(3, factor=0.5)
    xb = np.abs(lq.x_ub[:, 1]).min()
    x0 = lq.x0.copy()
    x0[1] = 3.0 * xb  # x_1 cannot be brought back within its (soft) bound at once
    lq = dataclasses.replace(lq, x0=x0)
    ref = reference(lq)
    qp = lq.compile("sparse")
    assert qp.slacks(ref.x).max() > 1e-3  # not vacuous
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        res = s.solve(lq)
    assert res.extra["path"] == "active_set", res.extra.get("reason")
    assert_same(res, ref, atol=1e-6)


def test_a_change_of_the_stage_matrices_refactorises():
    lq = constrained_lq(0)
    lq2 = dataclasses.replace(lq, Q=2.0 * lq.Q, R=0.5 * lq.R)  # same structure, new matrices
    lq3 = dataclasses.replace(lq2, q=-lq2.q)  # parameters only
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        results = [s.solve(p) for p in (lq, lq2, lq3)]
    assert [r.extra["factorised"] for r in results] == [True, True, False]
    for p, res in zip((lq, lq2, lq3), results):
        assert_same(res, reference(p), atol=1e-6)


# ------------------------------------------------------------------------ the QP path
def test_the_qp_path_returns_the_qp_backends_answer_unchanged():
    lq = dataclasses.replace(constrained_lq(0), blocks=[4, 4])  # move blocking: no Riccati path
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        res = s.solve(lq)
    with session(PiqpBackend, "piqp", "mid") as s:
        direct = s.solve(lq)
    assert res.extra["path"] == "qp" and "blocking" in res.extra["reason"]
    assert res.status is direct.status and res.iterations == direct.iterations
    np.testing.assert_array_equal(res.x, direct.x)
    for f in ("primal_residual", "dual_residual", "duality_gap", "objective"):
        assert getattr(res, f) == pytest.approx(getattr(direct, f), rel=1e-12, abs=1e-15)
    assert res.success() == direct.success()


def test_starts_with_more_rows_than_the_limits_allow_go_to_the_qp():
    """The QP backend's ``Limits``: a cold start (no previous answer) with more rows
    violated, or a warm start after the horizon moved (a new x0) with more rows in play
    (starting working set and rows the screen violates) per stage than allowed, goes to
    the QP backend, the count in its reason; a warm start on the same horizon (an SQP's
    next iteration) has no row limit. Every answer equals Clarabel's. PIQP's own limits
    leave warm starts unlimited."""
    assert "piqp" not in LIMITS and LIMITS[""].warm_rows_per_stage is None
    cut = constrained_lq(0, factor=0.5)
    moved = dataclasses.replace(cut, x0=1.01 * cut.x0)
    with session(RiccatiScreenBackend, "riccati+piqp", "mid") as s:
        s._backend.limits = Limits(cold_rows=0, warm_rows_per_stage=0.0)
        cold = s.solve(cut)
        same = s.solve(cut)  # the same horizon: from the QP answer's multipliers, no limit
        limited = s.solve(moved)
    assert cold.extra["path"] == "qp", cold.extra
    assert re.fullmatch(r"active set: cold start with \d+ rows violated \(> 0\)", cold.extra["reason"])
    assert same.extra["path"] == "active_set", same.extra.get("reason")
    assert limited.extra["path"] == "qp", limited.extra
    assert re.fullmatch(rf"active set: start with \d+ rows in play over {cut.N} stages \(> 0\)",
                        limited.extra["reason"])
    for res, lq in ((cold, cut), (same, cut), (limited, moved)):
        assert_same(res, reference(lq), atol=1e-6)


def test_bad_names_are_refused_with_the_fix():
    with pytest.raises(ValueError, match="riccati\\+<qp backend>"):
        RiccatiScreenBackend("riccati", get_profile("mid"))
    with pytest.raises(ValueError, match="unknown backend"):
        RiccatiScreenBackend("riccati+nosuchsolver", get_profile("mid"))


# ------------------------------------------------------------------------ closed loop
@pytest.fixture
def registered():
    registry.register("riccati+piqp", RiccatiScreenBackend, replace=True)
    yield "riccati+piqp"
    registry.unregister("riccati+piqp")


def test_lmpc_controller_with_the_backend_equals_clarabel(registered, instances):
    """A few closed-loop steps of the LMPC through make_controller: the same inputs as
    Clarabel's, every step verified."""
    from problems.controllers import make_controller

    inst = instances["t5.1-spiral"]
    ctl = make_controller("lmpc", inst, backend=registered, N=10, settings="mid")
    x, stepper = inst.x0, inst.plant.stepper(4)
    paths = []
    for k in range(6):
        out = ctl(k, x)
        assert out.info["fallback"] == "" and ctl.accept(out.results[0])
        want = reference(ctl.ocp.lq_at(k, x)).extra["U"][0] + ctl.ocp.u_trim
        np.testing.assert_allclose(out.u, want, atol=1e-5 * max(1.0, np.abs(want).max()))
        paths.append(out.results[0].extra["path"])
        x = np.asarray(stepper(x, inst.actuators.saturate(out.u), np.zeros(inst.plant.nw), inst.dt)).ravel()
    assert paths.count("active_set") >= 5  # warm-started from the previous step's multipliers
    ctl.close()
