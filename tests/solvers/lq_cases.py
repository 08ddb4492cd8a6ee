"""Random LQ problems shared by the LQ backend tests (riccati+<qp>, hpipm, acados/hpipm)."""
from __future__ import annotations

import numpy as np

from solvers.lq import LQData


def random_lq(seed: int | np.random.Generator, N: int = 8, nx: int = 5, nu: int = 2) -> LQData:
    """A random time-varying LQ problem without inequalities: stable-ish dynamics, positive
    definite weights, random x0, c, q, r. ``seed`` may be a Generator that the caller goes
    on drawing from (the constrained variants draw their rows after it)."""
    rng = np.random.default_rng(seed)
    A = np.eye(nx) + 0.3 * rng.standard_normal((N, nx, nx)) / np.sqrt(nx)
    B = rng.standard_normal((N, nx, nu)) / np.sqrt(nx)
    M = rng.standard_normal((N + 1, nx, nx))
    Q = M @ np.swapaxes(M, 1, 2) / nx + 0.1 * np.eye(nx)
    M = rng.standard_normal((N, nu, nu))
    R = M @ np.swapaxes(M, 1, 2) / nu + 0.1 * np.eye(nu)
    return LQData(A=A, B=B, Q=Q, R=R, x0=rng.standard_normal(nx), c=0.1 * rng.standard_normal((N, nx)),
                  q=rng.standard_normal((N + 1, nx)), r=rng.standard_normal((N, nu)))
