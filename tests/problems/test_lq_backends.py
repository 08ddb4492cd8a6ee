"""Every QP backend on the LQ tracking problem of both thesis systems matches the Riccati
solution within its accuracy profile (the [backends] acceptance check).

A backend's answer is taken at the first accuracy profile it certifies (``QPResult.success``),
"high" then "mid". The backends that certify neither here are listed in ``FAILS`` with the
status they end with and the measured reason: each is a strict expected failure, so a
backend that starts certifying, or fails another way, fails the test until the list is
updated."""
import functools

import numpy as np
import pytest

import solvers
from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

SYSTEM_SCENARIOS = {"one": "t4.3-spiral", "two": "t4.4-spiral-two"}
QP_BACKENDS = [b for b in solvers.available_backends() if b != "riccati"]
# measured here: superscs needs 30+ s per solve on these QPs; beyond this file's budget
SLOW = {"casadi/superscs": "too slow for the test budget (measured 30+ s per solve)"}
# (system, backend) -> (the status it ends with, what was measured at "mid": residuals primal,
# dual, gap against mid's 1e-6)
FAILS: dict[tuple[str, str], tuple[str, str]] = {
    ("one", "cvxpy/ECOS"): ("optimal", "dual residual 8.4e-05, gap 3.6e-04"),
    ("two", "cvxpy/ECOS"): ("optimal", "dual residual 1.5e-03, gap 2.4e-02"),
    ("one", "qpsolvers/ecos"): ("optimal", "dual residual 9.2e-04, gap 1.1e-02"),
    ("two", "qpsolvers/ecos"): ("optimal", "dual residual 2.1e-01, gap 2.3e+00"),
    ("one", "cvxpy/HIGHS"): ("optimal", "gap 3.2e-06 (highspy 1.16.1)"),
    ("two", "cvxpy/HIGHS"): ("optimal", "gap 4.3e-06 (highspy 1.16.1)"),
    ("one", "qpsolvers/highs"): ("optimal", "gap 3.2e-06 (highspy 1.16.1)"),
    ("two", "qpsolvers/highs"): ("optimal", "gap 4.3e-06 (highspy 1.16.1)"),
    ("one", "casadi/highs"): ("inaccurate", "primal residual 1.0, dual 5.0 (SOLVER_RET_UNKNOWN)"),
    ("two", "casadi/highs"): ("inaccurate", "primal residual 1.0, dual 1.0e+02 (SOLVER_RET_UNKNOWN)"),
    ("one", "cvxpy/QPALM"): ("optimal", "gap 2.3e-06"),
    ("two", "cvxpy/QPALM"): ("optimal", "gap 2.6e-05"),
    ("one", "qpsolvers/qpalm"): ("optimal", "gap 2.3e-06"),
    ("two", "qpsolvers/qpalm"): ("optimal", "gap 2.6e-05"),
    ("one", "casadi/proxqp"): ("optimal", "gap 3.6e-05"),
    ("two", "casadi/proxqp"): ("optimal", "gap 1.8e-04"),
}

class NotCertified(AssertionError):
    """The backend certifies neither profile: the expected failure of a ``FAILS`` entry."""


def _params():
    out = []
    for system in SYSTEM_SCENARIOS:
        for b in QP_BACKENDS:
            marks = []
            if b in SLOW:
                marks = [pytest.mark.skip(reason=f"{b}: {SLOW[b]}")]
            elif (system, b) in FAILS:
                status, why = FAILS[system, b]
                marks = [pytest.mark.xfail(raises=NotCertified, strict=True, reason=f"{b} on {system}: {status}, {why}")]
            out.append(pytest.param(system, b, marks=marks, id=f"{system}-{b}"))
    return out


@functools.cache
def case(system):
    inst = get_scenario(SYSTEM_SCENARIOS[system]).build()
    problem = LQTracking(inst, 20, input_limits=False, state_bounds=False)
    rng = np.random.default_rng(11)
    x = inst.x0 + 0.05 * rng.standard_normal(inst.system.nx)
    lq = problem.lq_at(0, x)
    _, U_ric, _ = solvers.lq.solve_riccati(lq)
    return lq, U_ric


@pytest.mark.parametrize("system, backend", _params())
def test_backend_matches_riccati_on_lq_tracking(system, backend):
    lq, U_ric = case(system)
    for settings in ("high", "mid"):
        res = solvers.solve(lq, backend, settings, time_limit=20, isolate=True)
        if res.success(settings):
            break
    else:
        measured = (f"residuals {res.primal_residual:.1e} {res.dual_residual:.1e} {res.duality_gap:.1e} at mid "
                    f"({res.message[:60]})")
        listed = FAILS.get((system, backend))
        if listed is not None and listed[0] != str(res.status):
            raise AssertionError(f"{backend} on {system} ends {res.status}, listed as {listed[0]}: {measured}")
        raise NotCertified(f"{backend} on {system} certifies neither 'high' nor 'mid': {res.status}, {measured}")
    U = res.extra["U"]
    tol = 1e3 * solvers.PROFILES[settings].tol * max(1.0, np.abs(U_ric).max())
    np.testing.assert_allclose(U, U_ric, atol=tol, err_msg=f"{backend} at {settings}")

