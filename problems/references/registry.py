"""The reference registry: name -> builder, and :func:`make_reference` (checks the name and
the parameters before building).
"""
from __future__ import annotations

import inspect
from typing import Any, Callable

from .container import Reference
from .paths import circle_square, eight, hover, spiral, star, three_doors_square


# --------------------------------------------------------------------------------------
# Registry
# --------------------------------------------------------------------------------------
REFERENCES: dict[str, Callable[..., Reference]] = {
    "three_doors_square": three_doors_square,
    "eight": eight,
    "spiral": spiral,
    "star": star,
    "circle_square": circle_square,
    "hover": hover,
}


def make_reference(name: str, **params: Any) -> Reference:
    """Build the registered reference ``name`` with keyword ``params``.

    Raises ``ValueError`` for an unknown name, an unknown parameter, or a bad value
    (the message names the parameter).
    """
    if not isinstance(name, str) or name not in REFERENCES:
        raise ValueError(f"unknown reference {name!r}; known: {sorted(REFERENCES)}")
    fn = REFERENCES[name]
    accepted = inspect.signature(fn).parameters
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {unknown} for reference {name!r}; accepted: {list(accepted)}"
        )
    return fn(**params)
