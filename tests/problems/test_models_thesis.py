"""The printed thesis entries that are right agree with the model derived by AD.

Typed in here (and only here) as an independent check: eqs. 3.16-3.18 (one quad, "single"
convention) and 3.35-3.37 (two quads, "azel" convention). Entries with known typos
(DESIGN.md; the problems.models docstring) are checked to *differ*, so that the list of
typos stays true.
"""
import numpy as np
import pytest

from problems.models import PayloadSystem

C, S = np.cos, np.sin
RNG = np.random.default_rng(7)


def random_state(system, scale=0.4):
    trim = system.trim()
    x = trim.x + scale * RNG.standard_normal(system.nx)
    u = trim.u + scale * RNG.standard_normal(system.nu)
    return x, u


def printed_single(system, x, u):
    """Eqs. 3.16 (Q), 3.17 (M), 3.18 (f) as printed."""
    (xp, yp, zp, a, b, f, t, p), qd = x[0::2], x[1::2]
    da, db, df, dt, dp = qd[3:]
    Fz, Mx, My, Mz = u
    q = system.quads[0]
    mP, mQ, L, g = system.payload_mass, q.mass, q.cable_length, system.g
    Ix, Iy, Iz = q.inertia
    Q = np.array([
        Fz * (C(f) * C(p) * S(t) + S(f) * S(p)),
        Fz * (-C(p) * S(f) + C(f) * S(t) * S(p)),
        Fz * C(t) * C(f),
        Fz * L * C(b) * (C(a) * C(t) * C(f) + S(a) * (-C(p) * S(f) + C(f) * S(t) * S(p))),
        Fz * L * (-C(t) * C(f) * S(a) * S(b) + C(a) * S(b) * (-C(p) * S(f) + C(f) * S(t) * S(p))
                  - C(b) * (C(f) * C(p) * S(t) + S(f) * S(p))),
        Mx,
        My * C(f) - Mz * S(f),
        -Mx * S(t) + C(t) * (Mz * C(f) + My * S(f)),
    ])
    mt = mP + mQ
    M11 = np.array([
        [mt, 0, 0, 0, -L * mQ * C(b)],
        [0, mt, 0, L * mQ * C(b) * S(a), L * mQ * C(a) * S(b)],
        [0, 0, mt, L * mQ * C(a) * C(b), -L * mQ * S(a) * S(b)],
        [0, L * mQ * C(b) * S(a), L * mQ * C(a) * C(b), L**2 * mQ * C(b) ** 2, 0],
        [-L * mQ * C(b), L * mQ * C(a) * S(b), -L * mQ * S(a) * S(b), 0, L**2 * mQ],
    ])
    M22 = np.array([
        [Ix, 0, -Ix * S(t)],
        [0, Iy * C(f) ** 2 + Iz * S(f) ** 2, (Iy - Iz) * C(t) * C(f) * S(f)],
        [-Ix * S(t), (Iy - Iz) * C(t) * C(f) * S(f), Ix * S(t) ** 2 + C(t) ** 2 * (Iz * C(f) ** 2 + Iy * S(f) ** 2)],
    ])
    M = np.zeros((8, 8))
    M[:5, :5], M[5:, 5:] = M11, M22
    fvec = {
        1: Fz * C(f) * C(p) * S(t) + Fz * S(f) * S(p) - L * mQ * S(b) * db**2,
        2: -Fz * C(p) * S(f) + Fz * C(f) * S(t) * S(p)
        + L * mQ * (2 * S(a) * S(b) * da * db - C(a) * C(b) * (da**2 + db**2)),
        3: -g * mt + Fz * C(t) * C(f) + L * mQ * (2 * C(a) * S(b) * da * db + C(b) * S(a) * (da**2 + db**2)),
        4: L * C(b) * (C(a) * (-g * mQ + Fz * C(t) * C(f)) + Fz * S(a) * (-C(p) * S(f) + C(f) * S(t) * S(p)))
        + 2 * L * mQ * S(b) * da * db,
        5: -L * ((-g * mQ + Fz * C(t) * C(f)) * S(a) * S(b)
                 + Fz * (C(a) * S(b) * (C(p) * S(f) - C(f) * S(t) * S(p)) + C(b) * (C(f) * C(p) * S(t) + S(f) * S(p)))
                 + L * mQ * C(b) * S(b) * da**2),
        6: Mx + (-Iy + Iz) * C(f) * S(f) * dt**2 + C(t) * (Ix + (Iy - Iz) * C(2 * f)) * dt * dp
        + (Iy - Iz) * C(t) ** 2 * C(f) * S(f) * dp**2,
        7: My * C(f) - Mz * S(f) + (Iy - Iz) * S(2 * f) * dt * df
        + C(t) * dp * (-(Ix + (Iy - Iz) * C(2 * f)) * df + S(t) * (Ix - Iz * C(f) ** 2 - Iy * S(f) ** 2) * dp),
        8: -Mx * S(t) + C(t) * (Mz * C(f) + My * S(f)) + (Iy - Iz) * C(f) * S(t) * S(f) * dt**2
        + (-Iy + Iz) * C(t) ** 2 * S(2 * f) * df * dp
        + dt * (C(t) * (Ix + (-Iy + Iz) * C(2 * f)) * df + S(2 * t) * (-Ix + Iz * C(f) ** 2 + Iy * S(f) ** 2) * dp),
    }
    return Q, M, fvec


def printed_two(system, x, u):
    """Eqs. 3.35 (Q), 3.36 (M), 3.37 (f) as printed, azel convention (eq. 3.20 corrected)."""
    q, qd = x[0::2], x[1::2]
    a1, b1, f1, t1, p1, a2, b2, f2, t2, p2 = q[3:]
    da1, db1, df1, dt1, dp1, da2, db2, df2, dt2, dp2 = qd[3:]
    F1, Mx1, My1, Mz1, F2, Mx2, My2, Mz2 = u
    mP, g = system.payload_mass, system.g
    m1, m2 = system.quads[0].mass, system.quads[1].mass
    L = system.quads[0].cable_length
    I1, I2 = system.quads[0].inertia, system.quads[1].inertia

    def Qk(F, a, b, f, t, p):
        return (
            -F * L * C(b) * (C(a - p) * S(f) + C(f) * S(t) * S(a - p)),  # Q4 with the cos(beta) restored
            F * L * (C(b) * C(t) * C(f) + S(b) * (-C(f) * C(a - p) * S(t) + S(f) * S(a - p))),
        )

    def Qrot(Mx, My, Mz, f, t):
        return (Mx, My * C(f) - Mz * S(f), -Mx * S(t) + C(t) * (Mz * C(f) + My * S(f)))

    Q = np.array([
        F1 * C(f1) * C(p1) * S(t1) + F2 * C(f2) * C(p2) * S(t2) + F1 * S(f1) * S(p1) + F2 * S(f2) * S(p2),
        -F1 * C(p1) * S(f1) - F2 * C(p2) * S(f2) + F1 * C(f1) * S(t1) * S(p1) + F2 * C(f2) * S(t2) * S(p2),
        F1 * C(t1) * C(f1) + F2 * C(t2) * C(f2),
        *Qk(F1, a1, b1, f1, t1, p1), *Qrot(Mx1, My1, Mz1, f1, t1),
        *Qk(F2, a2, b2, f2, t2, p2), *Qrot(Mx2, My2, Mz2, f2, t2),
    ])
    M = np.zeros((13, 13))
    mt = mP + m1 + m2
    M[0, 0] = M[1, 1] = M[2, 2] = mt
    for m, a, b, i in ((m1, a1, b1, 3), (m2, a2, b2, 8)):
        col_a = [-L * m * C(b) * S(a), L * m * C(a) * C(b), 0]
        col_b = [-L * m * C(a) * S(b), -L * m * S(a) * S(b), L * m * C(b)]
        M[:3, i], M[i, :3] = col_a, col_a
        M[:3, i + 1], M[i + 1, :3] = col_b, col_b
        M[i, i], M[i + 1, i + 1] = L**2 * m * C(b) ** 2, L**2 * m
    for (Ix, Iy, Iz), f, t, i in ((I1, f1, t1, 5), (I2, f2, t2, 10)):
        M[i:i + 3, i:i + 3] = [
            [Ix, 0, -Ix * S(t)],
            [0, Iy * C(f) ** 2 + Iz * S(f) ** 2, (Iy - Iz) * C(t) * C(f) * S(f)],
            [-Ix * S(t), (Iy - Iz) * C(t) * C(f) * S(f), Ix * S(t) ** 2 + C(t) ** 2 * (Iz * C(f) ** 2 + Iy * S(f) ** 2)],
        ]

    def f_alpha(F, m, a, b, f, t, p, da, db):
        return L * C(b) * (-F * (C(a - p) * S(f) + C(f) * S(t) * S(a - p)) + 2 * L * m * S(b) * da * db)

    def f_phi(Mx, I, f, t, df, dt, dp):
        Ix, Iy, Iz = I
        return (Mx + (-Iy + Iz) * C(f) * S(f) * dt**2 + C(t) * (Ix + (Iy - Iz) * C(2 * f)) * dt * dp
                + (Iy - Iz) * C(t) ** 2 * C(f) * S(f) * dp**2)

    def f_psi(Mx, My, Mz, I, f, t, df, dt, dp):
        Ix, Iy, Iz = I
        return (-Mx * S(t) + C(t) * (Mz * C(f) + My * S(f)) + (Iy - Iz) * C(f) * S(t) * S(f) * dt**2
                + (-Iy + Iz) * C(t) ** 2 * S(2 * f) * df * dp
                + dt * (C(t) * (Ix + (-Iy + Iz) * C(2 * f)) * df + S(2 * t) * (-Ix + Iz * C(f) ** 2 + Iy * S(f) ** 2) * dp))

    fvec = {
        2: Q[1] + L * (2 * m1 * C(a1) * S(b1) * da1 * db1 + m1 * C(b1) * S(a1) * (da1**2 + db1**2)
                       + 2 * m2 * C(a2) * S(b2) * da2 * db2 + m2 * C(b2) * S(a2) * (da2**2 + db2**2)),
        3: -g * mt + Q[2] + L * m1 * S(b1) * db1**2 + L * m2 * S(b2) * db2**2,
        4: f_alpha(F1, m1, a1, b1, f1, t1, p1, da1, db1),
        6: f_phi(Mx1, I1, f1, t1, df1, dt1, dp1),
        8: f_psi(Mx1, My1, Mz1, I1, f1, t1, df1, dt1, dp1),
        9: f_alpha(F2, m2, a2, b2, f2, t2, p2, da2, db2),
        11: f_phi(Mx2, I2, f2, t2, df2, dt2, dp2),
    }
    return Q, M, fvec


@pytest.mark.parametrize("trial", range(5))
def test_single_quad_printed_entries(trial):
    s = PayloadSystem.single()
    x, u = random_state(s)
    Q, M, fvec = printed_single(s, x, u)
    np.testing.assert_allclose(s.mass_matrix(x), M, atol=1e-12)
    np.testing.assert_allclose(s.generalised_force(x, u), Q, atol=1e-12)
    f = s.rhs(x, u)
    for i in (1, 2, 3, 5, 6, 7, 8):
        np.testing.assert_allclose(f[i - 1], fvec[i], atol=1e-10, err_msg=f"f{i}")
    # f4's typo: the Coriolis term is printed 2 L mQ sb da db where the model has
    # 2 L^2 mQ cb sb da db (the L cb factor falls outside the bracket). Visible with
    # beta != 0 and both cable rates nonzero:
    x[s.x_index("beta1")], x[s.x_index("dalpha1")], x[s.x_index("dbeta1")] = 0.6, 1.0, -1.0
    f4_model, f4_printed = s.rhs(x, u)[3], printed_single(s, x, u)[2][4]
    assert abs(f4_model - f4_printed) > 1e-3, "f4 is listed as a thesis typo but matches the model"


@pytest.mark.parametrize("trial", range(5))
def test_two_quad_printed_entries(trial):
    s = PayloadSystem.two(convention="azel")
    x, u = random_state(s)
    Q, M, fvec = printed_two(s, x, u)
    np.testing.assert_allclose(s.mass_matrix(x), M, atol=1e-12)
    np.testing.assert_allclose(s.generalised_force(x, u), Q, atol=1e-12)
    f = s.rhs(x, u)
    for i, value in fvec.items():
        np.testing.assert_allclose(f[i - 1], value, atol=1e-10, err_msg=f"f{i}")
