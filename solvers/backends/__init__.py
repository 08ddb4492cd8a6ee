"""What every backend implements, and the in-process session that drives one.

A backend turns a ``qpsolvers.Problem`` (or, for structure-exploiting ones, an ``LQData``)
into a :class:`RawSolution` and may keep solver state between calls. A :class:`Session`
owns one backend and does everything around the solver the same way for all of them: input
validation, LQ-to-QP conversion, warm-start bookkeeping, timing, the time-limit verdict and
the accuracy metrics. ``solvers.isolation.IsolatedSession`` runs the same backend in a worker
process instead.
"""
from __future__ import annotations

import abc
import copy
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..metrics import fill_accuracy
from ..types import Profile, QPResult, Status, check_matrices, check_vectors


@dataclass
class WarmStart:
    """An initial guess in qpsolvers' conventions (duals as in ``qpsolvers.Solution``)."""

    x: np.ndarray
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None


@dataclass
class RawSolution:
    """What a backend returns: the solver's answer before any accuracy check.

    ``solve_time`` is the solver library's own work in this call, its setup or update
    included (see ``solvers.types``); ``setup_time`` the backend's preparation outside the
    library (conversions, model builds; 0 when everything was reused).
    """

    status: Status
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    z: np.ndarray | None = None
    z_box: np.ndarray | None = None
    iterations: int | None = None
    setup_time: float = float("nan")
    solve_time: float = float("nan")
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


class Backend(abc.ABC):
    """One solver behind a uniform call; an instance lives as long as its session.

    Class attributes say what the session hands over: ``accepts`` is "qp" (a
    qpsolvers.Problem) or "lq" (an LQData); ``lq_form`` the QP form an LQ problem is compiled
    to for this backend; ``warm_starts`` whether a session warm-starts it from its previous
    solution by default.
    """

    accepts: str = "qp"
    lq_form: str = "sparse"
    warm_starts: bool = False

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None):
        self.name = name
        self.profile = profile
        self.time_limit = time_limit

    @abc.abstractmethod
    def solve(self, problem: Any, warm: WarmStart | None) -> RawSolution:
        """Solve ``problem``, reusing whatever setup is still valid; may raise."""

    def close(self) -> None:
        """Release solver resources."""


def traits(backend: Backend) -> tuple[str, str, bool]:
    """What a session needs to know of a backend: (accepts, lq_form, warm_starts)."""
    return backend.accepts, backend.lq_form, backend.warm_starts


Factory = Callable[[str, Profile, "float | None"], Backend]


def as_csc(M: Any) -> sp.csc_matrix:
    """A CSC copy-free view where possible (most sparse solvers want CSC)."""
    return M if isinstance(M, sp.csc_matrix) else sp.csc_matrix(M)


def as_dense(M: Any) -> np.ndarray:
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


def classify(found: bool, x: np.ndarray | None, text: str) -> Status:
    """Normalised status from a solver's success flag and its own status words.

    For interfaces that report no normalised status (qpsolvers, CasADi); a point returned
    without success is INACCURATE, not OPTIMAL, whatever the residuals say.
    """
    if found:
        return Status.OPTIMAL
    t = text.lower().replace("_", " ")
    if "infeas" in t or "unbounded" in t:
        return Status.INFEASIBLE
    if "iter" in t:
        return Status.MAX_ITER
    if "time" in t:
        return Status.TIME_LIMIT
    return Status.INACCURATE if x is not None else Status.ERROR


MATRICES = ("P", "G", "A")


def _copy(M: Any) -> Any:
    return None if M is None else M.copy()


def _same_values(M: Any, snapshot: Any) -> bool:
    """Whether matrix M (or None) still holds the values of its snapshot copy."""
    if M is None or snapshot is None:
        return M is snapshot
    if sp.issparse(M):  # in-place writes change values, not the pattern: compare data
        return M.shape == snapshot.shape and np.array_equal(M.data, snapshot.data)
    return np.array_equal(M, snapshot)


# LQData fields a compiled ParametricQP bakes in; the others are parameters of problem().
_LQ_STRUCTURE = ("N", "A", "B", "Q", "R", "u_lb", "u_ub", "x_lb", "x_ub", "C", "D", "d",
                 "soft_x", "soft_cd", "rho", "rho_quad", "blocks")


def _same_lq_structure(a: Any, b: Any) -> bool:
    """Whether two LQData compile to the same matrices and bounds."""
    for name in _LQ_STRUCTURE:
        u, v = getattr(a, name), getattr(b, name)
        if u is v:  # the same arrays (an LQTracking reuses its stacks): nothing to compare
            continue
        if (u is None) != (v is None) or (u is not None and not np.array_equal(u, v)):
            return False
    return True


def _parameters(lq: Any) -> dict[str, Any]:
    """The parameter values of ``lq`` as ``ParametricQP.problem`` takes them."""
    return dict(x0=lq.x0, q=lq.q, r=lq.r, c=lq.c)


def _lq_module() -> Any:
    from .. import lq  # lazy: lq.py is optional for plain-QP users and imports this layer

    return lq


class Session:
    """Solve a sequence of problems with one backend, reusing its setup between calls.

    ``solve`` never raises for a solver failure: exceptions become ``Status.ERROR`` results.
    Invalid input (shapes, NaN, non-symmetric P, unknown problem type) raises ValueError
    before anything is solved. ``wall_time`` covers validation, LQ conversion and the backend
    call; the accuracy metrics computed afterwards are the benchmark's, not the solver's, and
    are not timed.
    """

    def __init__(self, name: str, factory: Factory, profile: Profile, time_limit: float | None):
        self.name, self.profile, self.time_limit = name, profile, time_limit
        self._factory = factory
        self._last: QPResult | None = None
        self._seen: dict[str, tuple[Any, Any, Any]] = {}  # role -> (given, values, handed)
        self._compiled: dict[str, tuple[Any, Any]] = {}
        self._backend_error = ""
        self._set_traits(("qp", "sparse", False))
        self._open()

    # -- lifecycle -------------------------------------------------------------------------
    def _open(self) -> None:
        """Create the backend; a failure is kept and reported by every solve."""
        try:
            self._backend: Backend | None = self._factory(self.name, self.profile, self.time_limit)
        except Exception as exc:  # a broken backend must not end a sweep
            self._backend = None
            self._backend_error = f"backend {self.name!r} failed to start: {type(exc).__name__}: {exc}"
        else:
            self._set_traits(traits(self._backend))

    def _set_traits(self, t: tuple[str, str, bool]) -> None:
        self.accepts, self.lq_form, self.warm_starts = t

    def close(self) -> None:
        if self._backend is not None:
            self._backend.close()
            self._backend = None

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- one solve -------------------------------------------------------------------------
    def solve(
        self,
        problem: Any,
        warm_start: QPResult | np.ndarray | bool | None = None,
        *,
        reference: QPResult | float | None = None,
    ) -> QPResult:
        """Solve ``problem`` (a qpsolvers.Problem, LQData or ParametricQP).

        ``warm_start``: None for the backend's default (native warm-startable backends
        start from this session's previous solution, others cold), True / False to force
        either, or a QPResult / primal vector to start from. ``reference``: a high-accuracy
        QPResult or objective value for ``cost_error``. A ParametricQP is solved at the
        parameter values stored in its ``lq`` (pass ``qp.problem(x0=...)`` for others); for
        LQ problems ``extra`` holds the trajectories X, U and the QP ``form`` solved, and
        ``objective`` is the LQ cost, comparable across forms.
        """
        t0 = time.perf_counter()
        prep = self._prepare(problem)
        warm = self._warm_start(warm_start, prep.qp)
        prepare_time = time.perf_counter() - t0
        raw, call_time = self._call(prep.payload, warm)
        result = self._finish(raw, prepare_time + call_time, prep, reference)
        self._last = result
        return result

    def _prepare(self, problem: Any) -> _Prepared:
        if isinstance(problem, qpsolvers.Problem):
            problem = self._check(problem)
            return _Prepared(problem, problem)
        lq_mod = _lq_module()
        if isinstance(problem, lq_mod.ParametricQP):
            lq, parametric = problem.lq, problem
        elif isinstance(problem, lq_mod.LQData):
            lq, parametric = problem, None
        else:
            raise ValueError(
                f"cannot solve a {type(problem).__name__}: pass a qpsolvers.Problem, "
                "a solvers.lq.LQData or a solvers.lq.ParametricQP"
            )
        if self.accepts == "lq":  # the sparse QP to judge it on: the caller's, or compiled after the clock
            judge = parametric if parametric is not None and parametric.form == "sparse" else None
            return _Prepared(lq, None, judge, lq)
        if parametric is None:
            parametric = self._compile(lq, self.lq_form)
        qp = self._check(parametric.problem(**_parameters(lq)))
        return _Prepared(qp, qp, parametric, lq)

    def _compile(self, lq: Any, form: str) -> Any:
        """A ParametricQP of ``lq`` in ``form``: the last one compiled is reused for an
        LQData that differs only in its parameters (x0, q, r, c, const), the usual case of
        a closed loop building one LQData per step; its ``problem`` then keeps the matrix
        objects, so backends reuse their setup too."""
        hit = self._compiled.get(form)
        if hit is not None and (hit[0] is lq or _same_lq_structure(hit[0], lq)):
            return hit[1]
        if hit is not None and hit[1].update_from(lq):  # new values, same layout (time-varying)
            self._compiled[form] = (lq, hit[1])
            return hit[1]
        # a second compile of one layout stores every block entry, so later values fit
        dense = hit is not None and hit[0].same_layout(lq)
        hit = (lq, lq.compile(form, dense_blocks=dense))
        self._compiled[form] = hit
        return hit[1]

    def _check(self, problem: qpsolvers.Problem) -> qpsolvers.Problem:
        """Validate, and hand backends a new matrix object whenever values changed.

        Backends cache by object identity. A matrix changed in place since the last solve
        (``ParametricQP.update_matrices`` does that) is detected by comparing its values
        with a copy, O(nnz) per solve, and replaced by a fresh copy, so every identity
        cache downstream sees the change. Matrices are validated only when they changed.
        """
        handed, changed = {}, set()
        for role in MATRICES:
            M = getattr(problem, role)
            seen = self._seen.get(role)
            if seen is not None and seen[0] is M and _same_values(M, seen[1]):
                handed[role] = seen[2]
                continue
            changed.add(role)
            copy_ = M if seen is None or seen[0] is not M else _copy(M)
            self._seen[role] = (M, _copy(M), copy_)
            handed[role] = copy_
        if changed:  # convexity (the costly check) only when P itself changed
            check_matrices(problem, convexity="P" in changed)
        check_vectors(problem)
        if all(handed[r] is getattr(problem, r) for r in MATRICES):
            return problem
        out = copy.copy(problem)
        for role, M in handed.items():
            setattr(out, role, M)
        return out

    def _warm_start(self, warm_start: Any, problem: qpsolvers.Problem | None) -> WarmStart | None:
        if warm_start is None:
            warm_start = self.warm_starts
        if warm_start is False:
            return None
        source = self._last if warm_start is True else warm_start
        if source is None:
            return None
        if isinstance(source, QPResult):
            if source.x is None or not np.all(np.isfinite(source.x)):
                return None
            warm = WarmStart(source.x, source.y, source.z, source.z_box)
        else:
            warm = WarmStart(np.asarray(source, dtype=float))
        if problem is not None and warm.x.shape != problem.q.shape:
            if warm_start is True:  # the structure changed since the last solve: start cold
                return None
            raise ValueError(
                f"warm start x has shape {warm.x.shape}, the problem has {problem.q.shape[0]} "
                "variables"
            )
        return warm

    def _call(self, payload: Any, warm: WarmStart | None) -> tuple[RawSolution, float]:
        """Run the backend; (its answer, the time spent in the call)."""
        t0 = time.perf_counter()
        if self._backend is None:
            return RawSolution(Status.ERROR, message=self._backend_error or "session is closed"), 0.0
        try:
            raw = self._backend.solve(payload, warm)
        except Exception as exc:
            raw = RawSolution(Status.ERROR, message=f"{type(exc).__name__}: {exc}")
        return raw, time.perf_counter() - t0

    def _finish(
        self, raw: RawSolution, wall: float, prep: _Prepared, reference: Any
    ) -> QPResult:
        res = QPResult(
            backend=self.name,
            status=raw.status,
            found=raw.status is Status.OPTIMAL,
            x=raw.x,
            y=raw.y,
            z=raw.z,
            z_box=raw.z_box,
            iterations=raw.iterations,
            setup_time=raw.setup_time,
            solve_time=raw.solve_time,
            wall_time=wall,
            settings=self.profile.name,
            message=raw.message,
            extra=raw.extra,
        )
        limit = self.time_limit
        if limit is not None and wall > limit and raw.status not in (Status.TIME_LIMIT, Status.ERROR):
            res.status = Status.TIME_LIMIT
            res.message = f"finished in {wall:.3g} s, over the time limit of {limit:g} s ({raw.status})"
        qp, parametric, offset = prep.qp, prep.parametric, 0.0
        if qp is None:  # LQ-native backend: judge on the sparse QP of the same LQ problem
            parametric = parametric or self._compile(prep.lq, "sparse")
            qp = parametric.problem(**_parameters(prep.lq))
        if parametric is not None:
            res.extra["form"] = parametric.form
            # the LQ cost of prep.lq: objective_offset counts the compiled LQData's const
            offset = (parametric.objective_offset(**_parameters(prep.lq))
                      + prep.lq.const - parametric.lq.const)
            if res.x is not None and res.x.shape == qp.q.shape and "X" not in res.extra:
                res.extra["X"], res.extra["U"] = parametric.unpack(res.x)
        return fill_accuracy(res, qp, reference, offset)


@dataclass
class _Prepared:
    """A problem made ready for a backend: what it gets and what accuracy is judged on.

    ``qp`` is None for LQ-native backends until the session compiles the sparse QP to judge
    them on (after timing); ``parametric`` is the compiled form an LQ problem was solved in.
    """

    payload: Any
    qp: qpsolvers.Problem | None
    parametric: Any = None
    lq: Any = None
