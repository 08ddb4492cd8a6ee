"""pytest-benchmark cases time with one BLAS thread, as the harness' runs do
(:mod:`bench.runner.threads`: multi-threaded BLAS on a loaded machine times the contention)."""
from __future__ import annotations

import pytest

from bench.runner.threads import limited_blas_threads


@pytest.fixture(autouse=True, scope="session")
def _one_blas_thread():
    with limited_blas_threads():
        yield
