"""Metrics of one closed-loop run: plant-level outcomes beside solver-level statistics.

Failed solves are counted from the suite's per-step verdict (``bench.sim.step_verdict``),
never from the solver's status: ``n_failures`` is the number of steps whose solve failed
(a rejected answer, a non-finite x or a fallback), of ``n_solve_steps`` steps that solved
something; ``failure_rate`` their ratio; ``failure_statuses`` the failures by category
(the solver's own status, ``optimal_unverified`` where it claimed optimal, ``fallback``);
``solve_statuses`` the solver's claims over every step that solved, failed or not.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from bench.sim import NO_SOLVE, VERIFIED, Trace
from problems.scenarios import ScenarioInstance

# per-step ControlOutput.info entries (bench.sim keeps the numeric ones) -> row columns
INFO_STATS = (("max_slack", "slack_max", np.max),  # largest soft-constraint slack of any plan (MPC)
              ("plan_violation", "plan_violation_max", np.max),  # planned states beyond the bounds
              ("nlp_primal_residual", "nlp_violation_max", np.max),  # an RTI iterate's NLP violation
              ("n_active", "n_active_median", np.median),  # active constraints of the plan
              ("n_active", "n_active_max", np.max),
              ("fallback", "n_fallbacks", np.sum))  # steps that applied a fallback input


def _stat(values: np.ndarray, fn) -> float:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(fn(v)) if v.size else float("nan")


def run_metrics(inst: ScenarioInstance, trace: Trace) -> dict:
    """The run's metrics as a flat dict (one row of the results table)."""
    s = inst.system
    X, Xr = trace.x, trace.x_ref
    err = X[:, 0:6:2] - Xr[:, 0:6:2]  # payload position error (m)
    rmse = np.sqrt(np.mean(err**2, axis=0)) if len(err) else np.full(3, np.nan)
    q = X[:, 0::2]
    deg = np.degrees
    out: dict = {
        "scenario": trace.scenario, "system": inst.scenario.system, "controller": trace.controller,
        "backend": trace.backend or "", "settings": trace.settings,
        "status": trace.status, "message": trace.message.splitlines()[0] if trace.message else "",
        "n_steps": trace.n_steps, "n_steps_planned": inst.n_steps,
        "rmse_x": float(rmse[0]), "rmse_y": float(rmse[1]), "rmse_z": float(rmse[2]),
        "max_tracking_error": _stat(np.linalg.norm(err, axis=1), np.max),
    }
    for name, t0, t1 in inst.scenario.rmse_windows:  # NaN where the run did not reach the window
        win = err[int(round(t0 / inst.dt)): int(round(t1 / inst.dt)) + 1]
        full = trace.n_steps >= int(round(t1 / inst.dt))
        r = np.sqrt(np.mean(win**2, axis=0)) if full and len(win) else np.full(3, np.nan)
        for a, v in zip("xyz", r):
            out[f"rmse_{a}_{name}"] = float(v)
    for k in range(s.n_quads):
        for name in (f"alpha{k + 1}", f"beta{k + 1}", f"phi{k + 1}", f"theta{k + 1}", f"psi{k + 1}"):
            col = deg(q[:, s.q_index(name)])
            out[f"{name}_min_deg"], out[f"{name}_max_deg"] = _stat(col, np.min), _stat(col, np.max)
    du = trace.u_applied - inst.ref_window(0, max(trace.n_steps, 1))[1][: trace.n_steps]
    out["control_effort"] = float(np.sum(du**2) * inst.dt)  # integral of |u - u_ref|^2
    out["max_state_violation"] = _stat(inst.state_violation(X), np.max) if len(X) else float("nan")
    out["max_input_violation"] = _stat(inst.actuators.violation(trace.u_applied).max(axis=-1, initial=0), np.max)
    cmd_violation = inst.actuators.violation(trace.u_cmd).max(axis=-1, initial=0)
    out["max_input_violation_cmd"] = _stat(cmd_violation, np.max)
    # steps whose command lay beyond a rotor limit (clipped by the plant when it saturates)
    out["n_saturated_steps"] = int(np.sum(cmd_violation > 1e-9))
    out["max_rotor_speed"] = _stat(np.abs(inst.actuators.rotor_speeds(trace.u_applied)), np.max)
    out["n_solves"] = int(np.sum(trace.n_solves))
    out.update(failure_counts(trace.solve_verdict, trace.solve_status))
    sv = trace.solves
    solve_t = sv["solve_time"]
    out["solve_time_median"] = _stat(solve_t, np.median)
    out["solve_time_p95"] = _stat(solve_t, lambda v: np.percentile(v, 95))
    out["solve_time_max"] = _stat(solve_t, np.max)
    out["controller_time_median"] = _stat(trace.controller_time, np.median)
    out["controller_time_max"] = _stat(trace.controller_time, np.max)
    # the suite's judging of the answers, inside the step's clock (QPResult.verify_time)
    judged = np.nan_to_num(sv["verify_time"], nan=0.0)
    out["verify_time_median"] = _stat(sv["verify_time"], np.median)
    out["controller_net_median"] = _stat(trace.controller_time - judged, np.median)
    out["setup_time"] = float(trace.setup_time)
    out["overhead_median"] = _stat(sv["wall_time"] - solve_t, np.median)
    out["iterations_median"] = _stat(sv["iterations"], np.median)
    for f in ("primal_residual", "dual_residual", "duality_gap", "cost_error"):
        out[f"{f}_max"] = _stat(sv[f], np.max)
    for key, col, fn in INFO_STATS:  # NaN when the controller does not report the entry
        out[col] = _stat(trace.step_info[key], fn) if key in trace.step_info else float("nan")
    return out


def _counts(counter: Counter) -> str:
    return ",".join(f"{k}:{n}" for k, n in sorted(counter.items()))


def failure_counts(verdicts: list[str], statuses: list[str]) -> dict:
    """The failed-solve columns of a run from its per-step verdicts and solver statuses."""
    solved = [v != NO_SOLVE for v in verdicts]
    failed = Counter(v for v in verdicts if v not in (NO_SOLVE, VERIFIED))
    n_solved, n_failed = int(sum(solved)), int(sum(failed.values()))
    return {"n_solve_steps": n_solved, "n_failures": n_failed,
            "failure_rate": n_failed / n_solved if n_solved else float("nan"),
            "failure_statuses": _counts(failed),
            "solve_statuses": _counts(Counter(st for st, s in zip(statuses, solved) if s))}
