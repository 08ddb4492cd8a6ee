"""BLAS threads of a run: one per process unless the environment says otherwise.

Why: a run is timed, and sweeps run several at once. On the 2-core machine of this suite,
loaded by a second run, OpenBLAS's default of one thread per core made the first step of
``nmpc`` through ``sqp/riccati+piqp`` (t5.2-spiral, N = 50; the active set's dense solves)
take 46 s instead of 2.9 s with one thread, and steps after it 6.3 s instead of 1.6 s: the
threads wait on each other, and what is measured is the contention. Worker processes get
the variables before they start (:data:`THREAD_DEFAULTS`); a run in a process whose BLAS is
already loaded (``--no-isolate``, the pytest-benchmark cases) is limited through threadpoolctl.
The values in force are recorded in each sweep's ``environment.json``.
"""
from __future__ import annotations

import contextlib
import os
from typing import Iterator

#: set in every worker's environment unless already set (the user's values win)
THREAD_DEFAULTS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def blas_threads() -> int:
    """The BLAS threads a run gets: ``OPENBLAS_NUM_THREADS`` (or ``OMP_NUM_THREADS``) if set, else 1."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        value = os.environ.get(var, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return 1


@contextlib.contextmanager
def limited_blas_threads() -> Iterator[None]:
    """Run the body with the BLAS thread pools limited to :func:`blas_threads`."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=blas_threads(), user_api="blas"):
        yield
