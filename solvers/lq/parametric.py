"""The parametric QP :class:`ParametricQP`: an LQ problem's QP (sparse or condensed form)
built once, with cheap per-call vectors and in-place matrix updates (docs/lq.md).

This module does not import :mod:`.data` (``LQData.compile`` imports this one): the
``LQData`` it takes is checked by its attributes, and ``LQData`` in annotations is
:class:`solvers.lq.data.LQData`.
"""
from __future__ import annotations

import numpy as np
import qpsolvers

from .assembly import _SoftLayout, _param, _param_q
from .condensed import _CondensedForm
from .sparse import _SparseForm
from .validation import _check_finite, _check_sym_psd, _float_array, _stages


#: what :class:`ParametricQP` reads of an LQData besides its arrays (a duck-typed check)
_LQ_DATA_API = ("N", "A", "B", "Q", "R", "x0", "cost", "min_slacks", "_check_traj", "_with")


def _is_lq_data(obj) -> bool:
    """True if ``obj`` looks like a :class:`solvers.lq.data.LQData` (see the module docstring)."""
    return all(hasattr(obj, a) for a in _LQ_DATA_API)


# --------------------------------------------------------------------------------------
# the parametric QP
# --------------------------------------------------------------------------------------
class ParametricQP(_SparseForm, _CondensedForm):
    """The LQ problem as a :class:`qpsolvers.Problem` whose matrices are built once.

    ``problem(x0=, q=, r=, c=, x_ref=, u_ref=)`` returns a new ``qpsolvers.Problem`` per
    call holding the SAME ``P``, ``A`` and ``G`` matrix objects every time; only the
    vectors (``q``, ``b``, ``h``) are recomputed, through precomputed affine maps (a few
    mat-vecs). Unchanged vectors (``lb``, ``ub``, and ``q`` when neither q/r/x_ref/u_ref is
    given) are cached arrays shared between calls: backends must not modify them.

    Parameters not passed take the values stored in ``self.lq`` (not those of the previous
    call). ``unpack`` remembers the ``x0`` and ``c`` of the last ``problem()`` call.

    ``update_matrices`` changes A_k, B_k, Q_k, R_k, C_k, D_k (and the stored c, q, r) in
    place. With ``dense_blocks=False`` (default) the sparse pattern is the union over k of
    the nonzeros of each given matrix (smallest KKT systems); new values must stay inside
    it (else ValueError). With ``dense_blocks=True`` every entry of every block is stored
    (explicit zeros) so any values may change (use it for linear time-varying MPC).
    What may never change: N, nx, nu, nc, blocks, which bounds are finite, soft masks,
    rho/rho_quad (build a new ParametricQP for those).

    With soft constraints and ``rho_quad = 0`` the slack block of P is zero (P is only
    PSD): solvers that need P > 0 (quadprog; ecos through qpsolvers) then refuse the
    problem; use ``rho_quad > 0`` for them.

    Attributes: ``form``, ``lq``, ``n_vars``, ``n_eq``, ``n_ineq`` (rows of G), ``n_slack``,
    ``P``, ``A`` (equality matrix or None), ``G`` (or None), ``u_index`` (n_blocks, nu)
    positions of the (block) inputs in z, ``x_index`` (N, nx) positions of x_1..x_N (sparse
    form only, else None), ``slack_index``, ``g_blocks`` (sparse form: the row counts of
    G's three stage-major blocks: C/D rows, soft upper state rows, soft lower state rows),
    ``g_stage`` (sparse form: for each G row the stage k of the (x_k, u_k) it constrains, for
    a soft state row on x_{k+1} the k whose dynamics define x_{k+1}) and ``g_state_row``
    (which G rows are soft state rows).
    """

    def __init__(self, lq: "LQData", form: str = "sparse", *, dense_blocks: bool = False) -> None:
        if not _is_lq_data(lq):
            raise ValueError(f"lq: expected an LQData, got {type(lq).__name__}")
        if form not in ("sparse", "condensed"):
            raise ValueError(f"form: expected 'sparse' or 'condensed', got {form!r}")
        self.form = form
        self.lq = lq
        self.dense_blocks = bool(dense_blocks)
        #: counts in-place writes into the QP's matrices (update_matrices): the same objects
        #: with the same revision hold the same values
        self.revision = 0
        N, nx, nu = lq.N, lq.nx, lq.nu
        blocks = lq.blocks or (1,) * N
        self.n_blocks = len(blocks)
        self.block_starts = np.cumsum((0,) + tuple(blocks[:-1]))
        self.block_of_stage = np.repeat(np.arange(self.n_blocks), blocks)
        self._is_start = np.zeros(N, dtype=bool)
        self._is_start[self.block_starts] = True
        self._soft = _SoftLayout(lq)
        self.n_slack = self._soft.ns
        nb = self.n_blocks
        if form == "sparse":
            nz = nb * nu + N * nx
            self.u_index = np.empty((nb, nu), dtype=np.int64)
            self.x_index = np.empty((N, nx), dtype=np.int64)
            p = 0
            for k in range(N):
                if self._is_start[k]:
                    self.u_index[self.block_of_stage[k]] = np.arange(p, p + nu)
                    p += nu
                self.x_index[k] = np.arange(p, p + nx)
                p += nx
        else:
            nz = nb * nu
            self.u_index = np.arange(nb * nu).reshape(nb, nu)
            self.x_index = None
        self.slack_index = np.arange(nz, nz + self.n_slack)
        self.n_vars = nz + self.n_slack
        self._last_x0 = lq.x0
        self._last_c = lq.c
        if form == "sparse":
            self._build_sparse()
        else:
            self._build_condensed(first=True)

    # ---------------------------------------------------------------- helpers
    def _block_sum(self, a: np.ndarray) -> np.ndarray:
        """Sum a per-stage (N, ...) array over each move block -> (n_blocks, ...)."""
        if self.n_blocks == self.lq.N:
            return a
        return np.add.reduceat(a, self.block_starts, axis=0)

    def _blocked_bounds(self):
        lq, nb, nu = self.lq, self.n_blocks, self.lq.nu
        lo = np.full((nb, nu), -np.inf)
        hi = np.full((nb, nu), np.inf)
        if lq.u_lb is not None:
            np.maximum.at(lo, self.block_of_stage, lq.u_lb)
        if lq.u_ub is not None:
            np.minimum.at(hi, self.block_of_stage, lq.u_ub)
        return lo, hi

    def _pattern(self, name: str, arr: np.ndarray, skip_first: bool = False) -> np.ndarray:
        """Union pattern over stages (over k >= 1 if skip_first) of a stacked matrix."""
        if self.dense_blocks:
            return np.ones(arr.shape[1:], dtype=bool)
        sub = arr[1:] if skip_first else arr
        if sub.shape[0] == 0:
            return np.zeros(arr.shape[1:], dtype=bool)
        return np.any(sub != 0, axis=0)

    def _arrays(self, lq: "LQData") -> dict:
        return {"A": lq.A, "B": lq.B, "Q": lq.Q, "R": lq.R, "C": lq.C, "D": lq.D}


    # ---------------------------------------------------------------- parameters
    def _resolve(self, x0, q, r, c, x_ref, u_ref):
        lq = self.lq
        if x_ref is not None:
            if q is not None:
                raise ValueError("x_ref: give either q or x_ref, not both")
            xr = _param("x_ref", x_ref, (lq.nx,), lq.N + 1)
            q = -np.matmul(lq.Q, xr[..., None])[..., 0]  # (einsum is 2x slower here)
        elif q is not None:
            q = _param_q(lq, q)
        if u_ref is not None:
            if r is not None:
                raise ValueError("u_ref: give either r or u_ref, not both")
            ur = _param("u_ref", u_ref, (lq.nu,), lq.N)
            r = -np.matmul(lq.R, ur[..., None])[..., 0]
        elif r is not None:
            r = _param("r", r, (lq.nu,), lq.N)
        if x0 is None:
            x0 = lq.x0
        else:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (lq.nx,):
                raise ValueError(f"x0: expected shape ({lq.nx},), got {x0.shape}")
        if c is not None:
            c = _param("c", c, (lq.nx,), lq.N)
        return x0, q, r, c

    def problem(self, x0: np.ndarray | None = None, q: np.ndarray | None = None, r: np.ndarray | None = None,
                c: np.ndarray | None = None, x_ref: np.ndarray | None = None,
                u_ref: np.ndarray | None = None) -> qpsolvers.Problem:
        """The QP for these parameter values (None: the value stored in ``self.lq``).

        ``x0`` (nx,); ``q`` (N+1, nx) / (N, nx) / (nx,); ``r`` (N, nu) / (nu,);
        ``c`` (N, nx) / (nx,); ``x_ref`` (N+1, nx) / (nx,) replaces q by ``-Q_k x_ref_k``;
        ``u_ref`` (N, nu) / (nu,) replaces r by ``-R_k u_ref_k``.
        """
        return self._problem(*self._resolve(x0, q, r, c, x_ref, u_ref))

    def problem_at(self, lq: "LQData") -> qpsolvers.Problem:
        """``problem`` at an LQData's own parameter values (x0, q, r, c of this QP's layout,
        normalised when ``lq`` was built), without validating them again: a session's judge
        of every step."""
        return self._problem(lq.x0, lq.q, lq.r, lq.c)

    def _problem(self, x0: np.ndarray, q: np.ndarray | None, r: np.ndarray | None,
                 c: np.ndarray | None) -> qpsolvers.Problem:
        lq = self.lq
        self._last_x0 = x0
        self._last_c = lq.c if c is None else c
        if self.form == "sparse":
            if q is None and r is None:
                qv = self._qvec
            else:
                qv = self._sparse_q(lq.q if q is None else q, lq.r if r is None else r)
            b = (lq.c if c is None else c).ravel().copy()
            b[: lq.nx] += self._A0 @ x0
            h = self._h_base
            if self._C0 is not None:
                h = h.copy()
                h[self._h0_rows] -= self._C0 @ x0
            return qpsolvers.Problem(self.P, qv, self.G, h, self.A, b, self._lb, self._ub)
        # condensed
        if c is None:
            sc, hb = self._sc, self._hbase
        else:
            sc = self._free_traj(c)
            hb = self._cond_h_base(sc)
        if q is None and r is None and c is None:
            qb = self._qbase
        else:
            qb = self._cond_q_base(lq.q if q is None else q, lq.r if r is None else r, sc)
        qv = qb + self._Fx0_full @ x0
        h = None if hb is None else hb - self._Hx0 @ x0
        return qpsolvers.Problem(self.P, qv, self.G, h, None, None, self._lb, self._ub)

    def objective_offset(self, x0: np.ndarray | None = None, q: np.ndarray | None = None,
                         r: np.ndarray | None = None, c: np.ndarray | None = None,
                         x_ref: np.ndarray | None = None, u_ref: np.ndarray | None = None) -> float:
        """Constant with ``lq.cost(X, U) == 1/2 z'Pz + q'z + offset`` for the same parameters.

        With x_ref / u_ref the tracking constant is recomputed from the given references
        (the stored ``lq.x_ref`` / ``lq.u_ref`` for the one not given; None counts as zero),
        otherwise ``lq.const`` is used.
        """
        x0, qq, rr, cc = self._resolve(x0, q, r, c, x_ref, u_ref)
        lq = self.lq
        if x_ref is None and u_ref is None:
            return self._offset(lq.const, x0, qq, cc)
        xr = x_ref if x_ref is not None else lq.x_ref
        ur = u_ref if u_ref is not None else lq.u_ref
        const = 0.0
        if xr is not None:
            xr = _param("x_ref", xr, (lq.nx,), lq.N + 1)
            const += 0.5 * float(np.einsum("ki,kij,kj->", xr, lq.Q, xr))
        if ur is not None:
            ur = _param("u_ref", ur, (lq.nu,), lq.N)
            const += 0.5 * float(np.einsum("ki,kij,kj->", ur, lq.R, ur))
        return self._offset(const, x0, qq, cc)

    def offset_at(self, lq: "LQData") -> float:
        """``objective_offset`` at an LQData's own parameter values, as :meth:`problem_at`."""
        return self._offset(lq.const, lq.x0, lq.q, lq.c)

    def _offset(self, const: float, x0: np.ndarray, qq: np.ndarray | None, cc: np.ndarray | None) -> float:
        lq = self.lq
        q_ = lq.q if qq is None else qq
        off = const + 0.5 * x0 @ lq.Q[0] @ x0 + q_[0] @ x0
        if self.form == "condensed":
            sc = self._free_traj(lq.c if cc is None else cc)
            s = sc + np.einsum("kij,j->ki", self._Phi, x0)
            off += 0.5 * float(np.einsum("ki,kij,kj->", s[1:], lq.Q[1:], s[1:]))
            off += float(np.einsum("ki,ki->", q_[1:], s[1:]))
        return float(off)

    # ---------------------------------------------------------------- matrices
    def update_matrices(self, A: np.ndarray | None = None, B: np.ndarray | None = None, Q: np.ndarray | None = None,
                        R: np.ndarray | None = None, C: np.ndarray | None = None, D: np.ndarray | None = None, *,
                        c: np.ndarray | None = None, q: np.ndarray | None = None, r: np.ndarray | None = None,
                        d: np.ndarray | None = None, x0: np.ndarray | None = None) -> None:
        """Replace stage matrices (and the stored c, q, r, x0 and the rows' bounds d)
        keeping the matrix objects.

        Shapes as in :class:`LQData` (time-invariant or stacked). ``self.lq`` is replaced
        by an updated copy (the caller's LQData is never modified). Sparse form: the values
        are written into the existing ``P.data``/``A.data``/``G.data`` (same pattern); new
        nonzeros outside the stored pattern raise ValueError (compile with
        ``dense_blocks=True`` to allow any values). Condensed form: Phi, Gamma, P, G are
        recomputed and written into the existing arrays. ``d`` must keep its pattern of
        finite entries (which rows exist); its values may change (a relinearised row). New C
        and D must keep the declared twins (``LQData.cd_twins``) negations of each other: not
        checked here, but by the backends that rely on them.
        """
        lq = self.lq
        N, nx, nu, nc = lq.N, lq.nx, lq.nu, lq.nc
        new: dict[str, np.ndarray] = {}
        if any(M is not None for M in (A, B, Q, R, C, D)):
            self.revision += 1
        if x0 is not None:
            x0a = _float_array("x0", x0)
            if x0a.shape != (nx,):
                raise ValueError(f"x0: expected shape ({nx},), got {x0a.shape}")
            _check_finite("x0", x0a)
            new["x0"] = x0a
        if d is not None:
            if lq.d is None:
                raise ValueError("d: the problem was compiled without general rows (C, D, d)")
            da = _stages("d", d, (nc,), N, allow_inf=True)
            if not np.array_equal(np.isfinite(da), np.isfinite(lq.d)):
                raise ValueError("d: which entries are finite (which rows exist) may not change; "
                                 "compile a new ParametricQP for another row set")
            new["d"] = da
        if A is not None:
            new["A"] = _stages("A", A, (nx, nx), N)
        if B is not None:
            new["B"] = _stages("B", B, (nx, nu), N)
        if Q is not None:
            Qa = _float_array("Q", Q)
            if Qa.shape == (nx, nx):
                Qa = np.broadcast_to(Qa, (N + 1, nx, nx))
            elif Qa.shape == (N, nx, nx):
                Qa = np.concatenate([Qa, lq.Q[N:]])
            Qa = _stages("Q", Qa, (nx, nx), N + 1)
            new["Q"] = _check_sym_psd("Q", Qa)
        if R is not None:
            new["R"] = _check_sym_psd("R", _stages("R", R, (nu, nu), N))
        if C is not None or D is not None:
            if lq.d is None:
                raise ValueError("C: the problem was compiled without general rows (C, D, d)")
            if C is not None:
                new["C"] = _stages("C", C, (nc, nx), N)
            if D is not None:
                new["D"] = _stages("D", D, (nc, nu), N)
        if c is not None:
            new["c"] = _stages("c", c, (nx,), N)
        if q is not None:
            qa = _float_array("q", q)
            if qa.shape == (N, nx):
                qa = np.concatenate([qa, np.zeros((1, nx))])
            new["q"] = _stages("q", qa, (nx,), N + 1)
        if r is not None:
            new["r"] = _stages("r", r, (nu,), N)
        if not new:
            return
        if self.form == "sparse":
            for name, (pat, k0) in self._patterns.items():
                if name in new:
                    outside = new[name][k0:][:, ~pat]
                    if np.any(outside != 0):
                        raise ValueError(
                            f"{name}: new nonzeros outside the compiled sparsity pattern; "
                            "compile with dense_blocks=True to allow any values"
                        )
        self.lq = lq._with(**new)
        if self.form == "sparse":
            arrays = self._arrays(self.lq)
            changed = set(new)
            for asm, M in ((self._Pa, self.P), (self._Aa, self.A), (self._Ga, self.G)):
                if asm is not None and asm.sources() & changed:
                    asm.refresh(M, arrays)
            if "d" in new:  # a new array: problems handed out before keep their h
                n_cd = self.g_blocks[0]
                self._h_base = np.concatenate([new["d"][np.isfinite(new["d"])], self._h_base[n_cd:]])
            self._refresh_sparse_vectors()
        elif set(new) - {"x0"}:
            self._build_condensed(first=False)
        self._last_x0, self._last_c = self.lq.x0, self.lq.c

    #: LQData fields :meth:`update_from` may take new values of (the rest is the layout)
    VALUES = ("A", "B", "Q", "R", "C", "D", "c", "q", "r", "d", "x0")

    def update_from(self, lq: "LQData") -> bool:
        """Take every value of ``lq`` that differs from ``self.lq`` (:attr:`VALUES`) if it has
        the same layout (sizes, bounds, soft masks and weights, move blocks, finite
        pattern of d) and its matrices fit the compiled pattern; False (nothing changed)
        otherwise. How a time-varying sequence of LQ problems reuses one compiled form."""
        old = self.lq
        if not old.same_layout(lq):
            return False
        changed = {name: getattr(lq, name) for name in self.VALUES
                   if getattr(lq, name) is not getattr(old, name)
                   and not np.array_equal(getattr(lq, name), getattr(old, name))}
        try:
            self.update_matrices(**changed)
        except ValueError:  # outside the compiled pattern
            self.lq = old
            return False
        self.lq = self.lq._with(const=lq.const, x_ref=lq.x_ref, u_ref=lq.u_ref)
        return True

    # ---------------------------------------------------------------- z <-> (X, U)
    def unpack(self, z: np.ndarray, x0: np.ndarray | None = None, c: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """X (N+1, nx) including x0, U (N, nu) (block inputs expanded) from a QP solution.

        ``x0`` and ``c`` default to those of the last ``problem()`` call (they are needed
        to rebuild X in the condensed form and to fill X[0]).
        """
        lq = self.lq
        z = np.asarray(z, dtype=float)
        if z.shape != (self.n_vars,):
            raise ValueError(f"z: expected shape ({self.n_vars},), got {z.shape}")
        x0 = self._last_x0 if x0 is None else np.asarray(x0, dtype=float)
        V = z[self.u_index]
        U = V[self.block_of_stage]
        X = np.empty((lq.N + 1, lq.nx))
        X[0] = x0
        if self.form == "sparse":
            X[1:] = z[self.x_index]
        else:
            cc = self._last_c if c is None else _param("c", c, (lq.nx,), lq.N)
            sc = self._sc if cc is lq.c else self._free_traj(cc)
            X[1:] = sc[1:] + np.einsum("kij,j->ki", self._Phi[1:], x0) + self._Gv[1:] @ V.ravel()
        return X, U

    def slacks(self, z: np.ndarray) -> np.ndarray:
        """The slack part of z (empty if the problem has no soft constraints)."""
        return np.asarray(z, dtype=float)[self.slack_index]

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """z from a trajectory (inverse of unpack): inputs at block starts, states (sparse
        form), smallest feasible slacks. For warm starts and for the riccati backend."""
        X, U = self.lq._check_traj(X, U)
        z = np.zeros(self.n_vars)
        z[self.u_index] = U[self.block_starts]
        if self.form == "sparse":
            z[self.x_index] = X[1:]
        if self.n_slack:
            z[self.slack_index] = self._soft.pack(*self.lq.min_slacks(X, U))
        return z

    def costates(self, y: np.ndarray) -> np.ndarray:
        """Costates lambda_{1..N} (N, nx) from the sparse form's equality multipliers y."""
        if self.form != "sparse":
            raise ValueError("form: costates exist only for the sparse form's dynamics rows")
        return -np.asarray(y, dtype=float).reshape(self.lq.N, self.lq.nx)

    def pack_duals(self, lam: np.ndarray) -> np.ndarray:
        """Equality multipliers y (qpsolvers' sign) of the sparse form from costates."""
        if self.form != "sparse":
            raise ValueError("form: the condensed form has no equality constraints")
        lam = np.asarray(lam, dtype=float)
        if lam.shape != (self.lq.N, self.lq.nx):
            raise ValueError(f"lam: expected shape {(self.lq.N, self.lq.nx)}, got {lam.shape}")
        return -lam.ravel()

    def __repr__(self) -> str:
        return (f"ParametricQP(form={self.form!r}, n_vars={self.n_vars}, n_eq={self.n_eq}, "
                f"n_ineq={self.n_ineq}, n_slack={self.n_slack}, lq={self.lq!r})")
