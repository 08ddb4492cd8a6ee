"""What the suite can run, gathered from each layer's registry for `cablebench list`."""
from __future__ import annotations


def catalog() -> dict[str, list[tuple[str, str]]]:
    from problems.systems import SYSTEMS

    out: dict[str, list[tuple[str, str]]] = {
        "systems": [(name, f"{desc}  [{ctor}]") for name, (ctor, desc) in SYSTEMS.items()]
    }
    try:
        from solvers import available_backends
    except ImportError:
        pass
    else:
        out["backends"] = [(name, "") for name in available_backends()]
    try:
        from problems.scenarios import SCENARIOS
        from problems.controllers import CONTROLLERS
    except ImportError:
        pass
    else:
        out["scenarios"] = [(s.name, s.description) for s in SCENARIOS.values()]
        out["controllers"] = [(name, cls.description) for name, cls in CONTROLLERS.items()]
    return out
