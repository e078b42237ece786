/* optctl dense condensed-MPC QP solver (optctl.codegen.mpc_dense): DAQP-style dual
 * active set on the least-distance form of each decoupled block, with an LDL factor of
 * the working set's Gram matrix updated on every add (one row appended) and drop (row
 * removed, trailing block restored by a rank-one update); hard iteration cap.
 *
 * Arnstrom, Bemporad & Axehill, "A dual active-set solver for embedded quadratic
 * programming using recursive LDL updates", IEEE TAC 67(8), 2022 (the LDP form, the
 * dual step and the singular-add rule); Gill, Golub, Murray & Saunders, "Methods for
 * modifying matrix factorizations", Math. Comp. 28, 1974 (the rank-one LDL update).
 *
 * Condensed QP: min 1/2 w'Hw + g'w, lo <= C w <= up, H = R'R. With v = R w + R^-T g it is
 * min 1/2 |v|^2, dl <= M v <= du (M = diag(rs) C R^-1 rows of unit norm, dl/du the
 * bounds scaled by rs and shifted by M R^-T g), w = R^-1 (v - R^-T g).
 * C99, no heap, no stdio, every loop bounded, every mutable value in the caller's
 * w/iw; the data are static const (generated). @P@ = the package prefix. */
#include <math.h>

#define @U@_DQP_INF 1e19

/* a block's data: pointers into the static const data, set per call on the stack (the
 * static table holds offsets only: no relocated pointers, so no writable data section) */
typedef struct {
  int nv, mr, v0, r0;       /* variables / rows of the block, offsets in w and in the rows */
  const double *Rinv;       /* nv x nv, upper triangular, row-major */
  const double *M;          /* mr x nv, row-major, rows of unit norm */
  const double *rs;         /* mr row scales */
} @P@_dqp_block;

/* CSR y = A x (rows n) */
static void @P@_dqp_csr(int n, const int *ip, const int *ix, const double *ax, const double *x, double *y) {
  int i, k;
  for (i = 0; i < n; ++i) {
    double s = 0.0;
    for (k = ip[i]; k < ip[i + 1]; ++k) s += ax[k] * x[ix[k]];
    y[i] = s;
  }
}

/* four independent partial sums: the row checks of every iteration are a chain of short
 * dot products, and one accumulator makes each a chain of dependent adds (latency-bound) */
static double @P@_dqp_dot(int n, const double *a, const double *b) {
  int i;
  double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
  for (i = 0; i + 3 < n; i += 4) {
    s0 += a[i] * b[i];
    s1 += a[i + 1] * b[i + 1];
    s2 += a[i + 2] * b[i + 2];
    s3 += a[i + 3] * b[i + 3];
  }
  for (; i < n; ++i) s0 += a[i] * b[i];
  return (s0 + s1) + (s2 + s3);
}

/* working set: Wi[k] row in the block, Ws[k] = +1 upper / -1 lower, L (nmax x nmax
 * unit lower, row-major, strictly lower part used), D. Append row j with sign s:
 * returns 0, or 1 when the Gram matrix would be singular (nothing changed; r holds
 * (A_W A_W')^-1 A_W a_j). */
static int @P@_dqp_add(const @P@_dqp_block *B, int nmax, int nW, const long long *Wi, const double *Ws,
                       double *L, double *D, int j, double s, double *r) {
  int k, i;
  const double *mj = B->M + (long)j * B->nv;
  double dnew = @P@_dqp_dot(B->nv, mj, mj);
  for (k = 0; k < nW; ++k) {  /* forward solve L c = A_W a_j */
    double c = s * Ws[k] * @P@_dqp_dot(B->nv, mj, B->M + (long)Wi[k] * B->nv);
    for (i = 0; i < k; ++i) c -= L[k * nmax + i] * r[i];
    r[k] = c;
  }
  for (k = 0; k < nW; ++k) dnew -= r[k] * r[k] / D[k];
  if (!(dnew > 1e-10) || nW >= B->nv) {  /* singular (or full): r = (L D L')^-1 A_W a_j */
    for (k = 0; k < nW; ++k) r[k] /= D[k];
    for (k = nW - 1; k >= 0; --k)
      for (i = k + 1; i < nW; ++i) r[k] -= L[i * nmax + k] * r[i];
    return 1;
  }
  for (k = 0; k < nW; ++k) L[nW * nmax + k] = r[k] / D[k];
  D[nW] = dnew;
  return 0;
}

/* drop position p of the working set (size nW): shift, then rank-one update of the
 * trailing factor with D[p] and the old column p (Gill et al. 1974, method C1) */
static void @P@_dqp_drop(int nmax, int nW, long long *Wi, double *Ws, double *lam, double *L, double *D,
                         int p, double *z) {
  int i, j;
  double alpha = D[p];
  for (i = p + 1; i < nW; ++i) z[i - 1] = L[i * nmax + p];
  for (i = p + 1; i < nW; ++i) {
    for (j = 0; j < p; ++j) L[(i - 1) * nmax + j] = L[i * nmax + j];
    for (j = p + 1; j < i; ++j) L[(i - 1) * nmax + j - 1] = L[i * nmax + j];
    D[i - 1] = D[i];
    Wi[i - 1] = Wi[i];
    Ws[i - 1] = Ws[i];
    lam[i - 1] = lam[i];
  }
  for (j = p; j < nW - 1; ++j) {
    double pj = z[j], dj = D[j] + alpha * pj * pj, beta = pj * alpha / dj;
    alpha = D[j] * alpha / dj;
    D[j] = dj;
    for (i = j + 1; i < nW - 1; ++i) {
      z[i] -= pj * L[i * nmax + j];
      L[i * nmax + j] += beta * z[i];
    }
  }
}

/* one block: returns 0 optimal, 1 iteration cap, -1 infeasible. in: dl, du (block rows),
 * flag[i] (bit 1: no lower, bit 2: no upper); in/out: ws[i] (0 / +1 / -1, warm start in,
 * optimal working set out), lamo[i] (signed multiplier out); v out (nv). */
static int @P@_dqp_ldp(const @P@_dqp_block *B, int nmax, int cap, const double *dl, const double *du,
                       const long long *flag, long long *wsr, double *lamo, double *v, int *iters, double *wk, long long *Wi) {
  int nv = B->nv, mr = B->mr, nW = 0, i, k, it = 0, pend = -1;
  double *L = wk, *D = L + nmax * nmax, *lam = D + nmax, *ls = lam + nmax, *r = ls + nmax, *Ws = r + nmax;
  double pend_s = 0.0, pend_lam = 0.0;
  for (i = 0; i < mr && nW < nv; ++i) {  /* warm start: the shifted working set, if independent */
    if (wsr[i] == 0) continue;
    if ((wsr[i] > 0 && (flag[i] & 2)) || (wsr[i] < 0 && (flag[i] & 1))) { wsr[i] = 0; continue; }
    if (@P@_dqp_add(B, nmax, nW, Wi, Ws, L, D, i, (double)wsr[i], r)) { wsr[i] = 0; continue; }
    Wi[nW] = i; Ws[nW] = (double)wsr[i]; lam[nW] = 0.0; ++nW;
  }
  for (i = 0; i < mr; ++i) if (wsr[i] != 0) {
    int in = 0;
    for (k = 0; k < nW; ++k) if (Wi[k] == i) in = 1;
    if (!in) wsr[i] = 0;
  }
  for (;;) {
    if (it >= cap) { *iters += it; return 1; }
    ++it;
    if (pend >= 0) {  /* re-add the constraint of a singular step */
      if (@P@_dqp_add(B, nmax, nW, Wi, Ws, L, D, pend, pend_s, r) == 0) {
        Wi[nW] = pend; Ws[nW] = pend_s; lam[nW] = pend_lam; wsr[pend] = (long long)pend_s; ++nW; pend = -1;
        continue;
      }
      { double t = -1.0; int blk = -1;
        for (k = 0; k < nW; ++k) if (r[k] > 0.0 && (t < 0.0 || lam[k] / r[k] < t)) { t = lam[k] / r[k]; blk = k; }
        if (blk < 0) { *iters += it; return -1; }
        for (k = 0; k < nW; ++k) lam[k] -= t * r[k];
        pend_lam += t;
        wsr[Wi[blk]] = 0;
        @P@_dqp_drop(nmax, nW, Wi, Ws, lam, L, D, blk, r);
        --nW;
      }
      continue;
    }
    for (k = 0; k < nW; ++k) {  /* lambda* = (L D L')^-1 (-b_W) */
      double c = -Ws[k] * (Ws[k] > 0 ? du[Wi[k]] : dl[Wi[k]]);
      for (i = 0; i < k; ++i) c -= L[k * nmax + i] * ls[i];
      ls[k] = c;
    }
    for (k = 0; k < nW; ++k) ls[k] /= D[k];
    for (k = nW - 1; k >= 0; --k)
      for (i = k + 1; i < nW; ++i) ls[k] -= L[i * nmax + k] * ls[i];
    { int blk = -1; double t = 2.0;
      for (k = 0; k < nW; ++k) if (ls[k] < 0.0) {
        double tk = lam[k] / (lam[k] - ls[k]);
        if (tk < t) { t = tk; blk = k; }
      }
      if (blk >= 0) {  /* dual step to the first blocking multiplier, drop it */
        for (k = 0; k < nW; ++k) lam[k] += t * (ls[k] - lam[k]);
        wsr[Wi[blk]] = 0;
        @P@_dqp_drop(nmax, nW, Wi, Ws, lam, L, D, blk, r);
        --nW;
        continue;
      }
    }
    for (k = 0; k < nW; ++k) lam[k] = ls[k];
    for (i = 0; i < nv; ++i) v[i] = 0.0;  /* v = -A_W' lambda */
    for (k = 0; k < nW; ++k) {
      const double *mk = B->M + (long)Wi[k] * nv;
      double c = Ws[k] * lam[k];
      for (i = 0; i < nv; ++i) v[i] -= c * mk[i];
    }
    { int jmax = -1; double vmax = 0.0, smax = 0.0;
      for (i = 0; i < mr; ++i) {
        double a, e;
        if (wsr[i] != 0) continue;
        a = @P@_dqp_dot(nv, B->M + (long)i * nv, v);
        if (!(flag[i] & 2)) {
          e = a - du[i];
          if (e > 1e-9 * (1.0 + fabs(du[i])) && e > vmax) { vmax = e; jmax = i; smax = 1.0; }
        }
        if (!(flag[i] & 1)) {
          e = dl[i] - a;
          if (e > 1e-9 * (1.0 + fabs(dl[i])) && e > vmax) { vmax = e; jmax = i; smax = -1.0; }
        }
      }
      if (jmax < 0) break;  /* primal feasible: optimal */
      if (@P@_dqp_add(B, nmax, nW, Wi, Ws, L, D, jmax, smax, r) == 0) {
        Wi[nW] = jmax; Ws[nW] = smax; lam[nW] = 0.0; wsr[jmax] = (long long)smax; ++nW;
      } else {
        pend = jmax; pend_s = smax; pend_lam = 0.0;
        { double t = -1.0; int blk = -1;
          for (k = 0; k < nW; ++k) if (r[k] > 0.0 && (t < 0.0 || lam[k] / r[k] < t)) { t = lam[k] / r[k]; blk = k; }
          if (blk < 0) { *iters += it; return -1; }
          for (k = 0; k < nW; ++k) lam[k] -= t * r[k];
          pend_lam = t;
          wsr[Wi[blk]] = 0;
          @P@_dqp_drop(nmax, nW, Wi, Ws, lam, L, D, blk, r);
          --nW;
        }
      }
    }
  }
  for (i = 0; i < mr; ++i) lamo[i] = 0.0;
  for (k = 0; k < nW; ++k) lamo[Wi[k]] = Ws[k] * lam[k];
  *iters += it;
  return 0;
}
