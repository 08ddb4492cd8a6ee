"""The Gauss-Newton iterative LQR :class:`ILQR` (the iteration is described in
:mod:`problems.controllers.ilqr`' docstring): LQ subproblems through a backend session,
feedback gains, and the Armijo line search on the true cost.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from problems.controllers.base import failed_solve, verified
from solvers.lq import LQData, tracking_lq
from solvers.types import QPResult, Status

from .evaluator import _Evaluator
from .results import ILQRSolution, IterationRecord


class ILQR:
    """Gauss-Newton iterative LQR on a DiscreteModel with a quadratic tracking cost.

    ``solve(x0, X_ref, U_ref, policy=(U_bar, X_bar, K))`` runs the iterations from the
    nominal obtained by rolling the policy ``u = U_bar_k + K_k (x - X_bar_k)`` out from x0.
    ``lqr_policy(X_ref, U_ref)`` gives the LQR policy the thesis starts from.
    """

    def __init__(self, ev: _Evaluator, Q: np.ndarray, R: np.ndarray, Qf: np.ndarray, *, K_lqr: np.ndarray,
                 backend: str = "riccati",
                 settings: Any = "default", c1: float = 1e-4, max_backtracks: int = 10,
                 qp_warm_start: bool = True) -> None:
        self.ev = ev
        self.Q, self.R, self.Qf = (np.asarray(M, float) for M in (Q, R, Qf))
        self.K_lqr = np.asarray(K_lqr, float)
        self.backend, self.settings = backend, settings
        self.c1, self.max_backtracks = float(c1), int(max_backtracks)
        self.qp_warm_start = bool(qp_warm_start)
        self._session: Any = None
        self._session_error = ""
        self._last: QPResult | None = None  # the last solve, for the dual warm start

    # ---------------------------------------------------------------- backend session
    def session(self) -> Any:
        """The backend session (opened on first use, reused by every solve; ``close()``)."""
        if self._session is None and not self._session_error:
            try:
                from solvers import open_session

                self._session = open_session(self.backend, self.settings)
            except Exception as exc:  # recorded by every solve, never raised
                self._session_error = f"{type(exc).__name__}: {exc}"
        return self._session

    def close(self) -> None:
        """Close the backend session (the next solve opens a new one)."""
        if self._session is not None:
            self._session.close()
        self._session, self._last = None, None

    # ---------------------------------------------------------------- pieces
    def cost(self, X: np.ndarray, U: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> float:
        """True tracking cost (eq. 4.7 with the 1/2 and u - ur) of a trajectory; inf if not finite."""
        dX, dU = X - X_ref, U - U_ref
        J = 0.5 * (np.einsum("ki,ij,kj->", dX[:-1], self.Q, dX[:-1])
                   + dX[-1] @ self.Qf @ dX[-1] + np.einsum("ki,ij,kj->", dU, self.R, dU))
        return float(J) if np.isfinite(J) else float("inf")

    def lqr_policy(self, X_ref: np.ndarray, U_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The LQR law about the reference as a policy (U_bar, X_bar, K): the thesis' start."""
        N = len(U_ref)
        return U_ref, X_ref[:N], np.broadcast_to(-self.K_lqr, (N,) + self.K_lqr.shape)

    def rollout_policy(self, x0: np.ndarray, U_bar: np.ndarray, X_bar: np.ndarray,
                       K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(X, U) of the model driven from x0 by the policy u = U_bar_k + K_k (x - X_bar_k)."""
        a = U_bar - np.einsum("kij,kj->ki", K, X_bar[: len(U_bar)])
        return self.ev.rollout(x0, a, K)

    def gains(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Time-varying LQ feedback gains (N, nu, nx), u = ū + K (x - x̄): backward Riccati."""
        N = len(A)
        Q, R = self.Q, self.R
        K = np.empty((N, B.shape[2], A.shape[1]))
        S = self.Qf.copy()
        for k in range(N - 1, -1, -1):
            Ak, Bk = A[k], B[k]
            BtS = Bk.T @ S
            G = BtS @ Ak
            Kk = -np.linalg.solve(R + BtS @ Bk, G)
            K[k] = Kk
            S = Q + Ak.T @ S @ Ak + G.T @ Kk
            S = 0.5 * (S + S.T)
        return K

    def subproblem(self, A: np.ndarray, B: np.ndarray, X: np.ndarray, U: np.ndarray, X_ref: np.ndarray,
                   U_ref: np.ndarray) -> LQData:
        """The LQ subproblem in deviations (δx_0 = 0) as an LQData."""
        return tracking_lq(A, B, self.Q, self.R, self.Qf, np.zeros(self.ev.nx),
                           x_ref=X_ref - X, u_ref=U_ref - U)

    def _warm(self, N: int, shift: bool) -> QPResult | bool:
        """Warm start for QP backends: primal zero (the nominal itself) and the previous
        solve's dynamics multipliers (the costates, which converge with the iterates),
        shifted by one stage for a receding-horizon step. False (cold) without them."""
        prev, nx, nu = self._last, self.ev.nx, self.ev.nu
        if not self.qp_warm_start or prev is None or prev.y is None:
            return False
        y = np.asarray(prev.y, float)
        if y.size != N * nx or prev.x is None or np.size(prev.x) != N * (nx + nu):
            return False
        if shift:
            y = y.reshape(N, nx)
            y = np.concatenate([y[1:], y[-1:]]).ravel()
        return QPResult(backend=prev.backend, status=Status.OPTIMAL, found=True,
                        x=np.zeros(N * (nx + nu)), y=y)

    def _solve_lq(self, lq: LQData, shift: bool = False) -> QPResult:
        try:
            session = self.session()
            if session is None:
                raise RuntimeError(f"backend {self.backend!r} could not be opened: {self._session_error}")
            res = session.solve(lq, warm_start=self._warm(lq.N, shift))
        except Exception as exc:  # recorded, never raised (a broken backend ends the iterations)
            res = failed_solve(self.backend, self.settings, exc)
        self._last = res if res.found else None
        return res

    def _step(self, res: QPResult, lq: LQData, N: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(δX (N+1, nx), δU (N, nu)) from a backend's primal solution, None if unusable."""
        nx, nu = self.ev.nx, self.ev.nu
        z = None if res.x is None else np.asarray(res.x, float).ravel()
        if z is None or not np.all(np.isfinite(z)):
            return None
        if z.size == N * (nu + nx):  # sparse form: [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]
            z = z.reshape(N, nu + nx)
            dX = np.zeros((N + 1, nx))
            dX[1:] = z[:, nu:]
            return dX, z[:, :nu].copy()
        if z.size == N * nu:  # condensed form: inputs only
            dU = z.reshape(N, nu)
            return lq.rollout(dU), dU
        return None

    # ---------------------------------------------------------------- iterations
    def solve(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, *,
              policy: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, iterations: int = 4,
              tol: float = 1e-6, shifted: bool = False) -> ILQRSolution:
        """Iterate from the rollout of ``policy`` (default: the LQR) from x0; ``shifted``
        says the previous solve belongs to the window one step earlier (receding horizon)."""
        t_start = time.perf_counter()
        if not shifted:
            self._last = None  # no dual warm start from an unrelated problem
        x0 = np.asarray(x0, float)
        if not np.all(np.isfinite(x0)):
            raise ValueError("ILQR: non-finite initial state")
        N = len(U_ref)
        X_ref = np.asarray(X_ref, float)[: N + 1]
        U_ref = np.asarray(U_ref, float)
        if X_ref.shape != (N + 1, self.ev.nx):
            raise ValueError(f"ILQR: X_ref must be (N+1, nx) = {(N + 1, self.ev.nx)}, got {X_ref.shape}")
        U_bar, X_pol, K = self.lqr_policy(X_ref, U_ref) if policy is None else policy
        X, U = self.rollout_policy(x0, U_bar, X_pol, K)
        J = self.cost(X, U, X_ref, U_ref)
        if not np.isfinite(J):
            raise FloatingPointError("ILQR: the initial nominal rollout is not finite "
                                     "(the initial policy diverges on the model)")
        K = np.array(K)
        history = [IterationRecord(0, J)]
        stop = "iterations"
        for it in range(1, int(iterations) + 1):
            rec = IterationRecord(it, J)
            history.append(rec)
            t0 = time.perf_counter()
            A, B = self.ev.jacobians(X, U)
            t1 = time.perf_counter()
            lq = self.subproblem(A, B, X, U, X_ref, U_ref)
            res = self._solve_lq(lq, shift=shifted and it == 1)
            t2 = time.perf_counter()
            K_new = self.gains(A, B)
            t3 = time.perf_counter()
            rec.result = res
            rec.times = {"jacobians": t1 - t0, "solve_call": t2 - t1, "gains": t3 - t2}
            step = self._step(res, lq, N) if verified(res, self.settings) else None
            if step is None:
                rec.status = stop = "solve_failed"
                break
            K = K_new
            dX, dU = step
            # directional derivative of the true cost along (δx, δu) (δx_0 = 0)
            D = float(np.sum(((X[:-1] - X_ref[:-1]) @ self.Q) * dX[:-1])
                      + (X[-1] - X_ref[-1]) @ self.Qf @ dX[-1]
                      + np.sum(((U - U_ref) @ self.R) * dU))
            rec.expected = D
            if not D < -tol * abs(J):
                rec.status = stop = "no_descent"
                rec.times["line_search"] = 0.0
                break
            alpha, accepted = 1.0, None
            for bt in range(self.max_backtracks + 1):
                Xa, Ua = self.rollout_policy(x0, U + alpha * dU, X[:-1] + alpha * dX[:-1], K)
                Ja = self.cost(Xa, Ua, X_ref, U_ref)
                if Ja <= J + self.c1 * alpha * D:
                    accepted = (Xa, Ua, Ja, bt)
                    break
                alpha *= 0.5
            rec.times["line_search"] = time.perf_counter() - t3
            if accepted is None:
                rec.status = stop = "line_search_failed"
                rec.backtracks = self.max_backtracks
                break
            X, U, J_new, rec.backtracks = accepted
            rec.alpha, rec.cost = alpha, J_new
            rel = (J - J_new) / max(abs(J), 1e-300)
            J = J_new
            rec.status = "accepted"
            if rel < tol:
                rec.status = stop = "converged"
                break
        return ILQRSolution(X=X, U=U, K=K, cost=J, history=history, stop_reason=stop,
                            time=time.perf_counter() - t_start)
