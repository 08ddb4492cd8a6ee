"""Recording a finished run: its row and trace into the store, the timeout breaker that skips
a backend that keeps timing out, and the progress bar's tick. Every executor records this way."""
from __future__ import annotations

from bench.runner.run import failed_row
from bench.runner.terminal import _tick
from bench.suites import RunSpec


class _Breaker:
    """Counts timeouts per explicitly requested backend (runs with the controller's default
    backend neither count nor are skipped); past the threshold, that backend's runs are skipped."""

    def __init__(self, threshold: int | None) -> None:
        self.threshold, self.counts = threshold, {}

    def note(self, row: dict) -> None:
        b = row.get("backend_requested")
        if row.get("status") == "timeout" and b:
            self.counts[b] = self.counts.get(b, 0) + 1

    def skip(self, spec: RunSpec) -> dict | None:
        n = self.counts.get(spec.backend or "", 0)
        if not self.threshold or not spec.backend or n < self.threshold:
            return None
        return failed_row(spec, "skipped", f"backend {spec.backend} timed out {n} times earlier in this sweep")


def _record(store, bar, row, trace=None) -> None:
    store.add(row, trace)
    store.breaker.note(row)
    _tick(bar, row)
