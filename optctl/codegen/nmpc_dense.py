r"""Split real-time iteration of :class:`optctl.mpc.nonlinear.HydraulicNMPC` on the condensed dense QP path.

One RTI step (Diehl, Bock & Schlöder, SIAM J. Control Optim. 43 (2005); Gros et al.,
Int. J. Control 93 (2020), Alg. 1) in two phases:

*Preparation* (no measurement of the piston state needed; CasADi SX, generated C):

1. :math:`\bar w` = the stored plan shifted by one interval (exactly
   :meth:`~optctl.mpc.nonlinear.HydraulicNMPC.shift`), or without a plan the centred-valve
   simulation of the latest measurement; the shifted bound multipliers give the warm
   start (their signs: the previous working set);
2. linearise the scaled dynamics along :math:`\bar w`,
   :math:`\Delta s_{k+1} = A_k \Delta s_k + B_k \Delta u_k + c_k` (CasADi Jacobians of the
   RK4 map, :math:`c_k` the shooting gaps);
3. condense: :math:`\Delta s_k = P_k \Delta s_0 + G_k \Delta u + e_k`. The cost is the
   Gauss–Newton least squares :math:`\tfrac12\|\rho(\bar w) + J_\rho \Delta w\|^2`
   (:math:`J_\rho` constant: the residuals are linear in :math:`w`), so with
   :math:`J_u = J_\rho T_u`, :math:`J_0 = J_\rho T_0`,
   :math:`r_e = \rho(\bar w) + J_\rho t_e` the input-only QP in :math:`\Delta u\in\mathbb R^N` is

   .. math::

       \min \tfrac12 \Delta u^\top H \Delta u + (g_0 + F \Delta s_0)^\top \Delta u,\quad
       b_l - K\Delta s_0 \le C \Delta u \le b_u - K\Delta s_0,

   :math:`H = J_u^\top J_u`, :math:`g_0 = J_u^\top r_e`, :math:`F = J_u^\top J_0`; the
   :math:`2N` rows are the valve bounds on :math:`u_k` and the stroke bounds on
   :math:`x_{L,k}`, :math:`k = 1..N` (rows of :math:`G_k`);
4. factorise: :math:`H = R^\top R` (Cholesky, unrolled in SX), :math:`R^{-1}`,
   :math:`M = \mathrm{diag}(r_s) C R^{-1}` with unit rows (the least-distance form of
   :mod:`optctl.codegen.mpc_dense`).

*Feedback* (on the measurement :math:`\hat x`): :math:`\Delta s_0 = S^{-1}\hat x - \bar s_0`,
the gradient and the bound offsets, then the warm-started dense dual active-set QP of
:mod:`optctl.codegen.mpc_dense` (``dense_qp/dqp.c``, ``<P>_dqp_ldp``; hard iteration cap)
and the command :math:`u = \mathrm{clip}(\bar u_0 + \Delta u_0)`; the plan update
(:math:`\Delta s` by the linear recursion) follows in the same call.

A QP at the cap, infeasible (the stroke bound cannot hold) or with non-finite data
returns no solution: status ``FALLBACK`` with the shifted plan's first command (or the
centred valve after :math:`N` consecutive failures / without a plan), exactly the
policy of the qrqp form (:func:`optctl.mpc.nonlinear._rti_casadi_law`).
``diag = [qp_iter, nlp_cost, qp_status, fallback_count, defect]`` with ``qp_status`` 0
solved, 2 iteration cap, -1 infeasible, -2 non-finite data.

The Python form :class:`DenseRTILaw` runs the same generated C QP through ctypes between
the CasADi phases, so the package equals it to rounding. The package
(:meth:`DenseRTILaw.codegen_core`) adds to the generic API ``<P>_prepare(ws, y, r)``
and ``<P>_feedback(ws, y, u, info)`` (``<P>_core.h``); ``<P>_step`` is the two in one.
"""

from __future__ import annotations

import ctypes
import os
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from optctl.exceptions import CodegenError, ConfigError
from optctl.protocol import CasadiLaw, Status

__all__ = ["DenseRTILaw", "dense_rti_law", "nmpc_rti_target", "DEFAULT_RTI_CAP"]

#: Iteration cap of the dense RTI QP (one block: N = 20 inputs, 2N two-sided rows).
#: Measured (N = 20, no cap): the target's 3 Hz sine and the 20 mm step runs need at most 21
#: (the cold start; p99 10), the stress run (:func:`optctl.mpc.nonlinear.nmpc_stress_trajectory`,
#: 1200 steps, seeds 0 and 1) at most 52 (p99 14 / 19) with the stroke bound active. The QP
#: costs 3.5 + 0.41 us per iteration (-O2, best of 30 calls, 900 instances, residual <= 1.1
#: us), so the cap of 100 (about 2x the worst measured) bounds a capped feedback QP by
#: about 46 us (feedback goal 80 us). Was 60 (3N; only 8 above the stress run's worst).
DEFAULT_RTI_CAP = 100
_DIR = Path(__file__).with_name("dense_qp")


def _chol_upper(H: ca.SX) -> list[list]:
    """``R`` (upper, rows of SX scalars) with ``H = R'R`` (unrolled; NaN if not PD)."""
    n = H.shape[0]
    R = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    for j in range(n):
        s = H[j, j]
        for k in range(j):
            s = s - R[k][j] * R[k][j]
        R[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            t = H[j, i]
            for k in range(j):
                t = t - R[k][j] * R[k][i]
            R[j][i] = t / R[j][j]
    return R


def _inv_upper(R: list[list]) -> ca.SX:
    """``R^-1`` of an upper-triangular ``R`` (back substitution, SX)."""
    n = len(R)
    X = [[ca.SX(0) for _ in range(n)] for _ in range(n)]
    for j in range(n):  # column j of R^-1: R x = e_j, x_i = 0 for i > j
        X[j][j] = 1.0 / R[j][j]
        for i in range(j - 1, -1, -1):
            s = ca.SX(0)
            for k in range(i + 1, j + 1):
                s = s + R[i][k] * X[k][j]
            X[i][j] = -s / R[i][i]
    return ca.vertcat(*[ca.horzcat(*row) for row in X])


class DenseRTILaw(CasadiLaw):
    r"""Split RTI of a :class:`~optctl.mpc.nonlinear.HydraulicNMPC` (module docstring).

    Parameters
    ----------
    nmpc : HydraulicNMPC
        ``solver="rti"``.
    cap : int
        Active-set iteration cap of the QP; the default :data:`DEFAULT_RTI_CAP` (100) is
        about twice the worst step measured on the stress run (see there).
    name : str
        Law name and C prefix.

    Notes
    -----
    ``function`` is the fallback graph (the same preparation and plan update with "no
    QP solution"): names, sizes and hashing; :meth:`step` runs the dense QP.
    Phases as functions: :meth:`prepare` ``(x, y, r) -> pd`` and :meth:`feedback`
    ``(x, y, pd) -> (u, x_next, status, diag)``.
    """

    fusable = False

    def __init__(self, nmpc, cap: int = DEFAULT_RTI_CAP, name: str = "nmpc_rti") -> None:
        if nmpc.solver != "rti":
            raise ConfigError(f"{nmpc.name}: the dense RTI needs solver='rti', got {nmpc.solver!r}")
        if int(cap) < 1:
            raise ConfigError(f"dense RTI: cap must be >= 1, got {cap}")
        self.nmpc = nmpc
        self.cap = int(cap)
        self.N = N = nmpc.N
        self._build()
        fb = self._fallback_graph(name)
        x_names = ([f"w{i}" for i in range(nmpc.nw)] + [f"lam{i}" for i in range(nmpc.m_qp)]
                   + ["u_prev", "valid", "fails", "k", "rho"])
        super().__init__(name, fb, nmpc.dt_s, nmpc.initial_state(), np.zeros(0),
                         init=lambda y0: nmpc.initial_state(y0), y_names=nmpc.y_names,
                         r_names=tuple(f"xL_ref{k}" for k in range(nmpc.nr)), u_names=nmpc.u_names,
                         diag_names=nmpc.diag_names, x_names=x_names)
        self.fallback_function = fb
        self._solver = None
        self._c = None
        self.codegen_tolerance = (1e-9, 1e-10)
        _ = N

    # the design's plant data and cost, for closed loops and benches
    @property
    def cyl(self):
        return self.nmpc.cyl

    @property
    def m_kg(self) -> float:
        return self.nmpc.m_kg

    def stage_cost(self, x, u: float, u_prev: float, r: float, vr: float) -> float:
        """:meth:`HydraulicNMPC.stage_cost` of the design."""
        return self.nmpc.stage_cost(x, u, u_prev, r, vr)

    # ------------------------------------------------------------------ graphs
    def _build(self) -> None:
        nm = self.nmpc
        N, nw, ng, m, st = nm.N, nm.nw, nm.n_g, nm.m_qp, 5
        nb = len(nm._bidx)
        self.nv, self.mr, self.ns = N, nb, 4
        S = ca.DM(nm.sx)
        sl = nm._sl
        X = ca.SX.sym("x", nm.nx)
        Y = ca.SX.sym("y", nm.ny)
        R = ca.SX.sym("r", nm.nr)
        w_prev, lam_prev = X[sl["w"]], X[sl["lam"]]
        Fd = Y[4]
        # 1. shift (HydraulicNMPC.shift) or the initial plan
        iw = np.arange(nw)
        iws = iw.copy()
        iws[: N * st - st] = iw[st : N * st]
        iws[(N - 1) * st : (N - 1) * st + 4] = iw[N * st : N * st + 4]
        iws[nm._iu[N - 1]] = iw[nm._iu[N - 1]]
        xN = nm.Phi(w_prev[N * st : N * st + 4] * S, w_prev[nm._iu[N - 1]], Fd) / S
        w_sh = ca.vertcat(w_prev[[int(i) for i in iws[: N * st]]], xN)
        lb = lam_prev[ng:]  # bound multipliers: [u_0..u_{N-1}, xL_1..xL_N]
        h = nb // 2
        ils = np.arange(nb)
        ils[: h - 1] = np.arange(1, h)
        ils[h : nb - 1] = np.arange(h + 1, nb)
        ys_sh = lb[[int(i) for i in ils]]
        self.shift_fn = ca.Function("rti_shift", [X, Y], [w_sh, ys_sh], ["x", "y"], ["wbar", "ys"])
        xk, parts = Y[:4], []
        for k in range(N):
            parts += [xk / S, ca.SX(0)]
            xk = nm.Phi(xk, 0.0, Fd)
        self.init_fn = ca.Function("rti_init", [X, Y], [ca.vertcat(*parts, xk / S), ca.SX.zeros(nb)],
                                   ["x", "y"], ["wbar", "ys"])
        # 2.-4. linearise, condense, factorise
        wb, ys = ca.SX.sym("wbar", nw), ca.SX.sym("ys", nb)
        s_, u_, d_ = ca.SX.sym("s", 4), ca.SX.sym("u"), ca.SX.sym("d")
        phi = nm.Phi(S * s_, u_, d_) / S
        lin = ca.Function("rti_lin", [s_, u_, d_], [phi, ca.jacobian(phi, s_), ca.jacobian(phi, u_)])
        #    the package's form: one stage function called in a loop (map), abc = per stage
        #    [vec(A_k), B_k, c_k] with c_k = phi_k - s_{k+1} (compact code: the condensing
        #    itself is the C of dense_qp/nmpc_rti.c)
        wm, dm = ca.MX.sym("wbar", nw), ca.MX.sym("Fd")
        Wn = ca.reshape(wm[: N * st], st, N)
        Snext = ca.horzcat(Wn[:4, 1:], wm[N * st : N * st + 4])
        phi_m, A_m, B_m = lin.map(N, "serial")(Wn[:4, :], Wn[4, :], ca.repmat(dm, 1, N))
        self.lin_all_fn = ca.Function("rti_lin_all", [wm, dm],
                                      [ca.vec(ca.vertcat(ca.reshape(A_m, 16, N), B_m, phi_m - Snext))],
                                      ["wbar", "Fd"], ["abc"])
        Pk, Gk, ek = ca.SX.eye(4), ca.SX(4, N), ca.SX(4, 1)
        T0, Tu, te = [], [], []
        abc, gaps, crow, krow, bl, bu = [], [], [], [], [], []
        lo_x, hi_x = nm.lbw[nm._ix[1]], nm.ubw[nm._ix[1]]
        for k in range(N + 1):
            T0.append(Pk)
            Tu.append(Gk)
            te.append(ek)
            if k >= 1:  # stroke row of node k
                crow.append(Gk[0, :])
                krow.append(Pk[0, :])
                bl.append(lo_x - wb[nm._ix[k]] - ek[0])
                bu.append(hi_x - wb[nm._ix[k]] - ek[0])
            if k == N:
                break
            unit = ca.SX(1, N)
            unit[k] = 1
            T0.append(ca.SX(1, 4))
            Tu.append(unit)
            te.append(ca.SX(1, 1))
            fk, Ak, Bk = lin(wb[nm._ix[k] : nm._ix[k] + 4], wb[nm._iu[k]], Fd)
            ck = fk - wb[nm._ix[k + 1] : nm._ix[k + 1] + 4]
            abc += [ca.vec(Ak), Bk, ck]
            gaps.append(ck)
            Pk, Gk, ek = ca.mtimes(Ak, Pk), ca.mtimes(Ak, Gk) + ca.mtimes(Bk, unit), ca.mtimes(Ak, ek) + ck
        T0, Tu, te = ca.vertcat(*T0), ca.vertcat(*Tu), ca.vertcat(*te)
        urow = [ca.SX(1, N) for _ in range(N)]
        for k in range(N):
            urow[k][k] = 1
        u_max = nm.u_max
        Cm = ca.vertcat(*urow, *crow)
        Km = ca.vertcat(*[ca.SX(1, 4) for _ in range(N)], *krow)
        bl = ca.vertcat(*[-u_max - wb[nm._iu[k]] for k in range(N)], *bl)
        bu = ca.vertcat(*[u_max - wb[nm._iu[k]] for k in range(N)], *bu)
        refs = R if nm.preview else ca.repmat(R[0], N + 1, 1)
        u_prev = X[sl["u_prev"]]
        par = ca.vertcat(Y[:4], refs, Fd, u_prev)
        wsym, psym = ca.SX.sym("w", nw), ca.SX.sym("p", nm.cost_fn.size1_in(1))
        rho_expr = self._residuals(wsym, psym)
        Jr = ca.DM(ca.Function("jr", [wsym, psym], [ca.jacobian(rho_expr, wsym)])(np.zeros(nw),
                                                                               np.zeros(psym.numel())))
        rho_fn = ca.Function("rho", [wsym, psym], [rho_expr])
        rbar = rho_fn(wb, par)
        Ju, J0 = ca.mtimes(Jr, Tu), ca.mtimes(Jr, T0)
        re = rbar + ca.mtimes(Jr, te)
        H = ca.mtimes(Ju.T, Ju)
        g0 = ca.mtimes(Ju.T, re)
        F = ca.mtimes(Ju.T, J0)
        Rl = _chol_upper(H)
        Rinv = _inv_upper(Rl)
        CR = ca.mtimes(Cm, Rinv)
        rs = ca.vertcat(*[1.0 / ca.fmax(ca.norm_2(CR[i, :].T), 1e-300) for i in range(nb)])
        Mm = CR * ca.repmat(rs, 1, N)
        cost = 0.5 * ca.dot(rbar, rbar)
        dyn_def = ca.mmax(ca.fabs(ca.vertcat(*gaps)))
        rowmaj = lambda A: ca.vec(ca.densify(A).T)  # noqa: E731
        blocks = [("wbar", wb), ("ys", ys), ("abc", ca.vertcat(*abc)), ("cost", cost), ("dyn_def", dyn_def),
                  ("Rinv", rowmaj(Rinv)), ("M", rowmaj(Mm)), ("rs", rs), ("g0", ca.densify(g0)),
                  ("F", rowmaj(F)), ("bl", bl), ("bu", bu), ("K", rowmaj(Km))]
        self.off, o = {}, 0
        for key, e in blocks:
            self.off[key] = o
            o += int(e.numel())
        self.npd = o
        self.npd_qp = o - self.off["Rinv"]
        pd = ca.densify(ca.vertcat(*[b for _, b in blocks]))
        self.prep_fn = ca.Function("rti_prep", [X, Y, R, wb, ys], [pd], ["x", "y", "r", "wbar", "ys"], ["pd"],
                                   {"cse": True})
        # reference: the condensed QP (H, C, bounds) for the tests
        self.qp_ref_fn = ca.Function("rti_qp_ref", [X, Y, R, wb, ys], [H, g0, F, Cm, Km, bl, bu])
        # 5. feedback post: plan update, acceptance, fallback (as the qrqp form)
        self._build_post(X, Y)

    def _residuals(self, w, p):
        """The least-squares residuals of the NMPC cost (HydraulicNMPC's ``rho``)."""
        nm = self.nmpc
        N, Wt, S = nm.N, nm.W, ca.DM(nm.sx)
        refs, u_prev = p[4 : 5 + N], p[6 + N]
        vref = ca.vertcat((refs[1:] - refs[:-1]) / nm.dt_s, (refs[-1] - refs[-2]) / nm.dt_s)
        res = []
        for k in range(N):
            x_k = S * w[nm._ix[k] : nm._ix[k] + 4]
            u_k = w[nm._iu[k]]
            u_km1 = u_prev if k == 0 else w[nm._iu[k - 1]]
            res += [np.sqrt(Wt.q_x) * (x_k[0] - refs[k]), np.sqrt(Wt.q_v) * (x_k[1] - vref[k]),
                    np.sqrt(Wt.r_u) * u_k, np.sqrt(Wt.r_du) * (u_k - u_km1)]
        x_N = S * w[nm._ix[N] : nm._ix[N] + 4]
        res += [np.sqrt(Wt.q_xN) * (x_N[0] - refs[N]), np.sqrt(Wt.q_vN) * (x_N[1] - vref[N])]
        return ca.vertcat(*res)

    def _build_post(self, X, Y) -> None:
        nm = self.nmpc
        N, nw, ng, nb = nm.N, nm.nw, nm.n_g, self.mr
        S = ca.DM(nm.sx)
        sl = nm._sl
        pd = ca.SX.sym("pd", self.npd)
        qr = ca.SX.sym("qpres", N + nb + 2)
        o = self.off
        wb = pd[o["wbar"] : o["wbar"] + nw]
        ys = pd[o["ys"] : o["ys"] + nb]
        abc = pd[o["abc"] : o["abc"] + 24 * N]
        cost, dyn_def = pd[o["cost"]], pd[o["dyn_def"]]
        du, lam, code, iters = qr[:N], qr[N : N + nb], qr[N + nb], qr[N + nb + 1]
        w_prev, lam_prev = X[sl["w"]], X[sl["lam"]]
        u_prev, valid, fails, kk, rho = (X[sl[k]] for k in ("u_prev", "valid", "fails", "k", "rho"))
        ds = Y[:4] / S - wb[:4]
        dw = [ds]
        for k in range(N):
            A = ca.reshape(abc[24 * k : 24 * k + 16], 4, 4)
            B, c = abc[24 * k + 16 : 24 * k + 20], abc[24 * k + 20 : 24 * k + 24]
            dw.append(du[k])
            ds = ca.mtimes(A, ds) + B * du[k] + c
            dw.append(ds)
        w_new = wb + ca.vertcat(*dw)
        defect = ca.fmax(dyn_def, ca.mmax(ca.fabs(Y[:4] / S - wb[:4])))
        from optctl.mpc.nonlinear import _finite

        ok = (code == 0) * _finite(ca.vertcat(du, lam))
        u_max = nm.u_max
        iu0 = nm._iu[0]
        u_opt = ca.fmin(ca.fmax(w_new[iu0], -u_max), u_max)
        fails1 = fails + 1
        use_plan = (valid > 0.5) * (fails1 < N)
        u_fb = ca.if_else(use_plan, ca.fmin(ca.fmax(wb[iu0], -u_max), u_max), 0.0)
        zg = ca.SX.zeros(ng)
        x_ok = ca.vertcat(w_new, zg, lam, u_opt, 1, 0, kk + 1, rho)
        x_fb = ca.vertcat(ca.if_else(use_plan, wb, w_prev), ca.if_else(use_plan, ca.vertcat(zg, ys), lam_prev),
                          u_fb, use_plan, fails1, kk + 1, rho)
        qst = ca.if_else(code == 1, 2, code)
        u = ca.if_else(ok, u_opt, u_fb)
        x_next = ca.if_else(ok, x_ok, x_fb)
        status = ca.if_else(ok, float(Status.OK), float(Status.FALLBACK))
        diag = ca.vertcat(iters, cost, ca.if_else(ok, 0, ca.if_else(code == 0, -2, qst)),
                          ca.if_else(ok, 0, fails1), defect)
        self.post_fn = ca.Function("rti_post", [X, Y, pd, qr], [u, x_next, status, diag],
                                   ["x", "y", "pd", "qpres"], ["u", "x_next", "status", "diag"], {"cse": True})

    def _fallback_graph(self, name: str) -> ca.Function:
        nm = self.nmpc
        Xm, Ym, Rm, Pm = ca.MX.sym("x", nm.nx), ca.MX.sym("y", nm.ny), ca.MX.sym("r", nm.nr), ca.MX.sym("p", 0)
        sh = ca.Function.conditional("rti_wbar", [self.init_fn], self.shift_fn)
        wb, ys = sh(Xm[nm._sl["valid"]] > 0.5, Xm, Ym)
        pd = self.prep_fn(Xm, Ym, Rm, wb, ys)
        qr = ca.vertcat(ca.DM.nan(self.nv + self.mr, 1), -2, 0)
        return ca.Function(f"{name}_fallback", [Xm, Ym, Rm, Pm], self.post_fn(Xm, Ym, pd, qr),
                           ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])

    # ------------------------------------------------------------------ the QP in C
    def sizes(self) -> tuple[int, int]:
        """``(doubles, long longs)`` of ``<P>_rti_qp``'s work."""
        nv, mr, ns = self.nv, self.mr, self.ns
        return ns + 3 * nv + 3 * mr + nv * nv + 5 * nv, nv + 2 * mr

    @property
    def sz_wc(self) -> int:
        """Doubles of ``<P>_rti_condense``'s work."""
        nv = self.nv
        return 32 + 8 * nv + 8 + 2 * nv * nv + nv

    def qp_c_source(self, P: str) -> str:
        """``dqp.c`` + ``nmpc_rti.c`` for prefix ``P`` (``int <P>_rti_qp(y, pd, qpres, w, iw)``)."""
        U = P.upper()
        src = (_DIR / "dqp.c").read_text() + (_DIR / "nmpc_rti.c").read_text()
        sz_w, sz_iw = self.sizes()
        nm, Wt = self.nmpc, self.nmpc.W
        rep = {"P": P, "U": U, "NS": self.ns, "NV": self.nv, "MR": self.mr, "CAP": self.cap,
               "NPD_QP": self.npd_qp, "SCALE": ", ".join(repr(float(s)) for s in nm.sx),
               "IUPREV": nm._sl["u_prev"], "PREVIEW": int(nm.preview), "DT": repr(float(nm.dt_s)),
               "SQX": repr(float(np.sqrt(Wt.q_x))), "SQXN": repr(float(np.sqrt(Wt.q_xN))),
               "SQV": repr(float(np.sqrt(Wt.q_v))), "SQVN": repr(float(np.sqrt(Wt.q_vN))),
               "SQU": repr(float(np.sqrt(Wt.r_u))), "SQDU": repr(float(np.sqrt(Wt.r_du))),
               "UMAX": repr(float(nm.u_max)), "LOX": repr(float(nm.lbw[nm._ix[1]])),
               "HIX": repr(float(nm.ubw[nm._ix[1]])), "NG": nm.n_g, "NWV": nm.nw, "IU0": nm._iu[0],
               "IVALID": nm._sl["valid"], "IFAILS": nm._sl["fails"], "IK": nm._sl["k"], "IRHO": nm._sl["rho"],
               "ST_OK": f"{float(Status.OK)!r}", "ST_FALLBACK": f"{float(Status.FALLBACK)!r}"}
        rep.update({f"OFF_{k.upper()}": v for k, v in self.off.items()})
        rep["OFF_BL"], rep["OFF_BU"] = self.off["bl"], self.off["bu"]
        for k, v in rep.items():
            src = src.replace(f"@{k}@", str(v))
        if "@" in src:
            raise CodegenError("nmpc_rti.c: unreplaced placeholder")
        return src + f"\n#define {U}_RTI_SZ_W {sz_w}\n#define {U}_RTI_SZ_IW {sz_iw}\n#define {U}_RTI_SZ_WC {self.sz_wc}\n"

    def _qp(self):
        if self._solver is None:
            from optctl.codegen.build import build_cached_library

            P = "optctl_rti"
            so, _ = build_cached_library(self.qp_c_source(P), f"{P}_qp",
                                         (f"{P}_rti_qp", f"{P}_rti_condense", f"{P}_rti_post"))
            lib = ctypes.CDLL(str(so))
            f = getattr(lib, f"{P}_rti_qp")
            dp = ctypes.POINTER(ctypes.c_double)
            f.argtypes = [dp, dp, dp, dp, ctypes.POINTER(ctypes.c_longlong)]
            f.restype = ctypes.c_int
            c = getattr(lib, f"{P}_rti_condense")
            c.argtypes = [dp, dp, dp, dp]
            c.restype = ctypes.c_int
            po = getattr(lib, f"{P}_rti_post")
            po.argtypes = [dp] * 8
            po.restype = ctypes.c_int
            self._post_c = po
            sz_w, sz_iw = self.sizes()
            self._solver = (lib, f, c, np.zeros(sz_w), np.zeros(sz_iw, dtype=np.int64), np.zeros(self.sz_wc))
        return self._solver

    def solve_qp(self, y, pd) -> np.ndarray:
        """``qpres = [du, lam, code, iters]`` of the generated feedback QP."""
        _, f, _, w, iw, _ = self._qp()
        dp = ctypes.POINTER(ctypes.c_double)
        y = np.ascontiguousarray(y, dtype=float)
        pd = np.ascontiguousarray(pd, dtype=float)
        out = np.zeros(self.nv + self.mr + 2)
        f(y.ctypes.data_as(dp), pd.ctypes.data_as(dp), out.ctypes.data_as(dp), w.ctypes.data_as(dp),
          iw.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong)))
        return out

    # ------------------------------------------------------------------ phases
    def prepare(self, x, y, r) -> np.ndarray:
        """Preparation phase: ``pd`` (shift/initial plan and linearisation in CasADi, then
        condensing and factorisation by the generated C, ``<P>_rti_condense``)."""
        x = np.ascontiguousarray(x, dtype=float)
        y = np.asarray(y, float).ravel()
        fn = self.shift_fn if x[self.nmpc._sl["valid"]] > 0.5 else self.init_fn
        wb, ys = fn(x, y)
        o = self.off
        pd = np.zeros(self.npd)
        pd[o["wbar"] : o["wbar"] + self.nmpc.nw] = np.asarray(wb, float).ravel()
        pd[o["ys"] : o["ys"] + self.mr] = np.asarray(ys, float).ravel()
        pd[o["abc"] : o["abc"] + 24 * self.N] = np.asarray(self.lin_all_fn(wb, y[4]), float).ravel()
        _, _, cond, _, _, wc = self._qp()
        dp = ctypes.POINTER(ctypes.c_double)
        r = np.ascontiguousarray(np.asarray(r, float).ravel())
        cond(x.ctypes.data_as(dp), r.ctypes.data_as(dp), pd.ctypes.data_as(dp), wc.ctypes.data_as(dp))
        return pd

    def prepare_reference(self, x, y, r) -> np.ndarray:
        """The same ``pd`` from the all-SX graph ``prep_fn`` (CasADi's own condensing and
        unrolled Cholesky; the reference of the C condensing in the tests)."""
        x = np.asarray(x, float)
        fn = self.shift_fn if x[self.nmpc._sl["valid"]] > 0.5 else self.init_fn
        wb, ys = fn(x, y)
        return np.asarray(self.prep_fn(x, y, r, wb, ys), float).ravel()

    def feedback(self, x, y, pd):
        """Feedback phase: the QP on the measurement ``y``, then command, plan update or
        fallback (``<P>_rti_post``, the generated C; :attr:`post_fn` is its CasADi
        reference): ``(u, x_next, status, diag)``."""
        y = np.ascontiguousarray(np.asarray(y, float).ravel())
        qr = self.solve_qp(y[:4], pd)
        self._qp()
        x = np.ascontiguousarray(x, dtype=float)
        pd = np.ascontiguousarray(pd, dtype=float)
        u, xn, st, dg = np.zeros(1), np.zeros(self.nx), np.zeros(1), np.zeros(5)
        dp = ctypes.POINTER(ctypes.c_double)
        self._post_c(*(a.ctypes.data_as(dp) for a in (x, y, pd, qr, u, xn, st, dg)))
        return u, xn, st, dg

    def feedback_reference(self, x, y, pd):
        """:meth:`feedback` with the CasADi ``post_fn`` after the same QP (tests)."""
        qr = self.solve_qp(np.asarray(y, float).ravel()[:4], pd)
        return tuple(np.asarray(v, float).ravel() for v in self.post_fn(x, y, pd, qr))

    @property
    def _call(self):
        return self._period

    @_call.setter
    def _call(self, _f) -> None:
        pass

    def _period(self, x, y, r, p):
        pd = self.prepare(x, y, r)
        return tuple(np.asarray(v, float).ravel() for v in self.feedback(x, y, pd))

    # ------------------------------------------------------------------ package
    def codegen_hash_parts(self) -> list[bytes]:
        return [f.serialize().encode() for f in (self.shift_fn, self.init_fn, self.lin_all_fn, self.post_fn)] + [
            (_DIR / "dqp.c").read_bytes(), (_DIR / "nmpc_rti.c").read_bytes(),
            *(t.encode() for t in (_SPLIT_C, _SPLIT_H, _TEST_RTI, _BENCH_RTI, _MK_RTI, _CMAKE_RTI)),
            repr((self.cap, self.off)).encode()]

    def codegen_core(self, P: str, note: str) -> dict:
        """Core = ``<P>_shift``/``<P>_init`` -> ``<P>_prep`` -> ``<P>_rti_qp`` -> ``<P>_post``,
        plus the split API ``<P>_prepare`` / ``<P>_feedback``."""
        nm = self.nmpc
        fns = [ca.Function(f"{P}_rti_{k}", f.sx_in(), f.call(f.sx_in()), {"cse": True})
               for k, f in (("shift", self.shift_fn), ("init", self.init_fn))]
        mi = self.lin_all_fn.mx_in()
        fns.insert(2, ca.Function(f"{P}_rti_lin", mi, self.lin_all_fn.call(mi)))  # MX: the stage loop stays a loop
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{P}_core", {"with_header": True, "prefix": f"{P}_cs_",
                                                "casadi_int": "long long", "avoid_stack": True})
            for f in fns:
                cg.add(f)
            cg.generate(tmp + os.sep)
            from optctl.codegen.csource import strip_unused_stdio

            gen_c = strip_unused_stdio((Path(tmp) / f"{P}_core.c").read_text())
            gen_h = (Path(tmp) / f"{P}_core.h").read_text()
        qp_c = self.qp_c_source(P)
        sz_qw, sz_qiw = self.sizes()
        sz_arg = 6 + max(int(f.sz_arg()) for f in fns)
        sz_res = 4 + max(int(f.sz_res()) for f in fns)
        sz_iw = max([int(f.sz_iw()) for f in fns] + [sz_qiw])
        nqr = self.nv + self.mr + 2
        fix = self.npd + nqr + 1 + nm.nx
        sz_w = fix + sz_qw + max([int(f.sz_w()) for f in fns] + [self.sz_wc])
        o = self.off
        vals = {"P": P, "U": P.upper(), "NPD": self.npd, "NQR": nqr, "NXS": nm.nx,
                "SZQ": sz_qw, "VALID": nm._sl["valid"], "OFF_WBAR": o["wbar"], "OFF_YS": o["ys"], "OFF_ABC": o["abc"]}
        split = _SPLIT_C
        for k, v in vals.items():
            split = split.replace(f"@{k}@", str(v))
        core_c = note + gen_c + "\n" + qp_c + split
        core_h = note + gen_h + _SPLIT_H.replace("@P@", P)
        files = {f"test_rti_{P}.c": _TEST_RTI.replace("@P@", P).replace("@U@", P.upper()),
                 f"bench_rti_{P}.c": _BENCH_RTI.replace("@P@", P).replace("@U@", P.upper())}
        mk = _MK_RTI.replace("@P@", P)
        cm = _CMAKE_RTI.replace("@P@", P)
        return {"core_c": core_c, "core_h": core_h, "sizes": (sz_arg, sz_res, sz_iw, sz_w), "files": files,
                "vendor_srcs": [], "vendor_wrapper": None, "make_extra": mk, "cmake_extra": cm}


def dense_rti_law(nmpc, cap: int = DEFAULT_RTI_CAP, name: str = "nmpc_rti") -> DenseRTILaw:
    """:class:`DenseRTILaw` of ``nmpc`` (see there)."""
    return DenseRTILaw(nmpc, cap, name)


def nmpc_rti_target(rig=None, *, N: int = 20, dt_s: float | None = None, m_kg: float | None = None,
                    cap: int = DEFAULT_RTI_CAP) -> DenseRTILaw:
    """The codegen target ``nmpc_rti``: the split RTI on the condensed dense QP of the
    design :func:`optctl.mpc.nonlinear.nmpc_rti_design` (one cylinder, ``N = 20``; a rig:
    its leg-0 cylinder, period and design mass)."""
    from optctl.mpc.nonlinear import nmpc_rti_design

    return DenseRTILaw(nmpc_rti_design(rig, N=N, dt_s=dt_s, m_kg=m_kg), cap, "nmpc_rti")


_SPLIT_H = """
/* optctl split real-time iteration (optctl.codegen.nmpc_dense); ws is the package
 * workspace (@P@.h). Preparation needs no piston measurement: call @P@_prepare(ws, y, r)
 * after a command went out, with the latest measurement (only its disturbance channel
 * F_d, and its state when there is no plan yet, are read) and the next reference;
 * @P@_feedback(ws, y, u, info) on the new measurement then forms the QP's gradient and
 * bounds, solves it and writes u. @P@_step = @P@_prepare + @P@_feedback with the same y.
 * Both return the package status (@P@.h); @P@_feedback without a matching @P@_prepare
 * (none, or set_state/reset/step since) holds the command with E_ARG. */
#include "@P@.h"
/* the complete step = preparation + feedback (the wrapper's @P@_step calls it) */
int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int @P@_prepare(@P@_ws *ws, const double *y, const double *r);
int @P@_feedback(@P@_ws *ws, const double *y, double *u, @P@_info *info);
"""

_SPLIT_C = r"""
/* ---- optctl split RTI: preparation and feedback as separate calls ---------------------
 * w = [pd (@NPD@) | qpres (@NQR@) | prepared flag | x at prepare (@NXS@) | QP work (@SZQ@) |
 *      CasADi / condensing work]. */
#include <stddef.h>
#include "@P@.h"
#define @U@_RTI_MAGIC 0x6f70746c
static int @P@_prepare_w(const casadi_real *x, const casadi_real *y, const casadi_real *r,
                         const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w) {
  casadi_real *pd = w, *wk = pd + @NPD@ + @NQR@ + 1 + @NXS@ + @SZQ@;
  const casadi_real **a = arg + 6;
  casadi_real **rr = res + 4;
  a[0] = x; a[1] = y;
  rr[0] = pd + @OFF_WBAR@; rr[1] = pd + @OFF_YS@;  /* shifted plan (or the initial one), warm start */
  if (x[@VALID@] > 0.5 ? @P@_rti_shift(a, rr, iw, wk, 0) : @P@_rti_init(a, rr, iw, wk, 0)) return 1;
  a[0] = pd + @OFF_WBAR@; a[1] = y + 4;  /* linearisation along it (F_d = y[4]) */
  rr[0] = pd + @OFF_ABC@;
  if (@P@_rti_lin(a, rr, iw, wk, 0)) return 1;
  (void)@P@_rti_condense(x, r, pd, wk);  /* a non-PD Hessian leaves NaN: the QP falls back */
  return 0;
}

static int @P@_feedback_w(const casadi_real *x, const casadi_real *y, const casadi_real **arg, casadi_real **res,
                          casadi_real **out, casadi_int *iw, casadi_real *w) {
  casadi_real *pd = w, *qpres = pd + @NPD@, *qpw = qpres + @NQR@ + 1 + @NXS@;
  (void)arg; (void)res;
  (void)@P@_rti_qp(y, pd, qpres, qpw, iw);
  return @P@_rti_post(x, y, pd, qpres, out[0], out[1], out[2], out[3]);
}

/* the combined step (the package's @P@_step calls it through its wrapper) */
int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  (void)mem;
  w[@NPD@ + @NQR@] = 0.0;  /* a step consumes any pending preparation */
  if (@P@_prepare_w(arg[0], arg[1], arg[2], arg, res, iw, w)) return 1;
  return @P@_feedback_w(arg[0], arg[1], arg, res, res, iw, w);
}

static int @P@_rti_finite(const double *v, int n) {
  int i;
  for (i = 0; i < n; ++i) if (!(fabs(v[i]) <= 1.79769313486231570e308)) return 0;
  return 1;
}

static int @P@_rti_hold(@P@_ws *ws, double *u, @P@_info *info, int status) {
  int i;
  for (i = 0; i < @U@_NU; ++i) u[i] = ws->u_hold[i];
  if (info != NULL) {
    info->status = status;
    for (i = 0; i < @U@_ALLOC(@U@_NDIAG); ++i) info->diag[i] = 0.0;
  }
  ws->n_steps += 1UL;
  ws->n_held += 1UL;
  return status;
}

int @P@_prepare(@P@_ws *ws, const double *y, const double *r) {
  casadi_real *flag, *xc;
  int i;
  if (ws == NULL || y == NULL || r == NULL) return @U@_E_ARG;
  if (ws->magic != @U@_RTI_MAGIC) return @U@_E_NOT_INIT;
  flag = ws->w + @NPD@ + @NQR@;
  xc = flag + 1;
  *flag = 0.0;
  if (!@P@_rti_finite(y, @U@_NY) || !@P@_rti_finite(r, @U@_NR)) return @U@_E_NONFINITE;
  if (@P@_prepare_w(ws->x, y, r, ws->arg, ws->res, ws->iw, ws->w)) return @U@_E_SOLVER;
  for (i = 0; i < @U@_NX; ++i) xc[i] = ws->x[i];
  *flag = 1.0;
  return @U@_OK;
}

int @P@_feedback(@P@_ws *ws, const double *y, double *u, @P@_info *info) {
  casadi_real *flag, *xc, *out[4];
  int i, status;
  if (u == NULL || ws == NULL || ws->magic != @U@_RTI_MAGIC) {  /* as @P@_step */
    status = u == NULL || ws == NULL ? @U@_E_ARG : @U@_E_NOT_INIT;
    if (u != NULL) for (i = 0; i < @U@_NU; ++i) u[i] = 0.0;
    if (info != NULL) {
      info->status = status;
      for (i = 0; i < @U@_ALLOC(@U@_NDIAG); ++i) info->diag[i] = 0.0;
    }
    return status;
  }
  flag = ws->w + @NPD@ + @NQR@;
  xc = flag + 1;
  if (y == NULL) return @P@_rti_hold(ws, u, info, @U@_E_ARG);
  if (*flag != 1.0) return @P@_rti_hold(ws, u, info, @U@_E_ARG);
  for (i = 0; i < @U@_NX; ++i) if (xc[i] != ws->x[i]) return @P@_rti_hold(ws, u, info, @U@_E_ARG);
  if (!@P@_rti_finite(y, @U@_NY)) return @P@_rti_hold(ws, u, info, @U@_E_NONFINITE);
  *flag = 0.0;
  out[0] = ws->u_core; out[1] = ws->x_next; out[2] = &ws->status_core; out[3] = ws->diag;
  if (@P@_feedback_w(ws->x, y, ws->arg, ws->res, out, ws->iw, ws->w)) return @P@_rti_hold(ws, u, info, @U@_E_SOLVER);
  if (!@P@_rti_finite(ws->u_core, @U@_NU) || !@P@_rti_finite(ws->x_next, @U@_NX)
      || !@P@_rti_finite(ws->diag, @U@_NDIAG) || !(ws->status_core >= -127.0 && ws->status_core <= 127.0))
    return @P@_rti_hold(ws, u, info, @U@_E_NONFINITE);
  status = (int)ws->status_core;
  for (i = 0; i < @U@_NX; ++i) ws->x[i] = ws->x_next[i];
  for (i = 0; i < @U@_NU; ++i) { ws->u_hold[i] = ws->u_core[i]; u[i] = ws->u_core[i]; }
  ws->valid = 1;
  ws->n_steps += 1UL;
  if (status < 0) ws->n_held += 1UL;
  if (info != NULL) {
    info->status = status;
    for (i = 0; i < @U@_NDIAG; ++i) info->diag[i] = ws->diag[i];
  }
  return status;
}
"""

_TEST_RTI = r"""/* test_rti_@P@.c -- replays the recorded Python trajectory through the split API
 * (@P@_prepare, then @P@_feedback with the same measurement) and checks every step against
 * the recording (same tolerance as test_@P@) and, bit for bit, against @P@_step; checks
 * the split API's argument policy. Exit 0 = pass. */
#include <math.h>
#include <stdio.h>

#include "@P@.h"
#include "@P@_core.h"
#include "@P@_testdata.h"

static int close_to(double a, double b, double scale) {
  return fabs(a - b) <= @U@_TD_RTOL * (scale > 1.0 ? scale : 1.0) + @U@_TD_ATOL;
}

int main(void) {
  static @P@_ws ws, ws2;
  @P@_info info, info2;
  double u[@U@_ALLOC(@U@_NU)], u2[@U@_ALLOC(@U@_NU)], x[@U@_ALLOC(@U@_NX)], x2[@U@_ALLOC(@U@_NX)];
  long k;
  int i, bad = 0;
  @P@_init(&ws, NULL);
  @P@_init(&ws2, NULL);
  @P@_set_state(&ws, @P@_td_x0);
  @P@_set_state(&ws2, @P@_td_x0);
  if (@P@_feedback(&ws, &@P@_td_y[0], u, &info) != @U@_E_ARG) { printf("feedback without prepare\n"); bad = 1; }
  if (@P@_prepare(NULL, &@P@_td_y[0], &@P@_td_r[0]) != @U@_E_ARG) { printf("prepare NULL\n"); bad = 1; }
  @P@_set_state(&ws, @P@_td_x0);
  for (k = 0; k < @U@_TD_N && !bad; ++k) {
    const double *y = &@P@_td_y[k * @U@_NY], *r = &@P@_td_r[k * @U@_NR];
    int st = @P@_prepare(&ws, y, r), st2;
    if (st != @U@_OK) { printf("step %ld: prepare status %d\n", k, st); bad = 1; break; }
    st = @P@_feedback(&ws, y, u, &info);
    st2 = @P@_step(&ws2, y, r, u2, &info2);
    @P@_get_state(&ws, x);
    @P@_get_state(&ws2, x2);
    if (st != @P@_td_status[k] || st != st2) { printf("step %ld: status %d / step %d / recorded %d\n", k, st, st2,
                                                       @P@_td_status[k]); bad = 1; }
    for (i = 0; i < @U@_NU; ++i) {
      if (u[i] != u2[i]) { printf("step %ld: u[%d] split != step\n", k, i); bad = 1; }
      if (!close_to(u[i], @P@_td_u[k * @U@_NU + i], @P@_td_u_scale[i])) { printf("step %ld: u[%d]\n", k, i); bad = 1; }
    }
    for (i = 0; i < @U@_NX; ++i) {
      if (x[i] != x2[i]) { printf("step %ld: x[%d] split != step\n", k, i); bad = 1; }
      if (!close_to(x[i], @P@_td_x[k * @U@_NX + i], @P@_td_x_scale[i])) { printf("step %ld: x[%d]\n", k, i); bad = 1; }
    }
  }
  {  /* a state change after prepare invalidates it; a non-finite y holds */
    double ynan[@U@_ALLOC(@U@_NY)];
    for (i = 0; i < @U@_NY; ++i) ynan[i] = @P@_td_y[i];
    @P@_prepare(&ws, &@P@_td_y[0], &@P@_td_r[0]);
    @P@_set_state(&ws, @P@_td_x0);
    if (@P@_feedback(&ws, &@P@_td_y[0], u, &info) != @U@_E_ARG) { printf("stale prepare accepted\n"); bad = 1; }
    @P@_prepare(&ws, &@P@_td_y[0], &@P@_td_r[0]);
    ynan[0] = NAN;
    if (@P@_feedback(&ws, ynan, u, &info) != @U@_E_NONFINITE || !(u[0] == u[0])) { printf("NaN y\n"); bad = 1; }
    if (@P@_prepare(&ws, ynan, &@P@_td_r[0]) != @U@_E_NONFINITE) { printf("NaN y in prepare\n"); bad = 1; }
  }
  {  /* adversarial inputs through the split API (seeded LCG): finite command, valid status */
    double y[@U@_ALLOC(@U@_NY)], r[@U@_ALLOC(@U@_NR)];
    unsigned long s = 12345UL;
    static const double odd[6] = {0.0, 1e300, -1e300, 1e-300, 0.0, 0.0};
    @P@_set_state(&ws, @P@_td_x0);
    for (k = 0; k < 2000 && !bad; ++k) {
      long row = k % @U@_TD_N;
      int st;
      for (i = 0; i < @U@_NY; ++i) {
        s = s * 6364136223846793005UL + 1442695040888963407UL;
        y[i] = @P@_td_y[row * @U@_NY + i] * (1.0 + 0.2 * ((double)((s >> 33) % 1000) / 1000.0 - 0.5));
        if ((s >> 20) % 97 == 0) y[i] = (s >> 40) % 2 ? NAN : odd[(s >> 45) % 6];
      }
      for (i = 0; i < @U@_NR; ++i) r[i] = @P@_td_r[row * @U@_NR + i];
      if ((s >> 25) % 53 == 0) r[(s >> 30) % @U@_NR] = INFINITY;
      @P@_prepare(&ws, y, r);
      st = @P@_feedback(&ws, y, u, &info);
      if (!(u[0] == u[0]) || fabs(u[0]) > 1e300 || st < -127 || st > 127) { printf("fuzz %ld: u %g st %d\n", k, u[0], st); bad = 1; }
    }
  }
  printf(bad ? "test_rti_@P@: FAIL\n" : "test_rti_@P@: %d steps, split == step == recording\n", (int)@U@_TD_N);
  return bad;
}
"""

_BENCH_RTI = r"""/* bench_rti_@P@.c -- times the split RTI phases in C along the recorded trajectory:
 * per step @P@_prepare, then @P@_feedback (the latency from measurement to command), and
 * their sum; clock_gettime(CLOCK_MONOTONIC) minus the median timer overhead. Prints one
 * JSON line (ns): median, p99, p99.9 and max of each phase. Not part of the library. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "@P@.h"
#include "@P@_core.h"
#include "@P@_testdata.h"

#define @U@_RB_MAX 1000000L
static double s_p[@U@_RB_MAX], s_f[@U@_RB_MAX], s_t[@U@_RB_MAX];

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static void stats(const char *name, double *s, long n, double ov, int last) {
  qsort(s, (size_t)n, sizeof(double), cmp);
  printf("\"%s_median_ns\": %.1f, \"%s_p99_ns\": %.1f, \"%s_p999_ns\": %.1f, \"%s_max_ns\": %.1f%s", name,
         s[n / 2] - ov, name, s[(long)(0.99 * (double)n)] - ov, name, s[(long)(0.999 * (double)n)] - ov, name,
         s[n - 1] - ov, last ? "" : ", ");
}

int main(int argc, char **argv) {
  static @P@_ws ws;
  @P@_info info;
  double u[@U@_ALLOC(@U@_NU)], t0, t1, t2, ov, sink = 0.0, worst_it = 0.0;
  long n = argc > 1 ? atol(argv[1]) : 20000L, k, n_fb = 0;
  if (n < 100 || n > @U@_RB_MAX) n = 20000L;
  @P@_init(&ws, NULL);
  for (k = 0; k < n; ++k) { t0 = now_ns(); s_t[k] = now_ns() - t0; }
  qsort(s_t, (size_t)n, sizeof(double), cmp);
  ov = s_t[n / 2];
  for (k = 0; k < n; ++k) {
    long row = k % @U@_TD_N;
    const double *y = &@P@_td_y[row * @U@_NY], *r = &@P@_td_r[row * @U@_NR];
    if (row == 0) @P@_set_state(&ws, @P@_td_x0);
    t0 = now_ns();
    @P@_prepare(&ws, y, r);
    t1 = now_ns();
    @P@_feedback(&ws, y, u, &info);
    t2 = now_ns();
    s_p[k] = t1 - t0;
    s_f[k] = t2 - t1;
    s_t[k] = t2 - t0 + ov;
    sink += u[0];
    if (info.diag[0] > worst_it) worst_it = info.diag[0];
    n_fb += info.status == @U@_FALLBACK;
  }
  printf("{\"prefix\": \"@P@\", \"phases\": \"prepare/feedback\", \"n\": %ld, ", n);
  stats("prepare", s_p, n, ov, 0);
  stats("feedback", s_f, n, ov, 0);
  stats("total", s_t, n, ov, 0);
  printf("\"worst_qp_iter\": %.0f, \"n_fallback\": %ld, \"sink_finite\": %d}\n", worst_it, n_fb, sink == sink);
  return 0;
}
"""

_MK_RTI = """# split RTI (optctl.codegen.nmpc_dense): `make test` also replays through
# @P@_prepare/@P@_feedback, `make bench` also times the two phases
.DEFAULT_GOAL := all
test_rti_@P@: test_rti_@P@.c @P@_testdata.c @P@_testdata.h $(LIB)
\t$(CC) $(CFLAGS) test_rti_@P@.c @P@_testdata.c $(LIB) $(LDLIBS) -o $@
bench_rti_@P@: bench_rti_@P@.c @P@_testdata.c @P@_testdata.h $(LIB)
\t$(CC) $(CFLAGS) bench_rti_@P@.c @P@_testdata.c $(LIB) $(LDLIBS) -o $@
run_test_rti: test_rti_@P@
\t./test_rti_@P@
# the split-API replay under ASan/UBSan (own objects: the sanitize recipe builds its own later)
run_test_rti_san: test_rti_@P@.c @P@.c @P@_core.c @P@_testdata.c @P@.h @P@_core.h @P@_testdata.h
\t$(CC) $(CFLAGS) $(SAN) -c @P@.c -o @P@.rsan.o
\t$(CC) $(CFLAGS) $(CORE_FLAGS) $(SAN) $(SAN_CORE_OPT) -c @P@_core.c -o @P@_core.rsan.o
\t$(CC) $(CFLAGS) $(SAN) test_rti_@P@.c @P@_testdata.c @P@.rsan.o @P@_core.rsan.o $(LDLIBS) -o test_rti_@P@_san
\t./test_rti_@P@_san
sanitize: run_test_rti_san
run_bench_rti: bench_rti_@P@
\t./bench_rti_@P@ $(BENCH_N)
test: run_test_rti
bench: run_bench_rti
.PHONY: run_test_rti run_bench_rti run_test_rti_san
"""

_CMAKE_RTI = """# split RTI: replay through @P@_prepare/@P@_feedback and the phase bench
add_executable(test_rti_@P@ test_rti_@P@.c @P@_testdata.c)
target_compile_options(test_rti_@P@ PRIVATE ${OPTCTL_WARN})
target_link_libraries(test_rti_@P@ PRIVATE @P@)
add_test(NAME test_rti_@P@ COMMAND test_rti_@P@)
add_executable(bench_rti_@P@ bench_rti_@P@.c @P@_testdata.c)
target_link_libraries(bench_rti_@P@ PRIVATE @P@)
"""
