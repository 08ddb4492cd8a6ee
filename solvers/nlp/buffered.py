"""CasADi functions evaluated into preallocated numpy arrays (CasADi's ``FunctionBuffer``).

Why: calling a ``casadi.Function`` with numpy arguments converts every input to a DM and
every output back (``np.asarray(DM)``). On the stage functions of the NMPC's OCP that
round trip costs more than the compiled evaluation itself: measured on the two-quad
Table 5.2 OCP at N = 50, the mapped stage Jacobian took 3.8 ms per call of which 2.5 ms
were the conversions. A buffered call writes the inputs into arrays CasADi reads in place
and reads the outputs from arrays CasADi writes in place.

Layout: CasADi stores matrices column-major, so an (n, m) input or output lives here as
the C-ordered (m, n) array that is its transpose in memory; sparse outputs are written as
their nonzeros and scattered into a dense array.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["BufferedCall"]


class BufferedCall:
    """``fn(*args)`` into reused arrays: ``call(*args)`` returns dense outputs of the
    function's shapes (views valid until the next call; copy to keep them)."""

    def __init__(self, fn: ca.Function) -> None:
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"BufferedCall({fn.name()}): input {fn.name_in(i)!r} is sparse; "
                                 "only dense inputs are buffered")
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        # column-major (n, m) <=> C-ordered (m, n): the transposes are the views handed out
        self._args = [np.zeros((fn.size2_in(i), fn.size1_in(i))) for i in range(fn.n_in())]
        self._nz = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self._outs: list[np.ndarray] = []
        self._scatter: list[tuple[np.ndarray, np.ndarray] | None] = []
        for i in range(fn.n_out()):
            sp = fn.sparsity_out(i)
            if sp.is_dense():
                self._outs.append(self._nz[i].reshape(fn.size2_out(i), fn.size1_out(i)).T)
                self._scatter.append(None)
            else:
                r, c = sp.get_triplet()
                self._outs.append(np.zeros((fn.size1_out(i), fn.size2_out(i))))
                self._scatter.append((np.asarray(r, int), np.asarray(c, int)))
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, z in enumerate(self._nz):
            self._buf.set_res(i, memoryview(z))

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        """The function's outputs (dense) at ``args``: the same arrays every call, overwritten
        by the next one (copy what must outlive it)."""
        if len(args) != len(self._args):
            raise TypeError(f"{self.fn.name()} takes {len(self._args)} inputs, got {len(args)}")
        for a, v in zip(self._args, args):
            v = np.asarray(v, float)
            a.T[...] = v.reshape(a.T.shape) if v.size == a.size else v  # a scalar broadcasts
        self._eval()
        for out, nz, idx in zip(self._outs, self._nz, self._scatter):
            if idx is not None:
                out[idx] = nz
        return self._outs
