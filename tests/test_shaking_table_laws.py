"""Seed 002 (b) laws on the HPM-2AR table: hybrid position / internal-force law, cascade + QP."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from optctl.laws.shaking_table import (
    CascadeQPController, build_hybrid_law, fk_iterations_expr, hybrid_params, nominal_leg_speed, reference_layout,
)
from optctl.models.stewart import load_platform
from optctl.protocol import Status


@pytest.fixture(scope="module")
def table():
    return load_platform("shaking_table")


@pytest.fixture(scope="module")
def law(table):
    return build_hybrid_law(table, 0.002)


@pytest.fixture(scope="module")
def cqp(table):
    return CascadeQPController(table, 0.002, compiled=False)


def _y(table, X, P1=None, P2=None, acc=None):
    n = table.n
    q = table.lengths(X)
    P1 = np.full(n, 14e6) if P1 is None else P1
    P2 = np.full(n, 14e6) if P2 is None else P2
    return np.concatenate([q, P1, P2, np.zeros(6) if acc is None else acc])


def _ref(table, X, Xd=None, healthy=None):
    n = table.n
    r = np.zeros(reference_layout(n)["healthy"].stop)
    r[0:6] = X
    if Xd is not None:
        r[6:12] = Xd
    r[reference_layout(n)["healthy"]] = 1.0 if healthy is None else healthy
    return r


def test_fk_iterations_converge_from_warm_start(table):
    Xs, qs = ca.SX.sym("X", 6), ca.SX.sym("q", 8)
    X1, res, step = fk_iterations_expr(table, Xs, qs, iters=2)
    f = ca.Function("fk2", [Xs, qs], [X1, res, step])
    rng = np.random.default_rng(0)
    for _ in range(20):
        X = table.X0 + rng.uniform(-1, 1, 6) * np.array([0.25, 0.25, 0.15, 0.08, 0.08, 0.08])
        guess = X + rng.uniform(-1, 1, 6) * np.array([2e-3, 2e-3, 2e-3, 2e-3, 2e-3, 2e-3])
        Xe, r, st = f(guess, table.lengths(X))
        assert float(r) < 1e-9 and float(st) < 1e-7
        assert np.allclose(np.asarray(Xe).ravel(), X, atol=1e-9)


def test_hybrid_basis_continuous_orthonormal_null_along_trajectory(table, law):
    t = np.arange(0, 2.0, 0.002)
    X = np.tile(table.X0, (len(t), 1))
    X[:, 0] += 0.2 * np.sin(2 * np.pi * 0.5 * t)
    X[:, 2] += 0.15 * np.sin(2 * np.pi * 1.0 * t)
    X[:, 5] += 0.08 * np.sin(2 * np.pi * 0.7 * t)
    s = law.initial_state(_y(table, X[0]))
    nE = 8 * 2
    E_prev = s[-nE:].reshape(8, 2, order="F")
    worst_step, worst_null, worst_orth = 0.0, 0.0, 0.0
    for k in range(len(t)):
        u, s, info = law.step(s, _y(table, X[k]), _ref(table, X[k]))
        assert info.status == Status.OK
        E = s[-nE:].reshape(8, 2, order="F")
        J = table.jacobian_num(X[k])
        worst_null = max(worst_null, np.abs(J.T @ E).max())
        worst_orth = max(worst_orth, np.abs(E.T @ E - np.eye(2)).max())
        worst_step = max(worst_step, np.abs(E - E_prev).max())
        E_prev = E
        assert np.allclose(s[:6], X[k], atol=1e-8)  # FK in the loop tracks the pose
    assert worst_null < 1e-9 and worst_orth < 1e-9
    assert worst_step < 5e-3  # no flips / rotations between samples (an SVD basis jumps O(1))


def test_hybrid_basis_equals_allocation_tracker(table, law):
    # the basis in the law state is the allocator's NullSpaceTracker("track") stepped on
    # the same Jacobians; basis="reference" equals the tracker's reference mode
    from optctl.allocation import NullSpaceTracker

    law_ref = build_hybrid_law(table, 0.002, basis="reference")
    rng = np.random.default_rng(4)
    trk = NullSpaceTracker(law.E_ref, mode="track")
    trk_ref = NullSpaceTracker(law.E_ref, mode="reference")
    X = table.X0.copy()
    s, s_ref = law.initial_state(_y(table, X)), law_ref.initial_state(_y(table, X))
    E_t = s[-16:].reshape(8, 2, order="F")
    E_r = s_ref[-16:].reshape(8, 2, order="F")
    for _ in range(200):
        X = X + 0.002 * rng.standard_normal(6) * np.array([1, 1, 1, 0.3, 0.3, 0.3])
        _, s, _ = law.step(s, _y(table, X), _ref(table, X))
        _, s_ref, _ = law_ref.step(s_ref, _y(table, X), _ref(table, X))
        J = table.jacobian_num(s[:6])
        E_t, _, _ = trk.step(E_t, J)
        E_r, _, _ = trk_ref.step(E_r, J)
        assert np.allclose(s[-16:].reshape(8, 2, order="F"), E_t, atol=1e-9)
        assert np.allclose(s_ref[-16:].reshape(8, 2, order="F"), E_r, atol=1e-9)


def test_position_loop_cannot_excite_null_space(table, law):
    # with the force gains at zero, E^T u = 0 (u_p = J(...) lies in range(J))
    rng = np.random.default_rng(1)
    X = table.X0 + np.array([0.05, -0.03, 0.04, 0.02, -0.01, 0.03])
    s = law.initial_state(_y(table, X))
    p = hybrid_params(8, kP=20.0, kI=20.0, k_af=0.01, k_fP=0.0, k_fI=0.0)
    y = _y(table, X, P1=14e6 + 1e6 * rng.standard_normal(8), P2=np.full(8, 14e6), acc=rng.standard_normal(6))
    r = _ref(table, X + 0.003 * rng.standard_normal(6), Xd=0.1 * rng.standard_normal(6))
    u, s1, info = law.step(s, y, r, p)
    E = s1[-16:].reshape(8, 2, order="F")
    assert np.abs(u).max() > 1e-3
    assert np.abs(E.T @ u).max() < 1e-12


def test_internal_force_loop_matches_eq11(table, law):
    # at the pose, zero position error: u = -E (k_fP Fr/Fs + k_fI * dt * Fr/Fs) after one step
    X = table.X0.copy()
    s = law.initial_state(_y(table, X))
    E = s[-16:].reshape(8, 2, order="F")
    A, Fs = 0.0013, 28e6 * 0.0013
    dP = 0.4e6 * (E[:, 0] - 0.5 * E[:, 1])  # a pure internal-force pressure pattern [Pa]
    y = _y(table, X, P1=14e6 + dP / 2, P2=14e6 - dP / 2)
    kfP, kfI = 2.0, 0.5
    p = hybrid_params(8, kP=20.0, kI=20.0, k_af=0.0, k_vff=0.0, k_fP=kfP, k_fI=kfI)
    u, s1, info = law.step(s, y, _ref(table, X), p)
    Frn = E.T @ (A * dP) / Fs
    assert np.allclose(u, -E @ (kfP * Frn), atol=1e-12)  # the integral starts at zero
    assert np.allclose(s1[12:14], 0.002 * Frn, atol=1e-15)
    u2, _, _ = law.step(s1, y, _ref(table, X), p)
    assert np.allclose(u2, -E @ (kfP * Frn + kfI * 0.002 * Frn), atol=1e-12)
    assert np.allclose(info.diag[6:8], E.T @ (A * dP), rtol=1e-9)


def test_hybrid_jacobian_matches_finite_differences(table, law):
    X = table.X0 + np.array([0.02, 0.01, -0.03, 0.01, 0.0, -0.02])
    s = law.initial_state(_y(table, X))
    y0 = _y(table, X, P1=np.linspace(12e6, 16e6, 8), P2=np.linspace(15e6, 13e6, 8), acc=np.array([0.1, 0, -2, 0, 0.1, 0]))
    r = _ref(table, X + 0.002, Xd=np.full(6, 0.05))
    p = hybrid_params(8, kP=20.0, kI=20.0, k_af=0.01, k_fP=2.0, k_fI=0.5)
    ys = ca.MX.sym("y", y0.size)
    Jf = ca.Function("J", [ys], [ca.jacobian(law.function(s, ys, r, p)[0], ys)])
    Ja = np.asarray(Jf(y0))
    Jn = np.zeros_like(Ja)
    for j in range(y0.size):
        h = 1e-7 if j < 8 else (10.0 if j < 24 else 1e-4)
        d = np.zeros(y0.size)
        d[j] = h
        Jn[:, j] = (np.asarray(law.function(s, y0 + d, r, p)[0]) - np.asarray(law.function(s, y0 - d, r, p)[0])).ravel() / (2 * h)
    scale = np.abs(Ja).max(axis=0) + 1e-12
    assert np.all(np.abs(Ja - Jn).max(axis=0) / scale < 1e-4)


def test_hybrid_bad_input_holds(table, law):
    X = table.X0
    s = law.initial_state(_y(table, X))
    y = _y(table, X)
    y[3] = np.nan
    u, s1, info = law.step(s, y, _ref(table, X))
    assert info.status == Status.E_NONFINITE
    assert np.all(u == 0) and np.array_equal(s1, s)


def test_nominal_leg_speed(table):
    c = table.cylinder
    assert nominal_leg_speed(table) == pytest.approx(c.kq * np.sqrt((c.p_supply_Pa - c.p_return_Pa) / 2) / c.A1_m2)
    assert 1.0 < nominal_leg_speed(table) < 3.0  # 100 L/min valve on a 13 cm^2 piston


def test_cascade_qp_allocation_equality_internal_force_and_failure(table):
    X = table.X0 + np.array([0.01, 0.0, 0.02, 0.0, 0.01, 0.0])
    y = _y(table, X)
    for realloc in (True, False):
        c = CascadeQPController(table, 0.002, compiled=False, reallocate=realloc)
        s = c.initial_state(y)
        p = c.default_params()
        healthy = np.ones(8)
        healthy[4] = 0.0
        r = _ref(table, X + np.array([0.002, 0.001, 0.003, 0, 0, 0]), healthy=healthy)
        u, s1, info = c.step(s, y, r, p)
        assert info.status in (Status.OK, Status.SATURATED)
        F, fd = info.diag[:6], info.diag[6:14]
        J = table.jacobian_num(s1[:6])
        assert np.abs(J.T @ fd - F).max() < 1e-6 * max(1.0, np.abs(F).max())
        E = s1[18:34].reshape(8, 2, order="F")
        if realloc:
            assert fd[4] == 0.0
            assert np.abs(E.T @ fd).max() > 1.0  # with one actuator out the internal force cannot be zero
        else:
            assert abs(fd[4]) > 1.0
            assert np.abs(E.T @ fd).max() < 1e-6 * np.abs(fd).max()  # minimum-norm: no internal force
        assert np.all(np.isfinite(u)) and np.abs(u).max() <= 1.0


def test_cascade_qp_compiled_equals_casadi(table, cqp):
    fast = CascadeQPController(table, 0.002, compiled=True)
    X = table.X0 + np.array([0.0, 0.01, -0.01, 0.0, 0.0, 0.01])
    y = _y(table, X, P1=np.linspace(13e6, 15e6, 8), P2=np.linspace(15e6, 13e6, 8))
    s = cqp.initial_state(y)
    r = _ref(table, X + 0.001)
    u1, s1, i1 = cqp.step(s, y, r)
    u2, s2, i2 = fast.step(s, y, r)
    assert np.allclose(u1, u2, atol=1e-10) and np.allclose(s1, s2, rtol=1e-9, atol=1e-6)


def test_cascade_qp_bad_input(table, cqp):
    X = table.X0
    y = _y(table, X)
    s = cqp.initial_state(y)
    y[10] = np.inf
    u, s1, info = cqp.step(s, y, _ref(table, X))
    assert info.status == Status.E_NONFINITE and np.all(u == 0) and np.array_equal(s1, s)
