"""Closed-loop simulation: a controller acting every dt on the nonlinear plant.

Zero-order hold on the input, RK4 with substeps between control instants, rotor-level
saturation through the mixers, additive disturbances. Every step is recorded; a failing
controller or a diverging plant ends the run with that status, never with an exception.

Python's cyclic garbage collector never traverses the setup's objects during the loop
(:class:`_SetupFrozen`): a collection that falls inside a control call is timed as the
controller's, whichever it is, and a full one of that heap took tens of milliseconds.

Every step that solved something gets the suite's verdict (:func:`step_verdict`), kept
apart from the solver's claim (``solve_status``): a step's solve is verified when every
solve it made passes ``controller.accept`` (``problems.controllers.base.verified``:
``QPResult.success`` at the run's profile) and no fallback input was applied. Anything else
is a failed solve: a rejected answer (whatever status the solver claimed), a non-finite
x, a fallback.
"""
from __future__ import annotations

import gc
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from problems.controllers.base import ControlOutput, Controller
from problems.domain import Domain, domain_violation
from problems.scenarios import ScenarioInstance
from solvers.types import Status

SOLVE_FIELDS = ("solve_time", "setup_time", "wall_time", "verify_time", "iterations", "primal_residual",
                "dual_residual", "duality_gap", "cost_error", "objective")
VERIFIED, NO_SOLVE = "verified", "none"  # step verdicts besides the failure categories
OPTIMAL_UNVERIFIED = "optimal_unverified"  # the solver claimed optimal, the suite's check refused it
FALLBACK = "fallback"  # every solve passed, yet the controller applied a fallback input


class _SetupFrozen:
    """The closed loop with every object alive at its start frozen (``gc.freeze``, a
    constant-time move; ``gc.unfreeze`` on exit, also when a controller raises), so that
    the cyclic garbage collector, left running, never traverses the setup's objects (CasADi's,
    the generated solvers', the stores') inside a timed control call. Measured (t5.2-eight,
    ``nmpc_rti`` through ``rti/acados/hpipm``, two controllers in one process): generation-2
    collections of that heap took 22 and 40 ms, the second inside a control call of 5 ms,
    which then counted 46 ms. Frozen, one controller, 300 steps through ``simulate``: 39
    collections of at most 0.33 ms (not frozen: 40 of at most 1.7 ms). Collection stays on,
    so that the loop's own garbage does not pile up."""

    def __enter__(self) -> "_SetupFrozen":
        gc.freeze()
        return self

    def __exit__(self, *exc: object) -> None:
        gc.unfreeze()


@dataclass
class Trace:
    """Everything one closed-loop run recorded, one row per control step."""

    scenario: str
    controller: str
    backend: str | None
    settings: str
    t: np.ndarray  # (K+1,)
    x: np.ndarray  # (K+1, nx) plant states
    x_ref: np.ndarray  # (K+1, nx)
    u_cmd: np.ndarray  # (K, nu) what the controller asked for
    u_applied: np.ndarray  # (K, nu) what the rotors delivered (+ thrust disturbances)
    controller_time: np.ndarray  # (K,) wall time of each control() call
    solve_status: list[str]  # (K,) the solver's own status of the step's solve ("none" without a solve)
    solves: dict[str, np.ndarray]  # SOLVE_FIELDS and "verified" (1/0) -> (K,) arrays, NaN without a solve
    n_solves: np.ndarray  # (K,) solves per step (ILQR iterates)
    setup_time: float
    step_info: dict[str, np.ndarray] = field(default_factory=dict)  # numeric ControlOutput.info -> (K,)
    status: str = "completed"  # completed, error, diverged
    message: str = ""
    info: dict = field(default_factory=dict)
    # (K,) the suite's verdict per step: "verified", "none" (no solve) or the failure category
    solve_verdict: list[str] = field(default_factory=list)

    @property
    def n_steps(self) -> int:
        """The number of control steps recorded (fewer than asked when the run ended early)."""
        return len(self.u_cmd)


def step_verdict(controller: Controller, out: ControlOutput) -> str:
    """The suite's verdict on a step's solves: ``VERIFIED``, ``NO_SOLVE``, or why it failed.

    The failure category is the solver's status of the first solve ``controller.accept``
    refuses, ``OPTIMAL_UNVERIFIED`` where that status is optimal (an answer the solver
    claimed and the check refused: NaN, a wrong point, an uncertified optimum), or
    ``FALLBACK`` when every solve passed (or none was reported) but the controller still
    applied a fallback input.
    """
    fallback = bool((out.info or {}).get("fallback"))
    if not out.results:
        return FALLBACK if fallback else NO_SOLVE
    for r in out.results:
        if not controller.accept(r):
            return OPTIMAL_UNVERIFIED if r.status is Status.OPTIMAL else str(r.status)
    return FALLBACK if fallback else VERIFIED


def simulate(inst: ScenarioInstance, controller: Controller, *, substeps: int = 4,
             n_steps: int | None = None, domain: Domain = Domain()) -> Trace:
    """Run `controller` on the scenario's plant from its initial state; the run ends as
    ``diverged`` with the reason as soon as the plant leaves the model's domain
    (:func:`problems.domain.domain_violation`: a flipped quad, a quad below the payload, a
    slack cable, the payload far from its reference, a non-finite state). The plant is
    ``inst.plant`` (the controllers' model ``inst.system`` unless the scenario declares a
    model mismatch)."""
    s = inst.plant
    K = inst.n_steps if n_steps is None else int(n_steps)
    dt = inst.dt
    stepper = s.stepper(substeps)
    X = np.full((K + 1, s.nx), np.nan)
    U_cmd = np.full((K, s.nu), np.nan)
    U_app = np.full((K, s.nu), np.nan)
    ctl_time = np.full(K, np.nan)
    n_solves = np.zeros(K, dtype=int)
    status_list = [NO_SOLVE] * K
    verdicts = [NO_SOLVE] * K
    solves = {f: np.full(K, np.nan) for f in (*SOLVE_FIELDS, "verified")}
    step_info: dict[str, np.ndarray] = {}
    X[0] = x = inst.x0
    status, message, k_done = "completed", "", K
    disturbances = inst.scenario.disturbances
    saturate = inst.scenario.rotor_limits
    w = np.zeros(s.nw)
    x_ref, _ = inst.ref_window(0, K + 1)
    ref_pos = x_ref[:, 0:6:2]  # payload position (interleaved state: xP, dxP, yP, ...)
    with _SetupFrozen():
        for k in range(K):
            t = k * dt
            t0 = time.perf_counter()
            try:
                out = controller(k, x)
            except Exception as exc:  # recorded, never raised: one bad controller must not end a sweep
                status, message, k_done = "error", f"step {k}: {type(exc).__name__}: {exc}", k
                controller_tb = traceback.format_exc(limit=4)
                message += "\n" + controller_tb
                break
            ctl_time[k] = time.perf_counter() - t0
            U_cmd[k] = out.u
            n_solves[k] = len(out.results)
            _record_info(step_info, out.details(), k, K)  # deferred diagnostics: after the clock
            verdicts[k] = step_verdict(controller, out)
            if verdicts[k] != NO_SOLVE:
                solves["verified"][k] = float(verdicts[k] == VERIFIED)
            r = out.result
            if r is not None:
                status_list[k] = str(r.status)
                for f in SOLVE_FIELDS:
                    v = getattr(r, f)
                    solves[f][k] = np.nan if v is None else v
                # a step's times are sums over its solves (ILQR iterates several)
                for f in ("solve_time", "wall_time", "verify_time"):
                    solves[f][k] = sum(float(getattr(rr, f)) for rr in out.results)
            u = inst.actuators.saturate(out.u) if saturate else out.u.copy()
            w[:] = 0.0
            for d in disturbances:
                d.apply(t, u, w, s.n_quads)
            U_app[k] = u
            x = np.asarray(stepper(x, u, w, dt)).ravel()
            X[k + 1] = x
            why = domain_violation(s, x, u, w, ref_position=ref_pos[min(k + 1, len(ref_pos) - 1)], domain=domain)
            if why is not None:
                status, message, k_done = "diverged", f"left the model's domain at step {k + 1}: {why}", k + 1
                break
    n = k_done  # steps with a recorded input
    t_axis = dt * np.arange(K + 1)
    return Trace(
        scenario=inst.scenario.name, controller=controller.name, backend=controller.backend,
        settings=controller.settings, t=t_axis[: n + 1], x=X[: n + 1], x_ref=x_ref[: n + 1],
        u_cmd=U_cmd[:n], u_applied=U_app[:n], controller_time=ctl_time[:n],
        solve_status=status_list[:n], solves={f: v[:n] for f, v in solves.items()},
        n_solves=n_solves[:n], setup_time=controller.setup_time, status=status, message=message,
        step_info={key: v[:n] for key, v in step_info.items()}, solve_verdict=verdicts[:n],
    )


def _record_info(store: dict[str, np.ndarray], info: dict, k: int, K: int) -> None:
    """Keep the step's numeric ``info`` entries (slack, active constraints, residuals...) as
    per-step arrays, NaN where a step did not report one; "fallback" (a string, "" when the
    solve was used) is kept as 0/1. Other entries are left out."""
    for key, v in (info or {}).items():
        if key == "fallback":
            v = float(bool(v))
        elif isinstance(v, (bool, np.bool_)):
            v = float(v)
        elif not isinstance(v, (int, float, np.integer, np.floating)):
            continue
        arr = store.get(key)
        if arr is None:
            arr = store[key] = np.full(K, np.nan)
        arr[k] = float(v)
