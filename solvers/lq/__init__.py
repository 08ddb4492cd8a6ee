"""Generic linear-quadratic optimal control problems (LQ OCPs) and their QP forms.

Part of the bottom layer (:mod:`solvers`): it knows nothing of quadrotors. The problem,
soft constraints, move blocking, the two QP forms' layouts and the multiplier sign
conventions are described in the design note ``docs/lq.md``.

Modules: :mod:`.validation` (input checks, :func:`blocks_for_control_horizon`),
:mod:`.data` (:class:`LQData`, :func:`tracking_lq`), :mod:`.assembly` (QP assembly
helpers), :mod:`.sparse` / :mod:`.condensed` (the two QP forms), :mod:`.parametric`
(:class:`ParametricQP`), :mod:`.riccati` (:func:`solve_riccati`, :func:`dlqr`,
:class:`RiccatiFactor`, :func:`riccati_factor`), :mod:`.game` (two-player LQ games).

Quick use::

    lq = tracking_lq(A, B, Q, R, Qf, x0, x_ref, u_ref, u_lb=-1, u_ub=1)
    qp = lq.compile("sparse")
    prob = qp.problem(x0=x_now, x_ref=window)      # same P/A/G objects every call
    sol = qpsolvers.solve_problem(prob, "clarabel")
    X, U = qp.unpack(sol.x)
"""
from __future__ import annotations

# Re-exports: every name (public and private) the former single module solvers/lq.py
# defined, so ``from solvers.lq import X`` keeps working for all of them.
from .assembly import _Assembly, _param, _param_q, _SoftLayout
from .data import _NO_REPR, LQData, tracking_lq
from .parametric import ParametricQP
from .riccati import (
    _WS,
    RiccatiFactor,
    _riccati_arrays,
    _riccati_workspace,
    dlqr,
    riccati_backward,
    riccati_factor,
    solve_riccati,
)
from .validation import (
    _SYM_TOL,
    _check_finite,
    _check_sym_psd,
    _float_array,
    _normalize_blocks,
    _stages,
    _unique_stages,
    blocks_for_control_horizon,
)

__all__ = [
    "LQData",
    "ParametricQP",
    "tracking_lq",
    "solve_riccati",
    "RiccatiFactor",
    "riccati_factor",
    "riccati_backward",
    "dlqr",
    "blocks_for_control_horizon",
]
