"""acados as NLP backends (``acados/sqp``, ``acados/sqp_rti``) on the suite's OCP class:
their answer, mapped to the OCP's variables and multipliers, is verified by the OCP's own
KKT residuals and equals IPOPT's (primal and multipliers) on a converged problem whose
rows, hard bounds and soft bounds are active."""
from __future__ import annotations

import numpy as np
import pytest

from acados_cases import INST, SKIP_REASON, X0, planar_ocp, planar_problem, planar_quad
from solvers import open_session
from solvers.nlp.casadi_nlp import NLPSession, NLPWarmStart
from solvers.types import Status, get_profile

pytestmark = pytest.mark.skipif(INST is None, reason=SKIP_REASON)


def acados(name: str, ocp, profile: str = "mid", **options) -> NLPSession:
    from solvers.acados.nlp_backend import AcadosNLPBackend

    s = NLPSession(name, AcadosNLPBackend, get_profile(profile), None, options)
    s.setup(ocp, steps=True)
    return s


@pytest.fixture(scope="module")
def model():
    return planar_quad()


def ipopt(problem):
    res = open_session("casadi/ipopt", "high").solve(problem)
    assert res.success("high")
    return res


def assert_matches(res, ref, ocp):
    assert res.status is Status.OPTIMAL and res.success("mid"), res.message
    _, U, _ = ocp.unpack(res.x)
    _, U_ref, _ = ocp.unpack(ref.x)
    np.testing.assert_allclose(U[0], U_ref[0], atol=1e-5)  # the first input: what a controller applies
    np.testing.assert_allclose(res.x, ref.x, atol=1e-5)
    scale = float(np.abs(ref.y).max())
    np.testing.assert_allclose(res.y, ref.y, atol=1e-6 * scale)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-6 * scale)


@pytest.mark.parametrize("hard_bounds, rho_quad", [("box", 0.0), ("rows", 10.0)])
def test_sqp_equals_ipopt_on_a_converged_problem(model, hard_bounds, rho_quad):
    ocp = planar_ocp(hard_bounds=hard_bounds, rho_quad=rho_quad, model=model)
    prob = planar_problem(ocp)
    ref = ipopt(prob)
    # not vacuous: a soft bound violated, the hard speed bound and some rotor rows active
    assert ref.extra["max_slack"] > 1e-2
    if hard_bounds == "box":
        lam_hard = ref.z_box[ocp.idx_x[1:][:, ocp.i_hard]]
    else:
        lam_hard = np.concatenate([ref.y[st.xb[:len(ocp.i_hard)]] for st in ocp.stages[1:ocp.N + 1]])
    assert np.abs(lam_hard).max() > 1e-2
    assert max(np.abs(ref.y[st.ug]).max() for st in ocp.stages[:ocp.N]) > 1e-2
    with acados("acados/sqp", ocp) as s:
        res = s.solve(prob)
        assert_matches(res, ref, ocp)
        assert res.verify_time > 0 and res.wall_time >= res.solve_time  # the KKT check apart
        warm = s.solve(prob, ref)  # from IPOPT's primal-dual point: already converged
    assert warm.iterations == 0 and warm.success("mid")


def test_real_time_iterations_converge_to_ipopts_solution(model):
    """RTI steps from the rollout guess reach the Gauss-Newton fixed point, the NLP's KKT
    point; each step is certified by its QP's residuals, recomputed by the suite."""
    ocp = planar_ocp(model=model)
    prob = planar_problem(ocp)
    ref = ipopt(prob)
    x0, Xr, Ur = X0, prob.p[6:6 + 11 * 6].reshape(11, 6), prob.p[6 + 11 * 6:].reshape(10, 2)
    warm = NLPWarmStart(ocp.initial_guess(x0, Xr, Ur))
    with acados("acados/sqp_rti", ocp) as s:
        for _ in range(15):
            res = s.rti_step(prob, warm)
            assert res.success("mid"), res.message
            # the suite's own linearisation and residuals that certify the step, timed apart
            assert res.verify_time > 0 and res.wall_time >= res.solve_time
            warm = NLPWarmStart(res.x, res.y, res.z_box)
        assert ocp.primal_residual(res.x, prob.p) < 1e-8
        assert_matches(res, ref, ocp)
        refused = s.solve(prob)
    assert refused.status is Status.ERROR and "rti_step" in refused.message


def test_one_build_serves_other_weights_and_states(model):
    """Weights, bounds' values and references are set at run time: an OCP with other
    weights loads the same generated solver and still equals IPOPT."""
    with acados("acados/sqp", planar_ocp(model=model)) as s:
        first = s.backend.build
    ocp = planar_ocp(weight=3.0, model=model)
    prob = planar_problem(ocp, X0 * np.array([-1, 1, -1, 1, 1, 1]))
    with acados("acados/sqp", ocp) as s:
        assert s.backend.build.key == first.key and s.backend.build.built is False
        assert_matches(s.solve(prob), ipopt(prob), ocp)


def test_gauss_newton_step_of_sqp_equals_the_rti_step(model):
    """The initial plan's step on acados/sqp (one SQP iteration) is acados/sqp_rti's step."""
    ocp = planar_ocp(model=model)
    prob = planar_problem(ocp)
    x0, Xr, Ur = X0, prob.p[6:6 + 11 * 6].reshape(11, 6), prob.p[6 + 11 * 6:].reshape(10, 2)
    start = NLPWarmStart(ocp.initial_guess(x0, Xr, Ur, "reference"))
    with acados("acados/sqp", ocp) as s, acados("acados/sqp_rti", ocp) as r:
        a, b = s.initial_plan(prob), r.rti_step(prob, start)
        assert a.success("mid") and b.success("mid")
        np.testing.assert_allclose(a.x, b.x, atol=1e-6)
        again = s.solve(prob)  # the iteration limit is restored after the step
    assert again.success("mid") and again.iterations > 1


def test_statuses_and_refusals(model):
    ocp = planar_ocp(model=model)
    prob = planar_problem(ocp)
    with acados("acados/sqp", ocp, max_iter=2) as s:
        res = s.solve(prob)
        assert res.status is Status.MAX_ITER and not res.success()
        with pytest.raises(ValueError, match="acados/sqp_rti"):
            s.rti_step(prob, NLPWarmStart(res.x))
    from solvers.acados.nlp_backend import AcadosNLPBackend

    profile = get_profile("default")
    with pytest.raises(ValueError, match="no run-time option 'tol_stat'"):
        AcadosNLPBackend("acados/sqp_rti", profile, solver_options={"tol_stat": 1e-3})
    with pytest.raises(ValueError, match="must be a float"):
        AcadosNLPBackend("acados/sqp", profile, solver_options={"alpha_min": "small"})
    with pytest.raises(ValueError, match="Gauss-Newton"):
        AcadosNLPBackend("acados/sqp", profile, hessian="exact")
    with pytest.raises(ValueError, match="unknown acados NLP backend"):
        AcadosNLPBackend("acados/ipm", profile)
    for bad in (0, 2.5, "3", True):  # the condensing horizon: an integer from 1 to N
        with pytest.raises(ValueError, match="cond_N .*must be an integer from 1"):
            AcadosNLPBackend("acados/sqp_rti", profile, solver_options={"cond_N": bad})
    with pytest.raises(ValueError, match=f"horizon N = {ocp.N} .*got {ocp.N + 1}"):  # acados would take it
        AcadosNLPBackend("acados/sqp_rti", profile, solver_options={"cond_N": ocp.N + 1}).structure(ocp)
    assert AcadosNLPBackend("acados/sqp", profile, solver_options={"cond_N": ocp.N}).structure(ocp)["cond_N"] == ocp.N


def test_hpipm_starts_from_the_last_solved_qp_unless_the_user_sets_the_warm_start(model):
    """acados' default starts every QP cold, and a warm start from a new solver's zero QP
    solution fails (HPIPM: NaN); the backend warm-starts once a QP was solved. RTI steps from
    the rollout: the first cold, the later warm, fewer QP iterations than with the user's
    ``qp_warm_start = 0`` (acados' default), and both reach IPOPT's solution."""
    ocp = planar_ocp(model=model)
    prob = planar_problem(ocp)
    ref = ipopt(prob)
    x0, Xr, Ur = X0, prob.p[6:6 + 11 * 6].reshape(11, 6), prob.p[6 + 11 * 6:].reshape(10, 2)
    its = {}
    for label, options in (("managed", {}), ("cold", {"solver_options": {"qp_warm_start": 0}})):
        warm, seen, total = NLPWarmStart(ocp.initial_guess(x0, Xr, Ur)), [], 0
        with acados("acados/sqp_rti", ocp, **options) as s:
            for _ in range(15):
                res = s.rti_step(prob, warm)
                assert res.success("mid"), res.message
                seen.append(res.extra["qp_warm_start"])
                total += res.extra["qp_iter_count"]
                warm = NLPWarmStart(res.x, res.y, res.z_box)
        assert_matches(res, ref, ocp)
        assert seen == ([False] + [True] * 14 if label == "managed" else [False] * 15)
        its[label] = total
    assert its["managed"] < its["cold"], its
