"""Parameter validation of the reference builders (every error names its parameter) and
the sample-time grid.
"""
from __future__ import annotations

import math

import numpy as np


# --------------------------------------------------------------------------------------
# Parameter validation (every error names its parameter)
# --------------------------------------------------------------------------------------
def _real(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _positive(name: str, value) -> float:
    value = _real(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return value


def _nonneg(name: str, value) -> float:
    value = _real(name, value)
    if value < 0:
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return value


def _vec(name: str, value, size: int = 3) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of {size} real numbers, got {value!r}") from None
    if v.shape != (size,):
        raise ValueError(f"{name} must be a sequence of {size} real numbers, got {value!r}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _order(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= 5:
        raise ValueError(f"order must be an integer in 1..5, got {value!r}")
    return int(value)


def _time_grid(duration: float, dt: float) -> np.ndarray:
    """``t = k * dt`` for k = 0..n with ``n = floor(duration / dt)`` (the thesis' MATLAB
    ``time = (0 : 0.02 : 30)'``, line 1591: 1501 samples for 30 s)."""
    if dt > duration:
        raise ValueError(f"dt must not exceed duration ({dt!r} > {duration!r})")
    n = int(math.floor(duration / dt + 1e-9))
    return np.arange(n + 1) * dt
