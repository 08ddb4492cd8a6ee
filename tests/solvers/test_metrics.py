"""Accuracy metrics: qpsolvers' residual definitions, cost error and the success rule."""
import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import QPResult, Status
from solvers import metrics
from solvers.metrics import fill_accuracy, kkt_qp


def small_qp() -> qpsolvers.Problem:
    """min 1/2|x|^2  s.t.  x0 <= 0.5,  x1 = 1,  -1 <= x <= 2: solution (0, 1) by hand."""
    return qpsolvers.Problem(np.eye(2), np.zeros(2), np.array([[1.0, 0.0]]), np.array([0.5]),
                             np.array([[0.0, 1.0]]), np.array([1.0]), -np.ones(2), 2 * np.ones(2))


def result(x, y=None, z=None, z_box=None, status=Status.OPTIMAL, settings="mid") -> QPResult:
    return QPResult("test", status, status is Status.OPTIMAL, x=np.asarray(x, float),
                    y=None if y is None else np.asarray(y, float),
                    z=None if z is None else np.asarray(z, float),
                    z_box=None if z_box is None else np.asarray(z_box, float), settings=settings)


def test_residuals_match_hand_computation():
    problem = small_qp()
    # exact solution: x = (0, 1); stationarity x + A'y = 0 gives y = -1, inactive z = z_box = 0
    exact = fill_accuracy(result([0, 1], [-1], [0], [0, 0]), problem)
    assert exact.primal_residual == 0 and exact.dual_residual == 0 and exact.duality_gap == 0
    assert exact.objective == pytest.approx(0.5)
    # x = (0.7, 0.9): violates x0 <= 0.5 by 0.2 and x1 = 1 by 0.1
    off = fill_accuracy(result([0.7, 0.9], [-1], [0], [0, 0]), problem)
    assert off.primal_residual == pytest.approx(0.2)
    assert off.dual_residual == pytest.approx(0.7)  # |x + A'y|_inf = |(0.7, -0.1)|_inf
    # gap |x'x + b'y| = |1.3 - 1|
    assert off.duality_gap == pytest.approx(0.3)


def test_known_solution_of_kkt_qp_has_zero_residuals():
    problem, known = kkt_qp(15, 6, 3, seed=4)
    assert np.isinf(problem.h).any(), "the generator must exercise an infinite h"
    res = fill_accuracy(result(known.x, known.y, known.z, known.z_box), problem, known.obj)
    assert res.primal_residual < 1e-12
    assert res.dual_residual < 1e-12
    assert res.duality_gap < 1e-9  # finite although h holds inf: vacuous rows are skipped
    assert res.cost_error < 1e-14 and res.success("high")


def test_success_needs_duals_or_a_reference():
    problem = small_qp()
    no_duals = fill_accuracy(result([0, 1]), problem)
    assert np.isnan(no_duals.dual_residual) and np.isnan(no_duals.duality_gap)
    assert not no_duals.success()  # nothing certifies optimality
    feasible_but_wrong = fill_accuracy(result([-0.5, 1]), problem, reference=0.5)
    assert feasible_but_wrong.primal_residual == 0 and not feasible_but_wrong.success()
    certified = fill_accuracy(result([0, 1]), problem, reference=0.5)
    assert certified.success()


def test_success_rejects_non_optimal_status_and_tolerance_misses():
    problem = small_qp()
    assert not fill_accuracy(result([0, 1], [-1], [0], [0, 0], Status.INACCURATE), problem).success()
    slightly_off = fill_accuracy(result([0, 1 + 1e-5], [-1], [0], [0, 0]), problem)
    assert slightly_off.success("low") and not slightly_off.success("mid")
    nan_x = fill_accuracy(result([np.nan, 1], [-1], [0], [0, 0]), problem)
    assert np.isnan(nan_x.primal_residual) and not nan_x.success()


def test_cost_error_is_relative_above_one_absolute_below():
    problem = qpsolvers.Problem(sp.identity(1, format="csc"), np.array([-10.0]))
    res = fill_accuracy(result([10.0]), problem, reference=QPResult("ref", Status.OPTIMAL, True,
                                                                   objective=-40.0))
    assert res.objective == pytest.approx(-50.0)
    assert res.cost_error == pytest.approx(10 / 40)
    tiny = fill_accuracy(result([0.0]), qpsolvers.Problem(np.eye(1), np.zeros(1)), reference=0.5)
    assert tiny.cost_error == pytest.approx(0.5)  # divided by max(1, |f_ref|) = 1
    shifted = fill_accuracy(result([0.0]), qpsolvers.Problem(np.eye(1), np.zeros(1)), offset=2.0)
    assert shifted.objective == 2.0


def test_stacked_sparse_products_equal_qpsolvers_and_see_in_place_writes():
    """The sparse paths (separate products on a first sighting, stacked operators cached
    per matrix object once the same values recur) give qpsolvers' own residuals
    (``qpsolvers.Solution``) and the dense path's, also after the matrices' values are
    changed in place (the cache must not serve the old operator)."""
    dense, known = kkt_qp(12, 5, 3, seed=7, dense=True)
    problem = qpsolvers.Problem(sp.csc_matrix(dense.P), dense.q, sp.csc_matrix(dense.G), dense.h,
                                sp.csc_matrix(dense.A), dense.b, dense.lb, dense.ub)
    rng = np.random.default_rng(0)
    x, y, z, zb = (v + 0.01 * rng.standard_normal(v.shape) for v in (known.x, known.y, known.z, known.z_box))
    for step in range(2):
        first = fill_accuracy(result(x, y, z, z_box=zb), problem)  # a first sighting: separate products
        assert metrics._stacked(problem.P, problem.A, problem.G) is not None  # now seen twice: stacked
        fast = fill_accuracy(result(x, y, z, z_box=zb), problem)
        slow = fill_accuracy(result(x, y, z, z_box=zb), dense)
        for name in ("primal_residual", "dual_residual", "duality_gap", "objective"):
            assert getattr(first, name) == pytest.approx(getattr(fast, name), rel=1e-12, abs=1e-14)
        sol = qpsolvers.Solution(problem)
        sol.x, sol.y, sol.z, sol.z_box, sol.found = x, y, z, zb, True
        h_finite = np.isfinite(problem.h)
        for mine in (fast, slow):
            assert mine.primal_residual == pytest.approx(sol.primal_residual(), rel=1e-12, abs=1e-14)
            assert mine.dual_residual == pytest.approx(sol.dual_residual(), rel=1e-12, abs=1e-14)
        assert fast.duality_gap == pytest.approx(slow.duality_gap, rel=1e-12, abs=1e-14)
        if h_finite.all():
            assert fast.duality_gap == pytest.approx(sol.duality_gap(), rel=1e-12, abs=1e-14)
        for M, D in ((problem.P, dense.P), (problem.A, dense.A), (problem.G, dense.G)):
            M.data *= 1.5  # in place: same objects, new values
            D *= 1.5
    assert step == 1


def test_values_changed_and_cached_transposes_follow_the_matrices():
    """A caller that says its objects' values changed (``values_changed``, the session's
    judge when ``ParametricQP.revision`` moved) and one that vouches they did not
    (``same_objects_same_values``) are both judged on the values the matrices hold now:
    after in-place writes, and after a matrix's data array is replaced (the cached transpose
    of the dual residual is a view of the old array then, and must not be served)."""
    dense, known = kkt_qp(12, 5, 3, seed=11, dense=True)
    problem = qpsolvers.Problem(sp.csc_matrix(dense.P), dense.q, sp.csc_matrix(dense.G), dense.h,
                                sp.csc_matrix(dense.A), dense.b, dense.lb, dense.ub)
    rng = np.random.default_rng(1)
    x, y, z, zb = (v + 0.01 * rng.standard_normal(v.shape) for v in (known.x, known.y, known.z, known.z_box))

    def check(**flags):
        mine = fill_accuracy(result(x, y, z, z_box=zb), problem, **flags)
        ref = fill_accuracy(result(x, y, z, z_box=zb), dense)
        for name in ("primal_residual", "dual_residual", "duality_gap", "objective"):
            assert getattr(mine, name) == pytest.approx(getattr(ref, name), rel=1e-12, abs=1e-14), (name, flags)

    check(), check()  # stacked from the second sighting on
    for M, D in ((problem.A, dense.A), (problem.G, dense.G)):
        M.data *= 1.5
        D *= 1.5
    check(values_changed=True)
    assert metrics._stacked(problem.P, problem.A, problem.G, True) is None  # nothing kept from before
    check(same_objects_same_values=True), check(same_objects_same_values=True)
    problem.G.data = problem.G.data * 2.0  # a new array: the cached transpose is stale
    dense.G *= 2.0
    check(values_changed=True)
    problem.A.data *= 0.5  # in place again: the cached transpose is a view, it follows
    dense.A *= 0.5
    check(values_changed=True)


def test_duality_gap_leaves_infinite_bounds_out_entry_by_entry():
    """The gap over bounds some of which are infinite, with multipliers on the finite ones
    (as a solver returns them) and also on an infinite one (a solver's mistake, which must
    not turn the gap into NaN or infinity): qpsolvers' definition summed entry by entry
    here, each infinite bound and its term left out."""
    problem, known = kkt_qp(16, 6, 3, seed=5)
    rng = np.random.default_rng(2)
    x, y, z, zb = (v + 0.01 * rng.standard_normal(v.shape) for v in (known.x, known.y, known.z, known.z_box))
    for z_on_infinite in (0.0, 0.3):
        z = z.copy()
        z[~np.isfinite(problem.h)] = z_on_infinite
        zb = zb.copy()
        zb[~np.isfinite(problem.lb)] = -z_on_infinite
        zb[~np.isfinite(problem.ub)] = z_on_infinite
        gap = float(x @ (problem.P @ x) + problem.q @ x + problem.b @ y)
        gap += sum(hi * zi for hi, zi in zip(problem.h, z) if np.isfinite(hi))
        gap += sum(lo * v for lo, v in zip(problem.lb, zb) if v < 0 and np.isfinite(lo))
        gap += sum(up * v for up, v in zip(problem.ub, zb) if v > 0 and np.isfinite(up))
        res = fill_accuracy(result(x, y, z, zb), problem)
        assert np.isfinite(res.duality_gap)
        assert res.duality_gap == pytest.approx(abs(gap), rel=1e-12, abs=1e-14)


def test_all_finite_is_the_entrywise_test():
    """NaN and either infinity are caught; large finite values are finite."""
    from solvers.types import all_finite

    for v, want in (([1.0, 2.0], True), ([1.0, np.nan], False), ([np.inf, 1.0], False),
                    ([np.inf, -np.inf], False), ([-np.inf], False), ([1e308, 1e308], True), ([], True)):
        assert all_finite(np.array(v, dtype=float)) is want, v
