"""The ``rti/<backend>`` NLP backends (solvers/nlp/lq_step.py): the OCP's Gauss-Newton step
posed as an LQ problem and solved by the suite's LQ and QP backends. Checked against a second
formulation of the same step (CasADi's conic over the NLP's own sparse Jacobian, the
``casadi/sqpmethod+<qp>`` RTI step), and the mapped multipliers against the stationarity of
that QP computed from the NLP's Jacobian (not from the LQ data the backend built)."""
from __future__ import annotations

import functools

import numpy as np
import pytest

import solvers
from problems.nmpc_problem import nmpc_ocp
from problems.scenarios import get_scenario
from solvers.nlp.casadi_nlp import NLPWarmStart
from solvers.types import Status

N = 8
STEP_BACKENDS = [b for b in ("rti/riccati+piqp", "rti/riccati+clarabel", "rti/hpipm", "rti/piqp", "rti/clarabel")
                 if b in solvers.available_backends("nlp")]


@functools.cache
def case():
    """The Table 5.2 OCP (two quads, rotor rows, soft state bounds, cable-tension path rows)
    at the far start, linearised along the reference: rows active, slacks positive."""
    inst = get_scenario("t5.2-spiral").build()
    ocp = nmpc_ocp(inst, N, tension_floor=0.1, compiled="none")
    Xr, Ur = inst.ref_window(0, N + 1)
    problem = ocp.problem(inst.x0, Xr, Ur[:N])
    w0 = ocp.initial_guess(inst.x0, Xr, Ur[:N], "reference")
    return ocp, problem, w0


@functools.cache
def reference_step():
    ocp, problem, w0 = case()
    with solvers.open_session("casadi/sqpmethod+piqp") as s:
        s.setup(ocp, steps=True)
        res = s._step(problem, NLPWarmStart(w0), s.backend.gauss_newton_step)
    assert res.status is Status.OPTIMAL and res.success()
    return res


def step(backend):
    ocp, problem, w0 = case()
    s = solvers.open_session(backend)
    s.setup(ocp, steps=True)
    return s.rti_step(problem, NLPWarmStart(w0))


@pytest.mark.parametrize("backend", STEP_BACKENDS)
def test_the_lq_step_is_casadis_gauss_newton_step(backend):
    ref = reference_step()
    res = step(backend)
    assert res.status is Status.OPTIMAL and res.success(), res.message
    scale = max(1.0, np.abs(ref.x).max())
    np.testing.assert_allclose(res.x, ref.x, atol=2e-3 * scale)  # both at their QP solver's tolerance
    np.testing.assert_allclose(res.objective, ref.objective, rtol=1e-4)


@pytest.mark.parametrize("backend", STEP_BACKENDS)
def test_the_mapped_multipliers_make_the_step_stationary(backend):
    """H d + grad f + J'lam_g + lam_x = 0 with the NLP's own Jacobian at the linearisation
    point, and every multiplier on the side its row is active on: the row mapping (gaps,
    x_0, input rows, path rows, soft-bound rows, slack bounds) is right."""
    ocp, problem, w0 = case()
    res = step(backend)
    f, grad, g, J = (np.asarray(a, float) for a in ocp.jac_fg_fn(w0, problem.p))
    d = res.x - w0
    H = ocp.H_gn
    r = H @ d + grad.ravel() + J.T @ res.y + res.z_box
    lam = max(1.0, np.abs(res.y).max())
    assert np.abs(r).max() <= 1e-5 * lam, f"stationarity {np.abs(r).max():.2e} (|lam| {lam:.1e})"
    lin = g.ravel() + J @ d  # the linearised rows at the step
    tol = 1e-6 * max(1.0, np.abs(lin).max())
    assert np.all(lin >= ocp.lbg - tol) and np.all(lin <= ocp.ubg + tol)
    upper_only = np.isinf(ocp.lbg) & np.isfinite(ocp.ubg)
    lower_only = np.isfinite(ocp.lbg) & np.isinf(ocp.ubg)
    assert np.all(res.y[upper_only] >= -1e-6 * lam) and np.all(res.y[lower_only] <= 1e-6 * lam)
    path_rows = np.concatenate([st.h for st in ocp.stages[:N]])
    slack = ocp.idx_s.ravel()
    assert np.all(res.z_box[slack] <= 1e-6 * lam)
    # the case exercises the mapping: tension rows bind (at N = 8: 5 of them), the slacks sit at
    # their bound with multiplier -rho
    assert np.sum(np.abs(res.y[path_rows]) > 1e-6 * lam) >= 1
    np.testing.assert_allclose(res.z_box[slack], -ocp.rho, rtol=1e-4)


@functools.cache
def _far_start_ocp(n):
    return nmpc_ocp(get_scenario("t5.2-spiral").build(), n, tension_floor=0.1, compiled="none")


@pytest.mark.parametrize("backend", STEP_BACKENDS)
def test_the_far_start_step_at_the_thesis_horizon_passes_the_default_profile(backend):
    """N = 50: 2,700 complementarity pairs, which the session's duality gap sums. A
    solver that bounds each pair at the profile's tolerance / 100 alone (rti/hpipm before
    its tolerance scaled with the pairs) left a gap over the default 1e-3 here."""
    inst = get_scenario("t5.2-spiral").build()
    ocp = _far_start_ocp(50)
    Xr, Ur = inst.ref_window(0, 51)
    problem = ocp.problem(inst.x0, Xr, Ur[:50])
    with solvers.open_session(backend) as s:
        s.setup(ocp, steps=True)
        res = s.rti_step(problem, NLPWarmStart(ocp.initial_guess(inst.x0, Xr, Ur[:50], "reference")))
    assert res.status is Status.OPTIMAL and res.success(), (res.message, res.duality_gap)


def test_nmpc_rti_through_the_lq_step_applies_casadis_inputs():
    """Five closed-loop steps of nmpc_rti: rti/riccati+piqp and casadi/sqpmethod+piqp take the
    same steps from the same shifted iterates (same inputs to the QP solvers' tolerance)."""
    from bench.sim import simulate
    from problems.controllers import make_controller

    runs = {}
    for backend in ("rti/riccati+piqp", "casadi/sqpmethod+piqp"):
        inst = get_scenario("t5.2-spiral").build()
        ctl = make_controller("nmpc_rti", inst, backend=backend, horizon=N, compiled="none")
        tr = simulate(inst, ctl, n_steps=5)
        ctl.close()
        assert tr.status == "completed", tr.message
        runs[backend] = tr
    a, b = (np.asarray(runs[k].u_applied) for k in runs)
    np.testing.assert_allclose(a, b, atol=1e-3 * max(1.0, np.abs(b).max()))


def test_rti_names_are_checked():
    with pytest.raises(ValueError, match="unknown backend"):
        solvers.open_session("rti/no-such-solver")
    from solvers.nlp.lq_step import LQStepBackend

    with pytest.raises(ValueError, match="not a QP or LQ backend"):
        LQStepBackend("rti/casadi/ipopt", solvers.PROFILES["default"])
    with pytest.raises(ValueError, match="Gauss-Newton"):
        LQStepBackend("rti/riccati+piqp", solvers.PROFILES["default"], hessian="exact")
    ocp, problem, w0 = case()
    s = solvers.open_session("rti/riccati+piqp")
    res = s.solve(problem, NLPWarmStart(w0))  # not an NLP solver: a recorded error, not a crash
    assert res.status is Status.ERROR and "real-time iterations" in res.message


def test_nmpc_refuses_an_rti_only_backend():
    from problems.controllers import make_controller

    inst = get_scenario("t5.2-spiral").build()
    with pytest.raises(ValueError, match="needs an NLP backend"):
        make_controller("nmpc", inst, backend="rti/riccati+piqp", horizon=N, compiled="none")


# ---------------------------------------------------------------- sqp/<backend>: the step iterated
def test_sqp_converges_to_ipopts_kkt_point_from_the_far_start():
    """``sqp/riccati+piqp`` on the Table 5.2 OCP at the far start (rows active, slacks
    positive): converged by its own test, certified by the session's KKT residuals, at
    IPOPT's cost and inputs; its first iterate is the Gauss-Newton step itself."""
    ocp, problem, w0 = case()
    ref = solvers.open_session("casadi/ipopt", "high").solve(problem, NLPWarmStart(w0))
    assert ref.success("high"), ref.message
    with solvers.open_session("sqp/riccati+piqp", "mid") as s:
        res = s.solve(problem, NLPWarmStart(w0), reference=ref)
        one = solvers.open_session("sqp/riccati+piqp", "mid", options={"max_iter": 1}).solve(problem, NLPWarmStart(w0))
    assert res.status is Status.OPTIMAL and res.success("mid"), res.message
    assert res.iterations > 1 and res.cost_error < 1e-6
    np.testing.assert_allclose(ocp.unpack(res.x)[1], ocp.unpack(ref.x)[1], atol=1e-3)
    # one iteration: not converged, said so, and not certified
    assert one.status is Status.MAX_ITER and not one.success() and "max_iter" in one.message
    assert one.iterations == 1


def test_sqp_options_and_names_are_checked():
    from solvers.nlp.lq_sqp import LQSQPBackend

    with pytest.raises(ValueError, match="unknown backend"):
        solvers.open_session("sqp/no-such-solver")
    with pytest.raises(ValueError, match="positive integer"):
        LQSQPBackend("sqp/riccati+piqp", solvers.PROFILES["default"], max_iter=0)
    with pytest.raises(ValueError, match="solver_options"):
        LQSQPBackend("sqp/riccati+piqp", solvers.PROFILES["default"], solver_options={"a": 1})
    names = solvers.available_backends("nlp")
    assert {"sqp/riccati+piqp", "rti/riccati+piqp"} <= set(names)
    from problems.controllers.nmpc import _nlp_backends

    assert "sqp/riccati+piqp" in _nlp_backends(rti=False) and "sqp/riccati+piqp" not in _nlp_backends(rti=True)


def test_sqp_through_hpipm_converges_from_a_start_at_rest():
    """t5.1-eight from its start (at rest on its reference): the first linearisation has
    exact zeros that later iterates fill. ``sqp/hpipm`` converges there to the point of
    ``sqp/clarabel``, the same method through another QP solver (before the structured
    form's patterns were fixed, HPIPM dropped the new entries and the SQP stalled at a
    primal residual of 6e-5 until its iteration limit)."""
    inst = get_scenario("t5.1-eight").build()
    ocp = nmpc_ocp(inst, N, compiled="none")
    Xr, Ur = inst.ref_window(0, N + 1)
    problem = ocp.problem(inst.x0, Xr, Ur[:N])
    w0 = ocp.initial_guess(inst.x0, Xr, Ur[:N], "reference")
    out = {}
    for backend in ("sqp/hpipm", "sqp/clarabel"):
        with solvers.open_session(backend) as s:
            out[backend] = s.solve(problem, NLPWarmStart(w0))
    for backend, res in out.items():
        assert res.status is Status.OPTIMAL and res.success(), (backend, res.message)
    assert out["sqp/hpipm"].iterations > 1  # the second linearisation was solved
    np.testing.assert_allclose(ocp.unpack(out["sqp/hpipm"].x)[1], ocp.unpack(out["sqp/clarabel"].x)[1], atol=1e-4)
