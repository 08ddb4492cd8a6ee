r"""Generic linear-quadratic optimal control problems (LQ OCPs) and their QP forms.

This module is part of the bottom layer (:mod:`solvers`): it knows nothing of quadrotors.

The problem
-----------
::

    min  sum_{k=0}^{N-1} [ 1/2 x_k'Q_k x_k + q_k'x_k + 1/2 u_k'R_k u_k + r_k'u_k ]
         + 1/2 x_N'Q_N x_N + q_N'x_N + const                 (+ soft-constraint penalties)
    s.t. x_{k+1} = A_k x_k + B_k u_k + c_k      k = 0..N-1,   x_0 = x0 (a parameter)
         u_lb_k <= u_k <= u_ub_k               k = 0..N-1   (optional, always hard)
         x_lb_k <= x_k <= x_ub_k               k = 1..N     (optional, hard or soft)
         C_k x_k + D_k u_k <= d_k              k = 0..N-1   (optional, hard or soft)
         u_k constant over move blocks         (optional)

Infinite bounds (and infinite entries of ``d``) mean "no constraint"; those rows are not
generated at all.

Soft constraints (exact penalty)
--------------------------------
A softened state component i gets ONE slack ``s_{k,i} >= 0`` per stage k = 1..N shared by
its two bounds (``x - s <= ub``, ``-x - s <= -lb``; only one side can be active), a
softened C/D row gets one slack per stage. The penalty added to the cost is
``rho * s + 1/2 rho_quad * s**2``. With ``rho`` strictly larger than the inf-norm of the
optimal multiplier of the corresponding hard constraint the penalty is *exact*: whenever
the hard problem is feasible, the soft problem has the same solution with ``s = 0``
(``rho_quad`` alone is never exact; it only regularises). There is no universal value:
the multipliers scale with Q and R and with the units of the constrained quantity, so
``rho`` is a parameter (default 1e4); a safe choice is 10x the largest multiplier of a
representative hard solve (the hard QP's ``z``/``z_box``). ``rho`` and ``rho_quad`` are
scalars or arrays of length ``nx + nc``: entries ``[0:nx]`` weight the state slacks,
``[nx:]`` the C/D-row slacks.

Move blocking
-------------
``blocks = [n_0, n_1, ...]`` (positive, summing to N): u is constant over each block of
``n_j`` consecutive stages. Both QP forms use the *reduced* block variables ``v_j`` (no
extra equality rows), so the variable count drops. :func:`blocks_for_control_horizon`
builds the thesis' control-horizon pattern (Nc free moves, the last held to the end).

QP forms (:class:`ParametricQP`, in qpsolvers' convention
``min 1/2 z'Pz + q'z  s.t.  Gz <= h, Az = b, lb <= z <= ub``)
-------------------------------------------------------------------------------------
* ``"sparse"``: ``z = [v_0, x_1, (v_1), x_2, ..., x_N, slacks]``: for every stage k the
  block input ``v_j`` is emitted when stage k starts block j (without blocking that is the
  interleaved ``[u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]``), then ``x_{k+1}``; x_0 is
  eliminated into ``b``. Slacks come last: first the state slacks (stage-major, k = 1..N,
  components ascending), then the C/D-row slacks (stage-major, k = 0..N-1). ``P`` is block
  diagonal, ``A z = b`` holds the dynamics, one block row of nx rows per stage:
  ``x_{k+1} - A_k x_k - B_k u_k = c_k`` (``+ A_0 x0`` on the right for k = 0). Input
  bounds, hard state bounds and ``s >= 0`` are ``lb``/``ub``; C/D rows (first, stage-major)
  and soft state-bound rows (then, stage-major, ub row before lb row) are in ``G, h``.
  All matrices are ``scipy.sparse.csc_matrix``.
* ``"condensed"``: ``z = [v, slacks]``, the states eliminated,
  ``x_k = Phi_k x0 + Gamma_k v + w_k`` (``w`` from c); P, G are dense ``numpy`` arrays;
  all state bounds are G rows (after the C/D rows, same order as above), input bounds and
  ``s >= 0`` are ``lb``/``ub``; no equality constraints. Memory is O(N^2 nx nu): meant
  for short horizons or move blocking (dense solvers: daqp, quadprog, ...).

Sign conventions for multipliers
--------------------------------
The costates returned by :func:`solve_riccati` are
``lambda_k = dV_k/dx_k = P_k x_k + p_k`` (k = 1..N), the multipliers of the Lagrangian
``L = J + sum_k lambda_{k+1}'(A_k x_k + B_k u_k + c_k - x_{k+1})``; they satisfy
``lambda_N = Q_N x_N + q_N``, ``lambda_k = Q_k x_k + q_k + A_k'lambda_{k+1}`` and
``R_k u_k + r_k + B_k'lambda_{k+1} = 0``. qpsolvers' convention is
``P z + q + A'y + G'z + z_box = 0``; with our rows ``x_{k+1} - A_k x_k - ... = b_k`` this gives
``y_k = -lambda_{k+1}``, i.e. ``lambda = -y.reshape(N, nx)``
(:meth:`ParametricQP.costates` / :meth:`ParametricQP.pack_duals` do the conversion).

Quick use::

    lq = tracking_lq(A, B, Q, R, Qf, x0, x_ref, u_ref, u_lb=-1, u_ub=1)
    qp = lq.compile("sparse")
    prob = qp.problem(x0=x_now, x_ref=window)      # same P/A/G objects every call
    sol = qpsolvers.solve_problem(prob, "clarabel")
    X, U = qp.unpack(sol.x)
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import qpsolvers
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.linalg.lapack import dpotrf, dpotrs, dtbtrs

__all__ = [
    "LQData",
    "ParametricQP",
    "tracking_lq",
    "solve_riccati",
    "RiccatiFactor",
    "riccati_factor",
    "dlqr",
    "blocks_for_control_horizon",
]

_SYM_TOL = 1e-9  # relative tolerance of the symmetry and PSD checks


# --------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------
def _float_array(name: str, val: Any) -> np.ndarray:
    try:
        a = np.array(val, dtype=float)  # always a copy: we never alias the caller's data
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be converted to a float array ({exc})") from None
    return a


def _check_finite(name: str, a: np.ndarray, allow_inf: bool = False) -> None:
    bad = np.isnan(a) if allow_inf else ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        what = "NaN" if allow_inf else "non-finite"
        raise ValueError(f"{name}: {what} entry {a[idx]!r} at index {idx}")


def _stages(name: str, val: Any, tail: tuple, n: int, allow_inf: bool = False) -> np.ndarray:
    """``val`` as an (n,) + tail stack: accepts the time-invariant ``tail`` shape or the stack."""
    a = _float_array(name, val)
    if a.shape == tail:
        a = np.ascontiguousarray(np.broadcast_to(a, (n,) + tail))
    elif a.shape != (n,) + tail:
        raise ValueError(
            f"{name}: expected shape {tail} (time-invariant) or {(n,) + tail} (one per stage), "
            f"got {a.shape}"
        )
    _check_finite(name, a, allow_inf)
    return a


def _check_sym_psd(name: str, M: np.ndarray, psd: bool = True) -> np.ndarray:
    """Check a stack (..., n, n) for symmetry (and PSD); return it exactly symmetrised."""
    if M.shape[-1] == 0:
        return M
    scale = max(1.0, float(np.max(np.abs(M))))
    asym = np.abs(M - np.swapaxes(M, -1, -2))
    if asym.max() > _SYM_TOL * scale:
        idx = tuple(int(i) for i in np.unravel_index(np.argmax(asym), asym.shape))
        raise ValueError(f"{name}: not symmetric (|M - M'| = {asym.max():.3g} at index {idx})")
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    if psd:
        uniq = M if M.ndim == 2 else M[_unique_stages(M)]
        lam = np.linalg.eigvalsh(uniq)
        if lam.min() < -_SYM_TOL * scale:
            raise ValueError(
                f"{name}: not positive semidefinite (smallest eigenvalue {lam.min():.3g})"
            )
    return M


def _unique_stages(M: np.ndarray) -> np.ndarray:
    """Indices of a representative set of stages (all stages unless they are all equal)."""
    if M.shape[0] > 1 and np.array_equal(M, np.broadcast_to(M[0], M.shape)):
        return np.array([0])
    return np.arange(M.shape[0])


def _normalize_blocks(blocks: Sequence[int] | None, N: int) -> tuple[int, ...] | None:
    if blocks is None:
        return None
    try:
        b = tuple(int(n) for n in blocks)
    except (TypeError, ValueError):
        raise ValueError(f"blocks: expected a sequence of positive ints, got {blocks!r}") from None
    if any(n <= 0 for n in b) or any(float(n) != float(m) for n, m in zip(b, blocks)):
        raise ValueError(f"blocks: block lengths must be positive integers, got {list(blocks)}")
    if sum(b) != N:
        raise ValueError(f"blocks: lengths must sum to N = {N}, they sum to {sum(b)}")
    if all(n == 1 for n in b):
        return None  # trivial blocking
    return b


def blocks_for_control_horizon(N: int, Nc: int) -> list[int]:
    """Move blocks of a control horizon: Nc - 1 free single moves, the last held to N.

    ``blocks_for_control_horizon(900, 120) == [1] * 119 + [781]`` (thesis chapter 5).
    """
    N, Nc = int(N), int(Nc)
    if N < 1:
        raise ValueError(f"N: must be >= 1, got {N}")
    if not 1 <= Nc <= N:
        raise ValueError(f"Nc: control horizon must satisfy 1 <= Nc <= N = {N}, got {Nc}")
    return [1] * (Nc - 1) + [N - Nc + 1]


# --------------------------------------------------------------------------------------
# problem data
# --------------------------------------------------------------------------------------
_NO_REPR = dict(repr=False)


@dataclass(kw_only=True, eq=False)
class LQData:
    """A time-varying affine LQ optimal control problem (see the module docstring).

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
        return self.A.shape[-1]

    @property
    def nu(self) -> int:
        return self.B.shape[-1]

    @property
    def nc(self) -> int:
        return 0 if self.d is None else self.d.shape[-1]

    #: fields that, with the finite pattern of d, make a problem's layout (its values may change)
    LAYOUT = ("u_lb", "u_ub", "x_lb", "x_ub", "soft_x", "soft_cd", "rho", "rho_quad")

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

    def compile(self, form: str = "sparse", *, dense_blocks: bool = False) -> "ParametricQP":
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

    def cost(self, X, U, *, penalty: bool = True) -> float:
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

    def min_slacks(self, X, U) -> tuple[np.ndarray | None, np.ndarray | None]:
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

    def violation(self, X, U) -> dict[str, float]:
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

    def rollout(self, U, x0=None) -> np.ndarray:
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


def tracking_lq(A, B, Q, R, Qf, x0, x_ref=None, u_ref=None, c=None, *, half: bool = True,
                **constraints) -> LQData:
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


# --------------------------------------------------------------------------------------
# QP assembly helpers
# --------------------------------------------------------------------------------------
class _SoftLayout:
    """Which rows get slacks, in slack order: state slacks (k = 1..N), then C/D-row slacks."""

    def __init__(self, lq: LQData):
        N, nx = lq.N, lq.nx
        fin = np.zeros((N, nx), dtype=bool)
        if lq.x_lb is not None:
            fin |= np.isfinite(lq.x_lb)
        if lq.x_ub is not None:
            fin |= np.isfinite(lq.x_ub)
        mx = fin & lq.soft_x[None, :]
        self.x_k, self.x_i = np.nonzero(mx)  # stage index 0..N-1 means x_{k+1}
        if lq.d is not None:
            mc = np.isfinite(lq.d) & lq.soft_cd[None, :]
        else:
            mc = np.zeros((N, 0), dtype=bool)
        self.cd_k, self.cd_i = np.nonzero(mc)
        self.nsx = len(self.x_k)
        self.ns = self.nsx + len(self.cd_k)
        # slack index of (k, i) or -1
        self.x_map = np.full((N, nx), -1)
        self.x_map[self.x_k, self.x_i] = np.arange(self.nsx)
        self.cd_map = np.full(mc.shape, -1)
        self.cd_map[self.cd_k, self.cd_i] = self.nsx + np.arange(len(self.cd_k))
        self.rho = np.concatenate([lq.rho[self.x_i], lq.rho[nx + self.cd_i]])
        self.rho_quad = np.concatenate([lq.rho_quad[self.x_i], lq.rho_quad[nx + self.cd_i]])

    def pack(self, sx, scd) -> np.ndarray:
        s = np.zeros(self.ns)
        if self.nsx:
            s[: self.nsx] = sx[self.x_k, self.x_i]
        if self.ns > self.nsx:
            s[self.nsx:] = scd[self.cd_k, self.cd_i]
        return s


class _Assembly:
    """A sparse matrix with a fixed pattern whose values are gathered from named arrays.

    Entries are added as (rows, cols, source, flat indices, scale); a source of None means
    constant values (``scale``). Duplicated (row, col) pairs are summed. ``refresh`` writes
    new values into the SAME csc_matrix object (data array updated in place).
    """

    def __init__(self, shape):
        self.shape = shape
        self.parts: list[tuple] = []

    def add(self, rows, cols, src=None, flat=None, scale=1.0):
        rows = np.asarray(rows, dtype=np.int64).ravel()
        cols = np.asarray(cols, dtype=np.int64).ravel()
        if rows.size:
            if flat is not None:
                flat = np.asarray(flat, dtype=np.int64).ravel()
            self.parts.append((rows, cols, src, flat, scale))

    def sources(self) -> set:
        return {p[2] for p in self.parts if p[2] is not None}

    def values(self, arrays: dict) -> np.ndarray:
        out = [
            (scale * arrays[src].ravel()[flat]) if src is not None
            else np.broadcast_to(np.asarray(scale, dtype=float), rows.shape)
            for rows, cols, src, flat, scale in self.parts
        ]
        return np.concatenate(out) if out else np.zeros(0)

    def build(self, arrays: dict) -> sp.csc_matrix:
        if self.parts:
            rows = np.concatenate([p[0] for p in self.parts])
            cols = np.concatenate([p[1] for p in self.parts])
        else:
            rows = cols = np.zeros(0, dtype=np.int64)
        M = self._structure(rows, cols, self.values(arrays))
        keys = np.repeat(np.arange(self.shape[1], dtype=np.int64), np.diff(M.indptr)) * self.shape[0] + M.indices
        self._target = np.searchsorted(keys, cols * self.shape[0] + rows)
        self._nnz = M.nnz
        self._rows, self._cols = rows, cols
        return M

    def _structure(self, rows, cols, vals) -> sp.csc_matrix:
        M = sp.csc_matrix((vals, (rows, cols)), shape=self.shape)  # keeps explicit zeros
        M.sum_duplicates()
        M.sort_indices()
        return M

    def refresh(self, M: sp.csc_matrix, arrays: dict) -> None:
        vals = self.values(arrays)
        data = np.bincount(self._target, weights=vals, minlength=self._nnz)
        if M.nnz == self._nnz and M.data.shape == data.shape:
            M.data[:] = data
        else:  # someone pruned the pattern (eliminate_zeros...): restore it on the same object
            fresh = self._structure(self._rows, self._cols, vals)
            M.data, M.indices, M.indptr = fresh.data, fresh.indices, fresh.indptr


def _param(name: str, val, tail: tuple, n: int) -> np.ndarray:
    """Cheap per-call parameter normalisation (shape only)."""
    a = np.asarray(val, dtype=float)
    if a.shape == (n,) + tail:
        return a
    if a.shape == tail:
        return np.broadcast_to(a, (n,) + tail)
    raise ValueError(f"{name}: expected shape {tail} or {(n,) + tail}, got {a.shape}")


def _param_q(lq: LQData, q) -> np.ndarray:
    N, nx = lq.N, lq.nx
    a = np.asarray(q, dtype=float)
    if a.shape == (N, nx):
        return np.concatenate([a, np.zeros((1, nx))])
    return _param("q", a, (nx,), N + 1)


# --------------------------------------------------------------------------------------
# the parametric QP
# --------------------------------------------------------------------------------------
class ParametricQP:
    """The LQ problem as a :class:`qpsolvers.Problem` whose matrices are built once.

    ``problem(x0=, q=, r=, c=, x_ref=, u_ref=)`` returns a new ``qpsolvers.Problem`` per
    call holding the SAME ``P``, ``A`` and ``G`` matrix objects every time; only the
    vectors (``q``, ``b``, ``h``) are recomputed, through precomputed affine maps (a few
    mat-vecs). Unchanged vectors (``lb``, ``ub``, and ``q`` when neither q/r/x_ref/u_ref is
    given) are cached arrays shared between calls: backends must not modify them.

    Parameters not passed take the values stored in ``self.lq`` (not those of the previous
    call). ``unpack`` remembers the ``x0`` and ``c`` of the last ``problem()`` call.

    ``update_matrices`` changes A_k, B_k, Q_k, R_k, C_k, D_k (and the stored c, q, r) in
    place. With ``dense_blocks=False`` (default) the sparse pattern is the union over k of
    the nonzeros of each given matrix (smallest KKT systems); new values must stay inside
    it (else ValueError). With ``dense_blocks=True`` every entry of every block is stored
    (explicit zeros) so any values may change (use it for linear time-varying MPC).
    What may never change: N, nx, nu, nc, blocks, which bounds are finite, soft masks,
    rho/rho_quad (build a new ParametricQP for those).

    With soft constraints and ``rho_quad = 0`` the slack block of P is zero (P is only
    PSD): solvers that need P > 0 (quadprog; ecos through qpsolvers) then refuse the
    problem; use ``rho_quad > 0`` for them.

    Attributes: ``form``, ``lq``, ``n_vars``, ``n_eq``, ``n_ineq`` (rows of G), ``n_slack``,
    ``P``, ``A`` (equality matrix or None), ``G`` (or None), ``u_index`` (n_blocks, nu)
    positions of the (block) inputs in z, ``x_index`` (N, nx) positions of x_1..x_N (sparse
    form only, else None), ``slack_index``, ``g_blocks`` (sparse form: the row counts of
    G's three stage-major blocks: C/D rows, soft upper state rows, soft lower state rows),
    ``g_stage`` (sparse form: for each G row the stage k of the (x_k, u_k) it constrains, for
    a soft state row on x_{k+1} the k whose dynamics define x_{k+1}) and ``g_state_row``
    (which G rows are soft state rows).
    """

    def __init__(self, lq: LQData, form: str = "sparse", *, dense_blocks: bool = False):
        if not isinstance(lq, LQData):
            raise ValueError(f"lq: expected an LQData, got {type(lq).__name__}")
        if form not in ("sparse", "condensed"):
            raise ValueError(f"form: expected 'sparse' or 'condensed', got {form!r}")
        self.form = form
        self.lq = lq
        self.dense_blocks = bool(dense_blocks)
        N, nx, nu = lq.N, lq.nx, lq.nu
        blocks = lq.blocks or (1,) * N
        self.n_blocks = len(blocks)
        self.block_starts = np.cumsum((0,) + tuple(blocks[:-1]))
        self.block_of_stage = np.repeat(np.arange(self.n_blocks), blocks)
        self._is_start = np.zeros(N, dtype=bool)
        self._is_start[self.block_starts] = True
        self._soft = _SoftLayout(lq)
        self.n_slack = self._soft.ns
        nb = self.n_blocks
        if form == "sparse":
            nz = nb * nu + N * nx
            self.u_index = np.empty((nb, nu), dtype=np.int64)
            self.x_index = np.empty((N, nx), dtype=np.int64)
            p = 0
            for k in range(N):
                if self._is_start[k]:
                    self.u_index[self.block_of_stage[k]] = np.arange(p, p + nu)
                    p += nu
                self.x_index[k] = np.arange(p, p + nx)
                p += nx
        else:
            nz = nb * nu
            self.u_index = np.arange(nb * nu).reshape(nb, nu)
            self.x_index = None
        self.slack_index = np.arange(nz, nz + self.n_slack)
        self.n_vars = nz + self.n_slack
        self._last_x0 = lq.x0
        self._last_c = lq.c
        if form == "sparse":
            self._build_sparse()
        else:
            self._build_condensed(first=True)

    # ---------------------------------------------------------------- helpers
    def _block_sum(self, a: np.ndarray) -> np.ndarray:
        """Sum a per-stage (N, ...) array over each move block -> (n_blocks, ...)."""
        if self.n_blocks == self.lq.N:
            return a
        return np.add.reduceat(a, self.block_starts, axis=0)

    def _blocked_bounds(self):
        lq, nb, nu = self.lq, self.n_blocks, self.lq.nu
        lo = np.full((nb, nu), -np.inf)
        hi = np.full((nb, nu), np.inf)
        if lq.u_lb is not None:
            np.maximum.at(lo, self.block_of_stage, lq.u_lb)
        if lq.u_ub is not None:
            np.minimum.at(hi, self.block_of_stage, lq.u_ub)
        return lo, hi

    def _pattern(self, name: str, arr: np.ndarray, skip_first: bool = False) -> np.ndarray:
        """Union pattern over stages (over k >= 1 if skip_first) of a stacked matrix."""
        if self.dense_blocks:
            return np.ones(arr.shape[1:], dtype=bool)
        sub = arr[1:] if skip_first else arr
        if sub.shape[0] == 0:
            return np.zeros(arr.shape[1:], dtype=bool)
        return np.any(sub != 0, axis=0)

    def _arrays(self, lq: LQData) -> dict:
        return {"A": lq.A, "B": lq.B, "Q": lq.Q, "R": lq.R, "C": lq.C, "D": lq.D}

    # ---------------------------------------------------------------- sparse build
    def _build_sparse(self) -> None:
        lq, N, nx, nu = self.lq, self.lq.N, self.lq.nx, self.lq.nu
        nz, soft = self.n_vars, self._soft
        ks = np.arange(N)
        ublk = self.u_index[self.block_of_stage]  # (N, nu) positions of u_k
        self._patterns: dict[str, tuple[np.ndarray, int]] = {}  # name -> (pattern, first k used)

        # ---- P
        Pa = _Assembly((nz, nz))
        pat = self._pattern("Q", lq.Q[1:])
        self._patterns["Q"] = (pat, 1)
        ii, jj = np.nonzero(pat)
        kk = ks[:, None] + 1  # Q_1..Q_N at x_index[0..N-1]
        Pa.add(self.x_index[:, ii], self.x_index[:, jj], "Q", kk * nx * nx + ii * nx + jj)
        pat = self._pattern("R", lq.R)
        self._patterns["R"] = (pat, 0)
        ii, jj = np.nonzero(pat)
        Pa.add(ublk[:, ii], ublk[:, jj], "R", ks[:, None] * nu * nu + ii * nu + jj)
        qd = soft.rho_quad > 0
        Pa.add(self.slack_index[qd], self.slack_index[qd], None, None, soft.rho_quad[qd])
        self._Pa = Pa
        arrays = self._arrays(lq)
        self.P = Pa.build(arrays)

        # ---- equality constraints (dynamics)
        Aa = _Assembly((N * nx, nz))
        rows = np.arange(N * nx).reshape(N, nx)
        Aa.add(rows, self.x_index, None, None, 1.0)
        pat = self._pattern("A", lq.A, skip_first=True)
        self._patterns["A"] = (pat, 1)
        ii, jj = np.nonzero(pat)
        k1 = ks[1:, None]
        Aa.add(rows[1:][:, ii], self.x_index[:-1][:, jj], "A", k1 * nx * nx + ii * nx + jj, -1.0)
        pat = self._pattern("B", lq.B)
        self._patterns["B"] = (pat, 0)
        ii, jj = np.nonzero(pat)
        Aa.add(rows[:, ii], ublk[:, jj], "B", ks[:, None] * nx * nu + ii * nu + jj, -1.0)
        self._Aa = Aa
        self.A = Aa.build(arrays)
        self.n_eq = N * nx

        # ---- inequality rows: C/D rows (stage-major), then soft state rows
        Ga_rows = 0
        parts = []
        h_base = []
        g_stage: list[np.ndarray] = []
        self._h0_rows = np.zeros(0, dtype=np.int64)
        self._h0_sel = np.zeros(0, dtype=np.int64)
        if lq.d is not None:
            nc = lq.nc
            fin = np.isfinite(lq.d)
            rowmap = np.full((N, nc), -1)
            rowmap[fin] = np.arange(int(fin.sum()))
            Ga_rows = int(fin.sum())
            h_base.append(lq.d[fin])
            patC = self._pattern("C", lq.C, skip_first=True)
            patD = self._pattern("D", lq.D)
            self._patterns["C"] = (patC, 1)
            self._patterns["D"] = (patD, 0)
            ci, cj = np.nonzero(patC)
            kk = np.broadcast_to(ks[1:, None], (N - 1, ci.size))
            r = rowmap[1:][:, ci]
            ok = r >= 0
            parts.append((r[ok], self.x_index[:-1][:, cj][ok], "C",
                          (kk * nc * nx + ci * nx + cj)[ok], 1.0))
            di, dj = np.nonzero(patD)
            kk = np.broadcast_to(ks[:, None], (N, di.size))
            r = rowmap[:, di]
            ok = r >= 0
            parts.append((r[ok], ublk[:, dj][ok], "D", (kk * nc * nu + di * nu + dj)[ok], 1.0))
            sm = soft.cd_map[fin]  # slack per row (in row order) or -1
            rr = np.arange(Ga_rows)[sm >= 0]
            parts.append((rr, self.slack_index[sm[sm >= 0]], None, None, -1.0))
            self._h0_rows = rowmap[0][fin[0]]
            self._h0_sel = np.nonzero(fin[0])[0]
            g_stage.append(np.nonzero(fin)[0])
        self.g_blocks = [Ga_rows]  # row counts: C/D rows, soft upper rows, soft lower rows
        n_cd = Ga_rows
        # soft state rows
        hard_lb = np.full((N, nx), -np.inf) if lq.x_lb is None else lq.x_lb.copy()
        hard_ub = np.full((N, nx), np.inf) if lq.x_ub is None else lq.x_ub.copy()
        for sign, bnd in ((1.0, lq.x_ub), (-1.0, lq.x_lb)):
            if bnd is None or soft.nsx == 0:
                self.g_blocks.append(0)
                continue
            b = bnd[soft.x_k, soft.x_i]
            ok = np.isfinite(b)
            n = int(ok.sum())
            rr = Ga_rows + np.arange(n)
            parts.append((rr, self.x_index[soft.x_k[ok], soft.x_i[ok]], None, None, sign))
            parts.append((rr, self.slack_index[np.nonzero(ok)[0]], None, None, -1.0))
            h_base.append(sign * b[ok])
            Ga_rows += n
            self.g_blocks.append(n)
            g_stage.append(soft.x_k[ok])
        if soft.nsx:
            hard_lb[soft.x_k, soft.x_i] = -np.inf
            hard_ub[soft.x_k, soft.x_i] = np.inf
        self.n_ineq = Ga_rows
        self.g_stage = np.concatenate(g_stage).astype(np.int64) if g_stage else np.zeros(0, np.int64)
        self.g_state_row = np.arange(Ga_rows) >= n_cd
        if Ga_rows:
            Ga = _Assembly((Ga_rows, nz))
            for p in parts:
                Ga.add(*p)
            self._Ga = Ga
            self.G = Ga.build(arrays)
            self._h_base = np.concatenate(h_base)
        else:
            self._Ga = None
            self.G = None
            self._h_base = None

        # ---- simple bounds
        lb = np.full(nz, -np.inf)
        ub = np.full(nz, np.inf)
        lo, hi = self._blocked_bounds()
        lb[self.u_index] = lo
        ub[self.u_index] = hi
        lb[self.x_index] = hard_lb
        ub[self.x_index] = hard_ub
        lb[self.slack_index] = 0.0
        if np.all(np.isinf(lb)) and np.all(np.isinf(ub)):
            self._lb = self._ub = None
        else:
            self._lb, self._ub = lb, ub
        self._refresh_sparse_vectors()

    def _refresh_sparse_vectors(self) -> None:
        lq = self.lq
        self._qvec = self._sparse_q(lq.q, lq.r)
        self._A0 = lq.A[0]
        self._C0 = lq.C[0][self._h0_sel] if self._h0_sel.size else None

    def _sparse_q(self, q, r) -> np.ndarray:
        out = np.zeros(self.n_vars)
        out[self.x_index] = q[1:]
        out[self.u_index] = self._block_sum(r)
        out[self.slack_index] = self._soft.rho
        return out

    # ---------------------------------------------------------------- condensed build
    def _build_condensed(self, first: bool) -> None:
        lq, N, nx, nu = self.lq, self.lq.N, self.lq.nx, self.lq.nu
        nb, ns, soft = self.n_blocks, self.n_slack, self._soft
        nv = nb * nu
        A, B = lq.A, lq.B
        # Phi[k] = d x_k / d x0,  Gv[k] = d x_k / d v   (k = 0..N)
        Phi = np.empty((N + 1, nx, nx))
        Phi[0] = np.eye(nx)
        Gv = np.zeros((N + 1, nx, nv))
        for k in range(N):
            Phi[k + 1] = A[k] @ Phi[k]
            m = (self.block_of_stage[k] + 1) * nu  # columns that can be nonzero
            Gv[k + 1, :, :m] = A[k] @ Gv[k, :, :m]
            j = self.block_of_stage[k]
            Gv[k + 1, :, j * nu:(j + 1) * nu] += B[k]
        self._Phi, self._Gv = Phi, Gv
        Gv2 = Gv[1:].reshape(N * nx, nv)
        QG = np.einsum("kij,kjm->kim", lq.Q[1:], Gv[1:]).reshape(N * nx, nv)
        QPhi = np.einsum("kij,kjm->kim", lq.Q[1:], Phi[1:]).reshape(N * nx, nx)
        Pvv = Gv2.T @ QG
        Rb = self._block_sum(lq.R)
        for j in range(nb):
            Pvv[j * nu:(j + 1) * nu, j * nu:(j + 1) * nu] += Rb[j]
        Pvv = 0.5 * (Pvv + Pvv.T)
        P = np.zeros((self.n_vars, self.n_vars))
        P[:nv, :nv] = Pvv
        P[nv:, nv:] = np.diag(soft.rho_quad)
        self._Gv2T = np.ascontiguousarray(Gv2.T)
        self._Fx0 = Gv2.T @ QPhi  # d q_v / d x0

        # ---- inequality rows: C/D rows, then all state-bound rows; h = h_base - Hx0 @ x0
        # each row: a'x_k + e'v - s <= e_r, stored as (k, a, direct v-row, slack, rhs)
        rowsG, rowsH, rhs, rowk, rowa = [], [], [], [], []
        if lq.d is not None:
            for k in range(N):
                fin = np.nonzero(np.isfinite(lq.d[k]))[0]
                if not fin.size:
                    continue
                Ck = lq.C[k][fin]
                g = Ck @ Gv[k]
                j = self.block_of_stage[k]
                g[:, j * nu:(j + 1) * nu] += lq.D[k][fin]
                gs = np.zeros((fin.size, ns))
                sm = soft.cd_map[k, fin]
                gs[np.nonzero(sm >= 0)[0], sm[sm >= 0]] = -1.0
                rowsG.append(np.hstack([g, gs]))
                rowsH.append(Ck @ Phi[k])
                rhs.append(lq.d[k][fin])
                rowk.append(np.full(fin.size, k))
                rowa.append(Ck)
        for k in range(1, N + 1):
            for sign, bnd in ((1.0, lq.x_ub), (-1.0, lq.x_lb)):
                if bnd is None:
                    continue
                fin = np.nonzero(np.isfinite(bnd[k - 1]))[0]
                if not fin.size:
                    continue
                gs = np.zeros((fin.size, ns))
                sm = soft.x_map[k - 1, fin]
                gs[np.nonzero(sm >= 0)[0], sm[sm >= 0]] = -1.0
                rowsG.append(np.hstack([sign * Gv[k][fin], gs]))
                rowsH.append(sign * Phi[k][fin])
                rhs.append(sign * bnd[k - 1][fin])
                rowk.append(np.full(fin.size, k))
                a = np.zeros((fin.size, nx))
                a[np.arange(fin.size), fin] = sign
                rowa.append(a)
        if rowsG:
            G = np.vstack(rowsG)
            self._Hx0 = np.vstack(rowsH)
            self._h_rhs = np.concatenate(rhs)
            self._h_k = np.concatenate(rowk)
            self._h_a = np.vstack(rowa)
        else:
            G = None
            self._Hx0 = self._h_rhs = self._h_k = self._h_a = None
        self.n_eq = 0
        self.n_ineq = 0 if G is None else G.shape[0]

        lo, hi = self._blocked_bounds()
        lb = np.concatenate([lo.ravel(), np.zeros(ns)])
        ub = np.concatenate([hi.ravel(), np.full(ns, np.inf)])
        if first:
            self.P, self.G, self.A = P, G, None
            if np.all(np.isinf(lb)) and np.all(np.isinf(ub)):
                self._lb = self._ub = None
            else:
                self._lb, self._ub = lb, ub
        else:  # same objects, new values
            self.P[...] = P
            if G is not None:
                self.G[...] = G
        self._refresh_condensed_vectors()

    def _free_traj(self, c) -> np.ndarray:
        """States (N+1, nx) from x0 = 0 and v = 0 driven by c alone."""
        lq = self.lq
        s = np.zeros((lq.N + 1, lq.nx))
        A = lq.A
        for k in range(lq.N):
            s[k + 1] = A[k] @ s[k] + c[k]
        return s

    def _cond_q_base(self, q, r, sc) -> np.ndarray:
        lq = self.lq
        w = np.einsum("kij,kj->ki", lq.Q[1:], sc[1:]) + q[1:]
        qv = self._Gv2T @ w.ravel() + self._block_sum(r).ravel()
        return np.concatenate([qv, self._soft.rho])

    def _cond_h_base(self, sc):
        if self._h_rhs is None:
            return None
        return self._h_rhs - np.einsum("ij,ij->i", self._h_a, sc[self._h_k])

    def _refresh_condensed_vectors(self) -> None:
        lq = self.lq
        self._sc = self._free_traj(lq.c)
        self._qbase = self._cond_q_base(lq.q, lq.r, self._sc)
        self._hbase = self._cond_h_base(self._sc)
        nv = self.n_blocks * lq.nu
        self._Fx0_full = np.vstack([self._Fx0, np.zeros((self.n_slack, lq.nx))]) \
            if self.n_slack else self._Fx0
        assert self._Fx0_full.shape == (nv + self.n_slack, lq.nx)

    # ---------------------------------------------------------------- parameters
    def _resolve(self, x0, q, r, c, x_ref, u_ref):
        lq = self.lq
        if x_ref is not None:
            if q is not None:
                raise ValueError("x_ref: give either q or x_ref, not both")
            xr = _param("x_ref", x_ref, (lq.nx,), lq.N + 1)
            q = -np.matmul(lq.Q, xr[..., None])[..., 0]  # (einsum is 2x slower here)
        elif q is not None:
            q = _param_q(lq, q)
        if u_ref is not None:
            if r is not None:
                raise ValueError("u_ref: give either r or u_ref, not both")
            ur = _param("u_ref", u_ref, (lq.nu,), lq.N)
            r = -np.matmul(lq.R, ur[..., None])[..., 0]
        elif r is not None:
            r = _param("r", r, (lq.nu,), lq.N)
        if x0 is None:
            x0 = lq.x0
        else:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (lq.nx,):
                raise ValueError(f"x0: expected shape ({lq.nx},), got {x0.shape}")
        if c is not None:
            c = _param("c", c, (lq.nx,), lq.N)
        return x0, q, r, c

    def problem(self, x0=None, q=None, r=None, c=None, x_ref=None, u_ref=None) -> qpsolvers.Problem:
        """The QP for these parameter values (None: the value stored in ``self.lq``).

        ``x0`` (nx,); ``q`` (N+1, nx) / (N, nx) / (nx,); ``r`` (N, nu) / (nu,);
        ``c`` (N, nx) / (nx,); ``x_ref`` (N+1, nx) / (nx,) replaces q by ``-Q_k x_ref_k``;
        ``u_ref`` (N, nu) / (nu,) replaces r by ``-R_k u_ref_k``.
        """
        x0, q, r, c = self._resolve(x0, q, r, c, x_ref, u_ref)
        lq = self.lq
        self._last_x0 = x0
        self._last_c = lq.c if c is None else c
        if self.form == "sparse":
            if q is None and r is None:
                qv = self._qvec
            else:
                qv = self._sparse_q(lq.q if q is None else q, lq.r if r is None else r)
            b = (lq.c if c is None else c).ravel().copy()
            b[: lq.nx] += self._A0 @ x0
            h = self._h_base
            if self._C0 is not None:
                h = h.copy()
                h[self._h0_rows] -= self._C0 @ x0
            return qpsolvers.Problem(self.P, qv, self.G, h, self.A, b, self._lb, self._ub)
        # condensed
        if c is None:
            sc, hb = self._sc, self._hbase
        else:
            sc = self._free_traj(c)
            hb = self._cond_h_base(sc)
        if q is None and r is None and c is None:
            qb = self._qbase
        else:
            qb = self._cond_q_base(lq.q if q is None else q, lq.r if r is None else r, sc)
        qv = qb + self._Fx0_full @ x0
        h = None if hb is None else hb - self._Hx0 @ x0
        return qpsolvers.Problem(self.P, qv, self.G, h, None, None, self._lb, self._ub)

    def objective_offset(self, x0=None, q=None, r=None, c=None, x_ref=None, u_ref=None) -> float:
        """Constant with ``lq.cost(X, U) == 1/2 z'Pz + q'z + offset`` for the same parameters.

        With x_ref / u_ref the tracking constant is recomputed from the given references
        (the stored ``lq.x_ref`` / ``lq.u_ref`` for the one not given; None counts as zero),
        otherwise ``lq.const`` is used.
        """
        x0, qq, rr, cc = self._resolve(x0, q, r, c, x_ref, u_ref)
        lq = self.lq
        q_ = lq.q if qq is None else qq
        if x_ref is None and u_ref is None:
            const = lq.const
        else:
            xr = x_ref if x_ref is not None else lq.x_ref
            ur = u_ref if u_ref is not None else lq.u_ref
            const = 0.0
            if xr is not None:
                xr = _param("x_ref", xr, (lq.nx,), lq.N + 1)
                const += 0.5 * float(np.einsum("ki,kij,kj->", xr, lq.Q, xr))
            if ur is not None:
                ur = _param("u_ref", ur, (lq.nu,), lq.N)
                const += 0.5 * float(np.einsum("ki,kij,kj->", ur, lq.R, ur))
        off = const + 0.5 * x0 @ lq.Q[0] @ x0 + q_[0] @ x0
        if self.form == "condensed":
            sc = self._free_traj(lq.c if cc is None else cc)
            s = sc + np.einsum("kij,j->ki", self._Phi, x0)
            off += 0.5 * float(np.einsum("ki,kij,kj->", s[1:], lq.Q[1:], s[1:]))
            off += float(np.einsum("ki,ki->", q_[1:], s[1:]))
        return float(off)

    # ---------------------------------------------------------------- matrices
    def update_matrices(self, A=None, B=None, Q=None, R=None, C=None, D=None, *,
                        c=None, q=None, r=None, d=None, x0=None) -> None:
        """Replace stage matrices (and the stored c, q, r, x0 and the rows' bounds d)
        keeping the matrix objects.

        Shapes as in :class:`LQData` (time-invariant or stacked). ``self.lq`` is replaced
        by an updated copy (the caller's LQData is never modified). Sparse form: the values
        are written into the existing ``P.data``/``A.data``/``G.data`` (same pattern); new
        nonzeros outside the stored pattern raise ValueError (compile with
        ``dense_blocks=True`` to allow any values). Condensed form: Phi, Gamma, P, G are
        recomputed and written into the existing arrays. ``d`` must keep its pattern of
        finite entries (which rows exist); its values may change (a relinearised row).
        """
        lq = self.lq
        N, nx, nu, nc = lq.N, lq.nx, lq.nu, lq.nc
        new: dict[str, np.ndarray] = {}
        if x0 is not None:
            x0a = _float_array("x0", x0)
            if x0a.shape != (nx,):
                raise ValueError(f"x0: expected shape ({nx},), got {x0a.shape}")
            _check_finite("x0", x0a)
            new["x0"] = x0a
        if d is not None:
            if lq.d is None:
                raise ValueError("d: the problem was compiled without general rows (C, D, d)")
            da = _stages("d", d, (nc,), N, allow_inf=True)
            if not np.array_equal(np.isfinite(da), np.isfinite(lq.d)):
                raise ValueError("d: which entries are finite (which rows exist) may not change; "
                                 "compile a new ParametricQP for another row set")
            new["d"] = da
        if A is not None:
            new["A"] = _stages("A", A, (nx, nx), N)
        if B is not None:
            new["B"] = _stages("B", B, (nx, nu), N)
        if Q is not None:
            Qa = _float_array("Q", Q)
            if Qa.shape == (nx, nx):
                Qa = np.broadcast_to(Qa, (N + 1, nx, nx))
            elif Qa.shape == (N, nx, nx):
                Qa = np.concatenate([Qa, lq.Q[N:]])
            Qa = _stages("Q", Qa, (nx, nx), N + 1)
            new["Q"] = _check_sym_psd("Q", Qa)
        if R is not None:
            new["R"] = _check_sym_psd("R", _stages("R", R, (nu, nu), N))
        if C is not None or D is not None:
            if lq.d is None:
                raise ValueError("C: the problem was compiled without general rows (C, D, d)")
            if C is not None:
                new["C"] = _stages("C", C, (nc, nx), N)
            if D is not None:
                new["D"] = _stages("D", D, (nc, nu), N)
        if c is not None:
            new["c"] = _stages("c", c, (nx,), N)
        if q is not None:
            qa = _float_array("q", q)
            if qa.shape == (N, nx):
                qa = np.concatenate([qa, np.zeros((1, nx))])
            new["q"] = _stages("q", qa, (nx,), N + 1)
        if r is not None:
            new["r"] = _stages("r", r, (nu,), N)
        if not new:
            return
        if self.form == "sparse":
            for name, (pat, k0) in self._patterns.items():
                if name in new:
                    outside = new[name][k0:][:, ~pat]
                    if np.any(outside != 0):
                        raise ValueError(
                            f"{name}: new nonzeros outside the compiled sparsity pattern; "
                            "compile with dense_blocks=True to allow any values"
                        )
        self.lq = lq._with(**new)
        if self.form == "sparse":
            arrays = self._arrays(self.lq)
            changed = set(new)
            for asm, M in ((self._Pa, self.P), (self._Aa, self.A), (self._Ga, self.G)):
                if asm is not None and asm.sources() & changed:
                    asm.refresh(M, arrays)
            if "d" in new:  # a new array: problems handed out before keep their h
                n_cd = self.g_blocks[0]
                self._h_base = np.concatenate([new["d"][np.isfinite(new["d"])], self._h_base[n_cd:]])
            self._refresh_sparse_vectors()
        elif set(new) - {"x0"}:
            self._build_condensed(first=False)
        self._last_x0, self._last_c = self.lq.x0, self.lq.c

    #: LQData fields :meth:`update_from` may take new values of (the rest is the layout)
    VALUES = ("A", "B", "Q", "R", "C", "D", "c", "q", "r", "d", "x0")

    def update_from(self, lq: LQData) -> bool:
        """Take every value of ``lq`` that differs from ``self.lq`` (:attr:`VALUES`) if it has
        the same layout (sizes, bounds, soft masks and weights, move blocks, finite
        pattern of d) and its matrices fit the compiled pattern; False (nothing changed)
        otherwise. How a time-varying sequence of LQ problems reuses one compiled form."""
        old = self.lq
        if not old.same_layout(lq):
            return False
        changed = {name: getattr(lq, name) for name in self.VALUES
                   if getattr(lq, name) is not getattr(old, name)
                   and not np.array_equal(getattr(lq, name), getattr(old, name))}
        try:
            self.update_matrices(**changed)
        except ValueError:  # outside the compiled pattern
            self.lq = old
            return False
        self.lq = self.lq._with(const=lq.const, x_ref=lq.x_ref, u_ref=lq.u_ref)
        return True

    # ---------------------------------------------------------------- z <-> (X, U)
    def unpack(self, z, x0=None, c=None) -> tuple[np.ndarray, np.ndarray]:
        """X (N+1, nx) including x0, U (N, nu) (block inputs expanded) from a QP solution.

        ``x0`` and ``c`` default to those of the last ``problem()`` call (they are needed
        to rebuild X in the condensed form and to fill X[0]).
        """
        lq = self.lq
        z = np.asarray(z, dtype=float)
        if z.shape != (self.n_vars,):
            raise ValueError(f"z: expected shape ({self.n_vars},), got {z.shape}")
        x0 = self._last_x0 if x0 is None else np.asarray(x0, dtype=float)
        V = z[self.u_index]
        U = V[self.block_of_stage]
        X = np.empty((lq.N + 1, lq.nx))
        X[0] = x0
        if self.form == "sparse":
            X[1:] = z[self.x_index]
        else:
            cc = self._last_c if c is None else _param("c", c, (lq.nx,), lq.N)
            sc = self._sc if cc is lq.c else self._free_traj(cc)
            X[1:] = sc[1:] + np.einsum("kij,j->ki", self._Phi[1:], x0) + self._Gv[1:] @ V.ravel()
        return X, U

    def slacks(self, z) -> np.ndarray:
        """The slack part of z (empty if the problem has no soft constraints)."""
        return np.asarray(z, dtype=float)[self.slack_index]

    def pack(self, X, U) -> np.ndarray:
        """z from a trajectory (inverse of unpack): inputs at block starts, states (sparse
        form), smallest feasible slacks. For warm starts and for the riccati backend."""
        X, U = self.lq._check_traj(X, U)
        z = np.zeros(self.n_vars)
        z[self.u_index] = U[self.block_starts]
        if self.form == "sparse":
            z[self.x_index] = X[1:]
        if self.n_slack:
            z[self.slack_index] = self._soft.pack(*self.lq.min_slacks(X, U))
        return z

    def costates(self, y) -> np.ndarray:
        """Costates lambda_{1..N} (N, nx) from the sparse form's equality multipliers y."""
        if self.form != "sparse":
            raise ValueError("form: costates exist only for the sparse form's dynamics rows")
        return -np.asarray(y, dtype=float).reshape(self.lq.N, self.lq.nx)

    def pack_duals(self, lam) -> np.ndarray:
        """Equality multipliers y (qpsolvers' sign) of the sparse form from costates."""
        if self.form != "sparse":
            raise ValueError("form: the condensed form has no equality constraints")
        lam = np.asarray(lam, dtype=float)
        if lam.shape != (self.lq.N, self.lq.nx):
            raise ValueError(f"lam: expected shape {(self.lq.N, self.lq.nx)}, got {lam.shape}")
        return -lam.ravel()

    def __repr__(self) -> str:
        return (f"ParametricQP(form={self.form!r}, n_vars={self.n_vars}, n_eq={self.n_eq}, "
                f"n_ineq={self.n_ineq}, n_slack={self.n_slack}, lq={self.lq!r})")


# --------------------------------------------------------------------------------------
# Riccati recursion and infinite-horizon LQR
# --------------------------------------------------------------------------------------
_WS = threading.local()


def _riccati_workspace(N: int, nx: int, nu: int):
    """Per-thread reusable arrays for solve_riccati (allocating and first-touching ~1 MB
    per call cost more than the whole backward pass at N = 50). Only the last size is kept."""
    key = (N, nx, nu)
    ws = getattr(_WS, "riccati", None)
    if ws is None or ws[0] != key:
        n1, nt = nx + 1, nx + 1 + nu
        F = np.zeros((N, n1, nt))
        F[:, nx, nx] = 1.0
        ws = (key, F, np.zeros((N, nt, nt)), np.zeros((N + 1, n1, n1)), np.zeros((N, nu, n1)),
              np.zeros((N, n1, n1)))
        _WS.riccati = ws
    return ws[1:]


def solve_riccati(lq: LQData, x0=None, *, q=None, r=None, c=None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact solution of an equality-only LQ problem by a backward Riccati recursion.

    Returns ``X`` (N+1, nx) incl. x0, ``U`` (N, nu), ``lam`` (N, nx): the costates
    ``lambda_k = P_k x_k + p_k`` for k = 1..N (see the module docstring for the sign;
    the sparse QP's equality multipliers are ``y = -lam.ravel()``).

    ``x0``, ``q``, ``r``, ``c`` optionally override the stored values (shape-checked
    only, for the per-step hot path). Raises ValueError if the problem has inequalities
    or move blocking, or if ``R_k + B_k'P_{k+1}B_k`` is not positive definite.

    Implementation: affine terms are folded into a homogeneous recursion on
    ``[x; 1]`` (one (nx+1)-by-(nx+1) value matrix per stage), the stage Hessian in u is
    factorised by LAPACK ``potrf``/``potrs`` (what scipy.linalg.cho_factor/cho_solve
    wrap, called directly to avoid their per-call input validation), and the closed-loop
    rollout is a single mat-vec per stage.
    """
    if not isinstance(lq, LQData):
        raise ValueError(f"lq: expected an LQData, got {type(lq).__name__}")
    if lq.has_inequalities():
        raise ValueError("lq: solve_riccati handles equality-constrained LQ problems only "
                         "(this one has bounds or general rows); use a QP backend")
    if lq.blocks is not None:
        raise ValueError("lq: move blocking is not supported by solve_riccati")
    N, nx, nu = lq.N, lq.nx, lq.nu
    x0 = lq.x0 if x0 is None else np.asarray(x0, dtype=float)
    if x0.shape != (nx,):
        raise ValueError(f"x0: expected shape ({nx},), got {x0.shape}")
    q = lq.q if q is None else _param_q(lq, q)
    r = lq.r if r is None else _param("r", r, (nu,), N)
    c = lq.c if c is None else _param("c", c, (nx,), N)
    n1 = nx + 1
    nt = n1 + nu
    F, H, Pt, S, Acl = _riccati_workspace(N, nx, nu)
    # F_k = [[A c B], [0 1 0]],  H_k = [[Q q 0], [q' 0 r'], [0 r R]]  in [x; 1; u]
    # (the workspace keeps the structural zeros and ones; only these blocks are written)
    F[:, :nx, :nx] = lq.A
    F[:, :nx, nx] = c
    F[:, :nx, n1:] = lq.B
    H[:, :nx, :nx] = lq.Q[:N]
    H[:, :nx, nx] = q[:N]
    H[:, nx, :nx] = q[:N]
    H[:, n1:, n1:] = lq.R
    H[:, n1:, nx] = r
    H[:, nx, n1:] = r
    Pt[N, :nx, :nx] = lq.Q[N]
    Pt[N, :nx, nx] = q[N]
    Pt[N, nx, :nx] = q[N]
    Pt[N, nx, nx] = 0.0
    for k in range(N - 1, -1, -1):
        Fk = F[k]
        M = Fk.T @ (Pt[k + 1] @ Fk)
        M += H[k]
        Mux = M[n1:, :n1]
        L, info = dpotrf(M[n1:, n1:], lower=1, clean=0)
        if info != 0:
            if not np.isfinite(M).all():
                raise ValueError(f"lq: the Riccati recursion overflowed at stage k={k}")
            raise ValueError(f"lq: R_k + B_k'P_(k+1) B_k is not positive definite at stage k={k}")
        sol, info = dpotrs(L, Mux, lower=1)
        S[k] = sol  # u_k = -S_k [x_k; 1]
        if k:  # P_k = Mxx - Mux' Muu^-1 Mux, re-symmetrised: without it the round-off
            # asymmetry grows like A'(.)A and ruins long horizons of open-loop unstable systems
            Pk = Pt[k]
            np.subtract(M[:n1, :n1], Mux.T @ sol, out=Pk)
            np.add(Pk, Pk.T, out=Pk)
            Pk *= 0.5
    Kt = -S
    # closed loop [x;1]_{k+1} = (F_x + F_u K_k) [x;1]_k
    np.matmul(F[:, :, n1:], Kt, out=Acl)
    Acl += F[:, :, :n1]
    Xt = np.empty((N + 1, n1))
    Xt[0, :nx] = x0
    Xt[0, nx] = 1.0
    xt = Xt[0]
    for k in range(N):
        xt = Acl[k] @ xt
        Xt[k + 1] = xt
    U = np.einsum("kij,kj->ki", Kt, Xt[:N])
    lam = np.einsum("kij,kj->ki", Pt[1:, :nx, :], Xt[1:])
    X = Xt[:, :nx].copy()
    X[0] = x0
    return X, U, lam


def dlqr(A, B, Q, R) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: ``K = (R + B'PB)^-1 B'PA`` with P from the DARE.

    Cost ``sum x'Qx + u'Ru`` (the 1/2 does not matter), control law ``u = -K x``.
    Returns (K (nu, nx), P (nx, nx)). Raises ValueError on bad shapes / values or when
    the DARE has no stabilising solution.
    """
    A = _float_array("A", A)
    B = _float_array("B", B)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    nx = A.shape[0]
    if B.ndim != 2 or B.shape[0] != nx:
        raise ValueError(f"B: expected shape ({nx}, nu), got {B.shape}")
    nu = B.shape[1]
    Q = _float_array("Q", Q)
    R = _float_array("R", R)
    if Q.shape != (nx, nx):
        raise ValueError(f"Q: expected shape {(nx, nx)}, got {Q.shape}")
    if R.shape != (nu, nu):
        raise ValueError(f"R: expected shape {(nu, nu)}, got {R.shape}")
    for name, M in (("A", A), ("B", B), ("Q", Q), ("R", R)):
        _check_finite(name, M)
    Q = _check_sym_psd("Q", Q)
    R = _check_sym_psd("R", R)
    try:
        P = sla.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"A, B: the DARE has no stabilising solution ({exc})") from None
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


# --------------------------------------------------------------------------------------
# cached Riccati factorisation: the quadratic part once, an affine pass per solve
# --------------------------------------------------------------------------------------
@dataclass(eq=False)
class RiccatiFactor:
    """The part of the Riccati recursion of an equality-only LQ problem that depends on
    A, B, Q, R alone, kept so that new ``x0``, ``q``, ``r``, ``c`` cost one affine pass
    (two banded triangular solves and a few stage-wise products, O(N nx^2)) instead of a
    factorisation per stage (O(N nx^3)).

    Per stage k: ``P[k]`` (N+1, nx, nx) the cost-to-go Hessians (``P[0]`` unused, zero),
    ``K[k]`` the feedback gains (``u_k = K_k x_k + kff_k``), ``Acl[k] = A_k + B_k K_k``,
    ``Kg[k] = -(R_k + B_k'P_{k+1}B_k)^-1 B_k'`` and ``Kr[k] = -(R_k + B_k'P_{k+1}B_k)^-1``.
    The affine pass (``solve``) runs ``p_N = q_N``,
    ``p_k = q_k + K_k'r_k + Acl_k'(P_{k+1}c_k + p_{k+1})`` and
    ``kff_k = Kr_k r_k + Kg_k (P_{k+1}c_k + p_{k+1})``, then the closed-loop rollout; the
    costates are ``lambda_k = P_k x_k + p_k`` as in :func:`solve_riccati`, whose answer
    it reproduces to round-off.

    ``A, B, Q, R`` are the arrays it was computed from: :meth:`matches` tells whether an
    LQData has the same ones (same objects, or equal values), i.e. whether the factor is
    still valid for it. Arrays are treated as immutable, as everywhere in the suite.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K: np.ndarray
    Acl: np.ndarray
    Kg: np.ndarray
    Kr: np.ndarray

    def __post_init__(self) -> None:
        # row-vector forms for the batched pass (stage-major (stage, column, component))
        self._AclT = np.ascontiguousarray(np.swapaxes(self.Acl, 1, 2))
        self._KgT = np.ascontiguousarray(np.swapaxes(self.Kg, 1, 2))
        self._KT = np.ascontiguousarray(np.swapaxes(self.K, 1, 2))
        self._BT = np.ascontiguousarray(np.swapaxes(self.B, 1, 2))
        # The one-column pass solves its two recurrences as banded triangular systems
        # (LAPACK dtbtrs, one call each, 7x faster than a Python loop of mat-vecs at
        # N = 50): the rollout x_{k+1} - Acl_k x_k = e_k is L X = e with L unit lower
        # block-bidiagonal (block (k, k-1) = -Acl_k), and the backward pass
        # p_k - Acl_k' p_{k+1} = w_k is L' p = w with the same L. Band storage of L:
        # ab[i - j, j] = L[i, j], bandwidth 2 nx - 1.
        N, nx = self.N, self.A.shape[-1]
        ab = np.zeros((2 * nx, N * nx), order="F")
        r, c = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
        for k in range(1, N):
            ab[(nx + r - c).ravel(), ((k - 1) * nx + c).ravel()] = -self.Acl[k].ravel()
        self._band = ab

    @property
    def N(self) -> int:
        return self.K.shape[0]

    def matches(self, lq: "LQData") -> bool:
        """Whether ``lq`` has this factor's A, B, Q, R (so the factor solves it)."""
        for mine, theirs in ((self.A, lq.A), (self.B, lq.B), (self.Q, lq.Q), (self.R, lq.R)):
            if mine is not theirs and not (mine.shape == theirs.shape and np.array_equal(mine, theirs)):
                return False
        return True

    def solve(self, x0, q, r, c=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(X (N+1, nx), U (N, nu), lam (N, nx))`` as :func:`solve_riccati` returns them,
        for ``x0`` (nx,), ``q`` (N+1, nx), ``r`` (N, nu), ``c`` (N, nx) or None (zero)."""
        N, nx = self.N, self.A.shape[-1]
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (nx,):
            raise ValueError(f"x0: expected shape ({nx},), got {x0.shape}")
        q = np.asarray(q, dtype=float)
        r = np.asarray(r, dtype=float)
        if q.shape != (N + 1, nx):
            raise ValueError(f"q: expected shape {(N + 1, nx)}, got {q.shape}")
        if r.shape != (N, self.B.shape[-1]):
            raise ValueError(f"r: expected shape {(N, self.B.shape[-1])}, got {r.shape}")
        if c is not None:
            c = np.asarray(c, dtype=float)
            if c.shape != (N, nx):
                raise ValueError(f"c: expected shape {(N, nx)}, got {c.shape}")
        P1 = self.P[1:]
        # w_k = q_k + K_k'r_k + Acl_k'P_{k+1}c_k, f_k = Kr_k r_k + Kg_k P_{k+1}c_k
        rr = r[:, None, :]
        w = q[:N] + np.matmul(rr, self.K)[:, 0]
        f = np.matmul(rr, self.Kr)[:, 0]
        if c is not None:
            Pc = np.matmul(c[:, None, :], P1)
            w += np.matmul(Pc, self.Acl)[:, 0]
            f += np.matmul(Pc, self._KgT)[:, 0]
        rhs = np.empty((N, nx))
        rhs[:-1] = w[1:]
        rhs[-1] = q[N]
        p1, _ = dtbtrs(self._band, rhs.reshape(N * nx, 1), uplo="L", trans="T", diag="U")
        p1 = p1.reshape(N, nx)  # p_1..p_N
        kff = f + np.matmul(p1[:, None, :], self._KgT)[:, 0]
        e = np.matmul(kff[:, None, :], self._BT)[:, 0]
        if c is not None:
            e += c
        e[0] += self.Acl[0] @ x0
        xs, _ = dtbtrs(self._band, e.reshape(N * nx, 1), uplo="L", diag="U")
        X = np.empty((N + 1, nx))
        X[0] = x0
        X[1:] = xs.reshape(N, nx)
        U = np.matmul(X[:N, None, :], self._KT)[:, 0] + kff
        lam = np.matmul(X[1:, None, :], P1)[:, 0] + p1
        return X, U, lam

    def solve_batch(self, q: np.ndarray, r: np.ndarray, x0: np.ndarray | None = None,
                    c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """m problems at once, stage-major: ``q`` (N+1, m, nx), ``r`` (N, m, nu), ``x0``
        (m, nx) or None (zero), ``c`` (N, m, nx) or None (zero) -> ``X`` (N+1, m, nx),
        ``U`` (N, m, nu), ``lam`` (N, m, nx) (costates of x_1..x_N). No shape checks (the
        hot path of sensitivity computations); the recurrences are Python loops of
        (m, nx) x (nx, nx) products, cheaper than banded solves for many columns."""
        N = self.N
        P1, Acl, AclT = self.P[1:], self.Acl, self._AclT
        m, nx = q.shape[1], q.shape[2]
        # w_k = q_k + K_k'r_k + Acl_k'P_{k+1}c_k and f_k = Kr_k r_k + Kg_k P_{k+1}c_k, all k
        w = q[:N] + np.matmul(r, self.K)
        f = np.matmul(r, self.Kr)
        if c is not None:
            Pc = np.matmul(c, P1)
            w += np.matmul(Pc, Acl)
            f += np.matmul(Pc, self._KgT)
        p = np.empty((N + 1, m, nx))
        p[N] = q[N]
        pk = p[N]
        for k in range(N - 1, 0, -1):  # p_k = w_k + Acl_k' p_{k+1} (row form: p Acl)
            pk = np.matmul(pk, Acl[k], out=p[k])
            pk += w[k]
        kff = f + np.matmul(p[1:], self._KgT)
        e = np.matmul(kff, self._BT)
        if c is not None:
            e += c
        X = np.empty((N + 1, m, nx))
        if x0 is None:
            X[0] = 0.0
        else:
            X[0] = x0
        xk = X[0]
        for k in range(N):  # x_{k+1} = Acl_k x_k + B_k kff_k + c_k
            xk = np.matmul(xk, AclT[k], out=X[k + 1])
            xk += e[k]
        U = np.matmul(X[:N], self._KT)
        U += kff
        lam = np.matmul(X[1:], P1)
        lam += p[1:]
        return X, U, lam


def riccati_factor(lq: LQData) -> RiccatiFactor:
    """The :class:`RiccatiFactor` of ``lq``'s A, B, Q, R (its bounds, rows and linear
    terms play no part). Raises ValueError with the stage where ``R_k + B_k'P_{k+1}B_k``
    is not positive definite, or for move blocking (which couples the stages' inputs)."""
    if not isinstance(lq, LQData):
        raise ValueError(f"lq: expected an LQData, got {type(lq).__name__}")
    if lq.blocks is not None:
        raise ValueError("lq: move blocking is not supported by the Riccati factorisation")
    N, nx, nu = lq.N, lq.nx, lq.nu
    A, B, Q, R = lq.A, lq.B, lq.Q, lq.R
    P = np.zeros((N + 1, nx, nx))
    K = np.empty((N, nu, nx))
    Kg = np.empty((N, nu, nx))
    Kr = np.empty((N, nu, nu))
    P[N] = Q[N]
    rhs = np.zeros((nu, nx + nx + nu))
    rhs[:, 2 * nx:] = np.eye(nu)
    for k in range(N - 1, -1, -1):
        PA = P[k + 1] @ A[k]
        PB = P[k + 1] @ B[k]
        Quu = R[k] + B[k].T @ PB
        Qux = PB.T @ A[k]
        L, info = dpotrf(Quu, lower=1, clean=0)
        if info != 0:
            if not np.isfinite(Quu).all():
                raise ValueError(f"lq: the Riccati recursion overflowed at stage k={k}")
            raise ValueError(f"lq: R_k + B_k'P_(k+1) B_k is not positive definite at stage k={k}")
        rhs[:, :nx] = Qux
        rhs[:, nx:2 * nx] = B[k].T
        sol, info = dpotrs(L, rhs, lower=1)
        K[k], Kg[k], Kr[k] = -sol[:, :nx], -sol[:, nx:2 * nx], -sol[:, 2 * nx:]
        Kr[k] = 0.5 * (Kr[k] + Kr[k].T)
        if k:  # P_k = Q_k + A_k'P_{k+1}A_k + Qux'K_k, re-symmetrised (see solve_riccati)
            Pk = Q[k] + A[k].T @ PA + Qux.T @ K[k]
            P[k] = 0.5 * (Pk + Pk.T)
    Acl = A + np.matmul(B, K)
    return RiccatiFactor(A=A, B=B, Q=Q, R=R, P=P, K=K, Acl=Acl, Kg=Kg, Kr=Kr)
