"""What the suite can run, gathered from each layer's registry for `cablebench list`."""
from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from problems.controllers.base import Controller


def controller_details(cls: type[Controller]) -> list[tuple[str, str]]:
    """(name, text) rows of what a controller class takes: its backend, horizon and the
    options of its declared schema (type, range or choices, default, help)."""
    from problems.controllers.options import describe_options

    rows = []
    if cls.uses_backend:
        rows.append(("--backend", f"default {cls.default_backend or 'none (its own solver)'}; "
                                  "`cablebench list backends` for the installed ones"))
    if cls.has_horizon():
        rows.append(("--horizon", "prediction horizon in steps (option N too); default the scenario's"))
    if cls.options_schema is None:
        rows.append(("options", "not declared (passed through unchecked)"))
    elif not cls.options_schema:
        rows.append(("options", "none"))
    else:
        rows += [(f"{name}=", text) for name, text in describe_options(cls.options_schema)]
    return rows


def catalog() -> dict[str, list[tuple]]:
    """Section -> rows (name, description[, detail rows]) of every registry."""
    from problems.systems import SYSTEMS

    out: dict[str, list[tuple]] = {
        "systems": [(name, f"{desc}  [{ctor}]") for name, (ctor, desc) in SYSTEMS.items()]
    }
    try:
        from solvers import available_backends, factory
        from solvers.registry import unavailable_families
    except ImportError:
        pass
    else:
        kinds = {"qp": "QP", "lq": "LQ (stage-structured OCP QP)", "nlp": "NLP (nonlinear OCP)"}
        out["backends"] = [(name, kinds.get(getattr(factory(name), "accepts", "qp"), ""))
                           for name in available_backends("all")]
        out["backends"] += [(f"{prefix}/*", f"not available: {why}") for prefix, why in unavailable_families().items()]
    try:
        from problems.scenarios import SCENARIOS
        from problems.controllers import CONTROLLERS
    except ImportError:
        pass
    else:
        out["scenarios"] = [(s.name, s.description) for s in SCENARIOS.values()]
        out["controllers"] = [(name, cls.description, controller_details(cls)) for name, cls in CONTROLLERS.items()]
    return out
