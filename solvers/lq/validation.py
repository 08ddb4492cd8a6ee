"""Input validation shared by the LQ modules: float conversion, stage stacks, symmetry/PSD
checks and move blocks (see docs/lq.md).
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np


_SYM_TOL = 1e-9  # relative tolerance of the symmetry and PSD checks


def _float_array(name: str, val: Any) -> np.ndarray:
    try:
        a = np.array(val, dtype=float)  # always a copy: we never alias the caller's data
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be converted to a float array ({exc})") from None
    return a


def _check_finite(name: str, a: np.ndarray, allow_inf: bool = False) -> None:
    bad = np.isnan(a) if allow_inf else ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        what = "NaN" if allow_inf else "non-finite"
        raise ValueError(f"{name}: {what} entry {a[idx]!r} at index {idx}")


def _stages(name: str, val: Any, tail: tuple, n: int, allow_inf: bool = False) -> np.ndarray:
    """``val`` as an (n,) + tail stack: accepts the time-invariant ``tail`` shape or the stack."""
    a = _float_array(name, val)
    if a.shape == tail:
        a = np.ascontiguousarray(np.broadcast_to(a, (n,) + tail))
    elif a.shape != (n,) + tail:
        raise ValueError(
            f"{name}: expected shape {tail} (time-invariant) or {(n,) + tail} (one per stage), "
            f"got {a.shape}"
        )
    _check_finite(name, a, allow_inf)
    return a


def _check_sym_psd(name: str, M: np.ndarray, psd: bool = True) -> np.ndarray:
    """Check a stack (..., n, n) for symmetry (and PSD); return it exactly symmetrised."""
    if M.shape[-1] == 0:
        return M
    scale = max(1.0, float(np.max(np.abs(M))))
    asym = np.abs(M - np.swapaxes(M, -1, -2))
    if asym.max() > _SYM_TOL * scale:
        idx = tuple(int(i) for i in np.unravel_index(np.argmax(asym), asym.shape))
        raise ValueError(f"{name}: not symmetric (|M - M'| = {asym.max():.3g} at index {idx})")
    M = 0.5 * (M + np.swapaxes(M, -1, -2))
    if psd:
        uniq = M if M.ndim == 2 else M[_unique_stages(M)]
        lam = np.linalg.eigvalsh(uniq)
        if lam.min() < -_SYM_TOL * scale:
            raise ValueError(
                f"{name}: not positive semidefinite (smallest eigenvalue {lam.min():.3g})"
            )
    return M


def _twins(val: Any, C: np.ndarray | None, D: np.ndarray | None, soft: np.ndarray) -> np.ndarray | None:
    """``LQData.cd_twins`` checked: (nc,) ints, -1 or another row, paired both ways, of the
    same softness, and each pair's rows negations of each other (:func:`check_twin_values`)."""
    if val is None:
        return None
    nc = 0 if C is None else C.shape[1]
    a = np.asarray(val)
    if a.shape != (nc,) or (a.size and a.dtype.kind not in "iu"):
        raise ValueError(f"cd_twins: expected an integer array of shape ({nc},) (the C/D rows), "
                         f"got {a.dtype} of shape {a.shape}")
    a = a.astype(int)
    if np.any((a < -1) | (a >= nc)):
        raise ValueError(f"cd_twins: entries must be -1 (no twin) or a row index below {nc}")
    i = np.flatnonzero(a >= 0)
    j = a[i]
    if np.any(j == i) or np.any(a[j] != i):
        bad = int(i[(j == i) | (a[j] != i)][0])
        raise ValueError(f"cd_twins: row {bad} is paired with row {int(a[bad])}, which is not paired "
                         f"back with it (cd_twins[cd_twins[i]] must be i, and no row its own twin)")
    if np.any(soft[i] != soft[j]):
        raise ValueError(f"cd_twins: row {int(i[soft[i] != soft[j]][0])} and its twin differ in soft_cd")
    check_twin_values(a, C, D)
    return a


def check_twin_values(twins: np.ndarray, C: np.ndarray, D: np.ndarray) -> None:
    """Raise ValueError unless each declared pair's C and D rows are negations of each other
    at every stage. LQData checks it when built; ``ParametricQP.update_matrices`` does not
    (about 90 us at N = 50, every relinearised step), so a backend that relies on the pairs
    checks it where it reads them (acados' row layout)."""
    i = np.flatnonzero(twins >= 0)
    for name, M in (("C", C), ("D", D)):
        off = np.flatnonzero(np.any(M[:, i] != -M[:, twins[i]], axis=(0, 2))) if len(i) else ()
        if len(off):
            r = int(i[off[0]])
            raise ValueError(f"cd_twins: row {int(twins[r])} is declared row {r} negated, but their {name} "
                             "rows are not negations of each other; fix the rows or the declaration")


def _unique_stages(M: np.ndarray) -> np.ndarray:
    """Indices of a representative set of stages (all stages unless they are all equal)."""
    if M.shape[0] > 1 and np.array_equal(M, np.broadcast_to(M[0], M.shape)):
        return np.array([0])
    return np.arange(M.shape[0])


def _normalize_blocks(blocks: Sequence[int] | None, N: int) -> tuple[int, ...] | None:
    if blocks is None:
        return None
    try:
        b = tuple(int(n) for n in blocks)
    except (TypeError, ValueError):
        raise ValueError(f"blocks: expected a sequence of positive ints, got {blocks!r}") from None
    if any(n <= 0 for n in b) or any(float(n) != float(m) for n, m in zip(b, blocks)):
        raise ValueError(f"blocks: block lengths must be positive integers, got {list(blocks)}")
    if sum(b) != N:
        raise ValueError(f"blocks: lengths must sum to N = {N}, they sum to {sum(b)}")
    if all(n == 1 for n in b):
        return None  # trivial blocking
    return b


def blocks_for_control_horizon(N: int, Nc: int) -> list[int]:
    """Move blocks of a control horizon: Nc - 1 free single moves, the last held to N.

    ``blocks_for_control_horizon(900, 120) == [1] * 119 + [781]`` (thesis chapter 5).
    """
    N, Nc = int(N), int(Nc)
    if N < 1:
        raise ValueError(f"N: must be >= 1, got {N}")
    if not 1 <= Nc <= N:
        raise ValueError(f"Nc: control horizon must satisfy 1 <= Nc <= N = {N}, got {Nc}")
    return [1] * (Nc - 1) + [N - Nc + 1]
