"""A run's BLAS threads: one unless the environment sets them (bench.runner.threads)."""
from __future__ import annotations

import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS, so that threadpoolctl sees it)
from threadpoolctl import threadpool_info

from bench.runner.threads import blas_threads, limited_blas_threads


def _blas_pools() -> list[int]:
    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]


def test_runs_get_one_blas_thread_unless_the_environment_says_otherwise(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert blas_threads() == 1
    with limited_blas_threads():
        assert _blas_pools() and set(_blas_pools()) == {1}
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert blas_threads() == 2
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "x")  # not a count: the next variable, then 1
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert blas_threads() == 3
