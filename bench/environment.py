"""The machine and software a sweep ran on, captured once per sweep (and once per Dask worker).

Timings mean little without the machine and code behind them: the suite's git commit and
whether the work tree had changes, the CPU (model, family/model/stepping, clock, caches and
instruction-set flags from py-cpuinfo), core count, the BLAS libraries loaded and their
threads (threadpoolctl), the OMP/OPENBLAS/MKL thread variables and OPENBLAS_CORETYPE, OS,
Python, and the version of every solver and modelling package the suite can call.
"""
from __future__ import annotations

import functools
import os
import platform
import socket
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

from solvers.nlp.codegen import cpu_model

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
               "NUMEXPR_NUM_THREADS", "OPENBLAS_CORETYPE", "MKL_DEBUG_CPU_TYPE")

# every distribution whose version can change a result or a timing (absent ones are skipped)
PACKAGES = ("cablebench", "numpy", "scipy", "casadi", "cvxpy", "qpsolvers", "osqp", "piqp", "proxsuite",
            "clarabel", "daqp", "highspy", "quadprog", "ecos", "scs", "qpalm", "qpoases", "hpipm-python",
            "acados_template", "tinympc", "cvxpygen", "mosek", "gurobipy", "cvxopt", "kvxopt", "qpax",
            "jaxopt", "sip-python", "pandas", "matplotlib", "dask", "distributed", "threadpoolctl",
            "pyarrow", "pytest-benchmark")


CPU_FIELDS = ("brand_raw", "vendor_id_raw", "arch", "bits", "count", "family", "model", "stepping",
              "hz_advertised_friendly", "hz_actual_friendly", "l1_data_cache_size", "l2_cache_size",
              "l3_cache_size", "flags")
KEY_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_vnni", "amx_tile", "neon", "sve")  # the report's
REPO = Path(__file__).resolve().parents[1]  # the checkout this package runs from (editable install)


def git_state(root: Path = REPO) -> dict:
    """The commit of ``root``'s git work tree and whether its tracked files differ from it
    (``dirty``); ``commit`` is None, with the reason, outside a git checkout."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30,
                              check=True).stdout.strip()

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root.resolve():
            return {"commit": None, "dirty": None, "reason": f"{root} is not the top of a git work tree"}
        changed = git("status", "--porcelain", "--untracked-files=no").splitlines()
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(changed), "n_changed_files": len(changed)}
    except (OSError, subprocess.SubprocessError) as exc:
        return {"commit": None, "dirty": None, "reason": f"no git checkout at {root}: {type(exc).__name__}"}


@functools.lru_cache(maxsize=1)
def cpu() -> dict:
    """py-cpuinfo's description of the CPU (once per process: it takes about half a second)."""
    import cpuinfo

    try:
        info = cpuinfo.get_cpu_info()
    except Exception as exc:  # never let the record fail a run
        return {"error": f"{type(exc).__name__}: {exc}"}
    return {k: info[k] for k in CPU_FIELDS if k in info}


def _blas() -> dict:
    import numpy as np
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS, so that threadpoolctl lists it)
    from threadpoolctl import threadpool_info

    out: dict = {"threadpools": [
        {k: info.get(k) for k in ("user_api", "internal_api", "prefix", "filepath", "version", "num_threads",
                                  "threading_layer", "architecture")}
        for info in threadpool_info()]}
    try:
        deps = np.show_config(mode="dicts").get("Build Dependencies", {})
        out["numpy_blas"] = {k: {f: v.get(f) for f in ("name", "version", "openblas configuration") if f in v}
                             for k, v in deps.items() if isinstance(v, dict)}
    except Exception:
        out["numpy_blas"] = None
    return out


def package_versions() -> dict[str, str]:
    """Installed version of each package of ``PACKAGES`` (those not installed are left out)."""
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
        "git": git_state(),
        "cpu_model": cpu_model(),
        "cpu": cpu(),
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
        env["memory_gb"] = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (AttributeError, ValueError, OSError):  # not POSIX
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
    g = env.get("git") or {}
    commit = (f"{g['commit'][:12]}" + (f" (dirty: {g.get('n_changed_files')} tracked files changed)"
                                       if g.get("dirty") else " (clean)")) if g.get("commit") else \
        (g.get("reason") or "not recorded")
    c = env.get("cpu") or {}
    flags = [f for f in KEY_FLAGS if f in (c.get("flags") or ())]
    cpu_detail = ", ".join(str(x) for x in (
        f"family {c.get('family')} model {c.get('model')} stepping {c.get('stepping')}" if c.get("family") else "",
        c.get("hz_advertised_friendly") or "", f"flags {' '.join(flags)}" if flags else "") if x)
    rows = [("host", env.get("host", "")), ("git commit", commit),
            ("CPU", env.get("cpu_model", "") + (f" ({cpu_detail})" if cpu_detail else "")),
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
