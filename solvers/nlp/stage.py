"""The stage functions of a multiple-shooting OCP (:mod:`solvers.nlp.ocp`): the discrete map
``F(x, u) -> x+`` (:class:`StageModel`) and the nonlinear path constraints ``lo <= h(x, u)
<= hi`` (:class:`PathConstraint`), each with its Jacobian and, on request, the Hessian of
``lam'F`` / ``lam'h``, as expanded SX; and the MX wrappers that CasADi's external looks up
by name (:func:`_ad_functions`), so that AD of an NLP calling them runs their compiled code.
Like the rest of ``solvers``, it knows nothing of quadrotors.
"""
from __future__ import annotations

import hashlib

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

__all__ = ["PathConstraint", "StageModel"]


class StageModel:
    """The discrete map ``F(x, u) -> x+`` of an OCP with its Jacobian ``F_jac(x, u) ->
    (x+, dF/d(x, u))`` (default: CasADi's AD of F, expanded to SX) and, built on request,
    the Hessian ``F_hess(x, u, lam) -> d2(lam'F)/d(x, u)2`` (AD of F)."""

    def __init__(self, F: ca.Function, F_jac: ca.Function | None = None) -> None:
        if F.n_in() != 2 or F.n_out() != 1:
            raise ValueError(f"StageModel: F must map (x, u) to x+, got {F.n_in()} inputs, {F.n_out()} outputs")
        self.nx, self.nu = F.size1_in(0), F.size1_in(1)
        if F.size1_out(0) != self.nx:
            raise ValueError(f"StageModel: F maps {self.nx} states to {F.size1_out(0)}; it must return x+")
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        if not F.is_a("SXFunction"):
            F = F.expand()
        xn = F(x, u)
        self.F = ca.Function("F", [x, u], [xn], ["x", "u"], ["xnext"])
        if F_jac is None:
            F_jac = ca.Function("F_jac", [x, u], [xn, ca.jacobian(xn, ca.vertcat(x, u))])
        if F_jac.size_out(1) != (self.nx, self.nx + self.nu):
            raise ValueError(f"StageModel: F_jac must return (x+, dF/d(x, u)) of shape ({self.nx}, "
                             f"{self.nx + self.nu}), got {F_jac.size_out(1)}")
        if not F_jac.is_a("SXFunction"):
            F_jac = F_jac.expand()
        self.F_jac = ca.Function("F_jac", [x, u], F_jac(x, u), ["x", "u"], ["xnext", "jac"])
        self._hess: ca.Function | None = None

    @property
    def key(self) -> str:
        """A short hash of the model (its serialised map and Jacobian): library names."""
        return hashlib.sha256(self.F.serialize().encode() + self.F_jac.serialize().encode()).hexdigest()[:10]

    def hessian(self) -> ca.Function:
        """``(x, u, lam) -> d2(lam'F)/d(x, u)2`` by AD of F (built on first use: it is the
        largest of the stage functions)."""
        if self._hess is None:
            x, u, lam = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("lam", self.nx)
            H = ca.hessian(ca.dot(lam, self.F(x, u)), ca.vertcat(x, u))[0]
            self._hess = ca.Function("F_hess", [x, u, lam], [H], ["x", "u", "lam"], ["hess"])
        return self._hess


class PathConstraint:
    """Nonlinear path constraints ``lo <= h(x, u) <= hi`` of every stage k < N, with the
    Jacobian ``dh/d(x, u)`` and, built on request, the Hessian of ``lam'h`` (AD, SX)."""

    def __init__(self, h: ca.Function, lo: ArrayLike, hi: ArrayLike) -> None:
        if h.n_in() != 2 or h.n_out() != 1:
            raise ValueError(f"PathConstraint: h must map (x, u) to one vector, got {h.n_in()} inputs, "
                             f"{h.n_out()} outputs")
        self.nx, self.nu, self.nh = h.size1_in(0), h.size1_in(1), h.size1_out(0)
        lo, hi = (np.broadcast_to(np.asarray(a, float), (self.nh,)).copy() for a in (lo, hi))
        if np.any(lo > hi):
            raise ValueError(f"PathConstraint: lo > hi in rows {np.flatnonzero(lo > hi).tolist()}")
        self.lo, self.hi = lo, hi
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        if not h.is_a("SXFunction"):
            h = h.expand()
        hv = h(x, u)
        self.h = ca.Function("h", [x, u], [hv], ["x", "u"], ["h"])
        self.h_jac = ca.Function("h_jac", [x, u], [hv, ca.jacobian(hv, ca.vertcat(x, u))], ["x", "u"], ["h", "jac"])
        self._hess: ca.Function | None = None

    @property
    def key(self) -> str:
        """A short hash of h (its serialised function): library names."""
        return hashlib.sha256(self.h.serialize().encode()).hexdigest()[:10]

    def hessian(self) -> ca.Function:
        """``(x, u, lam) -> d2(lam'h)/d(x, u)2``."""
        if self._hess is None:
            x, u, lam = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("lam", self.nh)
            H = ca.hessian(ca.dot(lam, self.h(x, u)), ca.vertcat(x, u))[0]
            self._hess = ca.Function("h_hess", [x, u, lam], [H], ["x", "u", "lam"], ["hess"])
        return self._hess


def _ad_functions(m: "StageModel | PathConstraint", name: str, second_order: bool) -> list[ca.Function]:
    """The stage function of ``m`` (the map F or the path function h) named ``name`` with
    the derivative functions CasADi's external looks up by name (``jac_<name>``,
    ``adj1_<name>`` and, with ``second_order``, ``jac_adj1_<name>``) on the model's fast
    Jacobian and Hessian, so that CasADi's AD of an NLP calling it runs compiled code. MX
    wrappers around the SX stage functions: each is generated once per library."""
    path = isinstance(m, PathConstraint)
    f, f_jac, o = (m.h, m.h_jac, "h") if path else (m.F, m.F_jac, "xnext")
    nx, nu, ny = m.nx, m.nu, f.size1_out(0)
    x, u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    out, lam = ca.MX.sym(f"out_{o}", ny), ca.MX.sym(f"adj_{o}", ny)
    _, J = f_jac(x, u)
    Jx, Ju = J[:, :nx], J[:, nx:]
    fns = [ca.Function(name, [x, u], [f(x, u)], ["x", "u"], [o]),
           ca.Function(f"jac_{name}", [x, u, out], [Jx, Ju], ["x", "u", f"out_{o}"],
                       [f"jac_{o}_x", f"jac_{o}_u"]),
           ca.Function(f"adj1_{name}", [x, u, out, lam], [ca.densify(ca.mtimes(Jx.T, lam)), ca.densify(ca.mtimes(Ju.T, lam))],
                       ["x", "u", f"out_{o}", f"adj_{o}"], ["adj_x", "adj_u"])]
    if second_order:
        H = m.hessian()(x, u, lam)
        oax, oau = ca.MX.sym("out_adj_x", nx), ca.MX.sym("out_adj_u", nu)
        fns.append(ca.Function(
            f"jac_adj1_{name}", [x, u, out, lam, oax, oau],
            [H[:nx, :nx], H[:nx, nx:], ca.MX(nx, ny), Jx.T, H[nx:, :nx], H[nx:, nx:], ca.MX(nu, ny), Ju.T],
            ["x", "u", f"out_{o}", f"adj_{o}", "out_adj_x", "out_adj_u"],
            ["jac_adj_x_x", "jac_adj_x_u", f"jac_adj_x_out_{o}", f"jac_adj_x_adj_{o}",
             "jac_adj_u_x", "jac_adj_u_u", f"jac_adj_u_out_{o}", f"jac_adj_u_adj_{o}"]))
    return fns
