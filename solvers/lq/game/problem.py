"""The two-player LQ game :class:`LQGame`: dynamics, the two players' costs J1, J2 and
their normalisation (docs/game.md, thesis eqs. 6.2-6.5, 6.26).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def _stack(name: str, val: Any, tail: tuple, n: int) -> np.ndarray:
    a = np.array(val, dtype=float)
    if a.shape == tail:
        a = np.ascontiguousarray(np.broadcast_to(a, (n,) + tail))
    elif a.shape != (n,) + tail:
        raise ValueError(f"{name}: expected shape {tail} or {(n,) + tail}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _sym(name: str, M: np.ndarray, definite: bool = False) -> np.ndarray:
    if np.max(np.abs(M - np.swapaxes(M, -1, -2)), initial=0.0) > 1e-9 * max(1.0, np.max(np.abs(M))):
        raise ValueError(f"{name}: not symmetric")
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    uniq = M[:1] if np.array_equal(M, np.broadcast_to(M[:1], M.shape)) else M
    lam = np.linalg.eigvalsh(uniq)
    if definite and lam.min() <= 0:
        raise ValueError(f"{name}: must be positive definite (smallest eigenvalue {lam.min():.3g})")
    if lam.min() < -1e-9 * max(1.0, np.abs(lam).max()):
        raise ValueError(f"{name}: must be positive semidefinite (smallest eigenvalue {lam.min():.3g})")
    return M


@dataclass(eq=False)
class LQGame:
    """A finite-horizon two-player LQ game (see docs/game.md); build with :meth:`make`.

    Stored shapes: A (N, nx, nx), B1 (N, nx, m1), B2 (N, nx, m2), c (N, nx), Q1, Q2
    (N+1, nx, nx) (index N: terminal), R11 (N, m1, m1), R12 (N, m2, m2), R21 (N, m1, m1),
    R22 (N, m2, m2), r1, r2 (N+1, nx) state references of J1 and J2, ub1 (N, m1), ub2 (N, m2)
    input references (shared by both costs), x0 (nx,).
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    c: np.ndarray
    Q1: np.ndarray
    Q2: np.ndarray
    R11: np.ndarray
    R12: np.ndarray
    R21: np.ndarray
    R22: np.ndarray
    r1: np.ndarray
    r2: np.ndarray
    ub1: np.ndarray
    ub2: np.ndarray
    x0: np.ndarray

    @classmethod
    def make(cls, A: np.ndarray, B1: np.ndarray, B2: np.ndarray, Q1: np.ndarray, Q2: np.ndarray,
             R11: np.ndarray, R12: np.ndarray, R21: np.ndarray, R22: np.ndarray, x0: np.ndarray, *,
             N: int | None = None, c: np.ndarray | None = None, Q1N: np.ndarray | None = None,
             Q2N: np.ndarray | None = None, x_ref: np.ndarray | None = None, x_ref2: np.ndarray | None = None,
             u1_ref: np.ndarray | None = None, u2_ref: np.ndarray | None = None) -> "LQGame":
        """Normalise: every argument time-invariant or one per stage (Q1, Q2 may have N+1
        stages, or N with Q1N/Q2N, or be constant with Q1N/Q2N defaulting to them).
        ``x_ref`` (nx,) / (N+1, nx) is J1's state reference and J2's unless ``x_ref2`` is
        given; ``u1_ref``, ``u2_ref`` are the input references of both costs (default 0)."""
        A = np.asarray(A, float)
        if N is None:
            for v in (A, B1, B2, R11):
                if np.ndim(v) == 3:
                    N = np.shape(v)[0]
                    break
            else:
                if x_ref is not None and np.ndim(x_ref) == 2:
                    N = np.shape(x_ref)[0] - 1
                else:
                    raise ValueError("N: cannot infer the horizon from time-invariant data; pass N=")
        N = int(N)
        if N < 1:
            raise ValueError(f"N: must be >= 1, got {N}")
        nx = A.shape[-1]
        m1, m2 = np.shape(B1)[-1], np.shape(B2)[-1]
        A = _stack("A", A, (nx, nx), N)
        B1 = _stack("B1", B1, (nx, m1), N)
        B2 = _stack("B2", B2, (nx, m2), N)
        c = np.zeros((N, nx)) if c is None else _stack("c", c, (nx,), N)

        def qstack(name, Q, QN):
            Q = np.asarray(Q, float)
            if Q.shape == (N + 1, nx, nx):
                out = Q.copy()
            elif Q.shape == (N, nx, nx):
                if QN is None:
                    raise ValueError(f"{name}: given for k < N only: pass {name}N=")
                out = np.concatenate([Q, np.zeros((1, nx, nx))])
            else:
                out = _stack(name, Q, (nx, nx), N + 1)
            if QN is not None:
                out[N] = np.asarray(QN, float)
            return _sym(name, _stack(name, out, (nx, nx), N + 1))

        Q1 = qstack("Q1", Q1, Q1N)
        Q2 = qstack("Q2", Q2, Q2N)
        R11 = _sym("R11", _stack("R11", R11, (m1, m1), N), definite=True)
        R12 = _sym("R12", _stack("R12", R12, (m2, m2), N), definite=True)
        R21 = _sym("R21", _stack("R21", R21, (m1, m1), N))
        R22 = _sym("R22", _stack("R22", R22, (m2, m2), N), definite=True)
        r1 = np.zeros((N + 1, nx)) if x_ref is None else _stack("x_ref", x_ref, (nx,), N + 1)
        r2 = r1.copy() if x_ref2 is None else _stack("x_ref2", x_ref2, (nx,), N + 1)
        ub1 = np.zeros((N, m1)) if u1_ref is None else _stack("u1_ref", u1_ref, (m1,), N)
        ub2 = np.zeros((N, m2)) if u2_ref is None else _stack("u2_ref", u2_ref, (m2,), N)
        x0 = np.array(x0, float)
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0: expected a finite vector of shape ({nx},), got {x0.shape}")
        return cls(A, B1, B2, c, Q1, Q2, R11, R12, R21, R22, r1, r2, ub1, ub2, x0)

    @property
    def N(self) -> int:
        """The horizon (number of stages)."""
        return self.A.shape[0]

    @property
    def nx(self) -> int:
        """The state size."""
        return self.A.shape[-1]

    @property
    def m1(self) -> int:
        """The leader's input size."""
        return self.B1.shape[-1]

    @property
    def m2(self) -> int:
        """The follower's input size."""
        return self.B2.shape[-1]

    def replace(self, **fields: Any) -> "LQGame":
        """A copy with some (already normalised) fields replaced, e.g. ``x0=`` or ``r1=``."""
        new = object.__new__(LQGame)
        new.__dict__.update(self.__dict__)
        new.__dict__.update(fields)
        return new

    def rollout(self, U1: np.ndarray, U2: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """The states X (N+1, nx) driven by both players' inputs from x0 (default ``self.x0``)."""
        X = np.empty((self.N + 1, self.nx))
        X[0] = self.x0 if x0 is None else x0
        for k in range(self.N):
            X[k + 1] = self.A[k] @ X[k] + self.B1[k] @ U1[k] + self.B2[k] @ U2[k] + self.c[k]
        return X

    def _cost(self, X, U1, U2, Q, r, Ra, Rb) -> float:
        e = np.asarray(X) - r
        d1, d2 = np.asarray(U1) - self.ub1, np.asarray(U2) - self.ub2
        return 0.5 * float(np.einsum("ki,kij,kj->", e, Q, e) + np.einsum("ki,kij,kj->", d1, Ra, d1)
                           + np.einsum("ki,kij,kj->", d2, Rb, d2))

    def cost1(self, X: np.ndarray, U1: np.ndarray, U2: np.ndarray) -> float:
        """J1 (eq. 6.5, with the terminal term)."""
        return self._cost(X, U1, U2, self.Q1, self.r1, self.R11, self.R12)

    def cost2(self, X: np.ndarray, U1: np.ndarray, U2: np.ndarray) -> float:
        """J2 (eq. 6.26, with the terminal term)."""
        return self._cost(X, U1, U2, self.Q2, self.r2, self.R21, self.R22)
