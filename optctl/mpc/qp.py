r"""Sparse (non-condensed) MPC quadratic programme with fixed sparsity.

The linear MPC variants of :mod:`optctl.mpc` all solve, at every control step, the
finite-horizon problem

.. math::

    \min_{x_0..x_N,\;u_0..u_{N-1}}\;
    \tfrac12 \sum_{k=0}^{N-1}\Big[(x_k-\bar x_k)^\top Q_k (x_k-\bar x_k)
        + (u_k-\bar u_k)^\top R (u_k-\bar u_k)\Big]
    + \tfrac12 (x_N-\bar x_N)^\top P (x_N-\bar x_N)

subject to

.. math::

    x_0 = \hat x,\qquad x_{k+1} = A_k x_k + B_k u_k + c_k,\\
    \underline x \le x_k \le \overline x\ (k = 1..N),\qquad
    \underline u \le u_k \le \overline u,\\
    \underline{\Delta u}\,T_s \le u_k - u_{k-1} \le \overline{\Delta u}\,T_s,
    \quad u_{-1} = u_\text{prev},

with *states and inputs both decision variables* (the sparse, "simultaneous" form:
``z = [x_0, ..., x_N, u_0, ..., u_{N-1}]``), written for OSQP as
``min 1/2 z'Pz + q'z  s.t.  l <= A z <= u``. The sparsity pattern of ``P`` and ``A`` is
fixed at construction from the patterns of ``A_k``, ``B_k`` and ``Q_k``; each step only
overwrites their numerical values (``Px``/``Ax``) and the vectors ``q, l, u``, so the
OSQP workspace (including its KKT factorisation structure) is set up once
(Stellato et al., *OSQP: an operator splitting solver for quadratic programs*,
Math. Prog. Comp. 2020, Sec. 7 "MPC" example). The sparse form grows linearly in ``N``
(Rawlings, Mayne & Diehl, *Model Predictive Control*, 2nd ed., Sec. 8.8).

Warm starts are explicit: the caller passes the primal/dual guess (the previous plan
shifted by :meth:`MPCQP.shift`), and the ADMM step size ``rho`` is read back and
re-imposed by the caller, so a solve depends only on its arguments, never on what the
workspace did before (deterministic replays, resets and iteration counts).

Both routes go through the QP backend layer shared with the force allocator,
:mod:`optctl.allocation.backends`: the native route is an
:class:`~optctl.allocation.backends.OSQPWorkspace`; other backends (``daqp``,
``quadprog``, ``osqp`` through qpsolvers, ...) solve the same data through
:func:`~optctl.allocation.backends.solve_qp` (``"qpsolvers:<name>"``, i.e.
:func:`qpsolvers.solve_problem`) for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from optctl.allocation.backends import OSQPWorkspace, solve_qp
from optctl.exceptions import ConfigError, SolverError

__all__ = ["QPResult", "MPCQP", "DEFAULT_OSQP_SETTINGS"]

#: OSQP settings used unless overridden. ``adaptive_rho_interval`` is fixed (the
#: default 0 adapts rho on a wall-clock criterion, which makes iteration counts
#: non-deterministic); termination checked every 5 iterations (a residual check costs
#: about one iteration; counts stay deterministic, in multiples of 5).
DEFAULT_OSQP_SETTINGS: dict = {
    "verbose": False,
    "eps_abs": 1e-5,
    "eps_rel": 1e-5,
    "max_iter": 4000,
    "polishing": False,
    "adaptive_rho": True,
    "adaptive_rho_interval": 25,
    "check_termination": 5,
    "warm_starting": True,
    "scaling": 10,
}


@dataclass(frozen=True)
class QPResult:
    """Outcome of one MPC QP solve: the plan form (``z``, ``y``, objective including
    the constant of the targets) of the backend layer's
    :class:`optctl.allocation.backends.QPResult`.

    Attributes
    ----------
    z, y : numpy.ndarray
        Primal and dual solution (copies; NaN-filled when the solver gave none).
    status : str
        ``"solved"``, ``"inaccurate"``, ``"max_iter"``, ``"infeasible"`` or ``"error"``.
    iters : int
        Solver iterations (``-1`` when the backend does not report them).
    obj : float
        ``1/2 z'Pz + q'z`` at ``z``.
    rho : float
        OSQP step size after the solve (NaN for other backends).
    """

    z: np.ndarray
    y: np.ndarray
    status: str
    iters: int
    obj: float
    rho: float = float("nan")


def _pattern(M: np.ndarray | None, shape: tuple[int, int], name: str) -> np.ndarray:
    if M is None:
        return np.ones(shape, dtype=bool)
    M = np.asarray(M)
    if M.shape != shape:
        raise ConfigError(f"{name} pattern must have shape {shape}, got {M.shape}")
    return M != 0


class MPCQP:
    r"""Fixed-sparsity sparse MPC QP (see the module docstring for the problem).

    Parameters
    ----------
    nx, nu, N : int
        State and input dimensions and horizon length.
    A_pattern, B_pattern : array_like of bool, optional
        Structural non-zeros of every ``A_k`` (nx x nx) and ``B_k`` (nx x nu); entries
        outside the pattern are ignored by :meth:`set_model`. Dense by default.
    Q_pattern, R_pattern : array_like of bool, optional
        Structural non-zeros of the (symmetric) stage weights ``Q_k`` and ``R``.
        Dense by default.
    P_pattern : array_like of bool, optional
        Structural non-zeros of the terminal weight (default ``Q_pattern``).
    x_bounded : bool or array_like of bool
        Which state components get bound rows on ``x_1..x_N`` (all, none, or a mask:
        only components with a finite bound need rows).
    rate_bounded : bool
        Whether input-rate rows ``u_k - u_{k-1}`` exist.
    backend : str
        ``"osqp"`` (native OSQP with fixed-sparsity updates and explicit warm start)
        or any :data:`qpsolvers.available_solvers` name.
    settings : dict, optional
        Overrides of :data:`DEFAULT_OSQP_SETTINGS` (native OSQP) or keyword options
        for the qpsolvers backend.
    """

    def __init__(
        self,
        nx: int,
        nu: int,
        N: int,
        *,
        A_pattern=None,
        B_pattern=None,
        Q_pattern=None,
        R_pattern=None,
        P_pattern=None,
        x_bounded: bool = True,
        rate_bounded: bool = True,
        soft: np.ndarray | None = None,
        backend: str = "osqp",
        settings: dict | None = None,
    ) -> None:
        if N < 1 or nx < 1 or nu < 1:
            raise ConfigError(f"MPC QP needs N, nx, nu >= 1, got N={N}, nx={nx}, nu={nu}")
        self.nx, self.nu, self.N = int(nx), int(nu), int(N)
        self.backend = backend
        xb = np.broadcast_to(np.asarray(x_bounded, bool), (nx,))
        self.x_bounded = bool(np.any(xb))
        self.rate_bounded = bool(rate_bounded) and N > 1
        Ap = _pattern(A_pattern, (nx, nx), "A")
        Bp = _pattern(B_pattern, (nx, nu), "B")
        Qp = _pattern(Q_pattern, (nx, nx), "Q")
        Rp = _pattern(R_pattern, (nu, nu), "R")
        Qp = Qp | Qp.T | np.eye(nx, dtype=bool)
        Rp = Rp | Rp.T | np.eye(nu, dtype=bool)
        self._Ai, self._Aj = np.nonzero(Ap)
        self._Bi, self._Bj = np.nonzero(Bp)
        Qu = np.triu(Qp)
        self._Qi, self._Qj = np.nonzero(Qu)
        Pp = Qp if P_pattern is None else _pattern(P_pattern, (nx, nx), "P")
        Pp = Pp | Pp.T | np.eye(nx, dtype=bool)
        self._Pi, self._Pj = np.nonzero(np.triu(Pp))
        self._Ri, self._Rj = np.nonzero(np.triu(Rp))
        nxN = (N + 1) * nx
        self.soft = None if soft is None or not np.any(soft) else np.asarray(soft, bool).reshape(nx)
        if self.soft is not None:
            xb = xb | self.soft
            self.x_bounded = True
        self._bi = np.nonzero(xb)[0]  # state components with bound rows
        self.nb = len(self._bi)
        self.ns = 0 if self.soft is None else int(self.soft.sum())
        self.i_s = nxN + N * nu  # start of the slacks in z
        self.n = nxN + N * nu + self.ns
        self._sq = np.ones(self.ns)
        self._s_lin = np.zeros(self.ns)
        self.ix = lambda k: k * nx  # noqa: E731  start of x_k in z
        self.iu = lambda k: nxN + k * nu  # noqa: E731  start of u_k in z

        # ---- P (upper triangle), entry order: Q_0..Q_{N-1}, P_N, R_0..R_{N-1}
        rows, cols = [], []
        for k in range(N):
            rows.append(self._Qi + k * nx)
            cols.append(self._Qj + k * nx)
        rows.append(self._Pi + N * nx)
        cols.append(self._Pj + N * nx)
        for k in range(N):
            rows.append(self._Ri + nxN + k * nu)
            cols.append(self._Rj + nxN + k * nu)
        if self.ns:
            rows.append(np.arange(self.i_s, self.n))
            cols.append(np.arange(self.i_s, self.n))
        self._P_csc, self._P_perm = self._csc(np.concatenate(rows), np.concatenate(cols), (self.n, self.n))

        # ---- A, row blocks: dynamics (N+1)nx | x bounds N nx | u bounds N nu | rate (N-1) nu
        rows, cols, vals = [], [], []
        self._Aslot: dict[str, np.ndarray] = {}
        cursor = 0

        def add(r, c, v, key=None):
            nonlocal cursor
            r = np.asarray(r).ravel()
            rows.append(r)
            cols.append(np.asarray(c).ravel())
            vals.append(np.broadcast_to(np.asarray(v, float), r.shape).copy())
            if key is not None:
                self._Aslot[key] = np.arange(cursor, cursor + r.size)
            cursor += r.size

        eye_x = np.arange(nx)
        add(eye_x, eye_x, -1.0)  # -x_0 = -xhat
        nA, nB = len(self._Ai), len(self._Bi)
        self._slotA = np.zeros((N, nA), dtype=int)
        self._slotB = np.zeros((N, nB), dtype=int)
        for k in range(N):
            r0 = (k + 1) * nx
            self._slotA[k] = np.arange(cursor, cursor + nA)
            add(self._Ai + r0, self._Ai * 0 + self._Aj + k * nx, 0.0)
            self._slotB[k] = np.arange(cursor, cursor + nB)
            add(self._Bi + r0, self._Bj + nxN + k * nu, 0.0)
            add(eye_x + r0, eye_x + (k + 1) * nx, -1.0)
        self.m_dyn = (N + 1) * nx
        row = self.m_dyn
        bi, nb = self._bi, self.nb
        if self.x_bounded and self.soft is None:
            for k in range(1, N + 1):
                add(np.arange(nb) + row, bi + k * nx, 1.0)
                row += nb
        elif self.x_bounded:
            # x_k + S s >= x_lb  (first nb rows of the stage),  x_k - S s <= x_ub
            jpos = np.nonzero(self.soft[bi])[0]  # rows (within the stage block) with a slack
            for k in range(1, N + 1):
                add(np.arange(nb) + row, bi + k * nx, 1.0)
                add(jpos + row, self.i_s + np.arange(self.ns), 1.0)
                add(np.arange(nb) + row + nb, bi + k * nx, 1.0)
                add(jpos + row + nb, self.i_s + np.arange(self.ns), -1.0)
                row += 2 * nb
        self.r_xb = self.m_dyn
        self.r_ub = row
        eye_u = np.arange(nu)
        for k in range(N):
            add(eye_u + row, eye_u + nxN + k * nu, 1.0)
            row += nu
        self.r_rate = row
        if self.rate_bounded:
            for k in range(1, N):
                add(eye_u + row, eye_u + nxN + k * nu, 1.0)
                add(eye_u + row, eye_u + nxN + (k - 1) * nu, -1.0)
                row += nu
        self.r_soft = row
        if self.ns:
            add(np.arange(self.ns) + row, self.i_s + np.arange(self.ns), 1.0)  # s >= 0
            row += self.ns
        self.m = row
        r_all, c_all = np.concatenate(rows), np.concatenate(cols)
        self._A_vals = np.concatenate(vals)
        self._A_csc, self._A_perm = self._csc(r_all, c_all, (self.m, self.n))
        self._P_vals = np.zeros(len(self._P_perm))
        self._A_csc.data[:] = self._A_vals[self._A_perm]
        self.q = np.zeros(self.n)
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        self._solver = None
        self._settings = dict(DEFAULT_OSQP_SETTINGS)
        if backend == "osqp":
            self._settings.update(settings or {})
        else:
            import qpsolvers

            if backend not in qpsolvers.available_solvers:
                raise ConfigError(
                    f"QP backend {backend!r} not available; choose 'osqp' or one of "
                    f"{qpsolvers.available_solvers}"
                )
            self._settings = dict(settings or {})
        self._P_dirty = True
        self._A_dirty = True

    # ------------------------------------------------------------------ building
    @staticmethod
    def _csc(rows: np.ndarray, cols: np.ndarray, shape) -> tuple[sp.csc_matrix, np.ndarray]:
        """CSC matrix of the pattern and ``perm`` such that ``csc.data = vals[perm]``."""
        ids = np.arange(1, rows.size + 1, dtype=float)
        M = sp.coo_matrix((ids, (rows, cols)), shape=shape).tocsc()
        if M.nnz != rows.size:
            raise SolverError("internal: duplicate entries in the MPC QP pattern")
        M.sort_indices()
        perm = M.data.astype(int) - 1
        return M, perm

    def set_model(self, A, B) -> None:
        """Set ``A_k`` and ``B_k``: arrays (nx, nx)/(nx, nu) or stacks (N, nx, nx)/(N, nx, nu)."""
        A = np.asarray(A, float)
        B = np.asarray(B, float)
        A = np.broadcast_to(A, (self.N, self.nx, self.nx))
        B = np.broadcast_to(B, (self.N, self.nx, self.nu))
        va = A[:, self._Ai, self._Aj]
        vb = B[:, self._Bi, self._Bj]
        if np.array_equal(va, self._A_vals[self._slotA]) and np.array_equal(vb, self._A_vals[self._slotB]):
            return  # unchanged: keep OSQP's factorisation
        self._A_vals[self._slotA] = va
        self._A_vals[self._slotB] = vb
        self._A_dirty = True

    def set_weights(self, Q, R, P, soft_quad=None, soft_lin=None) -> None:
        """Set stage weights ``Q`` (nx, nx) or (N, nx, nx), ``R`` (nu, nu), terminal ``P``.

        ``soft_quad``/``soft_lin`` (ns,) weight the slacks of softened state bounds:
        ``1/2 soft_quad s^2 + soft_lin s`` (exact penalty when ``soft_lin`` exceeds the
        bound's multiplier).
        """
        Q = np.broadcast_to(np.asarray(Q, float), (self.N, self.nx, self.nx))
        R = np.asarray(R, float)
        P = np.asarray(P, float)
        parts = [Q[k][self._Qi, self._Qj] for k in range(self.N)]
        parts.append(P[self._Pi, self._Pj])
        parts += [R[self._Ri, self._Rj]] * self.N
        if self.ns:
            if soft_quad is not None:
                self._sq = np.broadcast_to(np.asarray(soft_quad, float), (self.ns,)).copy()
                self._s_lin = np.broadcast_to(np.asarray(soft_lin, float), (self.ns,)).copy()
            parts.append(self._sq)
        vals = np.concatenate(parts)
        self._Qk = Q
        self._R = R
        self._PN = P
        if np.array_equal(vals, self._P_vals):
            return  # unchanged: keep OSQP's factorisation
        self._P_vals = vals
        self._P_dirty = True

    def set_vectors(
        self,
        x0: np.ndarray,
        xref: np.ndarray,
        uref: np.ndarray,
        c: np.ndarray,
        x_lb: np.ndarray,
        x_ub: np.ndarray,
        u_lb: np.ndarray,
        u_ub: np.ndarray,
        du_lb: np.ndarray | None = None,
        du_ub: np.ndarray | None = None,
        u_prev: np.ndarray | None = None,
    ) -> None:
        """Set the step data.

        Parameters
        ----------
        x0 : (nx,)
            Initial state (measurement/estimate).
        xref : (N+1, nx)
            State targets :math:`\\bar x_k`.
        uref : (N, nu)
            Input targets :math:`\\bar u_k`.
        c : (N, nx) or (nx,)
            Affine term of the dynamics (known/measured disturbance effect).
        x_lb, x_ub, u_lb, u_ub : arrays
            Bounds (may be ``+-inf``), shape (nx,)/(nu,).
        du_lb, du_ub : (nu,), optional
            Bounds on ``u_k - u_{k-1}`` per sample (already multiplied by ``T_s``).
        u_prev : (nu,), optional
            Input applied at the previous step (``u_{-1}``), for the first rate row.
        """
        N, nx, nu = self.N, self.nx, self.nu
        xref = np.asarray(xref, float)
        uref = np.asarray(uref, float)
        q = np.empty(self.n)
        Qx = np.einsum("kij,kj->ki", self._Qk, xref[:N])
        Ru = uref @ self._R.T
        Px = self._PN @ xref[N]
        q[: N * nx] = -Qx.ravel()
        q[N * nx : (N + 1) * nx] = -Px
        q[self.iu(0) : self.i_s] = -Ru.ravel()
        if self.ns:
            q[self.i_s :] = self._s_lin
        self.q = q
        self._const = 0.5 * (np.sum(Qx * xref[:N]) + np.sum(Ru * uref) + Px @ xref[N])
        c = np.broadcast_to(np.asarray(c, float), (N, nx))
        l = np.empty(self.m)
        l[:nx] = -x0
        l[nx : self.m_dyn] = -c.ravel()
        u = np.empty(self.m)
        u[: self.m_dyn] = l[: self.m_dyn]
        bi = self._bi
        if self.x_bounded and self.soft is None:
            l[self.r_xb : self.r_ub] = np.tile(np.asarray(x_lb, float)[bi], N)
            u[self.r_xb : self.r_ub] = np.tile(np.asarray(x_ub, float)[bi], N)
        elif self.x_bounded:
            inf = np.full(self.nb, np.inf)
            l[self.r_xb : self.r_ub] = np.tile(np.concatenate([np.asarray(x_lb, float)[bi], -inf]), N)
            u[self.r_xb : self.r_ub] = np.tile(np.concatenate([inf, np.asarray(x_ub, float)[bi]]), N)
        if self.ns:
            l[self.r_soft :] = 0.0
            u[self.r_soft :] = np.inf
        ul = np.tile(np.asarray(u_lb, float), N)
        uu = np.tile(np.asarray(u_ub, float), N)
        if du_lb is not None and u_prev is not None:
            lo0 = np.maximum(u_lb, u_prev + du_lb)
            hi0 = np.minimum(u_ub, u_prev + du_ub)
            ul[:nu], uu[:nu] = lo0, hi0
        l[self.r_ub : self.r_rate] = ul
        u[self.r_ub : self.r_rate] = uu
        if self.rate_bounded:
            dl = np.full(nu, -np.inf) if du_lb is None else np.asarray(du_lb, float)
            du = np.full(nu, np.inf) if du_ub is None else np.asarray(du_ub, float)
            l[self.r_rate : self.r_soft] = np.tile(dl, N - 1)
            u[self.r_rate : self.r_soft] = np.tile(du, N - 1)
        self.l, self.u = l, u

    # ------------------------------------------------------------------ plans
    def shift(self, z: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Previous primal/dual plan moved one step ahead (last stage repeated)."""
        N, nx, nu = self.N, self.nx, self.nu
        zs = z.copy()
        xs = z[: (N + 1) * nx].reshape(N + 1, nx)
        us = z[(N + 1) * nx : self.i_s].reshape(N, nu)
        zs[: N * nx] = xs[1:].ravel()
        zs[(N + 1) * nx : self.i_s - nu] = us[1:].ravel()
        ys = y.copy()

        def shift_block(a, b, w):
            blk = y[a:b].reshape(-1, w)
            if blk.shape[0] > 1:
                ys[a : b - w] = blk[1:].ravel()

        shift_block(nx, self.m_dyn, nx)  # dynamics multipliers of k = 0..N-1
        ys[:nx] = y[nx : 2 * nx] if N > 1 else y[:nx]
        if self.x_bounded:
            shift_block(self.r_xb, self.r_ub, self.nb if self.soft is None else 2 * self.nb)
        shift_block(self.r_ub, self.r_rate, nu)
        if self.rate_bounded:
            shift_block(self.r_rate, self.r_soft, nu)
        return zs, ys

    def u0(self, z: np.ndarray) -> np.ndarray:
        """First input of a plan."""
        return z[self.iu(0) : self.iu(0) + self.nu].copy()

    def states(self, z: np.ndarray) -> np.ndarray:
        """Predicted states of a plan, shape (N+1, nx)."""
        return z[: (self.N + 1) * self.nx].reshape(self.N + 1, self.nx)

    def inputs(self, z: np.ndarray) -> np.ndarray:
        """Planned inputs, shape (N, nu)."""
        return z[(self.N + 1) * self.nx : self.i_s].reshape(self.N, self.nu)

    def slacks(self, z: np.ndarray) -> np.ndarray:
        """Slacks of the softened state bounds (empty without softening)."""
        return z[self.i_s :].copy()

    def cost(self, z: np.ndarray) -> float:
        """Stage + terminal cost of a plan (the MPC objective including constants)."""
        self._sync_mats()
        Pf = self._P_csc
        return float(0.5 * z @ (Pf @ z + Pf.T @ z - Pf.diagonal() * z) + self.q @ z + self._const)

    def violation(self, z: np.ndarray) -> float:
        """Largest constraint violation ``max(l - Az, Az - u, 0)`` of a plan."""
        self._sync_mats()
        Az = self._A_csc @ z
        return float(max(0.0, np.max(self.l - Az), np.max(Az - self.u)))

    # ------------------------------------------------------------------ solving
    def _sync_mats(self) -> None:
        self._P_csc.data[:] = self._P_vals[self._P_perm]
        self._A_csc.data[:] = self._A_vals[self._A_perm]

    def solve(
        self, z0: np.ndarray | None = None, y0: np.ndarray | None = None, rho: float | None = None
    ) -> QPResult:
        """Solve with the current data, warm-started at ``(z0, y0)`` (zeros = cold)."""
        try:
            if self.backend == "osqp":
                return self._solve_osqp(z0, y0, rho)
            return self._solve_qpsolvers(z0)
        except Exception as exc:  # a solver failure is data, never an exception in a run
            nan = np.full(self.n, np.nan)
            return QPResult(nan, np.full(self.m, np.nan), f"error: {exc}", -1, float("nan"))

    def _solve_osqp(self, z0, y0, rho) -> QPResult:
        if self._solver is None:
            self._sync_mats()
            self._solver = OSQPWorkspace(self._P_csc, self.q, self._A_csc, self.l, self.u, **self._settings)
            self._P_dirty = self._A_dirty = False
        s = self._solver
        s.update(q=self.q, l=self.l, u=self.u, Px=self._P_vals[self._P_perm] if self._P_dirty else None,
                 Ax=self._A_vals[self._A_perm] if self._A_dirty else None)
        self._P_dirty = self._A_dirty = False
        if rho is None or not np.isfinite(rho):
            rho = self._settings.get("rho", 0.1)
        z0 = np.zeros(self.n) if z0 is None else z0
        y0 = np.zeros(self.m) if y0 is None else y0
        r = s.solve(z0, y0, float(rho))
        status = r.status if r.status != "error" else f"error: osqp status {r.message}"
        z = np.full(self.n, np.nan) if r.x is None else r.x
        y = np.full(self.m, np.nan) if r.y is None else r.y
        obj = r.obj + self._const if r.status != "infeasible" else float("nan")
        return QPResult(z, y, status, r.iterations, obj, r.rho)

    def _solve_qpsolvers(self, z0) -> QPResult:
        self._sync_mats()
        Pu = self._P_csc
        Pfull = (Pu + Pu.T - sp.diags(Pu.diagonal())).tocsc()
        A = self._A_csc.tocsr()
        eq = np.isclose(self.l, self.u, rtol=0, atol=0)
        up = ~eq & np.isfinite(self.u)
        lo = ~eq & np.isfinite(self.l)
        G = sp.vstack([A[up], -A[lo]]).tocsc()
        h = np.concatenate([self.u[up], -self.l[lo]])
        r = solve_qp(Pfull, self.q, G, h, A[eq].tocsc(), self.u[eq], solver=f"qpsolvers:{self.backend}",
                     initvals=z0, **self._settings)
        if not r.found or r.x is None:
            nan = np.full(self.n, np.nan)
            status = f"error: {r.message}" if r.status == "error" else "infeasible"
            return QPResult(nan, np.full(self.m, np.nan), status, r.iterations, float("nan"))
        z = r.x
        y = np.zeros(self.m)  # multipliers are not mapped back for comparison backends
        return QPResult(z, y, "solved", r.iterations, self.cost(z))
