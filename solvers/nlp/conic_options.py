"""The options of CasADi's conic (QP) plugins for the SQP subproblems of
:mod:`solvers.nlp.casadi_nlp`'s ``casadi/sqpmethod+<qp>`` backends and their RTI steps,
and IPOPT's options shared by ``casadi/ipopt`` and the ``ipopt`` QP plugin. Why each is
what it is, with the measurements behind them: docs/nlp.md."""
from __future__ import annotations

__all__ = ["QP_PLUGINS", "VIA_NLPSOL", "conic_plugin", "ipopt_options", "qp_options"]

#: the QP solvers that solve the SQP subproblems of these OCPs correctly (docs/nlp.md): CasADi
#: conic plugins by their names, and NLP solvers (``VIA_NLPSOL``) through the ``nlpsol`` plugin
QP_PLUGINS = ("hpipm", "piqp", "osqp", "qpoases", "ipopt")
VIA_NLPSOL = ("ipopt",)


def conic_plugin(qp: str) -> str:
    """The CasADi conic plugin that runs QP solver ``qp`` (an NLP solver: ``nlpsol``)."""
    return "nlpsol" if qp in VIA_NLPSOL else qp


def ipopt_options(tol: float, max_iter: int) -> dict:
    """IPOPT's options at tolerance ``tol`` shared by the NLP backend and the QP solver:
    every tolerance at ``tol``, mumps, no bound relaxation, adaptive barrier, printing off."""
    return {"print_level": 0, "sb": "yes", "tol": tol, "constr_viol_tol": tol, "dual_inf_tol": tol,
            "compl_inf_tol": tol, "max_iter": max_iter, "linear_solver": "mumps",
            "bound_relax_factor": 0.0, "mu_strategy": "adaptive"}


def qp_options(plugin: str, tol: float, *, gap_tol: float | None = None, structure: dict | None = None) -> dict:
    """Explicit options of a CasADi conic plugin at QP tolerance ``tol``, printing off.
    ``gap_tol``: the duality gap's tolerance where the plugin tests one (PIQP), at least
    ``tol``: sqpmethod's QPs get the NLP's tolerance (a QP's answer is a search direction
    there, and the SQP's own test at the NLP tolerance judges where it leads); the RTI and
    initial-plan QPs, whose answer is the step, keep ``tol``."""
    if plugin == "osqp":
        return {"osqp": {"eps_abs": tol, "eps_rel": 0.0, "max_iter": 20000, "polish": True, "verbose": False},
                "warm_start_primal": True, "warm_start_dual": True, "error_on_fail": False}
    if plugin == "piqp":
        # sqpmethod's gap at the NLP's tolerance, not the QP's: on t5.2-spiral's approach
        # (two quads, N = 50) the gap of many SQP QPs stalls at 3.0-3.4e-7 with the residuals
        # at 1e-10 and PIQP's barrier at 1e-18 (round-off in the gap's terms), so PIQP
        # (0.6.3 in CasADi 3.8.2) ran to its 250-iteration limit at eps_duality_gap_abs =
        # 1e-8 and steps 10 and 12 took 15 and 14 s; with the gap at 1e-6 they took 1.9 and
        # 1.3 s, every input the same to 1e-6 (measured, 14 steps). The RTI step's QPs keep
        # the QP's: at 1e-6, 12 RTI steps of tests' path-constrained OCP ended 1.1e-4 from
        # IPOPT's inputs (1e-4 at 1e-8)
        gap = max(tol, gap_tol if gap_tol is not None else tol)
        return {"piqp": {"eps_abs": tol, "eps_rel": 0.0, "eps_duality_gap_abs": gap, "verbose": False},
                "error_on_fail": False}
    if plugin == "qpoases":
        # enableEqualities: rows with lba == uba (the dynamics) are equalities, always active.
        # Without it qpOASES starts them as inequalities: on the RTI step of t4.3-eight (one
        # quad, N = 10; full-rank equalities, positive definite Hessian) its initial homotopy
        # stopped at a division by zero in the TQ factorisation ("Initialisation failed") on
        # every step; with it, 30 of 30 steps verified (measured)
        return {"printLevel": "none", "sparse": True, "enableEqualities": True, "error_on_fail": False}
    if plugin == "ipopt":
        # an interior point on a convex QP: the constant Hessian and Jacobians evaluated once,
        # no bound relaxation (the QP's bounds are the step's exact box)
        ip = dict(ipopt_options(tol, 500), hessian_constant="yes", jac_c_constant="yes", jac_d_constant="yes")
        return {"nlpsol": "ipopt", "nlpsol_options": {"ipopt": ip, "print_time": False},
                "error_on_fail": False}
    if plugin == "hpipm":
        # complementarity 10x looser: at 1e-8 hpipm hit iter_max 200 on every NMPC QP (two
        # quads, N = 50), at 1e-7 it converged in 15-18 iterations (measured)
        opts = {"hpipm": {"mode": "robust", "res_g_max": tol, "res_b_max": tol, "res_d_max": tol,
                          "res_m_max": 10 * tol, "iter_max": 200, "warm_start": 0}, "error_on_fail": False}
        opts.update(structure or {})
        return opts
    raise ValueError(f"no options known for QP plugin {plugin!r}; choose one of {', '.join(QP_PLUGINS)}")
