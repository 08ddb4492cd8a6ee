"""The in-process :class:`Session` that drives one backend, and session observers.

A :class:`Session` owns one backend and does everything around the solver the same way for
all of them: input validation, LQ-to-QP conversion, warm-start bookkeeping, timing, the
time-limit verdict and the accuracy metrics. ``solvers.isolation.IsolatedSession`` runs the
same backend in a worker process instead.

Observers: :func:`add_observer` registers, for the duration of a ``with`` block, a callback
``callback(session, problem, result)`` that every ``Session.solve`` (isolated sessions and
sessions nested inside backends included, in every thread of this process) calls after the
solve, outside its timing, with the problem as it was passed in (a ``qpsolvers.Problem``,
``LQData`` or ``ParametricQP``) and the finished :class:`~solvers.types.QPResult`. It is for
instrumentation (``cablebench export`` captures the QPs a run poses with it); a callback
must not modify the problem or the result, and an exception it raises propagates to the
caller of ``solve``.
"""
from __future__ import annotations

import contextlib
import copy
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np
import qpsolvers
import scipy.sparse as sp

from ..metrics import fill_accuracy
from ..types import Profile, QPResult, Status, all_finite, check_matrices, check_vectors
from .protocol import Backend, Factory, RawSolution, WarmStart, traits


#: Callbacks ``(session, problem, result) -> None`` called after every Session.solve.
Observer = Callable[["Session", Any, QPResult], None]
_observers: list[Observer] = []


@contextlib.contextmanager
def add_observer(callback: Observer) -> Iterator[Observer]:
    """Call ``callback(session, problem, result)`` after every ``Session.solve`` while the
    ``with`` block runs (see the module docstring): a documented hook for instrumentation,
    instead of patching ``Session.solve``. Observers nest; each is removed on exit."""
    _observers.append(callback)
    try:
        yield callback
    finally:
        _observers.remove(callback)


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

    def __init__(self, name: str, factory: Factory, profile: Profile, time_limit: float | None) -> None:
        self.name, self.profile, self.time_limit = name, profile, time_limit
        self._factory = factory
        self._last: QPResult | None = None
        self._seen: dict[str, tuple[Any, Any]] = {}  # role -> (given, its snapshot: handed)
        self._compiled: dict[str, tuple[Any, Any]] = {}
        self._judged: tuple[Any, int] | None = None  # the judge QP last used, its revision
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
        """Release the backend's solver resources; later solves return an error result."""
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
        if prep.refused:
            raw, call_time = RawSolution(Status.ERROR, message=prep.refused), 0.0
        else:
            raw, call_time = self._call(prep.payload, warm)
        result = self._finish(raw, prepare_time + call_time, prep, reference)
        self._last = result
        for callback in tuple(_observers):  # after the clock: instrumentation, not solver time
            callback(self, problem, result)
        return result

    def answer(self, problem: Any, warm_start: WarmStart | QPResult | np.ndarray | bool | None = None) -> RawSolution:
        """The backend's own answer to ``problem``, not judged: for a backend that hands a
        problem on to this session and returns the answer as its own (``riccati+<qp>``'s
        QP path), so that its caller's session judges it once. Validated and converted as
        :meth:`solve` does (an LQ problem for a QP backend in its ``lq_form``); the point is
        in that form's variables; no default warm start (pass one); observers are not told."""
        prep = self._prepare(problem)
        if prep.refused:
            return RawSolution(Status.ERROR, message=prep.refused)
        return self._call(prep.payload, self._warm_start(warm_start, prep.qp))[0]

    def prepare(self, problem: Any) -> float:
        """Let the backend build what depends on ``problem``'s structure now (acados'
        generated solver), before the first solve; the seconds it took. A failure is not
        raised: the first solve meets it again and records it in its result."""
        t0 = time.perf_counter()
        try:
            self._prepare_backend(problem)
        except Exception:  # noqa: BLE001 - reported by the solve that follows
            pass
        return time.perf_counter() - t0

    def _prepare_backend(self, problem: Any) -> None:
        """The backend's ``prepare`` on the payload a solve would hand it; nothing (no
        conversion either) for backends without one."""
        if self._backend is not None and type(self._backend).prepare is not Backend.prepare:
            prep = self._prepare(problem)
            if not prep.refused:
                self._backend.prepare(prep.payload)

    def _prepare(self, problem: Any) -> _Prepared:
        if isinstance(problem, qpsolvers.Problem):
            problem = self._check(problem)
            refused = "" if self.accepts != "lq" else (
                f"{self.name} solves LQ optimal control problems (solvers.lq.LQData or ParametricQP), "
                "not a qpsolvers.Problem; pick a QP backend")
            return _Prepared(problem, problem, refused=refused)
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
        qp = self._check(parametric.problem_at(lq))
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
        with a copy, O(nnz) per solve. Backends get that copy, which the session owns and
        never writes: an object handed out keeps its values, so every identity cache
        downstream (and ``fill_accuracy``'s, told so) sees every change as a new object.
        Matrices are validated only when they changed.
        """
        handed, changed = {}, set()
        for role in MATRICES:
            M = getattr(problem, role)
            seen = self._seen.get(role)
            if seen is not None and seen[0] is M and _same_values(M, seen[1]):
                handed[role] = seen[1]
                continue
            changed.add(role)
            snapshot = _copy(M)
            self._seen[role] = (M, snapshot)
            handed[role] = snapshot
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
        if isinstance(source, WarmStart):  # handed on as it came (riccati+<qp>'s QP path)
            warm = source
        elif isinstance(source, QPResult):
            if source.x is None or not all_finite(source.x):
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
        """The backend's answer as a QPResult, judged; the judging's time in ``verify_time``."""
        t0 = time.perf_counter()
        res = self._judge(raw, wall, prep, reference)
        res.verify_time = time.perf_counter() - t0
        return res

    def _judge(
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
        # matrices that came through _check are session-owned snapshots, never written;
        # the judge's own are the same objects, written in place (ParametricQP.revision)
        trusted, changed = qp is not None, False
        if qp is None:  # LQ-native backend: judge on the sparse QP of the same LQ problem
            parametric = parametric or self._compile(prep.lq, "sparse")
            qp = parametric.problem_at(prep.lq)
            judged = (parametric, parametric.revision)
            trusted = self._judged == judged
            changed = self._judged is not None and self._judged[0] is parametric and not trusted
            self._judged = judged
        if parametric is not None:
            res.extra["form"] = parametric.form
            offset = parametric.offset_at(prep.lq)  # the LQ cost of prep.lq, its own const
            if res.x is not None and res.x.shape == qp.q.shape and "X" not in res.extra:
                res.extra["X"], res.extra["U"] = parametric.unpack(res.x)
        return fill_accuracy(res, qp, reference, offset, same_objects_same_values=trusted, values_changed=changed)


@dataclass
class _Prepared:
    """A problem made ready for a backend: what it gets and what accuracy is judged on.

    ``qp`` is None for LQ-native backends until the session compiles the sparse QP to judge
    them on (after timing); ``parametric`` is the compiled form an LQ problem was solved in.
    ``refused``: why the backend is not called (a QP handed to an LQ-native backend), the
    result's message; "" when it is.
    """

    payload: Any
    qp: qpsolvers.Problem | None
    parametric: Any = None
    lq: Any = None
    refused: str = ""
