"""Constrained linear MPC (thesis section 5.2): "lmpc" about the trim and "ltv_mpc"
linearised along the reference.

Each controller builds its :class:`problems.lq_tracking.LQTracking` problem once (the QP
form its backend wants is compiled in ``setup``) and opens one solver session
(``solvers.open_session(backend, settings)``) that it re-solves every step with the new
initial state and reference window; "ltv_mpc" also hands over new A_j, B_j, c_j with the
same sparsity. The first input of the plan is applied (receding horizon).

Warm starts: backends that warm-start (the session's ``warm_starts``) get the previous
plan shifted by one step (dropped first stage, last input repeated, last state propagated
by the model), primal and, where the layout allows it (sparse form, no move blocking),
the equally shifted multipliers; the others are solved cold. Option ``warm_start``:
"auto" (that), "shifted" (always pass the shifted plan), "previous" (the session's own
previous solution, unshifted), "none".

A failed solve (status other than optimal/inaccurate, or no finite x) never ends the
loop: the controller applies the previous plan's input for this step (the plan shifted by
the steps since it was computed; its last input past its end), or the trim input if no
plan exists yet, and records the failure. Per step ``ControlOutput.info`` holds: status,
fallback ("", "plan" or "trim"), message, n_active (active constraints over the plan:
input rows, state bounds), n_active_u0 (rotor rows of the applied input), max_slack (the
largest soft-constraint slack of the plan, 0 without soft constraints), plan_violation
(the largest excursion of the planned states beyond the state bounds: at most max_slack
up to the solver's tolerance), form. The same
dicts are kept in ``self.log`` (bench.sim does not store ``info``).

Options: N (default: the scenario's horizon), Nc or blocks (move blocking), soft, rho,
rho_quad, input_limits, state_bounds, form ("sparse"/"condensed", default: the
backend's preference), warm_start, time_limit (s per solve), isolate (solve in a worker
process: a hard time limit and crash isolation), model_substeps (ltv_mpc), active_tol.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from problems.controllers.base import ControlOutput, Controller
from problems.lq_tracking import DEFAULT_RHO, LQTracking
from solvers.types import QPResult, Status

_USABLE = (Status.OPTIMAL, Status.INACCURATE)
_WARM = ("auto", "shifted", "previous", "none")


class LMPCController(Controller):
    name = "lmpc"
    description = "constrained linear MPC about the trim (rotor limits, soft state bounds), any QP backend"
    uses_backend = True
    default_backend = "osqp"
    time_varying = False

    def setup(self) -> None:
        o = dict(self.options)
        N = o.pop("N", o.pop("horizon", None))
        self.warm_mode = o.pop("warm_start", "auto")
        if self.warm_mode not in _WARM:
            raise ValueError(f"warm_start: expected one of {_WARM}, got {self.warm_mode!r}")
        form = o.pop("form", None)
        time_limit = o.pop("time_limit", None)
        isolate = bool(o.pop("isolate", False))
        known = {"Nc", "blocks", "soft", "rho", "rho_quad", "input_limits", "state_bounds",
                 "model_substeps", "active_tol"}
        unknown = set(o) - known
        if unknown:
            raise ValueError(f"controller {self.name!r}: unknown options {sorted(unknown)}; "
                             f"known: N, form, warm_start, time_limit, isolate, {', '.join(sorted(known))}")
        o.setdefault("rho", DEFAULT_RHO)
        self.ocp = LQTracking(self.inst, N, time_varying=self.time_varying, **o)
        self.N = self.ocp.N

        from solvers import open_session  # the solver layer's session API

        self.session = open_session(self.backend, self.settings, time_limit=time_limit, isolate=isolate)
        self.accepts = getattr(self.session, "accepts", "qp")
        self.form = "sparse" if self.accepts == "lq" else (form or getattr(self.session, "lq_form", "sparse"))
        self.ocp.qp(self.form)  # compile now: part of the timed setup
        self._shift_duals = self.form == "sparse" and self.ocp.lq.blocks is None
        self._plan: tuple[np.ndarray, np.ndarray] | None = None  # absolute (X, U)
        self._plan_k = -1
        self._last_ok: QPResult | None = None
        self.log: list[dict] = []
        self.n_failures = 0

    # ---------------------------------------------------------------- warm start
    def _warm(self, k: int) -> Any:
        mode = self.warm_mode
        if mode == "none":
            return False
        if mode == "previous":
            return True
        if self.accepts == "lq" or self._plan is None:
            return None if mode == "auto" else False
        if mode == "auto" and not getattr(self.session, "warm_starts", False):
            return False
        X, U = self._plan
        for j in range(self._plan_k, k):
            X, U = self.ocp.shift(X, U, j)
        z = self.ocp.pack(X, U, self.form)
        if not self._shift_duals or self._last_ok is None or k - self._plan_k != 1:
            return z
        return self._shifted_result(z, self._last_ok)

    def _shifted_result(self, z: np.ndarray, last: QPResult) -> QPResult:
        """The previous solution with primal and multipliers moved one stage earlier
        (sparse form without blocking: every block of z, y, z_box and the rows of G is
        stage-major with the same count per stage)."""
        qp = self.ocp.qp(self.form)
        N = self.N

        def shift(v: np.ndarray | None, blocks: list[int]) -> np.ndarray | None:
            if v is None or v.shape != (sum(blocks),):
                return None
            out, p = np.empty_like(v), 0
            for n in blocks:
                seg = v[p:p + n].reshape(N, -1)
                out[p:p + n] = np.vstack([seg[1:], seg[-1:]]).ravel()
                p += n
            return out

        nz = N * (self.ocp.nx + self.ocp.nu)
        vblocks = [nz] + ([qp.n_slack] if qp.n_slack else [])
        gblocks = []
        if qp.G is not None:
            ocp = self.ocp
            gblocks = [N * ocp.lq.nc]  # C/D rows, then the soft upper rows, then the lower
            if ocp.soft:
                gblocks += [N * int(np.sum(ocp.bounded & np.isfinite(ocp.x_hi))),
                            N * int(np.sum(ocp.bounded & np.isfinite(ocp.x_lo)))]
            gblocks = [b for b in gblocks if b]
            if sum(gblocks) != qp.n_ineq:  # an unexpected layout: primal only
                return QPResult(backend=last.backend, status=Status.OPTIMAL, found=True, x=z)
        return QPResult(backend=last.backend, status=Status.OPTIMAL, found=True, x=z,
                        y=shift(last.y, [N * self.ocp.nx]),
                        z=shift(last.z, gblocks) if gblocks else last.z,
                        z_box=shift(last.z_box, vblocks))

    # ---------------------------------------------------------------- one step
    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        ocp = self.ocp
        if self.accepts == "lq":
            problem = ocp.lq_at(k, x)
        else:
            problem = ocp.problem(k, x, self.form)
        try:
            warm = self._warm(k)
        except Exception:  # a warm start is an optimisation: never let it end the loop
            warm = False
        res = self.session.solve(problem, warm_start=warm)
        info: dict[str, Any] = {"status": str(res.status), "fallback": "", "message": "",
                                "form": self.form, "k": k}
        z = res.x
        ok = (res.status in _USABLE and z is not None and z.shape == (ocp.qp(self.form).n_vars,)
              and bool(np.all(np.isfinite(z))))
        if ok:
            X, U = ocp.unpack(z, self.form, x=x)
            ok = bool(np.all(np.isfinite(U)))
        if ok:
            self._plan, self._plan_k, self._last_ok = (X, U), k, res
            act = ocp.active_constraints(X, U)
            info.update(n_active=act["total"], n_active_input=act["input"],
                        n_active_state=act["state"], n_active_u0=act["u0"],
                        max_slack=float(max(0.0, ocp.slacks(z, self.form).max(initial=0.0))),
                        plan_violation=ocp.state_violation(X))
            u = U[0].copy()
        else:
            self.n_failures += 1
            info["message"] = f"{res.status}: {res.message}"[:300]
            if self._plan is not None:
                j = min(k - self._plan_k, self.N - 1)
                u = self._plan[1][j].copy()
                info["fallback"] = "plan"
            else:
                u = ocp.u_trim.copy()
                info["fallback"] = "trim"
            info.update(n_active=np.nan, n_active_input=np.nan, n_active_state=np.nan,
                        n_active_u0=np.nan, max_slack=np.nan, plan_violation=np.nan)
        self.log.append(info)
        return ControlOutput(u=u, results=[res], info=info)

    def close(self) -> None:
        session = getattr(self, "session", None)
        if session is not None:
            session.close()
            self.session = None


class LTVMPCController(LMPCController):
    name = "ltv_mpc"
    description = ("constrained linear time-varying MPC: the RK4 model linearised along the "
                   "reference (new A_k, B_k, c_k every step), any QP backend")
    time_varying = True
