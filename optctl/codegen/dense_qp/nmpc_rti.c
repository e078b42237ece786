
/* ---- optctl split-RTI feedback QP (optctl.codegen.nmpc_dense) ----------------------------
 * The condensed input-only QP of one real-time iteration, prepared by @P@_prep (CasADi
 * generated: linearisation, condensing, H = R'R, R^-1, M = diag(rs) C R^-1) into pd, is
 * completed with the measurement and solved here:
 *   ds0 = y[0..NS-1] / S - s0bar,  g = g0 + F ds0,  gt = R^-T g,
 *   dl = (bl0 - K ds0) rs + M gt,  du = (bu0 - K ds0) rs + M gt,
 *   min 1/2 |v|^2  s.t.  dl <= M v <= du   (@P@_dqp_ldp, warm start: signs of pd's ys),
 *   du_opt = R^-1 (v - gt),  lam = rs .* lamo.
 * qpres = [du (NV), lam (MR), code, iters]; code: 0 solved, 1 iteration cap, -1
 * infeasible, -2 non-finite data (du, lam NaN unless 0). Work: w @U@_RTI_SZ_W doubles,
 * iw @U@_RTI_SZ_IW long longs, both caller-owned. */
int @P@_rti_qp(const double *y, const double *pd, double *qpres, double *w, long long *iw) {
  const double *s0 = pd + @OFF_WBAR@, *ysg = pd + @OFF_YS@, *Rinv = pd + @OFF_RINV@, *M = pd + @OFF_M@;
  const double *rs = pd + @OFF_RS@, *g0 = pd + @OFF_G0@, *F = pd + @OFF_F@, *bl0 = pd + @OFF_BL@;
  const double *bu0 = pd + @OFF_BU@, *K = pd + @OFF_K@;
  static const double sc[@NS@] = {@SCALE@};
  double *ds0 = w, *g = ds0 + @NS@, *gt = g + @NV@, *dl = gt + @NV@, *du = dl + @MR@, *v = du + @MR@;
  double *lamo = v + @NV@, *wk = lamo + @MR@;
  long long *Wi = iw, *flag = Wi + @NV@, *wsr = flag + @MR@;
  @P@_dqp_block blk_;
  int i, j, k, st = 0, iters = 0;
  void (*keep)(int, const int *, const int *, const double *, const double *, double *) = @P@_dqp_csr;
  (void)keep; /* the sparse product of dqp.c is not needed here */
  for (i = 0; i < @NPD_QP@; ++i)  /* every datum the QP reads */
    if (!(fabs(pd[@OFF_RINV@ + i]) < @U@_DQP_INF)) st = -2;
  for (i = 0; i < @NS@; ++i) {
    if (!(fabs(y[i]) < @U@_DQP_INF) || !(fabs(s0[i]) < @U@_DQP_INF)) st = -2;
    ds0[i] = y[i] / sc[i] - s0[i];
  }
  if (st == 0) {
    for (j = 0; j < @NV@; ++j) {  /* g = g0 + F ds0 (F row-major NV x NS) */
      double s = g0[j];
      for (k = 0; k < @NS@; ++k) s += F[j * @NS@ + k] * ds0[k];
      g[j] = s;
    }
    for (j = 0; j < @NV@; ++j) {  /* gt = R^-T g */
      double s = 0.0;
      for (k = 0; k <= j; ++k) s += Rinv[k * @NV@ + j] * g[k];
      gt[j] = s;
    }
    for (i = 0; i < @MR@; ++i) {
      double o = 0.0, sh = @P@_dqp_dot(@NV@, M + (long)i * @NV@, gt);
      for (k = 0; k < @NS@; ++k) o += K[i * @NS@ + k] * ds0[k];
      dl[i] = (bl0[i] - o) * rs[i] + sh;
      du[i] = (bu0[i] - o) * rs[i] + sh;
      flag[i] = 0;
      wsr[i] = ysg[i] > 0.0 ? 1 : (ysg[i] < 0.0 ? -1 : 0);
    }
    blk_.nv = @NV@; blk_.mr = @MR@; blk_.v0 = 0; blk_.r0 = 0;
    blk_.Rinv = Rinv; blk_.M = M; blk_.rs = rs;
    st = @P@_dqp_ldp(&blk_, @NV@, @CAP@, dl, du, flag, wsr, lamo, v, &iters, wk, Wi);
  }
  if (st != 0) {
    for (i = 0; i < @NV@ + @MR@; ++i) qpres[i] = NAN;
  } else {
    for (j = 0; j < @NV@; ++j) {  /* du = R^-1 (v - gt) */
      double s = 0.0;
      for (k = j; k < @NV@; ++k) s += Rinv[j * @NV@ + k] * (v[k] - gt[k]);
      qpres[j] = s;
    }
    for (i = 0; i < @MR@; ++i) qpres[@NV@ + i] = lamo[i] * rs[i];
  }
  qpres[@NV@ + @MR@] = (double)st;
  qpres[@NV@ + @MR@ + 1] = (double)iters;
  return st;
}
