"""The acados family of the solver layer, listed only where acados is set up
(``cablebench setup acados``, :mod:`solvers.acados.install`; :func:`unavailable` says why
not): ``acados/sqp_rti`` and ``acados/sqp`` (NLP backends on
:class:`solvers.nlp.ocp.MultipleShootingOCP`, HPIPM with partial condensing), their
``+qpoases`` variants (qpOASES on the fully condensed QP), and ``acados/hpipm`` (an LQ
backend, the linear MPC through acados). Generated solvers are cached on disk
(:mod:`solvers.acados.build`)."""
from __future__ import annotations

from typing import Callable

from . import install

__all__ = ["backends", "unavailable"]


def unavailable() -> str:
    """Why the acados backends are not listed ("" when they are)."""
    return install.locate()[1]


def backends() -> dict[str, Callable]:
    """The acados backends, or none when acados is not set up."""
    if install.locate()[0] is None:
        return {}
    from .lq_backend import AcadosLQBackend
    from .nlp_backend import AcadosNLPBackend, backend_names

    return {**{name: AcadosNLPBackend for name in backend_names()}, "acados/hpipm": AcadosLQBackend}
