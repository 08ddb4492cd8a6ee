"""The machine and software a sweep ran on, captured once per sweep (and once per Dask worker).

Timings mean little without the machine behind them: CPU model, core count, the BLAS and
its thread settings (threadpoolctl's view when it is installed, the OMP/OPENBLAS/MKL thread
variables and OPENBLAS_CORETYPE always), OS, Python, and the version of every solver and
modelling package the suite can call.
"""
from __future__ import annotations

import os
import platform
import socket
import sys
import time
from importlib import metadata
from solvers.nlp.codegen import cpu_model

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
               "NUMEXPR_NUM_THREADS", "OPENBLAS_CORETYPE", "MKL_DEBUG_CPU_TYPE")

# every distribution whose version can change a result or a timing (absent ones are skipped)
PACKAGES = ("cablebench", "numpy", "scipy", "casadi", "cvxpy", "qpsolvers", "osqp", "piqp", "proxsuite",
            "clarabel", "daqp", "highspy", "quadprog", "ecos", "scs", "qpalm", "qpoases", "hpipm-python",
            "acados_template", "tinympc", "cvxpygen", "mosek", "gurobipy", "cvxopt", "kvxopt", "qpax",
            "jaxopt", "sip-python", "pandas", "matplotlib", "dask", "distributed", "threadpoolctl",
            "pyarrow", "pytest-benchmark")


def _blas() -> dict:
    out: dict = {}
    try:
        from threadpoolctl import threadpool_info  # optional

        out["threadpools"] = [
            {k: info.get(k) for k in ("user_api", "internal_api", "prefix", "version", "num_threads",
                                      "threading_layer", "architecture")}
            for info in threadpool_info()
        ]
    except Exception:  # not installed: numpy's build configuration instead
        out["threadpools"] = None
    try:
        import numpy as np

        deps = np.show_config(mode="dicts").get("Build Dependencies", {})
        out["numpy_blas"] = {k: {f: v.get(f) for f in ("name", "version", "openblas configuration") if f in v}
                             for k, v in deps.items() if isinstance(v, dict)}
    except Exception:
        out["numpy_blas"] = None
    return out


def package_versions() -> dict[str, str]:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def capture(backends: bool = True) -> dict:
    """A JSON-serialisable description of this process's machine and software."""
    env = {
        "captured_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": socket.gethostname(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "machine": platform.machine(),
        "os": platform.platform(),
        "python": sys.version.split()[0],
        "python_implementation": platform.python_implementation(),
        "thread_env": {v: os.environ.get(v) for v in THREAD_VARS},
        "blas": _blas(),
        "packages": package_versions(),
    }
    try:
        import psutil  # optional

        env["memory_gb"] = round(psutil.virtual_memory().total / 2**30, 1)
    except Exception:
        pass
    if backends:
        from bench.suites import installed_backends

        env["backends"] = installed_backends()
    try:  # compiled model derivatives: the compiler, flags, cache, and why the VM if it is used
        from solvers.nlp import codegen

        env["codegen"] = codegen.status()
    except Exception as exc:  # never let the record fail a run
        env["codegen"] = {"available": False, "reason": f"{type(exc).__name__}: {exc}"}
    try:
        from solvers.acados.install import describe

        env["acados"] = describe()
    except Exception as exc:
        env["acados"] = {"available": False, "reason": f"{type(exc).__name__}: {exc}"}
    return env


def summary_rows(env: dict) -> list[tuple[str, str]]:
    """(field, value) rows for a report's environment table."""
    rows = [("host", env.get("host", "")), ("CPU", env.get("cpu_model", "")),
            ("cores", f"{env.get('cpu_count')} (affinity {env.get('cpu_affinity')})"),
            ("memory", f"{env.get('memory_gb', '?')} GiB"), ("OS", env.get("os", "")),
            ("Python", env.get("python", ""))]
    threads = {k: v for k, v in (env.get("thread_env") or {}).items() if v is not None}
    rows.append(("thread variables", ", ".join(f"{k}={v}" for k, v in threads.items()) or "none set"))
    blas = env.get("blas") or {}
    pools = blas.get("threadpools")
    if pools:
        rows.append(("BLAS (threadpoolctl)", "; ".join(
            f"{p.get('internal_api')} {p.get('version')} ({p.get('num_threads')} threads, {p.get('architecture')})"
            for p in pools)))
    nb = blas.get("numpy_blas") or {}
    if nb:
        rows.append(("numpy BLAS/LAPACK", "; ".join(
            f"{k}: {v.get('name')} {v.get('version')}" for k, v in nb.items())))
    pk = env.get("packages") or {}
    rows.append(("packages", ", ".join(f"{k} {v}" for k, v in sorted(pk.items()))))
    if env.get("backends") is not None:
        rows.append(("backends installed", ", ".join(env["backends"]) or "none (solvers registry not available)"))
    return rows
