"""Solver comparison on one problem class: every backend on the same QP, cold and then
warm-started on the next step's QP (new initial state), with one high-accuracy reference.

This is the single-problem view of the suite (the closed-loop sweeps are bench.runner's):
it answers "which backend solves this QP, how fast, how accurately" in one table.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from problems.lq_tracking import LQTracking
from problems.scenarios import get_scenario
from solvers import QPResult, available_backends, open_session, solve


@dataclass
class ComparisonRow:
    backend: str
    phase: str  # "cold" or "warm"
    result: QPResult


def lq_tracking_case(scenario: str = "t4.4-spiral-two", horizon: int = 50,
                     offset=(1.0, -0.5, 0.3)):
    """The two-quad LQ tracking QP with rotor limits at step 0 from a displaced start (so
    the thrust bounds are active), and the QP of step 1 after the plant moved one step
    under the first input (the warm re-solve)."""
    inst = get_scenario(scenario).build()
    problem = LQTracking(inst, horizon, input_limits=True, state_bounds=False)
    x0 = inst.x0.copy()
    x0[0:6:2] += np.asarray(offset, float)
    lq0 = problem.lq_at(0, x0)
    ref = solve(lq0, backend="clarabel", settings="high")
    if not ref.found:
        raise RuntimeError(f"the reference solve failed: {ref.status} {ref.message}")
    u_first = problem.u_trim + ref.extra["U"][0]  # LQ solutions come unpacked (deviations)
    x1 = inst.system.step(x0, inst.actuators.saturate(u_first), inst.dt)
    lq1 = problem.lq_at(1, x1)
    return inst, (lq0, lq1)


def compare(problems, backends=None, settings: str = "mid", time_limit: float = 30.0,
            isolate: bool = True) -> list[ComparisonRow]:
    """Solve problems[0] cold and problems[1] warm in one session per backend."""
    backends = backends or available_backends()
    refs = [solve(p, backend="clarabel", settings="high") for p in problems]
    rows: list[ComparisonRow] = []
    for name in backends:
        with open_session(name, settings, time_limit=time_limit, isolate=isolate) as sess:
            for phase, prob, ref in zip(("cold", "warm"), problems, refs):
                rows.append(ComparisonRow(name, phase, sess.solve(prob, reference=ref)))
    return rows


def _fmt(v, spec=".2e") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec) if isinstance(v, float) else str(v)


def markdown(rows: list[ComparisonRow], settings: str = "mid") -> str:
    head = ("| backend | phase | status | success | wall ms | setup ms | solve ms | iter | "
            "primal res | dual res | gap | cost err |\n|" + "---|" * 12)
    lines = [head]
    for r in rows:
        q = r.result
        lines.append(
            f"| {r.backend} | {r.phase} | {q.status} | {'yes' if q.success(settings) else 'no'} | "
            f"{_fmt(q.wall_time * 1e3, '.2f')} | {_fmt(q.setup_time * 1e3, '.2f')} | "
            f"{_fmt(q.solve_time * 1e3, '.2f')} | {_fmt(q.iterations, 'd') if q.iterations is not None else '-'} | "
            f"{_fmt(q.primal_residual)} | {_fmt(q.dual_residual)} | {_fmt(q.duality_gap)} | {_fmt(q.cost_error)} |"
        )
    return "\n".join(lines)
