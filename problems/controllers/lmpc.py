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
previous solution, unshifted), "none". In the sparse form without blocking the shift
works on the solution vectors themselves (stage-major blocks), a few slices per step.

A solve is applied only if the suite's verification accepts it (``self.accept(result)``:
status optimal, finite x, residuals within the accuracy profile's tolerance; see
``base.verified``). Anything else never ends the loop: the controller applies the
previous plan's input for this step (the plan shifted by the steps since it was computed;
its last input past its end), or the trim input if no plan exists yet, and records the
failure. Per step ``ControlOutput.info`` holds: status (the solver's own), fallback ("",
"plan" or "trim"), message (for a fallback: why, the solver's message or the residuals
that failed verification), n_active (active constraints over the plan: input rows, state
bounds), n_active_u0 (rotor rows of the applied input), max_slack (the largest
soft-constraint slack of the plan, 0 without soft constraints), plan_violation (the
largest excursion of the planned states beyond the state bounds: at most max_slack up to
the solver's tolerance), form. n_active*, max_slack and plan_violation are computed
after the step's clock stops (``ControlOutput.details``, which bench.sim calls; a direct
caller calls it too). The same dicts are kept in ``self.log`` (bench.sim does not store
``info``).

Options (``options_schema``): Nc or blocks (move blocking), soft, rho, rho_quad,
input_limits, state_bounds, cable_tension and tension_floor (the taut-cable rows of
``problems.lq_tracking``), form ("sparse"/"condensed", default: the backend's
preference), warm_start, time_limit (s per solve), isolate (solve in a worker process: a
hard time limit and crash isolation), model_substeps (ltv_mpc), active_tol. The horizon
is the controller's ``horizon`` (option N is its alias, consumed by the base class).
"""
from __future__ import annotations

import functools

from typing import Any

import numpy as np

from problems.controllers.base import ControlOutput, Controller
from problems.controllers.options import Option
from problems.lq_tracking import DEFAULT_RHO, DEFAULT_RHO_QUAD, FORMS, LQTracking
from solvers.types import QPResult, Status, all_finite

_WARM = ("auto", "shifted", "previous", "none")


def _blocks(value: Any) -> None:
    if not all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in value):
        raise ValueError("block lengths must be positive integers summing to the horizon")


def _weight(value: Any) -> None:
    if isinstance(value, list) and not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                           for v in value):
        raise ValueError("a list of weights must hold numbers (nx + nc of them)")


LMPC_SCHEMA: dict[str, Option] = {
    "Nc": Option(int, None, "control horizon: Nc - 1 free moves, the last held to the horizon's end",
                 low=1),
    "blocks": Option(list, None, "explicit move blocks (lengths summing to the horizon)", check=_blocks),
    "soft": Option(bool, True, "soften the state bounds (exact penalty rho, plus rho_quad s^2/2)"),
    "rho": Option((float, list), DEFAULT_RHO, "linear slack weight (scalar or nx + nc values)",
                  low=0.0, low_open=True, check=_weight),
    "rho_quad": Option((float, list), DEFAULT_RHO_QUAD, "quadratic slack weight", low=0.0,
                       check=_weight),
    "input_limits": Option(bool, True, "the rotor thrust limits as hard rows"),
    "state_bounds": Option(bool, True, "the scenario's state bounds"),
    "form": Option(str, None, "QP form handed to a QP backend (default: the backend's preference)",
                   choices=FORMS),
    "warm_start": Option(str, "auto", "what a warm-starting backend starts from", choices=_WARM),
    "time_limit": Option(float, None, "seconds per solve (a verdict; hard with isolate)",
                         low=0.0, low_open=True),
    "isolate": Option(bool, False, "solve in a worker process (hard time limit, crash isolation)"),
    "model_substeps": Option(int, 1, "RK4 substeps of the time-varying prediction model", low=1),
    # Off by default (the thesis' LMPC; its plant has rigid links); Table 5.2's scenarios turn
    # them on (Scenario.controller_options, problems/scenarios/ch5.py), as the NMPC keeps its
    # cables taut: without them every LMPC backend slackens a cable at step 28-30 of both
    # Table 5.2 approaches, which ends the run (problems.domain). Measured on t5.2-spiral/-eight,
    # N = 50, 1500 steps: rows linearised once about the trim ("trim") do not help (at beta1 =
    # 70 deg the linear tension is 0.48 N where the plant's is -0.08 N; slack at step 28);
    # relinearised along the last plan ("plan") with the NMPC's floor 0.1 the run still
    # slackens at step 41 (the linear model's prediction error on the approach); with floor 0.3
    # both loops complete with riccati+piqp (0 failed solves) and acados/hpipm (2 and 1).
    "cable_tension": Option(bool, False, "keep every cable taut: the tensions (linearised, see tension_rows) >= "
                            "tension_floor x their trim value (soft rows, stages 0..N-1)"),
    "tension_floor": Option(float, 0.3, "the tension bound as a fraction of each cable's trim tension",
                            low=0.0),
    "tension_rows": Option(str, "plan", "the taut-cable rows linearised every step along the last plan "
                           "from the measured state, or once about the trim", choices=("plan", "trim")),
    "active_tol": Option(float, 1e-4, "distance to a bound within which a constraint counts as active",
                         low=0.0, low_open=True),
}


class LMPCController(Controller):
    """Constrained linear MPC about the trim: one LQ tracking problem re-solved every step by
    any QP or LQ backend, warm-started from the shifted plan (module docstring)."""

    name = "lmpc"
    description = "constrained linear MPC about the trim (rotor limits, soft state bounds), any QP backend"
    uses_backend = True
    # riccati+piqp: the Riccati solution screened against the rows, an active set on the same
    # factorisation, PIQP when both fail; measured (t5.1-spiral, N = 50, 1500 steps) 2.7 ms
    # median against 63 ms for PIQP alone, every step certified (tests/benchmarks/
    # test_lmpc_peers.py: 2.4 ms against 7.6 ms for the plain Riccati recursion). OSQP at its
    # own tolerances fails the suite's verification on this QP every step (dual residual 4.7,
    # gap 1.4) and hits its iteration limit at "low" to "high" there
    default_backend = "riccati+piqp"
    time_varying = False
    options_schema = LMPC_SCHEMA

    def setup(self) -> None:
        """Build the LQ tracking problem, open the solver session and compile the QP form
        (part of the timed setup)."""
        o = {k: v for k, v in self.options.items() if v is not None}
        self.warm_mode = o.pop("warm_start")
        form = o.pop("form", None)
        time_limit = o.pop("time_limit", None)
        isolate = o.pop("isolate")
        floor = o.pop("tension_floor")
        o["tension_floor"] = floor if o.pop("cable_tension") else None
        self.ocp = LQTracking(self.inst, self.horizon, time_varying=self.time_varying, **o)
        self.N = self.ocp.N

        from solvers import open_session  # the solver layer's session API

        self.session = open_session(self.backend, self.settings, time_limit=time_limit, isolate=isolate)
        self.accepts = getattr(self.session, "accepts", "qp")
        self.form = "sparse" if self.accepts == "lq" else (form or getattr(self.session, "lq_form", "sparse"))
        qp = self.ocp.qp(self.form)  # compile now: part of the timed setup
        self.session.prepare(qp)  # and the backend's build where it has one (acados' generated solver)
        self._layout = _StageLayout.of(qp) if self.form == "sparse" else None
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
        lay, last = self._layout, self._last_ok
        if lay is None:  # condensed form or move blocking: shift the trajectories
            X, U = self._plan
            for j in range(self._plan_k, k):
                X, U = self.ocp.shift(X, U, j)
            return self.ocp.pack(X, U, self.form)
        z = last.x
        for j in range(self._plan_k, k):
            z = lay.shift_primal(z, *self._last_stage_model(j + 1))
        if k - self._plan_k != 1:
            return z
        return QPResult(backend=last.backend, status=Status.OPTIMAL, found=True, x=z,
                        y=lay.shift(last.y, lay.y_blocks), z=lay.shift(last.z, lay.g_blocks),
                        z_box=lay.shift(last.z_box, lay.v_blocks))

    def _last_stage_model(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) of the last stage of step k's window (deviation coordinates)."""
        if not self.time_varying:
            return self.ocp.A, self.ocp.B, None
        A, B, c = self.ocp.linearization(k)
        return A[-1], B[-1], c[-1]

    # ---------------------------------------------------------------- one step
    def _relinearise(self, k: int, x: np.ndarray) -> None:
        """The taut-cable rows along the last plan shifted to step k, X_0 the measured state
        (no plan yet: the measured state held, the trim input)."""
        ocp = self.ocp
        if self._plan is None:
            X, U = np.tile(x, (self.N + 1, 1)), np.tile(ocp.u_trim, (self.N, 1))
        else:
            X, U = self._plan
            for j in range(self._plan_k, k):
                X, U = ocp.shift(X, U, j)
            X = X.copy()
        X[0] = x
        ocp.relinearise_tensions(X, U)

    def control(self, k: int, x: np.ndarray) -> ControlOutput:
        """Solve step k's QP from state x and apply the plan's first input; a solve that fails
        verification falls back to the previous plan (or the trim input)."""
        ocp = self.ocp
        if ocp.tension_rows == "plan":
            self._relinearise(k, x)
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
        ok = self.accept(res)
        if ok:
            if res.extra.get("form") == self.form and "X" in res.extra:  # the session unpacked it
                X, U = res.extra["X"] + ocp.x_trim, res.extra["U"] + ocp.u_trim
            else:
                X, U = ocp.unpack(res.x, self.form, x=x)
            ok = all_finite(U)
        deferred = None
        if ok:
            self._plan, self._plan_k, self._last_ok = (X, U), k, res
            deferred = functools.partial(self._plan_diagnostics, X, U, res.x)
            u = U[0].copy()
        else:
            self.n_failures += 1
            info["message"] = _why(res)[:300]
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
        return ControlOutput(u=u, results=[res], info=info, deferred=deferred)

    def _plan_diagnostics(self, X: np.ndarray, U: np.ndarray, z: np.ndarray) -> dict[str, Any]:
        """The applied plan's active constraints, largest slack and state-bound excursion."""
        ocp = self.ocp
        act = ocp.active_constraints(X, U)
        return dict(n_active=act["total"], n_active_input=act["input"], n_active_state=act["state"],
                    n_active_u0=act["u0"], max_slack=float(max(0.0, ocp.slacks(z, self.form).max(initial=0.0))),
                    plan_violation=ocp.state_violation(X))

    def close(self) -> None:
        """Close the solver session."""
        session = getattr(self, "session", None)
        if session is not None:
            session.close()
            self.session = None


def _why(res: QPResult) -> str:
    """Why a solve was not applied: the solver's word, or the residuals that failed."""
    if res.status is not Status.OPTIMAL or res.x is None:
        return f"{res.status}: {res.message}"
    return (f"not verified at profile {res.settings!r}: primal residual {res.primal_residual:.2e}, "
            f"dual residual {res.dual_residual:.2e}, duality gap {res.duality_gap:.2e}, "
            f"cost error {res.cost_error:.2e} ({res.message})")


class _StageLayout:
    """The sparse form's vectors as stage-major blocks, so that a solution can be moved one
    stage earlier by slicing: z = [(u_k, x_k+1) for k < N, state slacks (N per component),
    C/D-row slacks (N per row)], y one block of nx per stage, G rows in blocks of N rows
    (C/D rows, then the soft upper rows, then the soft lower rows). ``of`` returns None when
    a block's length is not a multiple of N (move blocking, stage-dependent bounds)."""

    def __init__(self, N: int, nx: int, nu: int, v_blocks: list[int], g_blocks: list[int]):
        self.N, self.nx, self.nu = N, nx, nu
        self.v_blocks, self.g_blocks, self.y_blocks = v_blocks, g_blocks, [N * nx]

    @classmethod
    def of(cls, qp: Any) -> "_StageLayout | None":
        lq = qp.lq
        N, nx, nu = lq.N, lq.nx, lq.nu
        if lq.blocks is not None:
            return None
        soft = qp._soft
        v_blocks = [N * (nx + nu), soft.nsx, soft.ns - soft.nsx]
        g = qp.g_blocks
        blocks = [b for b in v_blocks + g if b]
        if any(b % N for b in blocks):
            return None
        return cls(N, nx, nu, [b for b in v_blocks if b], [b for b in g if b])

    def shift(self, v: np.ndarray | None, blocks: list[int]) -> np.ndarray | None:
        """v with every block moved one stage earlier, its last stage repeated."""
        if v is None or v.shape != (sum(blocks),):
            return None
        out, p, N = np.empty_like(v), 0, self.N
        for n in blocks:
            seg = v[p:p + n].reshape(N, -1)
            dst = out[p:p + n].reshape(N, -1)
            dst[:-1] = seg[1:]
            dst[-1] = seg[-1]
            p += n
        return out

    def shift_primal(self, z: np.ndarray, A: np.ndarray, B: np.ndarray, c: np.ndarray | None
                     ) -> np.ndarray:
        """The plan one stage later: last input repeated, last state propagated by (A, B, c)."""
        out = self.shift(z, self.v_blocks)
        nx, nu = self.nx, self.nu
        stages = out[: self.N * (nx + nu)].reshape(self.N, nx + nu)
        x_last = A @ stages[-2, nu:] + B @ stages[-1, :nu]
        stages[-1, nu:] = x_last if c is None else x_last + c
        return out


class LTVMPCController(LMPCController):
    """Constrained linear time-varying MPC: lmpc with the model linearised along the
    reference (new A_k, B_k, c_k every step, the same sparsity)."""

    name = "ltv_mpc"
    description = ("constrained linear time-varying MPC: the RK4 model linearised along the "
                   "reference (new A_k, B_k, c_k every step), any QP backend")
    time_varying = True
    sweep_in_default = False  # lmpc's QP class with new matrices per step: lmpc's sweep covers it
