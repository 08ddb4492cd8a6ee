"""One definition of a failed solve, from the closed loop to the store and the report.

Test-double backends claim "optimal" on every solve: one returns NaN, one a finite wrong
point (with zero duals, so the check refuses it on its residuals, not for want of a
certificate). Before the suite's verdict was counted, the NaN backend had n_failures = 0
(with 20 fallbacks in 20 steps) and ranked first in the report with 100 % success.
"""
from __future__ import annotations

import numpy as np
import pytest

from bench.metrics import failure_counts
from bench.report import failure_fraction, rank_key, write_report
from bench.runner import run_sweep
from bench.sim import FALLBACK, NO_SOLVE, OPTIMAL_UNVERIFIED, VERIFIED, step_verdict
from bench.store import Store
from bench.suites import RunSpec
from problems.controllers.base import ControlOutput
from solvers import registry
from solvers.backends import Backend, RawSolution, bounds
from solvers.types import QPResult, Status

STEPS = 6
DOUBLES = ("test/nan", "test/wrong")
GOOD = ("clarabel", "piqp")


class NanBackend(Backend):
    """Claims optimal with x = NaN."""

    def solve(self, problem, warm):
        return RawSolution(Status.OPTIMAL, x=np.full(problem.q.shape, np.nan), iterations=1,
                           setup_time=0.0, solve_time=1e-7)


class WrongBackend(Backend):
    """Claims optimal with a finite wrong point (the box-clipped origin) and zero duals."""

    def solve(self, problem, warm):
        lb, ub = bounds(problem)
        zeros = lambda M: None if M is None else np.zeros(M.shape[0])  # noqa: E731
        return RawSolution(Status.OPTIMAL, x=np.clip(np.zeros(problem.q.shape), lb, ub),
                           y=zeros(problem.A), z=zeros(problem.G), z_box=np.zeros(problem.q.shape),
                           iterations=1, setup_time=0.0, solve_time=1e-7)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setitem(registry._registered, "test/nan", NanBackend)
    mp.setitem(registry._registered, "test/wrong", WrongBackend)
    try:
        out = tmp_path_factory.mktemp("trust") / "run"
        specs = [RunSpec("t5.1-spiral", "lmpc", backend=b, horizon=8, n_steps=STEPS) for b in GOOD + DOUBLES]
        run_sweep(specs, out, progress=False, isolate=False)  # in this process: the doubles are registered here
    finally:
        mp.undo()
    return Store(out)


def test_the_store_shows_every_solve_of_the_doubles_failed(store):
    df = store.table(reload=True).set_index("backend")
    for b in DOUBLES:
        r = df.loc[b]
        assert r["status"] == "completed" and r["n_steps"] == STEPS
        assert r["n_solve_steps"] == STEPS and r["n_failures"] == STEPS and r["failure_rate"] == 1.0
        assert r["failure_statuses"] == f"{OPTIMAL_UNVERIFIED}:{STEPS}"
        assert r["solve_statuses"] == f"optimal:{STEPS}"  # the solver's claim, kept as it was
        tr = store.load_trace(r["run_id"])
        assert list(tr["solve_status"]) == ["optimal"] * STEPS and not tr["solve_verified"].any()
    for b in GOOD:  # the same verdict passes real solvers' answers
        r = df.loc[b]
        assert r["n_failures"] == 0 and r["failure_rate"] == 0.0 and r["n_fallbacks"] == 0
        assert store.load_trace(r["run_id"])["solve_verified"].all()


def _table_after(md: str, heading: str) -> list[list[str]]:
    """The body rows (cells) of the first Markdown table after ``heading``."""
    lines = md.split(heading, 1)[1].splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("| "))
    block = []
    for ln in lines[start:]:
        if not ln.startswith("|"):
            break
        block.append([c.strip() for c in ln.strip().strip("|").split("|")])
    return block[2:]  # without the header and the separator


def test_the_report_ranks_the_doubles_last(store):
    md = write_report(store.root).read_text()
    comparison = _table_after(md, "## Solver comparison per scenario")
    assert {r[0] for r in comparison[-2:]} == set(DOUBLES) and {r[0] for r in comparison[:2]} == set(GOOD)
    for r in comparison[-2:]:
        assert r[3] == f"{STEPS} of {STEPS} ({OPTIMAL_UNVERIFIED}:{STEPS})" and r[4] == f"optimal:{STEPS}"
    sgm = _table_after(md, "## Performance profiles and shifted geometric means")
    assert {r[0] for r in sgm[-2:]} == set(DOUBLES) and {r[0] for r in sgm[:2]} == set(GOOD)
    for r in sgm:
        expected = ("100 %", "0 %") if r[0] in DOUBLES else ("0 %", "100 %")
        assert (r[1], r[2]) == expected, r  # failed solves, success rate: the verdict
    failures = md.split("## Failures", 1)[1]
    assert all(b in failures for b in DOUBLES) and not any(b in failures for b in GOOD)


# ---- the verdict and the counts, unit by unit ------------------------------------------------
class _Accepts:
    settings = "default"

    def accept(self, result):
        return result.success(self.settings)


def _result(status: Status, ok: bool) -> QPResult:
    r = QPResult(backend="b", status=status, found=status is Status.OPTIMAL, x=np.zeros(2))
    r.primal_residual = r.dual_residual = r.duality_gap = 0.0 if ok else 1.0
    return r


def test_step_verdict_categories():
    ctl = _Accepts()
    u = np.zeros(1)
    assert step_verdict(ctl, ControlOutput(u)) == NO_SOLVE
    assert step_verdict(ctl, ControlOutput(u, info={"fallback": "trim"})) == FALLBACK  # fell back, nothing solved
    assert step_verdict(ctl, ControlOutput(u, [_result(Status.OPTIMAL, True)])) == VERIFIED
    assert step_verdict(ctl, ControlOutput(u, [_result(Status.OPTIMAL, False)])) == OPTIMAL_UNVERIFIED
    nan = _result(Status.OPTIMAL, True)
    nan.x = np.array([np.nan, 0.0])
    assert step_verdict(ctl, ControlOutput(u, [nan])) == OPTIMAL_UNVERIFIED
    # a claimed-inaccurate answer with perfect residuals is still not verified: its status is the category
    assert step_verdict(ctl, ControlOutput(u, [_result(Status.INACCURATE, True)])) == "inaccurate"
    ok_then_bad = [_result(Status.OPTIMAL, True), _result(Status.MAX_ITER, False)]
    assert step_verdict(ctl, ControlOutput(u, ok_then_bad)) == "max_iter"  # every solve of the step counts
    assert step_verdict(ctl, ControlOutput(u, [_result(Status.OPTIMAL, True)], {"fallback": "plan"})) == FALLBACK
    assert step_verdict(ctl, ControlOutput(u, [_result(Status.OPTIMAL, True)], {"fallback": None})) == VERIFIED


def test_failure_counts_and_ranking_keys():
    verdicts = [NO_SOLVE, VERIFIED, OPTIMAL_UNVERIFIED, "inaccurate", OPTIMAL_UNVERIFIED, FALLBACK]
    statuses = ["none", "optimal", "optimal", "inaccurate", "optimal", "optimal"]
    c = failure_counts(verdicts, statuses)
    assert c == {"n_solve_steps": 5, "n_failures": 4, "failure_rate": 0.8,
                 "failure_statuses": "fallback:1,inaccurate:1,optimal_unverified:2",
                 "solve_statuses": "inaccurate:1,optimal:4"}
    assert np.isnan(failure_counts([NO_SOLVE], ["none"])["failure_rate"])
    rows = {"a": {"status": "completed", "n_failures": 0, "n_solve_steps": 30},
            "b": {"status": "completed", "n_failures": 4, "n_solve_steps": 30},  # 4 inaccurate
            "c": {"status": "completed", "n_failures": 30, "n_solve_steps": 30},  # every solve failed
            "d": {"status": "diverged", "n_failures": 0, "n_solve_steps": 12}}
    assert failure_fraction(rows["b"]) == pytest.approx(4 / 30) and failure_fraction(rows["d"]) == 1.0
    times = {"a": 9.0, "b": 5.0, "c": 1.0, "d": 0.5}  # the fastest fail most
    assert sorted(rows, key=lambda k: rank_key(rows[k], times[k])) == ["a", "b", "d", "c"]
