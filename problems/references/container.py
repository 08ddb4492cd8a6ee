"""The :class:`Reference` container (a sampled payload trajectory with ``window`` and ``at``)
and the constants every reference shares: the sample time and the feasibility bounds.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike


#: The thesis' sample time (0.02 s, 50 Hz; lines 970, 1150, 1591-1593).
DT = 0.02
#: Feasibility bounds the default references are designed (and tested) to respect.
#: Payload speed and acceleration well below what a 0.5 kg quad with a 0.2 kg payload
#: can produce: hover needs 6.87 N of the 10.9 N the four rotors give at 700 rad/s
#: (f = kF w^2, kF = 6.11e-8 N/rpm^2), a lateral 1 m/s^2 tilts the thrust about 6 deg.
FEASIBLE_SPEED = 1.0  # m/s
FEASIBLE_ACC = 1.0  # m/s^2

Evaluator = Callable[[np.ndarray], "tuple[np.ndarray, np.ndarray, np.ndarray]"]


# --------------------------------------------------------------------------------------
# The Reference container
# --------------------------------------------------------------------------------------
def _readonly(a: np.ndarray | None) -> np.ndarray | None:
    if a is None:
        return None
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Reference:
    """A sampled payload reference trajectory.

    Attributes
    ----------
    name : registry name of the shape ("eight", "spiral", ...).
    t : (T,) sample times, ``t[k] = t[0] + k * dt``.
    pos, vel, acc : (T, 3) payload position [m], velocity [m/s], acceleration [m/s^2];
        ``vel`` and ``acc`` are the analytic derivatives of ``pos``.
    dt : sample time [s].
    waypoints : (W, 3) points the reference passes through (door centres, corners,
        vertices, crossing points), or None; for tests and plots.
    breaks : times where pieces of a piecewise reference join (corners), or None.
    params : the parameters the reference was built with (for run records).

    Arrays are read-only copies. Equality is identity (``eq=False``): compare arrays.
    """

    name: str
    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    dt: float = DT
    waypoints: np.ndarray | None = None
    breaks: np.ndarray | None = None
    params: dict = field(default_factory=dict)
    _eval: Evaluator | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        t = _readonly(np.ravel(self.t))
        n = t.shape[0]
        if n < 1:
            raise ValueError("t must hold at least one sample")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be positive and finite, got {self.dt!r}")
        if n > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("t must be strictly increasing")
        for name in ("pos", "vel", "acc"):
            a = _readonly(getattr(self, name))
            if a.shape != (n, 3):
                raise ValueError(f"{name} must have shape ({n}, 3), got {a.shape}")
            object.__setattr__(self, name, a)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dt", float(self.dt))
        if self.waypoints is not None:
            w = _readonly(np.reshape(self.waypoints, (-1, 3)))
            object.__setattr__(self, "waypoints", w)
        if self.breaks is not None:
            object.__setattr__(self, "breaks", _readonly(np.ravel(self.breaks)))
        object.__setattr__(self, "params", dict(self.params))

    # -- conveniences --------------------------------------------------------------
    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def duration(self) -> float:
        """Time spanned by the samples, ``t[-1] - t[0]``."""
        return float(self.t[-1] - self.t[0])

    @property
    def max_speed(self) -> float:
        """Largest payload speed over the samples (m/s)."""
        return float(np.max(np.linalg.norm(self.vel, axis=1)))

    @property
    def max_acc(self) -> float:
        """Largest payload acceleration over the samples (m/s^2)."""
        return float(np.max(np.linalg.norm(self.acc, axis=1)))

    def interleaved(self) -> np.ndarray:
        """(T, 6) ``[x, xdot, y, ydot, z, zdot]``: the first six entries of the thesis'
        state vector (lines 420, 606), ready to be placed into x*."""
        out = np.empty((len(self), 6))
        out[:, 0::2] = self.pos
        out[:, 1::2] = self.vel
        return out

    # -- receding-horizon window -----------------------------------------------------
    def window(self, k: int, n: int, *, rest: bool = False) -> "Reference":
        """Samples ``k .. k+n-1``; past the end the last sample is held.

        Times keep advancing by ``dt`` past the end (so ``t`` stays strictly increasing);
        ``pos``, ``vel`` and ``acc`` repeat the last sample. With ``rest=True`` the held
        part has zero velocity and acceleration instead (a consistent hover at the last
        point, useful when a reference ends in motion, e.g. the spiral).
        """
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise ValueError(f"k must be a non-negative integer, got {k!r}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        last = len(self) - 1
        j = np.arange(k, k + n)
        idx = np.minimum(j, last)
        past = j > last
        t = np.where(past, self.t[last] + (j - last) * self.dt, self.t[idx])
        pos = self.pos[idx].copy()
        vel = self.vel[idx].copy()
        acc = self.acc[idx].copy()
        if rest:
            vel[past] = 0.0
            acc[past] = 0.0
        t_end = float(self.t[last])
        held = (self.pos[last].copy(), self.vel[last].copy(), self.acc[last].copy())
        if rest:
            held = (held[0], np.zeros(3), np.zeros(3))
        base = self

        def ev(tq: np.ndarray):
            tq = np.asarray(tq, dtype=float)
            p, v, a = base.at(np.minimum(tq, t_end))
            over = tq > t_end
            if np.any(over):
                p, v, a = (np.array(x, copy=True) for x in (p, v, a))
                p[over], v[over], a[over] = held
            return p, v, a

        breaks = None
        if self.breaks is not None:
            breaks = self.breaks[(self.breaks >= t[0]) & (self.breaks <= t[-1])]
        return Reference(
            name=self.name,
            t=t,
            pos=pos,
            vel=vel,
            acc=acc,
            dt=self.dt,
            waypoints=self.waypoints,
            breaks=breaks,
            params=dict(self.params, window=(int(k), int(n)), rest=bool(rest)),
            _eval=ev,
        )

    # -- continuous-time evaluation ------------------------------------------------------
    def at(self, t: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, acc) at time(s) ``t``; held constant outside ``[t[0], t[-1]]``.

        Uses the exact analytic evaluator when the reference has one (all builders of
        this module); otherwise cubic Hermite interpolation of pos (with vel) and of vel
        (with acc), and linear interpolation of acc. A scalar ``t`` gives (3,) arrays,
        an array of shape (m,) gives (m, 3) arrays.
        """
        scalar = np.ndim(t) == 0
        tq = np.atleast_1d(np.asarray(t, dtype=float))
        if not np.all(np.isfinite(tq)):
            raise ValueError("t must be finite")
        tq = np.clip(tq, self.t[0], self.t[-1])
        if self._eval is not None:
            p, v, a = self._eval(tq)
        else:
            p, v, a = self._hermite(tq)
        p, v, a = (np.asarray(x, dtype=float).reshape(-1, 3) for x in (p, v, a))
        if scalar:
            return p[0].copy(), v[0].copy(), a[0].copy()
        return p, v, a

    def _hermite(self, tq: np.ndarray):
        n = len(self)
        if n == 1:
            rep = lambda x: np.repeat(x[:1], tq.shape[0], axis=0)  # noqa: E731
            return rep(self.pos), rep(self.vel), rep(self.acc)
        i = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, n - 2)
        t0, t1 = self.t[i], self.t[i + 1]
        h = (t1 - t0)[:, None]
        u = ((tq - t0) / (t1 - t0))[:, None]
        h00 = 2 * u**3 - 3 * u**2 + 1
        h10 = u**3 - 2 * u**2 + u
        h01 = -2 * u**3 + 3 * u**2
        h11 = u**3 - u**2

        def herm(y, dy):
            return h00 * y[i] + h10 * h * dy[i] + h01 * y[i + 1] + h11 * h * dy[i + 1]

        p = herm(self.pos, self.vel)
        v = herm(self.vel, self.acc)
        a = (1 - u) * self.acc[i] + u * self.acc[i + 1]
        return p, v, a
