"""QP assembly helpers of the two QP forms: the slack layout of softened rows, a sparse
matrix of fixed pattern refreshed in place, and cheap per-call parameter checks.

This module does not import :mod:`.data` (which imports it): ``LQData`` in annotations is
:class:`solvers.lq.data.LQData`.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class _SoftLayout:
    """Which rows get slacks, in slack order: state slacks (k = 1..N), then C/D-row slacks."""

    def __init__(self, lq: "LQData"):
        N, nx = lq.N, lq.nx
        fin = np.zeros((N, nx), dtype=bool)
        if lq.x_lb is not None:
            fin |= np.isfinite(lq.x_lb)
        if lq.x_ub is not None:
            fin |= np.isfinite(lq.x_ub)
        mx = fin & lq.soft_x[None, :]
        self.x_k, self.x_i = np.nonzero(mx)  # stage index 0..N-1 means x_{k+1}
        if lq.d is not None:
            mc = np.isfinite(lq.d) & lq.soft_cd[None, :]
        else:
            mc = np.zeros((N, 0), dtype=bool)
        self.cd_k, self.cd_i = np.nonzero(mc)
        self.nsx = len(self.x_k)
        self.ns = self.nsx + len(self.cd_k)
        # slack index of (k, i) or -1
        self.x_map = np.full((N, nx), -1)
        self.x_map[self.x_k, self.x_i] = np.arange(self.nsx)
        self.cd_map = np.full(mc.shape, -1)
        self.cd_map[self.cd_k, self.cd_i] = self.nsx + np.arange(len(self.cd_k))
        self.rho = np.concatenate([lq.rho[self.x_i], lq.rho[nx + self.cd_i]])
        self.rho_quad = np.concatenate([lq.rho_quad[self.x_i], lq.rho_quad[nx + self.cd_i]])

    def pack(self, sx, scd) -> np.ndarray:
        s = np.zeros(self.ns)
        if self.nsx:
            s[: self.nsx] = sx[self.x_k, self.x_i]
        if self.ns > self.nsx:
            s[self.nsx:] = scd[self.cd_k, self.cd_i]
        return s


class _Assembly:
    """A sparse matrix with a fixed pattern whose values are gathered from named arrays.

    Entries are added as (rows, cols, source, flat indices, scale); a source of None means
    constant values (``scale``). Duplicated (row, col) pairs are summed. ``refresh`` writes
    new values into the SAME csc_matrix object (data array updated in place); where no two
    entries share a (row, col), each part is written straight to its slots, without summing.
    """

    def __init__(self, shape):
        self.shape = shape
        self.parts: list[tuple] = []

    def add(self, rows, cols, src=None, flat=None, scale=1.0):
        rows = np.asarray(rows, dtype=np.int64).ravel()
        cols = np.asarray(cols, dtype=np.int64).ravel()
        if rows.size:
            if flat is not None:
                flat = np.asarray(flat, dtype=np.int64).ravel()
            self.parts.append((rows, cols, src, flat, scale))

    def sources(self) -> set:
        return {p[2] for p in self.parts if p[2] is not None}

    def values(self, arrays: dict) -> np.ndarray:
        out = [
            (scale * arrays[src].ravel()[flat]) if src is not None
            else np.broadcast_to(np.asarray(scale, dtype=float), rows.shape)
            for rows, cols, src, flat, scale in self.parts
        ]
        return np.concatenate(out) if out else np.zeros(0)

    def build(self, arrays: dict) -> sp.csc_matrix:
        if self.parts:
            rows = np.concatenate([p[0] for p in self.parts])
            cols = np.concatenate([p[1] for p in self.parts])
        else:
            rows = cols = np.zeros(0, dtype=np.int64)
        M = self._structure(rows, cols, self.values(arrays))
        keys = np.repeat(np.arange(self.shape[1], dtype=np.int64), np.diff(M.indptr)) * self.shape[0] + M.indices
        self._target = np.searchsorted(keys, cols * self.shape[0] + rows)
        self._nnz = M.nnz
        self._unique = np.unique(self._target).size == self._target.size == M.nnz
        ends = np.cumsum([p[0].size for p in self.parts], dtype=np.int64)
        self._part_targets = np.split(self._target, ends[:-1]) if self.parts else []
        self._rows, self._cols = rows, cols
        return M

    def _structure(self, rows, cols, vals) -> sp.csc_matrix:
        M = sp.csc_matrix((vals, (rows, cols)), shape=self.shape)  # keeps explicit zeros
        M.sum_duplicates()
        M.sort_indices()
        return M

    def refresh(self, M: sp.csc_matrix, arrays: dict) -> None:
        """Write the values of ``arrays`` into M."""
        if self._unique and M.nnz == self._nnz and M.data.shape == (self._nnz,):
            for (rows, cols, src, flat, scale), target in zip(self.parts, self._part_targets):
                M.data[target] = scale * arrays[src].ravel()[flat] if src is not None else scale
            return
        vals = self.values(arrays)
        data = np.bincount(self._target, weights=vals, minlength=self._nnz)
        if M.nnz == self._nnz and M.data.shape == data.shape:
            M.data[:] = data
        else:  # someone pruned the pattern (eliminate_zeros...): restore it on the same object
            fresh = self._structure(self._rows, self._cols, vals)
            M.data, M.indices, M.indptr = fresh.data, fresh.indices, fresh.indptr


def _param(name: str, val, tail: tuple, n: int) -> np.ndarray:
    """Cheap per-call parameter normalisation (shape only)."""
    a = np.asarray(val, dtype=float)
    if a.shape == (n,) + tail:
        return a
    if a.shape == tail:
        return np.broadcast_to(a, (n,) + tail)
    raise ValueError(f"{name}: expected shape {tail} or {(n,) + tail}, got {a.shape}")


def _param_q(lq: "LQData", q) -> np.ndarray:
    N, nx = lq.N, lq.nx
    a = np.asarray(q, dtype=float)
    if a.shape == (N, nx):
        return np.concatenate([a, np.zeros((1, nx))])
    return _param("q", a, (nx,), N + 1)
