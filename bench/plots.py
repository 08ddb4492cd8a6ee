"""Figures of the report (matplotlib, Agg backend: no display needed). Each function writes
one PNG and returns its path.

Legibility rules every figure follows: at most ``PER_PANEL`` coloured series per panel, each
with its own colour and marker (more series go to further panels: small multiples by
backend family, the other families drawn in light grey for context); rankings top to bottom;
the 20 ms control period drawn and named in the legend wherever times are shown; text no
smaller than ``SMALL`` points at the report's width.
"""
from __future__ import annotations

import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

DPI = 100
SMALL = 8  # pt: the smallest text of any figure
PER_PANEL = 8  # coloured series per panel
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
GREY = "0.82"


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _style(i: int) -> dict:
    """Colour and marker of the i-th series of a panel (distinct for ``PER_PANEL``)."""
    return {"color": plt.get_cmap("tab10").colors[i % 10], "marker": MARKERS[i % len(MARKERS)]}


def _ms_axis(axis) -> None:
    axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))


def _log_ms(axis) -> None:
    """A log axis of milliseconds labelled in plain numbers at 1, 2, 5 x 10^k (at 10^k over
    a wide range); call it once the data are drawn."""
    lo, hi = sorted(axis.get_view_interval())
    wide = lo > 0 and hi / lo > 10**2.6  # 1-2-5 labels collide over more decades
    axis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0,) if wide else (1.0, 2.0, 5.0)))
    axis.set_minor_locator(matplotlib.ticker.NullLocator())
    _ms_axis(axis)


def panels_by_family(names: list[str], family: dict[str, str]) -> list[tuple[str, list[str]]]:
    """(panel title, series) of the small multiples: one panel per family, in first-seen
    order, split into chunks of ``PER_PANEL``."""
    fams: dict[str, list[str]] = {}
    for n in names:
        fams.setdefault(family.get(n, "other"), []).append(n)
    out = []
    for f, members in fams.items():
        size = math.ceil(len(members) / math.ceil(len(members) / PER_PANEL))  # balanced chunks
        chunks = [members[i:i + size] for i in range(0, len(members), size)]
        out += [(f if len(chunks) == 1 else f"{f} ({k + 1} of {len(chunks)})", c) for k, c in enumerate(chunks)]
    return out


def performance_profile(ratios: dict[str, np.ndarray], path: Path, *, title: str, xlabel: str,
                        family: dict[str, str] | None = None, tau_cap: float = 2.0**10) -> Path:
    """Dolan-More profile: for each solver the fraction of problems it solves within a factor
    tau of the best (ratios >= 1, inf for a failure), tau on a log2 axis (capped). One panel
    per backend family (``family``: name -> family), the other families in grey."""
    names = sorted(ratios, key=lambda s: (-np.mean(np.isfinite(ratios[s]) & (ratios[s] <= 2)),
                                          -np.mean(np.isfinite(ratios[s])), s))
    never = [n for n in names if not np.isfinite(ratios[n]).any()]  # listed, not drawn along 0
    finite = np.concatenate([r[np.isfinite(r)] for r in ratios.values() if len(r)] or [np.array([1.0])])
    tau_max = min(tau_cap, max(4.0, float(np.max(finite)) * 1.5))
    taus = np.logspace(0, np.log2(tau_max), 300, base=2.0)
    rho = {n: np.array([(np.asarray(ratios[n]) <= t).mean() for t in taus]) for n in names}
    panels = panels_by_family([n for n in names if n not in never], family or {})
    ncol = min(3, len(panels))
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 4.4 * nrow + 0.6), squeeze=False,
                             sharex=True, sharey=True)
    for ax, (fam, members) in zip(axes.flat, panels):
        for n in names:
            if n not in members and n not in never:
                ax.step(taus, rho[n], where="post", color=GREY, lw=0.9, zorder=1)
        for i, n in enumerate(members):
            ax.step(taus, rho[n], where="post", lw=1.6, label=n, zorder=3, markevery=(i * 7 % 60, 60),
                    ms=5, **_style(i))
        ax.set_title(fam, fontsize=10)
        ax.set_xscale("log", base=2)
        ax.set_xlim(1, tau_max)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(True, which="major", alpha=0.3)
        ax.tick_params(labelbottom=True)
        ax.legend(fontsize=SMALL, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, frameon=False)
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    for ax in axes.flat:
        ax.set_xlabel("tau", labelpad=1)
    for ax in axes[:, 0]:
        ax.set_ylabel("fraction of problems")
    fig.suptitle(f"{title}\nx: {xlabel}; grey: the other families' backends", fontsize=11)
    fig.tight_layout()
    if never:
        fig.text(0.01, -0.01, textwrap.fill("Solved none of their problems (not drawn): " + ", ".join(never), 150),
                 fontsize=SMALL + 1, va="top", color="tab:red")
    return _save(fig, path)


def solve_time_steps(series: dict[str, np.ndarray], path: Path, *, title: str, budget: float | None = None,
                     order: list[str] | None = None, failed: dict[str, float] | None = None,
                     n_lines: int = 6, ylabel: str = "wall time of the solve call (ms)") -> Path:
    """Per-step solve times (ms). Left: the first ``n_lines`` series of ``order`` (a ranking)
    step by step, log scale, so spikes show. Right: every series' distribution, ranked top to
    bottom (box = quartiles, whiskers 5-95 %, dot = worst step); a series with failed solves
    (``failed``: name -> fraction) is labelled with its fraction in red."""
    failed = failed or {}
    names = [n for n in (order or list(series)) if n in series and np.isfinite(series[n]).any()]
    h = max(5.8, 0.27 * len(names) + 1.4)
    fig = plt.figure(figsize=(12, h))
    grid = fig.add_gridspec(2, 2, width_ratios=[1.25, 1], height_ratios=[4.0, max(h - 4.0, 0.4)])
    a1, a2 = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[:, 1])
    shown = names[:n_lines]
    for i, n in enumerate(shown):
        v = 1e3 * np.asarray(series[n], float)
        a1.plot(np.arange(len(v)), v, lw=1.0, ms=3.5, markevery=max(1, len(v) // 12), label=n, **_style(i))
    if budget:
        a1.axhline(1e3 * budget, color="k", ls="--", lw=1.0, label=f"control period {1e3 * budget:g} ms")
        a2.axvline(1e3 * budget, color="k", ls="--", lw=1.0, label=f"control period {1e3 * budget:g} ms")
    a1.set_yscale("log")
    _log_ms(a1.yaxis)
    a1.set_xlabel("control step")
    a1.set_ylabel(ylabel)
    a1.set_title(f"the {len(shown)} best-ranked of {len(names)}, step by step" if len(names) > len(shown)
                 else "step by step", fontsize=10)
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=SMALL, loc="upper left", bbox_to_anchor=(0.0, -0.2), frameon=False,
              ncol=1 if max(map(len, shown), default=0) > 28 else 2)
    data = [1e3 * np.asarray(series[n], float)[np.isfinite(series[n])] for n in names]
    pos = np.arange(len(names), 0, -1)  # the first of the ranking on top
    a2.boxplot(data, positions=pos, orientation="horizontal", whis=(5, 95), showfliers=False, widths=0.6)
    a2.plot([d.max() for d in data], pos, "o", color="tab:red", ms=3.5, ls="none", label="worst step")
    labels = [n + (f"  ({100 * failed[n]:.0f} % failed)" if failed.get(n, 0) > 0 else "") for n in names]
    a2.set_yticks(pos, labels, fontsize=SMALL)
    for tick, n in zip(a2.get_yticklabels(), names):
        if failed.get(n, 0) > 0:
            tick.set_color("tab:red")
    a2.set_xscale("log")
    _log_ms(a2.xaxis)
    a2.set_xlabel(ylabel)
    a2.set_title("all, ranked: fewest failed solves, then median", fontsize=10)
    a2.grid(True, which="both", axis="x", alpha=0.3)
    a2.legend(fontsize=SMALL, loc="upper right")  # the top rows are the fastest: their right is free
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def sgm_dots(rows: list[dict], path: Path, *, title: str, xlabel: str, budget_ms: float | None = 20.0) -> Path:
    """Shifted geometric means as dots on a log axis (equal distances are equal ratios),
    ranked top to bottom. ``rows``: dicts with name, value (ms), success (fraction),
    problems (count); a backend with no success is drawn as "failed" at the right edge,
    never as a time."""
    ok = [r for r in rows if r["success"] > 0 and np.isfinite(r["value"])]
    vals = [r["value"] for r in ok] or [1.0]
    lo, hi = min(vals) / 2, max(max(vals), budget_ms or 0) * 3
    fig, ax = plt.subplots(figsize=(8.5, 0.3 * len(rows) + 1.5))
    pos = np.arange(len(rows), 0, -1)
    for p, r in zip(pos, rows):
        if r in ok:
            ax.plot(r["value"], p, "o", color="tab:blue" if r["success"] >= 1 else "tab:orange", ms=6)
            ax.hlines(p, lo, r["value"], color="0.85", lw=0.8, zorder=0)
        else:
            ax.plot(hi / 1.6, p, "x", color="tab:red", ms=7, mew=2)
    labels = [f"{r['name']}  ({100 * r['success']:.0f} % of {r['problems']} solved)" for r in rows]
    ax.set_yticks(pos, labels, fontsize=SMALL)
    for tick, r in zip(ax.get_yticklabels(), rows):
        if r not in ok:
            tick.set_color("tab:red")
    if budget_ms:
        ax.axvline(budget_ms, color="k", ls="--", lw=1.0, label=f"control period {budget_ms:g} ms")
    ax.plot([], [], "o", color="tab:blue", label="every problem solved")
    ax.plot([], [], "o", color="tab:orange", label="some problems failed (counted as a penalty)")
    ax.plot([], [], "x", color="tab:red", mew=2, label="no problem solved (no time)")
    ax.set_xscale("log")
    ax.set_xlim(lo, hi)
    _log_ms(ax.xaxis)
    ax.set_xlabel(xlabel)
    ax.set_ylim(0.3, len(rows) + 0.7)
    ax.grid(True, which="both", axis="x", alpha=0.3)
    ax.legend(fontsize=SMALL, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    ax.set_title(title + "\nlabels: backend (share of the problems it ran that it solved)", fontsize=10)
    return _save(fig, path)


def view_box(ref: np.ndarray, margin: float = 0.3, pad: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) per axis of the view a reference sets: its extent, padded by ``pad`` of
    the largest extent plus ``margin`` metres."""
    lo, hi = np.nanmin(ref, axis=0), np.nanmax(ref, axis=0)
    extra = pad * float(np.max(hi - lo)) + margin
    return lo - extra, hi + extra


def clip_to_box(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, int | None]:
    """The path up to its first sample outside the box (the rest dropped), and that
    sample's index (None: it stays inside)."""
    out = ~np.all((p >= lo) & (p <= hi), axis=1)
    if not out.any():
        return p, None
    k = int(np.argmax(out))
    return p[:k + 1], k


def trajectories(ref: np.ndarray, runs: dict[str, np.ndarray], path: Path, *, title: str, dt: float = 0.02,
                 errors: dict[str, np.ndarray] | None = None) -> Path:
    """Payload paths (T, 3) against the reference: top view (x-y) and tracking error over
    time (``errors``: name -> distance to the run's own reference, m). The top view's axes are
    set by the reference and the runs' starting points; a run that leaves them is cut where
    it leaves, marked with a red cross and labelled "left the view"; every run's end is a
    marker, so short runs show beside long ones."""
    lo, hi = view_box(np.vstack([ref] + [p[:1] for p in runs.values() if len(p)]))  # the starts too
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw={"width_ratios": [1, 1.2]})
    a1.plot(ref[:, 0], ref[:, 1], "k--", lw=1.2, label="reference")
    for i, (name, p) in enumerate(runs.items()):
        st = _style(i)
        q, k = clip_to_box(p, lo, hi)
        label = name + (f", left the view at step {k}" if k is not None else "")
        a1.plot(q[:, 0], q[:, 1], lw=1.3, color=st["color"], label=label)
        a1.plot(q[-1, 0], q[-1, 1], st["marker"], color=st["color"], ms=6)
        if k is not None:
            e = np.clip(q[-1], lo, hi)
            a1.plot(e[0], e[1], "x", color="tab:red", ms=9, mew=2)
        err = (errors or {}).get(name)
        if err is not None and len(err):
            t = dt * np.arange(len(err))
            a2.plot(t, np.maximum(err, 1e-5), lw=1.2, color=st["color"], label=label)
            a2.plot(t[-1], max(err[-1], 1e-5), st["marker"], color=st["color"], ms=6)
    a1.set_xlim(lo[0], hi[0])
    a1.set_ylim(lo[1], hi[1])
    a1.set_aspect("equal", adjustable="box")
    a1.set_xlabel("x (m)")
    a1.set_ylabel("y (m)")
    a1.set_title("top view (marker: where the run ended)", fontsize=10)
    a2.set_yscale("log")
    a2.set_ylim(1e-5, 20.0)
    a2.axhline(10.0, color="tab:red", ls=":", lw=1.0, label="10 m: the run ends as diverged")
    a2.set_xlim(0, max(dt * (len(ref) - 1), dt))
    a2.set_xlabel("time (s)")
    a2.set_ylabel("payload distance to its reference (m)")
    a2.set_title("tracking error", fontsize=10)
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
    handles, labels = a1.get_legend_handles_labels()
    h2, l2 = a2.get_legend_handles_labels()
    a2.legend(handles + h2[-1:], labels + l2[-1:], fontsize=SMALL, loc="upper left", bbox_to_anchor=(1.02, 1.0),
              frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return _save(fig, path)
