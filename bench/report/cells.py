"""Cell formatting for the report's Markdown tables, and what counts as a missing value."""
from __future__ import annotations

import math


def md_table(headers: list[str], rows: list[list]) -> str:
    """A Markdown table of ``rows`` under ``headers`` (pipes and newlines in cells escaped)."""
    def cell(v) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _f(v, fmt: str = ".4f", empty: str = "") -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return empty if v in (None, "") else str(v)
    return empty if math.isnan(x) else format(x, fmt)


def _ms(v) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return ""
    if math.isnan(x):
        return ""
    x *= 1e3
    return f"{x:.3g}" if x < 100 else f"{x:.0f}"


def _e(v) -> str:
    return _f(v, ".1e")


def _is_nan(v) -> bool:
    """Missing: None, NaN, pandas' NA (nullable integer columns) or an empty string."""
    if v is None or type(v).__name__ == "NAType":
        return True
    try:
        return math.isnan(float(v))
    except (TypeError, ValueError):
        return isinstance(v, str) and v == ""


def _slug(*parts) -> str:
    s = "-".join(str(p) for p in parts if not _is_nan(p))
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s)[:120]


def _int(v) -> str:
    return "" if _is_nan(v) else str(int(float(v)))


def _num0(v) -> float:
    return 0.0 if _is_nan(v) else float(v)


def excerpt(text, n: int) -> str:
    """``text`` cut to at most ``n`` characters, a cut one ending in "…" (so that a reader
    knows the message goes on, in the store's ``message_full``)."""
    text = str(text)
    return text if len(text) <= n else text[:n - 1] + "…"
