"""What the suite can run, gathered from each layer's registry for `cablebench list`."""
from __future__ import annotations

SYSTEMS = {
    "one": ("PayloadSystem.single()", "one quad + payload, 16 states, 4 inputs, 'single' cables (thesis 3.2)"),
    "two": ("PayloadSystem.two()", "two quads + payload, 26 states, 8 inputs, 'azel' cables (thesis 3.3)"),
    "two-single": ("PayloadSystem.two(convention='single')", "two quads, 'single' cables (chapters 5, 6)"),
    "three": ("PayloadSystem(n_quads=3)", "three quads + payload, 36 states, 12 inputs (beyond the thesis)"),
}


def make_system(name: str):
    """Build a named system; a clear error for an unknown name."""
    from problems.models import PayloadSystem

    factories = {
        "one": PayloadSystem.single,
        "two": PayloadSystem.two,
        "two-single": lambda: PayloadSystem.two(convention="single"),
        "three": lambda: PayloadSystem(n_quads=3),
    }
    if name not in factories:
        raise ValueError(f"unknown system {name!r}; choose one of {sorted(factories)}")
    return factories[name]()


def catalog() -> dict[str, list[tuple[str, str]]]:
    out: dict[str, list[tuple[str, str]]] = {
        "systems": [(name, f"{desc}  [{ctor}]") for name, (ctor, desc) in SYSTEMS.items()]
    }
    try:
        from solvers import available_backends
    except ImportError:
        pass
    else:
        out["backends"] = [(name, "") for name in available_backends()]
    return out
