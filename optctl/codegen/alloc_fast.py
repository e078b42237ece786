r"""Fast exact 8x6 allocation QP: a 2-D dual active set over 16 half-planes (one SX graph).

The allocation QP of :mod:`optctl.codegen.alloc_law` (scaled units :math:`x = f/s`,
:math:`s = \max(|\underline f|, |\overline f|, 1)`)

.. math::

    \min_x\ \tfrac12 \lVert w \circ (x - x_{\rm ref})\rVert^2 + \rho\, x^T P_N x
    \quad\text{s.t.}\quad J^T x = F/s,\quad \underline f/s \le x \le \overline f/s,

:math:`P_N = I - J(J^TJ)^{-1}J^T`, has a 2-D feasible affine set. Here it is solved

1. by a static-pivot elimination of ``J^T = [A\ B]`` (``A``: the six *basic* legs,
   chosen once from the home Jacobian as the best-conditioned 6x6 block; the row order
   of the elimination is the partial-pivot order at home): :math:`x = x_p + N z`,
   :math:`x_p = [A^{-1}F/s; 0]`, :math:`N = [-A^{-1}B; I_2]` (about 150 flops);
2. by writing the objective as :math:`\tfrac12\lVert u - u_0\rVert^2`, :math:`u = Rz`
   (2x2 Cholesky of the reduced Hessian :math:`N^TW^2N + 2\rho N^TN`; the penalty is
   :math:`x^TP_Nx = (c + Gz)^T G^{-1}(c + Gz)`, :math:`G = N^TN`, :math:`c = N^Tx_p`);
3. by the Goldfarb-Idnani dual active set (at most two active half-planes in 2-D) for
   the projection of :math:`u_0` on the polygon of the 16 half-planes, unrolled to a
   fixed ``n_iter`` iterations (each: most violated normalised constraint, full or
   partial step, add or drop), so the cost is data-independent;
4. by a KKT certificate of the result (every half-plane within ``1e-10``, multipliers
   ``>= -1e-12``, every pivot of the elimination ``>= 1e-6`` of the largest entry).

The output ``ok`` is the certificate. When it fails (unreachable demand: empty polygon;
an ill-conditioned or rank-deficient basic block; more than ``n_iter`` active-set
changes) the caller runs the exhaustive closed form
(:func:`optctl.codegen.alloc_law._qp_feasible` and the fallback), so the worst case is
``n_iter`` iterations plus that bounded enumeration. Whenever ``ok`` is 1 the result is
the unique minimiser (strictly convex QP) to rounding.

Measured (``optctl bench alloc --fast --daqp-src DIR``, 2000 reachable shaking-table
instances, 20000-40000 solves per solver interleaved in one C process, order rotated
every step; the 2 cores were shared with other jobs at a load average of 5-13, so the
absolute numbers are unreliable and only the ratios of one run mean something). Four
runs: this solver's C median 1.5-2.1 µs; DAQP 0.11's C with ``H = I + 2 rho P_N``
formed from ``J`` in C, ``daqp_quadprog`` per step: ratio 0.25-0.33 (median),
0.27-0.31 (p99); one DAQP workspace updated (``daqp_update_ldp`` + ``daqp_solve``, its
working set warm): ratio 0.29-0.44 (median), 0.33-0.50 (p99). Every instance certified
(at most 2 iterations on them), ``|x - x_DAQP| <= 1.5e-15`` (scaled). The unrolled
branch-free form (:func:`fast_qp_graph`, every iteration evaluated) measured 0.51-0.62x
warm DAQP in the median, hence the short-circuit iterations.

The alloc8 package does not ship the CasADi code of these graphs: :func:`fast_core_c`
writes the whole law step (:class:`optctl.codegen.alloc_law.AllocationLaw`) as plain C
with the same arithmetic (register locals instead of CasADi's work array; the tracked
basis from this elimination's null-space basis ``N``; uncertified steps call the
CasADi-generated exhaustive law ``<prefix>_slow``). Measured: the whole step 5.5k
instructions (callgrind) against DAQP warm's 25.2k with ``H`` formed; 0.26x (median) /
0.30x (p99) its time in ``optctl bench peers`` (see :mod:`optctl.codegen.alloc_law`).
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from optctl.exceptions import ConfigError

#: (``fast_core_c`` / ``FAST_CORE_C``, the package core of :class:`optctl.codegen.alloc_law.AllocationLaw`, are
#: imported from this module directly)
__all__ = ["basic_partition", "fast_qp_graph", "fast_qp_mx", "fast_qp_function", "FAST_N_ITER", "fast_core_c"]

#: Unrolled dual active-set iterations (measured: at most 2 on the 2000 reachable trajectory instances, 4 on
#: 3000 random saturating ones; more goes to the exhaustive path).
FAST_N_ITER = 4

_VTOL, _LTOL, _PIVTOL, _BIG = 1e-10, 1e-12, 1e-6, 1e300


def basic_partition(J_home: np.ndarray) -> tuple[list[int], list[int], list[int]]:
    """``(basic, free, row_order)``: the two free legs whose removal leaves the
    best-conditioned 6x6 block of ``J_home^T`` (largest smallest singular value), and the
    partial-pivot row order of that block at home (static pivoting of the elimination)."""
    J = np.asarray(J_home, float)
    n, k = J.shape
    if n - k != 2:
        raise ConfigError(f"basic_partition: n - k must be 2, got {n} x {k}")
    best, free = -1.0, None
    for pair in itertools.combinations(range(n), 2):
        bas = [i for i in range(n) if i not in pair]
        smin = float(np.linalg.svd(J[bas, :], compute_uv=False)[-1])
        if smin > best:
            best, free = smin, list(pair)
    if best <= 1e-9:
        raise ConfigError("basic_partition: J_home has no full-rank 6x6 block; pass a regular home Jacobian")
    basic = [i for i in range(n) if i not in free]
    A = J[basic, :].T.copy()  # k x k: rows = wrench components
    rows = list(range(k))
    for c in range(k):
        piv = max(range(c, k), key=lambda r: abs(A[rows[r], c]))
        rows[c], rows[piv] = rows[piv], rows[c]
        for r in range(c + 1, k):
            A[rows[r], :] -= A[rows[r], c] / A[rows[c], c] * A[rows[c], :]
    return basic, free, rows


def _sel(c, a, b):
    return ca.if_else(c, a, b)


def _pre_graph(J, F, lo, hi, w, rho, fref, basic, free, rows):
    """Elimination, reduced Hessian, its Cholesky factor and the half-planes in ``u``."""
    n, k = J.shape
    s = ca.fmax(ca.fmax(ca.mmax(ca.fabs(lo)), ca.mmax(ca.fabs(hi))), 1.0)
    inv_s = 1.0 / s
    # elimination of A v = [F, B] (A = J_basic^T), static pivot order ``rows``
    M = [[J[basic[c], rows[r]] for c in range(k)] + [F[rows[r]]] + [J[free[0], rows[r]], J[free[1], rows[r]]]
         for r in range(k)]
    amax = ca.mmax(ca.fabs(ca.vertcat(*[M[r][c] for r in range(k) for c in range(k)])))
    piv_ok = []
    for c in range(k):
        p = M[c][c]
        piv_ok.append(ca.fabs(p) >= _PIVTOL * amax)
        inv_p = 1.0 / _sel(p != 0, p, 1.0)
        M[c] = [M[c][q] * inv_p if q > c else (1.0 if q == c else 0.0) for q in range(k + 3)]
        for r in range(c + 1, k):
            fct = M[r][c]
            M[r] = [M[r][q] - fct * M[c][q] if q > c else 0.0 for q in range(k + 3)]
    V = [[None] * 3 for _ in range(k)]
    for c in reversed(range(k)):
        for q in range(3):
            v = M[c][k + q]
            for j in range(c + 1, k):
                v = v - M[c][j] * V[j][q]
            V[c][q] = v
    # x = xp + N z; rows of N (2-vectors) and xp per leg
    Nrow, xp = [None] * n, [None] * n
    for c, i in enumerate(basic):
        Nrow[i] = (-V[c][1], -V[c][2])
        xp[i] = V[c][0] * inv_s
    Nrow[free[0]], Nrow[free[1]] = (1.0, 0.0), (0.0, 1.0)
    xp[free[0]] = xp[free[1]] = 0.0
    w2 = w * w
    xref = fref * inv_s
    lb, ub = lo * inv_s, hi * inv_s
    G00 = sum(Nrow[i][0] * Nrow[i][0] for i in range(n))
    G01 = sum(Nrow[i][0] * Nrow[i][1] for i in range(n))
    G11 = sum(Nrow[i][1] * Nrow[i][1] for i in range(n))
    c0 = sum(Nrow[i][0] * xp[i] for i in basic)
    c1 = sum(Nrow[i][1] * xp[i] for i in basic)
    H00 = sum(w2[i] * Nrow[i][0] * Nrow[i][0] for i in range(n)) + 2 * rho * G00
    H01 = sum(w2[i] * Nrow[i][0] * Nrow[i][1] for i in range(n)) + 2 * rho * G01
    H11 = sum(w2[i] * Nrow[i][1] * Nrow[i][1] for i in range(n)) + 2 * rho * G11
    g0 = sum(w2[i] * Nrow[i][0] * (xp[i] - xref[i]) for i in range(n)) + 2 * rho * c0
    g1 = sum(w2[i] * Nrow[i][1] * (xp[i] - xref[i]) for i in range(n)) + 2 * rho * c1
    # H = R^T R, R = [[r00, r01], [0, r11]]
    r00 = ca.sqrt(ca.fmax(H00, 1e-300))
    r01 = H01 / r00
    r11 = ca.sqrt(ca.fmax(H11 - r01 * r01, 1e-300))
    h_ok = H11 - r01 * r01 > 1e-14 * (H00 + H11)

    def rt_solve(v0, v1):  # R^{-T} v
        a0 = v0 / r00
        return a0, (v1 - r01 * a0) / r11

    u0 = rt_solve(-g0, -g1)
    # half-planes a.u <= d (two per leg, same normal up to sign)
    A_u, D = [], []
    for i in range(n):
        a = rt_solve(*Nrow[i])
        A_u.append(a)
        D.append((ub[i] - xp[i], xp[i] - lb[i]))
    inv_na = [1.0 / ca.sqrt(ca.fmax(a[0] * a[0] + a[1] * a[1], 1e-300)) for a in A_u]

    pre = dict(A_u=A_u, D=D, inv_na=inv_na, u0=u0, r=(r00, r01, r11), xp=xp, Nrow=Nrow, s=s,
               static_ok=ca.logic_and(h_ok, _all(piv_ok)))
    return pre


def _all(conds):
    ok = ca.SX(1.0)
    for c in conds:
        ok = ca.logic_and(ok, c)
    return ok


def _most_violated(A_u, D, inv_na, u):
    """Largest normalised violation of the 16 half-planes at ``u``, its normal and rhs."""
    best, ap0, ap1, dp = -_BIG, 0.0, 0.0, 0.0
    for i in range(len(A_u)):
        si = A_u[i][0] * u[0] + A_u[i][1] * u[1]
        for sg, d in ((1.0, D[i][0]), (-1.0, D[i][1])):
            v = (sg * si - d) * inv_na[i]
            c = v > best
            best = _sel(c, v, best)
            ap0, ap1, dp = _sel(c, sg * A_u[i][0], ap0), _sel(c, sg * A_u[i][1], ap1), _sel(c, d, dp)
    return best, (ap0, ap1), dp


#: iteration state: u (2), slot 1 and 2 (normal 2, rhs, multiplier, on), pending
#: constraint (normal 2, rhs, multiplier, flag), fail, iters, most violated (value, normal 2, rhs)
_NST = 2 + 5 + 5 + 5 + 2 + 4


def _initial_state(A_u, D, inv_na, u0):
    viol, ap, dp = _most_violated(A_u, D, inv_na, u0)
    return [ca.SX(v) for v in [u0[0], u0[1]] + [0.0] * 15 + [0.0, 0.0, viol, ap[0], ap[1], dp]]


def _runs(st):
    """The next iteration changes the state: not failed, and a pending or violated constraint."""
    return ca.logic_and(ca.logic_not(st[17]), ca.logic_or(st[16], st[19] > _VTOL))


def _iteration(A_u, D, inv_na, st):
    """One Goldfarb-Idnani iteration (add the most violated / pending constraint by a full
    step, or drop the blocking active one by a partial step) on the state list ``st``."""
    zero, one = ca.SX(0.0), ca.SX(1.0)
    u = (st[0], st[1])
    s1 = [(st[2], st[3]), st[4], st[5], st[6]]
    s2 = [(st[7], st[8]), st[9], st[10], st[11]]
    pend = [(st[12], st[13]), st[14], st[15], st[16]]
    fail, iters, viol, ap, dp = st[17], st[18], st[19], (st[20], st[21]), st[22]
    need_new = ca.logic_not(pend[3])
    active = _runs(st)
    a_p = (_sel(need_new, ap[0], pend[0][0]), _sel(need_new, ap[1], pend[0][1]))
    d_p = _sel(need_new, dp, pend[1])
    lam_p = _sel(need_new, 0.0, pend[2])
    on1, on2 = s1[3], s2[3]
    a1, a2 = s1[0], s2[0]
    # direction and multiplier rates for each active-set size
    n1 = a1[0] * a1[0] + a1[1] * a1[1]
    inv_n1 = 1.0 / _sel(n1 > 0, n1, 1.0)
    pr = (a_p[0] * a1[0] + a_p[1] * a1[1]) * inv_n1
    z1 = (-(a_p[0] - pr * a1[0]), -(a_p[1] - pr * a1[1]))
    det = a1[0] * a2[1] - a1[1] * a2[0]
    inv_det = 1.0 / _sel(det != 0, det, 1.0)
    r2_1 = (a_p[0] * a2[1] - a_p[1] * a2[0]) * inv_det  # [a1 a2] r = a_p
    r2_2 = (a1[0] * a_p[1] - a1[1] * a_p[0]) * inv_det
    z = (_sel(on2, 0.0, _sel(on1, z1[0], -a_p[0])), _sel(on2, 0.0, _sel(on1, z1[1], -a_p[1])))
    r1 = _sel(on2, r2_1, _sel(on1, pr, 0.0))
    r2 = _sel(on2, r2_2, 0.0)
    zz = z[0] * z[0] + z[1] * z[1]
    vp = a_p[0] * u[0] + a_p[1] * u[1] - d_p
    full_ok = zz > 1e-300
    t2 = _sel(full_ok, vp / _sel(full_ok, zz, 1.0), _BIG)
    c1 = ca.logic_and(on1, r1 > 0)
    c2 = ca.logic_and(on2, r2 > 0)
    q1 = _sel(c1, s1[2] / _sel(c1, r1, 1.0), _BIG)
    q2 = _sel(c2, s2[2] / _sel(c2, r2, 1.0), _BIG)
    t1 = ca.fmin(q1, q2)
    t = ca.fmin(t1, t2)
    infeasible = ca.logic_and(active, t >= 0.5 * _BIG)
    fail = ca.logic_or(fail, infeasible)
    go = ca.logic_and(active, ca.logic_not(infeasible))
    u = (_sel(go, u[0] + t * z[0], u[0]), _sel(go, u[1] + t * z[1], u[1]))
    l1 = s1[2] - t * r1
    l2 = s2[2] - t * r2
    lp = lam_p + t
    full = t2 <= t1
    # full step: add p to the first free slot; partial step: drop the blocking one
    drop1 = ca.logic_and(ca.logic_not(full), q1 <= q2)
    drop2 = ca.logic_and(ca.logic_not(full), ca.logic_not(drop1))
    first = ca.logic_and(full, ca.logic_not(on1))
    n_s1_a = (_sel(drop1, _sel(on2, a2[0], 0.0), _sel(first, a_p[0], a1[0])),
              _sel(drop1, _sel(on2, a2[1], 0.0), _sel(first, a_p[1], a1[1])))
    n_s1_d = _sel(drop1, _sel(on2, s2[1], 0.0), _sel(first, d_p, s1[1]))
    n_s1_l = _sel(drop1, _sel(on2, l2, 0.0), _sel(first, lp, l1))
    n_s1_on = _sel(drop1, on2, _sel(full, one, on1))
    add2 = ca.logic_and(full, on1)
    dropped = ca.logic_or(drop1, drop2)
    n_s2_a = (_sel(dropped, 0.0, _sel(add2, a_p[0], a2[0])), _sel(dropped, 0.0, _sel(add2, a_p[1], a2[1])))
    n_s2_d = _sel(dropped, 0.0, _sel(add2, d_p, s2[1]))
    n_s2_l = _sel(dropped, 0.0, _sel(add2, lp, l2))
    n_s2_on = _sel(dropped, zero, _sel(add2, one, on2))
    s1 = [(_sel(go, n_s1_a[0], a1[0]), _sel(go, n_s1_a[1], a1[1])), _sel(go, n_s1_d, s1[1]),
          _sel(go, n_s1_l, s1[2]), _sel(go, n_s1_on, on1)]
    s2 = [(_sel(go, n_s2_a[0], a2[0]), _sel(go, n_s2_a[1], a2[1])), _sel(go, n_s2_d, s2[1]),
          _sel(go, n_s2_l, s2[2]), _sel(go, n_s2_on, on2)]
    keep = ca.logic_and(go, ca.logic_not(full))
    pend = [(_sel(keep, a_p[0], 0.0), _sel(keep, a_p[1], 0.0)), _sel(keep, d_p, 0.0),
            _sel(keep, lp, 0.0), _sel(keep, one, zero)]
    iters = iters + _sel(go, 1.0, 0.0)
    viol, ap, dp = _most_violated(A_u, D, inv_na, u)
    return ([u[0], u[1], s1[0][0], s1[0][1], s1[1], s1[2], s1[3], s2[0][0], s2[0][1], s2[1], s2[2], s2[3],
             pend[0][0], pend[0][1], pend[1], pend[2], pend[3], fail, iters, viol, ap[0], ap[1], dp])


def _finish(pre, st):
    """``(f, ok, iters)`` from the final state: the KKT certificate and ``f = s (x_p + N z)``."""
    n = len(pre["xp"])
    r00, r01, r11 = pre["r"]
    lam_ok = ca.logic_and(_sel(st[6], st[5], 0.0) >= -_LTOL, _sel(st[11], st[10], 0.0) >= -_LTOL)
    ok = _all([ca.logic_not(st[17]), ca.logic_not(st[16]), st[19] <= _VTOL, lam_ok, pre["static_ok"]])
    z1_ = st[1] / r11
    z0_ = (st[0] - r01 * z1_) / r00
    xp, Nrow, s = pre["xp"], pre["Nrow"], pre["s"]
    f = ca.vertcat(*[s * (xp[i] + Nrow[i][0] * z0_ + Nrow[i][1] * z1_) for i in range(n)])
    return f, ok, st[18]


def fast_qp_graph(J, F, lo, hi, w, rho, fref, basic, free, rows, n_iter=FAST_N_ITER):
    r"""SX expressions ``(f, ok, iters)`` of the module's solver, ``n_iter`` iterations
    unrolled branch-free, for SX inputs ``J`` (``n x k``), ``F`` (``k``), ``lo``, ``hi``,
    ``w``, ``fref`` (``n``), ``rho``. (:func:`fast_qp_function` is the same with each
    iteration behind a short-circuit conditional.)"""
    pre = _pre_graph(J, F, lo, hi, w, rho, fref, basic, free, rows)
    A_u, D, inv_na = pre["A_u"], pre["D"], pre["inv_na"]
    st = _initial_state(A_u, D, inv_na, pre["u0"])
    for _ in range(n_iter):
        st = _iteration(A_u, D, inv_na, st)
    return _finish(pre, st)


def fast_qp_mx(n: int, k: int, basic, free, rows, n_iter: int = FAST_N_ITER, name: str = "alloc_fast_qp") -> ca.Function:
    r"""``(J, F, f_min, f_max, w, rho, f_ref) -> (f, ok, iters)`` as an MX composition:
    the elimination and the first violation check (SX), then ``n_iter`` iterations each
    behind ``casadi.Function.if_else`` (the generated C skips an iteration, and every later
    one, once the state is optimal or failed: a certified step costs what it needs, the
    worst case ``n_iter`` iterations), then the certificate (SX)."""
    SX = ca.SX
    J, F = SX.sym("J", n, k), SX.sym("F", k)
    lo, hi, w, fref = (SX.sym(nm, n) for nm in ("f_min", "f_max", "w", "f_ref"))
    rho = SX.sym("rho")
    pre = _pre_graph(J, F, lo, hi, w, rho, fref, basic, free, rows)
    dat = ca.vertcat(*[c for a in pre["A_u"] for c in a], *[c for d in pre["D"] for c in d], *pre["inv_na"])
    fin = ca.vertcat(*pre["r"], *pre["xp"], *[c for r_ in pre["Nrow"] for c in r_], pre["s"], pre["static_ok"])
    st0 = ca.vertcat(*_initial_state(pre["A_u"], pre["D"], pre["inv_na"], pre["u0"]))
    pre_fn = ca.Function(f"{name}_pre", [J, F, lo, hi, w, rho, fref], [dat, st0, fin], {"cse": True})
    d_s, st_s, fin_s = SX.sym("dat", dat.numel()), SX.sym("st", _NST), SX.sym("fin", fin.numel())
    A_u = [(d_s[2 * i], d_s[2 * i + 1]) for i in range(n)]
    D = [(d_s[2 * n + 2 * i], d_s[2 * n + 2 * i + 1]) for i in range(n)]
    inv_na = [d_s[4 * n + i] for i in range(n)]
    stl = [st_s[i] for i in range(_NST)]
    it_fn = ca.Function(f"{name}_iter", [d_s, st_s], [ca.vertcat(*_iteration(A_u, D, inv_na, stl))], {"cse": True})
    keep_fn = ca.Function(f"{name}_hold", [d_s, st_s], [st_s])
    cond = ca.Function.if_else(f"{name}_step", it_fn, keep_fn)
    runs_fn = ca.Function(f"{name}_runs", [st_s], [_runs(stl)])
    fpre = dict(r=(fin_s[0], fin_s[1], fin_s[2]), xp=[fin_s[3 + i] for i in range(n)],
                Nrow=[(fin_s[3 + n + 2 * i], fin_s[4 + n + 2 * i]) for i in range(n)],
                s=fin_s[3 + 3 * n], static_ok=fin_s[4 + 3 * n])
    f_, ok_, it_ = _finish(fpre, stl)
    fin_fn = ca.Function(f"{name}_cert", [fin_s, st_s], [f_, ok_, it_], {"cse": True})
    MX = ca.MX
    Jm, Fm = MX.sym("J", n, k), MX.sym("F", k)
    lom, him, wm, frm = (MX.sym(nm, n) for nm in ("f_min", "f_max", "w", "f_ref"))
    rhom = MX.sym("rho")
    dm, st, fm = pre_fn(Jm, Fm, lom, him, wm, rhom, frm)
    for _ in range(int(n_iter)):
        st = cond(runs_fn(st), dm, st)
    f, ok, it = fin_fn(fm, st)
    return ca.Function(name, [Jm, Fm, lom, him, wm, rhom, frm], [f, ok, it],
                       ["J", "F", "f_min", "f_max", "w", "rho", "f_ref"], ["f", "ok", "iters"])


def fast_qp_function(J_home: np.ndarray, n_iter: int = FAST_N_ITER, name: str = "alloc_fast_qp") -> ca.Function:
    r"""The solver (:func:`fast_qp_mx`) ``(J, F, f_min, f_max, w, rho, f_ref) ->
    (f, ok, iters)`` (``J`` is ``n x k``), partition from ``J_home``
    (:func:`basic_partition`). ``ok = 1``: certified optimum; ``0``: use the exhaustive
    path (see the module docstring)."""
    J0 = np.asarray(J_home, float)
    n, k = J0.shape
    basic, free, rows = basic_partition(J0)
    return fast_qp_mx(n, k, basic, free, rows, n_iter, name)


# ----------------------------------------------------------------------------- hand-written C
#: The whole alloc8 step's hot path in plain C (:func:`fast_core_c`): the same arithmetic as
#: the SX graphs above and :func:`optctl.codegen.alloc_law.allocation_law` (basis tracking
#: sharing the Cholesky factor of ``J^T J``, the static-pivot elimination, the dual active
#: set, the certificate, the diagnostics), with locals the compiler keeps in registers
#: instead of CasADi's work array. Uncertified steps call ``@P@_slow``: the CasADi-generated
#: law without this path (the exhaustive closed form and the fallback), so the worst case
#: is this path plus that bounded enumeration. Stack: about 1.5 KB of local arrays.
FAST_CORE_C = r"""
/* ---- optctl alloc8 core: hand-written hot path (optctl.codegen.alloc_fast.fast_core_c) ----
 * arg[0..3] = x [vec(E_prev) (@N@ x 2, column-major), f_prev], y [vec(J^T) row-major, F,
 * f_min, f_max], r (none), p [w, rho, f_pref, smooth, df_max]; res[0..3] = u, x_next,
 * status, diag. The certified 2-D dual active set runs first (at most @NIT@ iterations);
 * when its KKT certificate fails the whole step is @P@_slow (CasADi: exhaustive closed
 * form, direction-preserving fallback). */
static const int @P@_af_basic[@K@] = {@BASIC@};
static const int @P@_af_free[2] = {@FREE@};
static const int @P@_af_rows[@K@] = {@ROWS@};
static const casadi_real @P@_af_ehome[2 * @N@] = {@EHOME@};

#define @P@_AF_MAX(a, b) ((a) > (b) ? (a) : (b)) /* operands finite here (libm's fmax is a call) */
#define @P@_AF_MIN(a, b) ((a) < (b) ? (a) : (b))

/* E = M (M^T M)^{-1/2}, M = P_N E_a the projection of the anchor on null(J^T). With the
 * null-space basis N of the elimination (rows Nr), P_N = N G^{-1} N^T, G = N^T N = [g00 g01;
 * g01 g11], so M = N Y, Y = G^{-1} N^T E_a (2x2) and M^T M = (N^T E_a)^T Y. Returns det(M^T M). */
static casadi_real @P@_af_track(casadi_real Nr[@N@][2], casadi_real g00, casadi_real g01, casadi_real g11,
                                const casadi_real *Ea, casadi_real *E) {
  casadi_real C00 = 0, C01 = 0, C10 = 0, C11 = 0, ig, Y00, Y01, Y10, Y11, S00, S01, S11, det, sd, t;
  casadi_real R00, R01, R11, Rd, Z00, Z01, Z10, Z11;
  int i;
  for (i = 0; i < @N@; ++i) {  /* C = N^T E_a */
    C00 += Nr[i][0] * Ea[i]; C01 += Nr[i][0] * Ea[@N@ + i];
    C10 += Nr[i][1] * Ea[i]; C11 += Nr[i][1] * Ea[@N@ + i];
  }
  ig = 1.0 / (g00 * g11 - g01 * g01);
  Y00 = (g11 * C00 - g01 * C10) * ig; Y01 = (g11 * C01 - g01 * C11) * ig;
  Y10 = (g00 * C10 - g01 * C00) * ig; Y11 = (g00 * C11 - g01 * C01) * ig;
  S00 = C00 * Y00 + C10 * Y10; S01 = C00 * Y01 + C10 * Y11; S11 = C01 * Y01 + C11 * Y11;
  det = S00 * S11 - S01 * S01;
  sd = sqrt(@P@_AF_MAX(det, 0.0));
  t = sqrt(S00 + S11 + 2 * sd);
  R00 = (S00 + sd) / t; R01 = S01 / t; R11 = (S11 + sd) / t;  /* (M^T M)^{1/2} */
  Rd = 1.0 / (R00 * R11 - R01 * R01);
  Z00 = (Y00 * R11 - Y01 * R01) * Rd; Z01 = (Y01 * R00 - Y00 * R01) * Rd;  /* Z = Y R^{-1} */
  Z10 = (Y10 * R11 - Y11 * R01) * Rd; Z11 = (Y11 * R00 - Y10 * R01) * Rd;
  for (i = 0; i < @N@; ++i) {  /* E = N Z */
    E[i] = Nr[i][0] * Z00 + Nr[i][1] * Z10;
    E[@N@ + i] = Nr[i][0] * Z01 + Nr[i][1] * Z11;
  }
  return det;
}

/* the most violated of the 2n half-planes a.u <= d at u (normalised; first of ties) */
static casadi_real @P@_af_viol(casadi_real A[@N@][2], casadi_real D[@N@][2], const casadi_real *ina,
                               casadi_real u0, casadi_real u1, casadi_real *a0, casadi_real *a1, casadi_real *dv) {
  casadi_real best = -1e300, b0 = 0, b1 = 0, bd = 0;
  int i;
  for (i = 0; i < @N@; ++i) {
    casadi_real si = A[i][0] * u0 + A[i][1] * u1, v;
    v = (si - D[i][0]) * ina[i];
    if (v > best) { best = v; b0 = A[i][0]; b1 = A[i][1]; bd = D[i][0]; }
    v = (-si - D[i][1]) * ina[i];
    if (v > best) { best = v; b0 = -A[i][0]; b1 = -A[i][1]; bd = D[i][1]; }
  }
  *a0 = b0; *a1 = b1; *dv = bd;
  return best;
}

int @P@_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {
  const casadi_real *x = arg[0], *y = arg[1], *p = arg[3];
  const casadi_real *JT, *Fd, *fmn, *fmx, *wv, *fpf, *fpv;
  casadi_real Mx[@K@][@K@ + 3], E[2 * @N@], Nr[@N@][2], xp[@N@], lo[@N@], hi[@N@];
  casadi_real A[@N@][2], D[@N@][2], ina[@N@], f[@N@];
  casadi_real al, rho, sig, dfm, s = 1.0, inv_s, amax = 0, H00 = 0, H01 = 0, H11 = 0, g0 = 0, g1 = 0;
  casadi_real G00 = 0, G01 = 0, G11 = 0, c0 = 0, c1 = 0, r00, r01, r11, hd, z0, z1, resid;
  /* dual active set state: u, two active slots (normal, multiplier, on), pending */
  casadi_real u0, u1, s1a0 = 0, s1a1 = 0, s1l = 0, s2a0 = 0, s2a1 = 0, s2l = 0;
  casadi_real pa0 = 0, pa1 = 0, pd = 0, pl = 0, viol, va0, va1, vd;
  int on1 = 0, on2 = 0, pend = 0, fail = 0, ok = 1, i, j, q, c, it;
  if (!x || !y || !p) return @P@_slow(arg, res, iw, w, mem);
  JT = y; Fd = y + @N@ * @K@; fmn = Fd + @K@; fmx = fmn + @N@;
  wv = p; rho = p[@N@]; fpf = p + @N@ + 1; sig = p[2 * @N@ + 1]; dfm = p[2 * @N@ + 2]; fpv = x + 2 * @N@;
  /* rate-limited bounds, scaling */
  for (i = 0; i < @N@; ++i) {
    lo[i] = @P@_AF_MIN(@P@_AF_MAX(fmn[i], fpv[i] - dfm), fmx[i]);
    hi[i] = @P@_AF_MAX(@P@_AF_MIN(fmx[i], fpv[i] + dfm), fmn[i]);
    s = @P@_AF_MAX(s, @P@_AF_MAX(fabs(lo[i]), fabs(hi[i])));
  }
  inv_s = 1.0 / s;
  /* static-pivot elimination of [A | F B] (A = the basic legs' columns of J^T) */
  for (c = 0; c < @K@; ++c) {
    const casadi_real *row = JT + @P@_af_rows[c] * @N@;
    for (q = 0; q < @K@; ++q) { Mx[c][q] = row[@P@_af_basic[q]]; amax = @P@_AF_MAX(amax, fabs(Mx[c][q])); }
    Mx[c][@K@] = Fd[@P@_af_rows[c]]; Mx[c][@K@ + 1] = row[@P@_af_free[0]]; Mx[c][@K@ + 2] = row[@P@_af_free[1]];
  }
  for (c = 0; c < @K@; ++c) {
    casadi_real pv = Mx[c][c], ip;
    if (!(fabs(pv) >= 1e-6 * amax)) ok = 0;
    ip = 1.0 / (pv != 0 ? pv : 1.0);
    for (q = c + 1; q < @K@ + 3; ++q) Mx[c][q] *= ip;
    for (i = c + 1; i < @K@; ++i) {
      casadi_real fct = Mx[i][c];
      for (q = c + 1; q < @K@ + 3; ++q) Mx[i][q] -= fct * Mx[c][q];
    }
  }
  for (c = @K@ - 1; c >= 0; --c)  /* back substitution: columns K.. of Mx become V */
    for (q = @K@; q < @K@ + 3; ++q) {
      casadi_real v = Mx[c][q];
      for (j = c + 1; j < @K@; ++j) v -= Mx[c][j] * Mx[j][q];
      Mx[c][q] = v;
    }
  for (c = 0; c < @K@; ++c) {
    i = @P@_af_basic[c];
    Nr[i][0] = -Mx[c][@K@ + 1]; Nr[i][1] = -Mx[c][@K@ + 2]; xp[i] = Mx[c][@K@] * inv_s;
  }
  i = @P@_af_free[0]; Nr[i][0] = 1.0; Nr[i][1] = 0.0; xp[i] = 0.0;
  i = @P@_af_free[1]; Nr[i][0] = 0.0; Nr[i][1] = 1.0; xp[i] = 0.0;
  /* reduced Hessian and gradient, H = R^T R */
  for (i = 0; i < @N@; ++i) {
    casadi_real w2 = wv[i] * wv[i], n0 = Nr[i][0], n1 = Nr[i][1], e = xp[i] - ((1 - sig) * fpf[i] + sig * fpv[i]) * inv_s;
    G00 += n0 * n0; G01 += n0 * n1; G11 += n1 * n1; c0 += n0 * xp[i]; c1 += n1 * xp[i];
    H00 += w2 * n0 * n0; H01 += w2 * n0 * n1; H11 += w2 * n1 * n1; g0 += w2 * n0 * e; g1 += w2 * n1 * e;
  }
  /* the tracked null-space basis; re-anchored on the home basis when it lost alignment */
  al = @P@_af_track(Nr, G00, G01, G11, x, E);
  if (!(al >= 1e-6)) al = @P@_af_track(Nr, G00, G01, G11, @P@_af_ehome, E);
  H00 += 2 * rho * G00; H01 += 2 * rho * G01; H11 += 2 * rho * G11; g0 += 2 * rho * c0; g1 += 2 * rho * c1;
  r00 = sqrt(@P@_AF_MAX(H00, 1e-300));
  r01 = H01 / r00;
  hd = H11 - r01 * r01;
  r11 = sqrt(@P@_AF_MAX(hd, 1e-300));
  if (!(hd > 1e-14 * (H00 + H11))) ok = 0;
  /* half-planes in u = R z: a_i = R^{-T} N_i, a_i.u <= ub_i - xp_i, -a_i.u <= xp_i - lb_i */
  u0 = -g0 / r00; u1 = (-g1 - r01 * u0) / r11;
  for (i = 0; i < @N@; ++i) {
    casadi_real a0 = Nr[i][0] / r00, a1 = (Nr[i][1] - r01 * a0) / r11;
    A[i][0] = a0; A[i][1] = a1;
    D[i][0] = hi[i] * inv_s - xp[i]; D[i][1] = xp[i] - lo[i] * inv_s;
    ina[i] = 1.0 / sqrt(@P@_AF_MAX(a0 * a0 + a1 * a1, 1e-300));
  }
  viol = @P@_af_viol(A, D, ina, u0, u1, &va0, &va1, &vd);
  /* Goldfarb-Idnani dual active set (at most two active half-planes in 2-D), @NIT@ iterations at most */
  for (it = 0; ok && it < @NIT@ && (pend || viol > 1e-10); ++it) {
    casadi_real ap0 = pend ? pa0 : va0, ap1 = pend ? pa1 : va1, dp = pend ? pd : vd, lp = pend ? pl : 0.0;
    casadi_real zd0, zd1, r1 = 0, r2 = 0, zz, t1, t2, t, q1 = 1e300, q2 = 1e300, l1n, l2n;
    int full;
    if (on2) {  /* [a1 a2] r = a_p, no direction left */
      casadi_real det = s1a0 * s2a1 - s1a1 * s2a0, idt = 1.0 / (det != 0 ? det : 1.0);
      r1 = (ap0 * s2a1 - ap1 * s2a0) * idt; r2 = (s1a0 * ap1 - s1a1 * ap0) * idt;
      zd0 = 0; zd1 = 0;
    } else if (on1) {  /* step along the active line */
      casadi_real n1 = s1a0 * s1a0 + s1a1 * s1a1, pr = (ap0 * s1a0 + ap1 * s1a1) * (1.0 / (n1 > 0 ? n1 : 1.0));
      r1 = pr; zd0 = -(ap0 - pr * s1a0); zd1 = -(ap1 - pr * s1a1);
    } else {
      zd0 = -ap0; zd1 = -ap1;
    }
    zz = zd0 * zd0 + zd1 * zd1;
    t2 = zz > 1e-300 ? (ap0 * u0 + ap1 * u1 - dp) / zz : 1e300;
    if (on1 && r1 > 0) q1 = s1l / r1;
    if (on2 && r2 > 0) q2 = s2l / r2;
    t1 = @P@_AF_MIN(q1, q2);
    t = @P@_AF_MIN(t1, t2);
    if (t >= 0.5e300) { fail = 1; break; }  /* dual unbounded: empty polygon */
    u0 += t * zd0; u1 += t * zd1;
    l1n = s1l - t * r1; l2n = s2l - t * r2; lp += t;
    full = t2 <= t1;
    if (full) {  /* full step: p joins the active set */
      if (!on1) { s1a0 = ap0; s1a1 = ap1; s1l = lp; on1 = 1; s2l = l2n; }
      else { s1l = l1n; s2a0 = ap0; s2a1 = ap1; s2l = lp; on2 = 1; }
    } else if (q1 <= q2) {  /* partial step blocked by slot 1: drop it, slot 2 moves up */
      s1a0 = on2 ? s2a0 : 0.0; s1a1 = on2 ? s2a1 : 0.0; s1l = on2 ? l2n : 0.0; on1 = on2;
      s2a0 = s2a1 = s2l = 0.0; on2 = 0;
    } else {  /* partial step blocked by slot 2: drop it */
      s1l = l1n;
      s2a0 = s2a1 = s2l = 0.0; on2 = 0;
    }
    pend = !full;  /* partial step: p stays pending with its multiplier */
    pa0 = ap0; pa1 = ap1; pd = dp; pl = lp;
    viol = @P@_af_viol(A, D, ina, u0, u1, &va0, &va1, &vd);
  }
  ok = ok && !fail && !pend && viol <= 1e-10 && (on1 ? s1l : 0.0) >= -1e-12 && (on2 ? s2l : 0.0) >= -1e-12;
  if (!ok) return @P@_slow(arg, res, iw, w, mem);  /* exhaustive closed form / fallback */
  z1 = u1 / r11;
  z0 = (u0 - r01 * z1) / r00;
  resid = 0;
  for (i = 0; i < @N@; ++i) f[i] = s * (xp[i] + Nr[i][0] * z0 + Nr[i][1] * z1);
  for (j = 0; j < @K@; ++j) {
    casadi_real v = 0;
    for (i = 0; i < @N@; ++i) v += JT[j * @N@ + i] * f[i];
    resid = @P@_AF_MAX(resid, fabs(v - Fd[j]));
  }
  if (res[0]) for (i = 0; i < @N@; ++i) res[0][i] = f[i];
  if (res[1]) {
    for (i = 0; i < 2 * @N@; ++i) res[1][i] = E[i];
    for (i = 0; i < @N@; ++i) res[1][2 * @N@ + i] = f[i];
  }
  if (res[2]) res[2][0] = 0.0;  /* Status.OK */
  if (res[3]) {
    casadi_real fr0 = 0, fr1 = 0;
    for (i = 0; i < @N@; ++i) { fr0 += E[i] * f[i]; fr1 += E[@N@ + i] * f[i]; }
    res[3][0] = 1.0; res[3][1] = al; res[3][2] = fr0; res[3][3] = fr1; res[3][4] = resid;
  }
  return 0;
}
"""


def fast_core_c(P: str, J_home: np.ndarray, E_home: np.ndarray, n_iter: int = FAST_N_ITER) -> str:
    """C text of ``<P>_core`` (:data:`FAST_CORE_C`) for the ``n x k`` law with home Jacobian
    ``J_home`` (static partition, :func:`basic_partition`) and home null-space basis
    ``E_home`` (``n x 2``, the re-anchoring basis). Needs ``<P>_slow`` (the law without
    this path) defined before it."""
    J0 = np.asarray(J_home, float)
    n, k = J0.shape
    basic, free, rows = basic_partition(J0)
    Eh = np.asarray(E_home, float).reshape(n, 2)
    if int(n_iter) < 1:
        raise ConfigError("fast_core_c: n_iter must be >= 1 (n_iter = 0 is the plain CasADi core)")
    vals = {"P": P, "N": str(n), "K": str(k), "NIT": str(int(n_iter)),
            "BASIC": ", ".join(map(str, basic)), "FREE": ", ".join(map(str, free)),
            "ROWS": ", ".join(map(str, rows)),
            "EHOME": ", ".join(repr(float(v)) for v in Eh.reshape(-1, order="F"))}
    out = FAST_CORE_C
    for key, v in vals.items():
        out = out.replace(f"@{key}@", v)
    return out
