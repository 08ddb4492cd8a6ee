r"""Iterative LQR (thesis section 4.3, eqs. 4.6-4.22): offline over the whole scenario
("ilqr") and receding-horizon ("ilqr_rh").

The problem
-----------
On the controllers' discrete model x_{k+1} = F(x_k, u_k) (:class:`problems.discrete.
DiscreteModel`: RK4 over one sample, exact AD Jacobians), minimise the tracking cost of
eq. (4.7) over a horizon of N steps from a fixed x_0::

    J = 1/2 (x_N - xr_N)'Qf(x_N - xr_N)
        + 1/2 sum_{k<N} (x_k - xr_k)'Q(x_k - xr_k) + (u_k - ur_k)'R(u_k - ur_k)

with the scenario's Q, R, Qf and full-state reference (xr_k, ur_k) = ``inst.state_ref``.
The thesis writes u_k'R u_k; here ``ur_k`` is the reference input (the hover trim, or the
quasi-static input in "quasi_static" reference mode). Penalising u itself would pull the
thrust towards zero against gravity; with ur = trim the two readings differ only by which
input costs nothing, and (u - ur)'R(u - ur) is what the LQR of section 4.2 minimises too.

One iteration (Gauss-Newton iLQR: first-order dynamics, exact quadratic cost)
-----------------------------------------------------------------------------
1. Linearise F along the nominal (x̄_k, ū_k): A_k, B_k (eq. 4.8), all N samples in one
   batched AD call.
2. The LQ subproblem in deviations δx_k = x_k - x̄_k, δu_k = u_k - ū_k (eq. 4.9): cost
   ``1/2 (x̄_k + δx_k - xr_k)'Q(...) + 1/2 (ū_k + δu_k - ur_k)'R(...)`` (a
   :func:`solvers.lq.tracking_lq` about the shifted references xr - x̄, ur - ū), dynamics
   δx_{k+1} = A_k δx_k + B_k δu_k, δx_0 = 0. Its constant is the nominal's true cost.
   Eqs. (4.10)-(4.21) are the Riccati solution of exactly this problem (the costate sweep
   S_k, v_k); we hand the LQ problem to a backend instead, through one
   ``solvers.open_session(backend, settings)`` per plan (offline) or per controller
   (receding horizon): default ``riccati``; any QP backend solves the same problem, so
   ILQR is also a solver benchmark. QP backends are warm-started with a zero primal (the
   nominal itself) and the previous solve's dynamics multipliers (the costates, which
   converge with the iterates; shifted by one stage in receding horizon), option
   ``qp_warm_start``. A failed solve (one the suite's verification does not accept,
   ``base.verified``, or an exception) is recorded in the history and ends the
   iterations; the last nominal is kept (the controllers' fallback, reported as
   ``info["fallback"] = "nominal"``). Nothing is raised.
3. Time-varying feedback gains K_k of the same subproblem (backward Riccati pass on A_k,
   B_k, Q, R, Qf, eq. 4.17 up to the sign): ``K_k = -(R + B_k'S_{k+1}B_k)^-1 B_k'S_{k+1}A_k``,
   so that ``u = ū + K (x - x̄)`` (note the sign: K here is the negated thesis K).
   The backend gives the open-loop step, the gains are a property of the subproblem.
4. Line search on the TRUE nonlinear cost, closed loop:
   ``u_k = ū_k + α δu_k + K_k (x_k - x̄_k - α δx_k)`` rolled out on F from x_0, α = 1, 1/2,
   ... until Armijo ``J(α) <= J̄ + c1 α D`` holds, D = ∇J̄'(δx, δu) the directional
   derivative (the closed-loop rollout has derivative (δx, δu) at α = 0). The accepted
   rollout is the next nominal (eq. 4.22, u* = ū + δu, damped and with feedback).
Stop after ``iterations`` iterations, or when the relative cost decrease falls below
``tol``, or when no descent direction is left (|D| <= tol |J|), or when the line search
fails, or when a solve fails. At a fixed point the LQ step is zero, which is the
first-order optimality condition of the NLP: ILQR converges to a local optimum of the same
problem a direct NLP solve would find (a test checks it against IPOPT).

The first nominal is the LQR of section 4.2 in closed loop on the model
(u = ur_k - K_lqr (x - xr_k), the gain of :class:`problems.controllers.lqr.LQRController`):
the thesis' "when the iteration loops once, the ILQR controller becomes an LQR controller".
Counting convention (documented choice): ``iterations`` counts LQ solves after that
nominal; history entry 0 is the LQR nominal. ``iterations=0`` tracks the LQR nominal
with the constant LQR gain, which is exactly the ``lqr`` controller (tested).

Controllers
-----------
``ilqr`` (offline): in ``setup`` plan over the whole scenario (N = ``inst.n_steps``,
2000 for the 40 s thesis runs, or option ``plan_steps``) from ``inst.x0``, then track on the plant with
``u = ū_k + K_k (x - x̄_k)`` (K_k the gains of the last backward pass: the policy that
generated the final nominal; past the plan the last sample is held). Planning time is
``setup_time``. The planning solves are reported at step 0 (``ControlOutput.results`` of
step 0, so ``run_metrics``' solve statistics are those of the planning solves; per-step
tracking makes no solve), step 0's ``info`` carries the per-iteration history, and
``controller.plan`` the whole :class:`ILQRSolution`.

``ilqr_rh`` (receding horizon): every step a few iterations (option ``iterations``,
default 2) over the controller's horizon N (``self.horizon``: the constructor's
``horizon``, default ``scenario.horizon``) from the measured state, warm-started from the
previous step's policy shifted by one sample (the appended last stage uses the LQR law),
apply the first input. ``results`` holds that step's solves.

Options (``ILQR_SCHEMA``, ``ILQR_RH_SCHEMA``): ``iterations`` (ilqr: 4, the thesis'
number; ilqr_rh: 2), ``tol`` (1e-6), ``converge`` (False; True: iterate to convergence, at
most ``max_iterations`` = 50), ``plan_steps`` (ilqr only: the plan's length, default the
whole scenario), ``model_substeps`` (1), ``c1`` (1e-4), ``max_backtracks`` (10),
``threads`` (2: the Jacobians' CasADi map runs on this many threads), ``qp_warm_start``
(True), ``terminal`` ("scenario": the scenario's Qf, eq. 4.7; "lqr": the DARE solution P
of the LQR, the usual receding-horizon tail cost, which a 1 s horizon with Qf = Q lacks).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from problems.controllers.base import ControlOutput, Controller, failed_solve, verified
from problems.controllers.options import Option, validate_options
from problems.discrete import DiscreteModel
from solvers.lq import LQData, tracking_lq
from solvers.types import QPResult, Status

__all__ = ["ILQR", "ILQRSolution", "IterationRecord", "ILQRController", "ILQRRHController",
           "plan_scenario", "ILQR_SCHEMA", "ILQR_RH_SCHEMA"]


def _schema(iterations: int) -> dict[str, Option]:
    return {
        "iterations": Option(int, iterations, "LQ solves after the LQR nominal (unless converge)", low=0,
                             nullable=False),
        "tol": Option(float, 1e-6, "stop once the relative cost decrease falls below this", low=0.0,
                      nullable=False),
        "converge": Option(bool, False, "iterate to convergence, at most max_iterations", nullable=False),
        "max_iterations": Option(int, 50, "cap on the iterations with converge", low=1, nullable=False),
        "model_substeps": Option(int, 1, "RK4 substeps of the controller's model per sample", low=1,
                                 nullable=False),
        "c1": Option(float, 1e-4, "Armijo constant of the line search", low=0.0, low_open=True, high=1.0,
                     nullable=False),
        "max_backtracks": Option(int, 10, "step halvings before the line search fails", low=0,
                                 nullable=False),
        "threads": Option(int, 2, "threads of the Jacobians' CasADi map", low=1, nullable=False),
        "qp_warm_start": Option(bool, True, "warm-start QP backends (zero primal, previous costates)",
                                nullable=False),
        "terminal": Option(str, "scenario", "terminal weight: the scenario's Qf (eq. 4.7) or the LQR's "
                           "DARE solution", choices=("scenario", "lqr"), nullable=False),
    }


#: the offline planner's options (ilqr, and the planning half of pd_planner)
ILQR_SCHEMA = {**_schema(4), "plan_steps": Option(int, None, "plan length in samples (default: the "
                                                               "whole scenario)", low=1)}
#: the receding-horizon controller's options (its horizon is the constructor's ``horizon``)
ILQR_RH_SCHEMA = _schema(2)


# --------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------
@dataclass
class IterationRecord:
    """One ILQR iteration. Entry 0 of a history is the initial nominal (no solve)."""

    iteration: int
    cost: float  # true nonlinear cost of the nominal after this iteration
    alpha: float = float("nan")  # accepted step size (NaN: no step taken)
    backtracks: int = 0
    expected: float = float("nan")  # directional derivative D (< 0 for a descent step)
    status: str = "nominal"  # nominal, accepted, converged, no_descent, line_search_failed, solve_failed
    result: QPResult | None = None
    times: dict[str, float] = field(default_factory=dict)  # jacobians, solve, gains, line_search

    def summary(self) -> dict[str, Any]:
        r = self.result
        return {"iteration": self.iteration, "cost": self.cost, "alpha": self.alpha,
                "backtracks": self.backtracks, "expected": self.expected, "status": self.status,
                "solve_status": None if r is None else str(r.status),
                "solve_time": None if r is None else r.solve_time, **self.times}


@dataclass
class ILQRSolution:
    """A plan: nominal X (N+1, nx), U (N, nu), feedback gains K (N, nu, nx) (u = U + K(x - X))."""

    X: np.ndarray
    U: np.ndarray
    K: np.ndarray
    cost: float
    history: list[IterationRecord]
    stop_reason: str
    time: float

    @property
    def results(self) -> list[QPResult]:
        return [h.result for h in self.history if h.result is not None]

    @property
    def costs(self) -> np.ndarray:
        return np.array([h.cost for h in self.history])

    @property
    def converged(self) -> bool:
        return self.stop_reason in ("converged", "no_descent")

    def summary(self) -> list[dict[str, Any]]:
        return [h.summary() for h in self.history]


# --------------------------------------------------------------------------------------
# fast batched evaluation on top of DiscreteModel
# --------------------------------------------------------------------------------------
class _Evaluator:
    """Batched Jacobians (CasADi map on threads) and closed-loop rollouts (mapaccum) of F.

    The closed-loop step g(x, a, K) = F(x, a + K x) covers every rollout ILQR makes:
    the LQR nominal (a = ur + K_lqr xr, K = -K_lqr) and the line search
    (a = ū + α δu - K (x̄ + α δx)). Functions are cached per horizon length.
    """

    def __init__(self, model: DiscreteModel, threads: int = 2) -> None:
        self.model = model
        self.threads = max(1, int(threads))
        s = model.system
        self.nx, self.nu = s.nx, s.nu
        x, a = ca.SX.sym("x", s.nx), ca.SX.sym("a", s.nu)
        K = ca.SX.sym("K", s.nu, s.nx)
        u = a + K @ x
        self._g = ca.Function("cl_step", [x, a, K], [model.F(x, u), u])
        self._jac: dict[int, ca.Function] = {}
        self._roll: dict[int, ca.Function] = {}

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, nx, nu = len(U), self.nx, self.nu
        f = self._jac.get(n)
        if f is None:
            F = self.model.F_jac
            f = self._jac[n] = F.map(n, "thread", self.threads) if self.threads > 1 and n > 1 else F.map(n)
        _, A, B = f(np.asarray(X[:n]).T, np.asarray(U).T)
        A = np.asarray(A).reshape(nx, n, nx).transpose(1, 0, 2)
        B = np.asarray(B).reshape(nx, n, nu).transpose(1, 0, 2)
        return A, B

    def rollout(self, x0: np.ndarray, a: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x_{k+1} = F(x_k, a_k + K_k x_k): X (N+1, nx), U (N, nu)."""
        n = len(a)
        f = self._roll.get(n)
        if f is None:
            f = self._roll[n] = self._g.mapaccum("cl_roll", n, [0], [0])
        # K_k horizontally stacked: (nu, n*nx)
        Xs, Us = f(x0, np.asarray(a).T, np.asarray(K).transpose(1, 0, 2).reshape(self.nu, n * self.nx))
        X = np.empty((n + 1, self.nx))
        X[0] = x0
        X[1:] = np.asarray(Xs).T
        return X, np.asarray(Us).T


_EVALUATORS: dict[tuple, tuple[Any, _Evaluator]] = {}


def evaluator(system, dt: float, substeps: int = 1, threads: int = 2) -> _Evaluator:
    """A cached evaluator per (system object, dt, substeps, threads) (systems are cached too)."""
    key = (id(system), float(dt), int(substeps), int(threads))
    hit = _EVALUATORS.get(key)
    if hit is None or hit[0] is not system:
        hit = _EVALUATORS[key] = (system, _Evaluator(DiscreteModel(system, dt, substeps), threads))
    return hit[1]


# --------------------------------------------------------------------------------------
# the algorithm
# --------------------------------------------------------------------------------------
class ILQR:
    """Gauss-Newton iterative LQR on a DiscreteModel with a quadratic tracking cost.

    ``solve(x0, X_ref, U_ref, policy=(U_bar, X_bar, K))`` runs the iterations from the
    nominal obtained by rolling the policy ``u = U_bar_k + K_k (x - X_bar_k)`` out from x0.
    ``lqr_policy(X_ref, U_ref)`` gives the LQR policy the thesis starts from.
    """

    def __init__(self, ev: _Evaluator, Q, R, Qf, *, K_lqr: np.ndarray, backend: str = "riccati",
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
        if self._session is not None:
            self._session.close()
        self._session, self._last = None, None

    # ---------------------------------------------------------------- pieces
    def cost(self, X, U, X_ref, U_ref) -> float:
        """True tracking cost (eq. 4.7 with the 1/2 and u - ur) of a trajectory; inf if not finite."""
        dX, dU = X - X_ref, U - U_ref
        J = 0.5 * (np.einsum("ki,ij,kj->", dX[:-1], self.Q, dX[:-1])
                   + dX[-1] @ self.Qf @ dX[-1] + np.einsum("ki,ij,kj->", dU, self.R, dU))
        return float(J) if np.isfinite(J) else float("inf")

    def lqr_policy(self, X_ref, U_ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        N = len(U_ref)
        return U_ref, X_ref[:N], np.broadcast_to(-self.K_lqr, (N,) + self.K_lqr.shape)

    def rollout_policy(self, x0, U_bar, X_bar, K) -> tuple[np.ndarray, np.ndarray]:
        a = U_bar - np.einsum("kij,kj->ki", K, X_bar[: len(U_bar)])
        return self.ev.rollout(x0, a, K)

    def gains(self, A, B) -> np.ndarray:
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

    def subproblem(self, A, B, X, U, X_ref, U_ref) -> LQData:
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
    def solve(self, x0, X_ref, U_ref, *, policy=None, iterations: int = 4,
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


# --------------------------------------------------------------------------------------
# building from a scenario
# --------------------------------------------------------------------------------------
def _check_backend(backend: str) -> None:
    from solvers import available_backends

    names = available_backends()
    if backend not in names:
        raise ValueError(f"backend {backend!r} is not available; choose one of {sorted(names)}")


def make_ilqr(inst, backend: str, settings: Any, options: dict) -> ILQR:
    """The ILQR of a scenario: its model, Q, R, the terminal weight and line search of ``options``
    (``ILQR_SCHEMA``; defaults for what is not given)."""
    from problems.controllers.lqr import LQRController

    o = validate_options("ilqr", ILQR_SCHEMA, options)
    ev = evaluator(inst.system, inst.dt, o["model_substeps"], o["threads"])
    lqr = LQRController(inst)
    Qf = inst.Qf if o["terminal"] == "scenario" else lqr.P
    return ILQR(ev, inst.Q, inst.R, Qf, K_lqr=lqr.K, backend=backend, settings=settings, c1=o["c1"],
                max_backtracks=o["max_backtracks"], qp_warm_start=o["qp_warm_start"])


def _iterations(o: dict) -> int:
    return o["max_iterations"] if o["converge"] else o["iterations"]


def plan_scenario(inst, backend: str = "riccati", settings: Any = "default", **options) -> ILQRSolution:
    """Offline ILQR plan over the whole scenario (or ``plan_steps`` steps) from ``inst.x0``;
    ``options`` as ``ILQR_SCHEMA`` (OptionError for anything else)."""
    o = validate_options("ilqr", ILQR_SCHEMA, options)
    N = o["plan_steps"] or inst.n_steps
    ilqr = make_ilqr(inst, backend, settings, o)
    X_ref, U_ref = inst.ref_window(0, N + 1)
    try:
        return ilqr.solve(inst.x0, X_ref, U_ref[:N], iterations=_iterations(o), tol=o["tol"])
    finally:
        ilqr.close()


def plan_info(plan: ILQRSolution) -> dict[str, Any]:
    """Step-0 ``info`` of an offline plan: its history, and the fallback when a solve failed
    (the plan is then the last accepted nominal)."""
    last = plan.results[-1] if plan.results else None
    return {"ilqr": plan.summary(), "stop_reason": plan.stop_reason, "plan_time": plan.time,
            "status": "" if last is None else str(last.status), "fallback": _fallback(plan)}


def _fallback(sol: ILQRSolution) -> str:
    """"nominal" when a solve failed (the last accepted nominal is applied instead), else ""."""
    return "nominal" if sol.stop_reason == "solve_failed" else ""


# --------------------------------------------------------------------------------------
# controllers
# --------------------------------------------------------------------------------------
class ILQRController(Controller):
    name = "ilqr"
    description = ("iterative LQR planned offline over the scenario (LQR nominal first), "
                   "tracked with its time-varying gains")
    uses_backend = True
    default_backend = "riccati"
    uses_horizon = False  # plans over the whole scenario (or plan_steps): no prediction horizon
    options_schema = ILQR_SCHEMA

    def setup(self) -> None:
        _check_backend(self.backend)
        self.plan = plan_scenario(self.inst, self.backend, self.settings, **self.options)

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """The plan's policy; a plan that ended at a failed solve is the fallback at every step."""
        p = self.plan
        i = min(k, len(p.U) - 1)
        u = p.U[i] + p.K[i] @ (x - p.X[i])
        if k == 0:
            return ControlOutput(u=u, results=p.results, info=plan_info(p))
        return ControlOutput(u=u, info={"fallback": _fallback(p)})


class ILQRRHController(Controller):
    name = "ilqr_rh"
    description = "receding-horizon iterative LQR, warm-started from the shifted previous policy"
    uses_backend = True
    default_backend = "riccati"
    options_schema = ILQR_RH_SCHEMA
    # its subproblems are ilqr's LQ problems, swept for ilqr (the default suite's backend
    # sweep of ilqr_rh took 41 s of 258 s, measured)
    sweep_in_default = False

    def setup(self) -> None:
        _check_backend(self.backend)
        o = self.options
        self.N = self.horizon
        self.iterations = _iterations(o)
        self.tol = o["tol"]
        self.ilqr = make_ilqr(self.inst, self.backend, self.settings, o)
        self._prev: ILQRSolution | None = None

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """A few iterations from the shifted previous policy; the first input of the last
        accepted nominal (after a failed solve: the fallback, ``info["fallback"]``)."""
        X_ref, U_ref = self.inst.ref_window(k, self.N + 1)
        U_ref = U_ref[: self.N]
        policy = None
        p = self._prev
        if p is not None:  # shift by one sample; the new last stage follows the LQR law
            Ub, Xb, Kb = self.ilqr.lqr_policy(X_ref, U_ref)
            policy = (np.concatenate([p.U[1:], Ub[-1:]]), np.concatenate([p.X[1:-1], Xb[-1:]]),
                      np.concatenate([p.K[1:], Kb[-1:]]))
        try:
            sol = self.ilqr.solve(x, X_ref, U_ref, policy=policy, iterations=self.iterations,
                                  tol=self.tol, shifted=p is not None)
        except FloatingPointError:  # the shifted policy diverges from this state: restart from LQR
            if policy is None:
                raise
            sol = self.ilqr.solve(x, X_ref, U_ref, iterations=self.iterations, tol=self.tol)
        self._prev = sol
        last = sol.results[-1] if sol.results else None
        return ControlOutput(u=sol.U[0].copy(), results=sol.results,
                             info={"cost": sol.cost, "stop_reason": sol.stop_reason,
                                   "iterations": len(sol.history) - 1, "fallback": _fallback(sol),
                                   "status": "" if last is None else str(last.status)})

    def close(self) -> None:
        self.ilqr.close()
