"""Where the plant model is valid, and the first reason a state leaves it.

The thesis' model (chapter 3) assumes taut massless cables (hypothesis 3), quadrotors
above the payload, and Z-Y-X Euler angles away from their singularity. A closed loop that
leaves this domain has failed physically, whatever the numbers do next: the run is ended as
``diverged`` with the reason. The checks and their thresholds (:class:`Domain`):

- ``max_tilt``: roll or pitch beyond 90 deg (the vehicle is upside down or, for pitch, at
  the Euler singularity theta = 90 deg where the body-rate map J(eta) is singular);
- ``min_cable_z``: the cable direction from the payload to a quad (unit vector) must have
  a vertical component above sin(5 deg): a quad level with or below the payload hangs from
  a cable that cannot hold it (chapters 4-6 fly every quad above the payload, at 45 deg or
  steeper), and the "single" convention is singular at a horizontal cable (beta = 90 deg),
  where the mass matrix loses rank and the plant's RK4 step blows up (measured: the
  saturated LQR of t5.1-spiral went from beta1 = 86.5 deg, z = 0.061, to a payload beyond
  1000 m in one 20 ms step);
- ``min_tension``: the tension of each cable from the quad's own Newton law
  (``PayloadSystem.tensions``) must stay above -1e-3 N (a negative tension means the cable
  would have to push; the margin absorbs round-off of the acceleration solve);
- ``max_tracking_error``: the payload more than 10 m from its reference (the chapter-5
  scenarios start at most 1.8 m away; every thesis path fits in a 6 m box);
- ``bound``: any position beyond 1000 m or a non-finite state (the old rule, kept).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from problems.models import PayloadSystem

__all__ = ["Domain", "domain_violation"]


@dataclass(frozen=True)
class Domain:
    """Thresholds of the model's domain (see the module docstring for each)."""

    max_tilt: float = np.pi / 2
    min_cable_z: float = float(np.sin(np.radians(5.0)))
    min_tension: float = -1e-3
    max_tracking_error: float = 10.0
    bound: float = 1e3


def domain_violation(system: PayloadSystem, x: np.ndarray, u: np.ndarray | None = None, w: np.ndarray | None = None,
                     ref_position: np.ndarray | None = None, domain: Domain = Domain()) -> str | None:
    """The first reason why state ``x`` (under input ``u``) is outside the model's domain,
    or None inside it. The tension check needs ``u`` (and the disturbance ``w`` if any);
    the tracking check needs the payload's reference position."""
    if not np.all(np.isfinite(x)):
        return "non-finite state"
    q, _ = system.split_state(x)
    if np.max(np.abs(q[:3])) > domain.bound:
        return f"payload beyond {domain.bound:g} m"
    for k in range(system.n_quads):
        phi, theta = q[3 + 5 * k + 2], q[3 + 5 * k + 3]
        if max(abs(phi), abs(theta)) > domain.max_tilt:
            return (f"quad {k + 1} tilted beyond {np.degrees(domain.max_tilt):g} deg "
                    f"(roll {np.degrees(phi):.1f}, pitch {np.degrees(theta):.1f} deg)")
    rho_z = system.cable_directions(x)[:, 2]
    k = int(np.argmin(rho_z))
    if rho_z[k] <= domain.min_cable_z:
        return (f"quad {k + 1} within {np.degrees(np.arcsin(domain.min_cable_z)):.0f} deg of the payload's "
                f"horizontal plane or below it (cable direction z = {rho_z[k]:.3f})")
    if u is not None:
        T = system.tensions(x, u, w)
        k = int(np.argmin(T))
        if T[k] < domain.min_tension:
            return f"cable {k + 1} slack (tension {T[k]:.3g} N)"
    if ref_position is not None:
        err = float(np.linalg.norm(q[:3] - np.asarray(ref_position)[:3]))
        if err > domain.max_tracking_error:
            return f"payload {err:.1f} m from its reference (limit {domain.max_tracking_error:g} m)"
    return None
