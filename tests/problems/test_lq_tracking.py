"""The LQ tracking problem of the linearised plant (problems.lq_tracking): its QP forms
agree with each other, with the Riccati solution, and with an independent cvxpy model."""

import cvxpy as cp
import numpy as np
import pytest

import solvers
from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario
from solvers.types import Status

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def _solve(prob, backend="clarabel"):
    """A high-accuracy solve (the comparisons below are at 1e-6 and tighter)."""
    res = solvers.solve(prob, backend, "high")
    assert res.status is Status.OPTIMAL, f"{backend}: {res.status} {res.message}"
    return res


@pytest.fixture(scope="module")
def spiral():
    return get_scenario("t5.1-spiral").build()


@pytest.fixture(scope="module")
def disturbed():
    return get_scenario("t5.2-spiral").build()


def _offset_state(inst, k, rng, scale=0.05):
    """A state near the reference at step k (positions and angles perturbed)."""
    x = inst.ref_window(k, 1)[0][0].copy()
    return x + scale * rng.standard_normal(inst.system.nx) * np.tile([1.0, 0.2], inst.system.nx // 2)


@pytest.mark.parametrize("time_varying", [False, True])
def test_unconstrained_forms_equal_riccati(spiral, time_varying):
    ocp = LQTracking(spiral, 30, input_limits=False, state_bounds=False, time_varying=time_varying)
    rng = np.random.default_rng(0)
    for k in (0, 37):
        x = _offset_state(spiral, k, rng)
        Xr, Ur = ocp.solve_riccati(k, x)
        for form in ("sparse", "condensed"):
            sol = _solve(ocp.problem(k, x, form))
            X, U = ocp.unpack(sol.x, form)
            np.testing.assert_allclose(U, Ur, atol=1e-6, err_msg=f"{form} k={k}")
            np.testing.assert_allclose(X, Xr, atol=1e-6, err_msg=f"{form} k={k}")
        np.testing.assert_allclose(X[0], x, atol=1e-12)


def test_time_invariant_problem_keeps_matrix_objects_time_varying_hands_new_ones(spiral):
    lti = LQTracking(spiral, 15)
    p0, p1 = lti.problem(0, spiral.x0), lti.problem(5, spiral.x0)
    assert p0.P is p1.P and p0.A is p1.A and p0.G is p1.G
    assert not np.array_equal(p0.q, p1.q)
    ltv = LQTracking(spiral, 15, time_varying=True)
    q0, q1 = ltv.problem(0, spiral.x0), ltv.problem(40, spiral.x0)
    assert q0.A is not q1.A and q0.P is q1.P  # sparse: only the dynamics rows change
    assert np.array_equal(q0.A.indptr, q1.A.indptr) and np.array_equal(q0.A.indices, q1.A.indices)
    c0, c1 = ltv.problem(0, spiral.x0, "condensed"), ltv.problem(40, spiral.x0, "condensed")
    assert c0.P is not c1.P and c0.P.shape == c1.P.shape


def test_sparse_and_condensed_give_the_same_constrained_inputs(disturbed):
    """Start far from the reference: rotor limits and (soft) state bounds are active."""
    ocp = LQTracking(disturbed, 20)
    x = disturbed.x0
    sols = {f: _solve(ocp.problem(0, x, f)) for f in ("sparse", "condensed")}
    (Xs, Us), (Xc, Uc) = (ocp.unpack(sols[f].x, f) for f in ("sparse", "condensed"))
    act = ocp.active_constraints(Xs, Us)
    assert act["input"] > 0 and act["u0"] > 0  # the rotor limits shape the solution
    np.testing.assert_allclose(Uc[0], Us[0], atol=1e-6)  # the applied input
    np.testing.assert_allclose(Uc, Us, atol=1e-4)  # the plan (weakly determined at its end)
    np.testing.assert_allclose(Xc, Xs, atol=1e-4)
    # the plan respects the rotor limits
    G, lo, hi = disturbed.actuators.input_constraints()
    f = Us @ G.T
    assert f.min() >= lo.min() - 1e-6 and f.max() <= hi.max() + 1e-6


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_move_blocking_holds_inputs_over_blocks(disturbed, form):
    ocp = LQTracking(disturbed, 20, Nc=6)  # five free moves, the sixth held to the end
    assert ocp.lq.blocks == (1, 1, 1, 1, 1, 15)
    sol = _solve(ocp.problem(0, disturbed.x0, form))
    X, U = ocp.unpack(sol.x, form)
    np.testing.assert_allclose(U[5:], np.broadcast_to(U[5], U[5:].shape), atol=1e-12)
    assert np.ptp(U[:6, 0]) > 1e-3  # the free moves do move
    free = LQTracking(disturbed, 20)
    Xf, Uf = free.unpack(_solve(free.problem(0, disturbed.x0, form)).x, form)
    assert not np.allclose(Uf[5:], Uf[5])  # unblocked, the tail would change
    other = "condensed" if form == "sparse" else "sparse"
    X2, U2 = ocp.unpack(_solve(ocp.problem(0, disturbed.x0, other)).x, other)
    np.testing.assert_allclose(U2[0], U[0], atol=1e-6)
    np.testing.assert_allclose(U2, U, atol=1e-4)


def test_soft_state_bounds_record_slack_and_hard_ones_are_infeasible(spiral):
    """Start beyond the wall x >= -0.5: the soft problem pays slack, the hard one fails."""
    x = spiral.trim.x.copy()
    x[0] = -0.7  # 0.2 m beyond the wall
    soft = LQTracking(spiral, 20)
    sol = _solve(soft.problem(0, x))
    s = soft.slacks(sol.x)
    assert s.min() >= -1e-8 and s.max() > 0.01
    X, U = soft.unpack(sol.x)
    viol = np.max(np.maximum(soft.x_lo - X[1:], X[1:] - soft.x_hi))
    assert viol <= s.max() + 1e-6  # the predicted states exceed the bounds only by slack
    hard = LQTracking(spiral, 20, soft=False)
    assert solvers.solve(hard.problem(0, x), "clarabel", "high").status is Status.INFEASIBLE


def test_cvxpy_natural_model_and_matrix_qp_have_the_same_optimum(disturbed):
    """One source of truth: an independent cvxpy model (x, u, dynamics constraints, rotor
    limits through the mixer, soft state bounds) and the matrix QP of LQTracking, solved by
    another solver, reach the same optimum value and inputs."""
    inst, N = disturbed, 15
    ocp = LQTracking(inst, N)
    s = inst.system
    xt, ut = inst.trim
    A, B = s.linearize(xt, ut, dt=inst.dt)
    G, lo, hi = inst.actuators.input_constraints()
    x_lo, x_hi = inst.state_bounds
    b = np.isfinite(x_lo) | np.isfinite(x_hi)
    k0 = 10
    x0 = _offset_state(inst, k0, np.random.default_rng(3), scale=0.3)
    Xr, Ur = inst.ref_window(k0, N + 1)

    x = cp.Variable((N + 1, s.nx))
    u = cp.Variable((N, s.nu))
    sl = cp.Variable((N, int(b.sum())), nonneg=True)
    cost, cons = 0, [x[0] == x0]
    for k in range(N):
        cons.append(x[k + 1] - xt == A @ (x[k] - xt) + B @ (u[k] - ut))
        cons += [G @ u[k] >= lo, G @ u[k] <= hi]
        cons += [x[k + 1][b] <= np.where(np.isfinite(x_hi), x_hi, 1e9)[b] + sl[k],
                 x[k + 1][b] >= np.where(np.isfinite(x_lo), x_lo, -1e9)[b] - sl[k]]
        cost += 0.5 * cp.quad_form(x[k] - Xr[k], inst.Q) + 0.5 * cp.quad_form(u[k] - Ur[k], inst.R)
    cost += 0.5 * cp.quad_form(x[N] - Xr[N], inst.Qf)
    cost += ocp.lq.rho[0] * cp.sum(sl) + 0.5 * ocp.lq.rho_quad[0] * cp.sum_squares(sl)
    model = cp.Problem(cp.Minimize(cost), cons)
    model.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert model.status == "optimal"

    prob = ocp.problem(k0, x0)
    sol = _solve(prob, "piqp")
    J = sol.objective + ocp.qp().objective_offset(**ocp.params(k0, x0))
    assert J == pytest.approx(model.value, rel=1e-7)
    X, U = ocp.unpack(sol.x)
    np.testing.assert_allclose(U[0], u.value[0], atol=1e-6)
    np.testing.assert_allclose(U, u.value, atol=1e-4)
    np.testing.assert_allclose(X, x.value, atol=1e-4)
    # the plan really uses constraints (so the comparison is not the unconstrained one)
    assert ocp.active_constraints(X, U)["total"] > 0


def test_shift_and_pack_roundtrip(spiral):
    ocp = LQTracking(spiral, 12)
    sol = _solve(ocp.problem(3, spiral.x0))
    X, U = ocp.unpack(sol.x)
    for form in ("sparse", "condensed"):
        z = ocp.pack(X, U, form)
        X2, U2 = ocp.unpack(z, form, x=X[0])
        np.testing.assert_allclose(U2, U, atol=1e-9)
    Xs, Us = ocp.shift(X, U, 3)
    np.testing.assert_allclose(Xs[:-1], X[1:])
    np.testing.assert_allclose(Us[:-1], U[1:])
    np.testing.assert_allclose(Us[-1], U[-1])


def test_bad_arguments_raise():
    inst = get_scenario("t5.1-eight").build()
    with pytest.raises(ValueError, match="N"):
        LQTracking(inst, 0)
    with pytest.raises(ValueError, match="Nc"):
        LQTracking(inst, 10, Nc=3, blocks=[5, 5])
    with pytest.raises(ValueError, match="form"):
        LQTracking(inst, 10).qp("dense")


def test_cable_tension_rows_are_the_linearised_tensions(disturbed):
    """The taut-cable rows (``tension_floor``): their coefficients are the tensions'
    derivatives at the trim (central differences of PayloadSystem.tensions), soft, after the
    hard rotor rows; a plan of the constrained QP keeps every linearised tension above the
    floor, and the sparse and condensed forms agree on it."""
    from problems.lq_tracking import tension_linearisation

    inst, s = disturbed, disturbed.system
    xt, ut = inst.trim
    Tx, Tu, T0 = tension_linearisation(s, xt, ut)
    np.testing.assert_allclose(T0, s.tensions(xt, ut), rtol=1e-12)
    eps = 1e-6
    for j in range(s.nx):
        e = np.zeros(s.nx); e[j] = eps
        np.testing.assert_allclose(Tx[:, j], (s.tensions(xt + e, ut) - s.tensions(xt - e, ut)) / (2 * eps),
                                   atol=1e-6)
    for j in range(s.nu):
        e = np.zeros(s.nu); e[j] = eps
        np.testing.assert_allclose(Tu[:, j], (s.tensions(xt, ut + e) - s.tensions(xt, ut - e)) / (2 * eps),
                                   atol=1e-6)
    plain, taut = LQTracking(inst, 20), LQTracking(inst, 20, tension_floor=0.9)
    nq = s.n_quads
    assert taut.lq.D.shape[1] == plain.lq.D.shape[1] + nq
    np.testing.assert_array_equal(taut.lq.soft_cd, [False] * plain.lq.D.shape[1] + [True] * nq)
    x = inst.x0
    Xs = []
    for form in ("sparse", "condensed"):
        X, U = taut.unpack(_solve(taut.problem(0, x, form)).x, form, x=x)
        T_lin = T0 + (X[:-1] - xt) @ Tx.T + (U - ut) @ Tu.T
        assert T_lin.min() >= 0.9 * T0.min() - 1e-6  # the floor holds (no slack needed here)
        Xs.append(X)
    np.testing.assert_allclose(Xs[0], Xs[1], atol=1e-6)
    X0, U0 = plain.unpack(_solve(plain.problem(0, x)).x, x=x)
    T_free = T0 + (X0[:-1] - xt) @ Tx.T + (U0 - ut) @ Tu.T
    assert T_free.min() < 0.9 * T0.min() - 1e-3  # the rows change the plan


def test_relinearised_tension_rows_are_exact_at_stage_0(disturbed):
    """``tension_rows="plan"``: rows linearised along a trajectory from the measured state.
    At stage 0 the state is fixed and the tensions are affine in u, so the row equals the
    tension itself for any input (PayloadSystem.tensions, the domain check's formula); at
    later stages it is the tangent at the plan (central differences)."""
    inst = disturbed
    s = inst.system
    tr = LQTracking(inst, 10, tension_floor=0.3, tension_rows="plan")
    rng = np.random.default_rng(4)
    xt, ut = tr.x_trim, tr.u_trim
    X = xt + 0.05 * rng.standard_normal((11, s.nx))
    U = ut + 0.5 * rng.standard_normal((10, s.nu))
    tr.relinearise_tensions(X, U)
    nT = s.n_quads
    C, D, d = tr.lq.C[:, -nT:], tr.lq.D[:, -nT:], tr.lq.d[:, -nT:]
    floor = 0.3 * s.tensions(xt, ut)
    for u in (U[0], ut + rng.standard_normal(s.nu)):  # T(x_0, u) - floor = d - C dx - D du
        lhs = d[0] - C[0] @ (X[0] - xt) - D[0] @ (u - ut)
        np.testing.assert_allclose(lhs, s.tensions(X[0], u) - floor, rtol=1e-9, atol=1e-9)
    k, eps = 5, 1e-6
    e = np.zeros(s.nx)
    e[3] = eps
    fd = (s.tensions(X[k] + e, U[k]) - s.tensions(X[k] - e, U[k])) / (2 * eps)
    np.testing.assert_allclose(-C[k][:, 3], fd, rtol=1e-6, atol=1e-8)
    qp = tr.qp("sparse")  # compiled forms take the new rows
    np.testing.assert_allclose(qp.lq.d[:, -nT:], d)
    before = LQTracking(inst, 10, tension_floor=0.3, tension_rows="plan")
    before.qp("sparse")  # compiled before the rows change: takes them when next used
    before.relinearise_tensions(X, U)
    caught_up, fresh = before.problem(0, X[0]), before.lq.compile("sparse").problem(**before.params(0, X[0]))
    np.testing.assert_array_equal(caught_up.G.toarray(), fresh.G.toarray())
    np.testing.assert_array_equal(caught_up.h, fresh.h)
    with pytest.raises(ValueError, match="tension_rows='plan'"):
        LQTracking(inst, 10, tension_floor=0.3).relinearise_tensions(X, U)


def test_each_relinearisation_takes_its_own_trajectory(disturbed):
    """The tension map is evaluated into reused arrays (``BufferedCall``): a second
    relinearisation has the second trajectory's rows (stage 0 exact, as above), and the rows
    of the first, kept by the caller, are not overwritten by it."""
    inst = disturbed
    s = inst.system
    tr = LQTracking(inst, 10, tension_floor=0.3, tension_rows="plan")
    rng = np.random.default_rng(5)
    xt, ut, nT = tr.x_trim, tr.u_trim, s.n_quads
    floor = 0.3 * s.tensions(xt, ut)
    kept = []
    for _ in range(2):
        X = xt + 0.05 * rng.standard_normal((11, s.nx))
        U = ut + 0.5 * rng.standard_normal((10, s.nu))
        tr.relinearise_tensions(X, U)
        C, D, d = tr.lq.C[:, -nT:], tr.lq.D[:, -nT:], tr.lq.d[:, -nT:]
        np.testing.assert_allclose(d[0] - C[0] @ (X[0] - xt) - D[0] @ (U[0] - ut),
                                   s.tensions(X[0], U[0]) - floor, rtol=1e-9, atol=1e-9)
        kept.append((X, U, C.copy(), d, D))
    X, U, C_copy, d, D = kept[0]
    np.testing.assert_array_equal(kept[0][3], d)  # the first rows' arrays, after the second call
    np.testing.assert_allclose(d[0] - C_copy[0] @ (X[0] - xt) - D[0] @ (U[0] - ut),
                               s.tensions(X[0], U[0]) - floor, rtol=1e-9, atol=1e-9)
