"""What every backend implements, and the in-process session that drives one.

A backend turns a ``qpsolvers.Problem`` (or, for structure-exploiting ones, an ``LQData``)
into a :class:`RawSolution` and may keep solver state between calls. A :class:`Session`
owns one backend and does everything around the solver the same way for all of them: input
validation, LQ-to-QP conversion, warm-start bookkeeping, timing, the time-limit verdict and
the accuracy metrics. ``solvers.isolation.IsolatedSession`` runs the same backend in a worker
process instead.

Modules: :mod:`.protocol` (:class:`Backend`, :class:`RawSolution`, :class:`WarmStart`,
:func:`classify`), :mod:`.conversions` (matrix views and caches, :func:`finite_form`),
:mod:`.session` (:class:`Session`, :func:`add_observer`); one module per backend family
beside them. This package re-exports every name the former single module defined.
"""
from __future__ import annotations

from .conversions import (
    Conversions,
    FiniteForm,
    all_dense,
    as_csc,
    as_dense,
    bounds,
    finite_form,
    has_box,
    same_pattern,
    same_structure,
)
from .protocol import Backend, Factory, RawSolution, WarmStart, classify, traits
from .session import (
    _LQ_STRUCTURE,
    MATRICES,
    Observer,
    Session,
    _copy,
    _lq_module,
    _Prepared,
    _same_lq_structure,
    _same_values,
    add_observer,
)

__all__ = [
    "Backend",
    "Conversions",
    "Factory",
    "FiniteForm",
    "MATRICES",
    "Observer",
    "RawSolution",
    "Session",
    "WarmStart",
    "add_observer",
    "all_dense",
    "as_csc",
    "as_dense",
    "bounds",
    "classify",
    "finite_form",
    "has_box",
    "same_pattern",
    "same_structure",
    "traits",
]
