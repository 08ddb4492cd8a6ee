"""The "Payload trajectories" section: each scenario's canonical run per controller
against the reference."""
from __future__ import annotations

import numpy as np

from bench import plots
from bench.report.cells import _slug
from bench.report.drawing import _Context
from bench.report.thesis import canonical


def section_trajectories(c: _Context) -> str:
    """Each scenario's canonical run per controller against the reference."""
    md = ["## Payload trajectories\n",
          "Each scenario's canonical run per controller (longest, seed 0, default profile and backend) "
          "against the reference: top view, and the payload's distance to its reference over time (log scale). "
          "The top view's axes are set by the reference and the starting points; a run that leaves them is "
          "cut there and marked with a red cross; a marker shows where each run ended.\n"]
    n_traj = 0
    for name in dict.fromkeys(c.df["scenario"]) if len(c.df) else []:
        if n_traj >= c.max_figures:
            md.append(f"(further figures omitted: more than {c.max_figures})\n")
            break
        ref, runs, errors, dt = None, {}, {}, 0.02
        for ctrl in dict.fromkeys(c.df[c.df["scenario"] == name]["controller"]):
            r = canonical(c.df, name, ctrl)
            tr = c.store.load_trace(r["run_id"]) if r is not None else None
            if tr is None or not len(tr.get("x", [])):
                continue
            if "t" in tr and len(tr["t"]) > 1:
                dt = float(tr["t"][1] - tr["t"][0])
            if ref is None or len(tr["x_ref"]) > len(ref):
                ref = tr["x_ref"][:, 0:6:2]
            label = f"{ctrl} ({r.get('status')}, {len(tr['x']) - 1} steps)"
            runs[label] = tr["x"][:, 0:6:2]
            errors[label] = np.linalg.norm(tr["x"][:, 0:6:2] - tr["x_ref"][:, 0:6:2], axis=1)
        if ref is None:
            continue
        p = c.draw(plots.trajectories, ref, runs, c.fig_dir / f"traj_{_slug(name)}.png", title=name, dt=dt,
                   errors=errors)
        md.append(f"### {name}\n\n![trajectory](fig/{p.name})\n")
        n_traj += 1
    return "\n".join(md)
