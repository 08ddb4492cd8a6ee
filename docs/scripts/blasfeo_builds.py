"""The two BLASFEO builds in one process' reach: CasADi's (under its ``hpipm`` plugin: the
``hpipm`` LQ backend, ``casadi/sqpmethod+hpipm``) and acados' (under ``acados/*``).

    python docs/scripts/blasfeo_builds.py [n1,n2,...] [repetitions]

Compiles one small C program twice with the system compiler, once against each library,
and times BLASFEO's own ``blasfeo_dgemm_nt`` (D = A B') and ``blasfeo_dpotrf_l`` (Cholesky)
on n x n matrices (default 36, about nx + nu of the two-quad model, and 60), through each
library's own ``create``/``pack`` calls, so that no struct layout is assumed: the median of
``ROUNDS`` runs of each, the two builds in alternation. Prints each
library's path, its ``blasfeo_processor_library_string`` (the instruction sets it was built
for; empty for a generic build) and how many AVX register (ymm) operands objdump finds in
its code, then the times. HPIPM's iterations are made of these kernels, so their ratio is the part of
a CasADi-HPIPM against acados-HPIPM comparison that is the build, not the solver.
"""
import ctypes
import subprocess
import sys
import tempfile
from pathlib import Path

import casadi
import numpy as np

from solvers.acados.install import locate

ROUNDS = 7  # runs of each build, alternating: a shared machine moves one run by 50 %

SOURCE = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
size_t blasfeo_memsize_dmat(int m, int n);
void blasfeo_create_dmat(int m, int n, void *sA, void *memory);
void blasfeo_pack_dmat(int m, int n, double *A, int lda, void *sB, int bi, int bj);
void blasfeo_dgemm_nt(int m, int n, int k, double alpha, void *sA, int ai, int aj, void *sB, int bi, int bj,
                      double beta, void *sC, int ci, int cj, void *sD, int di, int dj);
void blasfeo_dpotrf_l(int m, void *sC, int ci, int cj, void *sD, int di, int dj);
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
int main(int argc, char **argv) {
    int n = atoi(argv[1]), reps = atoi(argv[2]);
    char sA[512], sB[512], sC[512], sD[512];  /* opaque: each library fills its own struct */
    size_t bytes = blasfeo_memsize_dmat(n, n) + 64;
    void *mA = aligned_alloc(64, bytes), *mB = aligned_alloc(64, bytes), *mC = aligned_alloc(64, bytes),
         *mD = aligned_alloc(64, bytes);
    blasfeo_create_dmat(n, n, sA, mA); blasfeo_create_dmat(n, n, sB, mB);
    blasfeo_create_dmat(n, n, sC, mC); blasfeo_create_dmat(n, n, sD, mD);
    double *A = malloc(sizeof(double) * n * n), *S = malloc(sizeof(double) * n * n);
    for (int i = 0; i < n * n; ++i) A[i] = (double)((i * 7919) % 1000) / 1000.0 - 0.5;
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) {
            double s = i == j ? n : 0.0;
            for (int k = 0; k < n; ++k) s += A[i + k * n] * A[j + k * n];
            S[i + j * n] = s;  /* A A' + n I: positive definite */
        }
    blasfeo_pack_dmat(n, n, A, n, sA, 0, 0); blasfeo_pack_dmat(n, n, A, n, sB, 0, 0);
    blasfeo_pack_dmat(n, n, S, n, sC, 0, 0);
    double t0 = now();
    for (int r = 0; r < reps; ++r) blasfeo_dgemm_nt(n, n, n, 1.0, sA, 0, 0, sB, 0, 0, 0.0, sD, 0, 0, sD, 0, 0);
    double t1 = now();
    for (int r = 0; r < reps; ++r) blasfeo_dpotrf_l(n, sC, 0, 0, sD, 0, 0);
    double t2 = now();
    printf("%.4f %.4f\n", (t1 - t0) / reps * 1e6, (t2 - t1) / reps * 1e6);
    return 0;
}
"""


def libraries() -> dict[str, Path]:
    """{"CasADi": its libblasfeo, "acados": the suite's acados set-up's}."""
    out = {"CasADi": Path(casadi.__file__).parent / "libblasfeo.so"}
    inst, why = locate()
    if inst is None:
        sys.exit(f"acados: {why}")
    out["acados"] = inst.library("libblasfeo")
    return out


def features(lib: Path) -> str:
    """The instruction sets ``lib`` was built for, by its own report."""
    buf = ctypes.create_string_buffer(256)
    ctypes.CDLL(str(lib)).blasfeo_processor_library_string(buf)
    return buf.value.decode().strip() or "(none: a generic build)"


def ymm_count(lib: Path) -> str:
    try:
        text = subprocess.run(["objdump", "-d", str(lib)], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "n/a (no objdump)"
    return str(text.count("ymm"))


def main() -> None:
    sizes = [int(n) for n in (sys.argv[1] if len(sys.argv) > 1 else "36,60").split(",")]
    reps = sys.argv[2] if len(sys.argv) > 2 else "50000"
    libs = libraries()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "bench.c"
        src.write_text(SOURCE)
        exe = {}
        for name, lib in libs.items():
            exe[name] = Path(tmp) / f"bench_{name}"
            subprocess.run(["gcc", "-O2", str(src), "-o", str(exe[name]), str(lib), "-lm",
                            f"-Wl,-rpath,{lib.parent}"], check=True)
            print(f"{name}: {lib}; built for: {features(lib)}; AVX (ymm) operands in its code: {ymm_count(lib)}")
        print("\n| n | CasADi dgemm_nt (us) | acados dgemm_nt (us) | ratio | CasADi dpotrf_l (us) | "
              "acados dpotrf_l (us) | ratio |")
        print("|---|---|---|---|---|---|---|")
        for n in sizes:
            runs = {name: [] for name in exe}
            for _ in range(ROUNDS):  # the two builds in alternation; the median of each
                for name, e in exe.items():
                    out = subprocess.run([str(e), str(n), reps], capture_output=True, text=True, check=True)
                    runs[name].append([float(v) for v in out.stdout.split()])
            c, a = (np.median(np.array(runs[name]), axis=0) for name in ("CasADi", "acados"))
            print(f"| {n} | {c[0]:.2f} | {a[0]:.2f} | {c[0] / a[0]:.1f} | {c[1]:.2f} | {a[1]:.2f} | {c[1] / a[1]:.1f} |",
                  flush=True)


if __name__ == "__main__":
    main()
