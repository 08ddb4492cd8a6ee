"""The LQ problem data :class:`LQData` and the tracking-problem builder :func:`tracking_lq`
(the problem statement and conventions are in docs/lq.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .assembly import _SoftLayout
from .parametric import ParametricQP
from .validation import _check_finite, _check_sym_psd, _float_array, _normalize_blocks, _stages, _twins

_NO_REPR = dict(repr=False)


@dataclass(kw_only=True, eq=False)
class LQData:
    """A time-varying affine LQ optimal control problem (see docs/lq.md).

    ``min  sum_{k<N} 1/2 x_k'Q_k x_k + q_k'x_k + 1/2 u_k'R_k u_k + r_k'u_k
            + 1/2 x_N'Q_N x_N + q_N'x_N + const``
    ``s.t. x_{k+1} = A_k x_k + B_k u_k + c_k, x_0 = x0``, optional bounds / general rows /
    soft constraints / move blocking.

    All arguments are keyword-only. Time-invariant inputs may be given without the stage
    axis and are broadcast; after construction every field holds the normalised stack:

    ========  ==================  ==========================================================
    field     stored shape        accepted input (QN, qN are folded into Q[N], q[N], then None)
    ========  ==================  ==========================================================
    A         (N, nx, nx)         (nx, nx) or stack
    B         (N, nx, nu)         (nx, nu) or stack
    c         (N, nx)             None (zeros), (nx,) or stack
    Q         (N+1, nx, nx)       (nx, nx): Q_N = QN or Q;  (N+1, ..): QN overrides Q[N];
                                  (N, ..): QN required
    q         (N+1, nx)           None (zeros), (nx,) (q_N = qN or q), (N+1, nx),
                                  (N, nx) (q_N = qN or 0)
    R, r      (N, nu, nu), (N,nu) like A / c
    x0        (nx,)
    u_lb/ub   (N, nu) or None     scalar, (nu,) or stack; +-inf allowed; None: unbounded
    x_lb/ub   (N, nx) or None     k = 1..N: (nx,), (N, nx) or (N+1, nx) (row 0 ignored)
    C, D, d   (N,nc,nx), (N,nc,nu), (N,nc)   rows for k = 0..N-1; d may hold +inf (no row);
                                  C or D may be omitted (zeros), d is required with them
    soft_x    (nx,) bool          bool or mask: soften these state bounds
    soft_cd   (nc,) bool          bool or mask: soften these C/D rows
    cd_twins  (nc,) int or None   declared two-sided rows: cd_twins[i] = j says row j is
                                  row i negated (C, D) at every stage, the other side of one
                                  row lo <= C x + D u <= hi (-1: no twin); None: undeclared
                                  (a backend that pairs rows finds the pairs from the values)
    rho       (nx+nc,)            scalar or array, > 0: linear (exact) penalty weights
    rho_quad  (nx+nc,)            scalar or array, >= 0: quadratic penalty weights
    blocks    tuple or None       move blocking, lengths summing to N (all ones -> None)
    N         int                 inferred from any stacked input; required if none is
    const     float               constant added to the cost (tracking_lq sets it)
    x_ref, u_ref                  set by tracking_lq; only objective_offset reads them
    ========  ==================  ==========================================================

    Q, Q_N and R must be symmetric positive semidefinite (checked); the QP is then convex
    (R + B'PB must be positive definite for :func:`solve_riccati`). Bad inputs raise
    ``ValueError`` whose message starts with the argument's name. Inputs are copied.
    ``dataclasses.replace(lq, ...)`` re-validates and works with the stored fields
    (a uniform soft mask or rho adapts to a new nc).
    """

    A: Any = field(**_NO_REPR)
    B: Any = field(**_NO_REPR)
    Q: Any = field(**_NO_REPR)
    R: Any = field(**_NO_REPR)
    x0: Any = field(**_NO_REPR)
    c: Any = field(default=None, **_NO_REPR)
    q: Any = field(default=None, **_NO_REPR)
    r: Any = field(default=None, **_NO_REPR)
    QN: Any = field(default=None, **_NO_REPR)
    qN: Any = field(default=None, **_NO_REPR)
    N: int | None = None
    u_lb: Any = field(default=None, **_NO_REPR)
    u_ub: Any = field(default=None, **_NO_REPR)
    x_lb: Any = field(default=None, **_NO_REPR)
    x_ub: Any = field(default=None, **_NO_REPR)
    C: Any = field(default=None, **_NO_REPR)
    D: Any = field(default=None, **_NO_REPR)
    d: Any = field(default=None, **_NO_REPR)
    soft_x: Any = field(default=False, **_NO_REPR)
    soft_cd: Any = field(default=False, **_NO_REPR)
    cd_twins: Any = field(default=None, **_NO_REPR)
    rho: Any = field(default=1e4, **_NO_REPR)
    rho_quad: Any = field(default=0.0, **_NO_REPR)
    blocks: Sequence[int] | None = None
    const: float = 0.0
    x_ref: Any = field(default=None, **_NO_REPR)
    u_ref: Any = field(default=None, **_NO_REPR)

    # ---------------------------------------------------------------- normalisation
    def __post_init__(self) -> None:
        for name in ("A", "B", "Q", "R", "x0"):
            if getattr(self, name) is None:
                raise ValueError(f"{name}: required argument is missing")
        A = _float_array("A", self.A)
        B = _float_array("B", self.B)
        if A.ndim not in (2, 3) or A.shape[-1] != A.shape[-2]:
            raise ValueError(f"A: expected (nx, nx) or (N, nx, nx), got shape {A.shape}")
        nx = A.shape[-1]
        if B.ndim not in (2, 3) or B.shape[-2] != nx:
            raise ValueError(f"B: expected (nx, nu) or (N, nx, nu) with nx = {nx}, got {B.shape}")
        nu = B.shape[-1]
        if nx == 0 or nu == 0:
            raise ValueError(f"A, B: need nx >= 1 and nu >= 1, got nx={nx}, nu={nu}")

        # ---- horizon: from every input whose leading axis is unambiguously N
        cands: dict[str, int] = {}

        def cand(name: str, val: Any, stacked_ndim: int) -> None:
            if val is not None:
                a = np.asarray(val)
                if a.ndim == stacked_ndim:
                    cands[name] = int(a.shape[0])

        cand("A", A, 3), cand("B", B, 3), cand("c", self.c, 2), cand("R", self.R, 3)
        cand("r", self.r, 2), cand("u_lb", self.u_lb, 2), cand("u_ub", self.u_ub, 2)
        cand("C", self.C, 3), cand("D", self.D, 3), cand("d", self.d, 2)
        if self.N is not None:
            if isinstance(self.N, bool) or int(self.N) != self.N or int(self.N) < 1:
                raise ValueError(f"N: must be a positive integer, got {self.N!r}")
            N = int(self.N)
            for name, n in cands.items():
                if n != N:
                    raise ValueError(f"{name}: has {n} stages but N = {N}")
        elif cands:
            N = next(iter(cands.values()))
            for name, n in cands.items():
                if n != N:
                    first = next(iter(cands))
                    raise ValueError(f"{name}: has {n} stages but {first} has {N}")
        else:
            Qa = np.asarray(self.Q)
            if Qa.ndim == 3 and self.QN is not None:  # Q given for k < N only
                N = int(Qa.shape[0])
            else:
                raise ValueError(
                    "N: cannot infer the horizon from time-invariant inputs; pass N="
                )
        if N < 1:
            raise ValueError(f"N: must be >= 1, got {N}")
        self.N = N

        self.A = _stages("A", A, (nx, nx), N)
        self.B = _stages("B", B, (nx, nu), N)
        self.c = np.zeros((N, nx)) if self.c is None else _stages("c", self.c, (nx,), N)
        self.x0 = _float_array("x0", self.x0)
        if self.x0.shape != (nx,):
            raise ValueError(f"x0: expected shape ({nx},), got {self.x0.shape}")
        _check_finite("x0", self.x0)

        # ---- stage and terminal costs
        self.Q = self._terminal_stack("Q", self.Q, self.QN, "QN", (nx, nx), N, zero_default=False)
        self.Q = _check_sym_psd("Q", self.Q)
        self.q = self._terminal_stack("q", self.q, self.qN, "qN", (nx,), N, zero_default=True)
        self.QN = self.qN = None  # folded into Q[N], q[N] (so dataclasses.replace works)
        self.R = _check_sym_psd("R", _stages("R", self.R, (nu, nu), N))
        self.r = np.zeros((N, nu)) if self.r is None else _stages("r", self.r, (nu,), N)

        # ---- bounds
        self.u_lb = self._bound("u_lb", self.u_lb, (nu,), N, -1)
        self.u_ub = self._bound("u_ub", self.u_ub, (nu,), N, +1)
        self.x_lb = self._bound("x_lb", self.x_lb, (nx,), N, -1, allow_n1=True)
        self.x_ub = self._bound("x_ub", self.x_ub, (nx,), N, +1, allow_n1=True)
        for lo, hi in (("u_lb", "u_ub"), ("x_lb", "x_ub")):
            L, U = getattr(self, lo), getattr(self, hi)
            if L is not None and U is not None and np.any(L > U):
                idx = tuple(int(i) for i in np.argwhere(L > U)[0])
                raise ValueError(f"{lo}: exceeds {hi} at (stage, component) {idx}")

        # ---- general rows
        if self.C is None and self.D is None:
            if self.d is not None:
                raise ValueError("d: given without C or D")
            self.C = self.D = self.d = None
            nc = 0
        else:
            if self.d is None:
                raise ValueError("d: required when C or D is given")
            da = np.asarray(self.d, dtype=float)
            if da.ndim not in (1, 2):
                raise ValueError(f"d: expected (nc,) or (N, nc), got shape {da.shape}")
            nc = da.shape[-1]
            self.d = _stages("d", da, (nc,), N, allow_inf=True)
            if np.any(self.d == -np.inf):
                raise ValueError("d: -inf entries make the problem infeasible")
            self.C = np.zeros((N, nc, nx)) if self.C is None else _stages("C", self.C, (nc, nx), N)
            self.D = np.zeros((N, nc, nu)) if self.D is None else _stages("D", self.D, (nc, nu), N)

        # ---- soft constraints and penalties
        self.soft_x = self._mask("soft_x", self.soft_x, nx)
        self.soft_cd = self._mask("soft_cd", self.soft_cd, nc)
        self.cd_twins = _twins(self.cd_twins, self.C, self.D, self.soft_cd)
        self.rho = self._weights("rho", self.rho, nx + nc, strict=True)
        self.rho_quad = self._weights("rho_quad", self.rho_quad, nx + nc, strict=False)
        self.blocks = _normalize_blocks(self.blocks, N)
        try:
            self.const = float(self.const)
        except (TypeError, ValueError):
            raise ValueError(f"const: expected a float, got {self.const!r}") from None
        if not np.isfinite(self.const):
            raise ValueError(f"const: must be finite, got {self.const}")

    @staticmethod
    def _terminal_stack(name, val, term, term_name, tail, N, zero_default):
        if val is None:
            if not zero_default:
                raise ValueError(f"{name}: required argument is missing")
            val = np.zeros(tail)
        a = _float_array(name, val)
        if term is not None:
            t = _float_array(term_name, term)
            if t.shape != tail:
                raise ValueError(f"{term_name}: expected shape {tail}, got {t.shape}")
            _check_finite(term_name, t)
            if term_name == "QN":
                t = _check_sym_psd("QN", t)
        else:
            t = None
        if a.shape == tail:
            out = np.ascontiguousarray(np.broadcast_to(a, (N + 1,) + tail))
        elif a.shape == (N + 1,) + tail:
            out = a
        elif a.shape == (N,) + tail:
            if t is None and not zero_default:
                raise ValueError(f"{name}: given for k < N only ({N} stages): pass {term_name}=")
            out = np.concatenate([a, np.zeros((1,) + tail)])
        else:
            raise ValueError(
                f"{name}: expected shape {tail}, {(N,) + tail} or {(N + 1,) + tail}, got {a.shape}"
            )
        if t is not None:
            out[N] = t
        _check_finite(name, out)
        return out

    @staticmethod
    def _bound(name, val, tail, N, sign, allow_n1=False):
        if val is None:
            return None
        a = _float_array(name, val)
        if a.ndim == 0:
            a = np.full(tail, float(a))
        if allow_n1 and a.shape == (N + 1,) + tail:
            a = a[1:]
        a = _stages(name, a, tail, N, allow_inf=True)
        if np.any(a == -sign * np.inf):
            bad = "-inf" if sign > 0 else "+inf"
            raise ValueError(f"{name}: {bad} entries make the problem infeasible")
        if np.all(np.isinf(a)):
            return None
        return a

    @staticmethod
    def _mask(name, val, n):
        a = np.asarray(val)
        if a.ndim == 1 and a.shape != (n,) and a.dtype == bool and (a.size == 0 or a.all() or not a.any()):
            a = np.asarray(bool(a.size and a[0]))  # a uniform stored mask (dataclasses.replace, new nc)
        if a.ndim == 0:
            return np.full(n, bool(a))
        if a.shape != (n,):
            raise ValueError(f"{name}: expected a bool or a mask of shape ({n},), got {a.shape}")
        if a.dtype != bool:
            raise ValueError(f"{name}: mask must be boolean, got dtype {a.dtype}")
        return a.copy()

    @staticmethod
    def _weights(name, val, n, strict):
        a = _float_array(name, val)
        if a.ndim == 1 and a.shape != (n,) and a.size and np.all(a == a[0]):
            a = np.asarray(a[0])  # a uniform stored weight (dataclasses.replace with a new nc)
        if a.ndim == 0:
            a = np.full(n, float(a))
        if a.shape != (n,):
            raise ValueError(f"{name}: expected a scalar or shape ({n},) (= nx + nc), got {a.shape}")
        _check_finite(name, a)
        if np.any(a <= 0) if strict else np.any(a < 0):
            raise ValueError(f"{name}: must be {'> 0' if strict else '>= 0'}")
        return a

    # ---------------------------------------------------------------- properties
    @property
    def nx(self) -> int:
        """The state size."""
        return self.A.shape[-1]

    @property
    def nu(self) -> int:
        """The input size."""
        return self.B.shape[-1]

    @property
    def nc(self) -> int:
        """The number of general rows (0 without ``d``)."""
        return 0 if self.d is None else self.d.shape[-1]

    #: fields that, with the finite pattern of d, make a problem's layout (its values may change)
    LAYOUT = ("u_lb", "u_ub", "x_lb", "x_ub", "soft_x", "soft_cd", "cd_twins", "rho", "rho_quad")

    def same_layout(self, other: "LQData") -> bool:
        """Whether ``other`` has this problem's layout: sizes, move blocks, bounds, soft masks
        and weights, and which rows exist (the finite entries of d); A, B, Q, R, C, D, the
        row bounds' values and the parameters may differ (a time-varying sequence of one OCP)."""
        if (self.N, self.nx, self.nu, self.nc, self.blocks) != (other.N, other.nx, other.nu, other.nc, other.blocks):
            return False
        for name in self.LAYOUT:
            a, b = getattr(self, name), getattr(other, name)
            if a is not b and ((a is None) != (b is None) or (a is not None and not np.array_equal(a, b))):
                return False
        a, b = self.d, other.d
        return a is b or (a is not None and b is not None and np.array_equal(np.isfinite(a), np.isfinite(b)))

    def has_inequalities(self) -> bool:
        """True if any finite bound or any general row (hard or soft) is present."""
        if self.u_lb is not None or self.u_ub is not None:
            return True
        if self.x_lb is not None or self.x_ub is not None:
            return True
        return self.d is not None and bool(np.isfinite(self.d).any())

    def has_soft(self) -> bool:
        """True if at least one softened row exists (so the QP carries slacks)."""
        return _SoftLayout(self).ns > 0

    def compile(self, form: str = "sparse", *, dense_blocks: bool = False) -> ParametricQP:
        """Build the QP once (see :class:`ParametricQP`)."""
        return ParametricQP(self, form, dense_blocks=dense_blocks)

    def __repr__(self) -> str:
        extras = []
        if self.has_inequalities():
            extras.append("inequalities")
        if self.blocks is not None:
            extras.append(f"{len(self.blocks)} move blocks")
        if self.has_soft():
            extras.append("soft")
        return f"LQData(N={self.N}, nx={self.nx}, nu={self.nu}, nc={self.nc}{', ' if extras else ''}{', '.join(extras)})"

    # ---------------------------------------------------------------- evaluation
    def _check_traj(self, X, U):
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        if X.shape != (self.N + 1, self.nx):
            raise ValueError(f"X: expected shape {(self.N + 1, self.nx)}, got {X.shape}")
        if U.shape != (self.N, self.nu):
            raise ValueError(f"U: expected shape {(self.N, self.nu)}, got {U.shape}")
        return X, U

    def cost(self, X: np.ndarray, U: np.ndarray, *, penalty: bool = True) -> float:
        """The objective at a trajectory X (N+1, nx) (incl. x_0), U (N, nu), plus ``const``.

        With ``penalty`` (default), the soft-constraint penalty of the smallest feasible
        slacks (``s = max(0, violation)``) is added, which is what the QP minimises.
        X is not required to satisfy the dynamics.
        """
        X, U = self._check_traj(X, U)
        J = 0.5 * np.einsum("ki,kij,kj->", X, self.Q, X) + np.einsum("ki,ki->", self.q, X)
        J += 0.5 * np.einsum("ki,kij,kj->", U, self.R, U) + np.einsum("ki,ki->", self.r, U)
        J += self.const
        if penalty:
            sx, scd = self.min_slacks(X, U)
            for s, w, wq in ((sx, self.rho[: self.nx], self.rho_quad[: self.nx]),
                             (scd, self.rho[self.nx:], self.rho_quad[self.nx:])):
                if s is not None:
                    J += float(np.sum(s * w) + 0.5 * np.sum(s * s * wq))
        return float(J)

    def min_slacks(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Smallest feasible slacks: (N, nx) for x_1..x_N, (N, nc) for rows k = 0..N-1.

        Zero where a component/row is hard; None when no such constraints exist.
        """
        X, U = self._check_traj(X, U)
        sx = scd = None
        if (self.x_lb is not None or self.x_ub is not None) and self.soft_x.any():
            v = np.zeros((self.N, self.nx))
            if self.x_ub is not None:
                v = np.maximum(v, X[1:] - self.x_ub)
            if self.x_lb is not None:
                v = np.maximum(v, self.x_lb - X[1:])
            sx = np.where(self.soft_x, v, 0.0)
        if self.d is not None and self.soft_cd.any():
            g = np.einsum("kij,kj->ki", self.C, X[:-1]) + np.einsum("kij,kj->ki", self.D, U)
            with np.errstate(invalid="ignore"):
                v = np.where(np.isfinite(self.d), np.maximum(g - self.d, 0.0), 0.0)
            scd = np.where(self.soft_cd, v, 0.0)
        return sx, scd

    def violation(self, X: np.ndarray, U: np.ndarray) -> dict[str, float]:
        """Max constraint violations of a trajectory: dynamics, x0, inputs, states, rows."""
        X, U = self._check_traj(X, U)
        out = {
            "x0": float(np.max(np.abs(X[0] - self.x0))),
            "dynamics": float(np.max(np.abs(
                X[1:] - np.einsum("kij,kj->ki", self.A, X[:-1])
                - np.einsum("kij,kj->ki", self.B, U) - self.c))),
        }
        v = 0.0
        if self.u_lb is not None:
            v = max(v, float(np.max(self.u_lb - U)))
        if self.u_ub is not None:
            v = max(v, float(np.max(U - self.u_ub)))
        out["u"] = max(v, 0.0)
        v = 0.0
        if self.x_lb is not None:
            v = max(v, float(np.max(self.x_lb - X[1:])))
        if self.x_ub is not None:
            v = max(v, float(np.max(X[1:] - self.x_ub)))
        out["x"] = max(v, 0.0)
        v = 0.0
        if self.d is not None:
            g = np.einsum("kij,kj->ki", self.C, X[:-1]) + np.einsum("kij,kj->ki", self.D, U)
            fin = np.isfinite(self.d)
            if fin.any():
                v = max(v, float(np.max((g - np.where(fin, self.d, 0.0))[fin])))
        out["rows"] = max(v, 0.0)
        if self.blocks is not None:
            starts = np.cumsum((0,) + self.blocks[:-1])
            blk = np.repeat(np.arange(len(self.blocks)), self.blocks)
            out["blocks"] = float(np.max(np.abs(U - U[starts][blk])))
        return out

    def rollout(self, U: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """States X (N+1, nx) of the dynamics driven by U from x0 (default ``self.x0``)."""
        U = np.asarray(U, dtype=float)
        if U.shape != (self.N, self.nu):
            raise ValueError(f"U: expected shape {(self.N, self.nu)}, got {U.shape}")
        X = np.empty((self.N + 1, self.nx))
        X[0] = self.x0 if x0 is None else x0
        for k in range(self.N):
            X[k + 1] = self.A[k] @ X[k] + self.B[k] @ U[k] + self.c[k]
        return X

    def _with(self, **fields) -> "LQData":
        """A shallow copy with some already-normalised fields replaced (no re-validation)."""
        new = object.__new__(LQData)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(fields)
        return new


def tracking_lq(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Qf: np.ndarray | None,
                x0: np.ndarray, x_ref: np.ndarray | None = None, u_ref: np.ndarray | None = None,
                c: np.ndarray | None = None, *, half: bool = True, **constraints: Any) -> LQData:
    """LQ problem of tracking ``x_ref`` (N+1, nx) or (nx,), and ``u_ref`` (N, nu) or (nu,).

    Cost (``half=True``, the LQData convention, Q and R pass through unchanged)::

        sum_{k<N} 1/2 (x_k - xr_k)'Q_k(x_k - xr_k) + 1/2 (u_k - ur_k)'R_k(u_k - ur_k)
        + 1/2 (x_N - xr_N)'Qf(x_N - xr_N)

    ``half=False`` gives the thesis' eq. (5.2) without the 1/2 (Q, R, Qf doubled inside;
    same minimiser). Built as ``q_k = -Q_k xr_k``, ``r_k = -R_k ur_k`` with the dropped
    constant kept in ``const``, so ``cost()`` is the true tracking cost (including the
    fixed k = 0 state term). ``constraints`` are passed on to :class:`LQData` (``N``,
    bounds, ``C, D, d``, soft options, ``blocks``). None references mean zero.
    """
    s = 1.0 if half else 2.0
    for name in ("q", "r", "QN", "qN", "const"):
        if name in constraints:
            raise ValueError(f"{name}: not accepted by tracking_lq (it is built from the references)")
    if "N" not in constraints:
        if x_ref is not None and np.ndim(x_ref) == 2:
            constraints["N"] = int(np.shape(x_ref)[0]) - 1
        elif u_ref is not None and np.ndim(u_ref) == 2:
            constraints["N"] = int(np.shape(u_ref)[0])
    Qa = None if Q is None else s * _float_array("Q", Q)
    Ra = None if R is None else s * _float_array("R", R)
    Qfa = None if Qf is None else s * _float_array("Qf", Qf)
    try:
        lq = LQData(A=A, B=B, Q=Qa, R=Ra, QN=Qfa, x0=x0, c=c, **constraints)
    except ValueError as exc:
        msg = str(exc)
        if msg.startswith("QN:"):
            msg = "Qf:" + msg[3:]
        raise ValueError(msg) from None
    N, nx, nu = lq.N, lq.nx, lq.nu
    xr = np.zeros((N + 1, nx)) if x_ref is None else _stages("x_ref", x_ref, (nx,), N + 1)
    ur = np.zeros((N, nu)) if u_ref is None else _stages("u_ref", u_ref, (nu,), N)
    Qx = np.einsum("kij,kj->ki", lq.Q, xr)
    Ru = np.einsum("kij,kj->ki", lq.R, ur)
    const = 0.5 * float(np.einsum("ki,ki->", xr, Qx) + np.einsum("ki,ki->", ur, Ru))
    return lq._with(q=-Qx, r=-Ru, const=const, x_ref=xr, u_ref=ur)
