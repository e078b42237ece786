r"""Linear MPC laws with a condensed, warm-started dense dual active-set QP in C.

The step of a :class:`optctl.mpc.linear.LinearMPC` is split at its QP as in
:mod:`optctl.codegen.mpc_law` (``pre`` -> QP -> ``post``, the graphs of
:func:`optctl.mpc.linear._casadi_law`). Here the sparse QP
``min 1/2 z'Pz + q'z, l <= Az <= u`` (``z = [x_0..x_N, u_0..u_{N-1}, s]``) is

1. **condensed** at generation time: the dynamics rows ``E z = b`` (``l = u``, the
   first ``nx (N+1)`` rows, ``b = [x_hat, c, ..., c]`` at run time) eliminate the states,
   :math:`z = Z_b b + Z_w w` with :math:`Z_b = [E_x^{-1}; 0]`,
   :math:`Z_w = [-E_x^{-1}E_w; I]` (``w`` = inputs and slacks). The dense QP is

   .. math::

       \min_w \tfrac12 w^\top H w + g^\top w,\quad l_I - K b \le C w \le u_I - K b,

   :math:`H = Z_w^\top P Z_w` (:math:`= \Gamma^\top \bar Q \Gamma + \bar R` of the
   textbook condensing, Rawlings, Mayne & Diehl, *Model Predictive Control*, 2nd ed.,
   Sec. 8.8.3), :math:`g = Z_w^\top q + Z_w^\top P Z_b b`, :math:`C = A_I Z_w`,
   :math:`K = A_I Z_b`. Rows never bounded are dropped; the variables split into the
   connected components of :math:`H` and :math:`C` (the legs of a decoupled model),
   each solved on its own;
2. **solved** per block in the least-distance form of DAQP (Arnström, Bemporad &
   Axehill, IEEE TAC 2022): :math:`H = R^\top R`, :math:`v = R w + R^{-\top} g`,
   :math:`\min \tfrac12\|v\|^2` s.t. :math:`d_l \le M v \le d_u`, :math:`M = \mathrm{diag}(r_s)
   C R^{-1}` (unit rows), by a dual active-set method whose working-set Gram matrix has an
   LDL factor updated on every add (one row) and drop (rank-one update, Gill, Golub,
   Murray & Saunders, Math. Comp. 1974), warm-started from the previous plan's working
   set shifted by one sample (the signs of the shifted multipliers ``y0`` that ``pre``
   returns), with a hard iteration cap per block (:data:`DEFAULT_CAP`) and an iteration
   budget per step shared by the blocks in order (:data:`DEFAULT_BUDGET`: block ``b`` may
   run ``min(cap, budget - iterations used by blocks < b)``), so a step runs at most
   ``budget`` iterations however many blocks there are.

On the cap or the budget, an infeasible QP (hard bounds the measured state cannot satisfy) or
non-finite data the solver returns no solution and ``post`` takes its fallback branch
(the previous plan shifted with LQR feedback, or the clipped LQR law), status
``FALLBACK``, a valid command (``post``'s fallback acts on the whole plan: the legs
whose blocks did solve fall back too; a per-leg fallback is not implemented): the step's time is bounded
by the budget. ``diag[0]`` is the total iteration count, ``diag[2]`` says why a step fell
back (2 block cap, 3 step budget, -1 infeasible, -2 non-finite data). Multipliers returned to ``post`` (kept for the next warm
start) are those of the inequality rows; the dynamics rows' multipliers are not formed
(this solver never reads them) and are 0.

The Python form :class:`DenseMPCLaw` runs the *same* generated C solver through ctypes
(compiled once, cached like :func:`optctl.codegen.build.compile_function`) between
``pre`` and ``post``, so the C package equals it to rounding; the package's core
(:meth:`DenseMPCLaw.codegen_core`) is ``pre`` -> ``<prefix>_dqp_solve`` -> ``post``
with the solver's data static const and all its memory in the package workspace.
"""

from __future__ import annotations

import ctypes
import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from optctl.exceptions import CodegenError, ConfigError
from optctl.protocol import CasadiLaw, Status

__all__ = ["CondensedQP", "condense_qp", "dense_qp_c_source", "DenseMPCLaw", "dense_mpc_law", "DEFAULT_CAP",
           "DEFAULT_BUDGET", "DQP_STATUS", "stress_closed_loop"]

#: Iteration cap per decoupled block (one leg of the masked model: 20 inputs, 80 rows).
#: Chosen by measurement (``optctl bench mpc --stress`` harness, packages built at -O2 with
#: caps 5/10/20/40/60/200 for ``mpc20_leg`` and 5/10/20/60/200 for ``mpc20``, 10 / 5 passes
#: of the 400-step stress run, load seed 0; this 2-core machine at a load average of 2.2-4.0,
#: each step's fastest pass, 2026-12-16). Step time vs iterations (``diag[0]``, all blocks),
#: least squares t = a + b it: one leg a = 20.8 us, b = 2.55 us/it (rms residual 7.8 us, max
#: +64 us: an upper envelope 84.7 + 2.55 it); six legs a = 206 us, b = 3.71 us/it (rms 60 us,
#: max +190 us: envelope 396 + 3.71 it). A block that needs k iterations succeeds iff
#: k <= cap and the blocks run in order until one fails, so a capped step runs at most
#: ``n_blocks * cap`` iterations: at 70 the envelope bounds a capped step by 263 us for one
#: leg (<= 500 us; measured capped steps: 206 us at cap 60) and 1.96 ms for six (<= 2 ms,
#: only 2 % margin). The stress run needs at most 61 iterations for one leg and 64 per block
#: for six (the smallest cap without a cap hit along the cap-200 run), so 70 leaves it
#: without cap hits. Was 200 (an estimated 540 us capped step for one leg).
DEFAULT_CAP = 70
#: Iteration budget of one step, shared by its blocks in order (a block may run
#: ``min(cap, budget - iterations used so far)``): bounds a capped step of a many-block
#: law by ``budget`` iterations instead of ``n_blocks * cap``. Laws with
#: ``n_blocks * cap <= budget`` (one leg) are unaffected. The six-leg stress run needs at
#: most 358 (seed 0) / 364 (seed 1) / 362 (seed 2) over its blocks (the square-wave edges,
#: every leg at once), so 400 leaves it without a budget hit. Re-measured 2026-12-24 the
#: same way as above (budgets 60/150/250/320/400, 10 passes, load 4.3-4.9, -O2, each step's
#: fastest pass, 2000 steps): t = 105.8 + 0.548 it us (rms 14 us, largest +89.5 us:
#: envelope 195 + 0.548 it), so a capped six-leg step is bounded by 415 us (2 ms goal);
#: measured capped steps 138 / 204 / 283 / 293 us at budgets 60 / 150 / 250 / 320. The
#: session-4 fit above (396 + 3.71 it) does not reproduce: the pre-budget solver in the same
#: harness gave 208 + 0.713 it (507 us at 420 iterations).
DEFAULT_BUDGET = 400
#: Solver return codes (``budget``: a block stopped at the step's remaining budget,
#: below its own cap).
DQP_STATUS = {"solved": 0, "max_iter": 1, "budget": 2, "infeasible": -1, "nonfinite": -2}
_BIG = 1e19  # |bound| at or above: no bound (the graph writes 1e20)
_SRC = Path(__file__).with_name("dense_qp") / "dqp.c"


class CondensedQP:
    r"""Numeric condensing of a sparse MPC QP (module docstring, step 1).

    Parameters
    ----------
    P_upper : scipy.sparse matrix
        Upper triangle of the sparse Hessian (OSQP's form), ``(n, n)``.
    A : scipy.sparse matrix
        Constraint matrix ``(m, n)``.
    eq_rows : sequence of int
        Rows with ``l = u`` at every step whose matrix block on the first ``len(eq_rows)``
        variables is nonsingular (the dynamics rows; those variables are eliminated).
    bounded_rows : sequence of int
        The other rows that can carry a finite bound (the rest are dropped).
    decouple_tol : float
        Hessian couplings :math:`|H_{ij}| \le` ``decouple_tol`` :math:`\sqrt{H_{ii}H_{jj}}`
        between otherwise independent blocks are dropped (rounding noise; the largest
        dropped one is ``dropped_coupling``).

    Attributes
    ----------
    nw, blocks : int, list of dict
        Dense variables and the decoupled blocks ``{"vars", "rows", "H", "Rinv", "M", "rs"}``
        (``vars`` into ``w``, ``rows`` into the kept rows, both contiguous).
    G, K, Z : scipy.sparse.csr_matrix
        ``g = G [q; b]``, offsets ``K b``, ``z = Z [b; w]``.
    H, C : ndarray
        Dense Hessian and constraint matrix in the block order of ``w`` / rows.
    """

    def __init__(self, P_upper, A, eq_rows, bounded_rows, decouple_tol: float = 1e-9) -> None:
        Pu = sp.csc_matrix(P_upper)
        Hs = (Pu + Pu.T - sp.diags(Pu.diagonal())).tocsc()
        A = sp.csr_matrix(A)
        n, m = Hs.shape[0], A.shape[0]
        self.ns, self.ms = n, m
        self.eq_rows = np.asarray(list(eq_rows), dtype=int)
        ne = len(self.eq_rows)
        if ne >= n:
            raise ConfigError(f"condense_qp: {ne} equality rows leave no free variable of {n}")
        E = A[self.eq_rows]
        Ex, Ew = E[:, :ne].tocsc(), E[:, ne:].toarray()
        try:
            lu = splu(Ex)
        except RuntimeError as exc:
            raise ConfigError("condense_qp: the equality rows do not determine the first variables "
                              "(pass the dynamics rows of a LinearMPC QP)") from exc
        S = lu.solve(np.eye(ne))
        T = -lu.solve(Ew)
        nw0 = n - ne
        Zb0 = np.vstack([S, np.zeros((nw0, ne))])
        Zw0 = np.vstack([T, np.eye(nw0)])
        H0 = Zw0.T @ (Hs @ Zw0)
        H0 = 0.5 * (H0 + H0.T)
        rows = np.asarray([r for r in bounded_rows if r not in set(self.eq_rows.tolist())], dtype=int)
        AI = A[rows]
        C0 = np.asarray(AI @ Zw0)
        keep = np.abs(C0).max(axis=1, initial=0.0) > 0.0
        if not np.all(keep):
            raise ConfigError(f"condense_qp: rows {rows[~keep].tolist()} do not depend on the inputs "
                              "(bounds on x_0?); not supported")
        # decoupled blocks: components of the graph of H and of the rows' supports; a
        # Hessian coupling below decouple_tol x sqrt(H_ii H_jj) is rounding noise (e.g. of
        # the DARE terminal weight of independent legs, ~1e-15 relative) and is dropped
        dH = np.sqrt(np.outer(np.diag(H0), np.diag(H0)))
        strong = np.abs(H0) > decouple_tol * dH
        nz = strong.astype(float) + (np.abs(C0).T @ np.abs(C0) > 0)
        ncomp, lab = connected_components(sp.csr_matrix(nz), directed=False)
        order_v, order_r, self.blocks = [], [], []
        rows_lab = np.array([lab[np.flatnonzero(C0[i])[0]] for i in range(len(rows))], dtype=int)
        for c in range(ncomp):
            vs = np.flatnonzero(lab == c)
            rs_ = np.flatnonzero(rows_lab == c)
            order_v += vs.tolist()
            order_r += rs_.tolist()
        order_v, order_r = np.array(order_v), np.array(order_r, dtype=int)
        cross = lab[:, None] != lab[None, :]
        #: largest dropped Hessian coupling relative to sqrt(H_ii H_jj) (0: exactly decoupled)
        self.dropped_coupling = float(np.max(np.abs(H0[cross]) / dH[cross], initial=0.0))
        H0 = np.where(cross, 0.0, H0)
        self.nw, self.mI = nw0, len(rows)
        self.I_rows = rows[order_r]
        self.H = H0[np.ix_(order_v, order_v)]
        self.C = C0[np.ix_(order_r, order_v)]
        Zw, Zb = Zw0[:, order_v], Zb0
        v0 = r0 = 0
        for c in range(ncomp):
            nv = int(np.sum(lab == c))
            mr = int(np.sum(rows_lab == c))
            Hb = self.H[v0 : v0 + nv, v0 : v0 + nv]
            try:
                R = np.linalg.cholesky(Hb).T  # H = R'R, R upper
            except np.linalg.LinAlgError as exc:
                raise ConfigError("condense_qp: the condensed Hessian is not positive definite "
                                  "(R > 0 needed)") from exc
            Rinv = np.linalg.solve(R, np.eye(nv))
            Rinv = np.triu(Rinv)
            Mb = self.C[r0 : r0 + mr, v0 : v0 + nv] @ Rinv
            nrm = np.linalg.norm(Mb, axis=1)
            rs = 1.0 / nrm
            self.blocks.append({"vars": (v0, nv), "rows": (r0, mr), "H": Hb, "Rinv": Rinv, "M": Mb * rs[:, None],
                                "rs": rs})
            v0 += nv
            r0 += mr
        self.G = sp.csr_matrix(np.hstack([Zw.T, Zw.T @ (Hs @ Zb)]))
        self.K = sp.csr_matrix(np.asarray(A[self.I_rows] @ Zb))
        self.Z = sp.csr_matrix(np.hstack([Zb, Zw]))
        self.G.eliminate_zeros()
        self.K.eliminate_zeros()
        self.Z.eliminate_zeros()

    @property
    def nv_max(self) -> int:
        return max(b["vars"][1] for b in self.blocks)

    def sizes(self) -> tuple[int, int]:
        """``(doubles, long longs)`` of the solver's workspace."""
        nm = self.nv_max
        ne = len(self.eq_rows)
        sz_w = self.ns + ne + self.nw + 2 * self.mI + 2 * self.nw + nm + self.mI + nm * nm + 5 * nm
        sz_iw = nm + 2 * self.mI
        return sz_w, sz_iw


def condense_qp(P_upper, A, eq_rows, bounded_rows, decouple_tol: float = 1e-9) -> CondensedQP:
    """:class:`CondensedQP` of the sparse QP (see there)."""
    return CondensedQP(P_upper, A, eq_rows, bounded_rows, decouple_tol)


def _arr(name: str, a, kind: str = "double") -> str:
    a = np.asarray(a).ravel()
    if kind == "double":
        body = ", ".join(repr(float(x)) for x in a) if a.size else "0.0"
    else:
        body = ", ".join(str(int(x)) for x in a) if a.size else "0"
    return f"static const {kind} {name}[{max(1, a.size)}] = {{{body}}};\n"


def dense_qp_c_source(cq: CondensedQP, prefix: str, cap: int = DEFAULT_CAP,
                      budget: int | None = DEFAULT_BUDGET) -> tuple[str, str]:
    """``(c_text, h_text)``: the solver (``dense_qp/dqp.c``) with ``cq``'s data and the entry

    ``int <prefix>_dqp_solve(q, l, u, y0, z, y, iters, w, iw)`` (sparse-QP vectors in,
    ``z, y`` out, NaN unless status 0; returns :data:`DQP_STATUS`). ``w`` / ``iw`` hold
    ``<PREFIX>_DQP_SZ_W`` doubles / ``<PREFIX>_DQP_SZ_IW`` long longs. ``cap``: iterations
    per block; ``budget``: iterations per call over all blocks (``None``: ``n_blocks * cap``,
    i.e. none; it is clipped to that)."""
    P, U = prefix, prefix.upper()
    if int(cap) < 1:
        raise ConfigError(f"dense QP iteration cap must be >= 1, got {cap}")
    budget = step_budget(cq, cap, budget)
    src = _SRC.read_text().replace("@P@", P).replace("@U@", U)
    ne, ns, ms, nw, mI = len(cq.eq_rows), cq.ns, cq.ms, cq.nw, cq.mI
    sz_w, sz_iw = cq.sizes()
    nm = cq.nv_max
    d = [f"\n/* ---- data (optctl.codegen.mpc_dense.condense_qp) ---- */\n"]
    d.append(_arr(f"{P}_dqp_eq", cq.eq_rows, "int"))
    d.append(_arr(f"{P}_dqp_rowsI", cq.I_rows, "int"))
    for nmM, M in (("G", cq.G), ("K", cq.K), ("Z", cq.Z)):
        d.append(_arr(f"{P}_dqp_{nmM}p", M.indptr, "int"))
        d.append(_arr(f"{P}_dqp_{nmM}i", M.indices, "int"))
        d.append(_arr(f"{P}_dqp_{nmM}x", M.data))
    tab, dat, off = [], [], 0
    for b in cq.blocks:  # [nv, mr, v0, r0, offset of Rinv, of M, of rs] into <P>_dqp_bd
        parts = [np.ravel(b["Rinv"]), np.ravel(b["M"]), np.ravel(b["rs"])]
        offs = []
        for a in parts:
            offs.append(off)
            dat.append(a)
            off += a.size
        tab += [b["vars"][1], b["rows"][1], b["vars"][0], b["rows"][0], *offs]
    d.append(_arr(f"{P}_dqp_bt", tab, "int"))
    d.append(_arr(f"{P}_dqp_bd", np.concatenate(dat)))
    blk = cq.blocks
    body = rf"""
int {P}_dqp_solve(const double *q, const double *l, const double *u, const double *y0,
                  double *z, double *y, int *iters, double *w, long long *iw) {{
  double *qb = w, *bb = qb + {ns}, *wv = bb + {ne}, *g = wv + {nw}, *dl = g + {nw}, *du = dl + {mI};
  double *gt = du + {mI}, *v = gt + {nw}, *lamo = v + {nm}, *wk = lamo + {mI}, *wd = wk;
  long long *Wi = iw, *flag = Wi + {nm}, *wsr = flag + {mI};
  int i, b, st = 0;
  *iters = 0;
  for (i = 0; i < {ns}; ++i) {{
    if (!(fabs(q[i]) < {U}_DQP_INF)) st = -2;
    qb[i] = q[i];
  }}
  for (i = 0; i < {ne}; ++i) {{
    bb[i] = l[{P}_dqp_eq[i]];
    if (!(fabs(bb[i]) < {U}_DQP_INF)) st = -2;
  }}
  for (i = 0; i < {mI}; ++i) {{
    int r = {P}_dqp_rowsI[i];
    if (l[r] != l[r] || u[r] != u[r]) st = -2;
    flag[i] = (l[r] <= -{U}_DQP_INF ? 1 : 0) | (u[r] >= {U}_DQP_INF ? 2 : 0);
    wsr[i] = y0[r] > 0.0 ? 1 : (y0[r] < 0.0 ? -1 : 0);
    if (y0[r] != y0[r]) wsr[i] = 0;
  }}
  if (st == 0) {{
    {P}_dqp_csr({nw}, {P}_dqp_Gp, {P}_dqp_Gi, {P}_dqp_Gx, qb, g);
    {P}_dqp_csr({mI}, {P}_dqp_Kp, {P}_dqp_Ki, {P}_dqp_Kx, bb, dl);
    for (i = 0; i < {mI}; ++i) {{
      int r = {P}_dqp_rowsI[i];
      double o = dl[i];
      dl[i] = (flag[i] & 1) ? 0.0 : l[r] - o;
      du[i] = (flag[i] & 2) ? 0.0 : u[r] - o;
    }}
    for (b = 0; b < {len(blk)} && st == 0; ++b) {{
      const int *bt = {P}_dqp_bt + 7 * b;
      {P}_dqp_block blk_, *B = &blk_;
      int nv, mr, j, k, capb;
      blk_.nv = bt[0]; blk_.mr = bt[1]; blk_.v0 = bt[2]; blk_.r0 = bt[3];
      blk_.Rinv = {P}_dqp_bd + bt[4]; blk_.M = {P}_dqp_bd + bt[5]; blk_.rs = {P}_dqp_bd + bt[6];
      nv = B->nv;
      mr = B->mr;
      const double *gb = g + B->v0;
      double *gtb = gt + B->v0, *dlb = dl + B->r0, *dub = du + B->r0;
      for (j = 0; j < nv; ++j) {{  /* gt = R^-T g */
        double s = 0.0;
        for (k = 0; k <= j; ++k) s += B->Rinv[k * nv + j] * gb[k];
        gtb[j] = s;
      }}
      for (i = 0; i < mr; ++i) {{
        double sh = {P}_dqp_dot(nv, B->M + (long)i * nv, gtb);
        dlb[i] = dlb[i] * B->rs[i] + sh;
        dub[i] = dub[i] * B->rs[i] + sh;
      }}
      capb = {int(budget)} - *iters;  /* the step's remaining budget, at most the block cap */
      if (capb > {int(cap)}) capb = {int(cap)};
      if (capb < 1) {{ st = 2; break; }}
      st = {P}_dqp_ldp(B, {nm}, capb, dlb, dub, flag + B->r0, wsr + B->r0, lamo + B->r0, v, iters, wd, Wi);
      if (st == 1 && capb < {int(cap)}) st = 2;  /* stopped by the step budget */
      for (j = 0; j < nv; ++j) {{  /* w = R^-1 (v - gt) */
        double s = 0.0;
        for (k = j; k < nv; ++k) s += B->Rinv[j * nv + k] * (v[k] - gtb[k]);
        wv[B->v0 + j] = s;
      }}
      for (i = 0; i < mr; ++i) lamo[B->r0 + i] *= B->rs[i];
    }}
  }}
  if (st != 0) {{
    for (i = 0; i < {ns}; ++i) z[i] = NAN;
    for (i = 0; i < {ms}; ++i) y[i] = NAN;
    return st;
  }}
  {P}_dqp_csr({ns}, {P}_dqp_Zp, {P}_dqp_Zi, {P}_dqp_Zx, bb, z);
  for (i = 0; i < {ms}; ++i) y[i] = 0.0;
  for (i = 0; i < {mI}; ++i) y[{P}_dqp_rowsI[i]] = lamo[i];
  return 0;
}}
"""
    c_text = src + "".join(d) + body
    h_text = (f"#ifndef {U}_DQP_H\n#define {U}_DQP_H\n#define {U}_DQP_SZ_W {sz_w}\n#define {U}_DQP_SZ_IW {sz_iw}\n"
              f"int {P}_dqp_solve(const double *q, const double *l, const double *u, const double *y0,\n"
              f"                  double *z, double *y, int *iters, double *w, long long *iw);\n#endif\n")
    return c_text, h_text


def step_budget(cq: CondensedQP, cap: int, budget: int | None) -> int:
    """The effective per-step iteration budget: ``min(budget, n_blocks * cap)``."""
    full = len(cq.blocks) * int(cap)
    if budget is None:
        return full
    if int(budget) < 1:
        raise ConfigError(f"dense QP step budget must be >= 1, got {budget}")
    return min(int(budget), full)


class _CSolver:
    """The generated solver compiled to a shared object (cached) and called through ctypes."""

    def __init__(self, c_text: str, prefix: str, sz_w: int, sz_iw: int, n: int, m: int) -> None:
        from optctl.codegen.build import build_cached_library

        so, _ = build_cached_library(c_text, f"{prefix}_dqp", (f"{prefix}_dqp_solve",))
        lib = ctypes.CDLL(str(so))
        f = getattr(lib, f"{prefix}_dqp_solve")
        dp = ctypes.POINTER(ctypes.c_double)
        f.argtypes = [dp, dp, dp, dp, dp, dp, ctypes.POINTER(ctypes.c_int), dp, ctypes.POINTER(ctypes.c_longlong)]
        f.restype = ctypes.c_int
        self._lib, self._f = lib, f
        self.n, self.m = n, m
        self._w = np.zeros(max(1, sz_w))
        self._iw = np.zeros(max(1, sz_iw), dtype=np.int64)

    def __call__(self, q, l, u, y0) -> tuple[np.ndarray, np.ndarray, int, int]:
        dp = ctypes.POINTER(ctypes.c_double)
        vs = [np.ascontiguousarray(v, dtype=float) for v in (q, l, u, y0)]
        z, y = np.zeros(self.n), np.zeros(self.m)
        it = ctypes.c_int(0)
        st = self._f(*(v.ctypes.data_as(dp) for v in vs), z.ctypes.data_as(dp), y.ctypes.data_as(dp),
                     ctypes.byref(it), self._w.ctypes.data_as(dp),
                     self._iw.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong)))
        return z, y, int(st), int(it.value)


class DenseMPCLaw(CasadiLaw):
    r"""``post(.., dense_qp(pre(..)))`` of a linear MPC (module docstring).

    ``function`` is the same step with CasADi's ``qrqp`` (names, sizes, hashing; the
    qrqp-equivalence reference); :meth:`step` runs the generated dense solver.

    Parameters
    ----------
    base : QPCasadiLaw
        From :meth:`optctl.mpc.linear.LinearMPC.casadi_law` (``qp_pre``, ``qp_post``,
        ``qp_P``, ``qp_A``).
    eq_rows : sequence of int
        The dynamics rows of the sparse QP (``range(mpc.qp.m_dyn)``).
    cap : int
        Iteration cap per decoupled block.
    budget : int or None
        Iteration budget of one step over all blocks (:data:`DEFAULT_BUDGET`; ``None``:
        ``n_blocks * cap``). A block cut short by it gives status ``budget``, ``diag[2] = 3``.
    prefix : str
        C prefix of the ctypes build (the package's core uses its own).
    """

    fusable = False

    def __init__(self, base: CasadiLaw, eq_rows, cap: int = DEFAULT_CAP, prefix: str = "optctl",
                 budget: int | None = DEFAULT_BUDGET) -> None:
        for a in ("qp_pre", "qp_post", "qp_P", "qp_A"):
            if not hasattr(base, a):
                raise ConfigError(f"{base.name}: not a QP law split at the QP (missing {a}); "
                                  "build it with LinearMPC.casadi_law()")
        self.__dict__.update(base.__dict__)
        self.pre, self.post = base.qp_pre, base.qp_post
        self.P, self.A = base.qp_P, base.qp_A
        self.n, self.m = int(self.P.shape[0]), int(self.A.shape[0])
        self.cap = int(cap)
        self.eq_rows = [int(i) for i in eq_rows]
        self.bounded_rows = self._bounded_rows()
        self.cq = CondensedQP(self.P, self.A, self.eq_rows, self.bounded_rows)
        self.budget = step_budget(self.cq, self.cap, budget)
        self._prefix = prefix
        self._solver = None
        self._pre_c = self._post_c = None
        self.codegen_tolerance = (1e-9, 1e-10)

    def _bounded_rows(self) -> list[int]:
        """Rows with a finite bound at any of a few seeded probes of ``pre`` (seed 0)."""
        rng = np.random.default_rng(0)
        bounded = np.zeros(self.m, bool)
        for k in range(4):
            y = rng.normal(0, 1, self.ny) * (0 if k == 0 else 1)
            r = rng.normal(0, 1, self.nr) * (0 if k == 0 else 1)
            _, l, u, _, _ = (np.asarray(v, float).ravel() for v in self.pre(self.initial_state(y), y, r, self._p0))
            bounded |= (l > -_BIG) | (u < _BIG)
        return [int(i) for i in np.flatnonzero(bounded)]

    def c_source(self, prefix: str) -> tuple[str, str]:
        return dense_qp_c_source(self.cq, prefix, self.cap, self.budget)

    def _qp(self) -> _CSolver:
        if self._solver is None:
            c_text, _ = self.c_source(self._prefix)
            sz_w, sz_iw = self.cq.sizes()
            self._solver = _CSolver(c_text, self._prefix, sz_w, sz_iw, self.n, self.m)
        return self._solver

    def solve_qp(self, q, l, u, y0) -> tuple[np.ndarray, np.ndarray, int, int]:
        """``(z, y, status, iters)`` of the generated solver (:data:`DQP_STATUS`)."""
        return self._qp()(q, l, u, y0)

    @property
    def _call(self):
        return self._dense_period

    @_call.setter
    def _call(self, _f) -> None:
        pass

    def _dense_period(self, x, yy, rr, p):
        pre = self._pre_c or self.pre
        post = self._post_c or self.post
        q, l, u, _z0, y0 = (np.asarray(v, float).ravel() for v in pre(x, yy, rr, p))
        z, lam, code, iters = self.solve_qp(q, l, u, y0)
        uk, xn, st, dg = (np.asarray(v, float).ravel() for v in post(x, yy, rr, p, z, lam))
        dg = dg.copy()
        dg[0] = iters
        if code != 0:  # diag qp_status: 2 block cap, 3 step budget, -1 infeasible, -2 non-finite data
            dg[2] = {1: 2.0, 2: 3.0}.get(code, float(code))
        return uk, xn, np.array([float(st[0])]), dg

    def compiled(self) -> "DenseMPCLaw":
        """The same law with ``pre`` and ``post`` as generated C."""
        from optctl.codegen.build import compile_function

        law = DenseMPCLaw.__new__(DenseMPCLaw)
        law.__dict__.update(self.__dict__)
        law._pre_c = compile_function(self.pre)
        law._post_c = compile_function(self.post)
        return law

    def codegen_hash_parts(self) -> list[bytes]:
        parts = [self.pre.serialize().encode(), self.post.serialize().encode(), _SRC.read_bytes(),
                 repr((self.cap, self.budget, self.eq_rows, self.bounded_rows)).encode()]
        for M in (self.P, self.A):
            parts += [M.indptr.tobytes(), M.indices.tobytes(), np.asarray(M.data, float).tobytes()]
        return parts

    def codegen_core(self, P: str, note: str) -> dict:
        """Core ``<P>_core`` = ``pre`` -> ``<P>_dqp_solve`` -> ``post`` (all in one C file)."""
        from optctl.codegen.csource import pre_post_core_c

        with tempfile.TemporaryDirectory() as tmp:
            pre, post, gen_c, gen_h = pre_post_core_c(P, self.name, self.pre, self.post, tmp)
        qp_c, _ = self.c_source(P)
        n, m = self.n, self.m
        sz_qw, sz_qiw = self.cq.sizes()
        sz_arg = 4 + max(int(pre.sz_arg()), int(post.sz_arg()))
        sz_res = 4 + max(int(pre.sz_res()), int(post.sz_res()))
        sz_iw = max(int(pre.sz_iw()), int(post.sz_iw()), sz_qiw)
        w_fix = 3 * n + 4 * m
        sz_w = w_fix + sz_qw + max(int(pre.sz_w()), int(post.sz_w()))
        composite = (_CORE_C.replace("@P@", P).replace("@N@", str(n)).replace("@M@", str(m))
                     .replace("@SZQ@", str(sz_qw)))
        core_c = note + gen_c + "\n" + qp_c + composite
        core_h = note + gen_h + _CORE_H.replace("@P@", P)
        return {"core_c": core_c, "core_h": core_h, "sizes": (sz_arg, sz_res, sz_iw, sz_w), "files": {},
                "vendor_srcs": [], "vendor_wrapper": None}


_CORE_H = """
/* optctl: the complete step = pre -> condensed dense active-set QP -> post (optctl.codegen.mpc_dense) */
int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
"""

_CORE_C = r"""
/* ---- optctl composite core: pre -> dense QP (@P@_dqp_solve) -> post --------------------
 * arg[0..3] = x, y, r, p; res[0..3] = u, x_next, status, diag. w holds the QP vectors,
 * the solver's memory and pre's/post's work; iw the solver's integers (pre/post use none
 * at the same time). Solver status != 0 (cap, step budget, infeasible, non-finite) -> post
 * gets NaN: its fallback branch. diag[0] = total active-set iterations. */
int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  const casadi_real** a = arg + 4;
  casadi_real** r = res + 4;
  casadi_real *q = w, *l = q + @N@, *u = l + @M@, *z0 = u + @M@, *y0 = z0 + @N@;
  casadi_real *z = y0 + @M@, *y = z + @N@, *qpw = y + @M@, *wk = qpw + @SZQ@;
  int iters = 0, st;
  (void)mem;
  a[0] = arg[0]; a[1] = arg[1]; a[2] = arg[2]; a[3] = arg[3];
  r[0] = q; r[1] = l; r[2] = u; r[3] = z0; r[4] = y0;
  if (@P@_pre(a, r, iw, wk, 0)) return 1;
  st = @P@_dqp_solve(q, l, u, y0, z, y, &iters, qpw, iw);
  a[4] = z; a[5] = y;
  r[0] = res[0]; r[1] = res[1]; r[2] = res[2]; r[3] = res[3];
  if (@P@_post(a, r, iw, wk, 0)) return 1;
  if (res[3]) {
    res[3][0] = (casadi_real)iters;
    /* diag qp_status: 2 block cap, 3 step budget, -1 infeasible, -2 non-finite data */
    if (st != 0) res[3][2] = st == 1 ? 2.0 : (st == 2 ? 3.0 : (casadi_real)st);
  }
  return 0;
}
"""


def dense_mpc_law(mpc, name: str | None = None, cap: int = DEFAULT_CAP, viol_tol: float = 1e-5,
                  budget: int | None = DEFAULT_BUDGET) -> DenseMPCLaw:
    """The condensed dense active-set form of ``mpc``'s step (``viol_tol``: ``post``'s
    acceptance bound on the sparse rows, scaled units, as the qrqp form; ``cap`` per
    block, ``budget`` per step over the blocks)."""
    base = mpc.casadi_law(name=name, viol_tol=viol_tol)
    return DenseMPCLaw(base, range(mpc.qp.m_dyn), cap, prefix=(name or mpc.name).replace("-", "_"), budget=budget)


def stress_closed_loop(law, model: dict, *, steps: int = 400, seed: int = 0, stroke_m: float = 0.22,
                       amp_factor: float = 0.9, period_s: float = 0.24, d_max_N: float = 3000.0,
                       d_step_N: float = 4000.0) -> tuple[np.ndarray, np.ndarray]:
    r"""Saturating stress inputs ``(Y, R)`` of a masked linear MPC law on its own model.

    :math:`x_{k+1} = A x_k + B u_k + E d_k`: a square-wave position reference of
    :math:`\pm` ``amp_factor`` :math:`\times` ``stroke_m`` (through the stroke bound, every
    output in phase; half period ``period_s / 2``, so each edge drives the force and its
    rate into their bounds and the stroke bound becomes active), a seeded constant load
    :math:`d \sim U(-d_{max}, d_{max})` [N] per leg and, from the middle of the run, a load
    step of ``d_step_N`` (the masked model has no supply pressure: the step takes the
    force margin a supply drop would take). ``y = [x, d]``.
    """
    A, B, E = (np.asarray(model[k], float) for k in ("A", "B", "E"))
    C = np.asarray(model["C"], float)
    rng = np.random.default_rng(seed)
    n_out = C.shape[0]
    d0 = rng.uniform(-d_max_N, d_max_N, E.shape[1])
    n_stage = law.nr // n_out
    x = np.zeros(A.shape[0])
    s = law.initial_state(np.r_[x, d0])
    Y, R = [], []
    for k in range(int(steps)):
        t = (k + np.arange(n_stage)) * law.dt_s
        sq = np.where(np.floor(t / (0.5 * period_s)) % 2 == 0, 1.0, -1.0)
        r = (amp_factor * stroke_m * np.repeat(sq[:, None], n_out, axis=1)).ravel()
        d = d0 + (d_step_N if k >= steps // 2 else 0.0)
        y = np.r_[x, d]
        Y.append(y)
        R.append(r)
        u, s, _ = law.step(s, y, r)
        x = A @ x + B @ u + E @ d
    return np.array(Y), np.array(R)
