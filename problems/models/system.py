"""The plant :class:`PayloadSystem` (the derivation and conventions are in
:mod:`problems.models`' docstring) and the zero-order-hold discretisation :func:`zoh`.
"""
from __future__ import annotations

from functools import cached_property
from typing import Any, Sequence

import casadi as ca
import numpy as np
import scipy.linalg

from .geometry import cable_angles_of, cable_direction, euler_rate_jacobian, rotation
from .params import CONVENTIONS, TABLE_4_1, QuadParams, Trim, _per_quad, _require_positive


class PayloadSystem:
    """N quadrotors and a point-mass payload; equations of motion by automatic differentiation.

    Per-quad parameters (quad_mass, inertia, cable_length, arm) are scalars for all quads or
    one entry per quad; defaults are Table 4.1.
    """

    def __init__(
        self,
        n_quads: int = 1,
        *,
        convention: str | None = None,
        quad_mass: float | Sequence[float] = TABLE_4_1["quad_mass"],
        inertia: Sequence[float] | Sequence[Sequence[float]] = TABLE_4_1["inertia"],
        cable_length: float | Sequence[float] = TABLE_4_1["cable_length"],
        arm: float | Sequence[float] = TABLE_4_1["arm"],
        payload_mass: float = TABLE_4_1["payload_mass"],
        g: float = TABLE_4_1["g"],
    ) -> None:
        if not isinstance(n_quads, (int, np.integer)) or n_quads < 1:
            raise ValueError(f"n_quads must be an integer >= 1, got {n_quads!r}")
        self.n_quads = int(n_quads)
        self.convention = convention or ("single" if n_quads == 1 else "azel")
        if self.convention not in CONVENTIONS:
            raise ValueError(
                f"unknown cable convention {self.convention!r}; choose one of {CONVENTIONS}"
            )
        _require_positive("payload_mass", payload_mass)
        _require_positive("g", g)
        self.payload_mass = float(payload_mass)
        self.g = float(g)
        n = self.n_quads
        self.quads = [
            QuadParams(m, tuple(i), L, a)
            for m, i, L, a in zip(
                _per_quad("quad_mass", quad_mass, n),
                _per_quad("inertia", inertia, n),
                _per_quad("cable_length", cable_length, n),
                _per_quad("arm", arm, n),
            )
        ]
        self.nq = 3 + 5 * n
        self.nx = 2 * self.nq
        self.nu = 4 * n
        self.nw = 3 + 3 * n
        self._build()

    # ---- presets -------------------------------------------------------------------
    @classmethod
    def single(cls, **kwargs: Any) -> "PayloadSystem":
        """One quad, Table 4.1, "single" cable convention (thesis section 3.2)."""
        kwargs.setdefault("convention", "single")
        return cls(1, **kwargs)

    @classmethod
    def two(cls, convention: str = "azel", **kwargs: Any) -> "PayloadSystem":
        """Two quads, Table 4.1 for each (thesis section 3.3); "azel" or "single" convention."""
        return cls(2, convention=convention, **kwargs)

    def __repr__(self) -> str:
        return f"PayloadSystem(n_quads={self.n_quads}, convention={self.convention!r})"

    @property
    def name(self) -> str:
        """A short label, e.g. "2quad-azel" (number of quads and cable convention)."""
        return f"{self.n_quads}quad-{self.convention}"

    # ---- names and indices ------------------------------------------------------------
    @cached_property
    def coordinate_names(self) -> list[str]:
        """The names of the generalised coordinates q, in order (xP, yP, zP, alpha1, ...)."""
        names = ["xP", "yP", "zP"]
        for k in range(1, self.n_quads + 1):
            names += [f"alpha{k}", f"beta{k}", f"phi{k}", f"theta{k}", f"psi{k}"]
        return names

    @cached_property
    def state_names(self) -> list[str]:
        """The state names, interleaved as the state: each coordinate, then its rate ("d" + name)."""
        out = []
        for c in self.coordinate_names:
            out += [c, f"d{c}"]
        return out

    @cached_property
    def input_names(self) -> list[str]:
        """The input names per quad: thrust Fz and body torques Mx, My, Mz."""
        return [f"{n}{k}" for k in range(1, self.n_quads + 1) for n in ("Fz", "Mx", "My", "Mz")]

    def q_index(self, name: str) -> int:
        """Index in q of a coordinate name, e.g. "beta2"."""
        return self.coordinate_names.index(name)

    def x_index(self, name: str) -> int:
        """Index in the state of a state name, e.g. "zP" or "dzP"."""
        return self.state_names.index(name)

    def split_state(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q, qdot) from the interleaved state; works on batches (..., nx)."""
        x = np.asarray(x)
        return x[..., 0::2], x[..., 1::2]

    def join_state(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The interleaved state from (q, qdot) (inverse of ``split_state``); works on batches."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        x = np.empty(q.shape[:-1] + (self.nx,))
        x[..., 0::2], x[..., 1::2] = q, qd
        return x

    # ---- symbolic model -----------------------------------------------------------------
    def _build(self) -> None:
        n, nq = self.n_quads, self.nq
        q = ca.SX.sym("q", nq)
        qd = ca.SX.sym("qd", nq)
        u = ca.SX.sym("u", self.nu)
        w = ca.SX.sym("w", self.nw)
        e3 = ca.DM([0, 0, 1])
        xi_p = q[0:3]
        bodies = [xi_p]
        T = 0.5 * self.payload_mass * ca.dot(ca.jtimes(xi_p, q, qd), ca.jtimes(xi_p, q, qd))
        U = self.payload_mass * self.g * xi_p[2]
        power = ca.dot(w[0:3], ca.jtimes(xi_p, q, qd))
        rhos, thrust_dirs = [], []
        for k, quad in enumerate(self.quads):
            a, b, phi, theta, psi = (q[3 + 5 * k + i] for i in range(5))
            eta_dot = qd[3 + 5 * k + 2: 3 + 5 * k + 5]
            rho = cable_direction(self.convention, a, b, lib=ca)
            xi_q = xi_p + quad.cable_length * rho
            v_q = ca.jtimes(xi_q, q, qd)
            omega = ca.mtimes(euler_rate_jacobian(phi, theta, lib=ca), eta_dot)
            inertia = ca.diag(ca.DM(quad.inertia))
            T += 0.5 * quad.mass * ca.dot(v_q, v_q) + 0.5 * ca.dot(omega, ca.mtimes(inertia, omega))
            U += quad.mass * self.g * xi_q[2]
            thrust_dir = ca.mtimes(rotation(phi, theta, psi, lib=ca), e3)
            fz, torque = u[4 * k], u[4 * k + 1: 4 * k + 4]
            power += fz * ca.dot(thrust_dir, v_q) + ca.dot(torque, omega)
            power += ca.dot(w[3 + 3 * k: 6 + 3 * k], v_q)
            bodies.append(xi_q)
            rhos.append(rho)
            thrust_dirs.append(thrust_dir)
        lagrangian = T - U
        mass_matrix = ca.hessian(T, qd)[0]
        gen_force = ca.gradient(power, qd)  # power is linear in qd: Q = d(power)/d(qd)
        dl_dqd = ca.gradient(lagrangian, qd)
        rhs = gen_force + ca.gradient(lagrangian, q) - ca.mtimes(ca.jacobian(dl_dqd, q), qd)
        qdd = ca.solve(mass_matrix, rhs)
        xs = ca.SX.sym("x", self.nx)
        sub = lambda e: ca.substitute(e, ca.vertcat(q, qd), ca.vertcat(xs[0::2], xs[1::2]))
        xdot = ca.SX.zeros(self.nx)
        xdot[0::2], xdot[1::2] = qd, qdd
        pos = ca.horzcat(*bodies)  # (3, N+1)
        acc = ca.horzcat(*[ca.jtimes(ca.jtimes(b_, q, qd), q, qd) + ca.mtimes(ca.jacobian(b_, q), qdd)
                           for b_ in bodies])
        self._sym = dict(x=xs, u=u, w=w)
        self._xdot_expr = sub(xdot)
        self.f_xdot = ca.Function("xdot", [xs, u, w], [self._xdot_expr], ["x", "u", "w"], ["xdot"])
        self.f_xdot_nominal = ca.Function("xdot", [xs, u], [ca.substitute(self._xdot_expr, w, ca.DM.zeros(self.nw))],
                                          ["x", "u"], ["xdot"])
        self.f_mass_rhs = ca.Function("M_f", [xs, u, w], [sub(mass_matrix), sub(rhs)],
                                      ["x", "u", "w"], ["M", "f"])
        self.f_generalised_force = ca.Function("Q", [xs, u, w], [sub(gen_force)], ["x", "u", "w"], ["Q"])
        self.f_energy = ca.Function("energy", [xs], [sub(T), sub(U)], ["x"], ["T", "U"])
        self.f_power = ca.Function("power", [xs, u, w], [sub(power)], ["x", "u", "w"], ["power"])
        self.f_positions = ca.Function("positions", [xs], [sub(pos)], ["x"], ["pos"])
        vel = ca.horzcat(*[ca.jtimes(b_, q, qd) for b_ in bodies])
        self.f_velocities = ca.Function("velocities", [xs], [sub(vel)], ["x"], ["vel"])
        self.f_accelerations = ca.Function("acc", [xs, u, w], [sub(acc)], ["x", "u", "w"], ["acc"])
        self.f_thrust_directions = ca.Function("thrust_dirs", [xs], [sub(ca.horzcat(*thrust_dirs))])
        self.f_cable_directions = ca.Function("rhos", [xs], [sub(ca.horzcat(*rhos))])
        # cable tensions: the cable force along rho on each quad, from its own Newton law
        tension = [ca.dot(rhos[k], u[4 * k] * thrust_dirs[k] + w[3 + 3 * k: 6 + 3 * k]
                          - quad.mass * (acc[:, k + 1] + ca.DM([0, 0, self.g])))
                   for k, quad in enumerate(self.quads)]
        self.f_tensions = ca.Function("tensions", [xs, u, w], [sub(ca.vertcat(*tension))], ["x", "u", "w"], ["T"])
        jac_x = ca.jacobian(self.f_xdot_nominal(xs, u), xs)
        jac_u = ca.jacobian(self.f_xdot_nominal(xs, u), u)
        self.f_jacobians = ca.Function("AB", [xs, u], [jac_x, jac_u], ["x", "u"], ["A", "B"])
        self._batched: dict[int, ca.Function] = {}
        self._steppers: dict[int, ca.Function] = {}

    # ---- numeric evaluation ------------------------------------------------------------
    def _check_x(self, x, name: str = "x") -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.nx,):
            raise ValueError(f"{name} must have {self.nx} entries (state of {self!r}), got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} contains NaN or inf: {x}")
        return x

    def _check_u(self, u, name: str = "u") -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.nu,):
            raise ValueError(f"{name} must have {self.nu} entries (inputs of {self!r}), got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise ValueError(f"{name} contains NaN or inf: {u}")
        return u

    def _check_w(self, w, batch_shape=()) -> np.ndarray:
        if w is None:
            return np.zeros(batch_shape + (self.nw,))
        w = np.asarray(w, dtype=float)
        if w.shape[-1:] != (self.nw,):
            raise ValueError(
                f"w must have {self.nw} entries (force on payload, then on each quad), got shape {w.shape}"
            )
        if not np.all(np.isfinite(w)):
            raise ValueError(f"w contains NaN or inf: {w}")
        return w

    def xdot(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """Continuous-time dynamics; x (nx,) or a batch (B, nx) with u (B, nu)."""
        x, u = self._check_x(x), self._check_u(u)
        w = self._check_w(w, x.shape[:-1])
        if x.ndim == 1:
            return np.asarray(self.f_xdot(x, u, w)).ravel()
        batch = x.shape[0]
        fn = self._batched.get(batch)
        if fn is None:
            fn = self._batched[batch] = self.f_xdot.map(batch)
        return np.asarray(fn(x.T, np.broadcast_to(u, (batch, self.nu)).T,
                             np.broadcast_to(w, (batch, self.nw)).T)).T

    def mass_matrix(self, x: np.ndarray) -> np.ndarray:
        """M(q) = d2T/dqdot2."""
        x = self._check_x(x)
        return np.asarray(self.f_mass_rhs(x, np.zeros(self.nu), np.zeros(self.nw))[0])

    def rhs(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """f(q, qdot, u) of M(q) qddot = f."""
        x, u = self._check_x(x), self._check_u(u)
        return np.asarray(self.f_mass_rhs(x, u, self._check_w(w))[1]).ravel()

    def generalised_force(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """Generalised forces Q = d(input power)/d(qdot) of the inputs and disturbance (eq. 3.9)."""
        x, u = self._check_x(x), self._check_u(u)
        return np.asarray(self.f_generalised_force(x, u, self._check_w(w))).ravel()

    def energy(self, x: np.ndarray) -> tuple[float, float]:
        """Kinetic and potential energy (J)."""
        T, U = self.f_energy(self._check_x(x))
        return float(T), float(U)

    def input_power(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> float:
        """Power delivered by thrusts, torques and the disturbance forces (W)."""
        x, u = self._check_x(x), self._check_u(u)
        return float(self.f_power(x, u, self._check_w(w)))

    def positions(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Payload position (3,) and quad positions (N, 3)."""
        pos = np.asarray(self.f_positions(self._check_x(x)))
        return pos[:, 0], pos[:, 1:].T

    def velocities(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Payload velocity (3,) and quad velocities (N, 3) in the world frame."""
        vel = np.asarray(self.f_velocities(self._check_x(x)))
        return vel[:, 0], vel[:, 1:].T

    def accelerations(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Payload acceleration (3,) and quad accelerations (N, 3) in the world frame."""
        x, u = self._check_x(x), self._check_u(u)
        acc = np.asarray(self.f_accelerations(x, u, self._check_w(w)))
        return acc[:, 0], acc[:, 1:].T

    def cable_directions(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) unit vectors from the payload to each quad."""
        return np.asarray(self.f_cable_directions(self._check_x(x))).T

    def thrust_directions(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) body z axes in the world frame."""
        return np.asarray(self.f_thrust_directions(self._check_x(x))).T

    def tensions(self, x: np.ndarray, u: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """Cable tensions (N): the cable force along rho on each quad, from its own Newton law.

        A negative value means the cable would have to push: the taut-cable model is then
        outside its validity (thesis hypothesis 3).
        """
        return np.asarray(self.f_tensions(self._check_x(x), self._check_u(u), self._check_w(w))).ravel()

    # ---- linearisation -------------------------------------------------------------------
    def linearize(self, x: np.ndarray, u: np.ndarray, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians A = df/dx, B = df/du by AD; with dt, the exact zero-order-hold pair.

        ZOH: [[Ad, Bd], [0, I]] = expm([[A, B], [0, 0]] dt); the affine term of a
        linearisation away from equilibrium is the caller's (see ``affine_discretize``).
        """
        x, u = self._check_x(x), self._check_u(u)
        A, B = (np.asarray(m) for m in self.f_jacobians(x, u))
        if dt is None:
            return A, B
        _require_positive("dt", dt)
        return zoh(A, B, dt)

    def affine_discretize(self, x: np.ndarray, u: np.ndarray, dt: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact ZOH discretisation of the linearisation about any (x, u), not only a trim:
        x_{k+1} ~ Ad x_k + Bd u_k + cd with cd from the drift f(x,u) - A x - B u."""
        A, B = self.linearize(x, u)
        c = self.xdot(x, u) - A @ x - B @ u
        n, m = self.nx, self.nu
        M = np.zeros((n + m + 1, n + m + 1))
        M[:n, :n], M[:n, n:n + m], M[:n, -1] = A, B, c
        E = scipy.linalg.expm(M * dt)
        return E[:n, :n], E[:n, n:n + m], E[:n, -1]

    # ---- integration ----------------------------------------------------------------------
    def stepper(self, substeps: int = 4) -> ca.Function:
        """CasADi Function (x, u, w, dt) -> x after one zero-order-hold interval of fixed-step RK4."""
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        fn = self._steppers.get(substeps)
        if fn is None:
            x, u, w = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu), ca.MX.sym("w", self.nw)
            dt = ca.MX.sym("dt")
            h = dt / substeps
            f = self.f_xdot
            xk = x
            for _ in range(substeps):
                k1 = f(xk, u, w)
                k2 = f(xk + h / 2 * k1, u, w)
                k3 = f(xk + h / 2 * k2, u, w)
                k4 = f(xk + h * k3, u, w)
                xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            fn = self._steppers[substeps] = ca.Function(f"rk4x{substeps}", [x, u, w, dt], [xk],
                                                        ["x", "u", "w", "dt"], ["xnext"])
        return fn

    def step(self, x: np.ndarray, u: np.ndarray, dt: float, *, substeps: int = 4,
             w: np.ndarray | None = None) -> np.ndarray:
        """Integrate the nonlinear plant over dt with u held constant (RK4, `substeps` steps)."""
        x, u = self._check_x(x), self._check_u(u)
        _require_positive("dt", dt)
        return np.asarray(self.stepper(substeps)(x, u, self._check_w(w), dt)).ravel()

    # ---- equilibria ------------------------------------------------------------------------
    def formation_angles(self, heading: float = np.pi, elevation: float = np.pi / 4) -> np.ndarray:
        """Default formation: quads evenly spaced in azimuth from `heading`, cables at
        `elevation` above the horizontal (one quad: straight up). Returned in this system's
        convention as an (N, 2) array of (alpha, beta).

        With two quads and the default heading this is the thesis' chapter 5 point in the
        "single" convention (alpha1 = alpha2 = 90 deg, beta1 = 45, beta2 = -45 deg), i.e.
        alpha1 = 180, alpha2 = 0 deg at 45 deg elevation in "azel" (eq. 3.33, alpha_F = 180).
        """
        out = np.empty((self.n_quads, 2))
        for k in range(self.n_quads):
            if self.n_quads == 1:
                rho = np.array([0.0, 0.0, 1.0])
            else:
                az = heading + 2 * np.pi * k / self.n_quads
                rho = np.array([np.cos(az) * np.cos(elevation), np.sin(az) * np.cos(elevation),
                                np.sin(elevation)])
            out[k] = cable_angles_of(self.convention, rho)
        return out

    def trim(self, cable_angles: np.ndarray | None = None, yaw: float | np.ndarray = 0.0,
             payload_position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> Trim:
        """Hover equilibrium with the given cable angles ((N, 2), this system's convention),
        yaw per quad (scalar or (N,)) and payload position. Unpacks as (x_eq, u_eq).

        Each quad tilts to balance its cable's pull: thrust F_K = m_K g e3 + T_K rho_K, with
        the tensions T from the payload's balance sum_K T_K rho_K = mP g e3 (least squares;
        minimum-norm when N > 3). Raises ValueError if no taut-cable equilibrium exists.
        """
        n = self.n_quads
        angles = self.formation_angles() if cable_angles is None else np.asarray(cable_angles, float)
        if angles.shape != (n, 2) or not np.all(np.isfinite(angles)):
            raise ValueError(f"cable_angles must be a finite ({n}, 2) array of (alpha, beta), got {angles!r}")
        yaw = np.broadcast_to(np.asarray(yaw, float), (n,))
        pos = np.asarray(payload_position, float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)) or not np.all(np.isfinite(yaw)):
            raise ValueError("payload_position must be 3 finite numbers and yaw finite")
        rhos = np.array([cable_direction(self.convention, a, b) for a, b in angles])  # (N,3)
        weight = np.array([0.0, 0.0, self.payload_mass * self.g])
        tensions, *_ = np.linalg.lstsq(rhos.T, weight, rcond=None)
        imbalance = np.linalg.norm(rhos.T @ tensions - weight)
        if imbalance > 1e-9 * weight[2] or np.any(tensions <= 0):
            raise ValueError(
                f"no taut-cable equilibrium for cable angles {np.degrees(angles).round(3).tolist()} deg "
                f"({self.convention!r} convention): the cables cannot hold the payload's weight "
                f"(force imbalance {imbalance:.3g} N, tensions {tensions.round(4).tolist()} N). "
                "All cables must pull upward and the payload's weight must lie in the cone of "
                "cable directions; one quad needs a vertical cable."
            )
        q = np.zeros(self.nq)
        q[:3] = pos
        u = np.zeros(self.nu)
        for k, quad in enumerate(self.quads):
            force = np.array([0.0, 0.0, quad.mass * self.g]) + tensions[k] * rhos[k]
            c, s = np.cos(yaw[k]), np.sin(yaw[k])
            d = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) @ (force / np.linalg.norm(force))
            phi, theta = -np.arcsin(np.clip(d[1], -1, 1)), np.arctan2(d[0], d[2])
            q[3 + 5 * k: 8 + 5 * k] = [*angles[k], phi, theta, yaw[k]]
            u[4 * k] = np.linalg.norm(force)
        x = self.join_state(q, np.zeros(self.nq))
        M = self.mass_matrix(x)
        if np.linalg.cond(M) > 1e12:
            raise ValueError(
                f"the mass matrix is singular at this trim ({self.convention!r} convention with "
                "a vertical cable has no defined azimuth): use convention='single' for a vertical cable"
            )
        residual = float(np.max(np.abs(self.xdot(x, u))))
        return Trim(x=x, u=u, tensions=tensions, cable_angles=angles, residual=residual)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of (A, B) over dt."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]
