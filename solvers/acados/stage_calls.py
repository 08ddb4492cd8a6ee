"""A field of every stage in one call: acados 0.2 reads and writes iterate, cost and
constraint fields one stage per C call (``ocp_nlp_out_get(config, dims, out, stage, field,
value)`` and its siblings), and through ctypes each call costs about 0.7 us, so a field of
50 stages costs 35 us and an LMPC step reads six of them. :class:`StageCalls` makes those
calls from a C loop compiled once (:data:`SOURCE`, built and cached by
:func:`solvers.nlp.codegen.compile_c`): one ctypes call per field. Without a working
compiler the same calls run from a Python loop (the same values, slower); :func:`status`
says which and why.
"""
from __future__ import annotations

import ctypes
import functools
from ctypes import c_char_p, c_int, c_void_p
from typing import Any, Sequence

import numpy as np

from ..nlp.codegen import compile_c

__all__ = ["SOURCE", "StageCalls", "status"]

#: the loop: fn(config, dims, mem, stages[i], field, addresses[i]) for i < n
SOURCE = r"""
#include <stdint.h>
typedef void (*stage_fn)(void *, void *, void *, int, const char *, void *);
void cb_stage_calls(stage_fn fn, void *config, void *dims, void *mem, const char *field,
                    int n, const int *stages, const int64_t *addresses) {
    for (int i = 0; i < n; ++i)
        fn(config, dims, mem, stages[i], field, (void *)(intptr_t)addresses[i]);
}
"""


@functools.lru_cache(maxsize=None)
def _loop() -> tuple[Any, str]:
    """(the compiled loop or None, why not)."""
    build = compile_c("cb_acados_stage_calls", SOURCE)
    if build.path is None:
        return None, build.reason
    try:
        fn = ctypes.CDLL(build.path).cb_stage_calls
    except OSError as exc:
        return None, f"loading {build.path} failed: {exc}"
    fn.argtypes = [c_void_p, c_void_p, c_void_p, c_void_p, c_char_p, c_int, c_void_p, c_void_p]
    fn.restype = None
    return fn, ""


def status() -> dict:
    """Whether the stage loop is compiled (``compiled``) and, if not, why (``reason``)."""
    fn, reason = _loop()
    return {"compiled": fn is not None, "reason": reason}


class StageCalls:
    """``fn(config, dims, mem, stage, field, address)`` for fixed (stage, address) pairs, all
    in one call. ``fn`` is a ctypes function of acados' per-stage signature (its argtypes
    declared); the addresses must stay valid (buffers the caller keeps)."""

    def __init__(self, fn: Any, config: Any, dims: Any, mem: Any, field: bytes,
                 calls: Sequence[tuple[int, int]]) -> None:
        self.fn, self.args, self.field = fn, (config, dims, mem), field
        self.calls = [(int(k), int(a)) for k, a in calls]
        self.stages = np.array([k for k, _ in self.calls], dtype=np.intc)
        self.addresses = np.array([a for _, a in self.calls], dtype=np.int64)
        loop, _ = _loop()
        self._loop = loop
        if loop is not None:
            self._packed = (ctypes.cast(fn, c_void_p), *self.args, field, len(self.calls),
                            self.stages.ctypes.data, self.addresses.ctypes.data)

    def __call__(self) -> None:
        """Make every call."""
        if self._loop is not None:
            self._loop(*self._packed)
            return
        fn, (config, dims, mem), field = self.fn, self.args, self.field
        for k, address in self.calls:
            fn(config, dims, mem, k, field, address)
