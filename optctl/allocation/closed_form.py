r"""Closed-form and bounded-iteration allocation solvers (no QP library needed).

* :func:`pinv_allocation` / :func:`analytic_allocation_function`: the (weighted)
  minimum-norm allocation :math:`f = \lambda + W_2^{-1} J (J^T W_2^{-1} J)^{-1}(F - J^T\lambda)`;
* :func:`internal_force`: :math:`F_r = E^T f`;
* :func:`box_qp`: a bounded-iteration primal active-set method for box-constrained
  QPs (the allocator's saturated least-squares fallback);
* :func:`null_space_qp` / :func:`null_space_qp_function`: the equality- and
  box-constrained QP solved exactly by enumerating its candidate active sets in the
  ``n - k``-dimensional null space (numpy, and a code-generable ``casadi.Function``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from optctl.allocation.nullspace import _check_J
from optctl.exceptions import ConfigError
from optctl.protocol import Status

__all__ = [
    "pinv_allocation",
    "analytic_allocation_function",
    "internal_force",
    "box_qp",
    "null_space_qp",
    "null_space_qp_function",
]


def _weights_matrix(weights: np.ndarray | None, n: int) -> np.ndarray:
    if weights is None:
        return np.eye(n)
    W = np.asarray(weights, dtype=float)
    if W.ndim == 1:
        W = np.diag(W)
    if W.shape != (n, n) or not np.all(np.isfinite(W)):
        raise ConfigError(f"weights must be a length-{n} vector or {n}x{n} matrix")
    if np.linalg.matrix_rank(W) < n:
        raise ConfigError("weights W must be non-singular (W^T W positive definite)")
    return W


def pinv_allocation(
    J: np.ndarray,
    F: np.ndarray,
    lam: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    r"""Closed-form allocation (seed 002(b) particular + internal force).

    .. math::

        f = \lambda + W_2^{-1} J (J^T W_2^{-1} J)^{-1} (F - J^T \lambda),
        \qquad W_2 = W^T W,

    the minimiser of :math:`\lVert W (f - \lambda)\rVert^2` subject to
    :math:`J^T f = F`.  With :math:`W = I`:
    :math:`f = (J^T)^+ F + [I - (J^T)^+ J^T]\lambda`; with :math:`\lambda = 0` the
    minimum-norm force.  No bounds (see :class:`QPAllocator`).

    Parameters
    ----------
    J : numpy.ndarray
        ``n x k`` actuator Jacobian (full column rank).
    F : numpy.ndarray
        ``k`` task wrench [N, N·m].
    lam : numpy.ndarray, optional
        ``n`` preferred force / internal-force seed :math:`\lambda` [N] (default 0).
    weights : numpy.ndarray, optional
        ``W``: length-``n`` diagonal or ``n x n`` non-singular matrix (default ``I``).
    """
    J = _check_J(J)
    n = J.shape[0]
    F = np.asarray(F, dtype=float).reshape(J.shape[1])
    lam = np.zeros(n) if lam is None else np.asarray(lam, dtype=float).reshape(n)
    r = F - J.T @ lam
    if weights is None:
        return lam + J @ np.linalg.solve(J.T @ J, r)
    W = _weights_matrix(weights, n)
    W2inv_J = np.linalg.solve(W.T @ W, J)
    return lam + W2inv_J @ np.linalg.solve(J.T @ W2inv_J, r)


def analytic_allocation_function(n: int, k: int, name: str = "pinv_allocation") -> ca.Function:
    r""":func:`pinv_allocation` as ``casadi.Function`` ``(J, F, lam, w) -> f``.

    ``w`` is the length-``n`` diagonal of ``W`` (``ones`` = the plain
    pseudo-inverse); :math:`f = \lambda + W_2^{-1} J (J^T W_2^{-1} J)^{-1}(F - J^T\lambda)`.
    """
    J = ca.SX.sym("J", n, k)
    F = ca.SX.sym("F", k)
    lam = ca.SX.sym("lam", n)
    w = ca.SX.sym("w", n)
    WJ = ca.diag(1.0 / (w * w)) @ J
    f = lam + WJ @ ca.solve(J.T @ WJ, F - J.T @ lam)
    return ca.Function(name, [J, F, lam, w], [f], ["J", "F", "lam", "w"], ["f"])


def internal_force(E: np.ndarray, f: np.ndarray) -> np.ndarray:
    r"""Internal (redundant-DOF) force :math:`F_r = E^T f` [N]."""
    return np.asarray(E, dtype=float).T @ np.asarray(f, dtype=float)


# ------------------------------------------------------------------ box QP (fallback)
def box_qp(
    H: np.ndarray,
    g: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    x0: np.ndarray | None = None,
    max_iter: int | None = None,
) -> tuple[np.ndarray, int, bool]:
    r"""Exact primal active-set solver for a strictly convex box-constrained QP.

    .. math:: \min_x\ \tfrac12 x^T H x + g^T x \quad \text{s.t.}\ lb \le x \le ub

    Starts from ``clip(x0)`` (feasible), keeps a working set of variables fixed at a
    bound, solves the free subsystem exactly, steps to the first blocking bound, and
    releases the fixed variable with the most negative multiplier.  Each iteration
    is one small dense solve; at most ``max_iter`` (default ``4 n + 10``)
    iterations, so the time is bounded and the iterate is always feasible.

    Returns
    -------
    x : numpy.ndarray
        Feasible solution (optimal if ``converged``).
    iterations : int
    converged : bool
    """
    H = np.asarray(H, dtype=float)
    g = np.asarray(g, dtype=float)
    n = g.size
    lb = np.asarray(lb, dtype=float)
    ub = np.asarray(ub, dtype=float)
    max_iter = 4 * n + 10 if max_iter is None else max_iter
    x = np.clip(np.zeros(n) if x0 is None else np.asarray(x0, dtype=float), lb, ub)
    fixed_eq = lb >= ub
    # start with variables at a bound where the gradient pushes outward
    grad = H @ x + g
    at_lb = (x <= lb) & ((grad > 0) | fixed_eq)
    at_ub = (x >= ub) & ((grad < 0) | fixed_eq) & ~at_lb
    W_set = at_lb | at_ub
    for it in range(1, max_iter + 1):
        free = ~W_set
        # Newton step on free variables with fixed ones held
        xs = x.copy()
        if np.any(free):
            Hff = H[np.ix_(free, free)]
            rhs = -(g[free] + H[np.ix_(free, W_set)] @ x[W_set])
            try:
                xs[free] = np.linalg.solve(Hff, rhs)
            except np.linalg.LinAlgError:
                return x, it, False
        p = xs - x
        # ratio test on free variables
        alpha, block = 1.0, -1
        for i in np.flatnonzero(free):
            if p[i] < -1e-15 and xs[i] < lb[i]:
                a = (lb[i] - x[i]) / p[i]
                if a < alpha:
                    alpha, block = a, i
            elif p[i] > 1e-15 and xs[i] > ub[i]:
                a = (ub[i] - x[i]) / p[i]
                if a < alpha:
                    alpha, block = a, i
        x = np.clip(x + max(alpha, 0.0) * p, lb, ub)
        if block >= 0:
            W_set[block] = True
            x[block] = lb[block] if p[block] < 0 else ub[block]
            continue
        # full step: check multipliers of the working set
        grad = H @ x + g
        # at lb the multiplier is grad (>= 0 needed), at ub it is -grad
        mult = np.where(x <= lb, grad, -grad)
        mult[~W_set | fixed_eq] = np.inf
        j = int(np.argmin(mult))
        if mult[j] >= -1e-12 * (1.0 + np.abs(grad).max()):
            return x, it, True
        W_set[j] = False
    return x, max_iter, False


# ------------------------------------------------- exact null-space enumeration QP
_SUBSETS: dict[tuple[int, int], list[np.ndarray]] = {}


def _subsets(rows: int, m: int) -> list[np.ndarray]:
    """Index arrays of all row subsets of size 0..m (cached per shape)."""
    key = (rows, m)
    if key not in _SUBSETS:
        from itertools import combinations

        out = []
        for s in range(m + 1):
            idx = list(combinations(range(rows), s))
            out.append(np.array(idx, dtype=np.intp).reshape(len(idx), s))
        _SUBSETS[key] = out
    return _SUBSETS[key]


def null_space_qp(
    P: np.ndarray,
    q: np.ndarray,
    J: np.ndarray,
    b: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    E: np.ndarray | None = None,
    tol: float = 1e-9,
) -> tuple[np.ndarray | None, int]:
    r"""Exact allocation QP by enumeration in the :math:`(n-k)`-dimensional null space.

    .. math::

        \min_x \tfrac12 x^T P x + q^T x \ \text{s.t.}\ J^T x = b,\ lb \le x \le ub
        \quad\Longleftrightarrow\quad
        \min_\xi \tfrac12 \xi^T H \xi + g^T \xi \ \text{s.t.}\ A\xi \le c,

    with :math:`x = x_p + E\xi`, :math:`x_p = J (J^T J)^{-1} b`, :math:`H = E^T P E`,
    :math:`g = E^T (P x_p + q)`, :math:`A = [E; -E]`, :math:`c = [ub - x_p; x_p - lb]`.
    For :math:`m = n - k` small (2 for the 8-cylinder table) the optimum is the
    unconstrained minimiser, or the minimiser on the intersection of at most
    :math:`m` constraint hyperplanes; all :math:`\sum_{s\le m}\binom{2n}{s}`
    candidates (137 for n = 8, m = 2) are computed in closed form and the feasible
    one of least cost is returned. Exact (no iteration, no tolerance but the
    feasibility test ``tol``), fixed cost, no dependency. ``P`` must be positive
    definite on the null space.

    Returns
    -------
    x : numpy.ndarray or None
        The minimiser, or ``None`` if no candidate is feasible (infeasible problem).
    n_candidates : int
        Candidates evaluated.
    """
    n, k = J.shape
    m = n - k
    xp = J @ np.linalg.solve(J.T @ J, b)
    if E is None:
        E = np.linalg.svd(J)[0][:, k:]
    H = E.T @ P @ E
    g = E.T @ (P @ xp + q)
    A = np.vstack([E, -E])
    c = np.concatenate([ub - xp, xp - lb])
    if m == 2:
        Hinv = np.array([[H[1, 1], -H[0, 1]], [-H[1, 0], H[0, 0]]]) / (H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    else:
        Hinv = np.linalg.inv(H)
    xi0 = -Hinv @ g
    cands = [xi0[None, :]]
    subsets = _subsets(2 * n, m)
    if m > 1:  # minimisers on one hyperplane a^T xi = c_j
        AH = A @ Hinv
        den = np.einsum("ij,ij->i", AH, A)
        ok = den > 1e-12
        t = (A @ xi0 - c) / np.where(ok, den, 1.0)
        cands.append((xi0 - t[:, None] * AH)[ok])
    for s in range(2, m):  # intersections of s < m hyperplanes: batched KKT
        S = subsets[s]
        As = A[S]  # (N, s, m)
        N_ = S.shape[0]
        K = np.zeros((N_, m + s, m + s))
        K[:, :m, :m] = H
        K[:, :m, m:] = np.transpose(As, (0, 2, 1))
        K[:, m:, :m] = As
        rhs = np.concatenate([np.broadcast_to(-g, (N_, m)), c[S]], axis=1)
        good = np.abs(np.linalg.det(K)) > 1e-12
        K[~good] = np.eye(m + s)
        sol = np.linalg.solve(K, rhs[..., None])[..., 0]
        cands.append(sol[good, :m])
    S = subsets[m]  # vertices: m hyperplanes
    if m == 2:  # Cramer's rule, vectorised
        a1, a2 = A[S[:, 0]], A[S[:, 1]]
        c1, c2 = c[S[:, 0]], c[S[:, 1]]
        det = a1[:, 0] * a2[:, 1] - a1[:, 1] * a2[:, 0]
        good = np.abs(det) > 1e-12
        dd = np.where(good, det, 1.0)
        verts = np.column_stack([(c1 * a2[:, 1] - c2 * a1[:, 1]) / dd, (a1[:, 0] * c2 - a2[:, 0] * c1) / dd])
    elif m == 1:
        a1 = A[S[:, 0], 0]
        good = np.abs(a1) > 1e-12
        verts = (c[S[:, 0]] / np.where(good, a1, 1.0))[:, None]
    else:
        As = A[S].copy()
        good = np.abs(np.linalg.det(As)) > 1e-12
        As[~good] = np.eye(m)
        verts = np.linalg.solve(As, c[S][..., None])[..., 0]
    cands.append(verts[good])
    X = np.vstack(cands)
    feas = np.all(X @ A.T <= c + tol, axis=1)
    if not feas.any():
        return None, X.shape[0]
    obj = 0.5 * np.sum((X @ H) * X, axis=1) + X @ g
    obj[~feas] = np.inf
    return xp + E @ X[int(np.argmin(obj))], X.shape[0]


def _select_rows(S: np.ndarray, rows: int) -> list[ca.DM]:
    """Constant gather matrices G_p (N x rows): G_p @ A stacks row S[v, p] of A."""
    out = []
    for p_ in range(S.shape[1]):
        out.append(ca.DM(ca.Sparsity.triplet(S.shape[0], rows, list(range(S.shape[0])), list(S[:, p_])), 1.0))
    return out


def null_space_qp_function(n: int, k: int, name: str = "alloc_nullspace_qp") -> ca.Function:
    r"""The bounded allocation QP as one ``casadi.Function`` (exact, code-generable).

    ``(J, F, E, f_min, f_max, w, f_ref, rho) -> (f, status, alpha)``:

    .. math::

        \min_f \tfrac12 \lVert \operatorname{diag}(w)(f - f_{\rm ref})\rVert^2
        + \rho \lVert E^T f\rVert^2 \ \text{s.t.}\ J^T f = \alpha F,\
        f_{\min} \le f \le f_{\max},

    solved by the closed-form enumeration of :func:`null_space_qp` (interior point,
    one-hyperplane minimisers, vertices: 137 candidates for n = 8, k = 6), with
    :math:`\alpha = 1` and ``status = 0`` when feasible. Otherwise (``status = 4``,
    FALLBACK) it returns the *direction-preserving* saturation: the largest
    :math:`\alpha \in [0, 1)` for which :math:`\alpha F` is reachable (every vertex
    :math:`\xi_v(\alpha) = u_v - \alpha v_v` is feasible on an interval of
    :math:`\alpha` found in closed form) and the force at that vertex: the wrench
    direction is kept, its magnitude shrinks (``J^T f = alpha F``). If not even
    :math:`\alpha = 0` is reachable, ``alpha = 0`` and ``f`` is zero clipped into the
    bounds. ``E`` is any orthonormal ``n x m`` null-space basis (e.g. from
    :func:`null_basis_function` in the law state). The candidates are evaluated by
    mapped small functions (compact C); the fallback branch runs only when needed
    (short-circuit ``if_else``). Internally scaled by
    :math:`s = \max(|f_{\min}|, |f_{\max}|)`; feasibility tolerance :math:`10^{-9} s`.
    ``m = n - k`` must be 1 or 2. Ties between equal-cost candidates (duplicates of
    the same point) are averaged.
    """
    m = n - k
    if m not in (1, 2):
        raise ConfigError(f"null_space_qp_function: n - k must be 1 or 2, got {m}")
    R = 2 * n
    tol = 1e-9
    big = 1e300

    def inv_small(M):
        if m == 1:
            det = M[0, 0]
            dd = ca.if_else(ca.fabs(det) > 1e-12, det, 1.0)
            return ca.SX(1, 1) + 1.0 / dd, det
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        dd = ca.if_else(ca.fabs(det) > 1e-12, det, 1.0)
        return ca.vertcat(ca.horzcat(M[1, 1], -M[0, 1]), ca.horzcat(-M[1, 0], M[0, 0])) / dd, det

    # --- shared symbols of the per-candidate functions
    A_ = ca.SX.sym("A", R, m)
    c_ = ca.SX.sym("c", R)
    c0_ = ca.SX.sym("c0", R)
    d_ = ca.SX.sym("d", R)
    H_ = ca.SX.sym("H", m, m)
    g_ = ca.SX.sym("g", m)

    # vertex: m hyperplanes a_p^T xi = c_p
    a_rows = [ca.SX.sym(f"a{p_}", m) for p_ in range(m)]
    cS, c0S, dS = ca.SX.sym("cS", m), ca.SX.sym("c0S", m), ca.SX.sym("dS", m)
    M = ca.horzcat(*a_rows).T
    Minv, det = inv_small(M)
    ok = ca.fabs(det) > 1e-12
    x = Minv @ cS
    feas = ca.logic_and(ok, ca.mmax(A_ @ x - c_) <= tol)
    obj = 0.5 * ca.dot(x, H_ @ x) + ca.dot(g_, x)
    u, v = Minv @ c0S, Minv @ dS
    r = A_ @ u - c0_  # constraint  r <= alpha * sv
    sv = A_ @ v - d_
    pos, neg = sv > 1e-12, sv < -1e-12
    ratio = r / (sv + (1 - pos - neg))  # sv where |sv| > eps, else r / 1 (unused)
    lo_a = ca.fmax(0.0, ca.mmax(ca.if_else(pos, ratio, -big)))
    hi_a = ca.fmin(1.0, ca.mmin(ca.if_else(neg, ratio, big)))
    bad = ca.mmax(ca.if_else(ca.logic_or(pos, neg), -big, r)) > tol
    valid = ca.logic_and(ca.logic_and(ok, ca.logic_not(bad)), lo_a <= hi_a + tol)
    vertex = ca.Function("vertex", [*a_rows, cS, A_, c_, H_, g_], [x, feas, obj])
    vertex_alpha = ca.Function(
        "vertex_alpha", [*a_rows, c0S, dS, A_, c0_, d_], [ca.if_else(valid, hi_a, -1.0), u - hi_a * v]
    )

    # one-hyperplane minimiser (m = 2 only; for m = 1 it is the vertex)
    a1, cj = ca.SX.sym("a", m), ca.SX.sym("cj")
    Hinv_, xi0_ = ca.SX.sym("Hinv", m, m), ca.SX.sym("xi0", m)
    Ha = Hinv_ @ a1
    den = ca.dot(a1, Ha)
    xe = xi0_ - Ha * (ca.dot(a1, xi0_) - cj) / ca.if_else(den > 1e-12, den, 1.0)
    fe = ca.logic_and(den > 1e-12, ca.mmax(A_ @ xe - c_) <= tol)
    edge = ca.Function("edge", [a1, cj, Hinv_, xi0_, A_, c_, H_, g_], [xe, fe, 0.5 * ca.dot(xe, H_ @ xe) + ca.dot(g_, xe)])

    # --- the graph (MX)
    J = ca.MX.sym("J", n, k)
    F = ca.MX.sym("F", k)
    E = ca.MX.sym("E", n, m)
    lo = ca.MX.sym("f_min", n)
    hi = ca.MX.sym("f_max", n)
    w = ca.MX.sym("w", n)
    fref = ca.MX.sym("f_ref", n)
    rho = ca.MX.sym("rho")
    ins = [J, F, E, lo, hi, w, fref, rho]
    s = ca.fmax(ca.fmax(ca.mmax(ca.fabs(lo)), ca.mmax(ca.fabs(hi))), 1.0)
    lb, ub, b, xref = lo / s, hi / s, F / s, fref / s
    w2 = w * w
    P = ca.diag(w2) + 2 * rho * (E @ E.T)
    q = -(w2 * xref)
    xp = J @ ca.solve(J.T @ J, b)
    H = E.T @ P @ E
    g = E.T @ (P @ xp + q)
    A = ca.vertcat(E, -E)
    c0 = ca.vertcat(ub, -lb)
    d = ca.vertcat(xp, -xp)
    c = c0 - d
    Hinv = ca.inv(H) if m == 2 else 1.0 / H
    xi0 = -(Hinv @ g)
    f0 = ca.mmax(A @ xi0 - c) <= tol
    o0 = 0.5 * ca.dot(xi0, H @ xi0) + ca.dot(g, xi0)

    S = _subsets(R, m)[m]
    Nv = S.shape[0]
    G = _select_rows(S, R)
    AS = [(Gp @ A).T for Gp in G]
    xv, fv, ov = vertex.map(Nv)(*AS, ca.horzcat(*[Gp @ c for Gp in G]).T, A, c, H, g)
    hv, xav = vertex_alpha.map(Nv)(
        *AS, ca.horzcat(*[Gp @ c0 for Gp in G]).T, ca.horzcat(*[Gp @ d for Gp in G]).T, A, c0, d
    )
    X, Fz, O = [xi0, xv], [f0, fv], [o0, ov]
    if m == 2:
        xe_, fe_, oe_ = edge.map(R)(A.T, c.T, Hinv, xi0, A, c, H, g)
        X.append(xe_)
        Fz.append(fe_)
        O.append(oe_)
    X, Fz, O = ca.horzcat(*X), ca.horzcat(*Fz), ca.horzcat(*O)
    masked = O + (1 - Fz) * big
    mn = ca.mmin(masked)
    found = mn < 0.5 * big
    onehot = masked <= mn
    xi = (X @ onehot.T) / ca.fmax(ca.sum2(onehot), 1)
    f_ok = s * (xp + E @ xi)
    best = ca.mmax(hv)
    oh = hv >= best
    xia = (xav @ oh.T) / ca.fmax(ca.sum2(oh), 1)
    alpha = ca.fmax(best, 0.0)
    f_fb = ca.if_else(best >= 0, s * (alpha * xp + E @ xia), ca.fmin(ca.fmax(ca.MX.zeros(n), lo), hi))
    out_fb = ca.vertcat(f_fb, alpha)
    out_ok = ca.vertcat(f_ok, 1.0)
    out = ca.if_else(found, out_ok, out_fb, True)  # short-circuit: the fallback runs only if needed
    f, alpha_out = out[:n], out[n]
    status = ca.if_else(found, float(Status.OK), float(Status.FALLBACK))
    return ca.Function(
        name, ins, [f, status, alpha_out],
        ["J", "F", "E", "f_min", "f_max", "w", "f_ref", "rho"], ["f", "status", "alpha"],
    )
