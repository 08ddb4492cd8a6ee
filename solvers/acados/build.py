"""Generated acados OCP solvers, built once and cached on disk by a hash of their structure.

A backend describes its solver by a *structure*: a JSON-able dict of everything the
generated C depends on (dimensions, which bounds exist and which are soft, the model's
key, the NLP and QP solver types, the condensing horizon), never the values that change
between problems (weights, bounds, references, x0, the dynamics' parameters): those are
set at run time through acados' setters, so one build serves every reference and every
weight of the same structure. :func:`solver` hashes the structure together with the
acados and CasADi versions, the C compiler, the flags and the CPU model (``-march=native``
code must not run elsewhere) and looks for ``$CABLEBENCH_CACHE/acados/solvers/<hash>/``:

- found: the shared library is loaded (``AcadosOcpSolver(build=False, generate=False)``),
  nothing is generated or compiled (tens of milliseconds);
- missing: the OCP is generated and compiled in a temporary directory beside it
  (``.<hash>-*``), the JSON description is pointed at the final place, and the directory
  is renamed into place (atomic); builders of the same hash take turns on a lock file, so
  concurrent processes build it once and never see a half-written solver.

Code generation is the suite's, not acados_template's: the model functions acados calls
(the discrete map and its Jacobian, ``<name>_dyn_disc_phi_fun[_jac]``) are generated from
the backend's own CasADi functions (e.g. the OCP's fast variational Jacobian, 33,705 SX
nodes for the two-quad model, instead of acados' AD of the map and the Hessian it always
generates, which took most of the 146 s build of the first prototype), with
``avoid_stack`` (see :mod:`solvers.nlp.codegen`); the templates are rendered and built
with acados' own renderer and Makefile. The model name (and so every C symbol) is
``cb_<hash>``: two solvers in one process never share a symbol.
"""
from __future__ import annotations

import contextlib
import ctypes
import functools
import hashlib
import io
import json
import os
import platform
import shutil
import subprocess
import tempfile
import time
import warnings
from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_void_p, cast
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import casadi as ca
import numpy as np

from ..nlp.codegen import cpu_model, file_lock
from . import install
from .stage_calls import StageCalls

__all__ = ["Build", "CFLAGS", "COMP_FLOOR", "COND_BLOCK", "INF", "Handle", "StageBuffers", "check_cond_N",
           "cond_N", "solver", "solver_key", "solvers_dir", "template"]

#: flags of the generated C (-O1: as solvers.nlp.codegen, measured there; the solver's own
#: work is in the prebuilt libacados/libhpipm/libblasfeo)
CFLAGS = "-O1 -march=native"
#: the bound that stands for an absent side of a row or bound. acados 0.2 does not mask
#: bounds (HPIPM could), so an absent side is a real bound far away, whose slack t and
#: multiplier lam (floored at HPIPM's lam_min = 1e-16) keep t * lam >= INF * 1e-16: with
#: acados' own ACADOS_INFTY (1e9) that is 1e-7, above the QP tolerances (measured: every
#: QP then ran to its iteration limit, and SQP's complementarity residual stalled at 1e-7);
#: with 1e6 it is 1e-10
INF = 1e6
#: the complementarity the solvers are asked for is at least 10x that floor
COMP_FLOOR = 10 * INF * 1e-16
#: stages per block of HPIPM's partial condensing: the QP HPIPM solves has ceil(N / 3) stages
#: (:func:`cond_N`). Measured, paired in one process (solve time with blocks of 3 / without
#: condensing, medians): LMPC ``acados/hpipm`` two quads t5.1-eight 0.84 at N = 50, 0.82 at
#: N = 10 (blocks of 2.5), 0.62 at N = 900; t5.2-spiral 0.94, three quads 0.98, one quad 0.85
#: (N = 50); ``acados/sqp_rti`` on t5.2-eight (N = 50, the step) 0.91. Blocks of 2 and 5 were
#: as good at one horizon and worse at another; blocks of 10 and 20 at N = 900 0.83 and 1.54
COND_BLOCK = 3
FORMAT = 1  # bump when the generated problems' layout changes (invalidates the cache)
BUILD_TIMEOUT = 1800.0
_JSON = "acados_ocp.json"
_MANIFEST = "cablebench-build.json"


def cond_N(N: int, given: int | None = None) -> int:
    """HPIPM's partial-condensing horizon: ``given`` (checked, :func:`check_cond_N`), else
    ceil(N / COND_BLOCK)."""
    return max(1, -(-N // COND_BLOCK)) if given is None else check_cond_N(given, N)


def check_cond_N(given: Any, N: int | None = None) -> int:
    """``given`` as a condensing horizon: an integer from 1 to N (N: no condensing; any
    N when None, a check before the horizon is known). ValueError otherwise: acados takes
    more stages than N without a word (cond_N = 100 at N = 50 built and solved), so a run's
    record would name a condensing its solver cannot have."""
    if isinstance(given, bool) or not isinstance(given, (int, np.integer)) or given < 1 or \
            (N is not None and given > N):
        upto = "the horizon N" if N is None else f"the horizon N = {N}"
        raise ValueError(f"cond_N (HPIPM's partial-condensing horizon, in stages) must be an integer from 1 "
                         f"to {upto} (N: no condensing), got {given!r}")
    return int(given)


@dataclass
class Build:
    """One generated solver: where it is, whether it was built now, and how long it took."""

    key: str
    path: str
    built: bool  # True: generated and compiled now; False: loaded from the cache
    seconds: float  # build (or load) time, generation included
    flags: str = CFLAGS


def solvers_dir() -> Path:
    """``$CABLEBENCH_CACHE/acados/solvers`` (default ``~/.cache/cablebench/acados/solvers``)."""
    return install.cache_root() / "solvers"


@functools.cache
def _compiler() -> str:
    cc = os.environ.get("CC") or "cc"
    path = shutil.which(cc)
    if path is None:
        raise RuntimeError(f"C compiler {cc!r} not found: acados solvers are generated C (set CC)")
    out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
    return f"{path} {(out.stdout.splitlines() or [''])[0].strip()}"


def solver_key(structure: dict) -> str:
    """The cache key of a solver: a hash of its structure and of everything its build
    depends on besides (versions, compiler, flags, CPU)."""
    what = {"structure": structure, "format": FORMAT, "acados": install.VERSION, "casadi": ca.__version__,
            "cc": _compiler(), "flags": CFLAGS, "cpu": cpu_model(), "machine": platform.machine()}
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=_plain).encode()).hexdigest()[:20]


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    raise TypeError(f"structure entries must be JSON-able, got {type(v).__name__}")


def _ready(d: Path) -> bool:
    return (d / _MANIFEST).is_file()


def solver(structure: dict, make_ocp: Callable[[str], Any], functions: Callable[[str], Sequence[ca.Function]],
           *, root: Path | None = None) -> tuple[Any, Build]:
    """The acados solver of ``structure`` (an ``AcadosOcpSolver``) and its :class:`Build`.

    ``make_ocp(name)`` returns the ``AcadosOcp`` to generate (model name ``name``, values
    arbitrary: callers set them at run time); ``functions(name)`` the CasADi functions of
    its model, named as acados expects (``<name>_dyn_disc_phi_fun``, ``..._jac``). Both
    are called only when the solver has to be built. ``root``: the cache (default
    :func:`solvers_dir`)."""
    template()
    t0 = time.perf_counter()
    key = solver_key(structure)
    name = f"cb_{key}"
    root = solvers_dir() if root is None else Path(root)
    final = root / key
    built = False
    if not _ready(final):
        root.mkdir(parents=True, exist_ok=True)
        with file_lock(root / f".{key}.lock"):
            if not _ready(final):  # another process may have built it while we waited
                _build(final, name, structure, make_ocp, functions, t0)
                built = True
    ocp_solver = _load(final)
    return ocp_solver, Build(key, str(final), built, time.perf_counter() - t0)


def template() -> Any:
    """The ``acados_template`` package (activated; its docstrings' invalid escapes, which
    Python reports when it first compiles them, silenced)."""
    install.activate()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", SyntaxWarning)
        import acados_template
        import acados_template.acados_ocp_solver  # noqa: F401
    return acados_template


def ls_ocp(name: str, nx: int, nu: int, N: int, n_params: int = 0) -> Any:
    """The ``AcadosOcp`` skeleton both backends generate from: model ``name`` with symbols
    x, u (and p), the LINEAR_LS cost on y = [x; u] (y_N = x_N) with placeholder weights and
    references, and x0 as stage 0's bounds; the caller adds dynamics, rows and solver options."""
    tpl = template()
    m = tpl.AcadosModel()
    m.name = name
    m.x, m.u = ca.MX.sym("x", nx), ca.MX.sym("u", nu)
    o = tpl.AcadosOcp()
    if n_params:
        m.p = ca.MX.sym("p", n_params)
        o.parameter_values = np.zeros(n_params)
    o.model = m
    o.dims.N = N
    c = o.cost
    c.cost_type = c.cost_type_e = "LINEAR_LS"
    c.W, c.W_e = np.eye(nx + nu), np.eye(nx)
    c.Vx = np.vstack([np.eye(nx), np.zeros((nu, nx))])
    c.Vu = np.vstack([np.zeros((nx, nu)), np.eye(nu)])
    c.Vx_e = np.eye(nx)
    c.yref, c.yref_e = np.zeros(nx + nu), np.zeros(nx)
    o.constraints.x0 = np.zeros(nx)
    return o


def _build(final: Path, name: str, structure: dict, make_ocp, functions, t0: float) -> None:
    from acados_template.acados_ocp_solver import (make_ocp_dims_consistent, ocp_formulation_json_dump,
                                                   ocp_render_templates)

    if final.exists():  # a directory without its manifest: an interrupted copy, never loaded
        shutil.rmtree(final)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}-"))
    try:
        ocp = make_ocp(name)
        ocp.code_export_directory = str(tmp)
        json_file = str(tmp / _JSON)
        make_ocp_dims_consistent(ocp)
        ocp.solver_options.Tsim = ocp.solver_options.time_steps[0]
        opts = {"mex": False, "casadi_int": "int", "casadi_real": "double", "avoid_stack": True}
        cwd = os.getcwd()
        try:  # CasADi writes into the working directory: the model's, or the constraints'
            for fn in functions(name):
                where = tmp / f"{name}_{'constraints' if '_constr_' in fn.name() else 'model'}"
                where.mkdir(exist_ok=True)
                os.chdir(where)
                fn.generate(fn.name(), opts)
        finally:
            os.chdir(cwd)
        ocp.json_file = json_file
        with contextlib.redirect_stdout(io.StringIO()):
            ocp_formulation_json_dump(ocp, simulink_opts=None, json_file=json_file)
            ocp_render_templates(ocp, json_file)
        lib_dir = str(install.locate()[0].source_dir / "lib")  # for the linker: libacados' own dependencies
        env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(
            p for p in (lib_dir, os.environ.get("LD_LIBRARY_PATH", "")) if p))
        proc = subprocess.run(["make", "ocp_shared_lib"], cwd=tmp, capture_output=True, text=True,
                              timeout=BUILD_TIMEOUT, env=env)
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
            raise RuntimeError(f"building the acados solver failed (make exit code {proc.returncode}): "
                               + " | ".join(tail))
        desc = json.loads(Path(json_file).read_text())
        desc["code_export_directory"] = str(final)  # where the library will be loaded from
        desc["json_file"] = str(final / _JSON)
        Path(json_file).write_text(json.dumps(desc))
        (tmp / _MANIFEST).write_text(json.dumps({"structure": structure, "name": name, "flags": CFLAGS,
                                                 "seconds": round(time.perf_counter() - t0, 2)},
                                                default=_plain, indent=1))
        os.chmod(tmp, 0o755)  # (mkdtemp's 0700) readable like the rest of the cache
        os.rename(tmp, final)  # atomic: readers see no solver or the whole one
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _load(final: Path) -> Any:
    """Load a built solver. Its description names the acados libraries it was built
    against; where the installation has moved since (a copied cache), the loader is given
    a copy of the description naming the current one."""
    from acados_template import AcadosOcpSolver

    json_file = final / _JSON
    lib = str(install.locate()[0].source_dir / "lib")
    with tempfile.TemporaryDirectory(prefix="cablebench_acados_") as tmp:
        desc = json.loads(json_file.read_text())
        if desc.get("acados_lib_path") != lib:
            desc["acados_lib_path"] = lib
            json_file = Path(tmp) / _JSON
            json_file.write_text(json.dumps(desc))
        with contextlib.redirect_stdout(io.StringIO()):  # it prints whether acados uses OpenMP
            return AcadosOcpSolver(None, json_file=str(json_file), build=False, generate=False, verbose=False)


class Handle:
    """Fast per-stage access to an ``AcadosOcpSolver``: the C setters and getters with their
    argument types declared once (the template's wrappers redeclare them and check
    dimensions on every call, ~10x the cost), for the hundreds of calls per solve."""

    def __init__(self, s: Any) -> None:
        self.solver = s
        lib = s.shared_lib
        self._cfg, self._dims, self._in, self._out = s.nlp_config, s.nlp_dims, s.nlp_in, s.nlp_out
        self._out_set, self._out_get = lib.ocp_nlp_out_set, lib.ocp_nlp_out_get
        self._cost_set, self._con_set = lib.ocp_nlp_cost_model_set, lib.ocp_nlp_constraints_model_set
        for f in (self._out_set, self._out_get, self._cost_set, self._con_set):
            f.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p, c_void_p]
            f.restype = None
        self._dim = lib.ocp_nlp_dims_get_from_attr
        self._dim.argtypes = [c_void_p, c_void_p, c_void_p, c_int, c_char_p]
        self._dim.restype = c_int
        self._opt = lib.ocp_nlp_solver_opts_set
        self._opt.argtypes = [c_void_p, c_void_p, c_char_p, c_void_p]
        self._solve = getattr(lib, f"{s.model_name}_acados_solve")
        self._solve.argtypes = [c_void_p]
        self._solve.restype = c_int
        self._params = getattr(lib, f"{s.model_name}_acados_update_params")
        self._params.argtypes = [c_void_p, c_int, POINTER(c_double), c_int]
        self._params.restype = c_int
        self._get = lib.ocp_nlp_get
        self._get.argtypes = [c_void_p, c_void_p, c_char_p, c_void_p]
        self._get.restype = None
        self._solver_ptr = s.nlp_solver
        self._int = np.zeros(1, dtype=np.int64)
        self._dbl = np.zeros(1)
        self._stage_calls: dict = {}
        self.N = s.N
        self.warm = False  # HPIPM's start (warm_start): a new solver starts cold, acados' default

    def dim(self, stage: int, field: str) -> int:
        """A dimension of one stage (``ocp_nlp_dims_get_from_attr``: "x", "u", "lbx", ...)."""
        return int(self._dim(self._cfg, self._dims, self._out, stage, field.encode()))

    @staticmethod
    def _ptr(v: np.ndarray) -> c_void_p:
        return cast(v.ctypes.data, c_void_p)

    def set(self, stage: int, field: bytes, v: np.ndarray) -> None:
        """An iterate field (b"x", b"u", b"pi", b"lam", b"sl", b"su"); ``v`` float64, contiguous."""
        self._out_set(self._cfg, self._dims, self._out, stage, field, self._ptr(v))

    def get(self, stage: int, field: bytes, n: int) -> np.ndarray:
        """An iterate field of one stage, ``n`` entries, read into a new array."""
        out = np.empty(n)
        self._out_get(self._cfg, self._dims, self._out, stage, field, self._ptr(out))
        return out

    def cost(self, stage: int, field: bytes, v: np.ndarray) -> None:
        """A cost field (b"yref", b"W" column-major, b"zl", ...)."""
        self._cost_set(self._cfg, self._dims, self._in, stage, field, self._ptr(v))

    def cost_stages(self, field: bytes, v: np.ndarray, sizes: Sequence[int]) -> None:
        """A cost field of every stage from one flat buffer (stage k's entries after stage
        k-1's; ``sizes`` ints, one per stage from 0)."""
        self._stages(self._cost_set, field, v, sizes)

    def constraint_stages(self, field: bytes, v: np.ndarray, sizes: Sequence[int]) -> None:
        """A constraint field of every stage from one flat buffer, as :meth:`cost_stages`."""
        self._stages(self._con_set, field, v, sizes)

    def _stages(self, setter: Any, field: bytes, v: np.ndarray, sizes: Sequence[int]) -> None:
        """``v`` copied into a buffer kept per (setter, field, sizes), set in one call."""
        key = (id(setter), field, tuple(sizes))
        hit = self._stage_calls.get(key)
        if hit is None:
            offsets = np.concatenate([[0], np.cumsum(key[2])]).astype(int)
            buf = np.zeros(int(offsets[-1]))
            calls = [(k, buf.ctypes.data + 8 * int(o)) for k, o in enumerate(offsets[:-1])]
            hit = self._stage_calls[key] = (buf, StageCalls(setter, self._cfg, self._dims, self._in, field, calls))
        hit[0][:] = v
        hit[1]()

    def constraint(self, stage: int, field: bytes, v: np.ndarray) -> None:
        """A constraint field (b"lbx", b"lg", b"D" column-major, ...)."""
        self._con_set(self._cfg, self._dims, self._in, stage, field, self._ptr(v))

    def params(self, stage: int, v: np.ndarray) -> None:
        """The model parameters of one stage; RuntimeError if acados refuses them."""
        if self._params(self.solver.capsule, stage, v.ctypes.data_as(POINTER(c_double)), v.shape[0]) != 0:
            raise RuntimeError(f"acados refused the parameters of stage {stage}")

    def stat_int(self, field: str) -> int:
        """An integer statistic of the last solve (``ocp_nlp_get``: "sqp_iter", "stat_m", ...)."""
        self._int[0] = 0  # acados writes an int into the first 4 bytes
        self._get(self._cfg, self._solver_ptr, field.encode(), self._int.ctypes.data)
        return int(self._int[0])

    def stat_float(self, field: str) -> float:
        """A double statistic of the last solve ("time_tot", "time_qp", "time_lin", ...)."""
        self._get(self._cfg, self._solver_ptr, field.encode(), self._dbl.ctypes.data)
        return float(self._dbl[0])

    def solve_time(self, measured: float) -> float:
        """acados' own time of the last solve ("time_tot"), or ``measured`` if it has none.
        The suite's wall time around the call also holds the silencing of acados' stdout
        (:func:`_quiet_stdout`) and the ctypes call: measured 76 us a solve on the LMPC QP
        (two quads, N = 50), the suite's cost, not the solver's."""
        t = self.stat_float("time_tot")
        return t if 0.0 < t <= measured else measured

    def statistics(self) -> np.ndarray:
        """acados' statistics table of the last solve, (stat_n + 1, min(stat_m, sqp_iter + 1)),
        as ``AcadosOcpSolver.get_stats("statistics")`` returns it, without its per-call
        redeclarations (measured: 116 -> ~15 us)."""
        rows = self.stat_int("stat_n") + 1
        cols = min(self.stat_int("stat_m"), self.stat_int("sqp_iter") + 1)
        out = np.zeros((rows, cols))
        self._get(self._cfg, self._solver_ptr, b"statistics", out.ctypes.data)
        return out

    def option(self, field: str, value: int | float | str) -> None:
        """A solver option at run time (``ocp_nlp_solver_opts_set``: e.g. max_iter, tol_stat)."""
        if isinstance(value, str):
            self._opt(self._cfg, self.solver.nlp_opts, field.encode(), cast(c_char_p(value.encode()), c_void_p))
            return
        v = c_int(value) if isinstance(value, (int, np.integer)) and not isinstance(value, bool) else c_double(value)
        self._opt(self._cfg, self.solver.nlp_opts, field.encode(), cast(byref(v), c_void_p))

    def warm_start(self, on: bool) -> None:
        """HPIPM's start for the next solves: its previous QP solution, primal and dual, which
        acados keeps in the QP solver's memory (``qp_warm_start = 2``, and
        ``warm_start_first_qp``, without which the first QP of a call, the only one of a
        real-time iteration, stays cold), or cold (acados' default); set only when it changes."""
        if on != self.warm:
            self.option("qp_warm_start", 2 if on else 0)
            self.option("warm_start_first_qp", int(on))
            self.warm = on

    def solve(self) -> int:
        """One acados solve, its C messages to stdout (e.g. "maximum iterations reached",
        printed whatever print_level says) discarded: they would interleave with the
        harness' output. Returns acados' status code."""
        with _quiet_stdout():
            return int(self._solve(self.solver.capsule))


_LIBC = ctypes.CDLL(None)
_NULL: list[int] = []  # /dev/null, opened once per process (opening it per solve: ~25 us of ~80)


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """File descriptor 1 on /dev/null for the duration (C stdio flushed on both ends)."""
    if not _NULL:
        _NULL.append(os.open(os.devnull, os.O_WRONLY))
    _LIBC.fflush(None)
    saved = os.dup(1)
    try:
        os.dup2(_NULL[0], 1)
        yield
    finally:
        _LIBC.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


class StageBuffers:
    """acados' per-stage vectors of some fields as one flat buffer per field (stage-major),
    read and written with one C call per stage into or from the buffer, so that mapping
    them to another layout is a few numpy gathers with precomputed indices. Each buffer
    ends with one extra 0: index -1 reads a zero (an absent entry). The per-stage calls of
    a field are made by one compiled loop (:class:`~solvers.acados.stage_calls.StageCalls`;
    measured: 35 us per field of 50 stages from a Python loop of ctypes calls)."""

    def __init__(self, h: Handle, sizes: dict[bytes, Sequence[int]]) -> None:
        self.h = h
        self.sizes = {f: [int(n) for n in v] for f, v in sizes.items()}
        self.offsets = {f: np.concatenate([[0], np.cumsum(v)]).astype(int) for f, v in self.sizes.items()}
        self.buf = {f: np.zeros(int(o[-1]) + 1) for f, o in self.offsets.items()}
        calls = {f: [(k, self.buf[f].ctypes.data + 8 * int(o))
                     for k, (n, o) in enumerate(zip(self.sizes[f], self.offsets[f])) if n]
                 for f in self.sizes}
        args = (h._cfg, h._dims, h._out)
        self._get = {f: StageCalls(h._out_get, *args, f, c) for f, c in calls.items()}
        self._set = {f: StageCalls(h._out_set, *args, f, c) for f, c in calls.items()}

    def read(self, field: bytes) -> np.ndarray:
        """An iterate field of every stage, into this field's buffer (returned, reused)."""
        self._get[field]()
        return self.buf[field]

    def write(self, field: bytes, values: np.ndarray) -> None:
        """An iterate field of every stage from one flat array (stage k's entries after k-1's)."""
        self.buf[field][:-1] = values
        self._set[field]()


def column_major(M: np.ndarray) -> np.ndarray:
    """A matrix as acados' setters read it (column-major, float64)."""
    return np.ascontiguousarray(np.asarray(M, float).ravel(order="F"))
