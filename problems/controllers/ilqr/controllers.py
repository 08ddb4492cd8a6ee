"""The ILQR controllers: ``ilqr`` (planned offline, tracked with the plan's gains) and
``ilqr_rh`` (receding horizon, warm-started from the shifted previous policy).
"""
from __future__ import annotations

import numpy as np

from problems.controllers.base import ControlOutput, Controller

from .planning import (
    ILQR_RH_SCHEMA,
    ILQR_SCHEMA,
    _check_backend,
    _fallback,
    _iterations,
    make_ilqr,
    plan_info,
    plan_scenario,
)
from .results import ILQRSolution


class ILQRController(Controller):
    """ILQR planned offline over the scenario, tracked with the plan's time-varying gains."""

    name = "ilqr"
    description = ("iterative LQR planned offline over the scenario (LQR nominal first), "
                   "tracked with its time-varying gains")
    uses_backend = True
    default_backend = "riccati"
    uses_horizon = False  # plans over the whole scenario (or plan_steps): no prediction horizon
    options_schema = ILQR_SCHEMA

    def setup(self) -> None:
        """Plan the whole scenario (or ``plan_steps``) once, before the loop."""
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
    """Receding-horizon ILQR: a few iterations per step from the shifted previous policy."""

    name = "ilqr_rh"
    description = "receding-horizon iterative LQR, warm-started from the shifted previous policy"
    uses_backend = True
    default_backend = "riccati"
    options_schema = ILQR_RH_SCHEMA
    # its subproblems are ilqr's LQ problems, swept for ilqr (the default suite's backend
    # sweep of ilqr_rh took 41 s of 258 s, measured)
    sweep_in_default = False

    def setup(self) -> None:
        """Build the ILQR (model, weights, backend session) for the horizon."""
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
        """Close the ILQR's backend session."""
        self.ilqr.close()
