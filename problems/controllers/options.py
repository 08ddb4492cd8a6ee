"""Declared controller options: what each controller accepts, checked before any run starts.

Every controller class declares ``options_schema``, a mapping from option name to
:class:`Option` (type, default, range or choices, one line of help). ``validate_options``
turns user input (Python values, or the strings of ``--option KEY=VALUE`` after JSON
decoding) into typed values with the defaults filled in, and refuses anything else with an
:class:`OptionError` that names the controller, the option, the bad value and what is
accepted. The CLI calls it for every run spec before the first run, so a typo never costs
a sweep.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

__all__ = ["Option", "OptionError", "validate_options", "describe_options"]


class OptionError(ValueError):
    """A controller option is unknown, of the wrong type, or out of range."""


_TYPE_NAMES = {bool: "true/false", int: "an integer", float: "a number", str: "a string",
               dict: "a JSON object", list: "a JSON list", object: "any value"}


@dataclass(frozen=True)
class Option:
    """One controller option.

    ``type`` is bool, int, float, str, dict, list or object (anything, checked by ``check``);
    a tuple of those accepts any of them (tried in order). ``default`` is what the
    controller sees when the option is not given (None: "the controller decides", e.g. the
    scenario's horizon). ``choices`` limits a value to a set; ``low``/``high`` bound a
    number (inclusive, or exclusive with ``low_open``); ``check`` is a callable that
    raises ValueError with a message for what the others cannot express. ``nullable``
    lets None through explicitly; ``accepts`` describes the accepted values where type and
    range cannot (a ``check``'s rule).
    """

    type: type | tuple[type, ...]
    default: Any = None
    help: str = ""
    choices: tuple[Any, ...] | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    nullable: bool = True
    check: Callable[[Any], Any] | None = None
    accepts: str = ""  # what is accepted, where type and range cannot say it (e.g. with ``check``)

    def accepted(self) -> str:
        """Human description of the accepted values (for error messages and `cablebench list`)."""
        if self.accepts:
            return self.accepts
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        types = self.type if isinstance(self.type, tuple) else (self.type,)
        text = " or ".join(_TYPE_NAMES.get(t, t.__name__) for t in types)
        if self.low is not None or self.high is not None:
            lo = "" if self.low is None else f"{'>' if self.low_open else '>='} {self.low:g}"
            hi = "" if self.high is None else f"<= {self.high:g}"
            text += " " + " and ".join(p for p in (lo, hi) if p)
        return text

    def coerce(self, value: Any) -> Any:
        """``value`` as this option's type; ValueError (plain message) if it is not one."""
        if value is None:
            if self.nullable:
                return None
            raise ValueError("None is not allowed")
        types = self.type if isinstance(self.type, tuple) else (self.type,)
        out, ok = value, False
        for t in types:
            try:
                out, ok = _as(t, value), True
                break
            except (TypeError, ValueError):
                continue
        if not ok:
            raise ValueError("wrong type")
        if self.choices is not None and out not in self.choices:
            raise ValueError("not an accepted value")
        if isinstance(out, (int, float)) and not isinstance(out, bool):
            if not math.isfinite(out):
                raise ValueError("not a finite number")
            if self.low is not None and (out < self.low or (self.low_open and out == self.low)):
                raise ValueError("out of range")
            if self.high is not None and out > self.high:
                raise ValueError("out of range")
        if self.check is not None:
            self.check(out)
        return out


def _as(t: type, value: Any) -> Any:
    """Strict conversions: no silent float->int truncation, no "yes" as True."""
    if t is object:
        return value
    if t is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise TypeError
    if t is int:
        if isinstance(value, bool):
            raise TypeError
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            return int(value)
        raise TypeError
    if t is float:
        if isinstance(value, bool):
            raise TypeError
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            return float(value)
        try:  # numpy scalars
            import numpy as np

            if isinstance(value, np.number):
                return float(value)
        except ImportError:  # pragma: no cover
            pass
        raise TypeError
    if t is str:
        if isinstance(value, str):
            return value
        raise TypeError
    if isinstance(value, t):
        return value
    raise TypeError


def validate_options(controller: str, schema: Mapping[str, Option], given: Mapping[str, Any],
                     aliases: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The options of ``controller`` as typed values, defaults filled in; OptionError else.

    ``aliases`` maps an alternative name to its option (e.g. ``horizon`` -> ``N``); giving
    both is an error.
    """
    aliases = dict(aliases or {})
    unknown = [key for key in given if aliases.get(key, key) not in schema]
    if unknown:
        known = ", ".join(schema) or "none"
        raise OptionError(f"controller {controller!r}: unknown options {unknown}; "
                          f"its options are: {known}")
    out: dict[str, Any] = {}
    for key, value in given.items():
        name = aliases.get(key, key)
        if name in out:
            raise OptionError(f"controller {controller!r}: option {name!r} is given twice "
                              f"(once as {key!r}); give it once")
        opt = schema[name]
        try:
            out[name] = opt.coerce(value)
        except ValueError as exc:
            detail = str(exc)
            why = "" if detail in ("wrong type", "out of range", "not an accepted value",
                                   "not a finite number", "") else f" ({detail})"
            raise OptionError(f"controller {controller!r}: option {name}={value!r} is not accepted{why}; "
                              f"expected {opt.accepted()}") from None
    for name, opt in schema.items():
        out.setdefault(name, opt.default)
    return out


def describe_options(schema: Mapping[str, Option]) -> list[tuple[str, str]]:
    """(name, "accepted values, default, help") rows for listings."""
    rows = []
    for name, opt in schema.items():
        default = "" if opt.default is None else f"; default {opt.default!r}"
        rows.append((name, f"{opt.accepted()}{default}" + (f". {opt.help}" if opt.help else "")))
    return rows
