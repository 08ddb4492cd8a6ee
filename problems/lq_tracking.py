"""The LQ tracking problem of the linearised plant for a scenario instance: the first
problem class of the suite (thesis section 5.2, eq. 5.2, and the LMPC of section 5.4).

One problem, built once, re-solved every control step with new parameter values:

    min  sum_{j<N} 1/2 |dx_j - dxr_j|_Q^2 + 1/2 |du_j - dur_j|_R^2 + 1/2 |dx_N - dxr_N|_Qf^2
                   (+ rho * s + 1/2 rho_quad * s^2 for softened state bounds)
    s.t. dx_{j+1} = A_j dx_j + B_j du_j + c_j,      dx_0 = x(k) - x_trim
         lo - G u_trim <= G du_j <= hi - G u_trim    (rotor thrust limits, hard)
         x_lo - x_trim - s <= dx_j <= x_hi - x_trim + s,  s >= 0   (j = 1..N; soft or hard)
         du constant over move blocks               (control horizon Nc < N)

in deviation coordinates about the computed trim (dx = x - x_trim, du = u - u_trim). The
reference window (dxr, dur) comes from ``ScenarioInstance.ref_window(k, N + 1)``.

Readings and choices
--------------------
- Model, time-invariant ("lmpc"): the exact zero-order-hold pair of the continuous
  linearisation about the trim (``PayloadSystem.linearize(x, u, dt=)``, the same pair the
  LQR controller uses), c_j = 0 (the trim is an equilibrium to ~1e-15).
- Model, time-varying ("ltv_mpc"): the RK4 map of :class:`problems.discrete.DiscreteModel`
  linearised along the full-state reference by AD: A_j, B_j = dF/dx, dF/du at
  (xr_{k+j}, ur_{k+j}) and the affine term
  c_j = F(xr, ur) - x_trim - A_j (xr - x_trim) - B_j (ur - u_trim), still in deviation
  coordinates about the trim so that the bounds stay constant (ParametricQP fixes the
  bounds at compile time; only A, B, c, x0 and the linear cost change between solves).
  The Jacobians along the whole reference are computed once, at build time.
- Cost: the thesis' eq. 5.2 penalises u'Ru, the absolute input (including the hover
  thrust); we penalise du - dur, the deviation from the reference input (hover trim), as
  every tracking MPC does; with the 1/2 of the LQData convention (same minimiser as the
  printed cost without it). Q = Qf as printed (``ScenarioInstance.Q/Qf/R``).
- Rotor limits: ``Actuators.input_constraints()`` lo <= G u <= hi, with G the inverse
  mixer (rotor thrusts from body thrust/torques), as general rows D = [G; -G] (not a box
  on du: G is not diagonal). Always hard: they are physical limits and never conflict
  with the state (du = 0 satisfies them).
- State bounds ``ScenarioInstance.state_bounds`` on x_1..x_N, soft by default: one slack
  per bounded component and stage with the exact penalty ``rho`` (default 1e4; see
  ``DEFAULT_RHO``) so that the QP stays feasible when the plant starts or is pushed
  outside the bounds (model mismatch, disturbances) and otherwise returns the hard
  solution; plus ``rho_quad`` s^2 / 2 (default 1) so the condensed Hessian stays positive
  definite for dense active-set solvers. ``soft=False`` makes them hard.
- Cable tensions (``tension_floor``, the controllers' option ``cable_tension``; a reading
  beyond the thesis, whose plant has rigid links): T(x, u) >= floor T_trim for every cable
  at stages 0..N-1, with T linearised about the trim (``tension_linearisation``; T is the
  quad's Newton law along the cable, ``PayloadSystem.f_tensions``), as soft general rows
  C dx + D du <= d with the state bounds' penalty. Off by default (the thesis' LMPC): the
  LMPC on both Table 5.2 scenarios slackens a cable at step 28-31 of the far-start approach
  with or without them (measured: 25 deg from the trim's cable angle the linearised tension
  is off by more than 0.5 N), which ends the run (``problems.domain``). ``tension_rows="plan"``
  relinearises them every step along the last plan shifted, from the measured state
  (``relinearise_tensions``; the LMPC's option ``tension_rows``).
- Move blocking: ``Nc`` (the thesis' "control horizon", 120 of 900) holds the last free
  move to the end of the horizon (``blocks_for_control_horizon``), or explicit ``blocks``.
- Horizon N: 10..900 are the sizes the suite runs (the thesis: N = 900, Nc = 120); any
  N >= 1 is accepted. Beyond the reference's end the last sample is held.

API
---
``LQTracking(inst, N, ...)``; ``.lq`` (LQData at k = 0), ``.qp(form)`` (a ParametricQP per
form, compiled once), ``.problem(k, x, form)`` (a qpsolvers.Problem), ``.lq_at(k, x)`` (an
LQData for structure-exploiting backends), ``.unpack(z, form)`` -> absolute (X, U),
``.pack(X, U, form)`` (warm starts), ``.shift(X, U)``, ``.active_constraints(X, U)``,
``.state_violation(X)``,
``.solve_riccati(k, x)`` (the unconstrained solution).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
import qpsolvers

from problems.discrete import DiscreteModel
from solvers.lq import LQData, ParametricQP, blocks_for_control_horizon, solve_riccati, tracking_lq

if TYPE_CHECKING:
    from problems.models import PayloadSystem
    from problems.scenarios import ScenarioInstance

#: Default exact-penalty weight of the soft state bounds. Measured on the chapter-5
#: scenarios with hard bounds (N = 50, Clarabel): the state-bound multipliers of feasible
#: solves stayed below 6e2 (Q = 100 on positions, 1 on angles in rad), so 1e4 is > 10x
#: that; the larger ones (3e3 .. 9e4) appear only next to infeasibility (a start beyond a
#: bound), where the slack is meant to take over.
DEFAULT_RHO = 1e4
#: Default quadratic penalty weight of the slacks: not needed for exactness (the linear
#: weight decides that), it makes the condensed Hessian positive definite (quadprog and
#: other dense active-set solvers reject a singular P) and regularises the slack block.
DEFAULT_RHO_QUAD = 1.0
FORMS = ("sparse", "condensed")
#: how the taut-cable rows are linearised: once about the trim, or every step along the last
#: plan shifted (the measured state at stage 0; ``LQTracking.relinearise_tensions``)
TENSION_ROWS = ("trim", "plan")
#: Entries below this fraction of a matrix's largest are set to zero (``_prune``).
PRUNE_RTOL = 1e-14


def _prune(M: np.ndarray, rtol: float = PRUNE_RTOL) -> np.ndarray:
    """M with the entries below ``rtol * max|M|`` set to exactly zero.

    Why: the zero-order-hold matrix exponential fills half of A with values of 1e-17 ..
    1e-68 (couplings that are zero in the continuous model), and the inverse mixer G has
    round-off entries of 1e-17. Kept, they are structural nonzeros of the sparse QP (the
    two-quad N = 50 dynamics rows had 23543 nonzeros, 11648 of them below 1e-12) that
    every sparse solver factorises for nothing; dropped, the model changes by less than
    its round-off.
    """
    M = np.array(M, dtype=float)
    M[np.abs(M) < rtol * np.abs(M).max(initial=0.0)] = 0.0
    return M


class LQTracking:
    """The LQ tracking problem of one scenario instance (see the module docstring).

    Parameters
    ----------
    inst : a built scenario (``Scenario.build()``).
    N : prediction horizon (default ``inst.scenario.horizon``).
    time_varying : linearise along the reference (new A_j, B_j, c_j every step).
    input_limits : add the rotor thrust limits (if the scenario has ``rotor_limits``).
    state_bounds : add the scenario's state bounds (if it declares any).
    soft : soften the state bounds (exact penalty ``rho``, plus ``rho_quad`` s^2 / 2).
    Nc / blocks : move blocking (control horizon, or explicit block lengths).
    Q, R, Qf : override the scenario's weights (full matrices).
    model_substeps : RK4 substeps of the time-varying prediction model.
    active_tol : a constraint counts as active within this distance of its bound (N for
        rotor thrusts, SI units for states).
    """

    def __init__(self, inst: ScenarioInstance, N: int | None = None, *, time_varying: bool = False,
                 input_limits: bool = True, state_bounds: bool = True, soft: bool = True,
                 rho: float | np.ndarray = DEFAULT_RHO,
                 rho_quad: float | np.ndarray = DEFAULT_RHO_QUAD,
                 Nc: int | None = None, blocks: Sequence[int] | None = None,
                 Q: np.ndarray | None = None, R: np.ndarray | None = None,
                 Qf: np.ndarray | None = None, model_substeps: int = 1,
                 active_tol: float = 1e-4, tension_floor: float | None = None,
                 tension_rows: str = "trim") -> None:
        self.inst = inst
        s = self.system = inst.system
        N = int(inst.scenario.horizon if N is None else N)
        if N < 1:
            raise ValueError(f"N: the horizon must be >= 1, got {N}")
        self.N, self.nx, self.nu, self.dt = N, s.nx, s.nu, inst.dt
        self.time_varying = bool(time_varying)
        self.x_trim, self.u_trim = (np.asarray(a, float).copy() for a in inst.trim)
        self.Q = np.asarray(inst.Q if Q is None else Q, float)
        self.R = np.asarray(inst.R if R is None else R, float)
        self.Qf = np.asarray(inst.Qf if Qf is None else Qf, float)
        self.active_tol = float(active_tol)
        if blocks is not None and Nc is not None:
            raise ValueError("Nc: give either Nc or blocks, not both")
        if Nc is not None:
            blocks = blocks_for_control_horizon(N, Nc)
        self.Nc = Nc

        # ---- the model
        self.A, self.B = (_prune(M) for M in s.linearize(self.x_trim, self.u_trim, dt=inst.dt))
        if self.time_varying:
            self._linearise_along_reference(model_substeps)
            A0, B0, c0 = self.linearization(0)
        else:
            A0, B0, c0 = self.A, self.B, None

        # ---- constraints: general rows C dx + D du <= d (rotor limits, cable tensions)
        cons: dict = {}
        rows_C, rows_D, rows_d, rows_soft = [], [], [], []
        self.has_input_limits = bool(input_limits and inst.scenario.rotor_limits)
        if self.has_input_limits:
            G, lo, hi = inst.actuators.input_constraints()
            G = _prune(G)
            f_trim = G @ self.u_trim
            rows_D += [G, -G]
            rows_d += [hi - f_trim, -(lo - f_trim)]
            rows_soft.append(np.zeros(2 * len(G), bool))  # physical limits: hard
            self._G, self._f_lo, self._f_hi = G, lo, hi
        self.tension_floor = tension_floor
        if tension_rows not in TENSION_ROWS:
            raise ValueError(f"tension_rows must be one of {TENSION_ROWS}, got {tension_rows!r}")
        self.tension_rows = tension_rows if tension_floor is not None else None
        if tension_floor is not None:
            Tx, Tu, T_trim = tension_linearisation(s, self.x_trim, self.u_trim)
            self._T_trim = T_trim
            # T_trim + Tx dx + Tu du >= floor T_trim, soft (with the state bounds' penalty):
            # a linearisation, and the plant may start where no input keeps every cable taut
            rows_C.append(-Tx)
            rows_D.append(-Tu)
            rows_d.append((1.0 - tension_floor) * T_trim)
            rows_soft.append(np.ones(len(T_trim), bool))
        if rows_d:
            nc = sum(len(d_) for d_ in rows_d)
            D = np.vstack(rows_D)
            C = np.zeros((nc, self.nx))
            if rows_C:
                C[nc - len(rows_C[0]):] = rows_C[0]
            cons.update(C=C, D=D, d=np.concatenate(rows_d))
        x_lo, x_hi = (np.asarray(a, float) for a in inst.state_bounds)
        self.bounded = np.isfinite(x_lo) | np.isfinite(x_hi)
        self.has_state_bounds = bool(state_bounds and self.bounded.any())
        if self.has_state_bounds:
            self.x_lo, self.x_hi = x_lo, x_hi
            cons.update(x_lb=x_lo - self.x_trim, x_ub=x_hi - self.x_trim)
            if soft:
                cons.update(soft_x=self.bounded.copy())
        else:
            self.x_lo = np.full(self.nx, -np.inf)
            self.x_hi = np.full(self.nx, np.inf)
        self.soft = bool(soft and self.has_state_bounds)
        soft_cd = np.concatenate(rows_soft) if rows_soft else np.zeros(0, bool)
        if soft_cd.any():
            cons["soft_cd"] = soft_cd
        if self.soft or soft_cd.any():
            cons.update(rho=rho, rho_quad=rho_quad)
        if blocks is not None:
            cons["blocks"] = list(blocks)

        dxr, dur = self.window(0)
        dx0 = np.asarray(inst.x0, float) - self.x_trim
        self.lq: LQData = tracking_lq(A0, B0, self.Q, self.R, self.Qf, dx0, dxr, dur, c=c0,
                                      N=N, **cons)
        self._qps: dict[str, ParametricQP] = {}
        self._stage: dict[str, int] = {}  # form -> step k whose matrices the QP holds
        self._rows_behind: set[str] = set()  # forms whose tension rows predate self.lq's
        # the tensions and their Jacobian over the horizon (tension_rows="plan"): generated to C
        # and compiled once (cached; measured 3.4 ms per step in CasADi's VM, two quads, N = 50),
        # called into preallocated arrays (the numpy <-> DM round trip took 0.42 of its 0.55 ms)
        self._T_map = None
        if self.tension_rows == "plan":
            from solvers.nlp.buffered import BufferedCall
            from solvers.nlp.codegen import compile_functions

            (T_jac,), _ = compile_functions(f"tension_jac_{s.n_quads}q", [_tension_jacobian(s)])
            self._T_map = BufferedCall(T_jac.map(N))

    # ---------------------------------------------------------------- the model
    def _linearise_along_reference(self, substeps: int) -> None:
        """Prepare the linearisation along the reference: computed lazily in chunks of
        ``_CHUNK`` samples (one compiled CasADi map) and kept, so every sample is
        differentiated once however many steps use it (~1.5 ms per sample, two quads)."""
        inst = self.inst
        self.model = DiscreteModel(self.system, inst.dt, substeps=substeps)
        Xr, _ = inst.state_ref
        T = self._T = len(Xr)
        nx, nu = self.nx, self.nu
        self._A_all = np.zeros((T, nx, nx))
        self._B_all = np.zeros((T, nx, nu))
        self._c_all = np.zeros((T, nx))
        self._done = np.zeros(T, dtype=bool)

    _CHUNK = 64

    def _ensure(self, idx: np.ndarray) -> None:
        missing = np.unique(idx[~self._done[idx]])
        if not missing.size:
            return
        Xr, Ur = self.inst.state_ref
        for start in np.unique(missing // self._CHUNK * self._CHUNK):
            sel = np.minimum(np.arange(start, start + self._CHUNK), self._T - 1)
            Fx, A, B = self.model.jacobians(Xr[sel], Ur[sel])
            dxr, dur = Xr[sel] - self.x_trim, Ur[sel] - self.u_trim
            c = Fx - self.x_trim - np.einsum("kij,kj->ki", A, dxr) - np.einsum("kij,kj->ki", B, dur)
            self._A_all[sel], self._B_all[sel], self._c_all[sel] = A, B, c
            self._done[sel] = True

    def linearization(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (N, nx, nx), B (N, nx, nu), c (N, nx)) of the window from step k (time-varying),
        or the trim pair broadcast with c = 0 (time-invariant)."""
        if not self.time_varying:
            N = self.N
            return (np.broadcast_to(self.A, (N,) + self.A.shape), np.broadcast_to(self.B, (N,) + self.B.shape),
                    np.zeros((N, self.nx)))
        idx = np.minimum(np.arange(k, k + self.N), self._T - 1)
        self._ensure(idx)
        return self._A_all[idx], self._B_all[idx], self._c_all[idx]

    def window(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Reference (dxr (N+1, nx), dur (N, nu)) in deviation coordinates from step k."""
        Xr, Ur = self.inst.ref_window(k, self.N + 1)
        return Xr - self.x_trim, Ur[: self.N] - self.u_trim

    # ---------------------------------------------------------------- QP forms
    def qp(self, form: str = "sparse") -> ParametricQP:
        """The ParametricQP of ``form``, compiled on first use and reused afterwards."""
        if form not in FORMS:
            raise ValueError(f"form: expected one of {FORMS}, got {form!r}")
        if form not in self._qps:
            varying = self.time_varying or self.tension_rows == "plan"
            self._qps[form] = self.lq.compile(form, dense_blocks=varying and form == "sparse")
            self._stage[form] = 0
        elif form in self._rows_behind:
            lq = self.lq
            self._qps[form].update_matrices(C=lq.C, D=lq.D, d=lq.d)
        self._rows_behind.discard(form)
        return self._qps[form]

    def relinearise_tensions(self, X: np.ndarray, U: np.ndarray) -> None:
        """Rows ``T(X_k, U_k) + Tx (x_k - X_k) + Tu (u_k - U_k) >= floor T_trim`` at the
        absolute trajectory (X (N+1, nx), U (N, nu)), e.g. the last plan shifted with X_0
        the measured state: the tensions are affine in u at a fixed state, so stage 0's row
        is exact. Written into ``self.lq``; a compiled form takes them when next used
        (:meth:`qp`), so a backend that takes ``lq_at`` (the LQ problem itself) does not pay
        for rewriting a QP it does not solve (``tension_rows="plan"``)."""
        if self.tension_rows != "plan":
            raise ValueError("relinearise_tensions needs tension_rows='plan'")
        T, J = self._T_map(X[:-1].T, U.T)  # views into the call's arrays, used before the next
        nT, nx = len(self._T_trim), self.nx
        J = J.reshape(nT, self.N, nx + self.nu).transpose(1, 0, 2)
        Tx, Tu = J[:, :, :nx], J[:, :, nx:]
        dX, dU = X[:-1] - self.x_trim, U - self.u_trim
        T0 = T.T - np.einsum("kij,kj->ki", Tx, dX) - np.einsum("kij,kj->ki", Tu, dU)  # T at dx = du = 0
        lq = self.lq
        C, D, d = lq.C.copy(), lq.D.copy(), lq.d.copy()
        C[:, -nT:], D[:, -nT:] = -Tx, -Tu
        d[:, -nT:] = T0 - self.tension_floor * self._T_trim
        self.lq = lq._with(C=C, D=D, d=d)
        self._rows_behind = set(self._qps)

    def _sync(self, form: str, k: int) -> bool:
        """Bring the time-varying QP of ``form`` to step k; True if its matrices changed."""
        qp = self.qp(form)
        if not self.time_varying or self._stage[form] == k:
            return False
        A, B, c = self.linearization(k)
        qp.update_matrices(A=A, B=B, c=c)
        self._stage[form] = k
        return True

    def params(self, k: int, x: np.ndarray) -> dict:
        """The parameter values of step k at plant state x (deviation coordinates)."""
        dxr, dur = self.window(k)
        return {"x0": np.asarray(x, float) - self.x_trim, "x_ref": dxr, "u_ref": dur}

    def problem(self, k: int, x: np.ndarray, form: str = "sparse") -> qpsolvers.Problem:
        """The QP of step k at state x. Time-invariant: the SAME matrix objects every call
        (only vectors change). Time-varying: matrices that changed are new objects with the
        same sparsity (so identity-caching backends see the change and update values)."""
        qp = self.qp(form)
        changed = self._sync(form, k)
        prob = qp.problem(**self.params(k, x))
        if changed:  # ParametricQP rewrote them in place: hand over fresh objects
            if form == "sparse":
                prob.A = qp.A.copy()
            else:
                prob.P = qp.P.copy()
                if qp.G is not None:
                    prob.G = qp.G.copy()
        return prob

    def lq_at(self, k: int, x: np.ndarray) -> LQData:
        """The LQData of step k at state x (for backends that take the OCP itself)."""
        p = self.params(k, x)
        lq = self.lq
        q = -np.matmul(lq.Q, p["x_ref"][..., None])[..., 0]
        r = -np.matmul(lq.R, p["u_ref"][..., None])[..., 0]
        fields = dict(x0=p["x0"], q=q, r=r, x_ref=p["x_ref"], u_ref=p["u_ref"])
        if self.time_varying:
            A, B, c = self.linearization(k)
            fields.update(A=np.ascontiguousarray(A), B=np.ascontiguousarray(B), c=np.ascontiguousarray(c))
        return lq._with(**fields)

    # ---------------------------------------------------------------- solutions
    def unpack(self, z: np.ndarray, form: str = "sparse", k: int | None = None,
               x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Absolute (X (N+1, nx), U (N, nu)) from a solution z of ``form``. ``k``/``x`` name
        the step and state it solved (default: the last ``problem()`` call of the form)."""
        qp = self.qp(form)
        if k is not None:
            self._sync(form, k)
        x0 = None if x is None else np.asarray(x, float) - self.x_trim
        dX, dU = qp.unpack(z, x0=x0)
        return dX + self.x_trim, dU + self.u_trim

    def pack(self, X: np.ndarray, U: np.ndarray, form: str = "sparse") -> np.ndarray:
        """z of ``form`` from an absolute trajectory (inverse of unpack; slacks minimal)."""
        return self.qp(form).pack(np.asarray(X) - self.x_trim, np.asarray(U) - self.u_trim)

    def slacks(self, z: np.ndarray, form: str = "sparse") -> np.ndarray:
        """The slacks of the softened rows in a solution z of ``form`` (empty without soft rows)."""
        return self.qp(form).slacks(z)

    def shift(self, X: np.ndarray, U: np.ndarray, k: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The plan one step later: drop the first stage, repeat the last input and
        propagate the last state with the prediction model of step k + 1 (the warm start)."""
        dX, dU = np.asarray(X) - self.x_trim, np.asarray(U) - self.u_trim
        A, B, c = self.linearization(0 if k is None else k + 1)
        dU2 = np.vstack([dU[1:], dU[-1:]])
        last = A[-1] @ dX[-1] + B[-1] @ dU2[-1] + c[-1]
        dX2 = np.vstack([dX[1:], last[None]])
        return dX2 + self.x_trim, dU2 + self.u_trim

    def active_constraints(self, X: np.ndarray, U: np.ndarray) -> dict[str, int]:
        """Number of active (or violated) constraints of a plan: rotor-thrust rows (each
        rotor at its lower or upper limit, stages 0..N-1) and state bounds (stages 1..N),
        within ``active_tol``; ``"u0"`` counts the first input's rotor rows alone."""
        tol = self.active_tol
        out = {"input": 0, "state": 0, "u0": 0}
        if self.has_input_limits:
            f = np.asarray(U) @ self._G.T
            act = (f <= self._f_lo + tol) | (f >= self._f_hi - tol)
            out["input"], out["u0"] = int(act.sum()), int(act[0].sum())
        if self.has_state_bounds:
            Xs = np.asarray(X)[1:]
            with np.errstate(invalid="ignore"):
                act = (Xs >= self.x_hi - tol) | (Xs <= self.x_lo + tol)
            out["state"] = int(act[:, self.bounded].sum())
        out["total"] = out["input"] + out["state"]
        return out

    def state_violation(self, X: np.ndarray) -> float:
        """Largest excursion of x_1..x_N of a plan beyond the state bounds (0 inside)."""
        if not self.has_state_bounds:
            return 0.0
        Xs = np.asarray(X)[1:]
        return float(max(0.0, np.max(np.maximum(Xs - self.x_hi, self.x_lo - Xs))))

    def solve_riccati(self, k: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The unconstrained optimum of step k (constraints and blocking ignored) by the
        Riccati recursion: absolute (X, U)."""
        lq = self.lq_at(k, x)
        lq = lq._with(u_lb=None, u_ub=None, x_lb=None, x_ub=None, C=None, D=None, d=None,
                      blocks=None)
        X, U, _ = solve_riccati(lq)
        return X + self.x_trim, U + self.u_trim

    def __repr__(self) -> str:
        kind = "time-varying" if self.time_varying else "time-invariant"
        return (f"LQTracking({self.inst.scenario.name!r}, N={self.N}, {kind}, "
                f"input_limits={self.has_input_limits}, state_bounds={self.has_state_bounds}, "
                f"soft={self.soft}, blocks={self.lq.blocks})")


def _tension_jacobian(system):
    """CasADi (x, u) -> (T, dT/d(x, u)) of the cable tensions (``PayloadSystem.f_tensions``,
    no disturbance)."""
    import casadi as ca

    x, u = ca.SX.sym("x", system.nx), ca.SX.sym("u", system.nu)
    T = system.f_tensions(x, u, ca.DM.zeros(system.nw))
    return ca.Function("T_jac", [x, u], [T, ca.jacobian(T, ca.vertcat(x, u))])


def tension_linearisation(system: PayloadSystem, x_trim: np.ndarray, u_trim: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(dT/dx, dT/du, T) of the cable tensions at the trim: the taut-cable rows of the
    linear MPC (``tension_rows="trim"``)."""
    T0, J = (np.asarray(a, float) for a in _tension_jacobian(system)(x_trim, u_trim))
    return _prune(J[:, :system.nx]), _prune(J[:, system.nx:]), T0.ravel()
