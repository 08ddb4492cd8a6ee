"""Compiled CasADi functions: generated C, built once by the system C compiler, cached on disk.

The NLP backends spend most of their time evaluating per-stage model functions (the
discrete map, its Jacobian, the stage Hessian of the Lagrangian). CasADi's virtual machine
interprets them; generated C compiled with ``-O1`` is several times faster (measured in
:mod:`solvers.nlp.derivatives`). :func:`compile_functions` generates a group of functions into one
C file, builds a shared library and loads every function from it with ``casadi.external``.

The cache: ``$CABLEBENCH_CACHE`` (default ``~/.cache/cablebench``) ``/casadi/<name>_<key>.so``,
``key`` a hash of the generated source, the compiler (path and version), the flags, the
CasADi version and the CPU model (``-march=native`` code must not run on another CPU type).
A library is written to a temporary name and renamed into place (``os.replace``), and
builders of the same library take turns on a lock file, so concurrent processes never load
a half-written library and build it only once; a second process loads it in milliseconds.

Without a working compiler (``$CC`` or ``gcc`` missing, or a build that fails) the
functions stay in CasADi's virtual machine: the same values, slower. The reason is kept in
:func:`status` (``{"compiler", "version", "flags", "cache", "available", "reason", "builds"}``),
which a run's environment record includes. ``$CABLEBENCH_CODEGEN=0`` turns compilation
off (the VM everywhere), e.g. to compare the two.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import casadi as ca

__all__ = ["FLAGS", "Build", "cache_dir", "compile_c", "compile_functions", "compiler", "cpu_model", "file_lock", "status"]

#: -O1: measured on the two-quad stage Jacobian (33,705 nodes, solvers.nlp.derivatives): -O2 and -O3
#: built 2-2.5x longer and ran no faster within the noise; -O0 ran the Hessian slower than the VM
FLAGS: tuple[str, ...] = ("-O1", "-march=native", "-fPIC", "-shared")
COMPILE_TIMEOUT = 1800.0  # s: a build that takes longer is abandoned (VM fallback, reason recorded)


@dataclass
class Build:
    """One library: what was asked, whether it was compiled or loaded, and the time it took."""

    name: str
    functions: list[str]
    path: str | None  # the .so, None when the VM is used
    compiled: bool  # True: built now; False: loaded from the cache (or VM)
    seconds: float  # build (or load) time, code generation included
    reason: str = ""  # why the VM is used, "" when compiled code is


@dataclass
class _State:
    builds: list[Build] = field(default_factory=list)


_STATE = _State()


def cache_dir() -> Path:
    """Where compiled libraries live: ``$CABLEBENCH_CACHE/casadi`` (default ``~/.cache/cablebench``)."""
    root = os.environ.get("CABLEBENCH_CACHE") or Path.home() / ".cache" / "cablebench"
    return Path(root) / "casadi"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else py-cpuinfo if installed, else
    platform): it keys compiled code (``-march=native``) and the environment record."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        import cpuinfo  # py-cpuinfo, optional

        return str(cpuinfo.get_cpu_info().get("brand_raw", "")) or platform.machine()
    except Exception:
        return platform.processor() or platform.machine()


def compiler() -> tuple[str | None, str, str]:
    """(path, version line, reason): the C compiler ``$CC`` (default ``gcc``); path None and a
    reason when it is missing, fails to run, or ``$CABLEBENCH_CODEGEN`` is 0."""
    if os.environ.get("CABLEBENCH_CODEGEN", "1").strip().lower() in ("0", "false", "no", "off"):
        return None, "", "compilation turned off by CABLEBENCH_CODEGEN=0"
    cc = os.environ.get("CC") or "gcc"
    path = shutil.which(cc)
    if path is None:
        return None, "", f"C compiler {cc!r} not found (set CC to a C compiler, e.g. gcc)"
    try:
        out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        return None, "", f"C compiler {path!r} does not run: {exc}"
    if out.returncode != 0:
        return None, "", f"C compiler {path!r} --version failed (exit code {out.returncode})"
    return path, (out.stdout.splitlines() or [""])[0].strip(), ""


def status() -> dict:
    """The compiler, flags, cache directory and every library built or loaded by this process
    (for a run's environment record): ``available`` False means the VM is used, ``reason`` why."""
    path, version, reason = compiler()
    return {"compiler": path, "version": version, "flags": list(FLAGS), "cache": str(cache_dir()),
            "available": path is not None, "reason": reason,
            "builds": [b.__dict__.copy() for b in _STATE.builds]}


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (POSIX flock; no lock where fcntl is missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: atomic replace still protects readers
        yield
        return
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _generate(name: str, fns: Sequence[ca.Function], where: Path) -> Path:
    # avoid_stack: the work vector instead of one local per expression node, whose register
    # allocation took half of gcc's time on the largest stage functions (measured)
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False, "avoid_stack": True})
    for fn in fns:
        cg.add(fn)
    cwd = os.getcwd()
    try:  # CasADi writes into the working directory
        os.chdir(where)
        cg.generate()
    finally:
        os.chdir(cwd)
    return where / f"{name}.c"


def compile_functions(name: str, fns: Sequence[ca.Function], *, flags: Sequence[str] = FLAGS,
                      cache: Path | str | None = None) -> tuple[list[ca.Function], Build]:
    """``fns`` as compiled C functions of one library ``name`` (the same names, inputs and
    outputs), built once and cached (see the module docstring); the originals, unchanged,
    where no compiler works (``Build.reason`` says why). A library holding functions named
    ``f`` and ``jac_f`` (``f.jacobian()``, renamed) gives the external ``f`` its derivative,
    as CasADi's external functions look their derivatives up by those names."""
    if not name.isidentifier():
        raise ValueError(f"library name must be a C identifier, got {name!r}")
    names = [fn.name() for fn in fns]
    t0 = time.perf_counter()
    if compiler()[0] is None:
        return list(fns), _record(Build(name, names, None, False, time.perf_counter() - t0, compiler()[2]))
    with tempfile.TemporaryDirectory(prefix="cablebench_cg_") as tmp:
        text = _generate(name, fns, Path(tmp)).read_text()
    build = compile_c(name, text, flags=flags, cache=cache, functions=names, record=False)
    if build.path is not None:
        try:
            loaded = [ca.external(n, build.path) for n in names]
        except RuntimeError as exc:
            build.path, build.reason = None, f"loading {name!r} failed: {exc}"
    build.seconds = time.perf_counter() - t0
    if build.path is None:
        build.reason = f"{build.reason}; CasADi's virtual machine is used"
        return list(fns), _record(build)
    return loaded, _record(build)


def compile_c(name: str, source: str, *, flags: Sequence[str] = FLAGS, cache: Path | str | None = None,
              functions: Sequence[str] = (), record: bool = True) -> Build:
    """The shared library of C ``source``, built once into the cache (key: the source, the
    compiler, the flags, the CasADi version and the CPU model) and loaded from there
    afterwards; ``Build.path`` None and ``Build.reason`` why when no compiler works."""
    t0 = time.perf_counter()
    cc, version, reason = compiler()
    if cc is None:
        build = Build(name, list(functions), None, False, time.perf_counter() - t0, reason)
        return _record(build) if record else build
    root = Path(cache) if cache is not None else cache_dir()
    key = hashlib.sha256("\n".join([source, cc, version, " ".join(flags), ca.__version__,
                                    platform.machine(), cpu_model()]).encode()).hexdigest()[:16]
    so = root / f"{name}_{key}.so"
    built = False
    try:
        root.mkdir(parents=True, exist_ok=True)
        if not so.exists():
            with file_lock(root / f"{name}_{key}.lock"), tempfile.TemporaryDirectory(prefix="cablebench_cg_") as tmp:
                if not so.exists():  # another process may have built it while we waited
                    src, out = Path(tmp) / f"{name}.c", Path(tmp) / f"{name}.so"
                    src.write_text(source)
                    proc = subprocess.run([cc, *flags, str(src), "-o", str(out), "-lm"],
                                          capture_output=True, text=True, timeout=COMPILE_TIMEOUT)
                    if proc.returncode != 0:
                        raise RuntimeError(f"{Path(cc).name} failed (exit code {proc.returncode}): "
                                           + (proc.stderr.strip().splitlines() or [""])[-1][:300])
                    staged = so.with_name(f".{so.name}.{os.getpid()}.tmp")
                    shutil.copyfile(out, staged)
                    os.replace(staged, so)  # atomic: readers see no file or the whole file
                    built = True
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        build = Build(name, list(functions), None, False, time.perf_counter() - t0,
                      f"compilation of {name!r} failed: {type(exc).__name__}: {exc}")
        return _record(build) if record else build
    build = Build(name, list(functions), str(so), built, time.perf_counter() - t0)
    return _record(build) if record else build


def _record(build: Build) -> Build:
    _STATE.builds.append(build)
    return build
