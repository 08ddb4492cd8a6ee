"""Save and reload QP instances as .npz files, in qpsolvers' layout.

The keys are qpsolvers' (``Problem.save``): P, q, G, h, A, b, lb, ub, with an absent entry
stored as a pickled None that loads as None. Dense problems written here therefore load with
``qpsolvers.Problem.load`` (hence qpbenchmark's test sets) and vice versa. qpsolvers' own
save densifies P and cannot store a sparse G or A at all; here a sparse matrix M is stored
as its CSC parts M_data, M_indices, M_indptr, M_shape and comes back as a CSC matrix (such
files need :func:`load_problem`; qpsolvers' loader stops at the missing key). Files are
written atomically: a temporary file in the same directory, then ``os.replace``.
"""
from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as sp

KEYS = ("P", "q", "G", "h", "A", "b", "lb", "ub")
FORMAT_VERSION = 1


def save_problem(path: str | os.PathLike, problem: qpsolvers.Problem) -> str:
    """Write ``problem`` to ``path`` (used as given, no extension added); returns the path."""
    arrays: dict[str, Any] = {"cablebench_format": np.array(FORMAT_VERSION)}
    for key in KEYS:
        value = getattr(problem, key)
        if sp.issparse(value):
            M = sp.csc_matrix(value)
            arrays.update({f"{key}_data": M.data, f"{key}_indices": M.indices,
                           f"{key}_indptr": M.indptr, f"{key}_shape": np.array(M.shape)})
        else:  # None becomes a 0-d object array, as in qpsolvers
            arrays[key] = np.array(value, dtype=None if value is None else float)
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path


def load_problem(path: str | os.PathLike) -> qpsolvers.Problem:
    """Read a problem written by :func:`save_problem` or by ``qpsolvers.Problem.save``."""
    with np.load(path, allow_pickle=False) as data:
        files = set(data.files)

        def entry(key: str) -> Any:
            if f"{key}_data" in files:
                shape = tuple(int(s) for s in data[f"{key}_shape"])
                return sp.csc_matrix(
                    (data[f"{key}_data"], data[f"{key}_indices"], data[f"{key}_indptr"]),
                    shape=shape)
            if key not in files:
                return None
            try:
                return data[key]
            except ValueError:  # a pickled None: the entry is absent
                return None

        values = {key: entry(key) for key in KEYS}
    if values["P"] is None or values["q"] is None:
        raise ValueError(f"{os.fspath(path)} holds no QP: P and q are required")
    return qpsolvers.Problem(**values)
