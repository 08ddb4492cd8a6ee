"""Random LQ problems shared by the LQ backend tests (riccati+<qp>, hpipm, acados/hpipm)."""
from __future__ import annotations

import dataclasses

import numpy as np

from solvers.lq import LQData, solve_riccati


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


def constrained_lq(seed: int, N: int = 8, nx: int = 5, nu: int = 2, *, soft_state: bool = False,
                   two_sided: bool = False) -> LQData:
    """A random time-varying LQ problem (:func:`random_lq`) whose input bounds, hard bound on
    x[0] and general rows cut its unconstrained optimum: all lie 1 % outside the trajectory
    of half its inputs. Rows 0-2 are one-sided, row 1 soft and missing at stage 3.
    ``soft_state``: a soft bound on x[1] at half that trajectory's (the unconstrained plan
    violates it). ``two_sided``: rows 3 and 4, row 0 and its negation (one two-sided row).
    (``test_riccati_screen`` has its own, whose rows come from a second random stream.)"""
    rng = np.random.default_rng(seed)
    lq = random_lq(rng, N, nx, nu)
    _, U0, _ = solve_riccati(lq)
    Uf = 0.5 * U0
    Xf = lq.rollout(Uf)
    ub = 1.01 * np.abs(Uf).max()
    xb = np.full(nx, np.inf)
    xb[0] = 1.01 * np.abs(Xf[1:, 0]).max()
    soft_x = np.zeros(nx, bool)
    if soft_state:
        xb[1], soft_x[1] = 0.5 * np.abs(Xf[1:, 1]).max(), True
    C, D = rng.standard_normal((3, nx)), rng.standard_normal((3, nu))
    if two_sided:
        C, D = np.vstack([C, C[:1], -C[:1]]), np.vstack([D, D[:1], -D[:1]])
    d = np.einsum("ij,kj->ki", C, Xf[:-1]) + np.einsum("ij,kj->ki", D, Uf)
    d = np.vstack([d.max(axis=0) + 0.01] * N)
    d[3, 1] = np.inf
    soft_cd = np.zeros(len(C), bool)
    soft_cd[1] = True
    extra = {"soft_x": soft_x} if soft_state else {}
    return dataclasses.replace(lq, u_lb=-ub, u_ub=ub, x_lb=-xb, x_ub=xb, C=C, D=D, d=d, soft_cd=soft_cd,
                               rho=50.0, rho_quad=0.5, **extra)
