r"""``rti/<backend>``: the Gauss-Newton step of a :class:`solvers.nlp.ocp.MultipleShootingOCP`
posed as a stage-structured LQ problem (:class:`solvers.lq.LQData`) and solved by any QP or
LQ backend of the registry (``rti/riccati+piqp``, ``rti/hpipm``, ``rti/piqp``...).

Why: the step's QP has the OCP's stage structure (A_k, B_k per interval, rows per stage).
CasADi's conic interface hands it over as one sparse QP (``casadi/sqpmethod+<qp>``:
62-81 ms per step on the two-quad Table 5.2 OCP at N = 50, measured with its Jacobian at
2 ms), while the suite's LQ backends exploit the structure (a Riccati factorisation
screened against the rows, HPIPM's OCP interface). The step is the same QP: the OCP's
Gauss-Newton step in absolute variables, i.e. at the linearisation point (X, U) of the
shifted previous iterate::

    x_{k+1} = A_k x_k + B_k u_k + c_k,   c_k = F(X_k, U_k) - A_k X_k - B_k U_k
    lo <= G u_k <= hi                                (the OCP's input rows)
    h_lo <= h(X_k, U_k) + H_k [x_k - X_k; u_k - U_k] <= h_hi   (its path rows, linearised)
    the OCP's state bounds (soft ones with the same exact penalty, hard ones as bounds)

with the OCP's own cost (quadratic: its Hessian is the Gauss-Newton one), so its solution
is the full Gauss-Newton step; ``tests/solvers/test_nlp_lq_step.py`` checks it against
``casadi/sqpmethod+piqp``'s step, primal and multipliers.

The LQ problem is compiled once (``ParametricQP``, every block entry stored) and updated
in place every step (``update_matrices``: A, B, c, C, D, d, x0, q, r), so QP backends keep
their setup and LQ backends their structure. The answer is judged by the inner session's
verification (the residuals of the step's QP, as for every RTI step); the multipliers are
mapped back to the OCP's rows in CasADi's signs (``lam_g``, ``lam_x``: the warm start the
controller shifts).

Timing, per step (``extra``): ``t_wall_jacobian`` (the stage Jacobians, one mapped call),
``t_wall_lq`` (building the LQ data: the modelling layer), ``t_wall_QP`` (the inner
backend's own solve time), ``qp_wall`` (the inner session's wall time, its conversions
included); ``t_wall_total`` covers all of it but the inner session's judging of the QP's
answer, which is the suite's (``verify_time``, in the stats and the result).
"""
from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from ..types import Profile, Status, all_finite
from .ocp import MultipleShootingOCP, OCPProblem

__all__ = ["INNER_FAMILIES", "LQStepBackend", "backends"]

#: families whose backends are listed as ``rti/<name>``: the structure-exploiting LQ
#: backends and the native sparse QP solvers (any other QP backend works through
#: ``solvers.registry.register("rti/<name>", LQStepBackend)``)
INNER_FAMILIES = ("riccati", "hpipm", "acados", "piqp", "clarabel", "osqp", "proxqp")
PREFIX = "rti/"


def inner_backends() -> list[str]:
    """The QP and LQ backends of :data:`INNER_FAMILIES` installed here that can take the
    step (not plain ``riccati``, which answers only unconstrained problems)."""
    from ..registry import family_backends

    return [name for family in INNER_FAMILIES for name, make in family_backends(family).items()
            if name != "riccati" and getattr(make, "accepts", "qp") in ("qp", "lq")]


def backends() -> dict[str, Callable]:
    """``rti/<name>`` for every :func:`inner_backends` name."""
    return {PREFIX + name: LQStepBackend for name in inner_backends()}


class LQStepBackend:
    """Real-time iterations of an OCP through the LQ/QP backend ``name[len("rti/"):]``
    (see the module docstring). Options: ``hessian`` (only "gauss-newton"); ``max_iter``
    and ``solver_options`` are refused (one step, the inner backend's defaults)."""

    accepts = "nlp"
    kind = "rti"
    prefix = PREFIX
    hessian = "gauss-newton"
    iteration_limit = 1

    @staticmethod
    def takes_rti_steps(name: str) -> bool:
        """Yes: one Gauss-Newton step per call (what nmpc_rti runs)."""
        return True

    @staticmethod
    def solves_to_convergence(name: str) -> bool:
        """One Gauss-Newton step per call: not an NLP solver (nmpc does not list it)."""
        return False

    def __init__(self, name: str, profile: Profile, time_limit: float | None = None, *,
                 hessian: str | None = None, max_iter: int | None = None,
                 solver_options: dict | None = None) -> None:
        pre = self.prefix
        if not name.startswith(pre) or len(name) == len(pre):
            raise ValueError(f"backend name {name!r}: expected '{pre}<QP or LQ backend>', e.g. '{pre}riccati+piqp'")
        if hessian not in (None, "gauss-newton"):
            raise ValueError(f"{name}: the real-time iteration uses the Gauss-Newton Hessian, got hessian={hessian!r}")
        inner_profile = self._check_options(name, profile, max_iter, solver_options)
        from ..registry import accepts, open_session

        self.name, self.profile, self.time_limit = name, profile, time_limit
        self.qp = name[len(pre):]
        if accepts(self.qp) not in ("qp", "lq"):
            raise ValueError(f"{name}: {self.qp!r} is not a QP or LQ backend")
        self.session = open_session(self.qp, inner_profile, time_limit=time_limit)
        if self.session.accepts == "qp" and self.session.lq_form != "sparse":
            raise ValueError(f"{name}: {self.qp!r} solves LQ problems in the {self.session.lq_form!r} form, "
                             "whose memory grows with N^2; pick a sparse QP or an LQ backend")
        self._ocp: MultipleShootingOCP | None = None

    def _check_options(self, name: str, profile: Profile, max_iter: int | None,
                       solver_options: dict | None) -> Profile:
        """Refuse what the method does not take; the accuracy profile of the step's QP."""
        if max_iter not in (None, 1) or solver_options:
            raise ValueError(f"{name} takes one Gauss-Newton step per call: no max_iter or solver_options")
        return profile

    # ------------------------------------------------------------------ setup
    def setup(self, ocp: MultipleShootingOCP) -> None:
        """The LQ template of ``ocp`` compiled once, and the mapped stage functions."""
        if self._ocp is ocp:
            return
        if ocp.hard_bounds != "box" and len(ocp.i_hard):
            raise ValueError(f"{self.name}: hard state bounds as rows (hard_bounds='rows') are not mapped; "
                             "use hard_bounds='box'")
        from ..lq import LQData

        self._ocp = ocp
        self.rows = _Rows(ocp)
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        soft = np.zeros(nx, bool)
        soft[ocp.i_soft] = True
        xlb = np.where(np.isin(np.arange(nx), ocp.ib), ocp.x_lo, -np.inf)
        xub = np.where(np.isin(np.arange(nx), ocp.ib), ocp.x_hi, np.inf)
        has_x = bool(len(ocp.ib))
        Q = np.concatenate([np.broadcast_to(ocp.Q, (N, nx, nx)), ocp.Qf[None]])
        nc = self.rows.nc
        lq = LQData(A=np.zeros((N, nx, nx)), B=np.zeros((N, nx, nu)), Q=Q, R=ocp.R, x0=np.zeros(nx), N=N,
                    x_lb=np.broadcast_to(xlb, (N, nx)) if has_x else None,
                    x_ub=np.broadcast_to(xub, (N, nx)) if has_x else None,
                    C=np.zeros((N, nc, nx)) if nc else None, D=np.zeros((N, nc, nu)) if nc else None,
                    d=np.zeros((N, nc)) if nc else None, soft_x=soft if ocp.ns else False,
                    cd_twins=self.rows.twins if nc else None, rho=ocp.rho, rho_quad=ocp.rho_quad)
        self.lq_qp = lq.compile("sparse", dense_blocks=True)
        self._slack_shape = (N, ocp.ns)
        self.session.prepare(self.lq_qp)  # a build of the QP solver's structure is setup (acados)

    def _qp_setup(self, ocp: MultipleShootingOCP) -> None:
        self.setup(ocp)

    # ------------------------------------------------------------------ steps
    def solve(self, problem: OCPProblem, warm: Any) -> tuple[dict | None, dict, str | None]:
        """Refused (an error message): this backend takes RTI steps, it does not solve to convergence."""
        return None, {}, (f"{self.name} takes real-time iterations (one Gauss-Newton step), it does not "
                          "solve the NLP to convergence: use it with nmpc_rti")

    def rti_step(self, problem: OCPProblem, warm: Any) -> tuple[dict | None, dict, str | None]:
        """One Gauss-Newton SQP step from ``warm``, its QP solved by the LQ backend."""
        return self.gauss_newton_step(problem, warm)

    def evaluate(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, ...]:
        """(F values (nx, N), their Jacobian (nx, N (nx + nu)), h values, h Jacobian; the
        last two None without path rows) of the stages at (X, U), as new arrays."""
        return tuple(None if a is None else a.copy() for a in self._ocp.stage_jacobians(X, U))

    def gauss_newton_step(self, problem: OCPProblem, warm: Any, evals: tuple | None = None
                          ) -> tuple[dict | None, dict, str | None]:
        """(solution, stats, error) of one full Gauss-Newton step from ``warm.x``; ``evals``:
        :meth:`evaluate` at ``warm.x`` if the caller has it already."""
        ocp = problem.ocp
        self.setup(ocp)
        try:
            t0 = time.perf_counter()
            X, U, _ = ocp.unpack(warm.x)
            Xn, Jac, Hv, HJ = evals if evals is not None else self.evaluate(X, U)
            t1 = time.perf_counter()
            lin = self._linearisation(problem, X, U, Xn, Jac, Hv, HJ)
            self.lq_qp.update_matrices(**lin)
            t2 = time.perf_counter()
            res = self.session.solve(self.lq_qp)
            t3 = time.perf_counter()
            sol = self._solution(res, lin, problem.p) if res.x is not None and all_finite(res.x) else None
        except Exception as exc:  # recorded, never raised
            return None, {}, f"{type(exc).__name__}: {exc}"
        stats = {"status": res.status, "success": res.status is Status.OPTIMAL,
                 "return_status": f"{self.qp}: {res.status} {res.message}".strip(), "iter_count": 1,
                 # the inner QP's judging is the suite's (verify_time), not the step's own work
                 "t_wall_total": t3 - t0 - res.verify_time, "t_wall_jacobian": t1 - t0, "t_wall_lq": t2 - t1,
                 "t_wall_QP": res.solve_time, "qp_wall": res.wall_time, "qp_iter_count": res.iterations,
                 "qp_path": res.extra.get("path", ""), "qp_warm_start": bool(res.extra.get("warm_start")),
                 "qp_residuals": (res.primal_residual, res.dual_residual, res.duality_gap),
                 "qp_objective": res.objective, "verify_time": res.verify_time}
        if sol is None:
            return None, stats, f"{self.qp}: {res.status} without a finite answer ({res.message})"
        return sol, stats, None

    def _linearisation(self, problem: OCPProblem, X, U, Xn, Jac, Hv, HJ) -> dict[str, np.ndarray]:
        """The LQ data of the step at (X, U): dynamics, rows, parameters."""
        ocp = problem.ocp
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        J = Jac.reshape(nx, N, nx + nu).transpose(1, 0, 2)
        A, B = J[:, :, :nx], J[:, :, nx:]
        c = Xn.T - np.einsum("kij,kj->ki", A, X[:-1]) - np.einsum("kij,kj->ki", B, U)
        p = problem.p
        x0 = p[:nx]
        Xr = p[nx:nx + (N + 1) * nx].reshape(N + 1, nx)
        Ur = p[nx + (N + 1) * nx:].reshape(N, nu)
        q = np.concatenate([-Xr[:N] @ ocp.Q.T, -(ocp.Qf @ Xr[N])[None]])
        out = dict(A=A, B=B, c=c, x0=x0, q=q, r=-Ur @ ocp.R.T)
        if self.rows.nc:
            Hx = Hu = h0 = None
            if HJ is not None:
                H = HJ.reshape(ocp.nh, N, nx + nu).transpose(1, 0, 2)
                Hx, Hu = H[:, :, :nx], H[:, :, nx:]
                h0 = Hv.T - np.einsum("kij,kj->ki", Hx, X[:-1]) - np.einsum("kij,kj->ki", Hu, U)
            out.update(zip(("C", "D", "d"), self.rows.matrices(Hx, Hu, h0)))
        return out

    def _solution(self, res, lin: dict, p: np.ndarray) -> dict:
        """The new iterate and its multipliers in the OCP's layout and CasADi's signs."""
        ocp, qp, rows = self._ocp, self.lq_qp, self.rows
        N, nx = ocp.N, ocp.nx
        X, U = qp.unpack(res.x, x0=lin["x0"])
        S = qp.slacks(res.x).reshape(self._slack_shape) if ocp.ns else None
        w = ocp.pack(X, U, S)
        y = np.zeros(N * nx) if res.y is None else np.asarray(res.y, float)
        z = np.zeros(qp.n_ineq) if res.z is None else np.asarray(res.z, float)
        zb = np.zeros(qp.n_vars) if res.z_box is None else np.asarray(res.z_box, float)
        lam_g, lam_x = np.zeros(ocp.n_g), np.zeros(ocp.n_w)
        Y = y.reshape(N, nx)
        lam_g[rows.gap_dst] = y  # gap_k: x_{k+1} - F = 0 and the QP's x_{k+1} - A x - B u = c
        Z = z[:rows.n_cd].reshape(N, rows.nc)
        lam_g[rows.g_dst] = rows.multipliers(Z)
        if ocp.ns:  # soft state rows: x - s <= hi (+z), x + s >= lo (-z)
            n_up = len(rows.up_dst)
            lam_g[rows.up_dst] = z[rows.n_cd:rows.n_cd + n_up]
            lam_g[rows.dn_dst] = -z[rows.n_cd + n_up:]
            lam_x[ocp.idx_s] = zb[qp.slack_index].reshape(self._slack_shape)
        lam_x[ocp.idx_x[1:]] = zb[qp.x_index]  # hard state bounds (box)
        # x_0's row (x_0 - x0 = 0): stationarity in x_0 of its cost, gap_0 and stage 0's rows
        grad0 = ocp.Q @ (lin["x0"] - p[nx:2 * nx]) - lin["A"][0].T @ Y[0]
        if rows.nc:
            grad0 = grad0 + lin["C"][0].T @ Z[0]
        lam_g[ocp.stages[0].x0] = -grad0
        return {"x": w, "lam_g": lam_g, "lam_x": lam_x}  # no "f": its callers evaluate the cost

    def close(self) -> None:
        """Close the LQ backend's session and forget the OCP."""
        self.session.close()
        self._ocp = None


class _Rows:
    """The OCP's inequality rows as the LQ problem's one-sided C/D rows: per stage, the
    finite upper then lower sides of the input rows ``G u`` and of the path rows ``h``
    (linearised), and where each LQ row's multiplier goes in the OCP's ``lam_g``."""

    def __init__(self, ocp: MultipleShootingOCP) -> None:
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        gu, gl = np.flatnonzero(np.isfinite(ocp.g_hi)), np.flatnonzero(np.isfinite(ocp.g_lo))
        hu = np.flatnonzero(np.isfinite(ocp.path.hi)) if ocp.nh else np.zeros(0, int)
        hl = np.flatnonzero(np.isfinite(ocp.path.lo)) if ocp.nh else np.zeros(0, int)
        self.gu, self.gl, self.hu, self.hl = gu, gl, hu, hl
        self.nc = len(gu) + len(gl) + len(hu) + len(hl)
        # each row's negated twin (the other side of one two-sided OCP row), -1 for none; both
        # index lists are sorted, so the rows common to upper and lower line up
        self.twins = np.full(self.nc, -1)
        for o, upper, lower in ((0, gu, gl), (len(gu) + len(gl), hu, hl)):
            up, lo = o + np.flatnonzero(np.isin(upper, lower)), o + len(upper) + np.flatnonzero(np.isin(lower, upper))
            self.twins[up], self.twins[lo] = lo, up
        self.n_cd = N * self.nc
        D_u = np.concatenate([ocp.G[gu], -ocp.G[gl]]) if len(ocp.G) else np.zeros((0, nu))
        self._D_u = np.broadcast_to(D_u, (N,) + D_u.shape)
        self._C_u = np.zeros((N, len(gu) + len(gl), nx))
        self._d_u = np.broadcast_to(np.concatenate([ocp.g_hi[gu], -ocp.g_lo[gl]]), (N, len(gu) + len(gl)))
        self._h_lo, self._h_hi = (ocp.path.lo, ocp.path.hi) if ocp.nh else (None, None)
        # destinations: the gap rows (stage-major); lam_g[g_dst] = (upper z) - (lower z) per
        # input and path row, stage-major
        self.gap_dst = np.concatenate([st.gap for st in ocp.stages[:N]]).astype(int)
        self.g_dst = np.concatenate([np.concatenate([st.ug, st.h]) for st in ocp.stages[:N]]).astype(int)
        up = np.flatnonzero(np.isfinite(ocp.x_hi[ocp.i_soft]))
        dn = np.flatnonzero(np.isfinite(ocp.x_lo[ocp.i_soft]))
        xb = [st.xb for st in ocp.stages[1:N + 1]]
        self.up_dst = np.concatenate([r[:len(up)] for r in xb]).astype(int) if ocp.ns else np.zeros(0, int)
        self.dn_dst = np.concatenate([r[len(up):len(up) + len(dn)] for r in xb]).astype(int) if ocp.ns else np.zeros(0, int)
        self._m = len(ocp.G)

    def matrices(self, Hx, Hu, h0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C, D, d) of every stage: ``C x + D u <= d``; ``h0 = h - Hx X - Hu U`` at the
        linearisation point, so the path rows read ``h_lo <= h0 + Hx x + Hu u <= h_hi``."""
        Cs, Ds, ds = [self._C_u], [self._D_u], [self._d_u]
        if Hx is not None:
            for idx, sign, bound in ((self.hu, 1.0, self._h_hi), (self.hl, -1.0, self._h_lo)):
                Cs.append(sign * Hx[:, idx])
                Ds.append(sign * Hu[:, idx])
                ds.append(sign * (bound[idx] - h0[:, idx]))
        return (np.concatenate(Cs, axis=1), np.concatenate(Ds, axis=1), np.concatenate(ds, axis=1))

    def multipliers(self, Z: np.ndarray | None) -> np.ndarray:
        """lam_g of the input and path rows (stage-major, the OCP's row order) from the LQ
        rows' multipliers Z (N, nc)."""
        if Z is None:
            return np.zeros(0)
        m, nh = self._m, 0 if self._h_lo is None else len(self._h_lo)
        N = Z.shape[0]
        out = np.zeros((N, m + nh))
        o = 0
        for idx, sign, off in ((self.gu, 1.0, 0), (self.gl, -1.0, 0), (self.hu, 1.0, m), (self.hl, -1.0, m)):
            out[:, off + idx] += sign * Z[:, o:o + len(idx)]
            o += len(idx)
        return out.ravel()
