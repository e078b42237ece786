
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

/* ---- optctl split-RTI preparation: condensing and factorisation (optctl.codegen.nmpc_dense) --
 * In: pd's wbar (the shifted plan, scaled nodes s_k = x_k / S and inputs u_k), ys, abc (per
 * stage k: A_k (4x4, column-major), B_k, c_k = Phi(S s_k, u_k)/S - s_{k+1}: the CasADi
 * Jacobians of the RK4 map along wbar), the controller state x (u_prev) and the reference r.
 * Condensing: ds_k = P_k ds0 + G_k du + e_k (P_0 = I, G_0 = 0, e_0 = 0;
 * P_{k+1} = A_k P_k, G_{k+1} = A_k G_k + B_k e_k', e_{k+1} = A_k e_k + c_k). Every
 * least-squares residual is rho_i = r0_i + ju_i' du + j0_i' ds0, so H = sum ju ju',
 * g0 = sum ju r0, F = sum ju j0'. Rows: valve bounds on u_k, stroke bounds on x_L of nodes
 * 1..N (C row G_k[0,:], K row P_k[0,:]). Then H = R'R (Cholesky), R^-1, M = diag(rs) C R^-1.
 * Out: the rest of pd; a non-positive pivot leaves NaN (the QP then reports non-finite
 * data: fallback). Work: w @U@_RTI_SZ_WC doubles. */
static void @P@_rti_rows(double cj, const double *Grow, const double *Prow, double r0, int nz, double *H,
                         double *g0, double *F, double *ju) {
  int i, j;
  for (i = 0; i < nz; ++i) ju[i] = cj * Grow[i * 4];  /* G is 4 x NV column-major: row 0 stride 4 */
  for (i = 0; i < nz; ++i) {
    for (j = 0; j < nz; ++j) H[i * @NV@ + j] += ju[i] * ju[j];
    g0[i] += ju[i] * r0;
    for (j = 0; j < @NS@; ++j) F[i * @NS@ + j] += ju[i] * cj * Prow[j * 4];  /* P column-major */
  }
}

int @P@_rti_condense(const double *x, const double *r, double *pd, double *w) {
  const double *wb = pd + @OFF_WBAR@, *abc = pd + @OFF_ABC@;
  double *Rinv = pd + @OFF_RINV@, *M = pd + @OFF_M@, *rs = pd + @OFF_RS@, *g0 = pd + @OFF_G0@, *F = pd + @OFF_F@;
  double *bl = pd + @OFF_BL@, *bu = pd + @OFF_BU@, *K = pd + @OFF_K@;
  static const double sc[@NS@] = {@SCALE@};
  double *Pm = w, *Pn = Pm + 16, *G = Pn + 16, *Gn = G + 4 * @NV@, *e = Gn + 4 * @NV@, *en = e + 4;
  double *H = en + 4, *Rm = H + @NV@ * @NV@, *ju = Rm + @NV@ * @NV@;
  double cost = 0.0, def = 0.0, u_prev = x[@IUPREV@];
  int i, j, k, q, ok = 1;
  for (i = 0; i < 16; ++i) Pm[i] = (i % 5 == 0) ? 1.0 : 0.0;
  for (i = 0; i < 4 * @NV@; ++i) G[i] = 0.0;
  for (i = 0; i < 4; ++i) e[i] = 0.0;
  for (i = 0; i < @NV@ * @NV@; ++i) H[i] = 0.0;
  for (i = 0; i < @NV@; ++i) g0[i] = 0.0;
  for (i = 0; i < @NV@ * @NS@; ++i) F[i] = 0.0;
  for (i = 0; i < @MR@ * @NS@; ++i) K[i] = 0.0;
  for (i = 0; i < @MR@ * @NV@; ++i) M[i] = 0.0;  /* C rows first, then C R^-1 in place */
  for (k = 0; k <= @NV@; ++k) {
    const double *sk = wb + 5 * k;
    double rk = @PREVIEW@ ? r[k] : r[0], vr, qx = k < @NV@ ? @SQX@ : @SQXN@, qv = k < @NV@ ? @SQV@ : @SQVN@, rb;
    if (@PREVIEW@) vr = k < @NV@ ? (r[k + 1] - r[k]) / @DT@ : (r[k] - r[k - 1]) / @DT@;
    else vr = 0.0;
    rb = qx * (sc[0] * sk[0] - rk);  /* position residual */
    cost += 0.5 * rb * rb;
    @P@_rti_rows(qx * sc[0], G, Pm, rb + qx * sc[0] * e[0], k, H, g0, F, ju);
    rb = qv * (sc[1] * sk[1] - vr);  /* velocity residual */
    cost += 0.5 * rb * rb;
    @P@_rti_rows(qv * sc[1], G + 1, Pm + 1, rb + qv * sc[1] * e[1], k, H, g0, F, ju);
    if (k >= 1) {  /* stroke row of node k */
      int row = @NV@ + k - 1;
      for (j = 0; j < k; ++j) M[row * @NV@ + j] = G[j * 4];
      for (j = 0; j < @NS@; ++j) K[row * @NS@ + j] = Pm[j * 4];
      bl[row] = @LOX@ - sk[0] - e[0];
      bu[row] = @HIX@ - sk[0] - e[0];
    }
    if (k == @NV@) break;
    {
      const double *A = abc + 24 * k, *B = A + 16, *c = A + 20;
      double uk = sk[4], ukm1 = k > 0 ? wb[5 * (k - 1) + 4] : u_prev;
      rb = @SQU@ * uk;  /* valve residual */
      cost += 0.5 * rb * rb;
      H[k * @NV@ + k] += @SQU@ * @SQU@;
      g0[k] += @SQU@ * rb;
      rb = @SQDU@ * (uk - ukm1);  /* valve increment residual */
      cost += 0.5 * rb * rb;
      H[k * @NV@ + k] += @SQDU@ * @SQDU@;
      g0[k] += @SQDU@ * rb;
      if (k > 0) {
        H[(k - 1) * @NV@ + k - 1] += @SQDU@ * @SQDU@;
        H[k * @NV@ + k - 1] -= @SQDU@ * @SQDU@;
        H[(k - 1) * @NV@ + k] -= @SQDU@ * @SQDU@;
        g0[k - 1] -= @SQDU@ * rb;
      }
      M[k * @NV@ + k] = 1.0;  /* valve row k: C row e_k */
      bl[k] = -@UMAX@ - uk;
      bu[k] = @UMAX@ - uk;
      for (i = 0; i < 4; ++i) {  /* P+ = A P, G+ = A G + B e_k', e+ = A e + c (column-major) */
        for (j = 0; j < 4; ++j) {
          double s = 0.0;
          for (q = 0; q < 4; ++q) s += A[q * 4 + i] * Pm[j * 4 + q];
          Pn[j * 4 + i] = s;
        }
        for (j = 0; j < k; ++j) {
          double s = 0.0;
          for (q = 0; q < 4; ++q) s += A[q * 4 + i] * G[j * 4 + q];
          Gn[j * 4 + i] = s;
        }
        Gn[k * 4 + i] = B[i];
        {
          double s = c[i];
          for (q = 0; q < 4; ++q) s += A[q * 4 + i] * e[q];
          en[i] = s;
        }
        if (fabs(c[i]) > def || c[i] != c[i]) def = c[i] != c[i] ? NAN : fabs(c[i]);
      }
      for (i = 0; i < 16; ++i) Pm[i] = Pn[i];
      for (i = 0; i < 4 * (k + 1); ++i) G[i] = Gn[i];
      for (i = 0; i < 4; ++i) e[i] = en[i];
    }
  }
  pd[@OFF_COST@] = cost;
  pd[@OFF_DYN_DEF@] = def;
  for (j = 0; j < @NV@ && ok; ++j) {  /* H = R'R, R upper (row-major) */
    double d = H[j * @NV@ + j];
    for (q = 0; q < j; ++q) d -= Rm[q * @NV@ + j] * Rm[q * @NV@ + j];
    if (!(d > 0.0)) { ok = 0; break; }
    Rm[j * @NV@ + j] = sqrt(d);
    for (i = j + 1; i < @NV@; ++i) {
      double t = H[j * @NV@ + i];
      for (q = 0; q < j; ++q) t -= Rm[q * @NV@ + j] * Rm[q * @NV@ + i];
      Rm[j * @NV@ + i] = t / Rm[j * @NV@ + j];
    }
  }
  if (!ok) {
    for (i = 0; i < @NV@ * @NV@; ++i) Rinv[i] = NAN;
    return 1;
  }
  for (i = 0; i < @NV@ * @NV@; ++i) Rinv[i] = 0.0;
  for (j = 0; j < @NV@; ++j) {  /* R^-1 by columns: R x = e_j */
    Rinv[j * @NV@ + j] = 1.0 / Rm[j * @NV@ + j];
    for (i = j - 1; i >= 0; --i) {
      double s = 0.0;
      for (q = i + 1; q <= j; ++q) s += Rm[i * @NV@ + q] * Rinv[q * @NV@ + j];
      Rinv[i * @NV@ + j] = -s / Rm[i * @NV@ + i];
    }
  }
  for (i = 0; i < @MR@; ++i) {  /* M = diag(rs) C R^-1, rows of unit norm */
    double *mi = M + (long)i * @NV@, nrm = 0.0;
    for (j = 0; j < @NV@; ++j) ju[j] = mi[j];
    for (j = 0; j < @NV@; ++j) {
      double s = 0.0;
      for (q = 0; q <= j; ++q) s += ju[q] * Rinv[q * @NV@ + j];
      mi[j] = s;
      nrm += s * s;
    }
    nrm = sqrt(nrm);
    rs[i] = 1.0 / (nrm > 1e-300 ? nrm : 1e-300);
    for (j = 0; j < @NV@; ++j) mi[j] *= rs[i];
  }
  return 0;
}

/* ---- optctl split-RTI feedback, after the QP: command, plan update, fallback --------------
 * ok (QP solved, finite du and lam): plan w+ = wbar + dw (ds_0 = y/S - s0bar, then
 * ds_{k+1} = A_k ds_k + B_k du_k + c_k), multipliers [0 (dynamics), lam], u = clip(u_0^+),
 * status OK, diag = [iters, cost, 0, 0, defect]. Otherwise the fallback of the qrqp form
 * (optctl.mpc.nonlinear._rti_casadi_law): while a plan is valid and fewer than N consecutive
 * failures occurred, the shifted plan and its first command, else the stored plan kept, the
 * centred valve u = 0 and the plan marked invalid; status FALLBACK, diag[2] = 2 (cap) / -1
 * (infeasible) / -2 (non-finite), diag[3] = consecutive failures. */
int @P@_rti_post(const double *x, const double *y, const double *pd, const double *qr, double *u, double *xn,
                 double *st, double *diag) {
  const double *wb = pd + @OFF_WBAR@, *ys = pd + @OFF_YS@, *abc = pd + @OFF_ABC@, *du = qr, *lam = qr + @NV@;
  static const double sc[@NS@] = {@SCALE@};
  double code = qr[@NV@ + @MR@], iters = qr[@NV@ + @MR@ + 1], defect = pd[@OFF_DYN_DEF@];
  double fails1 = x[@IFAILS@] + 1.0, ds[4], dn[4];
  int ok = code == 0.0, i, k, q;
  for (i = 0; i < @NV@ + @MR@; ++i) if (!(fabs(qr[i]) <= 1.79769313486231570e308)) ok = 0;
  for (i = 0; i < 4; ++i) {
    double d = fabs(y[i] / sc[i] - wb[i]);
    defect = d > defect ? d : defect;
  }
  if (ok) {
    for (i = 0; i < 4; ++i) { ds[i] = y[i] / sc[i] - wb[i]; xn[i] = wb[i] + ds[i]; }
    for (k = 0; k < @NV@; ++k) {
      const double *A = abc + 24 * k, *B = A + 16, *c = A + 20;
      xn[5 * k + 4] = wb[5 * k + 4] + du[k];
      for (i = 0; i < 4; ++i) {
        double s = 0.0;
        for (q = 0; q < 4; ++q) s += A[q * 4 + i] * ds[q];
        dn[i] = s + B[i] * du[k] + c[i];
      }
      for (i = 0; i < 4; ++i) { ds[i] = dn[i]; xn[5 * (k + 1) + i] = wb[5 * (k + 1) + i] + ds[i]; }
    }
    for (i = 0; i < @NG@; ++i) xn[@NWV@ + i] = 0.0;
    for (i = 0; i < @MR@; ++i) xn[@NWV@ + @NG@ + i] = lam[i];
    *u = fmin(fmax(xn[@IU0@], -@UMAX@), @UMAX@);
    xn[@IUPREV@] = *u;
    xn[@IVALID@] = 1.0;
    xn[@IFAILS@] = 0.0;
    *st = @ST_OK@;
    diag[2] = 0.0;
    diag[3] = 0.0;
  } else {
    int use_plan = x[@IVALID@] > 0.5 && fails1 < (double)@NV@;
    for (i = 0; i < @NWV@; ++i) xn[i] = use_plan ? wb[i] : x[i];
    for (i = 0; i < @NG@; ++i) xn[@NWV@ + i] = use_plan ? 0.0 : x[@NWV@ + i];
    for (i = 0; i < @MR@; ++i) xn[@NWV@ + @NG@ + i] = use_plan ? ys[i] : x[@NWV@ + @NG@ + i];
    *u = use_plan ? fmin(fmax(wb[@IU0@], -@UMAX@), @UMAX@) : 0.0;
    xn[@IUPREV@] = *u;
    xn[@IVALID@] = use_plan ? 1.0 : 0.0;
    xn[@IFAILS@] = fails1;
    *st = @ST_FALLBACK@;
    diag[2] = code == 0.0 ? -2.0 : (code == 1.0 ? 2.0 : code);
    diag[3] = fails1;
  }
  xn[@IK@] = x[@IK@] + 1.0;
  xn[@IRHO@] = x[@IRHO@];
  diag[0] = iters;
  diag[1] = pd[@OFF_COST@];
  diag[4] = defect;
  return 0;
}
