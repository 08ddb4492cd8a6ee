r"""A multiple-shooting optimal control problem (OCP) as ONE parametric CasADi NLP, for every
NLP backend of :mod:`solvers.nlp.casadi_nlp`. It knows nothing of quadrotors: a discrete
map ``x_{k+1} = F(x_k, u_k)`` (a :class:`StageModel`), weights and bounds.

The problem (the convention of :mod:`solvers.lq`: input penalised relative to its
reference, a factor 1/2, exact L1 penalty ``rho`` on the slacks of softened state bounds)::

    J = sum_{k<N} 1/2 (x_k - xr_k)'Q(x_k - xr_k) + 1/2 (u_k - ur_k)'R(u_k - ur_k)
        + 1/2 (x_N - xr_N)'Qf(x_N - xr_N)  +  sum_{k=1..N} rho 1's_k + 1/2 rho_quad s_k's_k

    s.t. x_0 = x0                          (a parameter)
         x_{k+1} - F(x_k, u_k) = 0         k = 0..N-1
         lo <= G u_k <= hi                  k = 0..N-1
         h_lo <= h(x_k, u_k) <= h_hi        k = 0..N-1  (nonlinear path constraints, hard)
         x_lo <= x_k <= x_hi                k = 1..N    (hard), or
         x_k - s_k <= x_hi, x_k + s_k >= x_lo, s_k >= 0   (soft: one slack per bounded
                                                            component, shared by its sides)

Parameters ``p = [x0, vec(X_ref) (N+1, nx) row-major, vec(U_ref) (N, nu) row-major]``
(:meth:`MultipleShootingOCP.params`): built once, re-solved with new values.

Layout (what fatrop's structure detection and HPIPM's OCP interface need; every backend
gets the same NLP): variables stage by stage, ``w = [x_0, u_0, x_1, u_1, s_1, ...,
x_{N-1}, u_{N-1}, s_{N-1}, x_N, s_N, x_c]``; rows stage by stage, each stage's
gap-closing rows first::

    [gap_0; path_0; gap_1; path_1; ...; gap_N; path_N]
    gap_k  = x_{k+1} - F(x_k, u_k)    (k < N; equalities)
    path_0 = [x_0 - x0 (equality), G u_0, h(x_0, u_0)]
    path_k = [G u_k, h(x_k, u_k), state-bound rows of x_k]   (k >= 1; path_N: state-bound rows)

With slacks the terminal stage has "controls" (s_N), which CasADi's HPIPM interface does
not admit, so a copy stage ``x_c = x_N`` (``gap_N = x_c - x_N``, no cost, no bounds) ends
the horizon: the same problem, nx more variables and rows. Without slacks there is none.

Derivatives (per-stage functions in one mapped call, scattered into the NLP's sparsity) and
the measured cost of the stage functions: :mod:`solvers.nlp.derivatives`; the KKT residuals every
answer is verified by, and the merit terms: :mod:`solvers.nlp.accuracy`.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import codegen
from .accuracy import OCPAccuracy
from .buffered import BufferedCall
from .derivatives import OCPDerivatives
from .stage import PathConstraint, StageModel, _ad_functions

__all__ = ["MultipleShootingOCP", "OCPProblem", "PathConstraint", "StageModel"]


@dataclass(frozen=True)
class _Stage:
    """Index sets of one stage inside w and g."""

    x: np.ndarray  # indices of x_k in w
    u: np.ndarray  # of u_k (empty at k = N and in the copy stage)
    s: np.ndarray  # of s_k
    gap: np.ndarray  # rows of x_{k+1} - F(x_k, u_k) (k < N; at k = N the copy row x_c - x_N)
    x0: np.ndarray  # rows of x_0 - x0 (k = 0)
    ug: np.ndarray  # rows of G u_k
    h: np.ndarray  # rows of h(x_k, u_k) (k < N)
    xb: np.ndarray  # rows of the state bounds of x_k (2 rows per component when soft)


@dataclass
class OCPProblem:
    """One instance of a parametric OCP: what an NLP session solves (``p`` from ``params``)."""

    ocp: "MultipleShootingOCP"
    p: np.ndarray


_EMPTY = np.zeros(0, int)
COMPILED = ("all", "first-order", "none")


class MultipleShootingOCP(OCPDerivatives, OCPAccuracy):
    """Multiple-shooting OCP transcription (see the module docstring).

    Parameters
    ----------
    model : StageModel (or a CasADi Function (x, u) -> x+, differentiated by AD)
    N : horizon (shooting intervals)
    Q, R, Qf : weights (nx, nx), (nu, nu), (nx, nx)
    u_con : (G, lo, hi) with lo <= G u <= hi, or None; rows with both bounds infinite dropped
    x_bounds : (lo, hi) over the state, +-inf where unbounded, or None
    path : a :class:`PathConstraint` (or (h, lo, hi) with h a CasADi Function (x, u) -> (nh,))
        imposed at stages 0..N-1, or None
    soft : soften the state bounds (bool, or a mask over the state)
    hard_bounds : "box" (hard state bounds as variable bounds, the default) or "rows"
    rho, rho_quad : linear (exact) and quadratic slack penalties (scalars)
    compiled : which stage functions are generated to C and compiled (cached on disk; the
        VM where no compiler works, the reason in ``codegen``): "all" (True; the default),
        "first-order" (the map and its Jacobian; the exact Hessian, whose -O1 build takes
        minutes, stays in the VM) or "none" (False)
    """

    def __init__(self, model: StageModel | ca.Function, N: int, Q: np.ndarray, R: np.ndarray, Qf: np.ndarray, *,
                 u_con: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                 x_bounds: tuple[np.ndarray, np.ndarray] | None = None,
                 path: PathConstraint | tuple | None = None, soft: bool | np.ndarray = False, rho: float = 1e4,
                 rho_quad: float = 0.0, hard_bounds: str = "box", compiled: bool | str = "all") -> None:
        if isinstance(N, bool) or int(N) != N or N < 1:
            raise ValueError(f"N must be a positive integer, got {N!r}")
        self.model = model if isinstance(model, StageModel) else StageModel(model)
        self.N = int(N)
        self.nx, self.nu = nx, nu = self.model.nx, self.model.nu
        self.Q, self.R, self.Qf = (np.asarray(M, float) for M in (Q, R, Qf))
        for name, M, n in (("Q", self.Q, nx), ("R", self.R, nu), ("Qf", self.Qf, nx)):
            if M.shape != (n, n):
                raise ValueError(f"{name} must be ({n}, {n}), got {M.shape}")
        if not (rho > 0 and rho_quad >= 0):
            raise ValueError("rho must be > 0 and rho_quad >= 0")
        self.rho, self.rho_quad = float(rho), float(rho_quad)
        if hard_bounds not in ("box", "rows"):
            raise ValueError(f"hard_bounds must be 'box' or 'rows', got {hard_bounds!r}")
        self.hard_bounds = hard_bounds
        self.compiled = {True: "all", False: "none"}.get(compiled, compiled)
        if self.compiled not in COMPILED:
            raise ValueError(f"compiled must be one of {COMPILED} (or True/False), got {compiled!r}")
        if u_con is None:
            self.G, self.g_lo, self.g_hi = np.zeros((0, nu)), np.zeros(0), np.zeros(0)
        else:
            G, lo, hi = (np.asarray(a, float) for a in u_con)
            if G.ndim != 2 or G.shape[1] != nu or lo.shape != (len(G),) or hi.shape != (len(G),):
                raise ValueError(f"u_con must be (G (m, {nu}), lo (m,), hi (m,)), got {G.shape}, {lo.shape}, {hi.shape}")
            keep = np.isfinite(lo) | np.isfinite(hi)
            self.G, self.g_lo, self.g_hi = G[keep], lo[keep], hi[keep]
        if x_bounds is None:
            x_lo, x_hi = np.full(nx, -np.inf), np.full(nx, np.inf)
        else:
            x_lo, x_hi = (np.asarray(a, float).copy() for a in x_bounds)
            if x_lo.shape != (nx,) or x_hi.shape != (nx,):
                raise ValueError(f"x_bounds must be two vectors of {nx} entries, got {x_lo.shape}, {x_hi.shape}")
        self.x_lo, self.x_hi = x_lo, x_hi
        self.ib = np.flatnonzero(np.isfinite(x_lo) | np.isfinite(x_hi))
        soft_mask = np.broadcast_to(np.asarray(soft, bool), (nx,))
        self.i_soft = np.array([i for i in self.ib if soft_mask[i]], dtype=int)
        self.i_hard = np.array([i for i in self.ib if not soft_mask[i]], dtype=int)
        self.ns = len(self.i_soft)
        if path is not None and not isinstance(path, PathConstraint):
            path = PathConstraint(*path)
        if path is not None and (path.nx, path.nu) != (nx, nu):
            raise ValueError(f"path: h takes (x ({path.nx}), u ({path.nu})); the model has nx = {nx}, nu = {nu}")
        self.path = path
        self.nh = 0 if path is None else path.nh
        self.codegen: list[codegen.Build] = []
        self._fns: dict[str, ca.Function] = {}
        self._build()

    # ------------------------------------------------------------------ stage functions
    def _library(self, what: str) -> dict[str, ca.Function]:
        """The stage functions, compiled (or the VM's where no compiler works):
        "jac": the map ``F`` with first derivatives (``F_jac``, and ``jac_F``/``adj1_F`` for
        CasADi's AD); "hess": the map with first and second derivatives (``F_hess``, and
        ``jac_adj1_F``), built only for the methods that use an exact Hessian. In either,
        ``F`` is the external that carries the library's derivatives."""
        if what in self._fns:
            return self._fns[what]
        m, h = self.model, self.path
        name, h_name = f"F_{m.key}", f"h_{h.key}" if h else ""
        if what == "jac":
            fns = [*_ad_functions(m, name, False), m.F_jac]
            fns += [*_ad_functions(h, h_name, False), h.h_jac] if h else []
        elif what == "hess":
            fns = [*_ad_functions(m, name, True), m.hessian()]
            fns += [*_ad_functions(h, h_name, True), h.hessian()] if h else []
        else:  # pragma: no cover - internal
            raise ValueError(what)
        if self.compiled == "all" or (self.compiled == "first-order" and what == "jac"):
            fns, build = codegen.compile_functions(f"ocp_{what}_{m.key}" + (f"_h{h.key}" if h else ""), fns)
            self.codegen.append(build)
        out = {f.name(): f for f in fns}
        out["F"] = out[name]
        if h:
            out["h"] = out[h_name]
        self._fns[what] = out
        return out

    @property
    def F(self) -> ca.Function:
        """The discrete map as evaluated (compiled where possible), with first derivatives."""
        return self._library("jac")["F"]

    # ------------------------------------------------------------------ transcription
    def _build(self) -> None:
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        copy = ns > 0  # a copy stage after x_N, so that the terminal stage has no controls
        sw, off = [], 0
        for k in range(N + 1 + copy):
            ix = np.arange(off, off + nx); off += nx
            iu = np.arange(off, off + nu) if k < N else _EMPTY; off += len(iu)
            is_ = np.arange(off, off + ns) if 1 <= k <= N else _EMPTY; off += len(is_)
            sw.append((ix, iu, is_))
        self.n_w = off
        self.n_p = nx + (N + 1) * nx + N * nu
        w, p = ca.MX.sym("w", self.n_w), ca.MX.sym("p", self.n_p)
        Xn = ca.MX.sym("Xn", nx, N)  # F(x_k, u_k), k < N: with Hn the only nonlinear part of g
        Hn = ca.MX.sym("Hn", self.nh, N)  # h(x_k, u_k), k < N
        x0 = p[:nx]
        Xr = ca.reshape(p[nx:nx + (N + 1) * nx], nx, N + 1)
        Ur = ca.reshape(p[nx + (N + 1) * nx:], nu, N)
        X = [w[ix] for ix, _, _ in sw]
        U = [w[iu] for _, iu, _ in sw[:N]]
        S = [w[is_] for _, _, is_ in sw]
        f = 0
        for k in range(N):
            dx, du = X[k] - Xr[:, k], U[k] - Ur[:, k]
            f += 0.5 * (ca.bilin(ca.DM(self.Q), dx, dx) + ca.bilin(ca.DM(self.R), du, du))
        dx = X[N] - Xr[:, N]
        f += 0.5 * ca.bilin(ca.DM(self.Qf), dx, dx)
        for k in range(1, N + 1):
            if ns:
                f += self.rho * ca.sum1(S[k]) + 0.5 * self.rho_quad * ca.sumsqr(S[k])
        g, lbg, ubg, eq, stages, row = [], [], [], [], [], 0

        def add(expr, lo, hi, equality):
            nonlocal row
            n = expr.size1()
            g.append(expr); lbg.append(np.broadcast_to(lo, (n,))); ubg.append(np.broadcast_to(hi, (n,)))
            eq.extend([equality] * n)
            rows = np.arange(row, row + n); row += n
            return rows

        G = ca.DM(self.G)
        up = np.flatnonzero(np.isfinite(self.x_hi[self.i_soft]))
        dn = np.flatnonzero(np.isfinite(self.x_lo[self.i_soft]))
        for k in range(N + 1 + copy):
            ix, iu, is_ = sw[k]
            if k < N:
                gap = add(X[k + 1] - Xn[:, k], 0.0, 0.0, True)
            elif k == N and copy:
                gap = add(X[N + 1] - X[N], 0.0, 0.0, True)
            else:
                gap = _EMPTY
            r_x0 = add(X[0] - x0, 0.0, 0.0, True) if k == 0 else _EMPTY
            r_ug = add(ca.mtimes(G, U[k]), self.g_lo, self.g_hi, False) if (k < N and len(self.G)) else _EMPTY
            r_h = add(Hn[:, k], self.path.lo, self.path.hi, False) if (k < N and self.nh) else _EMPTY
            xb = []
            if 1 <= k <= N:
                if len(self.i_hard) and self.hard_bounds == "rows":
                    xb.append(add(X[k][self.i_hard.tolist()], self.x_lo[self.i_hard], self.x_hi[self.i_hard], False))
                if ns and len(up):
                    xb.append(add(X[k][self.i_soft[up].tolist()] - S[k][up.tolist()], -np.inf,
                                  self.x_hi[self.i_soft[up]], False))
                if ns and len(dn):
                    xb.append(add(X[k][self.i_soft[dn].tolist()] + S[k][dn.tolist()],
                                  self.x_lo[self.i_soft[dn]], np.inf, False))
            stages.append(_Stage(ix, iu, is_, gap, r_x0, r_ug, r_h, np.concatenate(xb) if xb else _EMPTY))
        self.stages, self.n_g = stages, row
        self.copy_stage = copy
        self.w_sym, self.p_sym = w, p
        self.f_expr = f
        self.lbg = np.concatenate(lbg).astype(float)
        self.ubg = np.concatenate(ubg).astype(float)
        self.equality = list(eq)
        self.lbx, self.ubx = np.full(self.n_w, -np.inf), np.full(self.n_w, np.inf)
        for st in stages:
            self.lbx[st.s] = 0.0
        if len(self.i_hard) and self.hard_bounds == "box":
            for st in stages[1:N + 1]:
                self.lbx[st.x[self.i_hard]] = self.x_lo[self.i_hard]
                self.ubx[st.x[self.i_hard]] = self.x_hi[self.i_hard]
        self._g_of = ca.Function("g_of", [w, p, Xn, Hn], [ca.vertcat(*g)])  # linear in (w, p, Xn, Hn)
        self.idx_x = np.stack([st.x for st in stages[:N + 1]])
        self.idx_u = np.stack([st.u for st in stages[:N]])
        self.idx_s = np.stack([st.s for st in stages[1:N + 1]]) if ns else np.zeros((N, 0), int)
        self.idx_copy = stages[N + 1].x if copy else _EMPTY
        self.Xw = ca.horzcat(*X[:N])
        self.Uw = ca.horzcat(*U)
        self.H_gn = self._cost_hessian()
        self._cost = ca.Function("cost", [w, p], [f])
        self._grad_f = ca.Function("grad_f", [w, p], [f, ca.gradient(f, w)])

    # ------------------------------------------------------------------ NLP functions
    def g_expr(self, F: ca.Function | None = None) -> ca.MX:
        """g(w, p) with the gaps from ``F`` (default: the compiled map), one mapped call."""
        F = F or self.F
        return self._g_of(self.w_sym, self.p_sym, F.map(self.N)(self.Xw, self.Uw), self._h_values())

    def _h_values(self, per_stage: bool = False) -> ca.MX:
        """h(x_k, u_k) of stages k < N as an (nh, N) MX: one mapped call of the compiled h,
        or (``per_stage``, for fatrop's structure detection) N calls of the SX function."""
        if not self.nh:
            return ca.MX(0, self.N)
        if per_stage:
            return ca.horzcat(*[self.path.h(self.Xw[:, k], self.Uw[:, k]) for k in range(self.N)])
        return self._library("jac")["h"].map(self.N)(self.Xw, self.Uw)

    @property
    def nlp(self) -> dict:
        """``{"x", "p", "f", "g"}`` for ``casadi.nlpsol``, F compiled without derivatives:
        for the solvers given ``jac_g``/``jac_fg`` and ``hess_lag`` (IPOPT, sqpmethod)."""
        return {"x": self.w_sym, "p": self.p_sym, "f": self.f_expr, "g": self.g_expr()}

    def nlp_ad(self) -> dict:
        """The same NLP with F an external that carries its compiled Jacobian and Hessian
        (``jac_F``, ``adj1_F``, ``jac_adj1_F``), for solvers that derive everything by
        CasADi's AD (fatrop): N separate calls, so that its structure detection sees
        stage-wise dependencies."""
        if "nlp_ad" not in self._fns:
            F = self._library("hess")["F"]
            gaps = ca.horzcat(*[F(self.Xw[:, k], self.Uw[:, k]) for k in range(self.N)])
            self._fns["nlp_ad"] = {"g": self._g_of(self.w_sym, self.p_sym, gaps, self._h_values(per_stage=True))}
        return {"x": self.w_sym, "p": self.p_sym, "f": self.f_expr, "g": self._fns["nlp_ad"]["g"]}

    def hpipm_structure(self) -> dict:
        """The stage sizes CasADi's HPIPM interface needs (``N``, ``nx``, ``nu``, ``ng``)."""
        return {"N": len(self.stages) - 1, "nx": [len(st.x) for st in self.stages],
                "nu": [len(st.u) + len(st.s) for st in self.stages],
                "ng": [len(st.x0) + len(st.ug) + len(st.h) + len(st.xb) for st in self.stages]}

    # ------------------------------------------------------------------ parameters
    def params(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> np.ndarray:
        """p from the initial state (nx,), reference states (N+1, nx) and inputs (N, nu)."""
        N, nx, nu = self.N, self.nx, self.nu
        x0, X_ref, U_ref = (np.asarray(a, float) for a in (x0, X_ref, U_ref))
        if x0.shape != (nx,) or X_ref.shape != (N + 1, nx) or U_ref.shape != (N, nu):
            raise ValueError(f"params: x0 ({nx},), X_ref ({N + 1}, {nx}), U_ref ({N}, {nu}) expected, "
                             f"got {x0.shape}, {X_ref.shape}, {U_ref.shape}")
        return np.concatenate([x0, X_ref.ravel(), U_ref.ravel()])

    def problem(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray) -> OCPProblem:
        """The instance to solve for these parameter values."""
        return OCPProblem(self, self.params(x0, X_ref, U_ref))

    # ------------------------------------------------------------------ (un)packing
    def pack(self, X: np.ndarray, U: np.ndarray, S: np.ndarray | None = None) -> np.ndarray:
        """w from states X (N+1, nx), inputs U (N, nu) and slacks S (N, ns) of stages 1..N
        (zero if None); the copy stage, if any, repeats x_N."""
        w = np.zeros(self.n_w)
        w[self.idx_x] = X
        w[self.idx_u] = U
        if self.ns and S is not None:
            w[self.idx_s] = S
        if self.copy_stage:
            w[self.idx_copy] = w[self.idx_x[-1]]
        return w

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X (N+1, nx), U (N, nu), S (N, ns) slacks of stages 1..N)."""
        w = np.asarray(w, float).ravel()
        return w[self.idx_x], w[self.idx_u], w[self.idx_s]

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (N+1, nx) from x0 under the inputs U (N, nu), open loop."""
        X = np.empty((self.N + 1, self.nx))
        X[0] = x0
        F = self.F
        for k in range(self.N):
            X[k + 1] = np.asarray(F(X[k], U[k])).ravel()
        return X

    def initial_guess(self, x0: np.ndarray, X_ref: np.ndarray, U_ref: np.ndarray, mode: str = "rollout"
                      ) -> np.ndarray:
        """A cold start: "rollout" (states rolled out from x0 under the reference inputs: no
        shooting gaps) or "reference" (the reference states, x_0 the initial state); a
        rollout that diverges falls back to the reference. The slacks are the states'
        bound violations (the soft rows feasible)."""
        if mode not in ("rollout", "reference"):
            raise ValueError(f"initial guess mode must be 'rollout' or 'reference', got {mode!r}")
        U = np.asarray(U_ref, float)
        if mode == "rollout":
            X = self.rollout(x0, U)
            if np.all(np.isfinite(X)):
                return self.pack(X, U, self._violations(X))
        X = np.array(X_ref, float)
        X[0] = x0
        return self.pack(X, np.asarray(U_ref, float), self._violations(X))

    def _violations(self, X: np.ndarray) -> np.ndarray:
        """The slacks that make the soft rows of states X feasible (0 inside the bounds)."""
        Xs = X[1:, self.i_soft]
        return np.maximum(0.0, np.maximum(Xs - self.x_hi[self.i_soft], self.x_lo[self.i_soft] - Xs))

    def _shift_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(dst, src): where :meth:`shift` moves each row multiplier, one gather for all
        stages. Stage k's rows take stage k+1's, group by group where the sizes match;
        stage N-1's path rows take stage N's where they match; x_0's row takes the old gap_0
        multiplier (the costate of the old x_1, the new x_0). A loop of 200 per-stage copies
        made the shift 0.11-0.22 ms at N = 50; with the gather it takes 31-33 us (benchmark
        group nmpc-step-parts/two)."""
        N, st = self.N, self.stages
        pairs = [(getattr(st[k], g), getattr(st[k + 1], g)) for k in range(N - 1) for g in ("gap", "ug", "h", "xb")]
        pairs += [(getattr(st[N - 1], g), getattr(st[N], g)) for g in ("ug", "h", "xb")]
        pairs.append((st[0].x0, st[0].gap))
        pairs = [(d, s) for d, s in pairs if len(d) and len(s) == len(d)]
        return (np.concatenate([d for d, _ in pairs]).astype(int), np.concatenate([s for _, s in pairs]).astype(int))

    def shift(self, w: np.ndarray, lam_g: np.ndarray | None = None, lam_x: np.ndarray | None = None
              ) -> np.ndarray | tuple[np.ndarray, ...]:
        """A solution shifted one stage forward for the next solve: stage k takes stage k+1's
        values, the last input repeats, x_N is propagated by F; the multipliers of each row
        group move with their stage. Returns w alone, or (w, lam_g[, lam_x]) for the
        multipliers given."""
        N = self.N
        X, U, S = self.unpack(w)
        if "shift" not in self._fns:
            self._fns["shift"] = {"F": BufferedCall(self.F), "rows": self._shift_rows()}
        shift = self._fns["shift"]
        Xs = np.vstack([X[1:], shift["F"](X[N], U[N - 1])[0].reshape(1, -1)])
        Us = np.vstack([U[1:], U[-1:]])
        Ss = np.vstack([S[1:], S[-1:]]) if self.ns else None
        out = [self.pack(Xs, Us, Ss)]
        if lam_g is not None:
            lam_g = np.asarray(lam_g, float).ravel()
            lg = lam_g.copy()  # rows without a successor keep their own multipliers
            dst, src = shift["rows"]
            lg[dst] = lam_g[src]
            out.append(lg)
        if lam_x is not None:
            lam_x = np.asarray(lam_x, float).ravel()
            Lx, Lu, Ls = self.unpack(lam_x)
            lx = self.pack(np.vstack([Lx[1:], Lx[-1:]]), np.vstack([Lu[1:], Lu[-1:]]),
                           np.vstack([Ls[1:], Ls[-1:]]) if self.ns else None)
            lx[self.idx_copy] = 0.0  # the copy stage has no bounds
            out.append(lx)
        return out[0] if len(out) == 1 else tuple(out)
