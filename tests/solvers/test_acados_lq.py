"""``acados/hpipm``, the linear MPC through acados: the LQ problem solved as an acados OCP
equals Clarabel on the sparse QP of the same problem (primal, LQ cost), and its
multipliers mapped to the sparse form pass the session's KKT verification."""
from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from acados_cases import INST, SKIP_REASON
from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario
from solvers.backends import Session
from solvers.backends.clarabel_native import ClarabelBackend
from solvers.types import Status, get_profile

import lq_cases

pytestmark = pytest.mark.skipif(INST is None, reason=SKIP_REASON)


def constrained_lq(seed: int, N: int = 8):
    """``lq_cases.constrained_lq`` with every kind of row acados maps: a soft state bound and a
    two-sided row beside the hard, one-sided, soft and missing ones."""
    return lq_cases.constrained_lq(seed, N, soft_state=True, two_sided=True)


def session(profile: str = "mid") -> Session:
    from solvers.acados.lq_backend import AcadosLQBackend

    return Session("acados/hpipm", AcadosLQBackend, get_profile(profile), None)


def reference(lq):
    with Session("clarabel", ClarabelBackend, get_profile("high"), None) as s:
        res = s.solve(lq.compile("sparse"))
    assert res.success("high")
    return res


def assert_same(res, ref, *, atol=1e-5):
    assert res.status is Status.OPTIMAL and res.success("mid"), res.message
    np.testing.assert_allclose(res.x, ref.x, atol=atol * max(1.0, float(np.abs(ref.x).max())))
    assert abs(res.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))


def test_acados_lmpc_equals_clarabel_on_the_lmpc_qp():
    """The LMPC QP of t5.1-spiral (two quads, N = 10) from its start: rotor rows active,
    state bounds soft."""
    inst = get_scenario("t5.1-spiral").build()
    ocp = LQTracking(inst, 10)
    lq = ocp.lq_at(0, inst.x0)
    ref = reference(lq)
    assert ocp.active_constraints(ref.extra["X"] + ocp.x_trim, ref.extra["U"] + ocp.u_trim)["input"] > 0
    with session() as s:
        res = s.solve(lq)
        assert_same(res, ref)
        np.testing.assert_allclose(res.extra["U"], ref.extra["U"], atol=1e-4)
        lq2 = ocp.lq_at(7, inst.x0 + 0.05)  # a later step: only x0 and the references change
        res2 = s.solve(lq2)
    assert res2.extra["update"] == "vectors"
    assert_same(res2, reference(lq2))


@pytest.mark.parametrize("seed", [0, 1])
def test_acados_lq_equals_clarabel_on_a_generic_lq(seed):
    """Time-varying dynamics, input and state bounds (hard and soft), one-sided rows (hard
    and soft, one missing at one stage) and a two-sided row from a negated pair; then new
    stage matrices of the same structure, then new parameters only."""
    lq = constrained_lq(seed)
    lq2 = dataclasses.replace(lq, Q=2.0 * lq.Q, R=0.5 * lq.R)
    lq3 = dataclasses.replace(lq2, q=-lq2.q, A=lq2.A[::-1].copy())
    refs = [reference(p) for p in (lq, lq2, lq3)]
    assert lq.compile("sparse").slacks(refs[0].x).max() > 1e-6  # the soft bound is violated
    with session() as s:
        results = [s.solve(p) for p in (lq, lq2, lq3)]
    assert [r.extra["update"] for r in results] == ["setup", "values", "vectors"]
    for res, ref in zip(results, refs):
        assert_same(res, ref)
        assert res.z is not None and np.abs(res.z).max() > 1e-3  # rows active


@pytest.mark.parametrize("N", [8, 10])
def test_the_partially_condensed_qp_gives_the_uncondensed_answer(N):
    """The default solver condenses blocks of three stages (``build.cond_N``: 3 of 8, 4 of
    10, the last block shorter); acados expands its answer to every stage. It equals the
    answer of a solver without condensing (cond_N = N, acados' own default) in the primal
    and in every multiplier, and both equal Clarabel."""
    from solvers.acados.lq_backend import AcadosLQBackend

    lq = constrained_lq(0, N=N)
    ref = reference(lq)
    answers = []
    for cond_N in (None, N):
        backend = lambda name, profile, limit, c=cond_N: AcadosLQBackend(name, profile, limit, cond_N=c)
        with Session("acados/hpipm", backend, get_profile("mid"), None) as s:
            res = s.solve(lq)
        generated = json.loads((Path(res.extra["build"]["path"]) / "acados_ocp.json").read_text())
        assert generated["solver_options"]["qp_solver_cond_N"] == (-(-N // 3) if cond_N is None else N)
        assert_same(res, ref)
        answers.append(res)
    condensed, full = answers
    for field in ("x", "y", "z", "z_box"):
        a, b = getattr(condensed, field), getattr(full, field)
        np.testing.assert_allclose(a, b, atol=1e-5 * max(1.0, float(np.abs(b).max())), err_msg=field)
    assert np.abs(condensed.z).max() > 1e-3 and np.abs(condensed.z_box).max() > 1e-3  # rows and bounds active


def test_a_condensing_horizon_outside_1_to_N_is_refused():
    """cond_N 0 or not an integer: refused by the constructor; over N (which acados would
    build without a word): the solve's recorded error names N, nothing raised."""
    from solvers.acados.lq_backend import AcadosLQBackend

    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="cond_N .*must be an integer from 1"):
            AcadosLQBackend("acados/hpipm", get_profile("mid"), cond_N=bad)
    lq = constrained_lq(0, N=8)
    backend = lambda name, profile, limit: AcadosLQBackend(name, profile, limit, cond_N=9)
    with Session("acados/hpipm", backend, get_profile("mid"), None) as s:
        res = s.solve(lq)
    assert res.status is Status.ERROR and not res.success()
    assert "horizon N = 8" in res.message and "got 9" in res.message, res.message


def test_prepare_builds_before_the_first_solve_which_reports_the_build():
    """Session.prepare makes the generated solver for an LQ layout (the LMPC's setup calls
    it, so the build counts as setup, not as step 0); the first solve then only sets
    values, says so, still carries the build's record, and equals Clarabel. The fallback
    mode's solver is made in prepare too, so that no build falls in a step."""
    from solvers.acados.lq_backend import FALLBACK

    lq = constrained_lq(0)
    lq2 = dataclasses.replace(lq, Q=2.0 * lq.Q)  # the step's data differ from the prepared
    with session() as s:
        assert s.prepare(lq) >= 0.0
        fallback = s._backend._fallback
        assert fallback is not None and fallback.hpipm_mode == FALLBACK["hpipm_mode"] and fallback.build is not None
        assert fallback.build.key != s._backend.build.key
        res = s.solve(lq2)
        again = s.solve(lq2)
    assert res.extra["update"] == "values" and "build" in res.extra
    assert again.extra["update"] == "vectors" and "build" not in again.extra
    assert_same(res, reference(lq2))


def test_negated_rows_pair_into_two_sided_rows_as_a_pairwise_search_finds_them():
    """_Rows.of (one hash per row) against the definition, on a pair with 0.0 against -0.0, a
    negated pair whose soft flags differ (no pair), a negation at one stage only (no pair)
    and a row repeated (each copy pairs with its own twin)."""
    from solvers.acados.lq_layout import _Rows

    lq = constrained_lq(1)
    N, nx, nu = lq.N, lq.nx, lq.nu
    rng = np.random.default_rng(5)
    G = rng.standard_normal((N, 4, nx + nu))
    G[:, 0, 0] = 0.0
    rows = [G[:, 0], -G[:, 0], G[:, 1], -G[:, 1], G[:, 2], G[:, 3], G[:, 0], -G[:, 0]]
    rows[5] = np.where(np.arange(N)[:, None] == 2, -G[:, 2], G[:, 3])  # -row 4 at stage 2 only
    CD = np.stack(rows, axis=1)
    CD[:, 1, 0] = 0.0  # +0.0 where -row 0 has -0.0: equal for array_equal, not as bytes
    soft = np.array([False, False, True, False, False, False, False, False])
    lq = dataclasses.replace(lq, C=CD[:, :, :nx], D=CD[:, :, nx:], d=np.ones((N, 8)), soft_cd=soft)
    assert not np.signbit(lq.C[:, 1, 0]).any() and np.signbit(-lq.C[:, 0, 0]).all()

    def pairwise(lq):
        used, up, lo = set(), [], []
        for i in range(lq.nc):
            if i in used:
                continue
            used.add(i)
            twin = next((j for j in range(lq.nc) if j not in used and lq.soft_cd[j] == lq.soft_cd[i]
                         and np.array_equal(lq.C[:, j], -lq.C[:, i]) and np.array_equal(lq.D[:, j], -lq.D[:, i])), -1)
            used |= {twin} - {-1}
            up.append(i)
            lo.append(twin)
        return up, lo

    rows_ = _Rows.of(lq)
    assert (rows_.up.tolist(), rows_.lo.tolist()) == pairwise(lq)
    assert rows_.up.tolist() == [0, 2, 3, 4, 5, 6] and rows_.lo.tolist() == [1, -1, -1, -1, -1, 7]


def test_move_blocking_and_unrepresentable_costs_are_refused_with_a_reason():
    lq = constrained_lq(0)
    with session() as s:
        res = s.solve(dataclasses.replace(lq, blocks=[4, 4]))
        assert res.status is Status.ERROR and "blocking" in res.message
        Q = lq.Q.copy()
        Q[2] = np.diag([1.0, 1.0, 1.0, 1.0, 0.0])  # q_2 has a component Q_2 cannot produce
        res = s.solve(dataclasses.replace(lq, Q=Q))
        assert res.status is Status.ERROR and "range" in res.message


def test_the_handles_statistics_equal_the_templates():
    """``Handle.statistics``/``stat_int``/``stat_float`` (one declared C getter) read what
    acados_template's ``get_stats`` reads, and the reported QP iterations are its."""
    inst = get_scenario("t5.1-spiral").build()
    lq = LQTracking(inst, 10).lq_at(0, inst.x0)
    with session() as s:
        res = s.solve(lq)
        backend = s._backend
        h, template = backend._h, backend._solver
        np.testing.assert_array_equal(h.statistics(), template.get_stats("statistics"))
        assert h.stat_int("sqp_iter") == int(template.get_stats("sqp_iter")[0])
        assert h.stat_float("time_tot") == float(template.get_stats("time_tot")[0]) > 0.0
        assert res.iterations == int(template.get_stats("statistics")[2, -1]) > 0


def test_stage_buffers_read_and_write_what_the_templates_per_stage_calls_do(monkeypatch):
    """The compiled stage loop (``StageBuffers``, ``Handle.cost_stages``) moves the same
    values as acados_template's one-call-per-stage getters and setters, and so does the
    Python loop it falls back to without a compiler."""
    import solvers.acados.stage_calls as sc
    from solvers.acados.build import StageBuffers

    assert sc.status()["compiled"], sc.status()["reason"]
    inst = get_scenario("t5.1-spiral").build()
    lq = LQTracking(inst, 10).lq_at(0, inst.x0)
    with session() as s:
        s.solve(lq)
        backend = s._backend
        h, template, N = backend._h, backend._solver, lq.N
        sizes = {b"x": [lq.nx] * (N + 1), b"u": [lq.nu] * N + [0]}
        for loop in ("compiled", "python"):
            if loop == "python":
                monkeypatch.setattr(sc, "_loop", lambda: (None, "turned off by the test"))
            bufs = StageBuffers(h, sizes)
            want_x = np.concatenate([template.get(k, "x") for k in range(N + 1)])
            np.testing.assert_array_equal(bufs.read(b"x")[:-1], want_x)
            np.testing.assert_array_equal(bufs.read(b"u")[:-1], np.concatenate([template.get(k, "u") for k in range(N)]))
            new = np.arange(want_x.size, dtype=float) + (loop == "python")
            bufs.write(b"x", new)
            np.testing.assert_array_equal(np.concatenate([template.get(k, "x") for k in range(N + 1)]), new)
            ny = lq.nx + lq.nu
            sizes_y = [ny] * N + [lq.nx]
            yref = np.linspace(-0.1, 0.1, N * ny + lq.nx) * (1 + (loop == "python"))
            before = bufs.read(b"x")[:-1].copy()
            h._stage_calls.clear()
            h.cost_stages(b"yref", yref, sizes_y)
            h.solve()
            ours = bufs.read(b"x")[:-1].copy()
            for k in range(N + 1):
                template.cost_set(k, "yref", yref[k * ny:k * ny + sizes_y[k]])
            h.solve()
            np.testing.assert_allclose(bufs.read(b"x")[:-1], ours, rtol=0, atol=1e-6)  # both to the QP tolerance
            assert np.abs(ours - before).max() > 1e-3  # the references moved the solution


def test_declared_twins_pair_the_rows_of_a_zero_linearisation_as_its_values_do():
    """``LQData.cd_twins`` gives _Rows.of the pairs without values: on the template of a
    relinearised QP (all rows zero, where the values cannot tell the pairs) it yields the
    pairs the hash finds on the real rows; undeclared, the zeros pair differently."""
    from solvers.acados.lq_layout import _Rows

    lq = constrained_lq(1)
    N, nx, nu = lq.N, lq.nx, lq.nu
    G = np.random.default_rng(3).standard_normal((N, 3, nx + nu))
    CD = np.stack([G[:, 0], G[:, 1], -G[:, 0], G[:, 2], -G[:, 1]], axis=1)  # pairs (0, 2), (1, 4)
    real = dataclasses.replace(lq, C=CD[:, :, :nx], D=CD[:, :, nx:], d=np.ones((N, 5)), soft_cd=False)
    found = _Rows.of(real)
    assert found.up.tolist() == [0, 1, 3] and found.lo.tolist() == [2, 4, -1]
    zero = dataclasses.replace(real, C=np.zeros((N, 5, nx)), D=np.zeros((N, 5, nu)))
    assert _Rows.of(zero).up.tolist() != found.up.tolist()  # the case declaring is for
    twins = np.array([2, 4, 0, -1, 1])
    for case in (zero, real):
        declared = _Rows.of(dataclasses.replace(case, cd_twins=twins))
        assert declared.up.tolist() == found.up.tolist() and declared.lo.tolist() == found.lo.tolist()


def test_the_rti_step_qp_is_built_in_setup_and_the_steps_use_that_build():
    """``rti/acados/hpipm`` builds its QP solver in setup from the zero LQ template (its
    rotor rows declared as twins), so a step neither builds nor rebuilds, and the step
    equals rti/clarabel's."""
    from acados_cases import X0, planar_ocp, planar_problem
    from solvers import open_session
    from solvers.nlp.casadi_nlp import NLPWarmStart

    ocp = planar_ocp()
    prob = planar_problem(ocp)
    Xr, Ur = prob.p[6:6 + 11 * 6].reshape(11, 6), prob.p[6 + 11 * 6:].reshape(10, 2)
    start = NLPWarmStart(ocp.initial_guess(X0, Xr, Ur, "reference"))
    with open_session("rti/acados/hpipm", "mid") as s, open_session("rti/clarabel", "mid") as ref:
        s.setup(ocp, steps=True)
        ref.setup(ocp, steps=True)
        inner = s.backend.session._backend
        built = inner.build
        assert built is not None  # built in setup, before any step
        a, b = s.rti_step(prob, start), ref.rti_step(prob, start)
        assert inner.build is built  # the steps' row pairs are the template's: no second build
    assert a.success("mid") and b.success("mid")
    ug = np.concatenate([st.ug for st in ocp.stages[:ocp.N]])  # the rotor rows, paired in acados
    assert np.abs(b.y[ug]).max() > 1e-2 and b.extra["max_slack"] > 1e-2  # rows active, a soft bound violated
    np.testing.assert_allclose(a.x, b.x, atol=1e-4)


def test_a_declaration_the_rows_broke_is_an_error_with_its_reason():
    """acados relies on the declared twins (the only consumer), so it checks them on every
    solve whose rows changed: an update that broke a pair is refused, saying which."""
    lq = constrained_lq(1)
    N, nx, nu = lq.N, lq.nx, lq.nu
    G = np.random.default_rng(4).standard_normal((N, 1, nx + nu))
    CD = np.concatenate([G, -G], axis=1)
    lq = dataclasses.replace(lq, C=CD[:, :, :nx], D=CD[:, :, nx:], d=np.ones((N, 2)), soft_cd=False,
                             cd_twins=[1, 0])
    qp = lq.compile("sparse", dense_blocks=True)
    with session() as s:
        assert s.solve(qp).success("mid")
        qp.update_matrices(D=CD[:, :, nx:] * np.array([1.0, 2.0])[None, :, None])
        res = s.solve(qp)
    assert res.status is Status.ERROR and "cd_twins: row 1 is declared row 0 negated" in res.message


def test_a_qp_hpipm_fails_in_speed_mode_is_solved_again_by_a_robust_mode_solver(monkeypatch):
    """HPIPM in its SPEED mode (the default build) stops at "minimum step length" on this
    LQ problem (a large linear cost, asked for 1e-6): the backend solves it again with a
    solver generated as ``FALLBACK`` says (ROBUST, uncondensed), whose answer equals
    Clarabel's; both attempts' iterations are counted and the first one's failure is
    recorded."""
    import solvers.acados.lq_backend as lq_backend

    base = constrained_lq(6)
    lq = dataclasses.replace(base, q=1e3 * base.q, r=1e3 * base.r)
    ref = reference(lq)
    with session() as s:
        res = s.solve(lq)
        fallback = s._backend._fallback
        assert (fallback.hpipm_mode, fallback._stages) == ("ROBUST", lq.N) and s._backend._stages == 3
    assert res.extra["fallback"].startswith("SPEED on 3 of 8 stages: minimum step length after ")
    first = int(res.extra["fallback"].split("after ")[1].split()[0])
    assert res.iterations > first > 0  # both attempts counted
    assert_same(res, ref)
    monkeypatch.setattr(lq_backend, "_RETRY", ())  # SPEED alone: its own failure, unverified
    with session() as s:
        alone = s.solve(lq)
    assert alone.status is Status.INACCURATE and alone.message == "minimum step length"
    assert not alone.success("mid") and "fallback" not in alone.extra


def test_hpipm_warm_starts_from_its_own_last_answer_only_and_answers_as_a_cold_solve():
    """Along a short closed loop (the LMPC QPs of t5.1-spiral, N = 10, each next start the
    plan's second state), a session warm-starts HPIPM from its previous QP solution: the first solve,
    a solve asked to start cold and one handed a guess from elsewhere are cold; every answer
    equals Clarabel's on the sparse QP; the warm solves take fewer HPIPM iterations than
    cold solves of the same QPs."""
    from solvers.acados.lq_backend import AcadosLQBackend

    inst = get_scenario("t5.1-spiral").build()
    ocp = LQTracking(inst, 10)
    x, lqs = inst.x0, []
    for k in range(6):
        lqs.append(ocp.lq_at(k, x))
        x = reference(lqs[-1]).extra["X"][1] + ocp.x_trim
    cold = Session("acados/hpipm", lambda n, p, t: AcadosLQBackend(n, p, t, warm_start=False),
                   get_profile("mid"), None)
    warm_its, cold_its = 0, 0
    with session() as s, cold:
        for k, lq in enumerate(lqs):
            ref = reference(lq)
            res, res_cold = s.solve(lq), cold.solve(lq)
            assert res.extra["warm_start"] is (k > 0) and res_cold.extra["warm_start"] is False
            assert_same(res, ref)
            assert_same(res_cold, ref)
            if k:
                warm_its, cold_its = warm_its + res.iterations, cold_its + res_cold.iterations
        assert warm_its < cold_its, (warm_its, cold_its)
        assert s.solve(lqs[0], warm_start=False).extra["warm_start"] is False
        assert s.solve(lqs[0], warm_start=reference(lqs[0])).extra["warm_start"] is False
        again = s.solve(lqs[0])
        assert again.extra["warm_start"] is True
        assert_same(again, reference(lqs[0]))


def test_riccati_hands_a_start_with_many_rows_to_acados_built_in_prepare():
    """``riccati+acados/hpipm``: prepare builds the acados solver of its QP path (so the
    first step that takes the path only sets values), and a cold start with more rows
    violated than its limits allow (t5.2-spiral's far start, N = 50, the Table 5.2 options)
    goes to acados/hpipm, whose answer it returns unchanged: the same point and
    iterations as a session of acados/hpipm alone, and Clarabel's optimum."""
    from problems.scenarios.ch5 import T52_CONTROLLER_OPTIONS
    from solvers.acados.lq_backend import AcadosLQBackend
    from solvers.backends.riccati_screen import LIMITS, RiccatiScreenBackend

    inst = get_scenario("t5.2-spiral").build()
    opts = {k: v for k, v in T52_CONTROLLER_OPTIONS["lmpc"].items() if k in ("tension_floor", "tension_rows")}
    lq = LQTracking(inst, 50, **opts).lq_at(0, inst.x0)
    with Session("riccati+acados/hpipm", RiccatiScreenBackend, get_profile("mid"), None) as s:
        s.prepare(lq)
        assert s._backend.sub._backend._h is not None  # built before the first solve
        res = s.solve(lq)
    with Session("acados/hpipm", AcadosLQBackend, get_profile("mid"), None) as s:
        alone = s.solve(lq)
    limit = LIMITS["acados/hpipm"].cold_rows
    assert res.extra["path"] == "qp" and res.extra["update"] == "vectors"
    found = re.fullmatch(rf"active set: cold start with (\d+) rows violated \(> {limit}\)", res.extra["reason"])
    assert found and int(found.group(1)) > limit, res.extra["reason"]
    assert res.iterations == alone.iterations
    np.testing.assert_array_equal(res.x, alone.x)
    assert_same(res, reference(lq))
