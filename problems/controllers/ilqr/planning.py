"""ILQR built from a scenario: the options of the two controllers (``ILQR_SCHEMA``,
``ILQR_RH_SCHEMA``), :func:`make_ilqr`, the offline plan :func:`plan_scenario` and its
step-0 ``info``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from problems.controllers.options import Option, validate_options

from .algorithm import ILQR
from .evaluator import evaluator
from .results import ILQRSolution

if TYPE_CHECKING:
    from problems.scenarios import ScenarioInstance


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


def _check_backend(backend: str) -> None:
    """ValueError unless ``backend`` is a QP/LQ backend available here (the registry's check)."""
    from solvers import check_backend

    check_backend(backend, "qp")


def make_ilqr(inst: "ScenarioInstance", backend: str, settings: Any, options: dict) -> ILQR:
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


def plan_scenario(inst: "ScenarioInstance", backend: str = "riccati", settings: Any = "default",
                  **options: Any) -> ILQRSolution:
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
