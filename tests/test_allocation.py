"""Tests of optctl.allocation: null-space basis, analytic and QP allocation.

Geometry: the HPM-2AR-like 8-cylinder table of ``optctl.bench.alloc`` (unit leg
vectors u_i, moment arms (R p_i) x u_i), joints perturbed by 5 mm (seeded) and
poses drawn inside the ±0.28 m / ±0.18 m workspace. Tolerances are absolute,
in N (N·m for moments), on forces of up to 36.4 kN.
"""

from __future__ import annotations

import numpy as np
import pytest
import quadprog
from scipy.optimize import lsq_linear

from optctl.allocation import (
    DEFAULT_BACKEND,
    NullSpaceTracker,
    QPAllocator,
    analytic_allocation_function,
    available_backends,
    box_qp,
    force_bounds,
    null_basis_function,
    null_space_projector,
    null_space_qp,
    null_space_qp_function,
    pinv_allocation,
    reference_null_basis,
    track_null_basis,
)
from optctl.bench.alloc import leg_jacobian, pose_trajectory, shaking_table_geometry
from optctl.exceptions import ConfigError
from optctl.protocol import Status

BACKENDS = available_backends()
F_MIN, F_MAX = force_bounds(28e6, 0.0, np.full(8, 0.0013))  # ±36.4 kN per actuator
SCALE = float(F_MAX[0])


def _rodrigues(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    if th == 0:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def _random_poses(rng: np.random.Generator, m: int) -> np.ndarray:
    lim = np.array([0.28, 0.28, 0.18, 0.1, 0.1, 0.1])
    return rng.uniform(-1, 1, (m, 6)) * lim


@pytest.fixture(scope="module")
def geometry():
    return shaking_table_geometry(perturb_m=0.005, seed=3)


@pytest.fixture(scope="module")
def jacobians(geometry):
    rng = np.random.default_rng(11)
    return [leg_jacobian(q, *geometry) for q in _random_poses(rng, 12)]


def _feasible_wrench(J: np.ndarray, rng: np.random.Generator, level: float) -> np.ndarray:
    """A wrench J^T f for random f inside level x bounds (hence feasible)."""
    return J.T @ (level * SCALE * rng.uniform(-1, 1, J.shape[0]))


def _quadprog_reference(P, q, A, b, lb, ub):
    """Independent reference: quadprog on the scaled QP, bounds as inequalities."""
    n = P.shape[0]
    C = np.hstack([A.T, np.eye(n), -np.eye(n)])
    bb = np.concatenate([b, lb, -ub])
    return quadprog.solve_qp(P, -q, C, bb, A.shape[0])[0]


# --------------------------------------------------------------------- bounds
def test_force_bounds_symmetric_and_single_rod():
    lo, hi = force_bounds(28e6, 0.0, 0.0013)
    assert lo[0] == pytest.approx(-36400.0) and hi[0] == pytest.approx(36400.0)
    lo, hi = force_bounds(21e6, 0.5e6, 2.0e-3, 1.2e-3)
    assert hi[0] == pytest.approx(21e6 * 2.0e-3 - 0.5e6 * 1.2e-3)
    assert lo[0] == pytest.approx(0.5e6 * 2.0e-3 - 21e6 * 1.2e-3)
    lo, hi = force_bounds(28e6, 0.0, np.full(8, 0.0013))
    assert lo.shape == (8,)
    with pytest.raises(ConfigError):
        force_bounds(1e6, 2e6, 0.001)
    with pytest.raises(ConfigError):
        force_bounds(28e6, 0.0, -0.001)


# ------------------------------------------------------------------ geometry
def test_leg_jacobian_matches_finite_differences_and_has_rank_6(geometry):
    p_m, b_m = geometry
    rng = np.random.default_rng(5)

    def lengths(x, R):
        return np.linalg.norm(x + p_m @ R.T - b_m, axis=1)

    from optctl.bench.alloc import _rot

    for q in _random_poses(rng, 20):
        J = leg_jacobian(q, p_m, b_m)
        assert np.linalg.matrix_rank(J, tol=1e-6) == 6
        assert np.linalg.svd(J, compute_uv=False)[-1] > 0.3
        x, R = q[:3], _rot(q[3:])
        h = 1e-6
        Jfd = np.zeros((8, 6))
        for j in range(3):
            dx = np.zeros(3)
            dx[j] = h
            Jfd[:, j] = (lengths(x + dx, R) - lengths(x - dx, R)) / (2 * h)
            w = np.zeros(3)
            w[j] = h
            Jfd[:, 3 + j] = (lengths(x, _rodrigues(w) @ R) - lengths(x, _rodrigues(-w) @ R)) / (2 * h)
        np.testing.assert_allclose(J, Jfd, atol=1e-8)


# ------------------------------------------------------------- null-space basis
def _smooth_J(geometry, dt: float, T: float, seed: int):
    t = np.arange(0.0, T, dt)
    return [leg_jacobian(q, *geometry) for q in pose_trajectory(t, seed)]


def test_track_null_basis_is_closest_orthonormal_basis(jacobians):
    rng = np.random.default_rng(2)
    for J in jacobians[:5]:
        Ea = np.linalg.qr(rng.standard_normal((8, 2)))[0]
        E, align, full = track_null_basis(Ea, J)
        assert full and 0 < align <= 1 + 1e-12
        np.testing.assert_allclose(E.T @ E, np.eye(2), atol=1e-12)
        assert np.abs(J.T @ E).max() < 1e-12
        best = np.linalg.norm(E - Ea)
        for _ in range(50):  # any other orthonormal basis of the same space is farther
            th = rng.uniform(-np.pi, np.pi)
            Q = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            if rng.random() < 0.5:
                Q = Q @ np.diag([1.0, -1.0])
            assert np.linalg.norm(E @ Q - Ea) >= best - 1e-12


def test_tracker_is_continuous_orthonormal_and_O_dt(geometry):
    """Long smooth trajectory: steps are small and halve when dt halves; an SVD
    basis of the same trajectory (for contrast) is free to jump."""
    max_steps = []
    for dt in (2e-3, 1e-3):
        Js = _smooth_J(geometry, dt, 8.0, seed=4)  # 4000 / 8000 samples
        trk = NullSpaceTracker.from_jacobian(Js[0])
        E = trk.initial_state()
        steps, prev = [], None
        for J in Js:
            E, _, info = trk.step(E, J)
            assert info.status == Status.OK
            if prev is not None:
                steps.append(np.linalg.norm(E - prev, 2))
            prev = E
            assert np.abs(J.T @ E).max() < 1e-12
            assert np.abs(E.T @ E - np.eye(2)).max() < 1e-12
        max_steps.append(max(steps))
    assert max_steps[0] < 5e-3  # [per 2 ms sample]
    assert 1.8 < max_steps[0] / max_steps[1] < 2.2  # O(dt)


def test_reference_mode_is_a_function_of_J_and_periodic(geometry, jacobians):
    trk = NullSpaceTracker.from_jacobian(jacobians[0], mode="reference")
    E1, _, _ = trk.step(trk.initial_state(), jacobians[3])
    E2, _, _ = trk.step(np.zeros((8, 2)), jacobians[3])  # state is ignored
    np.testing.assert_allclose(E1, E2, atol=1e-14)


def test_reference_basis_from_patterns(jacobians):
    J = jacobians[0]
    patterns = np.zeros((8, 2))
    patterns[:4, 0] = [1, -1, -1, 1]  # vertical squeeze
    patterns[4:, 1] = [1, -1, 1, -1]  # horizontal squeeze
    E = reference_null_basis(J, patterns)
    assert np.abs(J.T @ E).max() < 1e-12
    assert np.diag(E.T @ patterns).min() > 1.0  # close to the patterns, same sign
    with pytest.raises(ConfigError):
        reference_null_basis(J, np.tile(J[:, :1], (1, 2)))  # in range(J): no overlap


def test_tracker_status_on_bad_input(jacobians):
    trk = NullSpaceTracker.from_jacobian(jacobians[0])
    E0 = trk.initial_state()
    bad = jacobians[1].copy()
    bad[0, 0] = np.nan
    E, _, info = trk.step(E0, bad)
    assert info.status == Status.E_NONFINITE and np.array_equal(E, E0)
    sing = jacobians[1].copy()
    sing[:, 5] = sing[:, 4]
    E, _, info = trk.step(E0, sing)
    assert info.status == Status.E_SOLVER and np.array_equal(E, E0)
    with pytest.raises(ConfigError):
        NullSpaceTracker(np.ones((8, 2)))


def test_casadi_null_basis_matches_numpy_along_trajectory(geometry):
    fn = null_basis_function(8, 6)
    Js = _smooth_J(geometry, 5e-3, 2.0, seed=6)
    trk = NullSpaceTracker.from_jacobian(Js[0])
    E_np = E_ca = trk.initial_state()
    for J in Js:
        E_np, _, _ = trk.step(E_np, J)
        E_ca, a2 = fn(E_ca, J)
        E_ca = np.asarray(E_ca)
        assert 0 < float(a2) <= 1 + 1e-12
    np.testing.assert_allclose(E_ca, E_np, atol=1e-10)


def test_casadi_null_basis_newton_schulz_branch(geometry):
    """m = 3 (n = 9): the iterative inverse square root agrees with the SVD polar."""
    rng = np.random.default_rng(8)
    J = rng.standard_normal((9, 6))
    U = np.linalg.svd(J)[0][:, 6:]
    Ea = np.linalg.qr(U + 0.2 * rng.standard_normal((9, 3)))[0]
    E_ca = np.asarray(null_basis_function(9, 6)(Ea, J)[0])
    E_np, _, _ = track_null_basis(Ea, J)
    np.testing.assert_allclose(E_ca, E_np, atol=1e-9)


# -------------------------------------------------------------------- analytic
def test_pinv_allocation_matches_formula_and_weighted_optimality(jacobians):
    rng = np.random.default_rng(9)
    fn = analytic_allocation_function(8, 6)
    for J in jacobians:
        F = rng.standard_normal(6) * 1e4
        lam = rng.standard_normal(8) * 1e3
        Jp = np.linalg.pinv(J.T)
        f_ref = Jp @ F + (np.eye(8) - Jp @ J.T) @ lam
        f = pinv_allocation(J, F, lam)
        np.testing.assert_allclose(f, f_ref, atol=1e-8)
        w = rng.uniform(0.5, 2.0, 8)
        fw = pinv_allocation(J, F, lam, weights=w)
        assert np.abs(J.T @ fw - F).max() < 1e-8
        # KKT: W^2 (f - lam) in range(J)  <=>  P_N W^2 (f - lam) = 0
        assert np.abs(null_space_projector(J) @ (w**2 * (fw - lam))).max() < 1e-8
        np.testing.assert_allclose(np.asarray(fn(J, F, lam, w)).ravel(), fw, atol=1e-8)
        np.testing.assert_allclose(np.asarray(fn(J, F, lam, np.ones(8))).ravel(), f, atol=1e-8)


# --------------------------------------------------------------------- box QP
def test_box_qp_matches_quadprog():
    rng = np.random.default_rng(1)
    for _ in range(30):
        A = rng.standard_normal((8, 8))
        H = A @ A.T + 0.1 * np.eye(8)
        g = 3 * rng.standard_normal(8)
        lb, ub = -rng.uniform(0.1, 1, 8), rng.uniform(0.1, 1, 8)
        x, it, conv = box_qp(H, g, lb, ub)
        C = np.hstack([np.eye(8), -np.eye(8)])
        xr = quadprog.solve_qp(H, -g, C, np.concatenate([lb, -ub]), 0)[0]
        assert conv and it <= 4 * 8 + 10
        np.testing.assert_allclose(x, xr, atol=1e-9)


# ---------------------------------------------------------------- QP allocator
def test_default_backend_is_installed():
    assert DEFAULT_BACKEND in BACKENDS
    assert {"daqp", "quadprog", "osqp"} <= set(BACKENDS)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("rho", [0.0, 0.5])
def test_qp_without_active_bounds_equals_pseudo_inverse(backend, rho, jacobians):
    """W = I, f_ref = 0: min-norm = pinv (for any rho, since pinv has E^T f = 0)."""
    rng = np.random.default_rng(21)
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=rho, backend=backend)
    for J in jacobians:
        F = _feasible_wrench(J, rng, 0.2)
        r = alloc.solve(J, F)
        f_pinv = np.linalg.pinv(J.T) @ F
        assert r.status == Status.OK, r.message
        assert np.abs(f_pinv).max() < 0.9 * SCALE  # no bound active
        assert np.abs(r.f_N - f_pinv).max() < 1e-9  # [N]
        assert r.residual_N < 1e-9  # [N, N m]
        assert np.all(r.active == 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_qp_with_active_bounds_matches_quadprog(backend, jacobians):
    rng = np.random.default_rng(22)
    w = rng.uniform(0.5, 2.0, 8)
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=0.3, weights=w, backend=backend)
    n_active = 0
    for J in jacobians:
        F = _feasible_wrench(J, rng, 0.95)  # demands near the limits
        f_ref = rng.uniform(-0.3, 0.3, 8) * SCALE
        r = alloc.solve(J, F, f_ref_N=f_ref)
        assert r.status == Status.OK, r.message
        d = alloc.build(J, F, f_ref_N=f_ref)
        # independent reference in the scaled unit x = f / SCALE
        P = d["P"] * SCALE**2
        q = d["q"] * SCALE
        x_ref = _quadprog_reference(P, q, J.T, F / SCALE, d["lb"] / SCALE, d["ub"] / SCALE)
        np.testing.assert_allclose(r.f_N, x_ref * SCALE, rtol=0, atol=1e-8)  # [N]
        assert r.residual_N < 1e-9  # [N, N m]
        assert np.all(r.f_N >= F_MIN - 1e-9) and np.all(r.f_N <= F_MAX + 1e-9)
        n_active += int(np.count_nonzero(r.active))
    assert n_active >= 5  # the test really exercised active bounds


def test_all_backends_agree(geometry):
    """Along a smooth 200 Hz trajectory with saturating wrenches and a rate limit."""
    from optctl.bench.alloc import tight_wrenches

    t = np.arange(200) * 5e-3
    Js = [leg_jacobian(q, *geometry) for q in pose_trajectory(t, seed=7)]
    Fs = tight_wrenches(t, Js, F_MAX, seed=7)
    allocs = {b: QPAllocator(8, F_MIN, F_MAX, rho=0.2, df_max_N=5000.0, backend=b) for b in BACKENDS}
    f_prev = {b: None for b in BACKENDS}
    n_ok = n_active = 0
    for J, F in zip(Js, Fs):
        out = {b: a.solve(J, F, f_prev_N=f_prev[b]) for b, a in allocs.items()}
        ref = out["quadprog"]
        n_ok += ref.status == Status.OK
        n_active += bool(np.any(ref.active != 0))
        for b, r in out.items():
            assert r.status == ref.status, (b, r.message)
            np.testing.assert_allclose(r.f_N, ref.f_N, rtol=0, atol=1e-8, err_msg=b)  # [N]
            f_prev[b] = r.f_N
    assert n_ok >= 150 and n_active >= 30, (n_ok, n_active)


def test_internal_force_reference_closed_form(jacobians):
    """W = I, f_ref = 0, no bounds: xi = E^T f minimises 1/2|xi|^2 + rho|xi - Fr|^2."""
    J = jacobians[2]
    E = reference_null_basis(J)
    rho = 3.0
    Fr = np.array([2000.0, -1500.0])
    F = J.T @ np.full(8, 1000.0)
    for b in BACKENDS:
        r = QPAllocator(8, F_MIN, F_MAX, rho=rho, backend=b).solve(J, F, E=E, Fr_ref_N=Fr)
        assert r.status == Status.OK
        np.testing.assert_allclose(r.internal_N, 2 * rho / (1 + 2 * rho) * Fr, atol=1e-8)
        np.testing.assert_allclose(J.T @ r.f_N, F, rtol=0, atol=1e-9)
    with pytest.raises(ConfigError):
        QPAllocator(8, F_MIN, F_MAX, rho=1.0).solve(J, F, Fr_ref_N=Fr)


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_demand_returns_bounded_least_squares_fallback(backend, jacobians):
    J = jacobians[4]
    alloc = QPAllocator(8, F_MIN, F_MAX, backend=backend)
    F = np.array([0.0, 0.0, 8 * SCALE, 0.0, 0.0, 0.0])  # 8 x 36.4 kN vertical: impossible
    r = alloc.solve(J, F)
    assert r.status == Status.FALLBACK and r.backend == "box_qp"
    assert np.all(np.isfinite(r.f_N))
    assert np.all(r.f_N >= F_MIN - 1e-9) and np.all(r.f_N <= F_MAX + 1e-9)
    ls = lsq_linear(J.T / SCALE, F / SCALE, bounds=(F_MIN / SCALE, F_MAX / SCALE), method="bvls", tol=1e-12)
    best = np.linalg.norm(J.T @ (ls.x * SCALE) - F)
    assert np.linalg.norm(J.T @ r.f_N - F) <= best * (1 + 1e-6) + 1e-6 * SCALE
    assert r.residual_N > 1e3  # really infeasible
    # the next feasible demand is solved normally again
    assert alloc.solve(J, 0.1 * J.T @ np.ones(8) * SCALE).status == Status.OK


@pytest.mark.parametrize("backend", BACKENDS)
def test_failed_actuator_gets_zero_force_and_equality_holds(backend, jacobians):
    rng = np.random.default_rng(24)
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=0.1, backend=backend)
    for i in range(8):
        J = jacobians[i]
        F = _feasible_wrench(J, rng, 0.15)
        alloc.set_failed(i)
        r = alloc.solve(J, F)
        assert r.status == Status.OK, (i, r.message)
        assert r.f_N[i] == 0.0
        assert r.controllable
        assert r.residual_N < 1e-9
        alloc.set_failed(i, failed=False)
        # the same via the per-call mask
        h = np.ones(8, bool)
        h[i] = False
        r2 = alloc.solve(J, F, healthy=h)
        assert r2.f_N[i] == 0.0
        np.testing.assert_allclose(r2.f_N, r.f_N, rtol=0, atol=1e-8)


def test_two_failures_in_one_group_lose_controllability():
    # neutral pose, nominal geometry: horizontal legs have no z / roll / pitch component
    J = leg_jacobian(np.zeros(6), *shaking_table_geometry())
    alloc = QPAllocator(8, F_MIN, F_MAX)
    alloc.set_failed(0)
    alloc.set_failed(1)  # two of the four vertical legs: F_z, M_x, M_y need three
    assert not alloc.controllable(J)
    r = alloc.solve(J, J.T @ np.full(8, 2000.0))
    assert r.status == Status.FALLBACK and not r.controllable
    assert r.f_N[0] == 0.0 and r.f_N[1] == 0.0
    with pytest.raises(ConfigError):
        alloc.set_failed(8)


def test_rate_limit_is_respected_and_clipped_into_bounds(jacobians):
    J = jacobians[1]
    df = 2000.0
    alloc = QPAllocator(8, F_MIN, F_MAX, df_max_N=df)
    f_prev = np.linalg.pinv(J.T) @ (J.T @ np.full(8, 1000.0))
    F = J.T @ (f_prev + 500.0 * np.random.default_rng(3).uniform(-1, 1, 8))
    r = alloc.solve(J, F, f_prev_N=f_prev)
    assert r.status == Status.OK
    assert np.abs(r.f_N - f_prev).max() <= df + 1e-9
    # a jump the rate limit cannot follow -> fallback, still within the rate box
    r = alloc.solve(J, F + np.array([0, 0, 60000.0, 0, 0, 0]), f_prev_N=f_prev)
    assert r.status == Status.FALLBACK
    assert np.abs(r.f_N - f_prev).max() <= df + 1e-9
    # f_prev outside the (new) bounds: the box stays non-empty and within the bounds
    lb, ub = alloc.box(np.full(8, 1e6))
    np.testing.assert_array_equal(lb, F_MAX)
    np.testing.assert_array_equal(ub, F_MAX)


@pytest.mark.parametrize("backend", BACKENDS)
def test_nonfinite_input_is_data_not_exception(backend, jacobians):
    alloc = QPAllocator(8, F_MIN, F_MAX, backend=backend)
    J = jacobians[0]
    r = alloc.solve(J, np.array([np.nan, 0, 0, 0, 0, 0]), f_prev_N=np.full(8, 5.0e4))
    assert r.status == Status.E_NONFINITE
    np.testing.assert_array_equal(r.f_N, F_MAX)  # hold = f_prev clipped into bounds
    assert alloc.solve(J, J.T @ np.full(8, 100.0)).status == Status.OK


def test_osqp_is_set_up_once_with_fixed_sparsity(geometry):
    """Perturbed pose then the exact neutral pose (exact zeros in J): same workspace."""
    alloc = QPAllocator(8, F_MIN, F_MAX, rho=0.1, backend="osqp")
    J1 = leg_jacobian(np.array([0.05, -0.02, 0.03, 0.01, 0.0, 0.02]), *geometry)
    J0 = leg_jacobian(np.zeros(6), *shaking_table_geometry())
    assert np.count_nonzero(J0 == 0.0) > 10
    alloc.solve(J1, J1.T @ np.full(8, 3000.0))
    prob = alloc._backend._prob
    for J in (J0, J1, J0):
        F = J.T @ np.linspace(-5000, 5000, 8)
        r = alloc.solve(J, F)
        assert r.status == Status.OK
        np.testing.assert_allclose(r.f_N, pinv_allocation(J, F), rtol=0, atol=1e-9)
    assert alloc._backend._prob is prob


def test_bad_configuration_raises_config_error():
    with pytest.raises(ConfigError):
        QPAllocator(8, F_MAX, F_MIN)  # f_min > f_max
    with pytest.raises(ConfigError):
        QPAllocator(8, F_MIN, F_MAX, backend="nope")
    with pytest.raises(ConfigError):
        QPAllocator(8, F_MIN, F_MAX, weights=np.zeros(8))
    with pytest.raises(ConfigError):
        QPAllocator(8, F_MIN, F_MAX, rho=-1.0)
    with pytest.raises(ConfigError):
        QPAllocator(8, F_MIN, F_MAX).solve(np.zeros((8, 5)), np.zeros(6))


def test_penalty_with_basis_equals_basis_free_projector(jacobians):
    """rho ||E^T f||^2 with an orthonormal E equals rho f^T P_N f (any basis)."""
    rng = np.random.default_rng(25)
    w = rng.uniform(0.5, 2.0, 8)
    for b in ("daqp", "quadprog"):
        alloc = QPAllocator(8, F_MIN, F_MAX, rho=2.0, weights=w, backend=b)
        for J in jacobians[:4]:
            F = _feasible_wrench(J, rng, 0.7)
            f_ref = rng.uniform(-0.3, 0.3, 8) * SCALE
            E = reference_null_basis(J)
            Q = np.array([[0.6, -0.8], [0.8, 0.6]])
            r1 = alloc.solve(J, F, f_ref_N=f_ref)
            r2 = alloc.solve(J, F, E=E @ Q, f_ref_N=f_ref)
            np.testing.assert_allclose(r2.f_N, r1.f_N, rtol=0, atol=1e-8)
            np.testing.assert_allclose(np.linalg.norm(r2.internal_N), np.linalg.norm(E.T @ r1.f_N), rtol=1e-9)


def test_failed_actuator_ignores_rate_limit():
    """A failed cylinder delivers zero force now, whatever it delivered before."""
    alloc = QPAllocator(8, F_MIN, F_MAX, df_max_N=1000.0)
    alloc.set_failed(5)
    lb, ub = alloc.box(np.full(8, 20000.0))
    assert lb[5] == 0.0 and ub[5] == 0.0
    np.testing.assert_allclose(lb[[0, 1, 2, 3, 4, 6, 7]], 19000.0)
    np.testing.assert_allclose(ub[[0, 1, 2, 3, 4, 6, 7]], 21000.0)


def test_bench_runs():
    from optctl.bench import alloc as bench

    assert bench.DESCRIPTION
    assert bench.main(["--samples", "30", "--tight"]) == 0


def test_periodic_motion_track_mode_drifts_reference_mode_does_not():
    """Parallel transport has holonomy: after a closed loop in pose space the tracked
    basis is rotated (~5.6e-4 per loop here, growing linearly), the reference-projected
    basis is not; and the reference stays well aligned over the whole workspace."""
    g = shaking_table_geometry()
    J0 = leg_jacobian(np.zeros(6), *g)
    t = np.arange(0.0, 3.0, 2e-3)  # three 1 s loops
    w = 2 * np.pi * t
    poses = np.zeros((t.size, 6))
    poses[:, 0], poses[:, 1] = 0.2 * np.sin(w), 0.2 * (np.cos(w) - 1)
    poses[:, 3], poses[:, 5] = 0.08 * np.sin(w), 0.08 * (np.cos(w) - 1)
    drift = {}
    for mode in ("track", "reference"):
        trk = NullSpaceTracker.from_jacobian(J0, mode=mode)
        E = trk.initial_state()
        for q in poses:
            E, _, _ = trk.step(E, leg_jacobian(q, *g))
        E_end, _, _ = trk.step(E, J0)  # back at the start pose
        drift[mode] = np.linalg.norm(E_end - trk.E_ref, 2)
    assert 3 * 2e-4 < drift["track"] < 3 * 2e-3
    assert drift["reference"] < 1e-12
    rng = np.random.default_rng(0)
    lim = np.array([0.28, 0.28, 0.18, 0.1, 0.1, 0.1])
    align = [track_null_basis(trk.E_ref, leg_jacobian(q, *g))[1] for q in rng.uniform(-1, 1, (300, 6)) * lim]
    assert min(align) > 0.95


@pytest.mark.parametrize("backend", ["daqp", "quadprog", "osqp"])
def test_singular_jacobian_with_all_actuators_healthy_is_data(backend, jacobians):
    J = jacobians[0].copy()
    J[:, 5] = J[:, 4]  # rank 5: the demanded wrench has a component nobody can make
    F = np.array([1000.0, -500.0, 12000.0, 300.0, -200.0, 800.0])
    r = QPAllocator(8, F_MIN, F_MAX, backend=backend).solve(J, F)
    assert r.status == Status.FALLBACK and not r.controllable
    assert np.all(np.isfinite(r.f_N)) and np.all(np.abs(r.f_N) <= F_MAX + 1e-9)


# ------------------------------------------- casadi closed-form allocation QP
@pytest.fixture(scope="module")
def nsqp():
    return null_space_qp_function(8, 6)


def test_casadi_nullspace_qp_matches_quadprog_along_trajectory(geometry, nsqp):
    from optctl.bench.alloc import tight_wrenches

    t = np.arange(60) * 1e-2
    Js = [leg_jacobian(q, *geometry) for q in pose_trajectory(t, seed=9)]
    Fs = tight_wrenches(t, Js, F_MAX, seed=9)
    rng = np.random.default_rng(31)
    w = rng.uniform(0.5, 2.0, 8)
    f_ref = rng.uniform(-0.2, 0.2, 8) * SCALE
    ref_alloc = QPAllocator(8, F_MIN, F_MAX, rho=0.4, weights=w, backend="quadprog")
    trk = NullSpaceTracker.from_jacobian(Js[0])
    E = trk.initial_state()
    n_active = 0
    for J, F in zip(Js, Fs):
        E, _, _ = trk.step(E, J)
        r = ref_alloc.solve(J, F, f_ref_N=f_ref)
        f, st, alpha = (np.asarray(v).ravel() for v in nsqp(J, F, E, F_MIN, F_MAX, w, f_ref, 0.4))
        assert r.status == Status.OK and st[0] == Status.OK and alpha[0] == 1.0
        np.testing.assert_allclose(f, r.f_N, rtol=0, atol=1e-8)  # [N]
        np.testing.assert_allclose(J.T @ f, F, rtol=0, atol=1e-9)
        n_active += bool(np.any(r.active != 0))
    assert n_active >= 10


def test_casadi_nullspace_qp_infeasible_keeps_wrench_direction(jacobians, nsqp):
    J = jacobians[4]
    E = reference_null_basis(J)
    F = np.array([3000.0, -2000.0, 8 * SCALE, 1000.0, 0.0, 500.0])
    f, st, alpha = (np.asarray(v).ravel() for v in nsqp(J, F, E, F_MIN, F_MAX, np.ones(8), np.zeros(8), 0.1))
    a = float(alpha[0])
    assert st[0] == Status.FALLBACK and 0.0 < a < 1.0
    np.testing.assert_allclose(J.T @ f, a * F, rtol=0, atol=1e-6)  # direction kept exactly
    assert np.all(f >= F_MIN - 1e-6) and np.all(f <= F_MAX + 1e-6)
    # alpha is the largest reachable scale: slightly more is infeasible, slightly less is not
    for scale, feasible in ((a * (1 + 1e-6), False), (a * (1 - 1e-6), True)):
        x = null_space_qp(np.eye(8), np.zeros(8), J, scale * F / SCALE, F_MIN / SCALE, F_MAX / SCALE)[0]
        assert (x is not None) == feasible


def test_casadi_nullspace_qp_failed_actuator_and_m1(jacobians, nsqp):
    rng = np.random.default_rng(32)
    J = jacobians[6]
    E = reference_null_basis(J)
    lo, hi = F_MIN.copy(), F_MAX.copy()
    lo[6] = hi[6] = 0.0  # actuator 7 failed
    F = _feasible_wrench(J, rng, 0.15)
    f, st, _ = (np.asarray(v).ravel() for v in nsqp(J, F, E, lo, hi, np.ones(8), np.zeros(8), 0.1))
    assert st[0] == Status.OK and abs(f[6]) < 1e-9
    np.testing.assert_allclose(J.T @ f, F, rtol=0, atol=1e-9)
    # m = 1 (a 3-actuator, 2-DOF planar mechanism)
    fn = null_space_qp_function(3, 2)
    for _ in range(20):
        J3 = rng.standard_normal((3, 2))
        E3 = reference_null_basis(J3)
        F3 = J3.T @ rng.uniform(-1, 1, 3) * 30.0  # reachable within ±40
        f3, st3, _ = (np.asarray(v).ravel() for v in fn(J3, F3, E3, -np.full(3, 40.0), np.full(3, 40.0), np.ones(3), np.zeros(3), 0.0))
        C = np.hstack([J3, np.eye(3), -np.eye(3)])
        x = quadprog.solve_qp(np.eye(3), np.zeros(3), C, np.concatenate([F3, -np.full(6, 40.0)]), 2)[0]
        assert st3[0] == Status.OK
        np.testing.assert_allclose(f3, x, rtol=0, atol=1e-9)
    with pytest.raises(ConfigError):
        null_space_qp_function(9, 6)


def test_casadi_nullspace_qp_compiles_to_c_and_agrees(jacobians, nsqp):
    from optctl.codegen.build import compile_function

    cf = compile_function(nsqp)
    rng = np.random.default_rng(33)
    for J in jacobians[:4]:
        E = reference_null_basis(J)
        for F in (_feasible_wrench(J, rng, 0.9), np.array([0.0, 0.0, 6 * SCALE, 0.0, 0.0, 0.0])):
            args = (J, F, E, F_MIN, F_MAX, np.ones(8), np.zeros(8), 0.2)
            for a, b in zip(cf(*args), nsqp(*args)):
                np.testing.assert_allclose(np.asarray(a).ravel(), np.asarray(b).ravel(), rtol=0, atol=1e-9)
