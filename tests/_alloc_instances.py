"""Shared by the alloc8 tests: the quadprog reference of the 8x6 allocation QP and seeded
random instances (poses, bounds, wrenches, weights, penalty, preferred forces)."""

from __future__ import annotations

import numpy as np

from optctl.models.alloc_geometry import leg_jacobian, shaking_table_geometry

__all__ = ["N", "quadprog_reference", "random_instances"]

N = 8  # actuators of the shaking table


def quadprog_reference(J, F, lo, hi, w, rho, fref):
    """min 1/2 |w (x - xref)|^2 + rho x' P_N x, J^T x = F/s, lo/s <= x <= hi/s (scaled
    units); ``(x, s)``, ``x = None`` when infeasible."""
    import quadprog

    s = max(np.max(np.abs(lo)), np.max(np.abs(hi)), 1.0)
    PN = np.eye(N) - J @ np.linalg.solve(J.T @ J, J.T)
    H = np.diag(w**2) + 2 * rho * PN
    C = np.hstack([J, np.eye(N), -np.eye(N)])
    b = np.r_[F / s, lo / s, -hi / s]
    try:
        return quadprog.solve_qp(H, w**2 * fref / s, C, b, meq=6)[0], s
    except ValueError:
        return None, s


def random_instances(n_inst, seed, overshoot):
    """Random poses, bounds, wrenches (``overshoot`` of a feasible force), weights, rho, f_pref."""
    p_m, b_m = shaking_table_geometry(perturb_m=0.005, seed=0)
    rng = np.random.default_rng(seed)
    for _ in range(n_inst):
        q = rng.normal(0, 1, 6) * np.r_[0.05, 0.05, 0.05, 0.1, 0.1, 0.1]
        J = leg_jacobian(q, p_m, b_m)
        lo = -36400.0 * rng.uniform(0.3, 1, N)
        hi = 36400.0 * rng.uniform(0.3, 1, N)
        f_true = rng.uniform(lo, hi) * rng.uniform(*overshoot)
        yield (J, J.T @ f_true, lo, hi, rng.uniform(0.5, 2, N), float(rng.uniform(0, 1)),
               rng.uniform(-1, 1, N) * 60000.0)
