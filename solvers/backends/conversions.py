"""Matrix and problem conversions shared by the backends: CSC / dense views, pattern
comparisons, identity-keyed conversion caches (:class:`Conversions`), box bounds, and the
finite-rows rewrite (:func:`finite_form`) for solvers that reject infinite data.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import qpsolvers
import scipy.sparse as sp


def as_csc(M: Any) -> sp.csc_matrix:
    """A CSC copy-free view where possible (most sparse solvers want CSC)."""
    return M if isinstance(M, sp.csc_matrix) else sp.csc_matrix(M)


def as_dense(M: Any) -> np.ndarray:
    """A dense float array of M (for dense solvers and dense solver variants)."""
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


def same_pattern(a: sp.csc_matrix | None, b: sp.csc_matrix | None) -> bool:
    """Whether two CSC matrices (or two Nones) have the same sparsity pattern."""
    if a is None or b is None:
        return a is b
    return (
        a.shape == b.shape
        and np.array_equal(a.indptr, b.indptr)
        and np.array_equal(a.indices, b.indices)
    )


def same_structure(a: Any, b: Any) -> bool:
    """Same shape, and for sparse matrices the same pattern: what in-place updates need."""
    if a is None or b is None:
        return a is b
    if sp.issparse(a):
        return sp.issparse(b) and same_pattern(a, b)
    return not sp.issparse(b) and a.shape == b.shape


def all_dense(problem: qpsolvers.Problem) -> bool:
    """Whether every matrix of the problem is a dense array (selects dense solver variants)."""
    return all(M is None or isinstance(M, np.ndarray) for M in (problem.P, problem.G, problem.A))


class Conversions:
    """Matrix conversions cached by object identity, one slot per role ("P", "G", ...).

    Problems built by ``ParametricQP.problem`` share their matrix objects, so a session
    converts each matrix once. Matrices are treated as immutable: to change values, pass a
    new matrix object. A key may be a tuple (e.g. the blocks of a stacked matrix); its
    objects are compared by identity, its plain numbers and flags by value.
    """

    def __init__(self) -> None:
        self._slots: dict[str, tuple[Any, Any]] = {}

    @staticmethod
    def _same(a: Any, b: Any) -> bool:
        if isinstance(a, tuple) and isinstance(b, tuple):
            return len(a) == len(b) and all(map(Conversions._same, a, b))
        return a is b or (isinstance(a, (bool, int, str, bytes)) and type(a) is type(b) and a == b)

    def get(self, role: str, key: Any, convert: Callable[[Any], Any]) -> Any:
        """``convert(key)``, reused while ``key`` stays the same object(s); None for None."""
        if key is None:
            return None
        hit = self._slots.get(role)
        if hit is not None and self._same(hit[0], key):
            return hit[1]
        out = convert(key)
        self._slots[role] = (key, out)
        return out


def bounds(problem: qpsolvers.Problem) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds as two full vectors, +-inf where absent."""
    n = problem.q.shape[0]
    lb = problem.lb if problem.lb is not None else np.full(n, -np.inf)
    ub = problem.ub if problem.ub is not None else np.full(n, np.inf)
    return lb, ub


def has_box(problem: qpsolvers.Problem) -> bool:
    """Whether the problem has box bounds (lb or ub) at all."""
    return problem.lb is not None or problem.ub is not None


@dataclass
class FiniteForm:
    """A problem with every row that has an infinite bound dropped, the box optionally
    moved into G.

    For solvers that reject or mishandle infinite data (ECOS, SCS in its linear cone,
    PIQP, Clarabel without presolve): ``problem`` is the rewritten QP, G' = [G_fin] or,
    with ``move_box``, [G_fin; -I_lb; I_ub] and no lb/ub; ``rows`` are the kept indices of
    h, lb and ub, which ``duals`` uses to map the multipliers of G' back to qpsolvers'
    (z, z_box) of the original problem (``z_box`` is None unless the box was moved).
    """

    problem: qpsolvers.Problem
    rows: tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]
    move_box: bool

    def duals(
        self, original: qpsolvers.Problem, z_stacked: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The multipliers of the stacked rows mapped back to ``original``'s (z, z_box)."""
        h_rows, lb_rows, ub_rows = self.rows
        k, z, z_box = 0, None, None
        if original.G is not None:
            z = np.zeros(original.G.shape[0])
            z[h_rows] = z_stacked[: h_rows.size]
            k = h_rows.size
        if self.move_box and has_box(original):
            z_box = np.zeros(original.q.shape[0])
            if lb_rows is not None:
                z_box[lb_rows] -= z_stacked[k : k + lb_rows.size]
                k += lb_rows.size
            if ub_rows is not None:
                z_box[ub_rows] += z_stacked[k : k + ub_rows.size]
        return z, z_box


def finite_form(
    problem: qpsolvers.Problem, conv: Conversions, convert: Callable, *, move_box: bool = True
) -> FiniteForm:
    """``FiniteForm`` of ``problem``. Its matrices are built by ``convert`` (as_csc or
    as_dense) and cached in ``conv`` while P, G, A and the pattern of finite bounds stay."""
    moved = (problem.lb, problem.ub) if move_box else (None, None)
    rows = tuple(None if v is None else np.flatnonzero(np.isfinite(v))
                 for v in (problem.h, *moved))
    n = problem.q.shape[0]
    G = conv.get("G", problem.G, convert)

    def stack(_: Any) -> Any:
        h_rows, lb_rows, ub_rows = rows
        eye = sp.identity(n, format="csr")
        blocks = [sp.csr_matrix(G)[h_rows] if G is not None else None,
                  -eye[lb_rows] if lb_rows is not None else None,
                  eye[ub_rows] if ub_rows is not None else None]
        blocks = [B for B in blocks if B is not None and B.shape[0]]
        return convert(sp.vstack(blocks, format="csc")) if blocks else None

    layout = tuple(None if r is None else r.tobytes() for r in rows)
    G2 = conv.get("finite G", (G, *layout), stack)
    h_rows, lb_rows, ub_rows = rows
    parts = [problem.h[h_rows] if h_rows is not None else None,
             -problem.lb[lb_rows] if lb_rows is not None else None,
             problem.ub[ub_rows] if ub_rows is not None else None]
    h2 = np.concatenate([v for v in parts if v is not None]) if G2 is not None else None
    lb, ub = (None, None) if move_box else (problem.lb, problem.ub)
    out = qpsolvers.Problem(conv.get("P", problem.P, convert), problem.q, G2, h2,
                            conv.get("A", problem.A, convert), problem.b, lb, ub)
    return FiniteForm(out, rows, move_box)
