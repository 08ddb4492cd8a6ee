r"""The accuracy measures of a :class:`solvers.nlp.ocp.MultipleShootingOCP` (its base class
:class:`OCPAccuracy`) and :func:`kkt_measures`: what every NLP backend's answer is verified
by (KKT residuals), and the merit terms of the SQP's line search (cost, constraint values,
violation). Methods of the OCP, kept in their own module; they read the transcription's
attributes (``stages``, ``_g_of``, ``_grad_f``, ``_cost``, ``_fns``, ``_library`` ...)."""
from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .buffered import BufferedCall

__all__ = ["OCPAccuracy", "kkt_measures"]


class OCPAccuracy:
    """KKT residuals, cost, constraint values and violation of the OCP at a point."""

    def _kkt_parts(self) -> dict:
        """What :meth:`lagrangian_values` reuses: the cost gradient's call, the constant
        Jacobian's transpose (CSR), the rows and variables of each stage's F and h."""
        if "kkt" not in self._fns:
            st = self.stages[:self.N]
            self._fns["kkt"] = {
                "grad_f": BufferedCall(self._grad_f),
                "JcT": sp.csr_matrix(self.constant_jacobian().sparse()).T.tocsr(),
                "xu": np.stack([np.concatenate([s.x, s.u]) for s in st]),  # (N, nx + nu)
                "gap": np.stack([s.gap for s in st]),  # (N, nx)
                "h": np.stack([s.h for s in st]) if self.nh else None}  # (N, nh)
        return self._fns["kkt"]

    def lagrangian_values(self, w: np.ndarray, p: np.ndarray, lam_g: np.ndarray, lam_x: np.ndarray,
                          evals: tuple | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """(g, ``grad f + J'lam_g + lam_x``, f) at (w, p, lam), CasADi's signs.

        ``evals``: the stage values and Jacobians at w (F values (nx, N), their Jacobian
        (nx, N (nx + nu)), h values, h Jacobian; the last two None without path rows), as
        :meth:`stage_jacobians` returns them, where the caller has them (an SQP at its
        accepted point); otherwise evaluated here. J'lam_g is taken
        stage by stage: the constant rows' part, minus dF/d(x_k, u_k)' times the gap rows'
        multipliers, plus dh/d(x_k, u_k)' times the path rows'."""
        kp = self._kkt_parts()
        w = np.asarray(w, float).ravel()
        lam_g, lam_x = np.asarray(lam_g, float).ravel(), np.asarray(lam_x, float).ravel()
        Xn, Jac, Hv, HJ = evals if evals is not None else self.stage_jacobians(*self.unpack(w)[:2])
        N, nxu = self.N, self.nx + self.nu
        g = self.constraint_values(w, p, Xn, Hv)
        f, grad = kp["grad_f"](w, p)
        grad = grad.ravel() + kp["JcT"] @ lam_g + lam_x
        stage = -np.einsum("ikj,ki->kj", np.asarray(Jac).reshape(self.nx, N, nxu), lam_g[kp["gap"]])
        if self.nh:
            stage += np.einsum("ikj,ki->kj", np.asarray(HJ).reshape(self.nh, N, nxu), lam_g[kp["h"]])
        grad[kp["xu"]] += stage  # each stage's (x_k, u_k) once: no index repeats
        return g, grad, float(f[0, 0])

    def kkt_residuals(self, w: np.ndarray, p: np.ndarray, lam_g: np.ndarray, lam_x: np.ndarray,
                      evals: tuple | None = None) -> tuple[float, float, float, float]:
        """(primal residual, dual residual, complementarity, objective) at (w, lam), unscaled:
        the max violation of the rows and bounds; the inf-norm of ``grad f + J'lam_g +
        lam_x`` (:meth:`lagrangian_values`, ``evals`` as there) and of any multiplier pushing
        on an absent bound; the max of |lam| times the distance to the bound its sign says
        is active."""
        g, grad, f = self.lagrangian_values(w, p, lam_g, lam_x, evals)
        pr, du, gap = kkt_measures(np.asarray(w, float).ravel(), g, grad, np.asarray(lam_g, float).ravel(),
                                   np.asarray(lam_x, float).ravel(), self.lbg, self.ubg, self.lbx, self.ubx)
        return pr, du, gap, f

    def primal_residual(self, w: np.ndarray, p: np.ndarray) -> float:
        """Max violation of the rows and bounds at w (no derivatives: one mapped F call)."""
        if "g" not in self._fns:
            fn = ca.Function("g", [self.w_sym, self.p_sym], [self.g_expr()])
            self._fns["g"] = {"f": fn, "call": BufferedCall(fn)}
        g = self._fns["g"]["call"](w, p)[0].ravel()
        return _max_violation(np.asarray(w, float).ravel(), g, self.lbg, self.ubg, self.lbx, self.ubx)

    def cost(self, w: np.ndarray, p: np.ndarray) -> float:
        """The objective at (w, p)."""
        if "cost" not in self._fns:
            self._fns["cost"] = {"call": BufferedCall(self._cost)}
        return float(self._fns["cost"]["call"](w, p)[0][0, 0])

    def constraint_values(self, w: np.ndarray, p: np.ndarray, Xn: np.ndarray, Hn: np.ndarray | None) -> np.ndarray:
        """g(w, p) from the stage values ``Xn = F(x_k, u_k)`` (nx, N) and ``Hn = h(x_k, u_k)``
        (nh, N; None without path rows), which a caller evaluated already (g is linear in
        them): no stage function is called."""
        if "g_of" not in self._fns:
            self._fns["g_of"] = {"call": BufferedCall(self._g_of)}
        Hn = np.zeros((self.nh, self.N)) if Hn is None else Hn
        return self._fns["g_of"]["call"](w, p, Xn, Hn)[0].ravel().copy()

    def violation(self, w: np.ndarray, g: np.ndarray) -> float:
        """The l1 norm of the violation of the rows (values ``g``) and bounds at ``w``: the
        infeasibility term of an exact-penalty merit function."""
        w = np.asarray(w, float).ravel()
        return float(np.sum(np.maximum(self.lbg - g, 0.0)) + np.sum(np.maximum(g - self.ubg, 0.0))
                     + np.sum(np.maximum(self.lbx - w, 0.0)) + np.sum(np.maximum(w - self.ubx, 0.0)))

    def max_slack(self, w: np.ndarray) -> float:
        """The largest slack at w (0 without soft bounds): how far the soft bounds are violated."""
        _, _, S = self.unpack(w)
        return float(np.max(S, initial=0.0)) if S.size else 0.0


def _max_violation(w: np.ndarray, g: np.ndarray, lbg: np.ndarray, ubg: np.ndarray, lbx: np.ndarray,
                   ubx: np.ndarray) -> float:
    """The largest violation of the rows (values ``g``) and bounds at ``w`` (0 if none)."""
    return float(max(np.max(np.maximum(lbg - g, g - ubg), initial=0.0),
                     np.max(np.maximum(lbx - w, w - ubx), initial=0.0), 0.0))


def kkt_measures(w: np.ndarray, g: np.ndarray, grad_lag: np.ndarray, lam_g: np.ndarray, lam_x: np.ndarray,
                 lbg: np.ndarray, ubg: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> tuple[float, float, float]:
    """(primal residual, dual residual, complementarity) of ``min f s.t. lbg <= g <= ubg,
    lbx <= w <= ubx`` at a point, from the constraint values and the Lagrangian's gradient
    (CasADi's sign convention: lam > 0 pushes on the upper bound); the QP step of the RTI
    scheme is measured by the same function."""
    viol = _max_violation(w, g, lbg, ubg, lbx, ubx)
    lam = np.concatenate([lam_g, lam_x])
    v = np.concatenate([g, w])
    lo, hi = np.concatenate([lbg, lbx]), np.concatenate([ubg, ubx])
    wrong_sign = np.where(lam > 0, lam * ~np.isfinite(hi), 0.0) + np.where(lam < 0, -lam * ~np.isfinite(lo), 0.0)
    dual = float(max(np.max(np.abs(grad_lag), initial=0.0), np.max(wrong_sign, initial=0.0)))
    d_hi = np.where(np.isfinite(hi), hi - v, 0.0)
    d_lo = np.where(np.isfinite(lo), v - lo, 0.0)
    comp = np.where(lam > 0, lam * d_hi, -lam * d_lo)
    comp[lo == hi] = 0.0
    return viol, dual, float(np.max(np.abs(comp), initial=0.0))
