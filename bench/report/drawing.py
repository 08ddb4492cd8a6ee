"""What the sections of one report share (``_Context``), and the process pool its figures
render in: rendering is most of a report's time."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.store import Store


@dataclass
class _Context:
    """What the sections of one report share; ``draw`` renders its figures (in worker
    processes when ``pool`` is set: rendering is most of a report's time, 34 s of a default
    run's 38 s measured serially)."""

    store: Store
    df: Any
    groups: list
    fig_dir: Path
    max_figures: int
    thesis_md: str
    orderings: list[dict]
    pool: Any = None
    pending: list = field(default_factory=list)

    def draw(self, plot, *args, **kw) -> Path:
        """``plot(*args, **kw)`` (a ``bench.plots`` function taking the figure's path, a
        ``Path`` argument); returns that path at once, the figure written by ``finish``."""
        if self.pool is None:
            return plot(*args, **kw)
        self.pending.append(self.pool.submit(plot, *args, **kw))
        return next(a for a in (*args, *kw.values()) if isinstance(a, Path))

    def finish(self) -> None:
        """Wait for every figure; the first failure is raised (no report without its figures)."""
        for f in self.pending:
            f.result()
        self.pending.clear()


def _figure_pool(n: int):
    """A process pool of ``n`` workers for the figures (forked: they inherit the imports), or
    None for n <= 1 or where processes cannot be forked."""
    if n <= 1:
        return None
    try:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("fork"))
    except (ValueError, OSError):
        return None
