"""Named systems: the thesis' two plants, the "single"-convention two-quad plant of chapters
5 and 6, and the three-quad extension. Built once per process (CasADi derivation ~0.1 s)."""
from __future__ import annotations

from functools import lru_cache

from problems.models import PayloadSystem

SYSTEMS: dict[str, tuple[str, str]] = {
    "one": ("PayloadSystem.single()", "one quad + payload, 16 states, 4 inputs, 'single' cables (thesis 3.2)"),
    "two": ("PayloadSystem.two()", "two quads + payload, 26 states, 8 inputs, 'azel' cables (thesis 3.3)"),
    "two-single": ("PayloadSystem.two(convention='single')", "two quads, 'single' cables (chapters 5, 6)"),
    "three": ("PayloadSystem(n_quads=3)", "three quads + payload, 36 states, 12 inputs (beyond the thesis)"),
}

_FACTORIES = {
    "one": PayloadSystem.single,
    "two": PayloadSystem.two,
    "two-single": lambda **kw: PayloadSystem.two(convention="single", **kw),
    "three": lambda **kw: PayloadSystem(n_quads=3, **kw),
}


def make_system(name: str, params: dict | None = None) -> PayloadSystem:
    """The named system, with ``params`` (PayloadSystem keywords such as ``payload_mass``)
    overriding Table 4.1's values; cached: systems are immutable after construction."""
    items = tuple(sorted((params or {}).items()))
    return _make(name, tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in items))


@lru_cache(maxsize=None)
def _make(name: str, params: tuple) -> PayloadSystem:
    if name not in _FACTORIES:
        raise ValueError(f"unknown system {name!r}; choose one of {sorted(_FACTORIES)}")
    try:
        return _FACTORIES[name](**dict(params))
    except TypeError as exc:
        raise ValueError(f"system {name!r}: bad parameters {dict(params)}: {exc}") from None
