"""Time-varying sequences of LQ problems on one compiled form: ``ParametricQP.update_from`` and
``update_matrices(d=, x0=)`` (rows relinearised every step, as the RTI step and the LMPC's
taut-cable rows need), the session reusing its compiled form, and the Riccati screen taking
new row values. Every answer is checked against a fresh compile of the same problem solved by
Clarabel (a second formulation and solver)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import solvers
from solvers.lq import ParametricQP

from test_lq import _assert_same_problem, constrained_lq, random_lq, solve_clarabel


def relinearised(lq, rng, scale=0.05):
    """The same layout with new dynamics, rows, row bounds (same finite pattern) and x0."""
    other = random_lq(rng, lq.nx, lq.nu, lq.N)
    d = lq.d + scale * np.abs(rng.standard_normal(lq.d.shape))  # inf stays inf
    return dataclasses.replace(lq, A=0.5 * (lq.A + other.A), B=lq.B * (1 + scale), c=other.c,
                               C=lq.C * (1 + scale * rng.standard_normal(lq.C.shape)), D=lq.D, d=d,
                               x0=lq.x0 + scale * rng.standard_normal(lq.nx))


@pytest.mark.parametrize("form", ["sparse", "condensed"])
def test_update_from_equals_a_fresh_compile(form):
    rng = np.random.default_rng(5)
    lq = constrained_lq(rng, soft_cd=True)
    qp = lq.compile(form, dense_blocks=True)
    P, G = qp.P, qp.G
    for _ in range(3):
        lq = relinearised(lq, rng)
        assert qp.update_from(lq)
        assert qp.P is P and qp.G is G
        _assert_same_problem(qp.problem(), lq.compile(form).problem())
        X, U = qp.unpack(solve_clarabel(qp.problem()).x, x0=lq.x0)
        Xr, Ur = lq.compile(form).unpack(solve_clarabel(lq.compile(form).problem()).x, x0=lq.x0)
        np.testing.assert_allclose(U, Ur, atol=1e-6)


def test_new_values_in_some_rows_equal_a_fresh_compile():
    """New values in a few rows of C and D (as t5.2's relinearised tension rows), then in
    others, then in A alone: every matrix equals a fresh compile's, the rows changed before
    included."""
    rng = np.random.default_rng(8)
    lq = constrained_lq(rng, soft_cd=True)
    nc = 5
    d = np.full((lq.N, nc), 10.0)
    d[3, 1] = np.inf  # a missing row
    lq = dataclasses.replace(lq, C=rng.standard_normal((nc, lq.nx)), D=rng.standard_normal((nc, lq.nu)), d=d)
    qp = lq.compile("sparse", dense_blocks=True)
    G = qp.G
    for rows in ([0, 2], [4], list(range(nc)), []):
        C, D = lq.C.copy(), lq.D.copy()
        C[:, rows] *= 1 + 0.1 * rng.standard_normal(C[:, rows].shape)
        D[:, rows] += 0.1 * rng.standard_normal(D[:, rows].shape)
        A = lq.A if rows else 0.9 * lq.A
        lq = dataclasses.replace(lq, A=A, C=C, D=D)
        assert qp.update_from(lq) and qp.G is G
        _assert_same_problem(qp.problem(), lq.compile("sparse").problem())


def test_update_from_refuses_another_layout():
    rng = np.random.default_rng(6)
    lq = constrained_lq(rng)
    qp = lq.compile("sparse", dense_blocks=True)
    before = qp.lq
    d = lq.d.copy()
    d[0, 0] = np.inf  # a row that existed is gone
    assert not qp.update_from(dataclasses.replace(lq, d=d))
    assert not qp.update_from(dataclasses.replace(lq, u_ub=2 * lq.u_ub))
    assert qp.lq is before
    with pytest.raises(ValueError, match="which entries are finite"):
        qp.update_matrices(d=d)
    with pytest.raises(ValueError, match="x0: expected shape"):
        qp.update_matrices(x0=np.zeros(lq.nx + 1))


@pytest.mark.parametrize("backend", ["piqp", "riccati+piqp", "riccati+clarabel", "hpipm"])
def test_a_session_solves_a_time_varying_sequence_on_one_form(backend):
    """LQData with new A, B, C, D, d every step: each answer equals Clarabel's on a fresh
    compile, and QP backends keep one compiled form (no recompile per step)."""
    if backend not in solvers.available_backends():
        pytest.skip(f"{backend} not installed")
    rng = np.random.default_rng(7)
    lq = constrained_lq(rng, soft_cd=True)
    session = solvers.open_session(backend, "default")
    forms = set()
    for _ in range(4):
        lq = relinearised(lq, rng)
        res = session.solve(lq)
        assert res.success("default"), (backend, res.status, res.message)
        ref_qp = lq.compile("sparse")
        _, U_ref = ref_qp.unpack(solve_clarabel(ref_qp.problem()).x, x0=lq.x0)
        # at the default profile's tolerance (hpipm's verified answers lie up to 4e-4 off here)
        np.testing.assert_allclose(res.extra["U"], U_ref, atol=1e-3 * max(1.0, np.abs(U_ref).max()))
        if session.accepts == "qp":
            forms.add(id(session._compiled["sparse"][1]))
    assert len(forms) <= 2  # the first compile, then at most one with every block entry stored


def test_the_riccati_screen_takes_new_row_values():
    """The screen's row table keeps its layout and takes the new C, D, d (answers as Clarabel's)."""
    rng = np.random.default_rng(8)
    lq = constrained_lq(rng)
    session = solvers.open_session("riccati+piqp", "high")
    backend = session._backend
    session.solve(lq)
    table = backend._structure
    for _ in range(3):
        lq = relinearised(lq, rng, scale=0.2)
        res = session.solve(lq)
        assert res.success("high")
        assert backend._structure is table  # the same layout: rows refreshed, not rebuilt
        np.testing.assert_allclose(table.rows.rhs[table.rows.cd], lq.d[np.isfinite(lq.d)])
        ref_qp = ParametricQP(lq, "sparse")
        _, U_ref = ref_qp.unpack(solve_clarabel(ref_qp.problem()).x, x0=lq.x0)
        np.testing.assert_allclose(res.extra["U"], U_ref, atol=1e-5 * max(1.0, np.abs(U_ref).max()))
