"""Accuracy profiles mapped onto each solver's own options, in the solver's own names.

One table per kind of setting, shared by every interface that reaches a solver (native,
qpsolvers, cvxpy; CasADi wraps these dicts where its plugin forwards them), so "osqp at mid"
means the same settings whichever layer calls OSQP.

The tables are qpbenchmark's (``qpbenchmark/solver_settings.py``, version 2.7.1, read for
this mapping): ``EPS_ABS`` is its ``set_eps_abs``, ``EPS_REL`` its ``set_eps_rel`` (0 in the
explicit profiles), ``TIME_LIMIT`` its ``set_time_limit``, and ``EXPLICIT`` the
``set_param`` calls its test sets make for the explicit profiles (PIQP and ProxQP check the
duality gap). A profile sets exactly these keys and nothing else; in particular ECOS gets
only ``feastol`` (its ``abstol``/``reltol`` gap tolerances stay at ECOS's 1e-8, as in
qpbenchmark) and OSQP polishes at no profile. Two additions, neither of which changes a
qpbenchmark profile: ``TIME_LIMIT`` also covers Clarabel (a session's ``time_limit`` should
reach every solver that has such an option), and a profile's ``max_iter`` (None in every
built-in profile) goes to ``MAX_ITER``.

``PINNED`` are library defaults passed explicitly in every profile because an interface
replaces them: cvxpy sets OSQP to 1e-5 with polishing and 10 000 iterations, SCS to 1e-5,
ProxQP to 1e-8 and QPALM to 1e-8 / 1e-9; qpsolvers and the native APIs leave the library
defaults, which is what qpbenchmark runs. The "default" profile is then the library's own
defaults whatever the layer.

With these options the suite's qpsolvers/* backends and qpbenchmark agree on every QP of
an exported closed-loop set (``cablebench export --qpbenchmark``) but for two reasons that
options cannot remove, both in how the QP reaches the solver (measured on 20 exported QPs,
low profile): ECOS is handed the equivalent QP without rows whose bound is infinite
(``FiniteForm``), where qpbenchmark hands qpsolvers the infinite bounds and qpsolvers
refuses them for ECOS ("ECOS does not handle infinite values"), so the suite solves QPs
qpbenchmark records as not found; and qpbenchmark's dense test set gives ProxQP dense
matrices, i.e. proxsuite's dense variant, where the suite's ProxQP gets sparse ones (the
sparse variant): with the same options, on one 920-variable LQ tracking QP the sparse
variant stops at "primal infeasible" after 177 iterations, the dense one solves it in 208
(on qpbenchmark's sparse test set both sides use the sparse variant and agree).
"""
from __future__ import annotations

from typing import Any

from ..types import Profile

Options = dict[str, Any]

EPS_ABS: dict[str, tuple[str, ...]] = {
    "clarabel": ("tol_feas", "tol_gap_abs"),
    "daqp": ("dual_tol", "primal_tol"),
    "ecos": ("feastol",),
    # HiGHS keeps primal feasibility rather than converging to it: its primal tolerance
    # hardly matters for QPs (qpbenchmark's note, HiGHS issue 996).
    "highs": ("dual_feasibility_tolerance", "primal_feasibility_tolerance"),
    "osqp": ("eps_abs",),
    "piqp": ("eps_abs", "eps_duality_gap_abs"),
    "proxqp": ("eps_abs", "eps_duality_gap_abs"),
    "qpalm": ("eps_abs",),
    "scs": ("eps_abs",),
}
EPS_REL: dict[str, tuple[str, ...]] = {
    "clarabel": ("tol_gap_rel",),
    "osqp": ("eps_rel",),
    "piqp": ("eps_duality_gap_rel", "eps_rel"),
    "proxqp": ("eps_duality_gap_rel", "eps_rel"),
    "qpalm": ("eps_rel",),
    "scs": ("eps_rel",),
}
EXPLICIT: dict[str, Options] = {"piqp": {"check_duality_gap": True},
                                "proxqp": {"check_duality_gap": True}}
TIME_LIMIT = {"clarabel": "time_limit", "highs": "time_limit", "osqp": "time_limit",
              "qpalm": "time_limit", "scs": "time_limit_secs"}
MAX_ITER = {"clarabel": "max_iter", "daqp": "iter_limit", "ecos": "max_iters",
            "osqp": "max_iter", "piqp": "max_iter", "proxqp": "max_iter", "qpalm": "max_iter",
            "scs": "max_iters"}
PINNED: dict[str, Options] = {  # library defaults (OSQP 1.1, SCS 3.2, proxsuite 0.8, QPALM 1.3)
    "osqp": {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False, "max_iter": 4000},
    "scs": {"eps_abs": 1e-4, "eps_rel": 1e-4, "max_iters": 100_000},
    "proxqp": {"eps_abs": 1e-5, "eps_rel": 0.0, "max_iter": 10_000},
    "qpalm": {"eps_abs": 1e-4, "eps_rel": 1e-4, "eps_prim_inf": 1e-5, "eps_dual_inf": 1e-5},
}


def options(solver: str, profile: Profile, time_limit: float | None = None) -> Options:
    """Options for ``solver`` (library name, any case) at ``profile``; {} if unknown.

    quadprog has no options (Goldfarb-Idnani, exact in floating point).
    """
    s = solver.lower()
    opts = dict(PINNED.get(s, {}))
    if profile.eps_abs is not None:
        opts.update(dict.fromkeys(EPS_ABS.get(s, ()), profile.eps_abs))
        opts.update(dict.fromkeys(EPS_REL.get(s, ()), profile.eps_rel or 0.0))
        opts.update(EXPLICIT.get(s, {}))
    if profile.max_iter and s in MAX_ITER:
        opts[MAX_ITER[s]] = profile.max_iter
    if time_limit is not None and s in TIME_LIMIT:
        opts[TIME_LIMIT[s]] = time_limit
    return opts


def gap_tolerances(profile: Profile, pairs: int) -> tuple[float, float]:
    """(stationarity, complementarity per pair) for an interior-point solver that bounds
    each residual entry (HPIPM), so that its answer can meet the duality gap the session
    judges at ``profile.tol``: the gap (qpsolvers' primal minus dual objective) sums the
    ``pairs`` complementarity products and x'r over every variable (r the stationarity
    residual). Stationarity: a decade below the tolerance asked for (``eps_abs``, else
    ``tol``), at most tol / 100; each pair: two decades below it, at most tol / (10 pairs).
    The bounds come from the judged tolerance, not the one asked for: an SQP's step QPs,
    asked for 1e-7 and judged at 1e-3, get 1e-9 per pair, not 1e-7 / (10 pairs) (4e-12 at
    N = 50, 2,700 pairs). Measured with ``sqp/hpipm`` on t5.2-spiral's far start, HPIPM in
    its "speed" mode: at 4e-12 the loop diverged at step 132; at 1e-9 it completed 200
    steps, 67 of them unverified. In "robust" mode both bounds gave the same first five
    steps. Measured with acados on Table 5.2 (N = 50, 1500 steps, default profile): the
    stationarity bound took the unverified steps from 2 to 0 (LMPC spiral), 1 to 1 (LMPC
    eight) and 3 to 0 (RTI spiral)."""
    asked = profile.tol if profile.eps_abs is None else profile.eps_abs
    judged = profile.tol
    comp = min(asked / 100, judged / (10 * pairs)) if pairs else asked / 100
    return min(asked / 10, judged / 100), comp
