"""The incentive Stackelberg game (thesis chapter 6) against its QP formulations.

- the team-optimal trajectory of the recursions is the solution of the team QP, solved by
  every backend of ``solvers.available_backends()`` (riccati takes it as an LQ problem with
  stacked inputs);
- the follower's best reply, solved as a QP (J2 minimised over u2 with the leader's
  incentive strategy substituted into the dynamics and into J2), is u2^t: the incentive
  works, at several horizons and random initial states; without it (P = L = U = 0) the
  follower's reply differs;
- both also with time-varying A_k, B_k, c_k linearised along a reference
  (``DiscreteModel.jacobians``);
- the thesis' state-independent conditions (6.35) cannot be met, and its strategy class
  (offset U, no reaction) cannot reach the last stage of this plant.

A backend's answer is taken at the first accuracy profile it certifies
(``QPResult.success``), "high" then "mid". The backends that certify neither on a problem
are listed in ``FAILS`` with the status they end with and the measured reason: each is a
strict expected failure, so a backend that starts certifying, or fails another way, fails
the test until the list is updated. The QPs here are ill-conditioned (the follower's
reduced Hessian has eigenvalues from 1e-2 to 2e5: Q2 + P'R21 P with |P| ~ 1e2 against
R22's 0.01), so a residual within tolerance does not bound the solution error by it.
Each answer is compared through a certificate computed from the answer itself,
|U - U*| <= |grad J(U)| / lambda_min(H) (``Certificate``): the backend's inputs must agree
with the recursion's within the sum of both certificates, the team certificate must be
informative (< 1e-3 |U|), and without the incentive the follower's reply must lie
certifiably (10x the certificates) away from u2^t.
"""
import numpy as np
import pytest

from problems.discrete import DiscreteModel
from problems.reference_state import state_reference
from problems.references import make_reference
from problems.scenarios import ch6, get_scenario
from problems.systems import make_system
from solvers.lq import game as G
from solvers.lq import solve_riccati
from solvers.metrics import fill_accuracy
from solvers.types import QPResult, Status, get_profile

from solvers import available_backends, solve

BACKENDS = available_backends()
# measured on the 10-stage follower QP: 37-51 s per solve (and on the team QP it claims
# "optimal" with a dual residual of 1.1): beyond this file's time budget
SLOW = {"casadi/superscs": "37-51 s per solve on the 10-stage follower QP (measured)"}
# the QPs every backend is asked: the team QP and the follower's with and without the
# incentive, of the time-invariant game (ti) and of the time-varying one (tv)
PROBLEMS = ("ti-team", "ti-follower", "ti-follower-no-incentive", "tv-team", "tv-follower",
            "tv-follower-no-incentive")
# (problem, backend) -> (the status it ends with, what was measured at "mid": residuals
# primal, dual, gap against mid's 1e-6). QPALM on tv-follower-no-incentive left the list: with
# qpalm 1.3.0, numpy 2.4.6, scipy 1.17.1 it certifies mid (gap 4.2e-07; an earlier environment
# measured 7.3e-06)
FAILS: dict[tuple[str, str], tuple[str, str]] = {
    ("ti-team", "casadi/highs"): ("inaccurate", "primal 1.4e-01, dual 3.0e+01 (SOLVER_RET_UNKNOWN Not Set)"),
    ("ti-follower-no-incentive", "casadi/highs"): ("inaccurate", "primal 4.6e-01, dual 3.0e+02 (SOLVER_RET_UNKNOWN Not Set)"),
    ("tv-team", "casadi/highs"): ("optimal", "gap 1.2e-06"),
    ("tv-follower", "casadi/highs"): ("optimal", "gap 1.2e-06"),
    ("tv-follower-no-incentive", "casadi/highs"): ("inaccurate", "primal 8.4e-01, dual 5.4e+02 (SOLVER_RET_UNKNOWN Not Set)"),
    ("ti-team", "casadi/proxqp"): ("optimal", "gap 3.3e-05"),
    ("ti-follower", "casadi/proxqp"): ("optimal", "gap 1.4e-05"),
    ("ti-follower-no-incentive", "casadi/proxqp"): ("optimal", "gap 2.2e-05"),
    ("tv-team", "casadi/proxqp"): ("optimal", "gap 1.1e-06"),
    ("tv-follower", "casadi/proxqp"): ("optimal", "gap 2.2e-05"),
    ("tv-follower-no-incentive", "casadi/proxqp"): ("optimal", "gap 1.7e-05"),
    ("ti-team", "cvxpy/ECOS"): ("optimal", "dual 8.0e-06"),
    ("ti-follower", "cvxpy/ECOS"): ("optimal", "dual 6.9e-04, gap 7.1e-04"),
    ("ti-follower-no-incentive", "cvxpy/ECOS"): ("optimal", "dual 2.6e-02, gap 1.5e-02"),
    ("tv-team", "cvxpy/ECOS"): ("optimal", "dual 8.3e-02, gap 8.0e-01"),
    ("tv-follower", "cvxpy/ECOS"): ("optimal", "dual 5.1e-01, gap 3.3e+00"),
    ("tv-follower-no-incentive", "cvxpy/ECOS"): ("optimal", "dual 9.5e-02, gap 6.3e-01"),
    ("ti-follower-no-incentive", "cvxpy/HIGHS"): ("optimal", "gap 2.0e-05 (highspy 1.16.1)"),
    ("tv-team", "cvxpy/HIGHS"): ("optimal", "gap 1.2e-06"),
    ("tv-follower", "cvxpy/HIGHS"): ("optimal", "gap 1.2e-06"),
    ("tv-follower-no-incentive", "cvxpy/HIGHS"): ("optimal", "gap 8.8e-06 (highspy 1.16.1)"),
    ("ti-follower", "cvxpy/QPALM"): ("optimal", "gap 3.3e-05"),
    ("ti-follower-no-incentive", "cvxpy/QPALM"): ("optimal", "gap 1.4e-04"),
    ("tv-team", "cvxpy/QPALM"): ("optimal", "gap 2.6e-06"),
    ("tv-follower", "cvxpy/QPALM"): ("optimal", "gap 1.7e-05"),
    ("ti-team", "qpsolvers/ecos"): ("optimal", "dual 1.9e-04, gap 7.6e-05"),
    ("ti-follower", "qpsolvers/ecos"): ("optimal", "dual 1.9e-03, gap 2.5e-03"),
    ("ti-follower-no-incentive", "qpsolvers/ecos"): ("optimal", "dual 2.4e-02, gap 1.4e-02"),
    ("tv-team", "qpsolvers/ecos"): ("optimal", "dual 6.8e-02, gap 6.5e-01"),
    ("tv-follower", "qpsolvers/ecos"): ("optimal", "dual 4.4e-01, gap 2.9e+00"),
    ("tv-follower-no-incentive", "qpsolvers/ecos"): ("optimal", "dual 8.9e-01, gap 6.0e+00"),
    ("ti-follower-no-incentive", "qpsolvers/highs"): ("optimal", "gap 2.0e-05 (highspy 1.16.1)"),
    ("tv-team", "qpsolvers/highs"): ("optimal", "gap 1.2e-06"),
    ("tv-follower", "qpsolvers/highs"): ("optimal", "gap 1.2e-06"),
    ("tv-follower-no-incentive", "qpsolvers/highs"): ("optimal", "gap 8.8e-06 (highspy 1.16.1)"),
    ("ti-follower", "qpsolvers/qpalm"): ("optimal", "gap 3.3e-05"),
    ("ti-follower-no-incentive", "qpsolvers/qpalm"): ("optimal", "gap 1.4e-04"),
    ("tv-team", "qpsolvers/qpalm"): ("optimal", "gap 2.6e-06"),
    ("tv-follower", "qpsolvers/qpalm"): ("optimal", "gap 1.7e-05"),
}


class NotCertified(AssertionError):
    """The backend certifies neither profile: the expected failure of a ``FAILS`` entry."""


def backends(problem: str) -> list:
    """Every backend as a test parameter for ``problem``: the listed failures strict xfails."""
    assert problem in PROBLEMS
    out = []
    for b in BACKENDS:
        marks = []
        if b in SLOW:
            marks = [pytest.mark.skip(reason=f"{b}: {SLOW[b]}")]
        elif (problem, b) in FAILS:
            status, why = FAILS[problem, b]
            marks = [pytest.mark.xfail(raises=NotCertified, strict=True, reason=f"{b} on {problem}: {status}, {why}")]
        out.append(pytest.param(b, marks=marks, id=b))
    return out


# --------------------------------------------------------------------------------------
# fixtures
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def payload():
    """Chapter 6's plant at its operating point: ZOH pair about the computed trim."""
    s = make_system("two-single")
    trim = s.trim(np.radians(ch6.CABLES))
    A, B = s.linearize(trim.x, trim.u, dt=0.02)
    return s, trim, A, B


def ch6_game(A, B, N, seed=0, *, c=None, x_ref=None, u_ref=None, scale=0.05) -> G.LQGame:
    """A chapter-6 game (the thesis' weights) from a random deviation state, tracking a
    payload ramp (or the given reference)."""
    rng = np.random.default_rng(seed)
    A = np.asarray(A)
    nx = A.shape[-1]
    if x_ref is None:
        x_ref = np.zeros((N + 1, nx))
        x_ref[:, 0] = np.linspace(0.0, 0.3, N + 1)  # payload x ramp
        x_ref[:, 2] = 0.1
        x_ref[:, 4] = 0.05
    x0 = scale * rng.standard_normal(nx)
    u1r = None if u_ref is None else u_ref[:, :4]
    u2r = None if u_ref is None else u_ref[:, 4:]
    B = np.asarray(B)
    return G.LQGame.make(A, B[..., :4], B[..., 4:], np.diag(ch6.Q1), np.diag(ch6.Q2),
                         np.diag(ch6.R11), np.diag(ch6.R12), np.diag(ch6.R21), np.diag(ch6.R22),
                         x0, N=N, c=c, x_ref=x_ref, u1_ref=u1r, u2_ref=u2r)


def random_game(N=6, nx=5, m1=2, m2=2, seed=0, time_varying=True) -> G.LQGame:
    rng = np.random.default_rng(seed)
    n = N if time_varying else 1

    def spd(m):
        M = rng.standard_normal((n, m, m))
        out = M @ np.swapaxes(M, 1, 2) / m + np.eye(m)
        return out if time_varying else out[0]

    A = np.eye(nx) + 0.2 * rng.standard_normal((n, nx, nx))
    B1, B2 = rng.standard_normal((n, nx, m1)), rng.standard_normal((n, nx, m2))
    if not time_varying:
        A, B1, B2 = A[0], B1[0], B2[0]
    Qs = lambda: spd(nx) if not time_varying else np.concatenate([spd(nx), spd(nx)[:1]])
    return G.LQGame.make(A, B1, B2, Qs(), Qs(), spd(m1), spd(m2), spd(m1), spd(m2),
                         rng.standard_normal(nx), N=N, c=0.1 * rng.standard_normal((N, nx)),
                         x_ref=rng.standard_normal((N + 1, nx)), u1_ref=0.1 * rng.standard_normal((N, m1)),
                         u2_ref=0.1 * rng.standard_normal((N, m2)))


@pytest.fixture(scope="module")
def ti_game(payload):
    _, _, A, B = payload
    g = ch6_game(A, B, N=10, seed=1)
    team = G.solve_team(g)
    return g, team, G.design_incentive(g, team)


@pytest.fixture(scope="module")
def tv_game(payload):
    """Time-varying A_k, B_k, c_k: the RK4 map linearised along the quasi-static full-state
    reference of chapter 6's eight (the formation tilts and turns along it), in deviation
    coordinates about the trim like the controller's ``linearization="reference"``."""
    s, trim, _, _ = payload
    N, k0 = 10, 400  # a window 8 s into the eight, where the amplitude has grown
    ref = make_reference("eight", dt=0.02, duration=30.0, **ch6.EIGHT)
    X, U = state_reference(s, ref.pos, ref.vel, ref.acc, dt=0.02, mode="quasi_static",
                           cable_angles=np.radians(ch6.CABLES))
    Xw, Uw = X[k0:k0 + N + 1], U[k0:k0 + N]
    F, A, B = DiscreteModel(s, 0.02).jacobians(Xw[:N], Uw)
    dX, dU = Xw - trim.x, Uw - trim.u
    c = F - trim.x - np.einsum("kij,kj->ki", A, dX[:N]) - np.einsum("kij,kj->ki", B, dU)
    assert np.max(np.abs(A - A[0])) > 1e-5 and np.max(np.abs(B - B[0])) > 1e-5  # time-varying
    g = ch6_game(A, B, N, seed=2, c=c, x_ref=dX, u_ref=dU, scale=0.02)
    g = g.replace(x0=dX[0] + g.x0)
    team = G.solve_team(g)
    return g, team, G.design_incentive(g, team)


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def _certified(problem, backend):
    """(result, profile name) at the first of "high", "mid" the backend certifies, or
    (last result, None)."""
    res = None
    for prof in ("high", "mid"):
        res = solve(problem, backend, prof, time_limit=30)
        if res.success(prof):
            return res, prof
    return res, None


def _certify(problem, backend, name):
    """(result, profile) of a certified solve of ``problem`` (``name`` of ``PROBLEMS``);
    NotCertified when the backend certifies neither profile, with what it measured."""
    res, prof = _certified(problem, backend)
    if prof is not None:
        return res, prof
    measured = (f"{res.status}, primal {res.primal_residual:.1e}, dual {res.dual_residual:.1e}, gap "
                f"{res.duality_gap:.1e} at mid ({res.message[:60]})")
    listed = FAILS.get((name, backend))
    if listed is not None and listed[0] != str(res.status):
        raise AssertionError(f"{backend} on {name} ends {res.status}, listed as {listed[0]}: {measured}")
    raise NotCertified(f"{backend} certifies neither 'high' nor 'mid' on {name}: {measured}")


def _rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))


class Certificate:
    """How far an input sequence U can be from the optimum of an LQ problem, from U alone:
    with X the rollout of U and lambda its costate, grad_k = R u_k + r + B' lambda_{k+1} is
    the gradient of the reduced cost J(U), whose Hessian H is the condensed QP's P, so
    |U - U*|_2 <= |grad|_2 / lambda_min(H). Form-independent, needs no duals."""

    def __init__(self, lq):
        self.lq = lq
        self.lam_min = float(np.linalg.eigvalsh(lq.compile("condensed").P)[0])
        assert self.lam_min > 0

    def bound(self, U) -> float:
        lq = self.lq
        X = lq.rollout(U)
        lam = np.einsum("kij,kj->ki", lq.Q, X) + lq.q
        for k in range(lq.N - 1, 0, -1):
            lam[k] += lq.A[k].T @ lam[k + 1]
        grad = (np.einsum("kij,kj->ki", lq.R, U) + lq.r + np.einsum("kji,kj->ki", lq.B, lam[1:]))
        return float(np.linalg.norm(grad) / self.lam_min)


def _check(lq, U_rec, backend, name):
    """Solve ``lq`` (problem ``name``) with ``backend``; its inputs must agree with ``U_rec``
    within the two certificates; returns the backend's inputs, its certificate and the profile."""
    res, prof = _certify(lq, backend, name)
    cert = Certificate(lq)
    U, X = res.extra["U"], res.extra["X"]
    b = cert.bound(U)
    err = float(np.linalg.norm(U - U_rec))
    assert err <= 1.001 * (b + cert.bound(U_rec)) + 1e-14, (backend, prof, err, b)
    # the backend's states are its inputs' trajectory, within its profile
    assert _rel(X, lq.rollout(U)) <= 1e3 * get_profile(prof).tol, (backend, prof)
    return U, b, prof, res


# --------------------------------------------------------------------------------------
# team optimum
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("tv", [False, True])
def test_team_recursion_is_the_lq_solution(tv):
    """solve_team = solvers.lq.solve_riccati on the stacked-input LQ problem, its costate
    included, and kkt_residuals are qpsolvers' residuals on the compiled sparse QP."""
    g = random_game(time_varying=tv, seed=3)
    team = G.solve_team(g)
    lq = G.team_lq(g)
    X, U, lam = solve_riccati(lq)
    np.testing.assert_allclose(team.X, X, atol=1e-10)
    np.testing.assert_allclose(np.hstack([team.U1, team.U2]), U, atol=1e-10)
    np.testing.assert_allclose(team.lam1[1:], lam, atol=1e-9)
    assert lq.cost(team.X, np.hstack([team.U1, team.U2])) == pytest.approx(team.cost1, rel=1e-12)
    qp = lq.compile("sparse")
    res = QPResult(backend="t", status=Status.OPTIMAL, found=True, x=qp.pack(team.X, team.lq.U),
                   y=qp.pack_duals(team.lam1[1:]))
    fill_accuracy(res, qp.problem())
    pr, dr, gap = G.team_kkt(team)
    assert pr == pytest.approx(res.primal_residual, abs=1e-12)
    assert dr == pytest.approx(res.dual_residual, abs=1e-11)
    assert gap == pytest.approx(res.duality_gap, abs=1e-9)
    assert max(pr, dr, gap) < 1e-8


def test_team_thesis_form():
    """The corrected eqs. 6.14-6.24 (c = 0, no input reference): lambda1 = S x - V with
    S_k = Q1 + A'S_{k+1}(I + G S_{k+1})^{-1} A (6.18, K^{-1} of 6.16 read as that inverse),
    V from (6.19), u1^t = -F11 x - F12 V_{k+1} (6.21), u2^t = -F21 x - F22 V_{k+1} (6.22)
    with F21 = R12^{-1} B2' S K^{-1} A; the printed F21 (with B1') is not the gain."""
    g = random_game(time_varying=False, seed=4, m1=2, m2=2)
    g = g.replace(c=np.zeros_like(g.c), ub1=np.zeros_like(g.ub1), ub2=np.zeros_like(g.ub2))
    t = G.solve_team(g)
    S, V = t.S, t.V
    for k in range(g.N):
        A, B1, B2 = g.A[k], g.B1[k], g.B2[k]
        Gm = B1 @ np.linalg.solve(g.R11[k], B1.T) + B2 @ np.linalg.solve(g.R12[k], B2.T)
        Kinv = np.linalg.inv(np.eye(g.nx) + Gm @ S[k + 1])
        np.testing.assert_allclose(S[k], g.Q1[k] + A.T @ S[k + 1] @ Kinv @ A, rtol=1e-9, atol=1e-9)
        Vk = g.Q1[k] @ g.r1[k] + A.T @ (np.eye(g.nx) - S[k + 1] @ Kinv @ Gm) @ V[k + 1]
        np.testing.assert_allclose(V[k], Vk, rtol=1e-9, atol=1e-9)
        F21 = np.linalg.solve(g.R12[k], B2.T) @ S[k + 1] @ Kinv @ A
        np.testing.assert_allclose(t.F21[k], F21, rtol=1e-9, atol=1e-9)
        x = t.X[k]
        np.testing.assert_allclose(t.U1[k], -t.F11[k] @ x - t.F12[k] @ V[k + 1], atol=1e-9)
        np.testing.assert_allclose(t.U2[k], -t.F21[k] @ x - t.F22[k] @ V[k + 1], atol=1e-9)
    k = 0
    Gm = g.B1[k] @ np.linalg.solve(g.R11[k], g.B1[k].T) + g.B2[k] @ np.linalg.solve(g.R12[k], g.B2[k].T)
    Kinv = np.linalg.inv(np.eye(g.nx) + Gm @ S[k + 1])
    printed_F21 = np.linalg.solve(g.R12[k], g.B1[k].T) @ S[k + 1] @ Kinv @ g.A[k]  # eq. 6.23 as printed
    assert _rel(printed_F21, t.F21[k]) > 1e-2


def _check_team(g, team, backend, name):
    U_rec = np.hstack([team.U1, team.U2])
    U, b, prof, res = _check(G.team_lq(g), U_rec, backend, name)
    assert b <= 1e-3 * np.linalg.norm(U_rec), (backend, prof, b)  # an informative certificate
    assert res.objective == pytest.approx(team.cost1, rel=1e3 * get_profile(prof).tol)


@pytest.mark.parametrize("backend", backends("ti-team"))
def test_team_qp_every_backend(backend, ti_game):
    g, team, _ = ti_game
    _check_team(g, team, backend, "ti-team")


# --------------------------------------------------------------------------------------
# incentive
# --------------------------------------------------------------------------------------
def test_incentive_structure(ti_game):
    """I1-I3: the path is the team path, P_0 = 0, U = 0, L only at the last stage, and no
    state-input cross term P'R21 L enters the follower's cost."""
    g, team, inc = ti_game
    assert inc.residual < 1e-12 and not inc.infeasible_stages
    assert inc.leader_cost_loss == 0.0
    np.testing.assert_array_equal(inc.X, team.X)
    np.testing.assert_array_equal(inc.U1, team.U1)
    assert not np.any(inc.P[0]) and not np.any(inc.U) and not np.any(inc.L[:-1])
    assert np.any(inc.L[-1]) and np.all(np.any(inc.P[1:], axis=(1, 2)))
    cross = np.einsum("kji,kjl,klm->kim", inc.P, g.R21, inc.L)
    assert np.max(np.abs(cross)) < 1e-12 * np.max(np.abs(inc.P)) * np.max(np.abs(inc.L))
    # the affine law reproduces the team actions on the team path
    for k in range(g.N):
        np.testing.assert_allclose(inc(k, team.X[k], team.U2[k]), team.U1[k], atol=1e-12)


def test_follower_arrays_refuse_a_cross_term_but_not_round_off(ti_game):
    """The follower's problem refuses a law whose P'R21 L is a real term, and accepts one
    whose P'R21 L is round-off relative to the terms summed (measured on t6.1-eight at step
    58: 1.2e-9 for terms of 7.9e4, which an absolute threshold of 1e-9 refused)."""
    g, _, inc = ti_game
    rng = np.random.default_rng(3)
    big = 1e5  # gains of the size seen in closed loop
    P = inc.P * big * (1 + 1e-13 * rng.standard_normal(inc.P.shape))
    G.follower_arrays(g, (P, inc.L * big, inc.g))
    L = inc.L.copy()
    L[-1] += 1e-3 * np.abs(L[-1]).max() * rng.standard_normal(L[-1].shape)
    with pytest.raises(ValueError, match="cross term"):
        G.follower_arrays(g, (inc.P, L, inc.g))


@pytest.mark.parametrize("N", [1, 2, 3, 10, 40, 120])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_best_reply_is_team_recursion(payload, N, seed):
    """The follower's own optimum against the incentive is u2^t (follower recursion on the
    substituted problem), at several horizons and random initial states; without the
    incentive it is not."""
    _, _, A, B = payload
    g = ch6_game(A, B, N, seed)
    team = G.solve_team(g)
    inc = G.design_incentive(g, team)
    assert inc.residual < 1e-10, inc.infeasible_stages
    X, U1, U2 = G.best_response(g, inc)
    assert _rel(U2, team.U2) < 1e-7
    assert _rel(X, team.X) < 1e-7
    assert _rel(U1, team.U1) < 1e-7
    _, _, U2n = G.best_response(g, G.no_incentive(g, team))
    assert _rel(U2n, team.U2) > 1e-2


def _check_follower(g, team, inc, backend, name):
    """The follower's QP with the incentive: its solution is u2^t (within the certificates)."""
    _check(G.follower_lq(g, inc), team.U2, backend, name)


def _check_no_incentive(g, team, backend, name):
    """The follower's QP without the incentive: the backend's reply lies certifiably (10x its
    certificate) away from u2^t."""
    lq0 = G.follower_lq(g, G.no_incentive(g, team))
    res0, _ = _certify(lq0, backend, name)
    U0 = res0.extra["U"]
    gap = float(np.linalg.norm(U0 - team.U2))
    assert gap > 10 * Certificate(lq0).bound(U0), (backend, gap)
    assert _rel(U0, team.U2) > 1e-2


@pytest.mark.parametrize("backend", backends("ti-follower"))
def test_follower_qp_every_backend(backend, ti_game):
    g, team, inc = ti_game
    _check_follower(g, team, inc, backend, "ti-follower")


@pytest.mark.parametrize("backend", backends("ti-follower-no-incentive"))
def test_follower_without_incentive_every_backend(backend, ti_game):
    g, team, _ = ti_game
    _check_no_incentive(g, team, backend, "ti-follower-no-incentive")


@pytest.mark.parametrize("N", [1, 2, 10, 40])
@pytest.mark.parametrize("seed", [3, 4])
def test_follower_qp_horizons(payload, N, seed):
    """The follower's QP (clarabel, interior point, 'high') at several horizons and random
    initial states: its solution is u2^t; the cost it minimises is J2."""
    _, _, A, B = payload
    g = ch6_game(A, B, N, seed)
    team = G.solve_team(g)
    inc = G.design_incentive(g, team)
    lq = G.follower_lq(g, inc)
    backend = "clarabel" if "clarabel" in BACKENDS else BACKENDS[0]
    U, b, prof, res = _check(lq, team.U2, backend, "ti-follower")
    assert _rel(U, team.U2) < 1e-6
    assert res.objective == pytest.approx(g.cost2(team.X, team.U1, team.U2), rel=1e-8)


def test_follower_lq_cost_is_J2():
    """follower_lq's cost equals J2 with the leader's law substituted, for any u2 (not just
    the optimum), and team_lq's is J1."""
    g = random_game(seed=5)
    team = G.solve_team(g)
    inc = G.design_incentive(g, team)
    lq = G.follower_lq(g, inc)
    rng = np.random.default_rng(0)
    U2 = rng.standard_normal((g.N, g.m2))
    X = lq.rollout(U2)
    U1 = G.leader_actions(inc, X, U2)
    np.testing.assert_allclose(X, g.rollout(U1, U2), atol=1e-10)
    assert lq.cost(X, U2) == pytest.approx(g.cost2(X, U1, U2), rel=1e-12)
    U1r = rng.standard_normal((g.N, g.m1))
    Xr = g.rollout(U1r, U2)
    assert G.team_lq(g).cost(Xr, np.hstack([U1r, U2])) == pytest.approx(g.cost1(Xr, U1r, U2), rel=1e-12)


# --------------------------------------------------------------------------------------
# time-varying A_k, B_k
# --------------------------------------------------------------------------------------
def test_time_varying_recursion(tv_game):
    g, team, inc = tv_game
    assert inc.residual < 1e-10 and not inc.infeasible_stages
    _, _, U2 = G.best_response(g, inc)
    assert _rel(U2, team.U2) < 1e-8
    _, _, U2n = G.best_response(g, G.no_incentive(g, team))
    assert _rel(U2n, team.U2) > 1e-2


@pytest.mark.parametrize("backend", backends("tv-team"))
def test_time_varying_team_every_backend(backend, tv_game):
    g, team, _ = tv_game
    _check_team(g, team, backend, "tv-team")


@pytest.mark.parametrize("backend", backends("tv-follower"))
def test_time_varying_follower_every_backend(backend, tv_game):
    g, team, inc = tv_game
    _check_follower(g, team, inc, backend, "tv-follower")


@pytest.mark.parametrize("backend", backends("tv-follower-no-incentive"))
def test_time_varying_follower_without_incentive_every_backend(backend, tv_game):
    g, team, _ = tv_game
    _check_no_incentive(g, team, backend, "tv-follower-no-incentive")


# --------------------------------------------------------------------------------------
# the thesis' conditions
# --------------------------------------------------------------------------------------
def test_thesis_condition_infeasible(payload):
    """(6.35) F21_k = R22^{-1} B2' M_{k+1} Phi_k, asked for all states: at k = N-1 it has no
    free variable (M_N = Q2_N) and fails with chapter 6's weights; at k = N-2 it is
    B2' P' W Phi = E in the unknown P (= thesis' P_{N-1}^T), a linear map of rank <= m1 m2
    = 16 into R^{m2 x nx} = R^104, and E is far from its range."""
    _, _, A, B = payload
    g = ch6_game(A, B, N=10, seed=0)
    t = G.solve_team(g)
    N = g.N
    Phi = [g.A[k] - g.B1[k] @ t.F11[k] - g.B2[k] @ t.F21[k] for k in range(N)]
    lhs = t.F21[N - 1]
    rhs = np.linalg.solve(g.R22[N - 1], g.B2[N - 1].T @ g.Q2[N] @ Phi[N - 1])
    assert _rel(rhs, lhs) > 0.1
    k = N - 2
    W = g.B1[k + 1].T @ g.Q2[N] @ Phi[k + 1] - g.R21[k + 1] @ t.F11[k + 1]
    Z = g.Q2[k + 1] + g.A[k + 1].T @ g.Q2[N] @ Phi[k + 1]
    E = g.R22[k] @ t.F21[k] - g.B2[k].T @ Z @ Phi[k]
    C = W @ Phi[k]
    Mop = np.kron(C.T, g.B2[k].T)  # vec(B2' X C) = (C' kron B2') vec(X), column-major vec
    assert np.linalg.matrix_rank(Mop) <= g.m1 * g.m2 < g.m2 * g.nx
    vecX, *_ = np.linalg.lstsq(Mop, E.ravel(order="F"), rcond=None)
    assert np.linalg.norm(Mop @ vecX - E.ravel(order="F")) > 0.1 * np.linalg.norm(E)


def test_offset_last_stage(payload):
    """The thesis' strategy class (state feedback + offset, no reaction): on a generic game
    the offset U_{N-1} makes the last stage work at a cost to the leader; on the payload
    system the leader's inputs cannot move the follower's marginal cost of its yaw torque
    within one step (that row of B2'Q2_N B1 is ~0) and the last stage stays infeasible."""
    g = random_game(seed=6, time_varying=False)
    team = G.solve_team(g)
    off = G.design_incentive(g, team, last_stage="offset")
    assert off.residual < 1e-10 and not off.infeasible_stages
    assert np.any(off.U[-1]) and off.leader_cost_loss > 0
    _, _, U2 = G.best_response(g, off)
    assert _rel(U2, team.U2) < 1e-9

    _, _, A, B = payload
    g = ch6_game(A, B, N=10, seed=0)
    team = G.solve_team(g)
    M = g.B2[-1].T @ g.Q2[-1] @ g.B1[-1]
    assert np.max(np.abs(M[3])) < 1e-6 * np.max(np.abs(M))  # the follower's yaw-torque row
    off = G.design_incentive(g, team, last_stage="offset")
    assert off.infeasible_stages == [g.N - 1]
    _, _, U2 = G.best_response(g, off)
    assert _rel(U2, team.U2) > 1e-6
    inc = G.design_incentive(g, team)  # the reaction reaches it
    assert not inc.infeasible_stages and _rel(G.best_response(g, inc)[2], team.U2) < 1e-9


def test_make_validates():
    g = random_game(seed=7)
    with pytest.raises(ValueError, match="R22"):
        G.LQGame.make(g.A, g.B1, g.B2, g.Q1, g.Q2, g.R11, g.R12, g.R21, -g.R22, g.x0)
    with pytest.raises(ValueError, match="N"):
        G.LQGame.make(g.A[0], g.B1[0], g.B2[0], g.Q1[0], g.Q2[0], g.R11[0], g.R12[0], g.R21[0],
                      g.R22[0], g.x0)
    with pytest.raises(ValueError, match="last_stage"):
        G.design_incentive(g, last_stage="later")


# --------------------------------------------------------------------------------------
# scenarios and the closed loop
# --------------------------------------------------------------------------------------
def test_ch6_scenarios():
    for name in ("t6.1-star", "t6.1-eight", "t6.1-circle-square"):
        sc = get_scenario(name)
        assert sc.system == "two-single" and sc.cable_angles_deg == ch6.CABLES and sc.duration == 30.0
        assert sc.controllers == ("game", "lqr")
    assert get_scenario("t6.1-star").thesis == {"game": (0.0053, 0.0009, 0.0011),
                                                 "lqr": (0.0124, 0.0373, 0.0132)}
    assert get_scenario("t6.1-eight").thesis["game"] == (0.00136, 0.0054, 0.0028)
    assert not get_scenario("t6.1-circle-square").thesis
    inst = get_scenario("t6.1-star").build()
    assert inst.Q.shape == (26, 26) and np.allclose(np.diag(inst.Q), ch6.Q1)
    np.testing.assert_allclose(np.diag(inst.R), ch6.R11 + ch6.R12)
    np.testing.assert_allclose(np.degrees(inst.trim.cable_angles), ch6.CABLES)


def test_game_controller_defaults_to_chapter_6s_follower_weights():
    """J2's defaults are chapter 6's on every scenario (the controller's own constants, the
    same values ch6's scenarios carry in their controller options), not J1's."""
    from problems.controllers import game as game_ctl
    from problems.controllers import make_controller

    assert game_ctl.CH6_Q2 == ch6.Q2 and game_ctl.CH6_R21 == ch6.R21 and game_ctl.CH6_R22 == ch6.R22
    assert get_scenario("t6.1-star").controller_options["game"] == {"Q2": ch6.Q2, "R21": ch6.R21,
                                                                    "R22": ch6.R22}
    sc = get_scenario("t5.1-eight")  # a two-quad scenario of another chapter: no game options
    assert "game" not in sc.controller_options
    ctl = make_controller("game", sc.build(), N=5)
    np.testing.assert_array_equal(ctl.game.Q2[0], np.diag(ch6.Q2))
    np.testing.assert_array_equal(ctl.game.Q2[-1], np.diag(ch6.Q2))
    np.testing.assert_array_equal(ctl.game.R21[0], np.diag(ch6.R21))
    np.testing.assert_array_equal(ctl.game.R22[0], np.diag(ch6.R22))


@pytest.fixture(scope="module")
def star():
    return get_scenario("t6.1-star").build()


def test_game_controller_closed_loop(star):
    """On the plant: the follower's reply is the team's at every step, the recursions are
    reported as certified solves, a QP backend gives the same inputs, and without the
    incentive the inputs change."""
    from bench.sim import simulate
    from problems.controllers import make_controller

    steps = 12
    ctl = make_controller("game", star, N=30)
    tr = simulate(star, ctl, n_steps=steps)
    assert tr.status == "completed", tr.message
    assert all(n == 2 for n in tr.n_solves)
    for d in ctl.log:
        assert d["incentive_residual"] < 1e-9 and d["infeasible_stages"] == 0
        assert d["follower_deviation"] < 1e-9
    out = ctl(0, star.x0)
    assert [r.backend for r in out.results] == ["game/recursion"] * 2
    assert all(r.success("high") for r in out.results)
    team_only = make_controller("game", star, N=30, follower="team")
    np.testing.assert_allclose(team_only(0, star.x0).u, out.u, atol=1e-9)
    for backend in ("clarabel", "riccati"):
        if backend in BACKENDS:
            qp_ctl = make_controller("game", star, N=30, backend=backend, settings="high")
            qp_out = qp_ctl(0, star.x0)
            np.testing.assert_allclose(qp_out.u, out.u, atol=1e-6)
            assert [r.backend for r in qp_out.results] == [backend] * 2
            qp_ctl.close()
    naive = make_controller("game", star, N=30, incentive=False)
    assert np.max(np.abs(naive(0, star.x0).u - out.u)) > 1e-3


def test_game_controller_reference_linearization_and_lqr(star):
    import dataclasses

    from bench.metrics import run_metrics
    from bench.sim import simulate
    from problems.controllers import make_controller

    short = dataclasses.replace(get_scenario("t6.1-eight"), name="t6.1-eight-1s", duration=1.0).build()
    ctl = make_controller("game", short, N=20, linearization="reference")  # Jacobians along 1 s
    tr = simulate(short, ctl, n_steps=5)
    assert tr.status == "completed", tr.message
    assert max(d["follower_deviation"] for d in ctl.log) < 1e-9
    from problems.controllers.game import _jacobians_chunked

    Xr, Ur = short.state_ref
    model = DiscreteModel(short.system, short.dt)
    for a, b in zip(_jacobians_chunked(model, Xr[:23], Ur[:23], chunk=7), model.jacobians(Xr[:23], Ur[:23])):
        np.testing.assert_allclose(a, b, atol=1e-12)
    lqr = simulate(star, make_controller("lqr", star), n_steps=5)
    assert lqr.status == "completed"
    assert np.isfinite(run_metrics(short, tr)["rmse_x"])
    with pytest.raises(ValueError, match="unknown options"):
        make_controller("game", star, horizont=3)
