"""Figures of the report (matplotlib, Agg backend: no display needed). Each function writes
one PNG and returns its path."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

DPI = 110


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _colors(n: int):
    cmap = plt.get_cmap("tab20" if n > 10 else "tab10")
    return [cmap(i % cmap.N) for i in range(n)]


def _styles(n: int):
    """(color, linestyle) pairs distinct for up to 40 series."""
    colors = plt.get_cmap("tab10").colors
    styles = ("-", "--", "-.", ":")
    return [(colors[i % 10], styles[(i // 10) % 4]) for i in range(n)]


def performance_profile(ratios: dict[str, np.ndarray], path: Path, *, title: str, xlabel: str,
                        tau_cap: float = 2.0**14) -> Path:
    """Dolan-More profile: for each solver the fraction of problems it solves within a factor
    tau of the best solver (ratios >= 1, inf for a failure), tau on a log2 axis (capped)."""
    fig, ax = plt.subplots(figsize=(9.5, 4.8))
    finite = np.concatenate([r[np.isfinite(r)] for r in ratios.values() if len(r)] or [np.array([1.0])])
    tau_max = min(tau_cap, max(2.0, float(np.max(finite)) * 1.5))
    taus = np.logspace(0, np.log2(tau_max), 400, base=2.0)
    order = sorted(ratios, key=lambda s: (-np.mean(np.isfinite(ratios[s]) & (ratios[s] <= 2)),
                                          -np.mean(np.isfinite(ratios[s]))))
    for (color, ls), solver in zip(_styles(len(order)), order):
        r = np.asarray(ratios[solver], float)
        if not len(r):
            continue
        rho = [(r <= t).mean() for t in taus]
        ax.step(taus, rho, where="post", label=solver, color=color, ls=ls, lw=1.5)
    ax.set_xscale("log", base=2)
    ax.set_xlim(1, tau_max)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of problems")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=2 if len(order) > 16 else 1)
    return _save(fig, path)


def solve_time_steps(series: dict[str, np.ndarray], path: Path, *, title: str, budget: float | None = None) -> Path:
    """Per-step solve times: the sequence (left, log scale, spikes visible) and their
    distribution per backend (right: box = quartiles, whiskers 5-95 %, dot = max)."""
    names = [n for n in series if np.isfinite(series[n]).any()]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": [1.4, 1]})
    for (c, ls), n in zip(_styles(len(names)), names):
        v = 1e3 * np.asarray(series[n], float)
        a1.plot(np.arange(len(v)), v, lw=0.8, color=c, ls=ls, label=n)
    if budget:
        a1.axhline(1e3 * budget, color="k", ls="--", lw=0.8, label=f"control period {1e3 * budget:g} ms")
    a1.set_yscale("log")
    a1.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    a1.set_xlabel("control step")
    a1.set_ylabel("solve time per step (ms)")
    a1.grid(True, which="both", alpha=0.3)
    if len(names) <= 12:
        a1.legend(fontsize=6)
    data = [1e3 * np.asarray(series[n], float)[np.isfinite(series[n])] for n in names]
    if data:
        a2.boxplot(data, orientation="horizontal", whis=(5, 95), showfliers=False)
        for i, d in enumerate(data, start=1):
            if len(d):
                a2.plot(d.max(), i, "o", color="tab:red", ms=3)
        a2.set_yticks(range(1, len(names) + 1), names, fontsize=7)
    a2.set_xscale("log")
    a2.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    a2.set_xlabel("solve time (ms); red dot = worst step")
    a2.grid(True, which="both", axis="x", alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def trajectories(ref: np.ndarray, runs: dict[str, np.ndarray], path: Path, *, title: str) -> Path:
    """Payload paths (T, 3) against the reference: 3-D view and top (x-y) view."""
    fig = plt.figure(figsize=(12, 5))
    a3 = fig.add_subplot(1, 2, 1, projection="3d")
    a2 = fig.add_subplot(1, 2, 2)
    a3.plot(*ref.T, "k--", lw=1.2, label="reference")
    a2.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    for (c, ls), (name, p) in zip(_styles(len(runs)), runs.items()):
        a3.plot(*p.T, lw=1.0, color=c, ls=ls, label=name)
        a2.plot(p[:, 0], p[:, 1], lw=1.0, color=c, ls=ls, label=name)
        a2.plot(p[0, 0], p[0, 1], "o", color=c, ms=3)
    a3.set_xlabel("x (m)")
    a3.set_ylabel("y (m)")
    a3.set_zlabel("z (m)")
    a2.set_xlabel("x (m)")
    a2.set_ylabel("y (m)")
    a2.set_aspect("equal", adjustable="datalim")
    a2.grid(True, alpha=0.3)
    a2.legend(fontsize=7)
    a2.set_title("top view")
    fig.suptitle(title)
    return _save(fig, path)


def bars(values: dict[str, float], path: Path, *, title: str, xlabel: str, log: bool = True,
         order: list[str] | None = None) -> Path:
    """Horizontal bars (e.g. shifted geometric means per backend), top to bottom in ``order``
    (a ranking; default: by value)."""
    names = list(order) if order is not None else sorted(values, key=lambda k: values[k])
    fig, ax = plt.subplots(figsize=(7, 0.28 * len(names) + 1.2))
    ax.barh(range(len(names)), [values[n] for n in names], color="tab:blue")
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.invert_yaxis()  # the first of the ranking on top
    if log:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    return _save(fig, path)
