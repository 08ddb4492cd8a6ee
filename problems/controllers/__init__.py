"""Controller registry: every controller the closed loop can run, by stable name.

Each controller lives in its own module; a module whose optional dependency is missing
simply leaves its controllers out.
"""
from __future__ import annotations

import importlib
from typing import Any

from problems.controllers.base import ControlOutput, Controller
from problems.scenarios import ScenarioInstance

# name -> "module:Class"
_ENTRIES = {
    "pd": "problems.controllers.pd:PDController",
    "lqr": "problems.controllers.lqr:LQRController",
    "game": "problems.controllers.game:GameController",
    "nmpc": "problems.controllers.nmpc:NMPCController",
    "nmpc_rti": "problems.controllers.nmpc:NMPCRTIController",
    "lmpc": "problems.controllers.lmpc:LMPCController",
    "ltv_mpc": "problems.controllers.lmpc:LTVMPCController",
    "ilqr": "problems.controllers.ilqr:ILQRController",
    "ilqr_rh": "problems.controllers.ilqr:ILQRRHController",
    "pd_planner": "problems.controllers.planner:PDPlannerController",
}

CONTROLLERS: dict[str, type[Controller]] = {}
for _name, _target in _ENTRIES.items():
    _module, _cls = _target.split(":")
    try:
        CONTROLLERS[_name] = getattr(importlib.import_module(_module), _cls)
    except ModuleNotFoundError as exc:  # an optional dependency is missing: not offered
        if (exc.name or "").split(".")[0] in ("problems", "solvers", "bench"):
            raise


def make_controller(name: str, inst: ScenarioInstance, **kwargs: Any) -> Controller:
    """Build controller `name` for a built scenario; a clear error for an unknown name."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](inst, **kwargs)


__all__ = ["CONTROLLERS", "ControlOutput", "Controller", "make_controller"]
