"""Index maps between a :class:`~solvers.nlp.ocp.MultipleShootingOCP`'s vectors (w, g and
their multipliers) and acados' stage-major buffers, for :mod:`solvers.acados.nlp_backend`
(the conventions are in its docstring): :class:`_Layout` (bounded and soft components, the
bounds as acados takes them) and :class:`_Maps` (the gathers).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..nlp.ocp import MultipleShootingOCP
from .build import INF


@dataclass(frozen=True)
class _Layout:
    """Index maps between the OCP's w / g and acados' stages (see the module docstring)."""

    ib: np.ndarray  # bounded state components (acados idxbx, stages 1..N)
    pos_soft: np.ndarray  # positions of the soft ones in ib (idxsbx)
    pos_hard: np.ndarray  # positions of the hard ones in ib
    up: np.ndarray  # soft components (index into i_soft) with a finite upper bound
    dn: np.ndarray  # ... with a finite lower bound
    lbx: np.ndarray  # acados bounds of stages 1..N (INF for an absent side)
    ubx: np.ndarray
    lg: np.ndarray  # input rows
    ug: np.ndarray
    absent: bool  # some row or bound has one side only (at INF in acados)

    @classmethod
    def of(cls, ocp: MultipleShootingOCP) -> "_Layout":
        ib = ocp.ib
        pos = {int(i): j for j, i in enumerate(ib)}
        soft = np.array([pos[int(i)] for i in ocp.i_soft], int)
        hard = np.array([pos[int(i)] for i in ocp.i_hard], int)
        up = np.flatnonzero(np.isfinite(ocp.x_hi[ocp.i_soft]))
        dn = np.flatnonzero(np.isfinite(ocp.x_lo[ocp.i_soft]))
        fin = lambda v, s: np.where(np.isfinite(v), v, s * INF)  # noqa: E731
        h_sides = [ocp.path.lo, ocp.path.hi] if ocp.nh else []
        sides = np.concatenate([ocp.x_lo[ib], ocp.x_hi[ib], ocp.g_lo, ocp.g_hi, *h_sides])
        return cls(ib, soft, hard, up, dn, fin(ocp.x_lo[ib], -1), fin(ocp.x_hi[ib], 1),
                   fin(ocp.g_lo, -1), fin(ocp.g_hi, 1), bool(np.any(~np.isfinite(sides))))


@dataclass(frozen=True)
class _Maps:
    """Gathers between the OCP's vectors and acados' stage-major buffers (x, u, sl/su, pi,
    lam of stages 0..N concatenated; index -1 is an absent entry, read as 0):
    ``lam_g[g_dst] = lam[g_up] - lam[g_lo]`` (rows: x0, input rows, state bounds),
    ``lam_x[x_dst] = lam[x_up] - lam[x_lo]`` (hard state bounds as variable bounds),
    ``lam_x[w_s] = -min(lam[ls], lam[us])`` (the slacks' bounds), ``lam_g[gap] = -pi``."""

    w_x: np.ndarray  # w index of each x entry (stages 0..N)
    w_u: np.ndarray
    w_s: np.ndarray  # w index of each slack (stages 1..N)
    w_s_x: np.ndarray  # w index of the state component each slack belongs to
    lo_s: np.ndarray  # its bounds (per slack)
    hi_s: np.ndarray
    gap: np.ndarray
    g_dst: np.ndarray
    g_up: np.ndarray
    g_lo: np.ndarray
    x_dst: np.ndarray
    x_up: np.ndarray
    x_lo: np.ndarray
    ls: np.ndarray  # lam position of each slack's lower / upper slack bound
    us: np.ndarray
    ls_bound: np.ndarray  # lam position of the bound that slack relaxes
    us_bound: np.ndarray
    lam_sizes: list[int]
    n_lam: int

    @classmethod
    def of(cls, ocp: MultipleShootingOCP, lay: _Layout) -> "_Maps":
        N, nx, ng, ns, nb = ocp.N, ocp.nx, len(ocp.G), ocp.ns, len(lay.ib)
        n_hr = len(ocp.i_hard) if ocp.hard_bounds == "rows" else 0
        n_up = len(lay.up)
        g = ([], [], [])
        x = ([], [], [])
        ls, us, ls_b, us_b, sizes = [], [], [], [], []
        off = 0
        none = lambda n: np.full(n, -1)  # noqa: E731
        nh = ocp.nh
        for k, st in enumerate(ocp.stages[:N + 1]):
            if k == 0:  # [lbx0 (nx), lg, lh, ubx0 (nx), ug, uh]
                half = nx + ng + nh
                lb, lgk, ub, ugk = off, off + nx, off + half, off + half + nx
                g[0].append(st.x0); g[1].append(ub + np.arange(nx)); g[2].append(lb + np.arange(nx))
                size = 2 * half
            else:  # [lbx (nb), lg (ng, k < N), lh (nh, k < N), ubx, ug, uh, ls (ns), us (ns)]
                ngk = ng if k < N else 0
                half = nb + ngk + (nh if k < N else 0)
                lb, lgk, ub, ugk = off, off + nb, off + half, off + half + nb
                ph, psoft = lay.pos_hard, lay.pos_soft
                if n_hr:
                    g[0].append(st.xb[:n_hr]); g[1].append(ub + ph); g[2].append(lb + ph)
                elif len(ph):
                    x[0].append(st.x[ocp.i_hard]); x[1].append(ub + ph); x[2].append(lb + ph)
                g[0].append(st.xb[n_hr:n_hr + n_up]); g[1].append(ub + psoft[lay.up]); g[2].append(none(n_up))
                g[0].append(st.xb[n_hr + n_up:]); g[1].append(none(len(lay.dn))); g[2].append(lb + psoft[lay.dn])
                ls.append(off + 2 * half + np.arange(ns)); us.append(off + 2 * half + ns + np.arange(ns))
                ls_b.append(lb + psoft); us_b.append(ub + psoft)
                size = 2 * half + 2 * ns
            if k < N and ng:
                g[0].append(st.ug); g[1].append(ugk + np.arange(ng)); g[2].append(lgk + np.arange(ng))
            if k < N and nh:
                g[0].append(st.h); g[1].append(ugk + ng + np.arange(nh)); g[2].append(lgk + ng + np.arange(nh))
            sizes.append(size)
            off += size
        cat = lambda parts: np.concatenate(parts).astype(int) if parts else np.zeros(0, int)  # noqa: E731
        i_s = np.tile(ocp.i_soft, N)
        return cls(ocp.idx_x.ravel(), ocp.idx_u.ravel(), ocp.idx_s.ravel(), ocp.idx_x[1:, ocp.i_soft].ravel(),
                   ocp.x_lo[i_s], ocp.x_hi[i_s], cat([st.gap for st in ocp.stages[:N]]),
                   *(cat(p) for p in g), *(cat(p) for p in x), cat(ls), cat(us), cat(ls_b), cat(us_b), sizes, off)

    def slack_upper(self, xs: np.ndarray) -> np.ndarray:
        """Whether each slack belongs to its upper side, for states ``xs``: the side the
        state is nearer to (the only finite one, for one-sided bounds)."""
        lo, hi = self.lo_s, self.hi_s
        with np.errstate(invalid="ignore"):
            return np.where(np.isfinite(hi) & np.isfinite(lo), xs - hi > lo - xs, np.isfinite(hi))
