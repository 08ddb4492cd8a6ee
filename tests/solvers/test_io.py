"""save_problem / load_problem: round trips, qpsolvers compatibility, atomic writes."""
import os

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from solvers import load_problem, save_problem
from solvers.metrics import kkt_qp

KEYS = ("P", "q", "G", "h", "A", "b", "lb", "ub")


def assert_same(a: qpsolvers.Problem, b: qpsolvers.Problem) -> None:
    for key in KEYS:
        u, v = getattr(a, key), getattr(b, key)
        assert (u is None) == (v is None), key
        if u is None:
            continue
        assert sp.issparse(u) == sp.issparse(v), key
        if sp.issparse(u):
            assert isinstance(v, sp.csc_matrix) and u.shape == v.shape
            u, v = u.toarray(), v.toarray()
        np.testing.assert_array_equal(u, v, err_msg=key)


def test_sparse_round_trip_keeps_csc_infinities_and_absent_entries(tmp_path):
    problem, _ = kkt_qp(12, 5, 3, seed=1)
    problem.ub = None  # an absent entry next to infinite ones in lb and h
    path = save_problem(tmp_path / "qp.npz", problem)
    assert_same(problem, load_problem(path))


def test_dense_files_are_interchangeable_with_qpsolvers(tmp_path):
    problem, _ = kkt_qp(6, 3, 2, seed=2, dense=True)
    problem.G, problem.h = None, None
    ours = save_problem(tmp_path / "ours.npz", problem)
    assert_same(problem, qpsolvers.Problem.load(ours))
    theirs = tmp_path / "theirs.npz"
    problem.save(str(theirs))
    assert_same(problem, load_problem(theirs))


def test_write_is_atomic(tmp_path, monkeypatch):
    first, _ = kkt_qp(5, 2, 1, seed=3)
    path = tmp_path / "qp.npz"
    save_problem(path, first)

    def broken_savez(f, **arrays):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    second, _ = kkt_qp(7, 2, 1, seed=4)
    with pytest.raises(OSError, match="disk full"):
        save_problem(path, second)
    assert os.listdir(tmp_path) == ["qp.npz"]  # no temporary file left behind
    assert_same(first, load_problem(path))  # the old file is intact


def test_file_without_a_qp_is_rejected(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.ones(3))
    with pytest.raises(ValueError, match="P and q are required"):
        load_problem(path)
