r"""The bounded 8x6 allocation QP as a step-protocol law (code-generation target ``alloc8``).

Wraps :func:`optctl.allocation.null_space_qp_function` (exact closed-form enumeration
of the bounded null-space QP, one ``casadi.Function``) and
:func:`optctl.allocation.null_basis_function` into a :class:`~optctl.protocol.CasadiLaw`
that solves, every control period,

.. math::

    \min_f\ \tfrac12 \lVert \operatorname{diag}(w)(f - f_{\rm ref})\rVert^2
    + \rho \lVert E^T f\rVert^2
    \quad\text{s.t.}\quad J^T f = \alpha F,\quad
    \max(\underline f, f_{k-1} - \Delta f) \le f \le \min(\overline f, f_{k-1} + \Delta f),

with :math:`\alpha = 1` when the demand is reachable (status ``OK``) and otherwise the
largest reachable :math:`\alpha < 1` (direction-preserving saturation, status
``FALLBACK``), :math:`f_{\rm ref} = (1 - \sigma) f_{\rm pref} + \sigma f_{k-1}`
(``smooth`` :math:`\sigma \in [0, 1]` pulls towards the previous force), seed 002(b)
(HPM-2AR shaking table: ``f = (J^T)^+ F + E \xi``, internal force :math:`F_r = E^T f`,
``shared/docs/seed-equations.md`` 002(b)). Since :math:`E E^T = P_N = I - J (J^T J)^{-1}
J^T` the optimal force does not depend on which orthonormal null-space basis is used;
the basis only names the internal-force diagnostics :math:`F_r`.

Step protocol
-------------
``y = [vec(J^T) (n k, row-major J^T = column-major J), F (k), f_min (n), f_max (n)]``,
``r`` empty, ``u = f`` [N]. State ``x = [vec(E_{k-1}) (n m), f_{k-1} (n)]``: the
null-space basis of the previous sample (tracked, continuous; when the anchor has
lost alignment — ``det(M^T M) < 1e-6`` — the home-pose basis is used as anchor
instead) and the previous force (rate limit, smoothing). Parameters ``p = [w (n), rho,
f_pref (n), smooth, df_max_N]`` (``df_max_N = 1e12`` disables the rate limit).
Diagnostics ``[alpha, alignment2, Fr_1..Fr_m, |J^T f - F|_inf]``.

Structure of the CasADi-generated C of this graph (the ``n_iter = 0`` law; ``<prefix>_slow``
of the default one; ``codegen_expand = False`` keeps the MX graph): the
basis step, the feasible-branch QP (:func:`_qp_feasible`, :math:`1 + 2n` exact
candidates) and the post-processing are flat SX routines; two explicit conditionals
(``casadi.Function.if_else``) run the home re-anchoring and the fallback
(:func:`_fallback_function`, a C loop over leg pairs) only when needed. Measured with
``optctl bench codegen --alloc`` (2 cores shared with other jobs, load 3-4, so
absolute numbers vary by ~1.5x between runs): C step median 2.3-3.4 µs on the recorded
trajectory (7 % unreachable demands; p99 18-32 µs = the fallback steps, ~15 µs each),
2.25 µs median / 2.35 µs p99 on reachable demands only; OSQP's embedded C of the same
QP (``parameters='matrices'``, refactorisation per step, warm start) 27 µs median /
83 µs p99 at rho = 1 (32 / 202 µs at rho = 0.1), its solution within 0.08 N of
``alloc8`` (OSQP eps 1e-5 of 36.4 kN). The closed form is therefore the default
allocation artefact; it is exact (no solver tolerance: C vs Python <= 1e-9).

First path (since issue 17): the certified 2-D dual active set of
:mod:`optctl.codegen.alloc_fast` (static-pivot elimination over six basic legs chosen
from ``J_home``, at most ``n_iter`` Goldfarb-Idnani iterations each behind a
short-circuit conditional, KKT certificate); the exhaustive stage above, and the
fallback, run only when its certificate fails (unreachable demand, ill-conditioned
basic block or rank-deficient ``J``, more iterations). Same optimum to rounding
(``tests/test_alloc_fast.py``).

Generated C (:class:`AllocationLaw`, ``n_iter >= 1``): the package's core is not the
CasADi code of this graph but a hand-written C step
(:func:`optctl.codegen.alloc_fast.fast_core_c`): the same elimination, dual active set
and certificate, the tracked basis computed from the elimination's null-space basis
(:math:`P_N = N (N^TN)^{-1} N^T`, 2x2 algebra instead of a Cholesky factor of
:math:`J^TJ`), the rate limit, smoothing and diagnostics, all in register locals; when
the certificate fails the core calls ``<prefix>_slow``, the CasADi code of this law with
``n_iter = 0`` (the exhaustive closed form and the fallback: the Python result on those
steps exactly). The CasADi code of the whole graph had cost 11.8k instructions per step
at a low instruction rate (every intermediate a store to its 24 KB work array, every
input read behind a NULL test, 230 KB of code, ``fmin``/``fmax`` library calls, MX glue
between ten sub-functions): 0.81x DAQP's time (warm, ``H`` formed in C; 0.45x its
instructions). The hand-written step: 5.5k instructions per step including the
package wrapper's input checks (DAQP warm with ``H`` formed: 25.2k), 0.22x by
``optctl bench alloc --callgrind``; 0.26x (median) / 0.30x (p99) DAQP warm's time by
``optctl bench peers --problems alloc8`` at a load average of 5.7 on 2 cores. The C
equals the Python law (``tests/test_alloc8_core.py``: certified, exhaustive, fallback and
re-anchored steps from random states; the package replay) and quadprog to 1e-9 (scaled)
on the 2000 reachable benchmark instances and on random saturating ones. Worst case:
an uncertified step is the hot path plus ``<prefix>_slow``, about 100k instructions
(measured on unreachable demands, where the fallback's 28 leg pairs run).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.allocation import (
    force_bounds,
    null_basis_function,
    null_space_qp_function,
    reference_null_basis,
)
from optctl.codegen.alloc_fast import FAST_CORE_C, FAST_N_ITER, basic_partition, fast_core_c, fast_qp_mx
from optctl.exceptions import ConfigError
from optctl.protocol import CasadiLaw

__all__ = ["allocation_law", "alloc_trajectory", "home_jacobian", "ALLOC_DT_S", "AllocationLaw"]

ALLOC_DT_S = 1e-3  # [s] 1 kHz shaking-table allocation rate (seed 002(b))


def home_jacobian(seed: int = 0) -> np.ndarray:
    """8x6 Jacobian of the HPM-2AR-like table of :mod:`optctl.models.alloc_geometry` at the home pose
    (geometry perturbed by 5 mm, ``seed``)."""
    from optctl.models.alloc_geometry import leg_jacobian, shaking_table_geometry

    p_m, b_m = shaking_table_geometry(perturb_m=0.005, seed=seed)
    return leg_jacobian(np.zeros(6), p_m, b_m)


def _gram(J: ca.SX) -> ca.SX:
    """``J^T J`` computing each of the symmetric entries once."""
    k = J.shape[1]
    G = ca.SX(k, k)
    for i in range(k):
        for j in range(i, k):
            G[i, j] = ca.dot(J[:, i], J[:, j])
            if j != i:
                G[j, i] = G[i, j]
    return G


def _chol(S: ca.SX) -> list[list]:
    """Unrolled Cholesky factor ``L`` (lists of SX) of a small SPD matrix ``S = L L^T``."""
    k = S.shape[0]
    L = [[ca.SX(0)] * k for _ in range(k)]
    for j in range(k):
        d = S[j, j]
        for q in range(j):
            d = d - L[j][q] * L[j][q]
        L[j][j] = ca.sqrt(ca.fmax(d, 1e-300))
        for i in range(j + 1, k):
            v = S[i, j]
            for q in range(j):
                v = v - L[i][q] * L[j][q]
            L[i][j] = v / L[j][j]
    return L


def _chol_solve(L: list[list], B: ca.SX) -> ca.SX:
    """Solve ``L L^T X = B`` (forward and back substitution, column by column)."""
    k = len(L)
    cols = []
    for c in range(B.shape[1]):
        z = [None] * k
        for i in range(k):
            v = B[i, c]
            for q in range(i):
                v = v - L[i][q] * z[q]
            z[i] = v / L[i][i]
        x = [None] * k
        for i in reversed(range(k)):
            v = z[i]
            for q in range(i + 1, k):
                v = v - L[q][i] * x[q]
            x[i] = v / L[i][i]
        cols.append(ca.vertcat(*x))
    return ca.horzcat(*cols)


def _inv2(M: ca.SX) -> tuple[ca.SX, ca.SX]:
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / det, det


def _track_basis(L: list[list], J: ca.SX, Ea: ca.SX) -> tuple[ca.SX, ca.SX]:
    r""":func:`optctl.allocation.null_basis_function` for ``m = 2`` sharing the Cholesky
    factor of :math:`J^T J`: :math:`M = E_a - J (J^T J)^{-1} J^T E_a`,
    :math:`E = M (M^T M)^{-1/2}` (closed-form 2x2 square root), ``det(M^T M)``."""
    M = Ea - J @ _chol_solve(L, J.T @ Ea)
    S = M.T @ M
    sd = ca.sqrt(ca.fmax(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0], 0.0))
    t = ca.sqrt(S[0, 0] + S[1, 1] + 2 * sd)
    R = (S + sd * ca.SX.eye(2)) / t
    Rinv, _ = _inv2(R)
    return M @ Rinv, S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]


_TOL, _BIG, _EPS = 1e-9, 1e300, 1e-12


def _qp_feasible(E, xp, H, g, lo_s, hi_s):
    r"""Exact minimiser of :math:`\tfrac12\xi^T H\xi + g^T\xi` over the polygon
    :math:`\ell \le E\xi \le h` (:math:`\xi \in \mathbb{R}^2`), and whether it exists.

    Candidates: the unconstrained minimiser and, on each of the :math:`2n` boundary
    lines :math:`e_i^T\xi = t`, the 1-D minimiser clipped to the line's segment inside
    the other slabs (the optimum of a strictly convex problem whose unconstrained
    minimiser is infeasible lies on the boundary, i.e. on one of these segments, and
    the clipped 1-D minimiser is the best point of a segment). Every candidate is
    checked against the slabs with tolerance :math:`10^{-9}` (scaled units) as in
    :func:`optctl.allocation.null_space_qp`; the feasible one of least cost wins
    (ties averaged).
    """
    n = E.shape[0]
    a = [E[i, :].T for i in range(n)]
    Hinv, _ = _inv2(H)
    xi0 = -(Hinv @ g)

    def obj(xi):
        return 0.5 * ca.dot(xi, H @ xi) + ca.dot(g, xi)

    def feasible(xi, skip):
        sv = E @ xi
        viol = [ca.fmax(sv[l] - hi_s[l], lo_s[l] - sv[l]) for l in range(n) if l != skip]
        return ca.mmax(ca.vertcat(*viol)) <= _TOL

    X, C = [xi0], [ca.if_else(feasible(xi0, -1), obj(xi0), _BIG)]
    dot = {}
    crs = {}
    for i in range(n):
        for l in range(i + 1, n):
            dot[i, l] = dot[l, i] = a[i][0] * a[l][0] + a[i][1] * a[l][1]
            crs[i, l] = a[l][1] * a[i][0] - a[l][0] * a[i][1]  # a_l . d_i, d_i = perp(a_i)
            crs[l, i] = -crs[i, l]
    for i in range(n):
        na2 = a[i][0] * a[i][0] + a[i][1] * a[i][1]
        ok = na2 > _EPS
        inv_na2 = 1.0 / ca.if_else(ok, na2, 1.0)
        d = ca.vertcat(-a[i][1], a[i][0])
        Hd = H @ d
        dHd = ca.dot(d, Hd)
        gd = ca.dot(g, d)
        inv_dHd = 1.0 / ca.if_else(dHd > 0, dHd, 1.0)
        coef = []
        for l in range(n):
            if l == i:
                continue
            c = crs[i, l]
            par = ca.fabs(c) <= _EPS  # slab l parallel to line i: no bound on tau
            inv_c = 1.0 / ca.if_else(par, 1.0, c)
            coef.append((l, dot[i, l] * inv_na2, par, inv_c, par * _BIG, (1 - par) * _BIG))
        for t in (lo_s[i], hi_s[i]):
            pvec = a[i] * (t * inv_na2)
            tau = -(ca.dot(Hd, pvec) + gd) * inv_dHd
            lows, ups = [], []
            pviol = []
            for l, kap, par, inv_c, big_par, big_npar in coef:
                base = t * kap  # = e_l^T p: slab value at tau = 0
                r_lo = (lo_s[l] - base) * inv_c
                r_hi = (hi_s[l] - base) * inv_c
                # parallel: the -/+1e300 shift removes the (finite, meaningless) tau bound
                lows.append(ca.fmin(r_lo, r_hi) - big_par)
                ups.append(ca.fmax(r_lo, r_hi) + big_par)
                pviol.append(ca.fmax(base - hi_s[l], lo_s[l] - base) - big_npar)
            t_lo, t_hi = ca.mmax(ca.vertcat(*lows)), ca.mmin(ca.vertcat(*ups))
            tau_c = ca.fmin(ca.fmax(tau, t_lo), t_hi)
            xe = pvec + tau_c * d
            # inside every non-parallel slab iff the segment is not empty (|e_l^T d| <= 1,
            # so a tau gap <= tol is a slab violation <= tol); parallel slabs checked directly
            feas = ca.logic_and(ok, ca.logic_and(t_lo <= t_hi + _TOL, ca.mmax(ca.vertcat(*pviol)) <= _TOL))
            X.append(xe)
            C.append(ca.if_else(feas, obj(xe), _BIG))
    Xm, Cv = ca.horzcat(*X), ca.vertcat(*C)
    mn = ca.mmin(Cv)
    onehot = Cv <= mn
    return (Xm @ onehot) / ca.fmax(ca.sum1(onehot), 1), mn < 0.5 * _BIG


def _qp_fallback(E, xp, lb, ub):
    r"""Direction-preserving saturation (:func:`optctl.allocation.null_space_qp_function`):
    the largest :math:`\alpha \in [0, 1]` for which :math:`J^T f = \alpha F` is
    reachable within the bounds, over the vertices :math:`\xi(\alpha) = M_{ij}^{-1}
    (b_S - \alpha x_{p,S})` of leg pairs (each slab gives :math:`\rho \le \alpha
    \sigma`, :math:`\sigma_l = e_l^T M_{ij}^{-1} x_{p,S} - x_{p,l}`), and that vertex
    (ties averaged). Returns ``(xi, alpha_best)``; ``alpha_best < 0`` when not even
    :math:`\alpha = 0` is reachable. Scaled units."""
    n = E.shape[0]
    HV, XA = [], []
    for i in range(n):
        for j in range(i + 1, n):
            M = ca.vertcat(E[i, :], E[j, :])
            det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
            ok = ca.fabs(det) > _EPS
            dd = ca.if_else(ok, det, 1.0)
            Minv = ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / dd
            T = E @ Minv
            xpS = ca.vertcat(xp[i], xp[j])
            v = Minv @ xpS
            sig = T @ xpS - xp
            others = [l for l in range(n) if l not in (i, j)]
            sgn = []
            for l in others:
                pos, neg = sig[l] > _EPS, sig[l] < -_EPS
                sgn.append((l, pos, neg, 1.0 / ca.if_else(ca.logic_or(pos, neg), sig[l], 1.0)))
            for bi in (lb[i], ub[i]):
                for bj in (lb[j], ub[j]):
                    bS = ca.vertcat(bi, bj)
                    u = Minv @ bS
                    sb = T @ bS
                    lows, highs, bads = [], [], []
                    for l, pos, neg, inv in sgn:
                        r_hi = sb[l] - ub[l]  # r_hi <= alpha sig_l
                        r_lo = lb[l] - sb[l]  # r_lo <= -alpha sig_l
                        lows.append(ca.if_else(pos, r_hi * inv, ca.if_else(neg, -r_lo * inv, -_BIG)))
                        highs.append(ca.if_else(neg, r_hi * inv, ca.if_else(pos, -r_lo * inv, _BIG)))
                        bads.append(ca.if_else(ca.logic_or(pos, neg), -_BIG, ca.fmax(r_hi, r_lo)))
                    lo_a = ca.fmax(0.0, ca.mmax(ca.vertcat(*lows)))
                    hi_a = ca.fmin(1.0, ca.mmin(ca.vertcat(*highs)))
                    valid = ca.logic_and(ca.logic_and(ok, ca.mmax(ca.vertcat(*bads)) <= _TOL), lo_a <= hi_a + _TOL)
                    HV.append(ca.if_else(valid, hi_a, -1.0))
                    XA.append(u - hi_a * v)
    hv = ca.vertcat(*HV)
    best = ca.mmax(hv)
    oh = hv >= best
    return (ca.horzcat(*XA) @ oh) / ca.fmax(ca.sum1(oh), 1), best


def _reduce(J, F, E, lo, hi, w, fref, rho, L=None):
    """Scaled reduced-problem data ``(s, lb, ub, xp, H, g, lo_s, hi_s)``."""
    s = ca.fmax(ca.fmax(ca.mmax(ca.fabs(lo)), ca.mmax(ca.fabs(hi))), 1.0)
    lb, ub, b, xref = lo / s, hi / s, F / s, fref / s
    w2 = w * w
    L = _chol(_gram(J)) if L is None else L
    xp = J @ _chol_solve(L, b)
    EtE = E.T @ E
    H = E.T @ (w2 * E) + 2 * rho * (EtE @ EtE)
    g = E.T @ (w2 * (xp - xref)) + 2 * rho * (EtE @ (E.T @ xp))
    return s, lb, ub, xp, H, g, lb - xp, ub - xp


def null_space_qp_sx(n: int, k: int, name: str = "alloc_nullspace_qp_sx") -> ca.Function:
    r""":func:`optctl.allocation.null_space_qp_function` for ``n - k = 2`` as one flat SX
    function: same signature ``(J, F, E, f_min, f_max, w, f_ref, rho) -> (f, status,
    alpha)``, same solution (checked to rounding in ``tests/test_codegen_qp.py``), a
    much smaller expression: the feasible branch is the segment search of
    :func:`_qp_feasible` (:math:`1 + 2n` candidates instead of 137), the fallback the
    per-leg-pair vertex search of :func:`_qp_fallback`. :math:`x_p = J(J^TJ)^{-1}b` by
    an unrolled Cholesky factorisation. Both branches are evaluated here; the law
    (:func:`allocation_law`) runs the fallback only when needed.
    """
    if n - k != 2:
        raise ConfigError(f"null_space_qp_sx: n - k must be 2, got {n - k}")
    J, F, E = ca.SX.sym("J", n, k), ca.SX.sym("F", k), ca.SX.sym("E", n, 2)
    lo, hi, w, fref = (ca.SX.sym(nm, n) for nm in ("f_min", "f_max", "w", "f_ref"))
    rho = ca.SX.sym("rho")
    s, lb, ub, xp, H, g, lo_s, hi_s = _reduce(J, F, E, lo, hi, w, fref, rho)
    xi, found = _qp_feasible(E, xp, H, g, lo_s, hi_s)
    xia, best = _qp_fallback(E, xp, lb, ub)
    alpha = ca.fmax(best, 0.0)
    f_fb = ca.if_else(best >= 0, s * (alpha * xp + E @ xia), ca.fmin(ca.fmax(ca.SX.zeros(n), lo), hi))
    f = ca.if_else(found, s * (xp + E @ xi), f_fb)
    return ca.Function(name, [J, F, E, lo, hi, w, fref, rho],
                       [f, ca.if_else(found, 0.0, 4.0), ca.if_else(found, 1.0, alpha)],
                       ["J", "F", "E", "f_min", "f_max", "w", "f_ref", "rho"], ["f", "status", "alpha"])


def _fallback_function(n: int, name: str = "alloc") -> ca.Function:
    r"""The fallback branch as a compact MX function ``(E, xp, lb, ub, s, lo, hi) ->
    [f; alpha]``: :func:`_qp_fallback` per leg pair, mapped (a C loop over the
    :math:`\binom{n}{2}` pairs, small code) and reduced (best :math:`\alpha`, ties
    averaged). Same result as the flat :func:`_qp_fallback`."""
    SX = ca.SX
    E, xp, lb, ub = SX.sym("E", n, 2), SX.sym("xp", n), SX.sym("lb", n), SX.sym("ub", n)
    ei, ej, mask = SX.sym("ei", n), SX.sym("ej", n), SX.sym("mask", n)
    ai, aj = E.T @ ei, E.T @ ej
    xpi, xpj = ca.dot(ei, xp), ca.dot(ej, xp)
    M = ca.vertcat(ai.T, aj.T)
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    ok = ca.fabs(det) > _EPS
    dd = ca.if_else(ok, det, 1.0)
    Minv = ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / dd
    T = E @ Minv
    xpS = ca.vertcat(xpi, xpj)
    v = Minv @ xpS
    sig = T @ xpS - xp
    pos, neg = sig > _EPS, sig < -_EPS
    inv = 1.0 / ca.if_else(ca.logic_or(pos, neg), sig, 1.0)
    on = mask > 0.5
    HV, XA = [], []
    for bi in (ca.dot(ei, lb), ca.dot(ei, ub)):
        for bj in (ca.dot(ej, lb), ca.dot(ej, ub)):
            bS = ca.vertcat(bi, bj)
            u = Minv @ bS
            sb = T @ bS
            r_hi = sb - ub  # r_hi <= alpha sig
            r_lo = lb - sb  # r_lo <= -alpha sig
            low = ca.if_else(on, ca.if_else(pos, r_hi * inv, ca.if_else(neg, -r_lo * inv, -_BIG)), -_BIG)
            high = ca.if_else(on, ca.if_else(neg, r_hi * inv, ca.if_else(pos, -r_lo * inv, _BIG)), _BIG)
            bad = ca.if_else(ca.logic_and(on, ca.logic_not(ca.logic_or(pos, neg))), ca.fmax(r_hi, r_lo), -_BIG)
            lo_a = ca.fmax(0.0, ca.mmax(low))
            hi_a = ca.fmin(1.0, ca.mmin(high))
            valid = ca.logic_and(ca.logic_and(ok, ca.mmax(bad) <= _TOL), lo_a <= hi_a + _TOL)
            HV.append(ca.if_else(valid, hi_a, -1.0))
            XA.append(u - hi_a * v)
    pair = ca.Function(f"{name}_fb_pair", [ei, ej, mask, E, xp, lb, ub], [ca.vertcat(*HV).T, ca.horzcat(*XA)],
                       {"cse": True})
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    I = np.eye(n)
    EI = ca.DM(np.stack([I[i] for i, _ in pairs], axis=1))
    EJ = ca.DM(np.stack([I[j] for _, j in pairs], axis=1))
    MK = ca.DM(np.stack([1.0 - I[i] - I[j] for i, j in pairs], axis=1))
    Em, xpm, lbm, ubm = ca.MX.sym("E", n, 2), ca.MX.sym("xp", n), ca.MX.sym("lb", n), ca.MX.sym("ub", n)
    sm, lom, him = ca.MX.sym("s"), ca.MX.sym("lo", n), ca.MX.sym("hi", n)
    hv, xa = pair.map(len(pairs), "serial")(EI, EJ, MK, Em, xpm, lbm, ubm)  # 1 x 4P, 2 x 4P
    hs, xs = SX.sym("hv", 1, 4 * len(pairs)), SX.sym("xa", 2, 4 * len(pairs))
    Ex, xpx, ss, los, his = SX.sym("E", n, 2), SX.sym("xp", n), SX.sym("s"), SX.sym("lo", n), SX.sym("hi", n)
    best = ca.mmax(hs)
    oh = (hs >= best).T
    xia = (xs @ oh) / ca.fmax(ca.sum1(oh), 1)
    alpha = ca.fmax(best, 0.0)
    f_fb = ca.if_else(best >= 0, ss * (alpha * xpx + Ex @ xia), ca.fmin(ca.fmax(SX.zeros(n), los), his))
    reduce = ca.Function(f"{name}_fb_reduce", [hs, xs, Ex, xpx, ss, los, his], [ca.vertcat(f_fb, alpha)],
                         {"cse": True})
    return ca.Function(f"{name}_fallback", [Em, xpm, lbm, ubm, sm, lom, him],
                       [reduce(hv, xa, Em, xpm, sm, lom, him)])


class AllocationLaw(CasadiLaw):
    r"""The alloc8 law (:func:`allocation_law`, ``n_iter >= 1``) whose generated C core is
    hand-written for the hot path (:func:`optctl.codegen.alloc_fast.fast_core_c`: basis
    tracking, the certified 2-D dual active set, the diagnostics, in plain C with register
    locals) and calls the CasADi-generated law without the fast path (``slow_function``,
    the exhaustive closed form and the fallback) only when the certificate fails. The
    Python step is ``function`` (the CasADi graph with both paths); the package's replay
    test and ``tests/test_alloc8_core.py`` check that the C equals it."""

    slow_function: ca.Function
    J_home: np.ndarray
    E_home: np.ndarray
    n_iter: int

    def codegen_hash_parts(self) -> list[bytes]:
        return [self.slow_function.serialize().encode(), FAST_CORE_C.encode(),
                np.ascontiguousarray(self.J_home, float).tobytes(), np.ascontiguousarray(self.E_home, float).tobytes(),
                repr(int(self.n_iter)).encode()]

    def codegen_core(self, P: str, note: str) -> dict:
        """``<P>_core`` = the hand-written hot path, ``<P>_slow`` (CasADi) on uncertified steps."""
        import os
        import tempfile
        from pathlib import Path

        from optctl.exceptions import CodegenError

        f = self.slow_function
        xs = [ca.MX.sym(f.name_in(i), f.size1_in(i), 1) for i in range(4)]
        ys = [ca.densify(ca.reshape(v, v.numel(), 1)) for v in f.call(xs)]
        slow = ca.Function(f"{P}_slow", xs, ys, ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
        with tempfile.TemporaryDirectory() as tmp:
            cg = ca.CodeGenerator(f"{P}_core", {"with_header": True, "prefix": f"{P}_cs_",
                                                "casadi_int": "long long", "avoid_stack": True})
            cg.add(slow)
            cg.generate(tmp + os.sep)
            gen_c = (Path(tmp) / f"{P}_core.c").read_text()
            gen_h = (Path(tmp) / f"{P}_core.h").read_text()
        if "malloc" in gen_c or "stdio" in gen_c:  # no heap, no stdio in the package (no qrqp here)
            raise CodegenError(f"{self.name}: the CasADi part of the core uses the heap or stdio")
        core_c = note + gen_c + fast_core_c(P, self.J_home, self.E_home, self.n_iter)
        core_h = note + gen_h + (
            f"\n/* optctl: the alloc8 step, hand-written hot path + {P}_slow (optctl.codegen.alloc_fast) */\n"
            f"int {P}_core(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);\n")
        sizes = (max(4, int(slow.sz_arg())), max(4, int(slow.sz_res())), int(slow.sz_iw()), int(slow.sz_w()))
        return {"core_c": core_c, "core_h": core_h, "sizes": sizes, "files": {},
                "vendor_srcs": [], "vendor_wrapper": None}


def allocation_law(
    J_home: np.ndarray | None = None,
    *,
    rho: float = 0.1,
    w: np.ndarray | None = None,
    df_max_N: float = 1e12,
    smooth: float = 0.0,
    dt_s: float = ALLOC_DT_S,
    name: str = "alloc8",
    n_iter: int = FAST_N_ITER,
) -> CasadiLaw:
    r"""Bounded allocation QP law (module docstring) for an ``n x k`` actuator Jacobian.

    Parameters
    ----------
    J_home : numpy.ndarray, optional
        ``n x k`` Jacobian at the home pose: its reference null-space basis is the
        default state and the re-anchoring basis. Default :func:`home_jacobian`.
    rho : float
        Internal-force penalty :math:`\rho` (scaled units, ``optctl.allocation``).
    w : numpy.ndarray, optional
        Diagonal force weights (default ones).
    df_max_N : float
        Rate limit per sample [N] (``1e12`` = none).
    smooth : float
        :math:`\sigma` in ``f_ref = (1 - sigma) f_pref + sigma f_prev``.
    n_iter : int
        Iterations of the certified 2-D dual active set
        (:mod:`optctl.codegen.alloc_fast`) tried first; ``0`` = always the exhaustive
        closed form (the result is the same, to rounding).
    """
    J0 = home_jacobian() if J_home is None else np.asarray(J_home, float)
    n, k = J0.shape
    m = n - k
    if m != 2:
        raise ConfigError(f"allocation_law: n - k must be 2 (closed-form 2-D QP), got {n} x {k}")
    E_home = reference_null_basis(J0)
    nb = null_basis_function(n, k)  # numpy-side init only
    SX = ca.SX
    x = SX.sym("x", n * m + n)
    y = SX.sym("y", n * k + k + 2 * n)
    p = SX.sym("p", 2 * n + 3)
    E_prev = ca.reshape(x[: n * m], n, m)
    f_prev = x[n * m :]
    J = ca.reshape(y[: n * k], n, k)  # column-major J == row-major J^T
    F = y[n * k : n * k + k]
    f_min = y[n * k + k : n * k + k + n]
    f_max = y[n * k + k + n :]
    wv, rho_, f_pref, sig, dfm = p[:n], p[n], p[n + 1 : 2 * n + 1], p[2 * n + 1], p[2 * n + 2]
    L = _chol(_gram(J))  # shared by the basis step and the particular solution
    Lv = ca.vertcat(*[L[i][j] for i in range(k) for j in range(i + 1)])
    E_t, al_t = _track_basis(L, J, E_prev)
    basis = ca.Function(f"{name}_basis", [x, y], [ca.vertcat(ca.reshape(E_t, n * m, 1), al_t), Lv], {"cse": True})
    Lsym = SX.sym("L", Lv.numel())
    Lu = [[Lsym[i * (i + 1) // 2 + j] if j <= i else SX(0) for j in range(k)] for i in range(k)]
    E_h, al_h = _track_basis(Lu, J, SX(ca.DM(E_home)))
    rebase = ca.Function(f"{name}_rebase", [y, Lsym], [ca.vertcat(ca.reshape(E_h, n * m, 1), al_h)], {"cse": True})
    Eal = SX.sym("E_al", n * m + 1)
    E = ca.reshape(Eal[: n * m], n, m)
    al = Eal[n * m]
    lo = ca.fmin(ca.fmax(f_min, f_prev - dfm), f_max)
    hi = ca.fmax(ca.fmin(f_max, f_prev + dfm), f_min)
    f_ref = (1 - sig) * f_pref + sig * f_prev
    sc, lb, ub, xp, H, g, lo_s, hi_s = _reduce(J, F, E, lo, hi, wv, f_ref, rho_, Lu)
    xi, found = _qp_feasible(E, xp, H, g, lo_s, hi_s)
    stage = ca.Function(f"{name}_qp", [x, y, p, Eal, Lsym],
                        [sc * (xp + E @ xi), found, E, al, xp, sc, lb, ub, lo, hi], {"cse": True})
    # the certified 2-D dual active set (optctl.codegen.alloc_fast): the exhaustive
    # stage above and the fallback run only when its KKT certificate fails
    basic, free, rows = basic_partition(J0)
    qp_in = ca.Function(f"{name}_qp_in", [x, y, p], [J, F, lo, hi, wv, rho_, f_ref], {"cse": True})
    fast_qp = fast_qp_mx(n, k, basic, free, rows, max(int(n_iter), 0), f"{name}_fastqp")
    eal_E = ca.Function(f"{name}_eal", [Eal], [E, al])
    fallback = _fallback_function(n, name)
    X, Y, R, P = ca.MX.sym("x", n * m + n), ca.MX.sym("y", y.numel()), ca.MX.sym("r", 0), ca.MX.sym("p", p.numel())
    # explicit conditionals whose branches see only their arguments (an MX if_else
    # short-circuit would re-evaluate the whole graph above it inside each branch)
    ea_, y_, l_ = ca.MX.sym("E_al", n * m + 1), ca.MX.sym("y", y.numel()), ca.MX.sym("L", Lv.numel())
    anchor = ca.Function.if_else(
        f"{name}_anchor",
        ca.Function(f"{name}_keep", [ea_, y_, l_], [ea_]),
        ca.Function(f"{name}_home", [ea_, y_, l_], [rebase(y_, l_)]),
    )
    fo_, xp_, lb_, ub_ = (ca.MX.sym(nm, n) for nm in ("f_ok", "xp", "lb", "ub"))
    e_ = ca.MX.sym("E", n, m)
    s_, lo_, hi_ = ca.MX.sym("s"), ca.MX.sym("lo", n), ca.MX.sym("hi", n)
    fb_args = [fo_, e_, xp_, lb_, ub_, s_, lo_, hi_]
    choose = ca.Function.if_else(
        f"{name}_choose",
        ca.Function(f"{name}_solved", fb_args, [ca.vertcat(fo_, 1.0)]),
        ca.Function(f"{name}_scaled", fb_args, [fallback(e_, xp_, lb_, ub_, s_, lo_, hi_)]),
    )
    # the tracked basis; re-anchored on the home basis only when it lost alignment
    Et, Lm = basis(X, Y)
    Eal_m = anchor(Et[n * m] >= 1e-6, Et, Y, Lm)
    # exhaustive path: closed-form stage, and the fallback only when the demand is unreachable
    xs_, ys_, ps_ = ca.MX.sym("x", X.numel()), ca.MX.sym("y", Y.numel()), ca.MX.sym("p", P.numel())
    ff_ = ca.MX.sym("f_fast", n)
    f_ok, fnd, _, _, xpm, sm, lbm, ubm, lom, him = stage(xs_, ys_, ps_, ea_, l_)
    Es_, _ = eal_E(ea_)
    slow_out = choose(fnd, f_ok, Es_, xpm, lbm, ubm, sm, lom, him)
    sel_args = [ff_, xs_, ys_, ps_, ea_, l_]
    pick = ca.Function.if_else(
        f"{name}_pick",
        ca.Function(f"{name}_certified", sel_args, [ca.vertcat(ff_, 1.0, 1.0)]),
        ca.Function(f"{name}_exhaustive", sel_args, [ca.vertcat(slow_out, fnd)]),
    )
    if int(n_iter) > 0:
        ffm, okm, _ = fast_qp(*qp_in(X, Y, P))
    else:  # the exhaustive closed form alone (the law before issue 17)
        ffm, okm = ca.MX.zeros(n), ca.MX(0.0)
    res = pick(okm, ffm, X, Y, P, Eal_m, Lm)
    Em, alm = eal_E(Eal_m)
    out, fnd = res[: n + 1], res[n + 1]
    fv, alpha = SX.sym("f", n), SX.sym("alpha")
    Ep, alp, fdp = SX.sym("E", n, m), SX.sym("al"), SX.sym("found")
    post = ca.Function(f"{name}_post", [y, fv, Ep, alp, alpha, fdp], [
        ca.vertcat(alpha, alp, Ep.T @ fv, ca.mmax(ca.fabs(J.T @ fv - F))),
        ca.vertcat(ca.reshape(Ep, n * m, 1), fv),
        ca.if_else(fdp, 0.0, 4.0),  # Status.OK / Status.FALLBACK (demand scaled by alpha)
    ], {"cse": True})
    diag, x_next, st = post(Y, out[:n], Em, alm, out[n], fnd)
    fn = ca.Function(name, [X, Y, R, P], [out[:n], x_next, st, diag],
                     ["x", "y", "r", "p"], ["u", "x_next", "status", "diag"])
    x0 = np.concatenate([E_home.reshape(-1, order="F"), np.zeros(n)])
    p0 = np.concatenate([np.ones(n) if w is None else np.asarray(w, float).reshape(n), [rho],
                         np.zeros(n), [smooth, df_max_N]])

    def init(y0: np.ndarray) -> np.ndarray:
        J_0 = np.asarray(y0[: n * k], float).reshape(k, n).T
        if not np.all(np.isfinite(J_0)):
            return x0.copy()
        E0, _ = nb(E_home, J_0)
        return np.concatenate([np.asarray(E0).reshape(-1, order="F"), np.zeros(n)])

    law = (AllocationLaw if int(n_iter) > 0 else CasadiLaw)(
        name, fn, dt_s, x0, p0, init=init,
        y_names=[f"JT_{i}_{j}" for i in range(k) for j in range(n)] + [f"F{i}" for i in range(k)]
        + [f"f_min{i}" for i in range(n)] + [f"f_max{i}" for i in range(n)],
        u_names=[f"f{i}_N" for i in range(n)],
        diag_names=["alpha", "alignment2"] + [f"Fr{i}" for i in range(m)] + ["resid_N"],
        p_names=[f"w{i}" for i in range(n)] + ["rho"] + [f"f_pref{i}_N" for i in range(n)]
        + ["smooth", "df_max_N"],
        x_names=[f"E_{i}_{j}" for j in range(m) for i in range(n)] + [f"f_prev{i}_N" for i in range(n)],
    )
    law.codegen_expand = False  # keep the short-circuit fallback in the generated C
    if int(n_iter) > 0:  # the generated C: hand-written hot path, this law without it when uncertified
        law.slow_function = allocation_law(J0, rho=rho, w=w, df_max_N=df_max_N, smooth=smooth, dt_s=dt_s,
                                           name=name, n_iter=0).function
        law.J_home, law.E_home, law.n_iter = J0, np.asarray(E_home, float), int(n_iter)
    return law


def alloc_trajectory(
    law: CasadiLaw, n_steps: int = 400, seed: int = 0, infeasible_every: int = 7, alternate: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    r"""Inputs ``(Y, R)`` of the allocation law along a shaking-table trajectory.

    Poses from :func:`optctl.models.alloc_geometry.pose_trajectory` (1 kHz), Jacobians of the
    perturbed HPM-2AR-like geometry, bounds ±36.4 kN (28 MPa x 0.0013 m²). Wrenches
    alternate between the tight feasible ones of :func:`optctl.models.alloc_geometry.tight_wrenches`
    (``f`` at 95 % of the bounds: many active bounds) and the gravity/inertia demand of
    :func:`optctl.models.alloc_geometry.wrench_trajectory` (``alternate=False``: the tight ones
    only, a smooth demand); every ``infeasible_every``-th sample
    the demand is scaled by 3 (unreachable: exercises the ``FALLBACK`` branch).
    """
    from optctl.models.alloc_geometry import (
        leg_jacobian,
        pose_trajectory,
        shaking_table_geometry,
        tight_wrenches,
        wrench_trajectory,
    )

    t = np.arange(n_steps) * ALLOC_DT_S
    p_m, b_m = shaking_table_geometry(perturb_m=0.005, seed=0)
    poses = pose_trajectory(t, seed)
    Js = [leg_jacobian(q, p_m, b_m) for q in poses]
    n = Js[0].shape[0]
    f_min, f_max = force_bounds(28e6, 0.0, np.full(n, 0.0013))
    Ft = tight_wrenches(t, Js, f_max, seed)
    Fw = wrench_trajectory(t, seed)
    Y = np.zeros((n_steps, law.ny))
    for i, J in enumerate(Js):
        F = Ft[i] if (i % 2 == 0 or not alternate) else Fw[i]
        if infeasible_every and i % infeasible_every == infeasible_every - 1:
            F = 3.0 * F
        Y[i] = np.concatenate([J.T.reshape(-1), F, f_min, f_max])
    return Y, np.zeros((n_steps, 0))


def _status_counts(law: CasadiLaw, Y: np.ndarray) -> dict[int, int]:
    """Status histogram of a replay (for checks)."""
    x = law.initial_state(Y[0])
    out: dict[int, int] = {}
    for yk in Y:
        _, x, info = law.step(x, yk, np.zeros(0))
        out[info.status] = out.get(info.status, 0) + 1
    return out


