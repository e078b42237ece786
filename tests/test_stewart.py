"""6-UPU platform model: kinematics round trips, Jacobians, dynamics vs Pinocchio."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from optctl.exceptions import ConfigError, ModelError
from optctl.models import stewart
from optctl.models.stewart import euler_rate_map, load_platform, rotation_zyx

AMP = np.array([0.12, 0.12, 0.10, 0.12, 0.12, 0.15])  # [m, rad] workspace box around neutral


@pytest.fixture(scope="module")
def plat():
    return load_platform("zju6dof")


def random_poses(plat, rng, n):
    out = []
    while len(out) < n:
        X = plat.X0 + rng.uniform(-1, 1, 6) * AMP
        q = plat.lengths(X)
        lo, hi = plat.params.q_min_m, plat.params.q_min_m + plat.params.stroke_m
        if np.all((q > lo) & (q < hi)):
            out.append(X)
    return out


def test_neutral_pose_mid_stroke(plat):
    q = plat.lengths(plat.X0)
    mid = plat.params.q_min_m + plat.params.stroke_m / 2
    assert np.allclose(q, mid, atol=5e-4)
    # seed-001 heave reference stays inside the stroke
    for z in (1.49, 1.59):
        plat.check_reachable(np.array([0, 0, z, 0, 0, 0]))


def test_fk_ik_round_trip(plat):
    rng = np.random.default_rng(1)
    worst = 0.0
    for X in random_poses(plat, rng, 200):
        q = plat.lengths(X)
        Xf, status, iters = plat.fk(q)
        assert status == stewart.FK_OK
        worst = max(worst, np.max(np.abs(plat.lengths(Xf) - q)))
        assert np.allclose(Xf, X, atol=1e-9)
    assert worst <= 1e-10


def test_fk_reports_unreachable_and_nan(plat):
    # |q0 - q1| exceeds |a0 - a1| + |b0 - b1|: no pose has these lengths
    q = plat.lengths(plat.X0)
    q[0], q[1] = 0.2, 2.5
    _, status, _ = plat.fk(q, max_iter=15)
    assert status in (stewart.FK_MAX_ITER, stewart.FK_SINGULAR)
    _, status, _ = plat.fk(np.full(6, np.nan))
    assert status == stewart.FK_SINGULAR


def fd_jac(f, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)).reshape(-1) - np.asarray(f(x - e)).reshape(-1)) / (2 * h))
    return np.array(cols).T


def test_pose_jacobian_finite_differences(plat):
    rng = np.random.default_rng(2)
    for X in random_poses(plat, rng, 20):
        J = plat.jacobian_num(X)
        Jfd = fd_jac(plat.lengths, X)
        assert np.allclose(J, Jfd, atol=1e-8)


def test_twist_jacobian_and_euler_rate_map(plat):
    rng = np.random.default_rng(3)
    for X in random_poses(plat, rng, 10):
        Xd = rng.normal(size=6)
        Jt = np.asarray(plat.jacobian(X)[1])
        T = np.asarray(euler_rate_map(X[4], X[5]))
        h = 1e-6
        Rp = np.asarray(rotation_zyx(*(X[3:] + h * Xd[3:])))
        Rm = np.asarray(rotation_zyx(*(X[3:] - h * Xd[3:])))
        R = np.asarray(rotation_zyx(*X[3:]))
        W = (Rp - Rm) / (2 * h) @ R.T  # skew(omega)
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        assert np.allclose(omega, T @ Xd[3:], atol=1e-8)
        qdot_fd = (plat.lengths(X + h * Xd) - plat.lengths(X - h * Xd)) / (2 * h)
        assert np.allclose(Jt @ np.concatenate([Xd[:3], omega]), qdot_fd, atol=1e-8)


def test_mass_matrix_spd(plat):
    rng = np.random.default_rng(4)
    for X in random_poses(plat, rng, 50):
        M = np.asarray(plat.dynamics(X, np.zeros(6))[0])
        assert np.allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0


def _pinocchio_model(plat):
    pin = pytest.importorskip("pinocchio")
    P = plat.params
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "platform")
    model.appendBodyToJoint(jid, pin.Inertia(P.m_kg, P.c_m, P.I_c_kgm2), pin.SE3.Identity())
    model.gravity.linear = np.array([0.0, 0.0, -P.g_m_s2])
    return pin, model, model.createData()


def test_dynamics_against_pinocchio(plat):
    """M, C Xd and G in pose coordinates equal Pinocchio's free body mapped by W(X).

    Pinocchio's free-flyer velocity is the body-frame twist ``nu = W(X) Xd`` with
    ``W = blkdiag(R^T, R^T T)``; so ``M_X = W^T M W``, ``G_X = W^T g`` and
    ``C_X Xd = W^T (M dW/dt Xd + b(q, nu))`` with ``b`` the velocity terms.
    """
    pin, model, data = _pinocchio_model(plat)
    Xs = ca.SX.sym("X", 6)
    Xds = ca.SX.sym("Xd", 6)
    R = rotation_zyx(Xs[3], Xs[4], Xs[5])
    T = euler_rate_map(Xs[4], Xs[5])
    W = ca.diagcat(R.T, R.T @ T)
    Wf = ca.Function("W", [Xs], [W])
    Wdot_xd = ca.Function("Wdxd", [Xs, Xds], [ca.jacobian(W @ Xds, Xs) @ Xds])
    rng = np.random.default_rng(5)
    for X in random_poses(plat, rng, 25):
        Xd = rng.normal(size=6) * np.array([0.3, 0.3, 0.3, 0.5, 0.5, 0.5])
        Rn = np.asarray(rotation_zyx(*X[3:]))
        quat = pin.Quaternion(Rn).coeffs()  # x, y, z, w
        qp = np.concatenate([X[:3], quat])
        Wn = np.asarray(Wf(X))
        nu = Wn @ Xd
        Mp = pin.crba(model, data, qp)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        gp = pin.computeGeneralizedGravity(model, data, qp)
        bp = pin.rnea(model, data, qp, nu, np.zeros(6)) - gp
        M, Cxd, G = (np.asarray(v) for v in plat.dynamics(X, Xd))
        Cxd, G = Cxd.reshape(-1), G.reshape(-1)
        M_ref = Wn.T @ Mp @ Wn
        G_ref = Wn.T @ gp
        C_ref = Wn.T @ (Mp @ np.asarray(Wdot_xd(X, Xd)).reshape(-1) + bp)
        assert np.linalg.norm(M - M_ref) <= 1e-9 * np.linalg.norm(M_ref)
        assert np.linalg.norm(G - G_ref) <= 1e-9 * np.linalg.norm(G_ref)
        assert np.linalg.norm(Cxd - C_ref) <= 1e-9 * max(np.linalg.norm(C_ref), 1.0)


def _rk4(f, x, h):
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_newton_euler_matches_lagrangian(plat):
    """Both dynamic forms integrate to the same motion under the same leg forces."""
    rng = np.random.default_rng(6)
    X0 = plat.X0 + np.array([0.02, -0.03, 0.01, 0.03, -0.02, 0.05])
    Xd0 = np.array([0.05, 0.02, -0.1, 0.2, -0.1, 0.3])
    F0 = plat.static_leg_forces(X0) + rng.normal(scale=300.0, size=6)
    w = np.array([50.0, -30.0, 20.0, 10.0, -5.0, 8.0])

    def f_lag(z):
        return np.concatenate([z[6:], np.asarray(plat.forward_dynamics(z[:6], z[6:], F0, w)).reshape(-1)])

    def f_ne(s):
        return np.asarray(plat.ne_rates(s, F0, w)).reshape(-1)

    z = np.concatenate([X0, Xd0])
    s = plat.ne_state(X0, Xd0)
    h = 1e-3
    for _ in range(200):
        z = _rk4(f_lag, z, h)
        s = _rk4(f_ne, s, h)
        s[3:7] /= np.linalg.norm(s[3:7])
    X_ne, _ = plat.ne_pose(s)
    assert np.allclose(np.asarray(X_ne).reshape(-1), z[:6], atol=1e-8)
    q_ne, qd_ne, _ = plat.ne_legs(s)
    J = plat.jacobian_num(z[:6])
    assert np.allclose(np.asarray(qd_ne).reshape(-1), J @ z[6:], atol=1e-7)


def test_static_forces_balance_gravity(plat):
    F = plat.static_leg_forces(plat.X0)
    s = plat.ne_state(plat.X0)
    sdot = np.asarray(plat.ne_rates(s, F, np.zeros(6))).reshape(-1)
    assert np.allclose(sdot[7:], 0.0, atol=1e-9)
    assert np.all(F > 0)  # legs push up against gravity


def test_bad_parameter_files(tmp_path):
    src = stewart.params_path("zju6dof").read_text()
    cases = {
        "unknown": (src.replace("[body]", "[body]\nmass_typo_kg = 3.0"), "[body] mass_typo_kg"),
        "missing": (src.replace("h0_m = 1.540", ""), "[geometry] h0_m"),
        "negative": (src.replace("m_platform_kg = 450.0", "m_platform_kg = -450.0"), "[body] m_platform_kg"),
        "type": (src.replace("beta_e_Pa = 7.0e8", 'beta_e_Pa = "stiff"'), "[fluid] beta_e_Pa"),
        "singular": (src.replace("theta0_rad = 0.349066", "theta0_rad = 0.0").replace(
            "theta1_rad = 0.349066", "theta1_rad = 2.0944"), "singular"),
    }
    for name, (text, needle) in cases.items():
        p = tmp_path / f"{name}.toml"
        p.write_text(text)
        with pytest.raises(ConfigError) as exc:
            load_platform(p)
        msg = str(exc.value)
        assert needle in msg and str(p) in msg, msg
        assert "\n" not in msg


def test_unreachable_pose_error(plat):
    with pytest.raises(ModelError, match="outside its stroke"):
        plat.check_reachable(np.array([0, 0, 2.2, 0, 0, 0]))
